"""Fixation nearer than the lenses focus: the left image centre ranged by stereo, then vergence.

The focus motor reaches about 1 m at every focal length (the datasheet's nearest focus), so a
surface nearer than that has no criterion peak: the criterion rises to the nearest step and
stops there (:func:`nearer_than_focus`). Exploratory fixation (Section 5, step 2) then has no
range to aim at, and the near_objects scene's boxes at 0.8 m are never fixated. Vergence
itself does not need focus (Section 2.2.1): the paper's future work lets the cues stand in
for each other. So:

1. :func:`range_left_centre` grabs one pair at the shortest focal length (17.5 mm, where a
   surface at 0.8 m blurs by about 2 px at f/2.8 with the lens focused at 1 m, against
   about 85 px at 105 mm: :func:`vsrlib.common.optics.blur_diameter_px`), finds the left
   centre window in the right image by NCC along the rows about the centre (OpenCV
   ``matchTemplate``) and triangulates the two rays: the point on the left optical axis;
2. :mod:`vsrlib.observer.fixate.fixation` aims both cameras at that point and registers
   the centres by NCC over vergence steps at 17.5 mm, as step 2.3 does at 105 mm.

This module is observer code: it sees the images a head device grabs, the motor positions
and the head's datasheet geometry.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2.1, 2.2.2, 5 (step 2) and 6.2.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vsrlib.common.head import FOCUS_STEPS, ZOOM_MIN_M, camera2home
from vsrlib.common.optics import PRINCIPAL_POINT, SENSOR_PX, focal_length_px
from vsrlib.common.validate import check_number

__all__ = ["NEAR_ZOOM_M", "ROW_SLACK_PX", "MIN_MARGIN", "CentreMatch", "nearer_than_focus", "triangulate_rays",
           "range_left_centre"]

NEAR_ZOOM_M = ZOOM_MIN_M
"""Focal length (m) at which a surface nearer than the focus reaches is ranged and fixated:
the shortest, for the widest depth of field (the lenses stay focused at their nearest)."""
ROW_SLACK_PX = 6
"""Rows (px) searched above and below the centre row in the right image: symmetric vergence
keeps corresponding points within a pixel or two of the same row near the centre."""
MIN_MARGIN = 0.1
"""Least lead of the best NCC over the best one more than a window's half-width away: a
repeated texture that matches twice is no range."""


@dataclass(frozen=True)
class CentreMatch:
    """The left image centre found in the right image, and the point it locates.

    Attributes
    ----------
    point_home : (3,) ndarray or None, m
        The point on the left optical axis nearest the right ray; None when no match.
    range_m : float, m
        Its distance from the left optic point along the axis (NaN when no match).
    score : float
        Best NCC (-1..1).
    margin : float
        Its lead over the best NCC more than half a window away.
    right_pixel : (float, float)
        (column, row) of the match's centre in the right image (sub-pixel along the row).
    frames : int
        Frames grabbed (2).
    reason : str
        Why there is no point ('' when there is).
    """

    point_home: np.ndarray | None
    range_m: float
    score: float
    margin: float
    right_pixel: tuple
    frames: int
    reason: str = ""


def nearer_than_focus(result, *, min_prominence: float = 0.2) -> bool:
    """Whether a focus search's criterion rose to the nearest focus step without a peak.

    Parameters
    ----------
    result : FocusResult
        A search of :func:`vsrlib.observer.cues.focus_search.search_focus`.
    min_prominence : float
        Least ``1 - min / max`` of the coarse samples: a flat criterion (a blank surface)
        says nothing about the range.

    Returns
    -------
    bool
        True when no peak was found, the coarse level's largest sample is its nearest step
        (``FOCUS_STEPS``) and the coarse samples rise by at least ``min_prominence``.
    """
    if result.found or not result.levels:
        return False
    first = result.samples[:len(result.levels[0])]  # the coarse level, grabbed first at one aperture
    coarse = [int(s) for s, _ in first]
    if len(coarse) < 3 or max(coarse) != FOCUS_STEPS:
        return False
    v = np.array([value for _, value in first], float)
    if not np.all(np.isfinite(v)) or v.max() <= 0:
        return False
    return int(np.argmax(v)) == int(np.argmax(coarse)) and 1.0 - v.min() / v.max() >= min_prominence


def triangulate_rays(origin_a, direction_a, origin_b, direction_b) -> tuple[float, float, float]:
    """Closest approach of two rays ``o + t d``: (t along a, t along b, gap m); NaN if parallel."""
    oa, da, ob, db = (np.asarray(x, float) for x in (origin_a, direction_a, origin_b, direction_b))
    da, db = da / np.linalg.norm(da), db / np.linalg.norm(db)
    w = oa - ob
    b = float(da @ db)
    denom = 1.0 - b * b
    if denom < 1e-12:
        return float("nan"), float("nan"), float("nan")
    d, e = float(da @ w), float(db @ w)
    ta = (b * e - d) / denom
    tb = (e - b * d) / denom
    gap = float(np.linalg.norm((oa + ta * da) - (ob + tb * db)))
    return float(ta), float(tb), gap


def _best_and_margin(scores: np.ndarray, half_px: int) -> tuple[int, int, float, float]:
    """Row, column, value of the best NCC, and its lead over the best ``half_px`` columns away."""
    r, c = np.unravel_index(int(np.argmax(scores)), scores.shape)
    best = float(scores[r, c])
    others = scores.copy()
    others[:, max(c - half_px, 0):c + half_px + 1] = -1.0
    return int(r), int(c), best, best - float(others.max())


def _subpixel(row: np.ndarray, c: int) -> float:
    """The parabola vertex through a row's maximum and its neighbours (the column itself at an end)."""
    if c <= 0 or c >= row.size - 1:
        return float(c)
    a, b, d = row[c - 1], row[c], row[c + 1]
    den = a - 2.0 * b + d
    return float(c) if den >= 0 else float(c) + 0.5 * (a - d) / den


