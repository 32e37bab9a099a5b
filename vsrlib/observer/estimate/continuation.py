"""Surface continuation: the planes stereo matched, extended as hypotheses stereo confirms or rejects.

An extension of step 3 (Section 5) by the paper's surface-smoothness criterion (Section
4.1.2 criterion 4, the third term of the criterion of Section 4.2.2): where a surface is
known to extend, its continuation is likely. The surfaces known here are the planes of
the disparity stereo itself matched on the pair (the disparity of a plane is linear in
the image of a parallel pair, ``d = a col + b row + c``), found by RANSAC and refitted by
least squares (:func:`dominant_planes`). Each plane's continuation over the pixels near
its inliers is matched *along the plane* (:func:`match_along_plane`): the right image is
resampled so that the plane's disparity becomes one constant, and the seeded matcher
searches its usual narrow window about that constant, with all its rejection tests, on
the same pair (no frame is grabbed). The hypothesis is confirmed where stereo finds a
match and rejected where it does not (an empty pixel stays empty, a matched one keeps its
first match); nothing is filled in, every new disparity is a measured match
(:func:`grow_matches` says which measurement a pixel keeps).

Matching along the plane is what a surface seen nearly edge on needs (the table top,
whose disparity changes by about a pixel per row): a square window on the unwarped pair
straddles several disparities and the first matching leaves it patchy and biased, while
on the resampled pair the plane's disparity is the same over the whole window.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 4.1.2 (criterion 4, surface
   smoothness), Section 4.2.2 (the criterion's third term) and Section 5 step 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vsrlib.common.validate import check_number
from vsrlib.observer.cues.matching.result import MatchResult
from vsrlib.observer.cues.matching.seeded import match_seeded
from vsrlib.observer.estimate.seed_hypotheses import local_census_cost

__all__ = ["CONTINUATION_PLANES", "Plane", "dominant_planes", "plane_disparity", "match_along_plane",
           "grow_matches"]

CONTINUATION_PLANES = 8
"""Planes whose continuation is tried (``estimate_local_surface(continuation=CONTINUATION_PLANES)``,
the sweep's ``continuation = "planes"``). A lab full-grid view at 17.5 mm holds about as
many (the wall, the table's top and front, bands of the barrel and the box); the table
top was the seventh found on the first view, and each plane costs one more matching of
the pixels near it (0.3 to 0.5 s)."""

_RANSAC_SAMPLES = 20000
_RANSAC_ITERATIONS = 256


@dataclass(frozen=True)
class Plane:
    """A plane of the disparity, ``d = a * col + b * row + c`` (px, image columns and rows).

    Attributes
    ----------
    a : float, px per column
    b : float, px per row
    c : float, px
    inliers : int
        Matched pixels within the tolerance of the plane when it was found.
    rms_px : float, px
        Root-mean-square residual of those inliers.
    """

    a: float
    b: float
    c: float
    inliers: int
    rms_px: float


def plane_disparity(plane: Plane, shape) -> np.ndarray:
    """The plane's disparity at every pixel, (H, W) float px."""
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    return plane.a * cols + plane.b * rows + plane.c


def _fit(cols, rows, d):
    """Least-squares plane (a, b, c) through points; None when degenerate."""
    A = np.column_stack([cols, rows, np.ones_like(cols)])
    coef, _, rank, _ = np.linalg.lstsq(A, d, rcond=None)
    return coef if rank == 3 else None


def _ransac(cols, rows, d, rng, tolerance_px):
    """The plane of most inliers among random triples of a subsample; (a, b, c) or None."""
    n = len(d)
    pick = rng.choice(n, size=min(n, _RANSAC_SAMPLES), replace=False)
    c_s, r_s, d_s = cols[pick], rows[pick], d[pick]
    triples = rng.integers(0, len(pick), size=(_RANSAC_ITERATIONS, 3))
    A = np.stack([c_s[triples], r_s[triples], np.ones(triples.shape)], -1)  # (I, 3, 3)
    usable = np.abs(np.linalg.det(A)) > 1e-6
    if not usable.any():
        return None
    coef = np.linalg.solve(A[usable], d_s[triples][usable][..., None])[..., 0]  # (I', 3)
    residual = np.abs(coef[:, 0:1] * c_s + coef[:, 1:2] * r_s + coef[:, 2:3] - d_s)
    return coef[np.argmax((residual <= tolerance_px).sum(axis=1))]


def dominant_planes(disparity, valid, *, max_planes: int = CONTINUATION_PLANES, min_share: float = 0.01,
                    tolerance_px: float = 0.5, seed: int = 0) -> tuple[list, np.ndarray]:
    """The planes that most matched pixels lie on, one after another (sequential RANSAC).

    Parameters
    ----------
    disparity : (H, W) float ndarray, px
        Matched disparity (ignored where not ``valid``).
    valid : (H, W) bool ndarray
    max_planes : int
        At most this many planes (0 .. 16).
    min_share : float
        A plane needs inliers on at least this share of the image (0 < min_share < 1).
    tolerance_px : float, px
        Largest residual of an inlier.
    seed : int
        Seed of the random triples (the result depends on the data and this only).

    Returns
    -------
    planes : list of Plane
        Most inliers first; each refitted by least squares to its inliers (twice).
    labels : (H, W) int8 ndarray
        Index of the plane each matched pixel was an inlier of; -1 for none.

    Raises
    ------
    ValueError
        Arrays of different shapes or not 2-D; an option out of its range.
    """
    d = np.asarray(disparity, float)
    if d.ndim != 2 or np.shape(valid) != d.shape:
        raise ValueError(f"disparity and valid must be (H, W) arrays of one shape, got {d.shape} and "
                         f"{np.shape(valid)}")
    ok = np.asarray(valid, bool) & np.isfinite(d)
    max_planes = check_number("max_planes", max_planes, lo=0, hi=16, integer=True)
    min_share = check_number("min_share", min_share, lo=0, hi=1, lo_open=True, hi_open=True)
    tolerance_px = check_number("tolerance_px", tolerance_px, lo=0, lo_open=True)
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(ok)
    values = d[rows, cols]
    rows, cols = rows.astype(float), cols.astype(float)
    free = np.ones(len(values), bool)
    labels = np.full(d.shape, -1, np.int8)
    planes = []
    need = int(np.ceil(min_share * d.size))
    while len(planes) < max_planes and free.sum() >= max(need, 3):
        idx = np.flatnonzero(free)
        coef = _ransac(cols[idx], rows[idx], values[idx], rng, tolerance_px)
        if coef is None:
            break
        for _ in range(2):  # refit to the inliers, then count them again
            inl = idx[np.abs(coef[0] * cols[idx] + coef[1] * rows[idx] + coef[2] - values[idx]) <= tolerance_px]
            refit = _fit(cols[inl], rows[inl], values[inl]) if len(inl) >= 3 else None
            if refit is None:
                break
            coef = refit
        residual = coef[0] * cols[idx] + coef[1] * rows[idx] + coef[2] - values[idx]
        inl = idx[np.abs(residual) <= tolerance_px]
        if len(inl) < need:
            break
        rms = float(np.sqrt(np.mean(residual[np.abs(residual) <= tolerance_px] ** 2)))
        labels[rows[inl].astype(int), cols[inl].astype(int)] = len(planes)
        planes.append(Plane(float(coef[0]), float(coef[1]), float(coef[2]), int(len(inl)), rms))
        free[inl] = False
    return planes, labels


def match_along_plane(left, right, plane: Plane, mask, *, half_width: int = 6, backend: str = "opencv",
                      box: int = 9, **matcher_options) -> tuple[MatchResult, np.ndarray]:
    """Seeded matching of ``mask``'s pixels on the pair resampled along ``plane``.

    The right image is resampled so that a point of the plane has one disparity,
    ``K = half_width + 1``, everywhere: ``right_K(row, col) = right(row, col - D + K)``
    with ``D`` the plane's disparity at that column. The matcher searches ``K +-
    half_width`` with every rejection test, and a disparity ``d_K`` found there is
    ``D - K + (1 - a) d_K`` on the pair itself (``a`` the plane's change per column: the
    resampled image's column ``c - d_K`` was taken from ``D`` at that column, not at ``c``).

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        The parallel pair.
    plane : Plane
    mask : (H, W) bool ndarray
        Pixels to match; those whose window would leave the right image are dropped.
    half_width : int, px
    backend : str
        :func:`vsrlib.observer.cues.matching.seeded.match_seeded` backend.
    box : int, px
        Side of the box of the local census cost returned.
    **matcher_options
        Further options of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`.

    Returns
    -------
    result : MatchResult
        Disparities of the original pair (NaN where invalid); ``searched_*`` and
        ``computed_*`` carried to the original pair's disparities by the plane's rounded
        disparity (to within ``|a| half_width`` px); every pixel invalid when no pixel of
        ``mask`` can be matched.
    cost : (H, W) float ndarray
        Census cost of the matches on the resampled pair, averaged over a box
        (:func:`vsrlib.observer.estimate.seed_hypotheses.local_census_cost`); inf where invalid.
    """
    H, W = np.shape(left)
    D = plane_disparity(plane, (H, W))
    k = int(half_width) + 1
    cols = np.arange(W, dtype=float)[None, :]
    reachable = (cols - D - half_width >= 0) & (cols - D + half_width <= W - 1) & (D > 0)
    todo = np.asarray(mask, bool) & reachable
    todo[:, :2 * k + 1] = False  # the resampled pair's windows must fit left of the column
    if not todo.any():
        empty = np.full((H, W), -1, np.int32)
        return (MatchResult(np.full((H, W), np.nan, np.float32), np.zeros((H, W), bool),
                            np.full((H, W), np.nan, np.float32), empty, empty.copy(), 0, backend,
                            empty.copy(), empty.copy()), np.full((H, W), np.inf))
    map_x = (cols - D + k).astype(np.float32)
    map_y = np.broadcast_to(np.arange(H, dtype=np.float32)[:, None], (H, W)).copy()
    warped = cv2.remap(np.ascontiguousarray(right), map_x, map_y, cv2.INTER_CUBIC,
                       borderMode=cv2.BORDER_REPLICATE)
    prior = np.where(todo, float(k), np.nan)
    r = match_seeded(left, warped, prior, half_width=half_width, mask=todo, backend=backend, **matcher_options)
    cost = local_census_cost(left, warped, np.where(r.valid, r.disparity, np.nan), box=box,
                             **{key: matcher_options[key] for key in ("block_size", "presmooth_sigma")
                                if key in matcher_options})
    shift = np.rint(D).astype(np.int32) - k
    # resampled column c' = c - d_K holds right(c' - D(c') + K) and D(c') = D(c) - a d_K: the
    # original disparity is c - (c' - D(c') + K) = D(c) - K + (1 - a) d_K
    r.disparity = np.where(r.valid, D - k + (1.0 - plane.a) * r.disparity, np.nan).astype(np.float32)
    for name in ("searched_min", "searched_max", "computed_min", "computed_max"):
        window = getattr(r, name)
        if window is not None:
            setattr(r, name, np.where(window >= 0, window + shift, -1).astype(np.int32))
    return r, np.where(r.valid, cost, np.inf)


def grow_matches(left, right, result: MatchResult, *, max_planes: int = CONTINUATION_PLANES,
                 reach_px: int = 48, half_width: int = 6, mask=None, backend: str = "opencv", box: int = 9,
                 on_plane_px: float = 0.5, plane_options: dict | None = None,
                 **matcher_options) -> tuple[MatchResult, np.ndarray, list]:
    """Match the continuation of ``result``'s dominant planes along each plane, near its inliers.

    Each plane is matched along (:func:`match_along_plane`) over the pixels within
    ``reach_px`` of its inliers, matched or not. A pixel the first matching left empty
    takes the plane's match. A matched pixel has two measurements under two window
    models, the fronto-parallel one of the first matching and the plane's; it takes the
    plane's where that lies within ``on_plane_px`` of the plane (the pixel is on it, so
    the resampled window holds one disparity) and its census cost on the resampled pair,
    averaged over a ``box``, is below the first match's on the pair itself. A pixel the
    plane's matching rejects keeps what it had. On the lab's full-grid map (seed 0) this
    takes the mean error from 6.2e-4 to 4.2e-4 while adding 6 % of the field: on the
    resampled pair a plane's points lie near one whole disparity, where the sub-pixel
    estimate is not biased towards whole pixels.

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        The pair ``result`` was matched on.
    result : MatchResult
        The first matching (not changed).
    max_planes : int
        Planes tried (:func:`dominant_planes`); 0 returns a copy of ``result``.
    reach_px : int, px
        A plane is continued over the pixels within this distance (chessboard) of its
        inliers: where it is known to extend.
    half_width : int, px
        Search half-width about the plane.
    mask : (H, W) bool ndarray, optional
        Where matching is allowed (default everywhere).
    backend : str
        :func:`vsrlib.observer.cues.matching.seeded.match_seeded` backend.
    box : int, px
        Side of the box of the census costs compared.
    on_plane_px : float, px
        Largest distance from the plane of a match that replaces a first match.
    plane_options : dict, optional
        ``min_share``, ``tolerance_px``, ``seed`` of :func:`dominant_planes`.
    **matcher_options
        Further options of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`.

    Returns
    -------
    result : MatchResult
        The matching with the confirmed continuations in it.
    source : (H, W) int8 ndarray
        1 + the index of the plane whose continuation gave each pixel's disparity; 0
        where it is the first matching's (or there is none).
    planes : list of Plane

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 4.1.2 criterion 4 and Section 5 step 3.
    """
    if not isinstance(result, MatchResult):
        raise TypeError(f"result must be a MatchResult, got {type(result).__name__}")
    reach_px = check_number("reach_px", reach_px, lo=1, hi=512, integer=True)
    on_plane_px = check_number("on_plane_px", on_plane_px, lo=0)
    shape = result.disparity.shape
    allowed = np.ones(shape, bool) if mask is None else np.asarray(mask, bool)
    out = MatchResult(**{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(result).items()})
    source = np.zeros(shape, np.int8)
    planes, labels = dominant_planes(result.disparity, result.valid, max_planes=max_planes, **(plane_options or {}))
    if not planes:
        return out, source, planes
    census_options = {key: matcher_options[key] for key in ("block_size", "presmooth_sigma") if key in matcher_options}
    best = np.where(out.valid, local_census_cost(left, right, np.where(out.valid, out.disparity, np.nan), box=box,
                                                 **census_options), np.inf)
    kernel = np.ones((2 * reach_px + 1, 2 * reach_px + 1), np.uint8)
    for index, plane in enumerate(planes):
        near = cv2.dilate((labels == index).astype(np.uint8), kernel).astype(bool) & allowed
        step, cost = match_along_plane(left, right, plane, near, half_width=half_width, backend=backend, box=box,
                                       **matcher_options)
        with np.errstate(invalid="ignore"):
            on_plane = np.abs(step.disparity - plane_disparity(plane, shape)) <= on_plane_px
        take = step.valid & near & (cost < best) & (~out.valid | on_plane)
        _take(out, step, take)
        best[take] = cost[take]
        source[take] = index + 1
    return out, source, planes


def _take(out: MatchResult, step: MatchResult, new: np.ndarray) -> None:
    """Copy ``step``'s matches at ``new`` into ``out`` (in place), with their searched windows."""
    out.disparity[new] = step.disparity[new]
    out.valid[new] = True
    out.cost[new] = step.cost[new]
    for name in ("searched_min", "searched_max", "computed_min", "computed_max"):
        mine, theirs = getattr(out, name), getattr(step, name)
        if mine is not None and theirs is not None:
            mine[new] = theirs[new]
    out.evaluations = int(out.evaluations) + int(step.evaluations)
