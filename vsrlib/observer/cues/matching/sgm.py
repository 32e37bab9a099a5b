"""The numpy backend of the seeded matcher: census costs, semi-global aggregation, rejection.

*Search windows.*  At pixel ``(r, c)`` with rounded prior ``p`` costs are computed
only for the integer disparities ``p - h .. p + h`` (clipped to ``0 .. c``).  The cost
volume holds ``H * W * (2h + 1)`` entries, stored as ``(H, 2h + 3, W)`` int16 with the
label axis in the middle and two padding labels.  Label ``k`` at a pixel means the
absolute disparity ``p - h + k``, so the label axes of two neighbouring pixels are
offset by the difference of their rounded priors.

*Piecewise smoothness.*  Hoff & Ahuja [Hoff87] resolve ambiguities by requiring the
reconstructed surface to be piecewise smooth, fitting surface patches to candidate
matches.  Surface fitting needs candidate matches, a patch segmentation and an
iterative fit; its failure mode (a patch fitted to outliers) is hard to detect.
Semi-global matching (Hirschmuller 2008) expresses the same prior -- small disparity
changes cheap (``p1``), jumps (creases, occlusion edges) allowed but penalised
(``p2``) -- as a sum of 1-D dynamic programmes, is exact on each path, has no
iteration or segmentation, keeps the per-pixel cost curve (so uniqueness,
window-edge and left-right tests stay available to reject unreliable pixels), and
restricts naturally to the seeded windows.  The path recursion compares *absolute*
disparities: the predecessor's label axis is shifted by the integer difference of
the two priors, so a surface crossing a seed-cell boundary is not penalised.  The
recursion is vectorised across each image line; Python loops run only along the
path direction.

*Rejection.*  Winner-take-all on the aggregated cost with parabola sub-pixel
refinement, then a pixel is invalid if (i) its best disparity lies at an edge of its
search window (the true match is likely outside the window), (ii) the best
aggregated cost is not clearly below the best one at least two labels away
(uniqueness), (iii) over a neighbourhood, the census costs at the chosen disparities
are not clearly below the average candidate's (evidence: a window that misses the
true match offers only chance agreements, which SGM strings into smooth,
self-consistent but wrong surfaces that (i), (ii) and (iv) alone pass about half the
time), or (iv) the right-to-left match, searched over the same windows on the same
aggregated costs (Hirschmuller 2008, Section 3.5), disagrees by more than
``lr_tolerance``.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
       focus, camera vergence, and stereo", ICCV 1988, Section 5 step 3.
.. [2] W. Hoff and N. Ahuja, "Extracting surfaces from stereo images: an integrated
       approach", Proc. ICCV 1987, pp. 284-294 [Hoff87].
.. [3] H. Hirschmuller, "Stereo processing by semiglobal matching and mutual
       information", IEEE TPAMI 30(2):328-341, 2008.
"""

from __future__ import annotations

import cv2
import numpy as np

from vsrlib.observer.cues.matching.census import smoothed_census
from vsrlib.observer.cues.matching.result import MatchResult

__all__ = ["OUTSIDE", "MAX_P2", "aggregate", "match_numpy"]

# Costs and SGM path costs are int16 (half the memory traffic of float32, twice the
# SIMD width).
OUTSIDE = 4096
"""Cost of a label outside a pixel's search window: above any census cost plus penalty
sum that can win, and such that a path cost (<= OUTSIDE + p2 + census bits) cannot
overflow int16."""

MAX_P2 = 8192
"""Largest jump penalty ``p2`` (census bits) the int16 path costs allow."""


# --------------------------------------------------------------------------
# semi-global aggregation over per-pixel shifted label windows


