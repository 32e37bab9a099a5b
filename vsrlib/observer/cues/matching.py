"""Stereo matching seeded by a coarse initial disparity estimate.

This is the stereo module of Abbott & Ahuja (1988), Section 5 step 3: it
receives a rectified, parallel-axis pair (Section 6.2) and a coarse initial
disparity estimate (from the focus grid), turns the estimate into a search
window along each epipolar line, and refines it into a dense disparity map.
It never searches the full disparity range.

Design
------
*Search windows.*  At pixel ``(r, c)`` with prior disparity ``p`` the matcher
computes costs only for the integer disparities ``round(p) - h .. round(p) + h``
(clipped to ``0 .. c`` so that the right pixel ``(r, c - d)`` exists).  The
cost volume therefore holds ``H * W * (2h + 1)`` entries (stored as
``(H, 2h + 3, W)`` int16, label axis in the middle, two padding labels):
time and memory scale as ``H * W * (2h + 1)``, independent of the scene's
disparity range.  Label ``k`` at a pixel means the absolute disparity
``round(p) - h + k``, so the label axes of two neighbouring pixels are offset
by the difference of their rounded priors.

*Matching cost.*  Hamming distance between census transforms of a
``block_size x block_size`` window (Zabih & Woodfill 1994).  Census is
area-based and invariant to any monotonic change of brightness, so the two
cameras' small gain and offset differences cost nothing, and the cost at
``(pixel, disparity)`` depends on that pixel and disparity only.  The latter
matters here: a box-filtered SAD or ZNCC over a window that straddles a seed
cell boundary would mix costs of *different* absolute disparities (label
``k`` is a different disparity on each side), whereas the census window is
compared at one absolute disparity.

*Piecewise smoothness.*  Hoff & Ahuja [Hoff87] resolve ambiguities by
requiring the reconstructed surface to be piecewise smooth, fitting surface
patches to candidate matches.  Surface fitting needs candidate matches, a
patch segmentation and an iterative fit; its failure mode (a patch fitted to
outliers) is hard to detect.  Semi-global matching (Hirschmuller 2008)
expresses the same prior -- small disparity changes cheap (``p1``), jumps
(creases, occlusion edges) allowed but penalised (``p2``) -- as a sum of
1-D dynamic programmes, is exact on each path, has no iteration or
segmentation, keeps the per-pixel cost curve (so uniqueness, window-edge and
left-right tests stay available to reject unreliable pixels), and restricts
naturally to the seeded windows.  The path recursion compares *absolute*
disparities: the predecessor's label axis is shifted by the integer
difference of the two priors, so a surface crossing a seed-cell boundary is
not penalised.  The recursion is vectorised across each image line; Python
loops run only along the path direction.

*Rejection.*  Winner-take-all on the aggregated cost with parabola sub-pixel
refinement, then a pixel is invalid if (i) its best disparity lies at an
edge of its search window (the true match is likely outside the window),
(ii) the best aggregated cost is not clearly below the best one at least two
labels away (uniqueness), (iii) over a neighbourhood, the census costs at the
chosen disparities are not clearly below the average candidate's (evidence:
a window that misses the true match offers only chance agreements, which SGM
strings into smooth, self-consistent but wrong surfaces that (i), (ii) and
(iv) alone pass about half the time), or (iv) the right-to-left match,
searched over the same windows on the same aggregated costs (Hirschmuller
2008, Section 3.5), disagrees by more than ``lr_tolerance``.  These rules
make the matcher fail the way the paper's Figure 11 shows: with a wrong
prior it mostly returns *no* disparity, not confident wrong ones.

*Backends.*  ``backend="numpy"`` (the reference) is the design above.
``backend="opencv"`` (the default) runs OpenCV's StereoSGBM once per
rectangle of constant rounded prior (a focus-grid prior gives at most one
per grid cell), with the right image shifted so that SGBM's disparity range
is the rectangle's window (rounded up to a multiple of 16 disparities);
disparities outside each pixel's window are never accepted (window-edge
test (i), SGBM's own uniqueness and left-right tests stand for (ii) and
(iv)), and the evidence test (iii) runs on a lattice: census costs (the
same ``block_size`` census on the same ``presmooth_sigma`` smoothing) only
at every ``evidence_stride``-th pixel of every ``evidence_stride``-th row,
at the chosen disparity and over the whole window, box sums of about
``evidence_window`` px on the lattice, each pixel taking its lattice
point's decision.  Differences from the numpy test: SGBM's choice is
sub-pixel and made on its own (Birchfield-Tomasi) costs, so the census
cost is taken at the better of the two integer disparities bracketing it
(at the nearest one alone correct Motorcycle regions score 0.45 to 0.5 and
the test removed 1.4% of good pixels there); only pixels SGBM kept enter
the sums (the numpy test sums over every matched pixel); and the decision
is made on 4 x 4 px blocks.  With it, the lab pair seeded with a frontal
plane at 2.9 m gives 1.0% of the image valid, 0.15% of that grossly wrong
(without it: 38% valid, 93% of it wrong; numpy backend: 0.7%, none wrong).

*Sub-pixel refinement.*  Both backends estimate sub-pixel disparity by a
parabola through whole-pixel costs, which is biased towards whole pixels.
:func:`refine_disparity` (``refine_window``; off by default, on in the lab
pipeline, :data:`vsrlib.observer.estimate.stereo.REFINE_WINDOW_PX`) adds one local
least-squares step along the epipolar line: on a frontal plane between
whole pixels the mean error falls from about 0.2 to 0.05 px; on surfaces
slanted along the rows it does not help.  It costs about 20 ms per
512 x 512 pair and moves no disparity out of its window.

Performance (``python benchmarks/bench_stereo.py --repeats 9 --no-lab`` on
the project's 2-core machine; medians, methods interleaved in rotated order;
all single-threaded; the machine is shared, so wall times vary by 10-30%
between runs).  Motorcycle (500 x 741, prior rounded to 8 px,
``half_width=15``, 31 labels in 32 StereoSGBM disparities): opencv backend
0.110 s, bad-2.0 0.181, density 0.901; numpy backend 1.18 s, 0.183, 0.889;
full-range StereoSGBM (64 disparities) 0.121 s, 0.184, 0.871.  So the
default backend is at least as accurate as full-range SGBM and about 10%
faster (0.91 of SGBM's time, ratio of medians; 0.90-0.95 in other runs),
not more: StereoSGBM's time per pixel is about 90 ns plus 4.5 ns per
disparity, so halving the disparities saves only about a third, and the
evidence lattice (about 15 ms) and the 1 px margins take part of that.  A
512 x 512 slanted plane with ``half_width=6`` (16 disparities): opencv
0.055 s, numpy 0.49 s, full SGBM (80 disparities) 0.093 s.  In the numpy
backend about half the time is the SGM recursion, a quarter the left-right
check; time and memory scale as ``H * W * (2 half_width + 1)``; the opencv
backend's as ``H * W * (a + b n)`` with ``n`` the window rounded up to 16.

Conventions: images are indexed ``(row, col)``; a left pixel ``(r, c)`` with
disparity ``d >= 0`` matches the right pixel ``(r, c - d)``; disparities in
pixels, points in metres in the left camera frame (x right, y down,
z forward).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic
       integration of focus, camera vergence, and stereo", Proc. ICCV 1988,
       Section 5 step 3 and Section 6.2.
.. [2] W. Hoff and N. Ahuja, "Extracting surfaces from stereo images: an
       integrated approach", Proc. ICCV 1987, pp. 284-294 [Hoff87].
.. [3] H. Hirschmuller, "Stereo processing by semiglobal matching and mutual
       information", IEEE TPAMI 30(2):328-341, 2008.
.. [4] R. Zabih and J. Woodfill, "Non-parametric local transforms for
       computing visual correspondence", ECCV 1994.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "BACKENDS",
    "MatchResult",
    "match_seeded",
    "refine_disparity",
    "disparity_to_points",
    "depth_to_disparity",
]

# Costs and SGM path costs are int16 (half the memory traffic of float32,
# twice the SIMD width).  _OUTSIDE marks labels outside a pixel's search
# window: above any census cost plus penalty sum that can win, and such that
# a path cost (<= _OUTSIDE + p2 + census bits) cannot overflow int16.
_OUTSIDE = 4096
_MAX_P2 = 8192
_MAX_BLOCK = 15  # census of 224 bits: Hamming distances fit in uint8

#: Implementations of :func:`match_seeded` (see its ``backend`` option).
BACKENDS = ("numpy", "opencv")


@dataclass
class MatchResult:
    """Output of :func:`match_seeded`.

    Attributes
    ----------
    disparity : (H, W) float32 ndarray, px
        Left-image disparity; NaN where invalid.
    valid : (H, W) bool ndarray
        True where ``disparity`` is finite.
    cost : (H, W) float32 ndarray
        Aggregated (summed over paths) matching cost at the chosen integer
        disparity; NaN where invalid, and everywhere for the ``"opencv"``
        backend (StereoSGBM does not expose its costs).
    searched_min : (H, W) int32 ndarray, px
        Lowest integer disparity searched at each pixel; -1 where the pixel
        was not matched (masked out, no prior, or an empty window).
    searched_max : (H, W) int32 ndarray, px
        Highest integer disparity searched at each pixel; -1 likewise.
    evaluations : int
        Number of (pixel, disparity) matching-cost evaluations made.  For the
        ``"opencv"`` backend this counts every pixel of every StereoSGBM call
        (margins included) times its disparity count.
    backend : str
        ``"numpy"`` or ``"opencv"``.
    computed_min, computed_max : (H, W) int32 ndarray, px
        Lowest and highest disparity whose cost was computed at each pixel
        (-1 where not matched).  Equal to ``searched_min`` / ``searched_max``
        for the numpy backend; for the opencv backend StereoSGBM's disparity
        count is a multiple of 16, so up to 15 disparities above the window
        are computed too (never accepted).
    """

    disparity: np.ndarray
    valid: np.ndarray
    cost: np.ndarray
    searched_min: np.ndarray
    searched_max: np.ndarray
    evaluations: int
    backend: str = "numpy"
    computed_min: np.ndarray | None = None
    computed_max: np.ndarray | None = None


# --------------------------------------------------------------------------
# input checks


def _check_pair(left, right):
    left = np.asarray(left)
    right = np.asarray(right)
    if left.ndim != 2 or right.ndim != 2:
        raise ValueError(
            "left and right must be 2-D grey images (H, W); got left with "
            f"shape {left.shape} and right with shape {right.shape}; convert "
            "colour images with cv2.cvtColor first"
        )
    if left.shape != right.shape:
        raise ValueError(
            f"left and right images must have the same shape; got left "
            f"{left.shape} and right {right.shape}"
        )
    for name, image in (("left", left), ("right", right)):
        if not (np.issubdtype(image.dtype, np.integer)
                or np.issubdtype(image.dtype, np.floating)):
            raise ValueError(
                f"{name} image must be numeric (8-bit grey expected); got "
                f"dtype {image.dtype}"
            )
    return left, right


# --------------------------------------------------------------------------
# census transform and Hamming cost


def _census(image: np.ndarray, block_size: int) -> np.ndarray:
    """Census transform packed into uint64 words, shape (n_words, H * W).

    Bit set where a neighbour in the ``block_size`` square is darker than
    the centre; the border is replicated.
    """
    radius = block_size // 2
    height, width = image.shape
    padded = np.pad(image, radius, mode="edge")
    n_bits = block_size * block_size - 1
    n_words = (n_bits + 63) // 64
    # Eight bits per uint8 plane, then the planes of a pixel viewed as uint64.
    byte_planes = np.zeros((8 * n_words, height, width), dtype=np.uint8)
    darker = np.empty((height, width), dtype=bool)
    bit = 0
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            if dr == 0 and dc == 0:
                continue
            neighbour = padded[radius + dr:radius + dr + height,
                               radius + dc:radius + dc + width]
            np.less(neighbour, image, out=darker)
            byte_planes[bit // 8] |= darker.view(np.uint8) << np.uint8(bit % 8)
            bit += 1
    words = np.ascontiguousarray(byte_planes.reshape(8 * n_words, -1).T).view(np.uint64)
    return np.ascontiguousarray(words.T)  # (n_words, H * W)


# --------------------------------------------------------------------------
# semi-global aggregation over per-pixel shifted label windows


def _aggregate_family(cost, base, active, steps, order, p1, p2, out):
    """Accumulate SGM path costs for paths that advance along axis 0.

    ``cost`` is (N, K + 2, M) int16 (label axis in the middle so that
    reductions over labels and paths run over contiguous lines) with padding
    labels 0 and K + 1 set to ``_OUTSIDE``; ``base`` (N, M) integer window
    origins (label k means disparity ``base + k``); ``active`` (N, M) bool.
    ``steps`` lists the lateral offsets ``dm`` of the paths run together:
    the predecessor of ``(n, m)`` is ``(n - s, m - dm)`` with ``s = +1`` for
    ``order='forward'`` and -1 for ``'backward'``.  Adds the path costs to
    ``out`` (N, K, M) float32.

    Path costs at inactive pixels are 0 for every label, which restarts a
    path (L = C) after it.  The padding labels hold ``_OUTSIDE`` throughout.
    """
    n_lines, k_pad, n_cols = cost.shape
    n_paths = len(steps)
    step = 1 if order == "forward" else -1

    # Per path: the predecessor's base and activity, and the label shift,
    # for the whole image at once.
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
    # Where delta != 0 (seed-cell boundaries) precompute, per line, the
    # predecessor labels to read, clipped onto the padding labels.
    delta = np.where(pred_active & active[None], base[None] - pred_base, 0)
    del pred_active, pred_base
    line_i, path_i, col_i = np.nonzero(delta.transpose(1, 0, 2))  # sorted by line
    shift_index = np.clip(np.arange(k_pad)[None, :] + delta[path_i, line_i, col_i][:, None],
                          0, k_pad - 1)
    splits = np.searchsorted(line_i, np.arange(n_lines + 1))
    del delta
    active_i = active.astype(np.int16)[:, None, :]  # (N, 1, M)
    line_all_active = active.all(axis=1)
    straight_only = list(steps) == [0]

    previous = np.full((n_paths, k_pad, n_cols), _OUTSIDE, dtype=np.int16)
    previous[:, 1:-1] = 0  # the first line starts every path
    current = previous.copy()
    predecessor = previous.copy()
    best = np.empty((n_paths, k_pad - 2, n_cols), dtype=np.int16)
    tmp = np.empty_like(best)
    p1 = np.int16(p1)
    p2 = np.int16(p2)

    line_order = range(n_lines) if step == 1 else range(n_lines - 1, -1, -1)
    for n in line_order:
        # Predecessor line of each path, shifted laterally; outside the image
        # it is all zero, which restarts the path.
        if straight_only:
            predecessor = previous  # only read below
        else:
            for i, dm in enumerate(steps):
                if dm == 0:
                    predecessor[i] = previous[i]
                elif dm == 1:
                    predecessor[i, :, 1:] = previous[i, :, :-1]
                    predecessor[i, 1:-1, 0] = 0
                else:
                    predecessor[i, :, :-1] = previous[i, :, 1:]
                    predecessor[i, 1:-1, -1] = 0
        pred_min = predecessor[:, 1:-1].min(axis=1)  # (P, M)
        jump = pred_min + p2
        # Same disparity, +-1 px, or any jump.
        np.minimum(predecessor[:, :-2], predecessor[:, 2:], out=tmp)
        tmp += p1
        np.minimum(tmp, predecessor[:, 1:-1], out=best)
        np.minimum(best, jump[:, None, :], out=best)

        lo, hi = splits[n], splits[n + 1]
        if hi > lo:
            # Seed-cell boundary: compare absolute disparities by reading the
            # predecessor's label axis shifted (padding labels hold _OUTSIDE).
            pi, ci = path_i[lo:hi], col_i[lo:hi]
            shifted = predecessor[pi[:, None], shift_index[lo:hi], ci[:, None]]
            sub = np.minimum(shifted[:, :-2], shifted[:, 2:])
            sub += p1
            np.minimum(sub, shifted[:, 1:-1], out=sub)
            np.minimum(sub, jump[pi, ci][:, None], out=sub)
            best[pi, :, ci] = sub

        best -= pred_min[:, None, :]
        inner = current[:, 1:-1]
        np.add(best, cost[n, 1:-1][None], out=inner)
        if not line_all_active[n]:
            inner *= active_i[n]
        out[n] += inner.sum(axis=0, dtype=np.float32) if n_paths > 1 else inner[0]
        previous, current = current, previous


def _aggregate(cost_padded, base, active, p1, p2, paths):
    """Sum of SGM path costs; cost (H, K + 2, W) -> (H, K, W) float32."""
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
# the matcher


def _matching_costs(census_left, census_right, base, active, n_labels):
    """Census Hamming costs inside the windows, (H, K + 2, W) int16.

    Labels 0 and K + 1 are padding; a label outside a pixel's window (or any
    label of an inactive pixel) holds ``_OUTSIDE``.  Returns the volume and
    the number of (pixel, disparity) evaluations made.
    """
    height, width = base.shape
    cost = np.full((height, n_labels + 2, width), _OUTSIDE, dtype=np.int16)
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
    """Neighbourhood test that the chosen matches beat chance, (H, W) bool.

    Over an ``evidence_window`` square, the summed census cost at the chosen
    labels must be below ``max_cost_ratio`` times the summed mean cost of
    all in-window candidates.  The in-window sum is the label sum less the
    ``_OUTSIDE`` entries.
    """
    n_labels = cost.shape[1] - 2
    label_sum = cost[:, 1:-1].sum(axis=1, dtype=np.float64)
    window_mean = (label_sum - _OUTSIDE * (n_labels - window_size)) / np.maximum(window_size, 1)
    chosen = np.take_along_axis(cost[:, 1:-1], best_label[:, None], axis=1)[:, 0]
    chosen = np.where(active, chosen, 0.0).astype(np.float32)
    window_mean = np.where(active, window_mean, 0.0).astype(np.float32)
    box = (evidence_window, evidence_window)
    chosen_sum = cv2.boxFilter(chosen, -1, box, normalize=False,
                               borderType=cv2.BORDER_CONSTANT)
    mean_sum = cv2.boxFilter(window_mean, -1, box, normalize=False,
                             borderType=cv2.BORDER_CONSTANT)
    return chosen_sum < max_cost_ratio * mean_sum


def match_seeded(left, right, initial_disparity, *, half_width=6, mask=None,
                 block_size=7, p1=16.0, p2=96.0, uniqueness=0.05,
                 lr_tolerance=1.0, subpixel=True, paths=8,
                 max_cost_ratio=0.45, evidence_window=61,
                 presmooth_sigma=0.7, backend="opencv",
                 sgbm_block_size=5, sgbm_margin=1, evidence_stride=4,
                 refine_window=None) -> MatchResult:
    """Dense stereo matching inside search windows set by a coarse prior.

    Parameters
    ----------
    left, right : (H, W) ndarray, uint8 grey levels
        Rectified parallel-axis pair indexed ``(row, col)``.  A left pixel
        ``(r, c)`` with disparity ``d`` matches the right pixel ``(r, c - d)``.
    initial_disparity : (H, W) float ndarray, px
        Prior disparity per left pixel (NaN where there is none), e.g. the
        focus grid of Section 5 step 3 broadcast to pixels.
    half_width : int, px
        The search at each pixel is the integer disparities
        ``round(prior) - half_width .. round(prior) + half_width``, clipped to
        ``0 .. col`` (the right pixel must be inside the image).  Time and
        memory scale as ``H * W * (2 * half_width + 1)``, never with the
        scene's disparity range.
    mask : (H, W) bool ndarray, optional
        True where matching is allowed.  Default: where the prior is finite.
        Pixels without a finite prior are never matched.
    block_size : int, px
        Side of the census window (odd, 3 to 15).
    p1 : float, census bits
        SGM penalty for a 1 px disparity change between neighbours (rounded
        to an integer, as the census costs are).
    p2 : float, census bits
        SGM penalty for a larger jump (``p1 <= p2 <= 8192``; rounded).
    uniqueness : float
        A pixel is invalid unless its best aggregated cost is below
        ``(1 - uniqueness)`` times the best one at least two labels away.
    lr_tolerance : float, px
        Largest allowed difference between the left-to-right and the
        right-to-left integer disparities.
    subpixel : bool
        Refine the winning disparity with a parabola through the aggregated
        costs of the best label and its two neighbours.
    paths : {4, 8}
        Number of SGM path directions.
    max_cost_ratio : float or None
        Evidence test (both backends): over an ``evidence_window`` square,
        the mean census cost at the chosen disparities must be below
        ``max_cost_ratio`` times the mean census cost of all candidates in
        the windows.  Correct matches score about 0.1 to 0.35; a window that
        misses the true disparity scores about 0.5 (only chance agreements),
        so this is the test that rejects the output of a wrong prior.  None
        disables it.
    evidence_window : int, px
        Side of the square over which the evidence test averages (odd).
    presmooth_sigma : float, px
        Gaussian pre-smoothing of both images before the census transform
        (suppresses census bit flips from sensor noise); 0 disables.  For
        the opencv backend it applies to the evidence test's census only.
    backend : {"opencv", "numpy"}
        ``"opencv"`` (the default): OpenCV's StereoSGBM run on each
        rectangle of constant rounded prior (plus ``sgbm_margin``) with its
        disparity range shifted to the rectangle's window (see
        :func:`_match_opencv`); only disparities inside each pixel's window
        are accepted, with the window-edge test (i), SGBM's own uniqueness
        test (``uniqueness`` as its ratio), left-right check
        (``lr_tolerance``) and the evidence test (iii) on a lattice of
        stride ``evidence_stride`` (see the module notes for how it differs);
        ``block_size`` is the evidence test's census; ``p1``, ``p2`` and
        ``paths`` do not apply.  ``"numpy"`` (the reference): census costs,
        the SGM recursion above and all four rejection tests per pixel,
        about ten times slower.
    sgbm_block_size : int, px
        StereoSGBM's block size for the opencv backend (odd, 1 to 11);
        P1 = 8 b^2, P2 = 32 b^2, OpenCV's recommended penalties.
    sgbm_margin : int, px
        Rows and columns added round each rectangle for the opencv backend,
        so that SGM paths enter it already settled.  1 px is the default
        because every margin pixel costs as much as a matched one: on
        Motorcycle 4 px improve bad-2.0 by 0.003 and cost about 10% time.
    evidence_stride : int, px
        Lattice stride of the opencv backend's evidence test (1 .. 16; 1
        tests every pixel).
    refine_window : int or None, px
        Side of the window of a final sub-pixel refinement
        (:func:`refine_disparity`, one step, both backends; odd, 3 to 31).
        None (the default, and the matcher the Motorcycle comparison times)
        keeps the matcher's own parabola estimate.  The lab pipeline
        (:func:`vsrlib.observer.estimate.stereo.match_pair`) uses 9: it removes most of the
        pixel-locking bias (see ``benchmarks/bench_stereo.py``).

    Returns
    -------
    result : MatchResult
        Disparity (px, NaN where invalid), validity, aggregated cost, the
        searched window per pixel and the number of cost evaluations.

    Raises
    ------
    ValueError
        If the images are not 2-D or differ in shape, the prior or mask has
        another shape, an option is out of range, the mask selects no pixel
        with a prior, or every prior lies outside the disparities the image
        width allows.

    Notes
    -----
    A pixel is invalid if its best disparity lies at an edge of its window
    (except the clip at disparity 0, beyond which nothing lies), if the
    uniqueness, evidence or left-right test fails.  With a prior wrong by
    more than ``half_width`` most pixels are therefore invalid, as in the
    paper's Figure 11, instead of confidently wrong.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic
           integration of focus, camera vergence, and stereo", ICCV 1988,
           Section 5 step 3.
    .. [2] W. Hoff and N. Ahuja, "Extracting surfaces from stereo images: an
           integrated approach", ICCV 1987 [Hoff87].
    .. [3] H. Hirschmuller, "Stereo processing by semiglobal matching and
           mutual information", IEEE TPAMI 30(2), 2008.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> right = rng.integers(0, 256, (64, 96)).astype(np.uint8)
    >>> left = np.roll(right, 20, axis=1)  # disparity 20 px
    >>> prior = np.full(left.shape, 16.0)  # coarse: off by 4 px
    >>> result = match_seeded(left, right, prior)
    >>> bool(np.nanmedian(np.abs(result.disparity - 20)) < 0.5)
    True
    """
    if refine_window is not None and (isinstance(refine_window, bool) or int(refine_window) != refine_window
                                      or not 3 <= refine_window <= 31 or refine_window % 2 == 0):
        raise ValueError(f"refine_window must be an odd integer 3..31 px or None; got {refine_window!r}")
    result = _match_unrefined(
        left, right, initial_disparity, half_width=half_width, mask=mask, block_size=block_size, p1=p1, p2=p2,
        uniqueness=uniqueness, lr_tolerance=lr_tolerance, subpixel=subpixel, paths=paths,
        max_cost_ratio=max_cost_ratio, evidence_window=evidence_window, presmooth_sigma=presmooth_sigma,
        backend=backend, sgbm_block_size=sgbm_block_size, sgbm_margin=sgbm_margin,
        evidence_stride=evidence_stride)
    if refine_window is not None and subpixel and result.valid.any():
        refined = refine_disparity(left, right, result.disparity, window=int(refine_window),
                                   presmooth_sigma=presmooth_sigma)
        # never leave the searched window: the guarantee of the seeded search
        low = result.searched_min.astype(np.float32)
        high = result.searched_max.astype(np.float32)
        result.disparity = np.where(result.valid, np.clip(refined, low, high), np.nan).astype(np.float32)
    return result


def refine_disparity(left, right, disparity, *, window=9, iterations=1, presmooth_sigma=0.7,
                     max_step=0.5) -> np.ndarray:
    """Sub-pixel refinement of a disparity map by local least squares (Lucas-Kanade, 1-D).

    At each pixel with a disparity ``d`` the right image is resampled at
    ``(r, c - d)`` and ``d`` is corrected by the least-squares shift that best
    aligns the two ``window`` x ``window`` neighbourhoods along the epipolar
    line, after removing each neighbourhood's mean (so a brightness offset
    between the cameras costs nothing):
    ``delta = -sum((L - R_d) R_x) / sum(R_x**2)``.  Winner-take-all on a
    cost curve sampled at whole pixels (a parabola through three costs) is
    biased towards whole pixels ("pixel locking"); this is not.  The window
    is taken to hold one disparity: on a frontal plane between whole pixels
    the mean error drops from about 0.2 px to 0.05 px, but on a surface
    slanted along the rows by 0.1 px of disparity per pixel it is about a
    third worse than the matcher's own estimate (``tests/test_matching.py``
    and the module notes).

    Parameters
    ----------
    left, right : (H, W) ndarray, grey levels
        Rectified pair; left ``(r, c)`` matches right ``(r, c - d)``.
    disparity : (H, W) float ndarray, px
        Disparities to refine; NaN where there is none (left NaN).
    window : int, px
        Side of the least-squares window (odd).
    iterations : int
        Gauss-Newton steps (>= 1).  One is best on the lab scene and on
        Motorcycle; a second moves pixels near depth edges and in weak
        texture further off (Motorcycle bad-2.0 0.181 to 0.198).
    presmooth_sigma : float, px
        Gaussian smoothing of both images first (0: none).
    max_step : float, px
        Largest correction per step: the matcher is within a pixel already,
        and near depth edges the window mixes two surfaces.

    Returns
    -------
    (H, W) float32 ndarray, px
        Refined disparities; NaN where ``disparity`` is NaN.

    References
    ----------
    .. [1] B. D. Lucas and T. Kanade, "An iterative image registration
           technique with an application to stereo vision", IJCAI 1981.
    """
    left, right = _check_pair(left, right)
    if isinstance(window, bool) or int(window) != window or not 3 <= window <= 31 or window % 2 == 0:
        raise ValueError(f"window must be an odd integer 3..31 px; got {window!r}")
    if isinstance(iterations, bool) or int(iterations) != iterations or not 1 <= iterations <= 10:
        raise ValueError(f"iterations must be an integer 1..10; got {iterations!r}")
    disparity = np.asarray(disparity, np.float32)
    if disparity.shape != left.shape:
        raise ValueError(f"disparity must have the images' shape {left.shape}; got {disparity.shape}")
    L = left.astype(np.float32)
    R = right.astype(np.float32)
    if presmooth_sigma > 0:
        L = cv2.GaussianBlur(L, (0, 0), presmooth_sigma)
        R = cv2.GaussianBlur(R, (0, 0), presmooth_sigma)
    height, width = L.shape

    def box(a):
        return cv2.boxFilter(a, -1, (window, window), normalize=True, borderType=cv2.BORDER_REFLECT)

    L0 = L - box(L)
    R_x = cv2.Sobel(R, cv2.CV_32F, 1, 0, ksize=3) / np.float32(8.0)
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    known = np.isfinite(disparity)
    d = np.where(known, disparity, 0.0).astype(np.float32)
    for _ in range(int(iterations)):
        map_x = cols - d
        R_d = cv2.remap(R, map_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        R_xd = cv2.remap(R_x, map_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        residual = L0 - (R_d - box(R_d))
        delta = -box(residual * R_xd) / np.maximum(box(R_xd * R_xd), np.float32(1e-3))
        d += np.clip(delta, -max_step, max_step)
    return np.where(known, d, np.nan).astype(np.float32)


def _match_unrefined(left, right, initial_disparity, *, half_width, mask, block_size, p1, p2, uniqueness,
                     lr_tolerance, subpixel, paths, max_cost_ratio, evidence_window, presmooth_sigma, backend,
                     sgbm_block_size, sgbm_margin, evidence_stride) -> MatchResult:
    """:func:`match_seeded` before its final sub-pixel refinement."""
    left, right = _check_pair(left, right)
    height, width = left.shape
    prior = np.asarray(initial_disparity, dtype=np.float64)
    if prior.shape != left.shape:
        raise ValueError(
            f"initial_disparity must have the images' shape {left.shape}; "
            f"got {prior.shape}"
        )
    if int(half_width) != half_width or half_width < 1:
        raise ValueError(f"half_width must be an integer >= 1 px; got {half_width!r}")
    half_width = int(half_width)
    for name, value in (("block_size", block_size), ("evidence_window", evidence_window)):
        if int(value) != value or value < 3 or value % 2 == 0:
            raise ValueError(f"{name} must be an odd integer >= 3; got {value!r}")
    if block_size > _MAX_BLOCK:
        raise ValueError(f"block_size must be <= {_MAX_BLOCK}; got {block_size!r}")
    block_size = int(block_size)
    evidence_window = int(evidence_window)
    if not 0 <= p1 <= p2 <= _MAX_P2:
        raise ValueError(
            f"penalties must satisfy 0 <= p1 <= p2 <= {_MAX_P2}; got p1={p1}, p2={p2}"
        )
    p1, p2 = int(round(p1)), int(round(p2))
    if not 0 <= uniqueness < 1:
        raise ValueError(f"uniqueness must lie in [0, 1); got {uniqueness}")
    if lr_tolerance < 0:
        raise ValueError(f"lr_tolerance must be >= 0 px; got {lr_tolerance}")
    if paths not in (4, 8):
        raise ValueError(f"paths must be 4 or 8; got {paths!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}; got {backend!r}")
    if backend == "opencv":
        if int(sgbm_block_size) != sgbm_block_size or not 1 <= sgbm_block_size <= 11 or sgbm_block_size % 2 == 0:
            raise ValueError(f"sgbm_block_size must be an odd integer 1..11; got {sgbm_block_size!r}")
        if int(sgbm_margin) != sgbm_margin or sgbm_margin < 0:
            raise ValueError(f"sgbm_margin must be an integer >= 0 px; got {sgbm_margin!r}")
        if int(evidence_stride) != evidence_stride or not 1 <= evidence_stride <= 16:
            raise ValueError(f"evidence_stride must be an integer 1..16 px; got {evidence_stride!r}")
    if max_cost_ratio is not None and not max_cost_ratio > 0:
        raise ValueError(f"max_cost_ratio must be > 0 or None; got {max_cost_ratio}")
    if presmooth_sigma < 0:
        raise ValueError(f"presmooth_sigma must be >= 0 px; got {presmooth_sigma}")

    finite = np.isfinite(prior)
    if mask is None:
        allowed = finite
    else:
        mask = np.asarray(mask)
        if mask.shape != left.shape:
            raise ValueError(
                f"mask must have the images' shape {left.shape}; got {mask.shape}"
            )
        allowed = mask.astype(bool) & finite
    if not allowed.any():
        raise ValueError(
            "mask is empty: no pixel is both masked in and has a finite "
            "initial disparity, so there is nothing to match"
        )
    rounded = np.where(allowed, prior, 0.0)
    rounded = np.rint(rounded, out=rounded).astype(np.int32)
    if not (allowed & (rounded >= -half_width) & (rounded <= width - 1)).any():
        values = prior[allowed]
        raise ValueError(
            f"initial_disparity lies entirely outside the possible disparity "
            f"range 0..{width - 1} px of images {width} px wide (prior spans "
            f"{values.min():.1f}..{values.max():.1f} px, half_width {half_width})"
        )

    if backend == "opencv":
        return _match_opencv(left, right, rounded, allowed, half_width=half_width,
                             block_size=int(sgbm_block_size), margin=int(sgbm_margin),
                             uniqueness=uniqueness, lr_tolerance=lr_tolerance, subpixel=subpixel,
                             census_block_size=block_size, presmooth_sigma=presmooth_sigma,
                             max_cost_ratio=max_cost_ratio, evidence_window=evidence_window,
                             evidence_stride=int(evidence_stride))

    # Search windows, clipped so that the right pixel (r, c - d) exists.
    rounded = rounded.astype(np.int64)
    cols = np.arange(width)[None, :]
    lowest = np.maximum(rounded - half_width, 0)
    highest = np.minimum(rounded + half_width, cols)
    active = allowed & (lowest <= highest)
    n_labels = 2 * half_width + 1
    base = np.where(active, rounded - half_width, 0)  # label k <-> base + k
    window_size = np.where(active, highest - lowest + 1, 0)

    if presmooth_sigma > 0:
        left = cv2.GaussianBlur(left.astype(np.float32), (0, 0), presmooth_sigma)
        right = cv2.GaussianBlur(right.astype(np.float32), (0, 0), presmooth_sigma)
    census_left = _census(left, block_size)
    census_right = _census(right, block_size)
    cost, evaluations = _matching_costs(census_left, census_right, base, active, n_labels)
    del census_left, census_right

    total = _aggregate(cost, base, active, p1, p2, paths)  # (H, K, W)
    best_label = np.argmin(total, axis=1)  # (H, W)
    best_cost = np.take_along_axis(total, best_label[:, None], axis=1)[:, 0]
    best_disparity = base + best_label
    valid = active.copy()

    # (i) Window edge: the true match is probably outside the window.
    valid &= ~((best_disparity == lowest) & (lowest > 0))
    valid &= best_disparity != highest

    # (ii) Uniqueness against the best label at least two away.
    valid &= best_cost < (1.0 - uniqueness) * _runner_up(total, best_label)

    # (iii) Evidence: census agreement at the chosen disparities against the
    # average candidate, over a neighbourhood.  Sum of in-window costs is the
    # label sum less the _OUTSIDE entries.
    if max_cost_ratio is not None:
        valid &= _evidence(cost, best_label, active, window_size, evidence_window,
                           max_cost_ratio)
    del cost

    # (iv) Left-right consistency on the same aggregated costs.
    candidates = np.flatnonzero(valid)
    right_label = _right_to_left_labels(total, best_label, base, active, candidates)
    consistent = np.abs(right_label - best_label.reshape(-1)[candidates]) <= lr_tolerance
    valid.reshape(-1)[candidates[~consistent]] = False

    disparity = best_disparity.astype(np.float32)
    if subpixel:
        lower = np.take_along_axis(total, np.clip(best_label - 1, 0, None)[:, None], axis=1)[:, 0]
        upper = np.take_along_axis(total, np.clip(best_label + 1, None, n_labels - 1)[:, None],
                                   axis=1)[:, 0]
        refinable = ((best_label > 0) & (best_label < n_labels - 1)
                     & (lower < _OUTSIDE) & (upper < _OUTSIDE))
        curvature = lower - 2.0 * best_cost + upper
        refinable &= curvature > 0
        offset = np.zeros((height, width), dtype=np.float32)
        offset[refinable] = (0.5 * (lower - upper)[refinable] / curvature[refinable])
        disparity += np.clip(offset, -0.5, 0.5)

    disparity[~valid] = np.nan
    return MatchResult(
        disparity=disparity,
        valid=valid,
        cost=np.where(valid, best_cost, np.nan).astype(np.float32),
        searched_min=np.where(active, lowest, -1).astype(np.int32),
        searched_max=np.where(active, highest, -1).astype(np.int32),
        evaluations=evaluations,
        backend="numpy",
        computed_min=np.where(active, lowest, -1).astype(np.int32),
        computed_max=np.where(active, highest, -1).astype(np.int32),
    )


def _constant_prior_rectangles(rounded, active):
    """Split the image into rectangles of one rounded prior, (r0, r1, c0, c1, p).

    Bands are runs of rows whose rounded prior rows (with inactive pixels
    marked) are identical; within a band, runs of columns of one value.
    Rectangles of the same columns and prior in consecutive bands are then
    merged (fewer, taller StereoSGBM calls, less margin).  A focus-grid prior
    gives at most one rectangle per grid cell.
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


