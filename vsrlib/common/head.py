"""The motorised stereo head: motor state, step quantisation, travel limits, kinematics.

This is what the real system knew about itself (Section 6.1 of the paper): the
positions it commanded to its stepper motors and the geometry of the platform. It
holds no scene and no hidden lens truth, so observer code may use it freely.

Frames (see docs/architecture.md): ``home`` is the world frame, origin at the platform centre
at start, x right, y down, z forward. ``head`` turns with the platform: pan about
the home y axis, then tilt about the panned x axis, both through the platform
centre. Each camera frame has its origin at the camera's optic point, z along its
optical axis; a camera verges about its own vertical (y) axis through its optic
point, positive inward (the left camera turns right, the right camera left).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2.1 and 6.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from vsrlib.common.transforms import rotation_x, rotation_y, transform_from
from vsrlib.common.validate import SIDES, check_side

BASELINE_M = 0.28
"""Distance between the two optic points (m)."""

PAN_STEP_RAD = math.radians(0.001)
TILT_STEP_RAD = math.radians(0.001)
VERGENCE_STEP_RAD = math.radians(0.01)
PAN_LIMIT_RAD = math.radians(90.0)
TILT_LIMIT_RAD = math.radians(30.0)
VERGENCE_LIMIT_RAD = math.radians(15.0)

ZOOM_MIN_M = 0.0175
ZOOM_MAX_M = 0.105
ZOOM_STEP_M = 1e-5          # the zoom motor is positioned to 0.01 mm
F_NUMBER_MIN = 1.4
F_NUMBER_MAX = 16.0
F_NUMBER_STEP = 0.01
FOCUS_STEPS = 1000
"""The focus motor runs over integer steps 0..FOCUS_STEPS (step 0 is past infinity)."""



class MotorLimitError(ValueError):
    """A motor command outside the travel limits; the head refuses it and does not move."""


def _steps(name: str, value: float, step: float, lo: float, hi: float, unit: str, scale: float) -> int:
    """Quantise ``value`` to motor steps, refusing values past [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} command must be a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise MotorLimitError(f"{name} command {value!r} is not a finite number")
    tol = 1e-9 * max(1.0, abs(hi - lo))
    if value < lo - tol or value > hi + tol:
        raise MotorLimitError(
            f"{name} command {value * scale:.4f} {unit} is outside the travel limits "
            f"{lo * scale:.4f}..{hi * scale:.4f} {unit}; the head did not move")
    n = int(round(value / step))
    lo_n, hi_n = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
    return min(max(n, lo_n), hi_n)


@dataclass(frozen=True)
class HeadState:
    """Motor positions of the head, in motor steps (what the controller reports).

    Attributes
    ----------
    pan_steps, tilt_steps : int
        Platform pan and tilt, 0.001 deg per step; pan positive turns right (+x),
        tilt positive turns up (-y).
    vergence_left_steps, vergence_right_steps : int
        Inward vergence of each camera, 0.01 deg per step, 0 = parallel axes.
    zoom_steps : int
        Focal length of both lenses in units of 0.01 mm.
    focus_left, focus_right : int
        Focus motor step of each lens, 0..FOCUS_STEPS.
    f_number_steps : int
        Aperture of both lenses, f-number in units of 0.01.
    """

    pan_steps: int = 0
    tilt_steps: int = 0
    vergence_left_steps: int = 0
    vergence_right_steps: int = 0
    zoom_steps: int = int(round(ZOOM_MIN_M / ZOOM_STEP_M))
    focus_left: int = FOCUS_STEPS // 2
    focus_right: int = FOCUS_STEPS // 2
    f_number_steps: int = int(round(F_NUMBER_MIN / F_NUMBER_STEP))

    # Physical values (radians, metres) derived from the steps.
    @property
    def pan(self) -> float:
        """Pan angle (rad)."""
        return self.pan_steps * PAN_STEP_RAD

    @property
    def tilt(self) -> float:
        """Tilt angle (rad)."""
        return self.tilt_steps * TILT_STEP_RAD

    @property
    def vergence_left(self) -> float:
        """Inward vergence of the left camera (rad)."""
        return self.vergence_left_steps * VERGENCE_STEP_RAD

    @property
    def vergence_right(self) -> float:
        """Inward vergence of the right camera (rad)."""
        return self.vergence_right_steps * VERGENCE_STEP_RAD

    @property
    def zoom(self) -> float:
        """Focal length of both lenses (m)."""
        return self.zoom_steps * ZOOM_STEP_M

    @property
    def f_number(self) -> float:
        """Aperture f-number of both lenses."""
        return self.f_number_steps * F_NUMBER_STEP

    def focus(self, side: str) -> int:
        """Focus motor step of the ``side`` lens."""
        return self.focus_left if check_side(side) == "left" else self.focus_right

    def vergence(self, side: str) -> float:
        """Inward vergence (rad) of the ``side`` camera."""
        return self.vergence_left if check_side(side) == "left" else self.vergence_right

    def as_dict(self) -> dict:
        """Human-readable positions: degrees, millimetres, steps."""
        return {
            "pan_deg": math.degrees(self.pan), "tilt_deg": math.degrees(self.tilt),
            "vergence_left_deg": math.degrees(self.vergence_left),
            "vergence_right_deg": math.degrees(self.vergence_right),
            "zoom_mm": self.zoom * 1e3, "focus_left": self.focus_left,
            "focus_right": self.focus_right, "f_number": self.f_number,
        }

    def key(self, side: str) -> tuple:
        """Hashable pose key of one camera (what the pinhole image depends on)."""
        return (side, self.pan_steps, self.tilt_steps, self.vergence_left_steps if side == "left"
                else self.vergence_right_steps, self.zoom_steps)


