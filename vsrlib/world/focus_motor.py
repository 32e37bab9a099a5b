"""A hidden focus motor whose law is not the fitted model's form (for out-of-sample calibration).

The observer's calibration (:mod:`vsrlib.observer.cues.calibration`) fits the datasheet's
form, a lens extension linear in the motor step (:class:`vsrlib.common.optics.FocusMotor`).
The world's default true motor has that form too, so a calibration scored against it can
only show measurement error, never model error. A real lead screw is not perfectly linear:
:class:`BowedFocusMotor` adds a parabolic bow to the step, zero at both ends of the travel
and ``bow_steps`` at mid-travel, so that a straight-line fit leaves a residual that grows
between and beyond the calibration distances. Give it to a world
(``VirtualHead(..., focus_motor=...)``, :func:`vsrlib.world.rig.calibration_rig`) to test the
calibration out of sample; the default world is unchanged.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 6.1 (the lens-law fit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsrlib.common.head import FOCUS_STEPS
from vsrlib.common.optics import FocusMotor, image_distance
from vsrlib.common.validate import check_number

__all__ = ["BowedFocusMotor", "bowed"]


@dataclass(frozen=True)
class BowedFocusMotor(FocusMotor):
    """Focus motor whose lens extension bows away from a straight line in the step.

    ``s = f + (f / f_ref)**2 * (offset_m + gain_m_per_step * (n + b(n)))`` with
    ``b(n) = 4 bow_steps (n / N) (1 - n / N)``, ``N`` = :data:`vsrlib.common.head.FOCUS_STEPS`:
    the effective step is off by ``bow_steps`` at mid-travel and exact at both ends.
    A :class:`vsrlib.common.optics.FocusMotor` whose extension and its inverse bow; the
    sensor and in-focus distances follow from the extension as for the linear motor.

    Attributes
    ----------
    offset_m : float, m
        Extension at step 0, at ``f_ref``.
    gain_m_per_step : float, m
        Extension per effective step, at ``f_ref``.
    bow_steps : float, steps
        Departure of the effective step from the commanded one at mid-travel (0: linear).
    reference_focal_length_m : float, m
        ``f_ref``, 105 mm.
    """

    bow_steps: float = 0.0

    def _scale(self, focal_length_m) -> float:
        return (float(focal_length_m) / self.reference_focal_length_m) ** 2

    def effective_step(self, step):
        """The step a linear motor would need for the same extension, (..,) steps."""
        x = np.asarray(step, float) / FOCUS_STEPS
        return np.asarray(step, float) + 4.0 * self.bow_steps * x * (1.0 - x)

    def extension(self, step, focal_length_m):
        """Lens extension s - f (m) at motor ``step`` and focal length (m)."""
        return self._scale(focal_length_m) * (self.offset_m + self.gain_m_per_step * self.effective_step(step))

    def step_for_distance(self, u, focal_length_m):
        """Real-valued motor step that brings distance ``u`` (m) into focus (the bow inverted)."""
        f = float(focal_length_m)
        effective = ((image_distance(u, f) - f) / self._scale(f) - self.offset_m) / self.gain_m_per_step
        # n + (4 b / N) n - (4 b / N^2) n^2 = effective; the root near `effective`, in the
        # form that stays exact as the bow goes to zero
        a = 4.0 * self.bow_steps / FOCUS_STEPS ** 2
        b = 1.0 + 4.0 * self.bow_steps / FOCUS_STEPS
        return 2.0 * effective / (b + np.sqrt(b * b - 4.0 * a * effective))


def bowed(motor: FocusMotor, bow_steps: float) -> BowedFocusMotor:
    """``motor`` with a parabolic bow of ``bow_steps`` at mid-travel (same offset and gain).

    Parameters
    ----------
    motor : FocusMotor
        A linear motor, e.g. a world's true one (``world.truth.focus_motor``).
    bow_steps : float, steps
        The bow at mid-travel; within +-50 steps (a bow of 5 % of the travel).

    Raises
    ------
    TypeError
        ``motor`` is not a :class:`vsrlib.common.optics.FocusMotor`.
    ValueError
        ``bow_steps`` is not a finite number within +-50.
    """
    if not isinstance(motor, FocusMotor):
        raise TypeError(f"motor must be a vsrlib.common.optics.FocusMotor, got {type(motor).__name__}")
    bow = check_number("bow_steps", bow_steps, lo=-50.0, hi=50.0)
    return BowedFocusMotor(offset_m=motor.offset_m, gain_m_per_step=motor.gain_m_per_step, bow_steps=bow,
                           reference_focal_length_m=motor.reference_focal_length_m)
