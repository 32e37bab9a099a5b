"""Range prediction from the composite map, also past its border (Section 4.1.2).

A target past the map's border needs a range before the head can aim at it. For each
query direction the nearest mapped cell within ``search_radius`` (or a given seed cell)
picks the surface patch (segment, :meth:`~vsrlib.observer.map.surface_map.SurfaceMap.segments`)
to extend; the ``neighbours`` cells of that segment nearest to that cell (a disc about
the border point) get a least-squares plane in 3-D (principal axes of their points), and
the query ray from the home origin is intersected with it: the "depth and gradient" of
nearby points. A planar surface is extrapolated exactly. When the fit is degenerate
(the cells lie on a line), the ray meets the plane at more than ``max_incidence`` from
its normal, behind the origin, or at a range that differs from the cells' mean range by
more than ``max_relative_change``, the mean range of those cells is used instead (a
frontal continuation).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4.1.2 and 6.3
   ("extrapolates a depth value for that viewing direction based on nearby points in
   the depth map").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsrlib.common.validate import check_number
from vsrlib.observer.map.field import directions_from_angles
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["RangePrediction", "predict_range"]

_CELLS_PER_CHUNK = 400_000
"""Query x window cells handled at once (bounds the temporaries)."""


@dataclass(frozen=True)
class RangePrediction:
    """Ranges predicted by :func:`predict_range` with how each was made.

    Attributes
    ----------
    range : float ndarray (query shape), m
        NaN where no mapped cell lies within the search radius.
    points_home : float ndarray (query shape + (3,)), m
    method : int ndarray (query shape)
        0 no prediction, 1 local plane (3-D), 2 constant range (the plane was
        degenerate, grazing or implausible).
    n_used : int ndarray (query shape)
        Number of mapped cells the prediction used.
    """

    range: np.ndarray
    points_home: np.ndarray
    method: np.ndarray
    n_used: np.ndarray

    METHODS = ("none", "plane", "constant")


def _check_seed_cells(seed_cells, n_queries: int, grid_shape) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of one grid cell per query, flattened and checked."""
    try:
        seed_rows, seed_cols = (np.asarray(v).ravel() for v in seed_cells)
    except (TypeError, ValueError):
        raise TypeError("seed_cells must be a pair (rows, cols) of grid indices") from None
    integer = np.issubdtype(seed_rows.dtype, np.integer) and np.issubdtype(seed_cols.dtype, np.integer)
    if seed_rows.shape != (n_queries,) or seed_cols.shape != (n_queries,) or not integer:
        raise ValueError(f"seed_cells must be two integer arrays of {n_queries} grid indices (one per query)")
    if np.any((seed_rows < 0) | (seed_rows >= grid_shape[0]) | (seed_cols < 0) | (seed_cols >= grid_shape[1])):
        raise ValueError(f"seed_cells must lie inside the grid {tuple(grid_shape)}")
    return seed_rows, seed_cols


