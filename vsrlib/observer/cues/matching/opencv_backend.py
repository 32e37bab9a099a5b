"""The default backend of the seeded matcher: StereoSGBM per constant-prior rectangle.

OpenCV's StereoSGBM runs once per rectangle of constant rounded prior (a focus-grid
prior gives at most one per grid cell), with the right image shifted so that SGBM's
disparity range is the rectangle's window (rounded up to a multiple of 16
disparities). Disparities outside each pixel's window are never accepted (the
window-edge test (i) of the numpy backend, :mod:`vsrlib.observer.cues.matching.sgm`;
SGBM's own uniqueness and left-right tests stand for (ii) and (iv)), and the evidence
test (iii) runs on a lattice: census costs (the same ``block_size`` census on the same
``presmooth_sigma`` smoothing) only at every ``evidence_stride``-th pixel of every
``evidence_stride``-th row, at the chosen disparity and over the whole window, box sums
of about ``evidence_window`` px on the lattice, each pixel taking its lattice point's
decision.

Differences from the numpy test: SGBM's choice is sub-pixel and made on its own
(Birchfield-Tomasi) costs, so the census cost is taken at the better of the two integer
disparities bracketing it (at the nearest one alone correct Motorcycle regions score
0.45 to 0.5 and the test removed 1.4% of good pixels there); only pixels SGBM kept
enter the sums (the numpy test sums over every matched pixel); and the decision is made
on 4 x 4 px blocks. With it, the lab pair seeded with a frontal plane at 2.9 m gives
1.0% of the image valid, 0.15% of that grossly wrong (without it: 38% valid, 93% of it
wrong; numpy backend: 0.7%, none wrong).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
       focus, camera vergence, and stereo", ICCV 1988, Section 5 step 3 and Figure 11.
.. [2] H. Hirschmuller, "Stereo processing by semiglobal matching and mutual
       information", IEEE TPAMI 30(2):328-341, 2008.
"""

from __future__ import annotations

import cv2
import numpy as np

from vsrlib.observer.cues.matching.census import census_rows
from vsrlib.observer.cues.matching.result import MatchResult

__all__ = ["constant_prior_rectangles", "evidence_on_lattice", "match_opencv"]


def constant_prior_rectangles(rounded, active) -> list:
    """Split the image into rectangles of one rounded prior.

    Bands are runs of rows whose rounded prior rows (with inactive pixels
    marked) are identical; within a band, runs of columns of one value.
    Rectangles of the same columns and prior in consecutive bands are then
    merged (fewer, taller StereoSGBM calls, less margin).  A focus-grid prior
    gives at most one rectangle per grid cell.

    Parameters
    ----------
    rounded : (H, W) int ndarray, px
        Rounded prior disparity.
    active : (H, W) bool ndarray
        Pixels to cover.

    Returns
    -------
    list of (r0, r1, c0, c1, p)
        Rows ``r0 .. r1 - 1`` and columns ``c0 .. c1 - 1`` of prior ``p`` px, sorted.
    """
    height, width = rounded.shape
    marked = np.where(active, rounded, np.iinfo(rounded.dtype).min)
    row_change = np.flatnonzero(np.any(marked[1:] != marked[:-1], axis=1)) + 1
    bands = np.r_[0, row_change, height]
    open_rects = {}  # (c0, c1, p) -> [r0, r1] of the rectangle ending at the current band
    rectangles = []
    for r0, r1 in zip(bands[:-1], bands[1:]):
        line = marked[r0]
        cuts = np.r_[0, np.flatnonzero(line[1:] != line[:-1]) + 1, width]
        current = {}
        for c0, c1 in zip(cuts[:-1], cuts[1:]):
            if active[r0, c0]:
                key = (int(c0), int(c1), int(line[c0]))
                rows = open_rects.pop(key, None)
                current[key] = [rows[0] if rows is not None else int(r0), int(r1)]
        rectangles.extend((rows[0], rows[1], *key) for key, rows in open_rects.items())
        open_rects = current
    rectangles.extend((rows[0], rows[1], *key) for key, rows in open_rects.items())
    return sorted((r0, r1, c0, c1, p) for r0, r1, c0, c1, p in rectangles)


# --------------------------------------------------------------------------
# the evidence test on a lattice