def _census_rows(image, block_size, rows, *, col_step=1):
    """Census words at rows ``rows`` and columns ``col_step // 2 :: col_step``.

    The same bits as :func:`_census` (neighbour darker than the centre, edge
    replicated), computed at those pixels only, with OpenCV's comparisons
    (several times faster than numpy's on these small arrays).  Returns a
    list of n_words (len(rows), n_cols) uint64 arrays.
    """
    radius = block_size // 2
    width = image.shape[1]
    padded = cv2.copyMakeBorder(image, radius, radius, radius, radius, cv2.BORDER_REPLICATE)
    n_words = (block_size * block_size - 1 + 63) // 64
    first = radius + col_step // 2
    centre = np.ascontiguousarray(padded[rows + radius, first:radius + width:col_step])
    n_cols = centre.shape[1]
    byte_planes = np.zeros((8 * n_words, rows.size, n_cols), dtype=np.uint8)
    darker = np.empty((rows.size, n_cols), dtype=np.uint8)
    bit = 0
    for dr in range(-radius, radius + 1):
        band = padded[rows + radius + dr]
        for dc in range(-radius, radius + 1):
            if dr == 0 and dc == 0:
                continue
            neighbour = band[:, first + dc:radius + dc + width:col_step]
            if col_step > 1:
                neighbour = np.ascontiguousarray(neighbour)
            cv2.compare(neighbour, centre, cv2.CMP_LT, dst=darker)
            cv2.bitwise_and(darker, 1 << (bit % 8), dst=darker)
            cv2.bitwise_or(byte_planes[bit // 8], darker, dst=byte_planes[bit // 8])
            bit += 1
    # interleave the byte planes of each word (cv2.merge is a fast transpose)
    return [cv2.merge(list(byte_planes[8 * i:8 * i + 8])).view(np.uint64)[..., 0]
            for i in range(n_words)]


def _evidence_on_lattice(left, right, disparity, searched_min, searched_max, *, block_size,
                         presmooth_sigma, evidence_window, max_cost_ratio, stride):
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
    Returns (H, W) bool, each pixel the decision of its lattice point.
    """
    height, width = left.shape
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
    census_left = _census_rows(left, block_size, rows, col_step=stride)  # (R, C) each
    census_right = [word.reshape(-1) for word in _census_rows(right, block_size, rows)]  # (R W,)
    low = np.where(picked, searched_min[lattice], 0)
    span = np.where(picked, searched_max[lattice] - low, -1)
    # flat index of the right pixel (row, col - low), the window's low end;
    # every index read below lies in its own row (the windows are clipped)
    start = (np.arange(n_rows)[:, None] * width + cols[None, :]) - low

    buffer = np.empty(picked.shape, dtype=np.uint64)

    def hamming(flat_index):
        total = np.zeros(picked.shape, dtype=np.uint16)
        for word_left, word_right in zip(census_left, census_right):
            word_right.take(flat_index, out=buffer)
            np.bitwise_xor(buffer, word_left, out=buffer)
            total += np.bitwise_count(buffer)
        return total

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
    passed = chosen_sum < max_cost_ratio * mean_sum
    row_repeats = np.full(n_rows, stride)
    row_repeats[-1] = height - (n_rows - 1) * stride
    col_repeats = np.full(n_cols, stride)
    col_repeats[-1] = width - (n_cols - 1) * stride
    return np.repeat(np.repeat(passed, row_repeats, axis=0), col_repeats, axis=1)


def _match_opencv(left, right, rounded, allowed, *, half_width, block_size, margin,
                  uniqueness, lr_tolerance, subpixel, census_block_size, presmooth_sigma,
                  max_cost_ratio, evidence_window, evidence_stride):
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
    (:func:`_evidence_on_lattice`) unless ``max_cost_ratio`` is None.

    Cost: one call per rectangle; time scales as the sum over rectangles of
    ``(h + 2 margin) (w + 2 margin) n`` cost evaluations, independent of
    the scene's disparity range, plus ``H W (2 half_width + 1) / stride^2``
    census Hamming distances for the evidence test.  A prior that is not
    piecewise constant gives one rectangle per run of equal values, which
    is correct but slow.
    """
    height, width = left.shape
    left = np.asarray(left)
    right = np.asarray(right)
    if left.dtype != np.uint8 or right.dtype != np.uint8:
        left = np.clip(np.rint(left), 0, 255).astype(np.uint8)
        right = np.clip(np.rint(right), 0, 255).astype(np.uint8)
    n_disp = 16 * int(np.ceil((2 * half_width + 1) / 16))
    # Rectangles of allowed pixels and one prior, trimmed to the columns whose
    # clipped window 0 .. col is not empty (p - half_width <= col, p + half_width >= 0).
    rectangles = [(r0, r1, max(c0, p - half_width), c1, p)
                  for r0, r1, c0, c1, p in _constant_prior_rectangles(rounded, allowed)
                  if p + half_width >= 0 and max(c0, p - half_width) < c1]
    reach = max((abs(p) for *_, p in rectangles), default=0) + half_width
    pad = n_disp + margin + reach + 1
    left_p = cv2.copyMakeBorder(left, 0, 0, pad, pad, cv2.BORDER_REPLICATE)
    right_p = cv2.copyMakeBorder(right, 0, 0, pad, pad, cv2.BORDER_REPLICATE)
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=n_disp, blockSize=block_size,
        P1=8 * block_size * block_size, P2=32 * block_size * block_size,
        disp12MaxDiff=max(int(np.ceil(lr_tolerance)), 0),
        uniquenessRatio=int(round(100 * uniqueness)), speckleWindowSize=0, speckleRange=0)
    disparity = np.full((height, width), np.nan, dtype=np.float32)
    searched_min = np.full((height, width), -1, dtype=np.int32)
    searched_max = np.full((height, width), -1, dtype=np.int32)
    computed_min = np.full((height, width), -1, dtype=np.int32)
    computed_max = np.full((height, width), -1, dtype=np.int32)
    evaluations = 0
    for r0, r1, c0, c1, p in rectangles:
        d0 = p - half_width
        top, bottom = max(r0 - margin, 0), min(r1 + margin, height)
        x0, x1 = c0 - margin - n_disp, min(c1 + margin, width)
        fixed_point = matcher.compute(left_p[top:bottom, x0 + pad:x1 + pad],
                                      right_p[top:bottom, x0 - d0 + pad:x1 - d0 + pad])
        fixed_point = fixed_point[r0 - top:r1 - top, c0 - x0:c1 - x0]
        # StereoSGBM computes costs only from column n_disp on (the padding has none)
        evaluations += (bottom - top) * max(x1 - x0 - n_disp, 0) * n_disp
        # The window per column, clipped so that the right pixel (r, c - d)
        # exists; accepted: lowest + 0.5 (0 where clipped at 0) .. highest - 0.5,
        # tested on the 4-fractional-bit output relative to d0.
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
        disparity[r0:r1, c0:c1] = np.where(ok, values, np.float32(np.nan))
        searched_min[r0:r1, c0:c1] = lowest
        searched_max[r0:r1, c0:c1] = highest
        computed_min[r0:r1, c0:c1] = d0
        computed_max[r0:r1, c0:c1] = d0 + n_disp - 1
    valid = ~np.isnan(disparity)
    if max_cost_ratio is not None and valid.any():
        valid &= _evidence_on_lattice(left, right, disparity, searched_min, searched_max,
                                      block_size=census_block_size, presmooth_sigma=presmooth_sigma,
                                      evidence_window=evidence_window,
                                      max_cost_ratio=max_cost_ratio, stride=evidence_stride)
        disparity[~valid] = np.nan
    return MatchResult(
        disparity=disparity,
        valid=valid,
        cost=np.full((height, width), np.nan, dtype=np.float32),
        searched_min=searched_min,
        searched_max=searched_max,
        evaluations=int(evaluations),
        backend="opencv",
        computed_min=computed_min,
        computed_max=computed_max,
    )


# --------------------------------------------------------------------------
# geometry of a parallel-axis pair


def disparity_to_points(disparity, *, focal_px, baseline_m, principal_point):
    """Back-project a left-image disparity map to 3-D points.

    Parallel optical axes only (the paper's stereo module, Section 6.2).

    Parameters
    ----------
    disparity : (H, W) float ndarray, px
        Left-image disparity; NaN or <= 0 where there is no point.
    focal_px : float, px
        Focal length in pixels (both cameras).
    baseline_m : float, m
        Distance between the optic points.
    principal_point : (2,) sequence of float, px
        ``(cx, cy)``: principal point as (column, row) of the left image.

    Returns
    -------
    points : (H, W, 3) float64 ndarray, m
        ``(X, Y, Z)`` in the left camera frame (x right, y down, z forward):
        ``Z = focal_px * baseline_m / d``, ``X = (col - cx) * Z / focal_px``,
        ``Y = (row - cy) * Z / focal_px``; NaN where ``d`` is NaN or <= 0.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 2.1 and 6.2.
    """
    disparity = np.asarray(disparity, dtype=np.float64)
    if disparity.ndim != 2:
        raise ValueError(f"disparity must be a 2-D (H, W) array; got shape {disparity.shape}")
    focal_px, baseline_m = _check_camera(focal_px, baseline_m)
    principal_point = np.asarray(principal_point, dtype=np.float64)
    if principal_point.shape != (2,) or not np.all(np.isfinite(principal_point)):
        raise ValueError(
            f"principal_point must be (cx, cy) in px; got {principal_point.tolist()!r}"
        )
    cx, cy = principal_point
    height, width = disparity.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(disparity > 0, focal_px * baseline_m / disparity, np.nan)
    row, col = np.mgrid[0:height, 0:width].astype(np.float64)
    points = np.empty((height, width, 3), dtype=np.float64)
    points[..., 0] = (col - cx) * depth / focal_px
    points[..., 1] = (row - cy) * depth / focal_px
    points[..., 2] = depth
    return points


def depth_to_disparity(depth_m, *, focal_px, baseline_m):
    """Disparity of points at given depths for a parallel-axis pair.

    Parameters
    ----------
    depth_m : float or ndarray, m
        Depth Z along the optical axis.
    focal_px : float, px
        Focal length in pixels.
    baseline_m : float, m
        Distance between the optic points.

    Returns
    -------
    disparity : float or ndarray (shape of ``depth_m``), px
        ``focal_px * baseline_m / depth_m``; NaN where depth is not finite
        or <= 0.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 2.1.
    """
    focal_px, baseline_m = _check_camera(focal_px, baseline_m)
    depth = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        disparity = np.where(np.isfinite(depth) & (depth > 0),
                             focal_px * baseline_m / depth, np.nan)
    return disparity if disparity.ndim else float(disparity)


def _check_camera(focal_px, baseline_m):
    focal_px = float(focal_px)
    baseline_m = float(baseline_m)
    if not (np.isfinite(focal_px) and focal_px > 0):
        raise ValueError(f"focal_px must be a positive number of px; got {focal_px}")
    if not (np.isfinite(baseline_m) and baseline_m > 0):
        raise ValueError(f"baseline_m must be a positive length in m; got {baseline_m}")
    return focal_px, baseline_m