def _cell_boundaries(base, active, steps, step, k_pad):
    """Where a path crosses a change of window origin, and which predecessor labels to read.

    Returns ``(path_i, col_i, shift_index, splits)``: for each (line, path, column)
    whose predecessor is active with another ``base``, sorted by line, the path and
    column, the (K + 2,) predecessor labels holding the same absolute disparities as
    labels ``0 .. K + 1`` here (clipped onto the padding labels), and ``splits``
    (N + 1,) so that line ``n``'s entries are ``splits[n]:splits[n + 1]``.
    """
    n_lines, n_cols = base.shape
    n_paths = len(steps)
    # Per path: the predecessor's base and activity, for the whole image at once.
    pred_active = np.zeros((n_paths, n_lines, n_cols), dtype=bool)
    pred_base = np.zeros((n_paths, n_lines, n_cols), dtype=np.int64)
    src_n = slice(0, n_lines - 1) if step == 1 else slice(1, n_lines)
    dst_n = slice(1, n_lines) if step == 1 else slice(0, n_lines - 1)
    for i, dm in enumerate(steps):
        if dm == 0:
            src_m = dst_m = slice(None)
        elif dm == 1:
            src_m, dst_m = slice(0, n_cols - 1), slice(1, n_cols)
        else:
            src_m, dst_m = slice(1, n_cols), slice(0, n_cols - 1)
        pred_active[i, dst_n, dst_m] = active[src_n, src_m]
        pred_base[i, dst_n, dst_m] = base[src_n, src_m]
    # Label k here is label k + delta in the predecessor (same disparity).
    delta = np.where(pred_active & active[None], base[None] - pred_base, 0)
    del pred_active, pred_base
    line_i, path_i, col_i = np.nonzero(delta.transpose(1, 0, 2))  # sorted by line
    shift_index = np.clip(np.arange(k_pad)[None, :] + delta[path_i, line_i, col_i][:, None],
                          0, k_pad - 1)
    splits = np.searchsorted(line_i, np.arange(n_lines + 1))
    return path_i, col_i, shift_index, splits


def _shift_laterally(previous, steps, out):
    """Each path's previous line moved by its lateral step ``dm`` into ``out`` (P, K + 2, M).

    The column that enters from outside the image is all zero (inner labels), which
    restarts the path there.
    """
    for i, dm in enumerate(steps):
        if dm == 0:
            out[i] = previous[i]
        elif dm == 1:
            out[i, :, 1:] = previous[i, :, :-1]
            out[i, 1:-1, 0] = 0
        else:
            out[i, :, :-1] = previous[i, :, 1:]
            out[i, 1:-1, -1] = 0


def _cross_boundaries(predecessor, jump, p1, boundaries, n, out):
    """The transition costs of line ``n``'s seed-cell boundary pixels, written into ``out``.

    Compares absolute disparities by reading the predecessor's label axis shifted
    (the padding labels hold :data:`OUTSIDE`).
    """
    path_i, col_i, shift_index, splits = boundaries
    lo, hi = splits[n], splits[n + 1]
    if hi > lo:
        pi, ci = path_i[lo:hi], col_i[lo:hi]
        shifted = predecessor[pi[:, None], shift_index[lo:hi], ci[:, None]]
        sub = np.minimum(shifted[:, :-2], shifted[:, 2:])
        sub += p1
        np.minimum(sub, shifted[:, 1:-1], out=sub)
        np.minimum(sub, jump[pi, ci][:, None], out=sub)
        out[pi, :, ci] = sub


def _aggregate_family(cost, base, active, steps, order, p1, p2, out):
    """Accumulate SGM path costs for paths that advance along axis 0.

    ``cost`` is (N, K + 2, M) int16 (label axis in the middle so that
    reductions over labels and paths run over contiguous lines) with padding
    labels 0 and K + 1 set to :data:`OUTSIDE`; ``base`` (N, M) integer window
    origins (label k means disparity ``base + k``); ``active`` (N, M) bool.
    ``steps`` lists the lateral offsets ``dm`` of the paths run together:
    the predecessor of ``(n, m)`` is ``(n - s, m - dm)`` with ``s = +1`` for
    ``order='forward'`` and -1 for ``'backward'``.  Adds the path costs to
    ``out`` (N, K, M) float32.

    Path costs at inactive pixels are 0 for every label, which restarts a
    path (L = C) after it.  The padding labels hold :data:`OUTSIDE` throughout.
    This is the hot loop: one vectorised step per image line.
    """
    n_lines, k_pad, n_cols = cost.shape
    n_paths = len(steps)
    step = 1 if order == "forward" else -1
    boundaries = _cell_boundaries(base, active, steps, step, k_pad)
    active_i = active.astype(np.int16)[:, None, :]  # (N, 1, M)
    line_all_active = active.all(axis=1)
    straight_only = list(steps) == [0]

    previous = np.full((n_paths, k_pad, n_cols), OUTSIDE, dtype=np.int16)
    previous[:, 1:-1] = 0  # the first line starts every path
    current = previous.copy()
    predecessor = previous.copy()
    best = np.empty((n_paths, k_pad - 2, n_cols), dtype=np.int16)
    tmp = np.empty_like(best)
    p1 = np.int16(p1)
    p2 = np.int16(p2)

    line_order = range(n_lines) if step == 1 else range(n_lines - 1, -1, -1)
    for n in line_order:
        if straight_only:
            predecessor = previous  # only read below
        else:
            _shift_laterally(previous, steps, out=predecessor)
        pred_min = predecessor[:, 1:-1].min(axis=1)  # (P, M)
        jump = pred_min + p2
        # Same disparity, +-1 px, or any jump.
        np.minimum(predecessor[:, :-2], predecessor[:, 2:], out=tmp)
        tmp += p1
        np.minimum(tmp, predecessor[:, 1:-1], out=best)
        np.minimum(best, jump[:, None, :], out=best)
        _cross_boundaries(predecessor, jump, p1, boundaries, n, out=best)

        best -= pred_min[:, None, :]
        inner = current[:, 1:-1]
        np.add(best, cost[n, 1:-1][None], out=inner)
        if not line_all_active[n]:
            inner *= active_i[n]
        out[n] += inner.sum(axis=0, dtype=np.float32) if n_paths > 1 else inner[0]
        previous, current = current, previous


