"""The seeded matcher's entry point: :func:`match_seeded`.

It checks the options, turns the coarse prior into per-pixel search windows (the
pixels with a prior, inside the mask; the prior rounded to whole pixels), runs one of
the :data:`BACKENDS` (:mod:`vsrlib.observer.cues.matching.opencv_backend`, the default,
or the numpy reference :mod:`vsrlib.observer.cues.matching.sgm`) and, if asked, the
final sub-pixel refinement (:mod:`vsrlib.observer.cues.matching.refine`), never leaving
the searched windows.

*Sub-pixel refinement.*  Both backends estimate sub-pixel disparity by a parabola
through whole-pixel costs, which is biased towards whole pixels.  ``refine_window``
(off by default, on in the lab pipeline,
:data:`vsrlib.observer.estimate.stereo.REFINE_WINDOW_PX`) adds one local least-squares
step along the epipolar line: on a frontal plane between whole pixels the mean error
falls from about 0.2 to 0.05 px; on surfaces slanted along the rows it does not help.
It costs about 20 ms per 512 x 512 pair and moves no disparity out of its window.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
       focus, camera vergence, and stereo", ICCV 1988, Section 5 step 3 ("these
       estimates need only to be accurate enough for stereo to receive appropriate
       search windows along the epipolar lines").
"""

from __future__ import annotations

import numpy as np

from vsrlib.common.validate import check_number
from vsrlib.observer.cues.matching.census import MAX_BLOCK_SIZE
from vsrlib.observer.cues.matching.opencv_backend import match_opencv
from vsrlib.observer.cues.matching.refine import refine_disparity
from vsrlib.observer.cues.matching.result import MatchResult, check_pair
from vsrlib.observer.cues.matching.sgm import MAX_P2, match_numpy

__all__ = ["BACKENDS", "match_seeded"]

#: Implementations of :func:`match_seeded` (see its ``backend`` option).
BACKENDS = ("numpy", "opencv")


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
        :func:`vsrlib.observer.cues.matching.opencv_backend.match_opencv`); only
        disparities inside each pixel's window
        are accepted, with the window-edge test (i), SGBM's own uniqueness
        test (``uniqueness`` as its ratio), left-right check
        (``lr_tolerance``) and the evidence test (iii) on a lattice of
        stride ``evidence_stride`` (see :mod:`vsrlib.observer.cues.matching.opencv_backend`
        for how it differs);
        ``block_size`` is the evidence test's census; ``p1``, ``p2`` and
        ``paths`` do not apply.  ``"numpy"`` (the reference,
        :func:`vsrlib.observer.cues.matching.sgm.match_numpy`): census costs,
        the SGM recursion and all four rejection tests per pixel,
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
        (:func:`vsrlib.observer.cues.matching.refine.refine_disparity`, one step,
        both backends; odd, 3 to 31).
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
    TypeError
        If ``uniqueness``, ``lr_tolerance`` or ``presmooth_sigma`` is not a number.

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
    _check_refine_window(refine_window)
    left, right = check_pair(left, right)
    prior = np.asarray(initial_disparity, dtype=np.float64)
    if prior.shape != left.shape:
        raise ValueError(
            f"initial_disparity must have the images' shape {left.shape}; "
            f"got {prior.shape}"
        )
    half_width, block_size, evidence_window = _check_windows(half_width, block_size, evidence_window)
    p1, p2, uniqueness, lr_tolerance = _check_smoothness(p1, p2, uniqueness, lr_tolerance, paths)
    _check_backend(backend, sgbm_block_size=sgbm_block_size, sgbm_margin=sgbm_margin,
                   evidence_stride=evidence_stride)
    if max_cost_ratio is not None and not max_cost_ratio > 0:
        raise ValueError(f"max_cost_ratio must be > 0 or None; got {max_cost_ratio}")
    presmooth_sigma = check_number("presmooth_sigma", presmooth_sigma, lo=0)
    allowed = _allowed_pixels(prior, mask)
    rounded = _rounded_prior(prior, allowed, half_width)
    if backend == "opencv":
        result = match_opencv(left, right, rounded, allowed, half_width=half_width,
                              block_size=int(sgbm_block_size), margin=int(sgbm_margin),
                              uniqueness=uniqueness, lr_tolerance=lr_tolerance, subpixel=subpixel,
                              census_block_size=block_size, presmooth_sigma=presmooth_sigma,
                              max_cost_ratio=max_cost_ratio, evidence_window=evidence_window,
                              evidence_stride=int(evidence_stride))
    else:
        result = match_numpy(left, right, rounded, allowed, half_width=half_width, block_size=block_size,
                             p1=p1, p2=p2, uniqueness=uniqueness, lr_tolerance=lr_tolerance,
                             subpixel=subpixel, paths=paths, max_cost_ratio=max_cost_ratio,
                             evidence_window=evidence_window, presmooth_sigma=presmooth_sigma)
    if refine_window is not None and subpixel and result.valid.any():
        _refine_within_windows(left, right, result, window=int(refine_window),
                               presmooth_sigma=presmooth_sigma)
    return result