def _square_offsets(half_width: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) offsets of the cells of a (2 h + 1)^2 square, flattened."""
    dr, dc = np.mgrid[-half_width:half_width + 1, -half_width:half_width + 1]
    return dr.ravel(), dc.ravel()


def _nearest_mapped_cells(labels, qr, qc, cos_el, window, window_radius: int):
    """Per query, the nearest labelled cell within ``window_radius`` cells.

    ``qr``, ``qc`` are fractional grid coordinates (q,), ``cos_el`` (q, 1) scales the
    azimuth distance, ``window`` the square's offsets. Returns the cell's row, col and
    segment label, and whether one was found.
    """
    dr, dc = window
    rr = np.round(qr).astype(np.int64)[:, None] + dr
    cc = np.round(qc).astype(np.int64)[:, None] + dc
    n_el, n_az = labels.shape
    ingrid = (rr >= 0) & (rr < n_el) & (cc >= 0) & (cc < n_az)
    rr_c, cc_c = np.clip(rr, 0, n_el - 1), np.clip(cc, 0, n_az - 1)
    lab = np.where(ingrid, labels[rr_c, cc_c], -1)
    dist2 = (rr - qr[:, None]) ** 2 + ((cc - qc[:, None]) * cos_el) ** 2
    dist2 = np.where((lab >= 0) & (dist2 <= window_radius * window_radius), dist2, np.inf)
    q_idx = np.arange(dist2.shape[0])
    nearest = np.argmin(dist2, axis=1)
    has = np.isfinite(dist2[q_idx, nearest])
    return rr[q_idx, nearest], cc[q_idx, nearest], lab[q_idx, nearest], has


def _segment_neighbours(labels, seed_r, seed_c, seed, has, disc, cos_el, neighbours: int):
    """The ``neighbours`` cells of each seed's segment nearest to the seed cell.

    Returns their rows and cols (q, k) and whether each pick is such a cell (q, k) (a
    disc about the border, not a sliver facing the query).
    """
    hr, hc = disc
    n_el, n_az = labels.shape
    sr = seed_r[:, None] + hr
    sc = seed_c[:, None] + hc
    s_in = (sr >= 0) & (sr < n_el) & (sc >= 0) & (sc < n_az)
    sr_c, sc_c = np.clip(sr, 0, n_el - 1), np.clip(sc, 0, n_az - 1)
    same = s_in & (labels[sr_c, sc_c] == seed[:, None]) & has[:, None]
    d_seed = np.where(same, hr ** 2 + (hc * cos_el) ** 2, np.inf)
    k = min(neighbours, d_seed.shape[1])
    pick = np.argpartition(d_seed, k - 1, axis=1)[:, :k]
    used = np.isfinite(np.take_along_axis(d_seed, pick, axis=1))
    return np.take_along_axis(sr_c, pick, axis=1), np.take_along_axis(sc_c, pick, axis=1), used


def _plane_or_constant(P, used, has, d, *, resolution: float, cos_incidence: float, max_relative_change: float):
    """Intersect query rays ``d`` (q, 3) with the plane of points ``P`` (q, k, 3), or fall back.

    Returns the range (m, NaN for none), the method code (0 none, 1 plane, 2 constant)
    and the number of cells used, each (q,).
    """
    wts = used.astype(float)
    n = wts.sum(axis=1)
    safe_n = np.where(n > 0, n, 1.0)
    centroid = (P * wts[..., None]).sum(axis=1) / safe_n[:, None]
    D = (P - centroid[:, None, :]) * wts[..., None]
    cov = np.einsum("qki,qkj->qij", D, D) / safe_n[:, None, None]
    evals, evecs = np.linalg.eigh(cov)
    normal = evecs[:, :, 0]
    ranges_used = np.linalg.norm(P, axis=2)
    mean_range = (ranges_used * wts).sum(axis=1) / safe_n
    nd = np.einsum("qi,qi->q", normal, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("qi,qi->q", normal, centroid) / nd
    # a plane needs cells spread over more than a line, seen not too obliquely, near their range
    spread_ok = np.sqrt(np.maximum(evals[:, 1], 0.0)) > 1.5 * mean_range * resolution
    plane_ok = (has & (n >= 3) & spread_ok & (np.abs(nd) >= cos_incidence) & (t > 0)
                & (np.abs(t - mean_range) <= max_relative_change * mean_range))
    const_ok = has & (n >= 1) & ~plane_ok
    ranges = np.where(plane_ok, t, np.where(const_ok, mean_range, np.nan))
    method = np.where(plane_ok, 1, np.where(const_ok, 2, 0))
    return ranges, method, np.where(has, n, 0).astype(np.int64)


def _predict_into(surface_map: SurfaceMap, az, el, seeds, out_r, method, n_used, *, neighbours: int,
                  search_radius: float, max_incidence: float, max_relative_change: float):
    """Fill ``out_r``, ``method``, ``n_used`` (q,) for flat queries ``az``, ``el``, chunk by chunk."""
    labels = surface_map.segments()
    points = surface_map.cell_points
    res = surface_map.resolution
    w = int(math.ceil(search_radius / res))
    window = _square_offsets(w)
    h = int(math.ceil(math.sqrt(2.0 * neighbours / math.pi))) + 2
    disc = tuple(v[None, :] for v in _square_offsets(h))
    qc = (az - surface_map.azimuth_min) / res - 0.5
    qr = (surface_map.elevation_max - el) / res - 0.5
    finite = np.isfinite(qc) & np.isfinite(qr)
    chunk = max(1, _CELLS_PER_CHUNK // window[0].size)
    cos_incidence = math.cos(max_incidence)
    for s in range(0, az.size, chunk):
        sl = slice(s, min(az.size, s + chunk))
        fq = finite[sl]
        cos_el = np.cos(el[sl])[:, None]
        if seeds is None:
            qr_s, qc_s = np.where(fq, qr[sl], -1e9), np.where(fq, qc[sl], -1e9)
            seed_r, seed_c, seed, has = _nearest_mapped_cells(labels, qr_s, qc_s, cos_el, window, w)
        else:
            seed_r, seed_c = seeds[0][sl].astype(np.int64), seeds[1][sl].astype(np.int64)
            seed = labels[seed_r, seed_c]
            has = fq & (seed >= 0)
        pr, pc, used = _segment_neighbours(labels, seed_r, seed_c, seed, has, disc, cos_el, neighbours)
        out_r[sl], method[sl], n_used[sl] = _plane_or_constant(
            points[pr, pc], used, has, directions_from_angles(az[sl], el[sl]), resolution=res,
            cos_incidence=cos_incidence, max_relative_change=max_relative_change)


def predict_range(surface_map: SurfaceMap, azimuth, elevation, *, neighbours: int = 100,
                  search_radius: float = math.radians(3.0), max_incidence: float = math.radians(80.0),
                  max_relative_change: float = 0.25, seed_cells=None, full_output: bool = False):
    """Range the map predicts along directions, also past its border.

    See the module docstring for the method (a local plane of the nearest surface
    patch, or its mean range when the plane is not trusted).

    Parameters
    ----------
    surface_map : SurfaceMap
    azimuth, elevation : float or ndarray, rad
        Query directions (broadcast).
    neighbours : int
        Number of cells of the segment in the fit (default 100, a disc of about
        0.8 deg radius at 0.1 deg cells); at least 3.
    search_radius : float, rad
        How far from the query the nearest mapped cell may be (not used with
        ``seed_cells``).
    max_incidence : float, rad
        Largest angle between a query ray and the plane's normal for the plane to be used.
    max_relative_change : float
        Largest relative difference between the plane's range and the cells' mean range.
    seed_cells : (rows, cols) of int ndarray, optional
        One mapped cell per query whose surface patch is to be extended (e.g. the
        border point a target steps out from) instead of the query's nearest mapped
        cell; the nearest cell may belong to another surface across an unmapped gap.
    full_output : bool
        Return a :class:`RangePrediction` instead of the ranges.

    Returns
    -------
    range : float ndarray (broadcast shape), m
        NaN where no mapped cell lies within ``search_radius``; or, with
        ``full_output``, a :class:`RangePrediction`.

    Raises
    ------
    TypeError, ValueError
        A wrong map, a parameter out of range, or ``seed_cells`` not one grid cell per query.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4.1.2 and 6.3.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    neighbours = check_number("neighbours", neighbours, lo=3, integer=True)
    search_radius = check_number("search_radius", search_radius, lo=0, lo_open=True)
    max_incidence = check_number("max_incidence", max_incidence, lo=0, lo_open=True)
    max_relative_change = check_number("max_relative_change", max_relative_change, lo=0, lo_open=True)
    az, el = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
    shape = az.shape
    az, el = az.ravel(), el.ravel()
    n_q = az.size
    seeds = None if seed_cells is None else _check_seed_cells(seed_cells, n_q, surface_map.shape)
    out_r = np.full(n_q, np.nan)
    method = np.zeros(n_q, np.int8)
    n_used = np.zeros(n_q, np.int64)
    if n_q and surface_map.n_mapped:
        _predict_into(surface_map, az, el, seeds, out_r, method, n_used, neighbours=neighbours,
                      search_radius=search_radius, max_incidence=max_incidence,
                      max_relative_change=max_relative_change)
    if not full_output:
        return out_r.reshape(shape)
    P_out = directions_from_angles(az, el) * out_r[:, None]
    return RangePrediction(range=out_r.reshape(shape), points_home=P_out.reshape(shape + (3,)),
                           method=method.reshape(shape), n_used=n_used.reshape(shape))