def aggregate(cost_padded, base, active, p1, p2, paths) -> np.ndarray:
    """Sum of the SGM path costs over 8 or 4 directions.

    Parameters
    ----------
    cost_padded : (H, K + 2, W) int16 ndarray, census bits
        Costs per label, padding labels 0 and K + 1 and labels outside a pixel's
        window at :data:`OUTSIDE`.
    base : (H, W) int ndarray, px
        Window origin: label ``k`` is disparity ``base + k``.
    active : (H, W) bool ndarray
        Pixels matched; a path restarts after an inactive pixel.
    p1, p2 : int, census bits
        Penalties for a 1 px change and for a larger jump.
    paths : {4, 8}
        Directions: horizontal and vertical, and with 8 the diagonals too.

    Returns
    -------
    (H, K, W) float32 ndarray
        Aggregated cost per pixel and label.

    References
    ----------
    .. [1] H. Hirschmuller, IEEE TPAMI 30(2), 2008, Section 3.3.
    .. [2] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3 (piecewise
           smooth surfaces, after [Hoff87]).
    """
    height, k_pad, width = cost_padded.shape
    total = np.zeros((height, k_pad - 2, width), dtype=np.float32)
    vertical = [0] if paths == 4 else [-1, 0, 1]
    _aggregate_family(cost_padded, base, active, vertical, "forward",
                      p1, p2, total)
    _aggregate_family(cost_padded, base, active, vertical, "backward",
                      p1, p2, total)
    # Horizontal paths run along columns of the transposed volume.
    cost_t = np.ascontiguousarray(cost_padded.transpose(2, 1, 0))
    base_t = np.ascontiguousarray(base.T)
    active_t = np.ascontiguousarray(active.T)
    total_t = np.zeros((width, k_pad - 2, height), dtype=np.float32)
    _aggregate_family(cost_t, base_t, active_t, [0], "forward",
                      p1, p2, total_t)
    _aggregate_family(cost_t, base_t, active_t, [0], "backward",
                      p1, p2, total_t)
    total += total_t.transpose(2, 1, 0)
    return total


# --------------------------------------------------------------------------
# costs and rejection tests


def _matching_costs(census_left, census_right, base, active, n_labels):
    """Census Hamming costs inside the windows, (H, K + 2, W) int16.

    Labels 0 and K + 1 are padding; a label outside a pixel's window (or any
    label of an inactive pixel) holds :data:`OUTSIDE`.  Returns the volume and
    the number of (pixel, disparity) evaluations made.
    """
    height, width = base.shape
    cost = np.full((height, n_labels + 2, width), OUTSIDE, dtype=np.int16)
    flat_cost = cost.reshape(-1)
    pixels = np.flatnonzero(active)
    row, col = np.divmod(pixels, width)
    base_p = base.reshape(-1)[pixels]
    volume_start = row * ((n_labels + 2) * width) + col + width  # label 1
    # Pixels whose whole window lies inside the image need no per-label test.
    whole = (base_p >= 0) & (base_p + n_labels - 1 <= col)
    groups = [(pixels[whole], base_p[whole], volume_start[whole], None)]
    if not whole.all():
        part = ~whole
        groups.append((pixels[part], base_p[part], volume_start[part], col[part]))
    evaluations = 0
    for pix_g, base_g, start_g, col_g in groups:
        left_words = [word[pix_g] for word in census_left]
        for k in range(n_labels):
            match = pix_g - (base_g + k)  # flat index of (r, c - d)
            if col_g is None:
                sel, target = slice(None), start_g + k * width
            else:
                disparity = base_g + k
                sel = np.flatnonzero((disparity >= 0) & (disparity <= col_g))
                match, target = match[sel], start_g[sel] + k * width
            hamming = np.zeros(target.size, dtype=np.uint8)
            for word_left, word_right in zip(left_words, census_right):
                hamming += np.bitwise_count(word_left[sel] ^ word_right[match])
            flat_cost[target] = hamming
            evaluations += int(target.size)
    return cost, evaluations