# --------------------------------------------------------------------------
# option checks


def _is_odd_integer(value, lo, hi) -> bool:
    return (not isinstance(value, bool) and int(value) == value and lo <= value <= hi
            and value % 2 == 1)


def _check_refine_window(refine_window):
    if refine_window is not None and not _is_odd_integer(refine_window, 3, 31):
        raise ValueError(f"refine_window must be an odd integer 3..31 px or None; got {refine_window!r}")


def _check_windows(half_width, block_size, evidence_window):
    """The search half-width, census window and evidence box, as ints."""
    if int(half_width) != half_width or half_width < 1:
        raise ValueError(f"half_width must be an integer >= 1 px; got {half_width!r}")
    for name, value in (("block_size", block_size), ("evidence_window", evidence_window)):
        if int(value) != value or value < 3 or value % 2 == 0:
            raise ValueError(f"{name} must be an odd integer >= 3; got {value!r}")
    if block_size > MAX_BLOCK_SIZE:
        raise ValueError(f"block_size must be <= {MAX_BLOCK_SIZE}; got {block_size!r}")
    return int(half_width), int(block_size), int(evidence_window)


def _check_smoothness(p1, p2, uniqueness, lr_tolerance, paths):
    """SGM penalties (rounded to census bits), uniqueness, left-right tolerance, paths."""
    if not 0 <= p1 <= p2 <= MAX_P2:
        raise ValueError(
            f"penalties must satisfy 0 <= p1 <= p2 <= {MAX_P2}; got p1={p1}, p2={p2}"
        )
    uniqueness = check_number("uniqueness", uniqueness, lo=0, hi=1, hi_open=True)
    lr_tolerance = check_number("lr_tolerance", lr_tolerance, lo=0)
    if paths not in (4, 8):
        raise ValueError(f"paths must be 4 or 8; got {paths!r}")
    return int(round(p1)), int(round(p2)), uniqueness, lr_tolerance


def _check_backend(backend, *, sgbm_block_size, sgbm_margin, evidence_stride):
    """The backend's name and, for the opencv backend, its own options."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}; got {backend!r}")
    if backend != "opencv":
        return
    if int(sgbm_block_size) != sgbm_block_size or not 1 <= sgbm_block_size <= 11 or sgbm_block_size % 2 == 0:
        raise ValueError(f"sgbm_block_size must be an odd integer 1..11; got {sgbm_block_size!r}")
    if int(sgbm_margin) != sgbm_margin or sgbm_margin < 0:
        raise ValueError(f"sgbm_margin must be an integer >= 0 px; got {sgbm_margin!r}")
    if int(evidence_stride) != evidence_stride or not 1 <= evidence_stride <= 16:
        raise ValueError(f"evidence_stride must be an integer 1..16 px; got {evidence_stride!r}")


# --------------------------------------------------------------------------
# the prior


def _allowed_pixels(prior, mask):
    """Pixels with a finite prior inside the mask, (H, W) bool; refuses an empty set."""
    finite = np.isfinite(prior)
    if mask is None:
        allowed = finite
    else:
        mask = np.asarray(mask)
        if mask.shape != prior.shape:
            raise ValueError(
                f"mask must have the images' shape {prior.shape}; got {mask.shape}"
            )
        allowed = mask.astype(bool) & finite
    if not allowed.any():
        raise ValueError(
            "mask is empty: no pixel is both masked in and has a finite "
            "initial disparity, so there is nothing to match"
        )
    return allowed


def _rounded_prior(prior, allowed, half_width):
    """The prior rounded to whole pixels, (H, W) int32 (0 where not allowed).

    Refuses a prior whose every window lies outside the disparities ``0 .. W - 1``.
    """
    width = prior.shape[1]
    rounded = np.where(allowed, prior, 0.0)
    rounded = np.rint(rounded, out=rounded).astype(np.int32)
    if not (allowed & (rounded >= -half_width) & (rounded <= width - 1)).any():
        values = prior[allowed]
        raise ValueError(
            f"initial_disparity lies entirely outside the possible disparity "
            f"range 0..{width - 1} px of images {width} px wide (prior spans "
            f"{values.min():.1f}..{values.max():.1f} px, half_width {half_width})"
        )
    return rounded


def _refine_within_windows(left, right, result, *, window, presmooth_sigma):
    """Replace ``result.disparity`` by :func:`refine_disparity`'s, clipped to the searched windows.

    Never leaving the searched window is the guarantee of the seeded search.
    """
    refined = refine_disparity(left, right, result.disparity, window=window,
                               presmooth_sigma=presmooth_sigma)
    low = result.searched_min.astype(np.float32)
    high = result.searched_max.astype(np.float32)
    result.disparity = np.where(result.valid, np.clip(refined, low, high), np.nan).astype(np.float32)
