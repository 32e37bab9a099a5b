"""Several initial disparity estimates per pixel, chosen by local matching cost.

An extension of the full-grid seeding of :mod:`vsrlib.observer.estimate.seeds` (the paper uses one
estimate per grid cell, Section 6.3). A 10 x 10 focus grid at 17.5 mm gives one depth
per cell, and a cell's single window misses the surface in two common cases:

* the cell straddles a depth edge (the barrel against the wall): the focus criterion of
  a mixed cell peaks between the two depths, so neither surface lies in the window;
* the surface is steeply slanted in the image (the table top, seen nearly edge on): its
  disparity changes by tens of pixels across one cell, more than a window holds.

The hypotheses here answer both: the cell's own estimate, the bilinear interpolation of
the cells' disparities between cell centres (exact for a plane, whose disparity is
linear in the image of a parallel pair), and the estimates of the four neighbouring
cells (one of which lies on each side of a depth edge). The seeded matcher runs once
per hypothesis, each with its usual narrow windows and rejection rules, and each pixel
takes the valid disparity whose census cost, averaged over a small box, is lowest.
Cost grows linearly with the number of hypotheses; the full range is never searched.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5 step 3 and Section 6.3.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from vsrlib.observer.cues.matching.census import smoothed_census
from vsrlib.observer.cues.matching.result import MatchResult
from vsrlib.observer.cues.matching.seeded import match_seeded

__all__ = ["HYPOTHESES", "DEFAULT_HYPOTHESES", "FINE_GRID", "check_hypotheses", "hypothesis_priors", "fine_prior",
           "local_census_cost", "local_census_costs", "match_hypotheses"]

#: The hypotheses :func:`hypothesis_priors` knows.
HYPOTHESES = ("cell", "bilinear", "left", "right", "up", "down")

#: Those the full-grid mode tries by default: all of them. On the lab scene (a full-grid
#: view of the barrel, the wall and the table top at 17.5 mm, seed 0) the share of the
#: stereo-visible pixels merged within 1 % of the true depth is 0.57 with the cell alone,
#: 0.69 with the cell and its four neighbours and 0.72 with "bilinear" too, which alone
#: recovers part of the table top (0.18 of it, against 0.001).
DEFAULT_HYPOTHESES = HYPOTHESES

FINE_GRID = (63, 63)
"""The fine focus lattice of the ``fine`` hypothesis (``estimate_local_surface(fine_grid=FINE_GRID)``,
the sweep's ``fine_focus`` rows): windows of 16 px every 8 px
(:func:`vsrlib.observer.cues.focus_grid.overlapping_windows`), measured on the coarse grid's own
sweep. On the thin-occluders scene (first full-grid view at 17.5 mm, seed 0) 16 px cells
wholly on the nearest pole (18 px wide at 1.76 m) range it 1.4 to 3.6 % long, a disparity
3 to 8 px short of its 216 px, at or inside the matcher's 6 px window, where every 10 x 10
cell there lies on the wall behind (108 px); a 16 px tiling cut another pole (18 px) into
two mixed halves, hence the overlap."""

_NEIGHBOUR = {"left": (0, -1), "right": (0, 1), "up": (-1, 0), "down": (1, 0)}


def check_hypotheses(hypotheses) -> tuple:
    """Hypothesis names as a tuple, checked.

    Parameters
    ----------
    hypotheses : str or sequence of str
        One name or several, from :data:`HYPOTHESES`.

    Returns
    -------
    tuple of str
        The names in the order given.

    Raises
    ------
    ValueError
        The sequence is empty, a name is unknown or a name repeats.
    """
    if isinstance(hypotheses, str):
        hypotheses = (hypotheses,)
    hypotheses = tuple(hypotheses)
    unknown = [h for h in hypotheses if h not in HYPOTHESES]
    if not hypotheses or unknown or len(set(hypotheses)) != len(hypotheses):
        raise ValueError(f"hypotheses must be distinct names from {HYPOTHESES}, got {hypotheses!r}")
    return hypotheses


def _cell_index(image_shape, grid_shape):
    (H, W), (n, m) = image_shape, grid_shape
    return np.arange(H) * n // H, np.arange(W) * m // W


def _blockwise(image: np.ndarray, block) -> np.ndarray:
    """Each (rows x cols) block of ``image`` set to its centre value."""
    bh, bw = block
    H, W = image.shape
    r = np.minimum((np.arange(H) // bh) * bh + bh // 2, H - 1)
    c = np.minimum((np.arange(W) // bw) * bw + bw // 2, W - 1)
    return image[r[:, None], c[None, :]]


def hypothesis_priors(cell_disparity, cell_mask, *, image_shape=(512, 512), hypotheses=HYPOTHESES,
                      block=(4, 16)) -> dict:
    """Per-pixel initial disparities, one map per hypothesis.

    Parameters
    ----------
    cell_disparity : (n, m) float ndarray, px
        Disparity of each grid cell's seed (NaN where there is none).
    cell_mask : (n, m) bool ndarray
        Cells with a seed.
    image_shape : (int, int)
        (H, W) of the images, px.
    hypotheses : sequence of str
        Names from :data:`HYPOTHESES`: ``"cell"`` the cell's own seed; ``"bilinear"``
        bilinear interpolation between cell centres (cells without a seed take their
        nearest seeded cell's value as interpolation support) over the seeded cells;
        ``"left"``, ``"right"``, ``"up"``, ``"down"`` the seed of that neighbouring
        cell over this cell's pixels (also over unseeded cells: an unseeded cell is
        often one that straddles an edge).
    block : (int, int) or None, px
        The bilinear hypothesis is made constant over blocks of (rows, cols), each at
        its centre's value: the OpenCV backend runs one StereoSGBM call per rectangle
        of constant prior, and a smooth prior would give one per pixel run. On the lab
        table top (0.9 px per row) blocks of 4 x 16 keep 0.22 of its pixels against
        0.26 smooth, at 0.2 s per view instead of 0.6 s; 8 x 16 keep 0.10. None keeps
        it smooth.

    Returns
    -------
    dict of str -> (H, W) float ndarray, px
        NaN where the hypothesis offers nothing.
    """
    hypotheses = check_hypotheses(hypotheses)
    cell_disparity = np.asarray(cell_disparity, float)
    cell_mask = np.asarray(cell_mask, bool)
    if cell_disparity.ndim != 2 or cell_mask.shape != cell_disparity.shape:
        raise ValueError(f"cell_disparity and cell_mask must be (n, m) arrays of one shape, got "
                         f"{cell_disparity.shape} and {cell_mask.shape}")
    seeded = cell_mask & np.isfinite(cell_disparity)
    n, m = cell_disparity.shape
    H, W = image_shape
    rows, cols = _cell_index(image_shape, (n, m))
    cells = np.where(seeded, cell_disparity, np.nan)
    out = {}
    for name in hypotheses:
        if name == "cell":
            out[name] = cells[rows[:, None], cols[None, :]]
        elif name == "bilinear":
            if not seeded.any():
                out[name] = np.full((H, W), np.nan)
                continue
            nearest = ndimage.distance_transform_edt(~seeded, return_distances=False, return_indices=True)
            support = cells[tuple(nearest)].astype(np.float32)
            # cv2.resize with INTER_LINEAR puts cell values at cell centres
            smooth = cv2.resize(support, (W, H), interpolation=cv2.INTER_LINEAR).astype(float)
            if block is not None:
                smooth = _blockwise(smooth, block)
            out[name] = np.where(seeded[rows[:, None], cols[None, :]], smooth, np.nan)
        else:
            di, dj = _NEIGHBOUR[name]
            shifted = np.full((n, m), np.nan)
            src = cells[max(di, 0):n + min(di, 0), max(dj, 0):m + min(dj, 0)]
            shifted[max(-di, 0):n + min(-di, 0), max(-dj, 0):m + min(-dj, 0)] = src
            out[name] = shifted[rows[:, None], cols[None, :]]
    return out


def fine_prior(depth_m, confidence, windows, *, focal_px: float, baseline_m: float, image_shape=(512, 512),
               min_confidence: float = 0.2) -> np.ndarray:
    """The ``fine`` hypothesis: each pixel takes the disparity of the fine window centred nearest it.

    A coarse cell's window straddles a thin surface (a pole, a slat) and its focus peak
    is the wall's behind; a fine cell lying on the thin surface sees it alone. The fine
    grid comes from the same sweep (:func:`vsrlib.observer.cues.focus_grid.focus_grid`,
    ``fine_grid``), so the hypothesis costs one more matching run and no frame.

    Parameters
    ----------
    depth_m, confidence : (n, m) float ndarray
        The fine grid's focus depths (m, NaN where no peak) and peak prominences.
    windows : list of (row, col, height, width)
        Its n * m windows, row-major on a regular lattice (``FocusGrid.cell_windows``).
    focal_px : float, px
    baseline_m : float, m
    image_shape : (int, int)
    min_confidence : float
        Cells below this prominence offer nothing (NaN).

    Returns
    -------
    (H, W) float ndarray, px
        NaN where the cell has no confident depth.
    """
    depth_m = np.asarray(depth_m, float)
    confidence = np.asarray(confidence, float)
    if depth_m.ndim != 2 or confidence.shape != depth_m.shape:
        raise ValueError(f"depth_m and confidence must be (n, m) arrays of one shape, got {depth_m.shape} "
                         f"and {confidence.shape}")
    n, m = depth_m.shape
    if len(windows) != n * m:
        raise ValueError(f"windows must hold the grid's {n * m} windows, got {len(windows)}")
    ok = np.isfinite(depth_m) & (depth_m > 0) & (confidence >= min_confidence)
    with np.errstate(divide="ignore", invalid="ignore"):
        cells = np.where(ok, focal_px * baseline_m / depth_m, np.nan)
    win = np.asarray(windows, float).reshape(n, m, 4)
    centre_rows, centre_cols = win[:, 0, 0] + win[:, 0, 2] / 2, win[0, :, 1] + win[0, :, 3] / 2
    rows = _nearest(centre_rows, np.arange(image_shape[0]) + 0.5)
    cols = _nearest(centre_cols, np.arange(image_shape[1]) + 0.5)
    return cells[rows[:, None], cols[None, :]]


def _nearest(centres: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Index of the nearest of the increasing ``centres`` to each of ``x``."""
    i = np.clip(np.searchsorted(centres, x), 1, max(len(centres) - 1, 1))
    if len(centres) == 1:
        return np.zeros(len(x), int)
    return np.where(np.abs(x - centres[i - 1]) <= np.abs(centres[i] - x), i - 1, i)


def local_census_cost(left, right, disparity, *, block_size=7, box=9, presmooth_sigma=0.7) -> np.ndarray:
    """Census Hamming cost of a disparity map, averaged over a box, (H, W) float.

    ``inf`` where the disparity is NaN or its right pixel ``(r, c - d)`` lies off the
    image. The same census as :func:`vsrlib.observer.cues.matching.seeded.match_seeded` (``block_size``,
    ``presmooth_sigma``), at the rounded disparity.
    """
    return local_census_costs(left, right, (disparity,), block_size=block_size, box=box,
                              presmooth_sigma=presmooth_sigma)[0]


def local_census_costs(left, right, disparities, *, block_size=7, box=9, presmooth_sigma=0.7) -> list:
    """:func:`local_census_cost` of several disparity maps of one pair (one census of it)."""
    census = _census_pair(left, right, block_size, presmooth_sigma)
    return [_box_cost(*census, np.asarray(d, float), box) for d in disparities]


def _census_pair(left, right, block_size, presmooth_sigma):
    """Census transforms of both images (float32, smoothed as the matcher does)."""
    return (smoothed_census(np.asarray(left, np.float32), block_size, presmooth_sigma=presmooth_sigma),
            smoothed_census(np.asarray(right, np.float32), block_size, presmooth_sigma=presmooth_sigma))


def _box_cost(census_left, census_right, disparity, box):
    H, W = disparity.shape
    d = np.rint(np.nan_to_num(disparity, nan=-1.0)).astype(np.int64)
    col = np.arange(W)[None, :] - d
    ok = np.isfinite(disparity) & (d >= 0) & (col >= 0)
    flat = (np.arange(H)[:, None] * W + np.clip(col, 0, W - 1)).ravel()
    hamming = np.zeros(H * W, np.float32)
    for word_left, word_right in zip(census_left, census_right):
        hamming += np.bitwise_count(word_left ^ word_right[flat])
    hamming = np.where(ok, hamming.reshape(H, W), 0.0).astype(np.float32)
    total = cv2.boxFilter(hamming, -1, (box, box), normalize=False, borderType=cv2.BORDER_CONSTANT)
    count = cv2.boxFilter(ok.astype(np.float32), -1, (box, box), normalize=False, borderType=cv2.BORDER_CONSTANT)
    return np.where(ok, total / np.maximum(count, 1.0), np.inf)


def match_hypotheses(left, right, priors: dict, *, half_width=6, mask=None, backend="numpy",
                     box=9, **matcher_options):
    """Run the seeded matcher once per hypothesis and keep, per pixel, the best.

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        Rectified parallel pair.
    priors : dict of str -> (H, W) float ndarray, px
        From :func:`hypothesis_priors`; hypotheses whose prior is NaN everywhere (or
        outside ``mask``) are skipped.
    half_width : int, px
        Search half-width of every run.
    mask : (H, W) bool ndarray, optional
        Where matching is allowed at all (default everywhere).
    backend : str
        :func:`vsrlib.observer.cues.matching.seeded.match_seeded` backend.
    box : int, px
        Side of the box over which the census cost of a candidate is averaged.
    **matcher_options
        Further options of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`.

    Returns
    -------
    result : MatchResult
        Disparity and validity of the chosen candidates; ``searched_min`` and
        ``searched_max`` span every window searched at a pixel; ``evaluations`` sums
        the runs; ``cost`` is the box-averaged census cost of the chosen disparity.
    source : (H, W) int8 ndarray
        Index into ``list(priors)`` of the hypothesis each pixel took; -1 where none.
    """
    if not isinstance(priors, dict) or not priors:
        raise ValueError("priors must be a non-empty dict of hypothesis name -> (H, W) prior")
    H, W = np.shape(left)
    allowed = np.ones((H, W), bool) if mask is None else np.asarray(mask, bool)
    best_cost = np.full((H, W), np.inf)
    disparity = np.full((H, W), np.nan, np.float32)
    source = np.full((H, W), -1, np.int8)
    searched_min = np.full((H, W), -1, np.int32)
    searched_max = np.full((H, W), -1, np.int32)
    evaluations = 0
    census = _census_pair(left, right, matcher_options.get("block_size", 7),
                          matcher_options.get("presmooth_sigma", 0.7))
    for index, (name, prior) in enumerate(priors.items()):
        prior = np.asarray(prior, float)
        if prior.shape != (H, W):
            raise ValueError(f"prior {name!r} has shape {prior.shape}, the images {(H, W)}")
        if not (allowed & np.isfinite(prior)).any():
            continue
        result = match_seeded(left, right, prior, half_width=half_width, mask=allowed, backend=backend,
                              **matcher_options)
        evaluations += result.evaluations
        searched = result.searched_min >= 0
        grow = searched & (searched_min < 0)
        searched_min[grow] = result.searched_min[grow]
        searched_max[grow] = result.searched_max[grow]
        both = searched & ~grow
        searched_min[both] = np.minimum(searched_min[both], result.searched_min[both])
        searched_max[both] = np.maximum(searched_max[both], result.searched_max[both])
        cost = np.where(result.valid, _box_cost(*census, result.disparity, box), np.inf)
        better = cost < best_cost
        best_cost[better] = cost[better]
        disparity[better] = result.disparity[better]
        source[better] = index
    valid = np.isfinite(disparity)
    merged = MatchResult(disparity=disparity, valid=valid,
                         cost=np.where(valid, best_cost, np.nan).astype(np.float32),
                         searched_min=searched_min, searched_max=searched_max, evaluations=int(evaluations),
                         backend=backend, computed_min=searched_min.copy(), computed_max=searched_max.copy())
    return merged, source