def _runner_up(total, best_label):
    """Lowest cost at least two labels from the best, (H, W); inf if none."""
    n_labels = total.shape[1]
    masked = total.copy()
    for offset in (-1, 0, 1):
        label = np.clip(best_label + offset, 0, n_labels - 1)[:, None]
        np.put_along_axis(masked, label, np.inf, axis=1)
    return masked.min(axis=1)


def _right_to_left_labels(total, best_label, base, active, candidates):
    """Right-to-left winner for the match of each candidate left pixel.

    From the right pixel ``(r, c - d)`` matched by left pixel ``p = (r, c)``
    at label ``best``, search the disparities ``base(p) + k`` of p's window;
    disparity ``base(p) + k`` pairs that right pixel with the left pixel
    ``q = (r, c + k - best)``, whose aggregated cost is read at its own label
    ``base(p) + k - base(q)`` (Hirschmuller 2008, Section 3.5).  Returns
    the winning ``k`` per candidate (flat indices ``candidates``).
    """
    height, n_labels, width = total.shape
    # Window origins padded by n_labels columns on both sides; outside the
    # image and at inactive pixels a sentinel origin makes every label miss.
    sentinel = -(2 ** 40)
    padded_width = width + 2 * n_labels
    base_padded = np.full((height, padded_width), sentinel, dtype=np.int64)
    base_padded[:, n_labels:n_labels + width] = np.where(active, base, sentinel)
    base_flat = base_padded.reshape(-1)
    flat_total = total.reshape(-1)
    row, col = np.divmod(candidates, width)
    best = best_label.reshape(-1)[candidates]
    base_p = base.reshape(-1)[candidates]
    q_start = row * padded_width + col - best + n_labels  # padded q at k = 0
    col_start = col - best  # column of q at k = 0
    volume_row = row * (n_labels * width)
    right_cost = np.full(candidates.size, np.inf, dtype=np.float32)
    right_label = np.zeros(candidates.size, dtype=np.int64)
    for k in range(n_labels):
        label_q = (base_p + k) - base_flat[q_start + k]
        clipped = np.clip(label_q, 0, n_labels - 1)
        col_q = np.clip(col_start + k, 0, width - 1)
        candidate = flat_total[volume_row + clipped * width + col_q]
        candidate[clipped != label_q] = np.inf
        better = candidate < right_cost
        right_cost[better] = candidate[better]
        right_label[better] = k
    return right_label


def _evidence(cost, best_label, active, window_size, evidence_window, max_cost_ratio):
    """Neighbourhood test (iii) that the chosen matches beat chance, (H, W) bool.

    Over an ``evidence_window`` square, the summed census cost at the chosen
    labels must be below ``max_cost_ratio`` times the summed mean cost of
    all in-window candidates.  The in-window sum is the label sum less the
    :data:`OUTSIDE` entries.
    """
    n_labels = cost.shape[1] - 2
    label_sum = cost[:, 1:-1].sum(axis=1, dtype=np.float64)
    window_mean = (label_sum - OUTSIDE * (n_labels - window_size)) / np.maximum(window_size, 1)
    chosen = np.take_along_axis(cost[:, 1:-1], best_label[:, None], axis=1)[:, 0]
    chosen = np.where(active, chosen, 0.0).astype(np.float32)
    window_mean = np.where(active, window_mean, 0.0).astype(np.float32)
    box = (evidence_window, evidence_window)
    chosen_sum = cv2.boxFilter(chosen, -1, box, normalize=False,
                               borderType=cv2.BORDER_CONSTANT)
    mean_sum = cv2.boxFilter(window_mean, -1, box, normalize=False,
                             borderType=cv2.BORDER_CONSTANT)
    return chosen_sum < max_cost_ratio * mean_sum


def _left_right_consistent(valid, total, best_label, base, active, lr_tolerance):
    """Test (iv): clear ``valid`` (in place) where the right-to-left match disagrees."""
    candidates = np.flatnonzero(valid)
    right_label = _right_to_left_labels(total, best_label, base, active, candidates)
    consistent = np.abs(right_label - best_label.reshape(-1)[candidates]) <= lr_tolerance
    valid.reshape(-1)[candidates[~consistent]] = False