def range_left_centre(device, *, window_px: int = 48, min_score: float = 0.5,
                      min_margin: float = MIN_MARGIN) -> CentreMatch:
    """Range the left image centre by stereo on one pair grabbed at the current pose.

    The left centre ``window_px`` square is searched for in the right image, over every
    column and ``ROW_SLACK_PX`` rows about the centre row, by zero-mean NCC; the ray
    through the match's centre is triangulated with the left optical axis.

    Parameters
    ----------
    device : HeadDevice
        The head, already at the zoom and focus wanted (see :data:`NEAR_ZOOM_M`).
    window_px : int, px
        Side of the centre window.
    min_score : float
        Least NCC of a match.
    min_margin : float
        Least lead of the best NCC over any other more than half a window away.

    Returns
    -------
    CentreMatch
        ``point_home`` None (and ``reason``) when the best NCC is below ``min_score``,
        not clearly the best, or the rays meet behind the cameras.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 2.2.1 (the point of vergence is two rays'
       intersection) and 2.2.2 (registration by normalised cross-correlation).
    """
    window_px = check_number("window_px", window_px, integer=True, lo=8, hi=SENSOR_PX // 2)
    check_number("min_score", min_score, lo=-1.0, hi=1.0)
    check_number("min_margin", min_margin, lo=0.0, hi=2.0)
    frames0 = device.frames_grabbed
    left, right = device.grab_pair()
    state = device.state
    r0 = (SENSOR_PX - window_px) // 2
    template = np.ascontiguousarray(left[r0:r0 + window_px, r0:r0 + window_px], np.float32)
    lo, hi = max(r0 - ROW_SLACK_PX, 0), min(r0 + window_px + ROW_SLACK_PX, SENSOR_PX)
    strip = np.ascontiguousarray(right[lo:hi], np.float32)
    scores = cv2.matchTemplate(strip, template, cv2.TM_CCOEFF_NORMED)
    r, c, best, margin = _best_and_margin(scores, window_px // 2)
    col = _subpixel(scores[r], c) + (window_px - 1) / 2.0
    row = lo + r + (window_px - 1) / 2.0
    frames = device.frames_grabbed - frames0

    def _none(reason):
        return CentreMatch(None, float("nan"), best, margin, (col, row), frames, reason)

    if not best >= min_score:
        return _none(f"the left centre has no match in the right image: best NCC {best:.3f} < {min_score}")
    if margin < min_margin:
        return _none(f"the left centre matches the right image in more than one place: NCC lead {margin:.3f} "
                     f"< {min_margin}")
    f_px = focal_length_px(state.zoom)
    L2home, R2home = camera2home(state, "left"), camera2home(state, "right")
    ray_right = np.array([(col - PRINCIPAL_POINT[0]) / f_px, (row - PRINCIPAL_POINT[1]) / f_px, 1.0])
    t_left, t_right, _ = triangulate_rays(L2home[:3, 3], L2home[:3, 2], R2home[:3, 3], R2home[:3, :3] @ ray_right)
    if not (np.isfinite(t_left) and t_left > 0 and t_right > 0):
        return _none("the left centre's rays do not meet in front of the cameras")
    P = L2home[:3, 3] + t_left * L2home[:3, 2]
    return CentreMatch(P, float(t_left), best, margin, (col, row), frames)