def command(state: HeadState, *, pan=None, tilt=None, vergence=None, vergence_left=None,
            vergence_right=None, zoom=None, focus=None, focus_left=None, focus_right=None,
            f_number=None) -> HeadState:
    """Return the state after a motor command; angles in rad, zoom in m.

    Every given value is quantised to its motor's step; a value past a travel limit
    raises :class:`MotorLimitError` and no motor moves (the whole command is checked
    before anything changes). ``vergence`` sets both cameras symmetrically, as the
    paper did; ``focus`` sets both focus motors.

    Raises
    ------
    MotorLimitError
        A command outside the travel limits (pan +-90 deg, tilt +-30 deg, vergence
        0..15 deg inward, zoom 17.5..105 mm, f/1.4..f/16, focus 0..FOCUS_STEPS).
    """
    if vergence is not None and (vergence_left is not None or vergence_right is not None):
        raise ValueError("give either vergence (symmetric) or vergence_left/vergence_right, not both")
    if focus is not None and (focus_left is not None or focus_right is not None):
        raise ValueError("give either focus (both lenses) or focus_left/focus_right, not both")
    if vergence is not None:
        vergence_left = vergence_right = vergence
    if focus is not None:
        focus_left = focus_right = focus
    deg = math.degrees(1.0)
    changes = {}
    if pan is not None:
        changes["pan_steps"] = _steps("pan", pan, PAN_STEP_RAD, -PAN_LIMIT_RAD, PAN_LIMIT_RAD, "deg", deg)
    if tilt is not None:
        changes["tilt_steps"] = _steps("tilt", tilt, TILT_STEP_RAD, -TILT_LIMIT_RAD, TILT_LIMIT_RAD, "deg", deg)
    for name, value in (("vergence_left", vergence_left), ("vergence_right", vergence_right)):
        if value is not None:
            changes[name + "_steps"] = _steps(name, value, VERGENCE_STEP_RAD, 0.0, VERGENCE_LIMIT_RAD, "deg", deg)
    if zoom is not None:
        changes["zoom_steps"] = _steps("zoom", zoom, ZOOM_STEP_M, ZOOM_MIN_M, ZOOM_MAX_M, "mm", 1e3)
    for name, value in (("focus_left", focus_left), ("focus_right", focus_right)):
        if value is not None:
            if isinstance(value, (float, np.floating)) and float(value) != round(float(value)):
                raise TypeError(f"{name} command must be an integer motor step, got {value!r}")
            changes[name] = _steps(name, value, 1.0, 0.0, float(FOCUS_STEPS), "steps", 1.0)
    if f_number is not None:
        changes["f_number_steps"] = _steps("f_number", f_number, F_NUMBER_STEP, F_NUMBER_MIN, F_NUMBER_MAX, "", 1.0)
    return replace(state, **changes)


def head2home(pan: float, tilt: float) -> np.ndarray:
    """Platform (head) frame to home: pan about home y, then tilt about the panned x axis."""
    return transform_from(rotation_y(pan) @ rotation_x(tilt), np.zeros(3))


def camera2head(side: str, vergence: float) -> np.ndarray:
    """Camera frame to head frame for a camera verged inward by ``vergence`` (rad)."""
    check_side(side)
    sign = -1.0 if side == "left" else 1.0
    # inward: the left camera (at -x) turns towards +x, the right camera towards -x
    return transform_from(rotation_y(-sign * vergence), [sign * BASELINE_M / 2.0, 0.0, 0.0])


def camera2home(state: HeadState, side: str) -> np.ndarray:
    """4 x 4 transform from the ``side`` camera frame to home for a head state."""
    return head2home(state.pan, state.tilt) @ camera2head(side, state.vergence(side))


def left_cam2home(state: HeadState) -> np.ndarray:
    """4 x 4 transform from the left camera frame to home."""
    return camera2home(state, "left")


def right_cam2home(state: HeadState) -> np.ndarray:
    """4 x 4 transform from the right camera frame to home."""
    return camera2home(state, "right")