def _parabola_offset(total, best_label, best_cost):
    """Sub-pixel offset (px, -0.5 .. 0.5) of the parabola through the best label and its neighbours.

    Zero at a window edge, next to an :data:`OUTSIDE` label, or where the parabola is
    not convex.
    """
    height, n_labels, width = total.shape
    lower = np.take_along_axis(total, np.clip(best_label - 1, 0, None)[:, None], axis=1)[:, 0]
    upper = np.take_along_axis(total, np.clip(best_label + 1, None, n_labels - 1)[:, None],
                               axis=1)[:, 0]
    refinable = ((best_label > 0) & (best_label < n_labels - 1)
                 & (lower < OUTSIDE) & (upper < OUTSIDE))
    curvature = lower - 2.0 * best_cost + upper
    refinable &= curvature > 0
    offset = np.zeros((height, width), dtype=np.float32)
    offset[refinable] = (0.5 * (lower - upper)[refinable] / curvature[refinable])
    return np.clip(offset, -0.5, 0.5)


# --------------------------------------------------------------------------
# the backend


def _search_windows(rounded, allowed, half_width):
    """Per-pixel windows, clipped so that the right pixel ``(r, c - d)`` exists.

    Returns ``lowest``, ``highest`` (H, W) int64 px, ``active`` (H, W) bool (allowed
    with a non-empty window), ``base`` (label ``k`` is disparity ``base + k``; 0 where
    inactive) and ``window_size`` (labels inside the clipped window; 0 where inactive).
    """
    rounded = rounded.astype(np.int64)
    cols = np.arange(rounded.shape[1])[None, :]
    lowest = np.maximum(rounded - half_width, 0)
    highest = np.minimum(rounded + half_width, cols)
    active = allowed & (lowest <= highest)
    base = np.where(active, rounded - half_width, 0)
    window_size = np.where(active, highest - lowest + 1, 0)
    return lowest, highest, active, base, window_size


def match_numpy(left, right, rounded, allowed, *, half_width, block_size, p1, p2, uniqueness,
                lr_tolerance, subpixel, paths, max_cost_ratio, evidence_window,
                presmooth_sigma) -> MatchResult:
    """Census costs, SGM aggregation and the four rejection tests inside the seeded windows.

    The options are those of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`,
    already checked (``p1``, ``p2`` integers).

    Parameters
    ----------
    left, right : (H, W) ndarray, grey levels
        The checked pair.
    rounded : (H, W) int32 ndarray, px
        Rounded prior disparity (0 where not ``allowed``).
    allowed : (H, W) bool ndarray
        Pixels with a prior that may be matched.

    Returns
    -------
    MatchResult
        ``backend="numpy"``; ``computed_min`` / ``computed_max`` equal the searched window.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3.
    .. [2] H. Hirschmuller, IEEE TPAMI 30(2), 2008.
    """
    lowest, highest, active, base, window_size = _search_windows(rounded, allowed, half_width)
    n_labels = 2 * half_width + 1
    census_left = smoothed_census(left, block_size, presmooth_sigma=presmooth_sigma)
    census_right = smoothed_census(right, block_size, presmooth_sigma=presmooth_sigma)
    cost, evaluations = _matching_costs(census_left, census_right, base, active, n_labels)
    del census_left, census_right

    total = aggregate(cost, base, active, p1, p2, paths)  # (H, K, W)
    best_label = np.argmin(total, axis=1)  # (H, W)
    best_cost = np.take_along_axis(total, best_label[:, None], axis=1)[:, 0]
    best_disparity = base + best_label
    valid = active.copy()
    # (i) Window edge: the true match is probably outside the window.
    valid &= ~((best_disparity == lowest) & (lowest > 0))
    valid &= best_disparity != highest
    # (ii) Uniqueness against the best label at least two away.
    valid &= best_cost < (1.0 - uniqueness) * _runner_up(total, best_label)
    # (iii) Evidence: census agreement at the chosen disparities against the average candidate.
    if max_cost_ratio is not None:
        valid &= _evidence(cost, best_label, active, window_size, evidence_window, max_cost_ratio)
    del cost
    # (iv) Left-right consistency on the same aggregated costs.
    _left_right_consistent(valid, total, best_label, base, active, lr_tolerance)

    disparity = best_disparity.astype(np.float32)
    if subpixel:
        disparity += _parabola_offset(total, best_label, best_cost)
    disparity[~valid] = np.nan
    searched_min = np.where(active, lowest, -1).astype(np.int32)
    searched_max = np.where(active, highest, -1).astype(np.int32)
    return MatchResult(
        disparity=disparity, valid=valid, cost=np.where(valid, best_cost, np.nan).astype(np.float32),
        searched_min=searched_min, searched_max=searched_max, evaluations=evaluations, backend="numpy",
        computed_min=searched_min.copy(), computed_max=searched_max.copy())
