"""Real-data check of the seeded matcher on Middlebury 2014 *Motorcycle*.

The virtual head tests the matcher on rendered images; this module checks it
on a real rectified pair with ground truth, the Motorcycle pair that ships
inside scikit-image (:func:`skimage.data.stereo_motorcycle`, no download).
Its truth is a left-image disparity map in pixels with ``inf`` where unknown;
a left pixel ``(r, c)`` matches the right pixel ``(r, c - d)``, the convention
of :mod:`vsrlib.observer.cues.matching`.

The seeded matcher gets what the focus grid of Abbott & Ahuja (1988),
Section 5 step 3, would give it: one coarse disparity per cell of a 10 x 10
grid, rounded to a multiple of ``bin_px``.  Here that prior is taken from the
truth (:func:`coarse_prior_from_truth`), standing in for focus; the matcher
itself never sees the truth.  OpenCV's StereoSGBM searches the full
disparity range as the baseline.

This is the one module outside :mod:`vsrlib.evaluate` that reads truth and
estimates together; it touches no part of the virtual head.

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

from vsrlib.observer.cues.matching.seeded import match_seeded

__all__ = [
    "load_motorcycle",
    "coarse_prior_from_truth",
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


def compare_on_motorcycle(*, half_width=15, backends=("numpy", "opencv"), grid=(10, 10), bin_px=8,
                          threshold=2.0, downsample=1, repeats=1, sgbm_block_size=5,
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
        Backends of :func:`vsrlib.observer.cues.matching.seeded.match_seeded` to run, each a row
        ``"seeded_<backend>"`` ("opencv" is the matcher's default: StereoSGBM
        per constant-prior rectangle with the lattice evidence test).  The
        baseline is :func:`sgbm_full_range` with the same block size and
        P1/P2 convention and OpenCV's usual uniqueness 10 and speckle filter.
    grid : (2,) tuple of int
        Focus grid ``(rows, cols)`` for :func:`coarse_prior_from_truth`.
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
    matcher_options : dict, optional
        Further keyword options of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`
        (default: its defaults, the same as for the lab scene).

    Returns
    -------
    table : pandas.DataFrame
        One row per method (``"seeded_<backend>"`` for each backend, then
        ``"sgbm_full"``), columns ``method``, ``labels`` (disparities
        searched per pixel), ``bad2`` (fraction of known pixels bad at
        ``threshold``, missing counted as bad), ``density``,
        ``evaluations`` (matching-cost evaluations, (pixel, disparity)
        pairs), ``seconds`` (median wall-clock time of the matching call)
        and ``cpu_seconds`` (median process CPU time).  ``table.attrs``
        records the parameters and the SGBM disparity count.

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
    backends = tuple(backends)
    if not backends or any(b not in BACKENDS for b in backends):
        raise ValueError(f"backends must be a non-empty sequence of {BACKENDS}; got {backends!r}")
    left, right, truth = load_motorcycle(downsample=downsample)
    prior = coarse_prior_from_truth(truth, grid=grid, bin_px=bin_px)
    options = dict(matcher_options or {})
    max_true = float(np.max(truth[np.isfinite(truth)]))
    num_disparities = 16 * int(np.ceil((max_true + 1.0) / 16.0))
    runs = {f"seeded_{backend}": (lambda backend=backend: match_seeded(
        left, right, prior, half_width=half_width, backend=backend, **options)) for backend in backends}
    runs["sgbm_full"] = lambda: sgbm_full_range(left, right, num_disparities=num_disparities,
                                                block_size=sgbm_block_size)
    wall = {name: [] for name in runs}
    cpu = {name: [] for name in runs}
    outputs = {}
    for _ in range(int(repeats)):
        for name, run in runs.items():
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            outputs[name] = run()
            wall[name].append(time.perf_counter() - start_wall)
            cpu[name].append(time.process_time() - start_cpu)
    rows = []
    for name, out in outputs.items():
        if name == "sgbm_full":
            disparity, labels, evaluations = out, num_disparities, left.size * num_disparities
        else:
            disparity, labels, evaluations = out.disparity, 2 * half_width + 1, out.evaluations
        rows.append({"method": name, "labels": labels,
                     "bad2": bad_pixel_rate(disparity, truth, threshold=threshold),
                     "density": density(disparity, truth), "evaluations": int(evaluations),
                     "seconds": float(np.median(wall[name])), "cpu_seconds": float(np.median(cpu[name]))})
    table = pd.DataFrame(rows, columns=["method", "labels", "bad2", "density", "evaluations", "seconds",
                                        "cpu_seconds"])
    table.attrs.update({
        "image_shape": left.shape, "half_width": half_width, "seeded_labels": 2 * half_width + 1,
        "backends": backends, "sgbm_num_disparities": num_disparities, "grid": tuple(grid),
        "bin_px": bin_px, "threshold": threshold, "downsample": downsample, "repeats": repeats,
    })
    return table
