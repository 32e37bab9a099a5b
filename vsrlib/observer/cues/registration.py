"""Registration of the image centres by normalised cross-correlation over vergence steps.

"It is a fundamental problem, however, to verify that both cameras are in fact aimed at
the same 3D scene location. A common approach to this problem is to vary the vergence
angles so that the two images match, or are in registration near their centers"
(Section 2.2.2); after the focus and vergence ranges agree, "the vergence angle is varied
slightly in search of a maximum in a normalized cross-correlation criterion function"
(Section 5, step 2.3). :func:`register_vergence` does that in whole motor steps of the
symmetric vergence, comparing the 48 x 48 centre windows (:data:`NCC_WINDOW_PX`, as the
focus window, Section 6.3) by :func:`ncc_score`.

The NCC curve over whole vergence steps is sampled 2.8 px of disparity apart at 105 mm
(each image moves 1.42 px per step), so :func:`register_vergence` also reports a sub-step
vergence from a parabola through the curve's peak and its two neighbours; the fixation
point is the point of vergence of that refined angle (the motors stay at the best whole
step). Both are recorded, so the quantisation can be measured.

This module is observer code: it sees only the windows a head device grabs.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2.2, 4.2.2, 5 (step 2.3)
   and 6.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vsrlib.common.head import VERGENCE_LIMIT_RAD, VERGENCE_STEP_RAD
from vsrlib.common.optics import SENSOR_PX, centre_window
from vsrlib.common.validate import check_number

__all__ = ["NCC_WINDOW_PX", "ncc_score", "NCCCurve", "ncc_window", "register_vergence"]

NCC_WINDOW_PX = 48
"""Side of the centre windows compared by NCC (px), as the focus window (6.3)."""
_MIN_NCC_WINDOW_PX = 8
"""Smallest centre window (px) worth correlating."""
_MAX_VERGENCE_STEP = int(round(VERGENCE_LIMIT_RAD / VERGENCE_STEP_RAD))
"""The vergence motor's travel, 0..15 deg inward, in whole steps."""


def ncc_score(left, right, *, method: str = "ccoeff") -> float:
    """Normalised cross-correlation of two equal-size windows (Section 2.2.2).

    Parameters
    ----------
    left, right : (h, w) ndarray, grey levels
    method : {'ccoeff', 'ccorr'}
        ``'ccoeff'``: zero-mean NCC (OpenCV ``TM_CCOEFF_NORMED``), in [-1, 1],
        insensitive to a brightness offset; ``'ccorr'``: the paper's criterion
        ``d^2`` without mean removal (``TM_CCORR_NORMED``, squared as printed is the
        same maximiser), in [0, 1].

    Returns
    -------
    score : float
    """
    left = np.asarray(left, dtype=np.float32)
    right = np.asarray(right, dtype=np.float32)
    if left.ndim != 2 or left.shape != right.shape:
        raise ValueError(f"NCC needs two 2-D windows of the same shape, got {left.shape} and {right.shape}")
    if method not in ("ccoeff", "ccorr"):
        raise ValueError(f"method must be 'ccoeff' or 'ccorr', got {method!r}")
    flag = cv2.TM_CCOEFF_NORMED if method == "ccoeff" else cv2.TM_CCORR_NORMED
    return float(cv2.matchTemplate(right, left, flag)[0, 0])


@dataclass
class NCCCurve:
    """NCC of the image centres against the (symmetric) vergence (Section 2.2.2).

    Attributes
    ----------
    vergence_rad : (n,) ndarray, rad
        Per-camera inward vergence of each sample (whole motor steps).
    score : (n,) ndarray
        NCC of the centre windows at that vergence.
    best_index : int
    best_vergence_rad : float, rad
        Vergence of the best sample; the motors are left here.
    refined_vergence_rad : float, rad
        Sub-step vergence at the vertex of the parabola through the best sample and
        its neighbours (equal to ``best_vergence_rad`` at an end of the curve).
    method : str
    window : tuple
        (row, col, height, width) of the compared windows.
    frames : int
        Frames grabbed for the curve.
    """

    vergence_rad: np.ndarray
    score: np.ndarray
    best_index: int
    best_vergence_rad: float
    refined_vergence_rad: float
    method: str = "ccoeff"
    window: tuple = ()
    frames: int = 0

    @property
    def best_score(self) -> float:
        return float(self.score[self.best_index])

    @property
    def peak_interior(self) -> bool:
        """True when the maximum is not at an end of the sampled range."""
        return 0 < self.best_index < len(self.score) - 1

    def to_dict(self) -> dict:
        return {"vergence_rad": [float(v) for v in self.vergence_rad], "score": [float(s) for s in self.score],
                "best_index": int(self.best_index), "best_vergence_rad": float(self.best_vergence_rad),
                "refined_vergence_rad": float(self.refined_vergence_rad), "method": self.method,
                "window": [int(w) for w in self.window], "frames": int(self.frames)}

    @classmethod
    def from_dict(cls, data: dict) -> "NCCCurve":
        return cls(np.asarray(data["vergence_rad"], float), np.asarray(data["score"], float),
                   int(data["best_index"]), float(data["best_vergence_rad"]),
                   float(data["refined_vergence_rad"]), data.get("method", "ccoeff"),
                   tuple(data.get("window", ())), int(data.get("frames", 0)))