def _lattice_hamming(census_left, census_right, flat_index, buffer):
    """Census Hamming distance of each lattice point to the right pixels ``flat_index``."""
    total = np.zeros(flat_index.shape, dtype=np.uint16)
    for word_left, word_right in zip(census_left, census_right):
        word_right.take(flat_index, out=buffer)
        np.bitwise_xor(buffer, word_left, out=buffer)
        total += np.bitwise_count(buffer)
    return total


def _lattice_to_pixels(passed, stride, shape):
    """Each pixel takes its lattice point's decision, (H, W) bool."""
    height, width = shape
    n_rows, n_cols = passed.shape
    row_repeats = np.full(n_rows, stride)
    row_repeats[-1] = height - (n_rows - 1) * stride
    col_repeats = np.full(n_cols, stride)
    col_repeats[-1] = width - (n_cols - 1) * stride
    return np.repeat(np.repeat(passed, row_repeats, axis=0), col_repeats, axis=1)


def evidence_on_lattice(left, right, disparity, searched_min, searched_max, *, block_size,
                        presmooth_sigma, evidence_window, max_cost_ratio, stride) -> np.ndarray:
    """Evidence test (iii) of the numpy backend, on a lattice of stride ``stride`` px.

    Lattice point ``(i, j)`` is the pixel ``(i stride + stride // 2, j stride
    + stride // 2)`` and stands for the pixels ``[i stride, (i + 1) stride) x
    [j stride, (j + 1) stride)`` (the last row and column of points also for
    the few pixels beyond).  Where it has a finite ``disparity`` ``d``, its
    census Hamming cost is taken at the better of the integer disparities
    ``floor(d)`` and ``ceil(d)`` that bracket the sub-pixel estimate, and
    its mean cost over the whole window ``searched_min .. searched_max``;
    both are summed over a box of about ``evidence_window`` px (the odd
    number of points nearest ``evidence_window / stride``), and the point
    passes if the first sum is below ``max_cost_ratio`` times the second.

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        The pair.
    disparity : (H, W) float32 ndarray, px
        StereoSGBM's accepted disparities; NaN elsewhere.
    searched_min, searched_max : (H, W) int32 ndarray, px
        Each pixel's window.
    block_size : int, px
        Census window side (odd).
    presmooth_sigma : float, px
        Gaussian smoothing before the census (0: none).
    evidence_window : int, px
        Side of the box the costs are summed over.
    max_cost_ratio : float
        The threshold of the ratio of the two sums.
    stride : int, px
        Lattice stride.

    Returns
    -------
    (H, W) bool ndarray
        Each pixel the decision of its lattice point.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 6.3 and Figure 11 (a wrong
           prior must give no disparity rather than a wrong one).
    """
    width = left.shape[1]
    lattice = (slice(stride // 2, None, stride), slice(stride // 2, None, stride))
    chosen = disparity[lattice]
    picked = ~np.isnan(chosen)
    n_rows, n_cols = chosen.shape
    rows = np.arange(n_rows) * stride + stride // 2
    cols = np.arange(n_cols) * stride + stride // 2
    if presmooth_sigma > 0:
        # 1/16 grey level fixed point: OpenCV compares int16 twice as fast as float32
        left = cv2.GaussianBlur(left.astype(np.int16) << 4, (0, 0), presmooth_sigma)
        right = cv2.GaussianBlur(right.astype(np.int16) << 4, (0, 0), presmooth_sigma)
    census_left = census_rows(left, block_size, rows, col_step=stride)  # (R, C) each
    census_right = [word.reshape(-1) for word in census_rows(right, block_size, rows)]  # (R W,)
    low = np.where(picked, searched_min[lattice], 0)
    span = np.where(picked, searched_max[lattice] - low, -1)
    # flat index of the right pixel (row, col - low), the window's low end;
    # every index read below lies in its own row (the windows are clipped)
    start = (np.arange(n_rows)[:, None] * width + cols[None, :]) - low
    buffer = np.empty(picked.shape, dtype=np.uint64)

    def hamming(flat_index):
        return _lattice_hamming(census_left, census_right, flat_index, buffer)

    estimate = np.where(picked, chosen, low)
    chosen_cost = np.minimum(hamming(start + low - np.floor(estimate).astype(np.int64)),
                             hamming(start + low - np.ceil(estimate).astype(np.int64)))
    chosen_cost[~picked] = 0
    window_sum = np.zeros(picked.shape, dtype=np.uint16)  # at most 31 x 224 bits
    full_span = int(span[picked].min()) if picked.any() else 0
    for k in range(int(span.max()) + 1):
        cost = hamming(start - k)
        if k > full_span:
            cost[k > span] = 0
        window_sum += cost
    window_mean = np.where(picked, window_sum / np.maximum(span + 1, 1).astype(np.float32), 0)
    window_mean = window_mean.astype(np.float32)
    chosen_cost = chosen_cost.astype(np.float32)
    side = 2 * int(round((evidence_window / stride - 1) / 2)) + 1
    box = (side, side)
    chosen_sum = cv2.boxFilter(chosen_cost, -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
    mean_sum = cv2.boxFilter(window_mean, -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
    return _lattice_to_pixels(chosen_sum < max_cost_ratio * mean_sum, stride, left.shape)


# --------------------------------------------------------------------------
# StereoSGBM per rectangle


def _as_uint8(left, right):
    """The pair as uint8 (rounded and clipped to 0..255 unless both are uint8 already)."""
    left = np.asarray(left)
    right = np.asarray(right)
    if left.dtype != np.uint8 or right.dtype != np.uint8:
        left = np.clip(np.rint(left), 0, 255).astype(np.uint8)
        right = np.clip(np.rint(right), 0, 255).astype(np.uint8)
    return left, right


def _searchable_rectangles(rounded, allowed, half_width):
    """Rectangles of allowed pixels and one prior, trimmed to the columns whose clipped
    window ``0 .. col`` is not empty (``p - half_width <= col``, ``p + half_width >= 0``)."""
    return [(r0, r1, max(c0, p - half_width), c1, p)
            for r0, r1, c0, c1, p in constant_prior_rectangles(rounded, allowed)
            if p + half_width >= 0 and max(c0, p - half_width) < c1]


def _stereo_sgbm(n_disp, block_size, uniqueness, lr_tolerance):
    """StereoSGBM over disparities ``0 .. n_disp - 1`` with OpenCV's recommended penalties."""
    return cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=n_disp, blockSize=block_size,
        P1=8 * block_size * block_size, P2=32 * block_size * block_size,
        disp12MaxDiff=max(int(np.ceil(lr_tolerance)), 0),
        uniquenessRatio=int(round(100 * uniqueness)), speckleWindowSize=0, speckleRange=0)


def _accepted_disparities(fixed_point, p, c0, c1, *, half_width, subpixel):
    """StereoSGBM's 4-fractional-bit output of one rectangle as disparities (px), NaN where rejected.

    The window per column is clipped so that the right pixel ``(r, c - d)`` exists;
    accepted: ``lowest + 0.5`` (0 where clipped at 0) .. ``highest - 0.5``, tested on
    the fixed-point output relative to ``d0 = p - half_width``.  Returns the
    disparities (rows, cols) float32, ``lowest`` (int) and ``highest`` (cols,) px.
    """
    d0 = p - half_width
    lowest = max(p - half_width, 0)
    highest = np.minimum(p + half_width, np.arange(c0, c1))
    if subpixel:
        low16 = 16 * (lowest - d0) + 8 if lowest > 0 else max(-16 * d0, 0)
        high16 = 16 * (highest - d0) - 8
        if highest[0] == highest[-1]:
            high16 = int(high16[0])
        ok = (fixed_point >= low16) & (fixed_point <= high16)
        values = fixed_point * np.float32(1 / 16) + np.float32(d0)
    else:
        values = np.rint(fixed_point * np.float32(1 / 16)) + np.float32(d0)
        ok = ((fixed_point >= 0) & (values >= (lowest + 0.5 if lowest > 0 else 0.0))
              & (values <= highest - 0.5))
    return np.where(ok, values, np.float32(np.nan)), lowest, highest


def _empty_maps(shape):
    """Disparity (NaN) and the searched and computed windows (-1) of an unmatched image."""
    maps = {name: np.full(shape, -1, dtype=np.int32)
            for name in ("searched_min", "searched_max", "computed_min", "computed_max")}
    return np.full(shape, np.nan, dtype=np.float32), maps


def match_opencv(left, right, rounded, allowed, *, half_width, block_size, margin,
                 uniqueness, lr_tolerance, subpixel, census_block_size, presmooth_sigma,
                 max_cost_ratio, evidence_window, evidence_stride) -> MatchResult:
    """StereoSGBM restricted to the seeded windows, one call per constant-prior rectangle.

    For a rectangle of rounded prior ``p`` the right image is shifted by
    ``d0 = p - half_width`` columns, so that StereoSGBM's disparities
    ``0 .. n - 1`` (``n`` = ``2 half_width + 1`` rounded up to 16) are the
    absolute disparities ``d0 .. d0 + n - 1``; ``n`` columns are added on the
    left of each crop because StereoSGBM leaves its first ``n`` columns
    without a disparity (and computes no cost there), and ``margin`` rows
    and columns round it.  Images are padded by edge replication; any
    disparity whose right pixel falls off the image, or outside
    ``lowest + 0.5 .. highest - 0.5`` (the window, less its edges, as test
    (i) of the numpy backend; down to 0 where the window is clipped at 0),
    is rejected.  Then the evidence test (iii) runs on a lattice
    (:func:`evidence_on_lattice`) unless ``max_cost_ratio`` is None.

    The options are those of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`,
    already checked (``block_size`` is its ``sgbm_block_size``, ``margin`` its
    ``sgbm_margin``, ``census_block_size`` its ``block_size``).  ``rounded`` (H, W)
    int32 px is the rounded prior, ``allowed`` (H, W) bool the pixels to match.

    Cost: one call per rectangle; time scales as the sum over rectangles of
    ``(h + 2 margin) (w + 2 margin) n`` cost evaluations, independent of
    the scene's disparity range, plus ``H W (2 half_width + 1) / stride^2``
    census Hamming distances for the evidence test.  A prior that is not
    piecewise constant gives one rectangle per run of equal values, which
    is correct but slow.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3.
    .. [2] H. Hirschmuller, IEEE TPAMI 30(2), 2008 (StereoSGBM's method).
    """
    left, right = _as_uint8(left, right)
    height, width = left.shape
    n_disp = 16 * int(np.ceil((2 * half_width + 1) / 16))
    rectangles = _searchable_rectangles(rounded, allowed, half_width)
    reach = max((abs(p) for *_, p in rectangles), default=0) + half_width
    pad = n_disp + margin + reach + 1 + block_size
    left_p = cv2.copyMakeBorder(left, 0, 0, pad, pad, cv2.BORDER_REPLICATE)
    right_p = cv2.copyMakeBorder(right, 0, 0, pad, pad, cv2.BORDER_REPLICATE)
    matcher = _stereo_sgbm(n_disp, block_size, uniqueness, lr_tolerance)
    disparity, maps = _empty_maps((height, width))
    evaluations = 0
    for r0, r1, c0, c1, p in rectangles:
        d0 = p - half_width
        top, bottom = max(r0 - margin, 0), min(r1 + margin, height)
        x0, x1 = c0 - margin - n_disp, min(c1 + margin, width)
        # StereoSGBM needs more than n_disp + block_size // 2 columns: a narrow rectangle at the
        # image's right edge (a verged pair's) takes more columns on its left
        x0 = min(x0, x1 - n_disp - block_size // 2 - 1)
        fixed_point = matcher.compute(left_p[top:bottom, x0 + pad:x1 + pad],
                                      right_p[top:bottom, x0 - d0 + pad:x1 - d0 + pad])
        fixed_point = fixed_point[r0 - top:r1 - top, c0 - x0:c1 - x0]
        # StereoSGBM computes costs only from column n_disp on (the padding has none)
        evaluations += (bottom - top) * max(x1 - x0 - n_disp, 0) * n_disp
        values, lowest, highest = _accepted_disparities(fixed_point, p, c0, c1, half_width=half_width,
                                                        subpixel=subpixel)
        disparity[r0:r1, c0:c1] = values
        maps["searched_min"][r0:r1, c0:c1] = lowest
        maps["searched_max"][r0:r1, c0:c1] = highest
        maps["computed_min"][r0:r1, c0:c1] = d0
        maps["computed_max"][r0:r1, c0:c1] = d0 + n_disp - 1
    valid = ~np.isnan(disparity)
    if max_cost_ratio is not None and valid.any():
        valid &= evidence_on_lattice(left, right, disparity, maps["searched_min"], maps["searched_max"],
                                     block_size=census_block_size, presmooth_sigma=presmooth_sigma,
                                     evidence_window=evidence_window, max_cost_ratio=max_cost_ratio,
                                     stride=evidence_stride)
        disparity[~valid] = np.nan
    return MatchResult(disparity=disparity, valid=valid, cost=np.full((height, width), np.nan, dtype=np.float32),
                       evaluations=int(evaluations), backend="opencv", **maps)
