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
        Frames grabbed so far (a window counts as one frame; previews do not count).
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

    def grab_preview(self, side: str, *, decimation: int = 4) -> np.ndarray:
        """A low-resolution preview of the ``side`` camera's full frame, **for people only**.

        The picture a sensor with ``decimation`` times the pixel pitch would give through
        the same lens: each preview pixel stands for a ``decimation`` x ``decimation``
        block of the sensor (its ray through the block's centre, the blur measured in
        blocks, the read noise of the block's mean). It is fast enough to follow a
        dragged slider (the interactive explorer, :mod:`vsrlib.study.explore`, shows it
        until the full frames arrive).

        The observer's algorithms never use it (``tests/test_explore.py`` checks that no
        module of :mod:`vsrlib.observer` calls it): everything they measure comes from
        :meth:`grab` and :meth:`grab_pair`. A preview is not counted in
        ``frames_grabbed`` or ``pixels_grabbed`` and does not change the images of later
        grabs.

        Parameters
        ----------
        side : {'left', 'right'}
        decimation : int
            Sensor pixels per preview pixel along each axis, one of
            :data:`vsrlib.common.optics.PREVIEW_DECIMATIONS` (2, 4, 8, 16); anything
            else raises ValueError.

        Returns
        -------
        (512 // decimation, 512 // decimation) float ndarray
            Grey levels 0..255 (not rounded to 8 bits).
        """