def ncc_window(name: str, size) -> tuple:
    """The centre window (row, col, height, width) of side ``size`` (an integer 8..512 px) compared by NCC.

    ``name`` is the argument's name, for the message.
    """
    size = check_number(name, size, integer=True, lo=_MIN_NCC_WINDOW_PX, hi=SENSOR_PX)
    return centre_window(size)


def register_vergence(device, *, half_range_steps: int = 8, window_px: int = NCC_WINDOW_PX,
                      method: str = "ccoeff", max_extensions: int = 2) -> NCCCurve:
    """Vary the symmetric vergence in motor steps and keep the best NCC of the centres.

    Starting from the device's current vergence (the mean of the two cameras', rounded
    to a step), both cameras are verged to each whole step in
    ``v0 - half_range_steps .. v0 + half_range_steps``; at each the ``window_px``
    square centre windows of both images are grabbed and compared by
    :func:`ncc_score`. If the maximum lies at an end of the range, the range is
    extended by ``half_range_steps`` on that side (at most ``max_extensions`` times).
    The motors are left at the best step.

    Parameters
    ----------
    device : HeadDevice
        The observer's head (``move``, ``grab``, ``state``).
    half_range_steps : int
        Steps searched on each side (default 8: +-6 cm at 2.5 m, about three times
        the spread of a focus range at 105 mm, which set the starting vergence).
    window_px : int
        Side of the centre windows (px).
    method : {'ccoeff', 'ccorr'}
        See :func:`ncc_score`.
    max_extensions : int

    Returns
    -------
    curve : NCCCurve
        Sorted by vergence; ``refined_vergence_rad`` is the parabola vertex through the
        best sample and its neighbours (sub-step), clipped to +-half a step.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 2.2.2 and 5 (step 2.3), 6.3.
    """
    half_range_steps = check_number("half_range_steps", half_range_steps, integer=True, lo=1, hi=200)
    max_extensions = check_number("max_extensions", max_extensions, integer=True, lo=0, hi=20)
    window = ncc_window("window_px", window_px)
    if method not in ("ccoeff", "ccorr"):
        raise ValueError(f"method must be 'ccoeff' or 'ccorr', got {method!r}")
    state = device.state
    v0 = int(round((state.vergence_left_steps + state.vergence_right_steps) / 2.0))
    frames0 = device.frames_grabbed
    scores: dict[int, float] = {}
    lo, hi = v0 - half_range_steps, v0 + half_range_steps
    _sample_ncc(device, scores, range(lo, hi + 1), window=window, method=method)
    for _ in range(max_extensions):
        best = max(scores, key=scores.get)
        if best == min(scores) and best > 0:
            lo -= half_range_steps
            _sample_ncc(device, scores, range(lo, best), window=window, method=method)
        elif best == max(scores) and best < _MAX_VERGENCE_STEP:
            hi += half_range_steps
            _sample_ncc(device, scores, range(best + 1, hi + 1), window=window, method=method)
        else:
            break
    steps = np.array(sorted(scores))
    score = np.array([scores[s] for s in steps])
    i = int(np.argmax(score))
    device.move(vergence=float(steps[i]) * VERGENCE_STEP_RAD)
    return NCCCurve(vergence_rad=steps * VERGENCE_STEP_RAD, score=score, best_index=i,
                    best_vergence_rad=float(steps[i]) * VERGENCE_STEP_RAD,
                    refined_vergence_rad=_refined_step(steps, score, i) * VERGENCE_STEP_RAD, method=method,
                    window=window, frames=device.frames_grabbed - frames0)


def _sample_ncc(device, scores: dict, steps, *, window: tuple, method: str) -> None:
    """Verge both cameras to each whole step not yet in ``scores`` (within travel) and score its centres."""
    for s in steps:
        if s in scores or not 0 <= s <= _MAX_VERGENCE_STEP:
            continue
        device.move(vergence=s * VERGENCE_STEP_RAD)
        left, right = device.grab("left", window), device.grab("right", window)
        scores[s] = ncc_score(left, right, method=method)


def _refined_step(steps: np.ndarray, score: np.ndarray, i: int) -> float:
    """Sub-step vergence (steps): the vertex of the parabola through sample ``i`` and its two
    neighbours, clipped to +-half a step; the sample's own step at an end or across a gap."""
    refined = float(steps[i])
    if 0 < i < len(steps) - 1 and steps[i + 1] - steps[i - 1] == 2:
        y0, y1, y2 = score[i - 1], score[i], score[i + 1]
        curvature = y0 - 2 * y1 + y2
        if curvature < 0:
            refined += float(np.clip(0.5 * (y0 - y2) / curvature, -0.5, 0.5))
    return refined
