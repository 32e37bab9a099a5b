"""The observer's only handle on the head: the :class:`HeadDevice` protocol.

The real system of Section 6.1 gave its host two things: 8-bit images grabbed from
either camera, and the positions of the motors it had commanded. Every function of
:mod:`vsrlib.observer` takes its head as a ``HeadDevice`` and uses nothing else of
it; the world's implementation (``VirtualHead(...).device``) exposes no route to the
scene, the true depth or the true lens (tested in ``tests/test_architecture.py``).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 6.1.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from vsrlib.common.head import HeadState
from vsrlib.common.optics import FocusMotor


@runtime_checkable
class HeadDevice(Protocol):
    """Motors in, 8-bit images out.

    Attributes
    ----------
    nominal_focus_motor : FocusMotor
        The lens datasheet's focus-motor law (the true one is hidden).
    sensor_px : int
        Sensor side, pixels (square sensor).
    frames_grabbed : int
        Frames grabbed so far (a window counts as one frame).
    pixels_grabbed : int
        Pixels read out so far.
    """

    nominal_focus_motor: FocusMotor
    sensor_px: int
    frames_grabbed: int
    pixels_grabbed: int

    @property
    def state(self) -> HeadState:
        """The commanded motor positions."""

    def move(self, **commands) -> HeadState:
        """Command motors (:func:`vsrlib.common.head.command`); a command past a travel
        limit raises :class:`vsrlib.common.head.MotorLimitError` and nothing moves."""

    def set_state(self, state: HeadState) -> HeadState:
        """Drive every motor to the positions of ``state``."""

    def grab(self, side: str, window=None) -> np.ndarray:
        """An 8-bit image, shape (height, width), of ``window`` = (row, col, height,
        width) of the ``side`` camera (default the full frame)."""

    def grab_pair(self, window=None) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) images of the same window."""
