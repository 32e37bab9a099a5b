"""Real-data check of the seeded matcher on Middlebury 2014 *Motorcycle*.

The virtual head tests the matcher on rendered images; this module checks it
on a real rectified pair with ground truth, the Motorcycle pair that ships
inside scikit-image (:func:`skimage.data.stereo_motorcycle`, no download).
Its truth is a left-image disparity map in pixels with ``inf`` where unknown;
a left pixel ``(r, c)`` matches the right pixel ``(r, c - d)``, the convention
of :mod:`vsrlib.observer.cues.matching`.

The seeded matcher gets what the focus grid of Abbott & Ahuja (1988),
Section 5 step 3, would give it: one coarse disparity per cell of a 10 x 10
grid, rounded to a multiple of ``bin_px``.  A real pair has no focus grid, so
the prior comes from one of two sources, and the comparison names which:

* ``"oracle"`` (:func:`coarse_prior_from_truth`): the cell medians of the
  *true* disparity.  The matcher never sees the truth, but its prior is
  built from it and it is then scored on the same truth, so this row is an
  oracle: an upper bound of what a perfect coarse cue could give;
* ``"pair"`` (:func:`coarse_prior_from_pair`): the cell medians of a
  full-range StereoSGBM match of the pair reduced ``factor`` times, computed
  from the two images alone (no truth), so the comparison with full-range
  SGBM at full resolution is fair; its cost is counted in the row.

OpenCV's StereoSGBM over the full disparity range is the baseline. The
disparity range (``16 * ceil((max + 1) / 16)`` of the truth) is the dataset's
stated search range, used by every method alike.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic
       integration of focus, camera vergence, and stereo", ICCV 1988,
       Section 5 step 3.
.. [2] D. Scharstein et al., "High-resolution stereo datasets with
       subpixel-accurate ground truth", GCPR 2014 (Middlebury 2014).
.. [3] H. Hirschmuller, "Stereo processing by semiglobal matching and mutual
       information", IEEE TPAMI 30(2), 2008.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
import pandas as pd

from vsrlib.common.validate import check_number
from vsrlib.observer.cues.matching.seeded import match_seeded

__all__ = [
    "load_motorcycle",
    "coarse_prior_from_truth",
    "coarse_prior_from_pair",
    "PRIORS",
    "bad_pixel_rate",
    "density",
    "sgbm_full_range",
    "compare_on_motorcycle",
]


def load_motorcycle(*, downsample=1):
    """Grey Motorcycle pair and its truth.

    Parameters
    ----------
    downsample : int
        Integer reduction factor (1 = the 500 x 741 pair as shipped).  Images
        are reduced with area averaging, the truth by taking every
        ``downsample``-th pixel and dividing disparities by ``downsample``.

    Returns
    -------
    left, right : (H, W) uint8 ndarray
        Grey images (``cv2.cvtColor`` RGB to grey).
    disparity : (H, W) float32 ndarray, px
        True left disparity; ``inf`` where unknown.
    """
    import skimage.data

    if int(downsample) != downsample or downsample < 1:
        raise ValueError(f"downsample must be an integer >= 1; got {downsample!r}")
    downsample = int(downsample)
    left_rgb, right_rgb, truth = skimage.data.stereo_motorcycle()
    left = cv2.cvtColor(left_rgb, cv2.COLOR_RGB2GRAY)
    right = cv2.cvtColor(right_rgb, cv2.COLOR_RGB2GRAY)
    truth = np.asarray(truth, dtype=np.float32)
    if downsample > 1:
        height, width = left.shape[0] // downsample, left.shape[1] // downsample
        left = cv2.resize(left, (width, height), interpolation=cv2.INTER_AREA)
        right = cv2.resize(right, (width, height), interpolation=cv2.INTER_AREA)
        truth = truth[::downsample, ::downsample][:height, :width] / downsample
    return left, right, truth


def _grid_edges(length, cells):
    return np.rint(np.linspace(0, length, cells + 1)).astype(int)


def coarse_prior_from_truth(disp_true, *, grid=(10, 10), bin_px=8):
    """Coarse per-cell prior, as a focus grid would give it.

    Parameters
    ----------
    disp_true : (H, W) float ndarray, px
        True disparity; non-finite (``inf`` or NaN) where unknown.
    grid : (2,) tuple of int
        Number of cells ``(rows, cols)``; cell edges at
        ``round(linspace(0, H, rows + 1))`` and likewise for columns.
    bin_px : float, px
        The cell's median truth is rounded to the nearest multiple of
        ``bin_px`` (halves round up).

    Returns
    -------
    prior : (H, W) float64 ndarray, px
        Each pixel holds its cell's rounded median; NaN in a cell with no
        finite truth.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3 and 6.3
           (the 10 x 10 grid of coarse depth estimates).
    """
    disp_true = np.asarray(disp_true, dtype=np.float64)
    if disp_true.ndim != 2:
        raise ValueError(f"disp_true must be a 2-D (H, W) array; got shape {disp_true.shape}")
    grid = tuple(grid)
    if len(grid) != 2 or any(int(n) != n or n < 1 for n in grid):
        raise ValueError(f"grid must be two integers >= 1 (rows, cols); got {grid!r}")
    height, width = disp_true.shape
    if grid[0] > height or grid[1] > width:
        raise ValueError(f"grid {grid} has more cells than the image {disp_true.shape} has pixels")
    if not bin_px > 0:
        raise ValueError(f"bin_px must be > 0 px; got {bin_px!r}")
    prior = np.full((height, width), np.nan)
    row_edges = _grid_edges(height, int(grid[0]))
    col_edges = _grid_edges(width, int(grid[1]))
    for r0, r1 in zip(row_edges[:-1], row_edges[1:]):
        for c0, c1 in zip(col_edges[:-1], col_edges[1:]):
            cell = disp_true[r0:r1, c0:c1]
            known = cell[np.isfinite(cell)]
            if known.size:
                prior[r0:r1, c0:c1] = bin_px * np.floor(np.median(known) / bin_px + 0.5)
    return prior


def _check_pair_of_maps(disp_est, disp_true):
    disp_est = np.asarray(disp_est, dtype=np.float64)
    disp_true = np.asarray(disp_true, dtype=np.float64)
    if disp_est.shape != disp_true.shape:
        raise ValueError(
            f"disp_est and disp_true must have the same shape; got {disp_est.shape} "
            f"and {disp_true.shape}"
        )
    known = np.isfinite(disp_true)
    if not known.any():
        raise ValueError("disp_true has no finite value: nothing to score")
    return disp_est, disp_true, known


def bad_pixel_rate(disp_est, disp_true, *, threshold=2.0):
    """Fraction of pixels with known truth whose estimate is bad.

    Parameters
    ----------
    disp_est : (H, W) float ndarray, px
        Estimated disparity; NaN (or any non-finite value) where there is
        no estimate.
    disp_true : (H, W) float ndarray, px
        True disparity; non-finite where unknown (excluded).
    threshold : float, px
        A pixel is bad if ``|disp_est - disp_true| > threshold`` or it has no
        estimate (Middlebury's "bad 2.0" for ``threshold=2``, all pixels).

    Returns
    -------
    rate : float
        In [0, 1].
    """
    disp_est, disp_true, known = _check_pair_of_maps(disp_est, disp_true)
    estimate = disp_est[known]
    with np.errstate(invalid="ignore"):
        good = np.isfinite(estimate) & (np.abs(estimate - disp_true[known]) <= threshold)
    return float(1.0 - good.mean())


def density(disp_est, disp_true):
    """Fraction of pixels with known truth that have a finite estimate.

    Parameters
    ----------
    disp_est, disp_true : (H, W) float ndarray, px
        As in :func:`bad_pixel_rate`.

    Returns
    -------
    fraction : float
        In [0, 1].
    """
    disp_est, disp_true, known = _check_pair_of_maps(disp_est, disp_true)
    return float(np.isfinite(disp_est[known]).mean())


def sgbm_full_range(left, right, *, num_disparities, block_size=5):
    """OpenCV StereoSGBM over disparities ``0 .. num_disparities - 1``.

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        Rectified grey pair.
    num_disparities : int, px
        Positive multiple of 16 (OpenCV's requirement).
    block_size : int, px
        Odd matching block size; P1 = 8 * block_size**2, P2 = 32 *
        block_size**2 (OpenCV's recommended values for one channel).

    Returns
    -------
    disparity : (H, W) float32 ndarray, px
        NaN where SGBM reports no disparity.
    """
    if int(num_disparities) != num_disparities or num_disparities < 16 or num_disparities % 16:
        raise ValueError(
            f"num_disparities must be a positive multiple of 16; got {num_disparities!r}"
        )
    matcher = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=int(num_disparities),
        blockSize=int(block_size),
        P1=8 * block_size * block_size,
        P2=32 * block_size * block_size,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
    )
    fixed_point = matcher.compute(left, right)  # int16, 4 fractional bits
    disparity = fixed_point.astype(np.float32) / 16.0
    disparity[fixed_point < 0] = np.nan
    return disparity


def coarse_prior_from_pair(left, right, *, num_disparities, factor=4, grid=(10, 10), bin_px=8,
                           block_size=5):
    """Coarse per-cell prior from the pair itself: a reduced full-range match.

    The pair is reduced ``factor`` times (area averaging), matched by
    :func:`sgbm_full_range` over the reduced range, and each grid cell gets the
    median of the matched disparities that fall in it (scaled back by
    ``factor``), rounded as in :func:`coarse_prior_from_truth`.  No truth is
    read: this is the non-oracle prior.

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        Rectified grey pair.
    num_disparities : int, px
        Full-resolution search range (a positive multiple of 16).
    factor : int
        Reduction of the pair (>= 2); the reduced match costs about
        ``1 / factor**3`` of the full-range one.
    grid : (2,) tuple of int
        Cells ``(rows, cols)``.
    bin_px : float, px
        Rounding of each cell's median.
    block_size : int, px
        Block size of the reduced match.

    Returns
    -------
    prior : (H, W) float64 ndarray, px
        NaN in a cell where the reduced match found nothing.
    evaluations : int
        Matching-cost evaluations of the reduced match, (pixel, disparity) pairs.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 3 (stereo needs a
           coarse initial estimate) and Section 5 step 3.
    """
    factor = check_number("factor", factor, lo=2, integer=True)
    height, width = left.shape
    small = (width // factor, height // factor)
    reduced = [cv2.resize(image, small, interpolation=cv2.INTER_AREA) for image in (left, right)]
    reduced_range = 16 * int(np.ceil(num_disparities / factor / 16.0))
    coarse = sgbm_full_range(*reduced, num_disparities=reduced_range, block_size=block_size)
    full = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_NEAREST) * factor
    prior = coarse_prior_from_truth(np.where(np.isfinite(full), full, np.inf), grid=grid, bin_px=bin_px)
    return prior, int(coarse.size * reduced_range)


PRIORS = ("oracle", "pair")
"""Sources of the seeded matcher's coarse prior in :func:`compare_on_motorcycle`."""


def _motorcycle_runs(left, right, truth, *, backends, priors, grid, bin_px, pair_factor, half_width,
                     num_disparities, sgbm_block_size, options):
    """name -> callable returning (disparity, labels, evaluations), one per method."""
    oracle = coarse_prior_from_truth(truth, grid=grid, bin_px=bin_px)

    def seeded(backend, source):
        if source == "oracle":
            prior, prior_evaluations = oracle, 0
        else:  # the prior's own match is part of the method's cost
            prior, prior_evaluations = coarse_prior_from_pair(left, right, num_disparities=num_disparities,
                                                              factor=pair_factor, grid=grid, bin_px=bin_px)
        result = match_seeded(left, right, prior, half_width=half_width, backend=backend, **options)
        return result.disparity, 2 * half_width + 1, result.evaluations + prior_evaluations

    runs = {f"seeded_{backend}_{source}": (lambda backend=backend, source=source: seeded(backend, source))
            for source in priors for backend in backends}
    runs["sgbm_full"] = lambda: (sgbm_full_range(left, right, num_disparities=num_disparities,
                                                 block_size=sgbm_block_size),
                                 num_disparities, left.size * num_disparities)
    return runs


def _timed(runs: dict, repeats: int) -> tuple[dict, dict, dict]:
    """Run each method ``repeats`` times in turn; outputs and median wall and CPU seconds."""
    wall = {name: [] for name in runs}
    cpu = {name: [] for name in runs}
    outputs = {}
    for _ in range(int(repeats)):
        for name, run in runs.items():
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            outputs[name] = run()
            wall[name].append(time.perf_counter() - start_wall)
            cpu[name].append(time.process_time() - start_cpu)
    return outputs, {k: float(np.median(v)) for k, v in wall.items()}, {k: float(np.median(v)) for k, v in cpu.items()}


def compare_on_motorcycle(*, half_width=15, backends=("numpy", "opencv"), priors=PRIORS, grid=(10, 10), bin_px=8,
                          threshold=2.0, downsample=1, repeats=1, sgbm_block_size=5, pair_factor=4,
                          matcher_options=None):
    """Seeded matcher with a coarse prior against full-range StereoSGBM, in one run.

    Deterministic in everything but the timings (no random seed involved).
    With ``repeats > 1`` the methods are timed in turn within each repeat
    (so that other load on the machine hits all of them alike) and the
    median is reported.

    Parameters
    ----------
    half_width : int, px
        Search half-width of the seeded matcher.  The prior is rounded to
        ``bin_px``, so ``half_width`` must exceed ``bin_px / 2``; the default
        15 leaves 11 px for the depth spread inside a grid cell, and
        ``2 * 15 + 1 = 31`` labels fit in the 32 disparities of one
        StereoSGBM call of the opencv backend.
    backends : sequence of {"numpy", "opencv"}
        Backends of :func:`vsrlib.observer.cues.matching.seeded.match_seeded` to run
        ("opencv" is the matcher's default: StereoSGBM per constant-prior
        rectangle with the lattice evidence test).  The baseline is
        :func:`sgbm_full_range` with the same block size and P1/P2
        convention and OpenCV's usual uniqueness 10 and speckle filter.
    priors : sequence of {"oracle", "pair"}
        Sources of the coarse prior (:data:`PRIORS`, see the module
        docstring): ``"oracle"`` from the truth, ``"pair"`` from a reduced
        match of the pair itself.  Each (prior, backend) is a row
        ``"seeded_<backend>_<prior>"``.
    grid : (2,) tuple of int
        Focus grid ``(rows, cols)`` of the prior.
    bin_px : float, px
        Rounding of the coarse prior.
    threshold : float, px
        Error threshold of :func:`bad_pixel_rate`.
    downsample : int
        Integer reduction of the pair (for quick runs); ``bin_px`` and
        ``half_width`` are in the reduced pixels.
    repeats : int
        Timed runs per method; the median is reported.
    sgbm_block_size : int, px
        Block size of the full-range StereoSGBM baseline.
    pair_factor : int
        Reduction of the pair for the ``"pair"`` prior (:func:`coarse_prior_from_pair`).
    matcher_options : dict, optional
        Further keyword options of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`
        (default: its defaults, the same as for the lab scene).

    Returns
    -------
    table : pandas.DataFrame
        One row per method (``"seeded_<backend>_<prior>"``, then
        ``"sgbm_full"``), columns ``method``, ``prior`` ("oracle", "pair" or
        "none"), ``labels`` (disparities searched per pixel), ``bad2``
        (fraction of known pixels bad at ``threshold``, missing counted as
        bad), ``density``, ``evaluations`` (matching-cost evaluations,
        (pixel, disparity) pairs, the pair prior's own match included),
        ``seconds`` (median wall-clock time of the method, its prior
        included) and ``cpu_seconds`` (median process CPU time).
        ``table.attrs`` records the parameters and the SGBM disparity count.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3.
    """
    from vsrlib.observer.cues.matching.seeded import BACKENDS

    if int(repeats) != repeats or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1; got {repeats!r}")
    if not half_width > bin_px / 2:
        raise ValueError(
            f"half_width {half_width} px does not cover the rounding of a prior "
            f"binned to {bin_px} px (needs > {bin_px / 2})"
        )
    backends, priors = tuple(backends), tuple(priors)
    if not backends or any(b not in BACKENDS for b in backends):
        raise ValueError(f"backends must be a non-empty sequence of {BACKENDS}; got {backends!r}")
    if not priors or any(p not in PRIORS for p in priors):
        raise ValueError(f"priors must be a non-empty sequence of {PRIORS}; got {priors!r}")
    left, right, truth = load_motorcycle(downsample=downsample)
    max_true = float(np.max(truth[np.isfinite(truth)]))
    num_disparities = 16 * int(np.ceil((max_true + 1.0) / 16.0))
    runs = _motorcycle_runs(left, right, truth, backends=backends, priors=priors, grid=grid, bin_px=bin_px,
                            pair_factor=pair_factor, half_width=half_width, num_disparities=num_disparities,
                            sgbm_block_size=sgbm_block_size, options=dict(matcher_options or {}))
    outputs, wall, cpu = _timed(runs, repeats)
    rows = [{"method": name, "prior": name.rsplit("_", 1)[1] if name != "sgbm_full" else "none", "labels": labels,
             "bad2": bad_pixel_rate(disparity, truth, threshold=threshold),
             "density": density(disparity, truth), "evaluations": int(evaluations),
             "seconds": wall[name], "cpu_seconds": cpu[name]}
            for name, (disparity, labels, evaluations) in outputs.items()]
    table = pd.DataFrame(rows, columns=["method", "prior", "labels", "bad2", "density", "evaluations", "seconds",
                                        "cpu_seconds"])
    table.attrs.update({
        "image_shape": left.shape, "half_width": half_width, "seeded_labels": 2 * half_width + 1,
        "backends": backends, "priors": priors, "sgbm_num_disparities": num_disparities, "grid": tuple(grid),
        "bin_px": bin_px, "threshold": threshold, "downsample": downsample, "repeats": repeats,
        "pair_factor": pair_factor,
    })
    return table
