"""Evaluation of the composite surface map against ground truth.

Truth is the range from the home origin along a direction, found by casting a ray
from the origin into the scene (:meth:`vsrlib.world.scene.Scene.raycast`). An estimate is
compared with the truth along *its own* direction (the direction of the cell's mean
point), so that the comparison does not suffer from the cell's size: on the table
top, seen at grazing incidence, the range changes by up to 2% across one 0.1 deg
cell.

Directions follow :mod:`vsrlib.observer.map.surface_map`: azimuth positive to the right (+x),
elevation positive up (-y), direction ``(sin az cos el, -sin el, cos az cos el)``.
The field of interest is a rectangle of azimuth and elevation (docs/architecture.md:
-30..30 deg by -10..10 deg); its directions are the centres of the map's grid cells
inside it, counted uniformly (over +-10 deg of elevation the solid angle of a cell
changes by 1.5%, which we ignore).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 and 6.3 (Figures 9, 10).
"""

from __future__ import annotations

import math

import numpy as np

from vsrlib.world.scene import Scene
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, check_field, directions_from_angles
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["true_ranges", "map_errors", "coverage", "mapped_fraction", "depth_errors"]


def _truth_function(truth):
    """(directions (N, 3) -> (ranges (N,), object ids (N,) or None), object names or None)."""
    scene = truth if isinstance(truth, Scene) else getattr(truth, "scene", None)
    if isinstance(scene, Scene):
        def cast(directions):
            hits = scene.raycast(np.zeros(3), directions)
            return hits.t, hits.object_id.astype(np.int64)
        return cast, list(scene.object_names)
    if callable(truth):
        def call(directions):
            out = truth(directions)
            ids = None
            if isinstance(out, tuple):
                out, ids = out
                ids = np.asarray(ids, np.int64).reshape(-1)
            ranges = np.asarray(out, float).reshape(-1)
            if ranges.shape != (len(directions),) or (ids is not None and ids.shape != ranges.shape):
                raise ValueError(f"the truth function must return ({len(directions)},) ranges (and object ids), "
                                 f"got shape {np.shape(out)}")
            return ranges, ids
        return call, None
    raise TypeError("truth must be a vsrlib.world.scene.Scene, an object with a .scene (GroundTruth), or a function "
                    f"of directions (N, 3) returning true ranges (N,) in m; got {type(truth).__name__}")


def true_ranges(truth, directions_home) -> tuple[np.ndarray, np.ndarray | None]:
    """True range (m) from the home origin along unit directions (N, 3).

    Parameters
    ----------
    truth : Scene, GroundTruth or callable
        A scene (rays are cast from the home origin), anything with a ``.scene``
        attribute, or ``f(directions (N, 3)) -> ranges (N,)`` (optionally a tuple
        ``(ranges, object_ids)``).
    directions_home : (N, 3) float ndarray

    Returns
    -------
    ranges : (N,) float ndarray, m
        ``inf`` (or NaN) where the ray meets no surface.
    object_id : (N,) int ndarray or None
        Index into the scene's objects, -1 for no surface; None for a function
        without ids.
    """
    fn, _ = _truth_function(truth)
    D = np.asarray(directions_home, float).reshape(-1, 3)
    return fn(D)


def _field_cells(surface_map: SurfaceMap, bounds):
    """Rows and cols (possibly outside the grid) of the cell centres inside a field."""
    az0, el_top, res = surface_map.azimuth_min, surface_map.elevation_max, surface_map.resolution
    c0 = math.ceil((bounds[0] - az0) / res - 0.5 - 1e-9)
    c1 = math.floor((bounds[1] - az0) / res - 0.5 + 1e-9)
    r0 = math.ceil((el_top - bounds[3]) / res - 0.5 - 1e-9)
    r1 = math.floor((el_top - bounds[2]) / res - 0.5 + 1e-9)
    return np.arange(r0, r1 + 1), np.arange(c0, c1 + 1)


def map_errors(surface_map: SurfaceMap, truth, *, field=None) -> dict:
    """Signed relative range error of every mapped cell (inside ``field`` if given).

    Parameters
    ----------
    surface_map : SurfaceMap
    truth : Scene, GroundTruth or callable
        See :func:`true_ranges`.
    field : (az_min, az_max, el_min, el_max), rad, optional
        Only cells whose centres lie in this field.

    Returns
    -------
    dict
        ``rows``, ``cols`` (N,) grid indices; ``estimate_m``, ``true_m`` (N,) ranges
        along each estimate's direction (``true_m`` inf where no surface);
        ``relative_error`` (N,) ``(estimate - true) / true`` (NaN where no surface);
        ``object_id`` (N,) or None; ``object_names`` list or None.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    fn, names = _truth_function(truth)
    mp = surface_map.points()
    keep = np.ones(len(mp), bool)
    if field is not None:
        b = check_field(field)
        az_c, el_c = surface_map.azimuths[mp.cols], surface_map.elevations[mp.rows]
        keep = (az_c >= b[0]) & (az_c <= b[1]) & (el_c >= b[2]) & (el_c <= b[3])
    P = mp.points_home[keep]
    est = mp.range[keep]
    t, ids = fn(P / est[:, None]) if len(P) else (np.zeros(0), np.zeros(0, np.int64))
    t = np.asarray(t, float)
    has = np.isfinite(t) & (t > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(has, (est - t) / np.where(has, t, 1.0), np.nan)
    return {"rows": mp.rows[keep], "cols": mp.cols[keep], "estimate_m": est, "true_m": np.where(has, t, np.inf),
            "relative_error": rel, "object_id": ids, "object_names": names}


def coverage(surface_map: SurfaceMap, truth, *, field=FIELD_OF_INTEREST_RAD, tolerance: float = 0.01,
             return_grid: bool = False):
    """Share of the field of interest's directions mapped within ``tolerance`` of the truth.

    Parameters
    ----------
    surface_map : SurfaceMap
    truth : Scene, GroundTruth or callable
        See :func:`true_ranges`.
    field : (az_min, az_max, el_min, el_max), rad
        Default the field of interest, azimuth -30..30 deg, elevation -10..10 deg.
    tolerance : float
        Relative range tolerance, default 0.01 (1%).
    return_grid : bool
        Also return the (n_el, n_az) bool grid of covered cells.

    Returns
    -------
    coverage : float, 0..1
        Covered directions over the field's directions that have a surface (a ray
        from home meets the scene); directions of the field outside the map's grid
        count as not covered.
    grid : (n_el, n_az) bool ndarray
        Only with ``return_grid``.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 6.3 (Figure 10).
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    bounds = check_field(field)
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not 0 < tolerance < 1:
        raise ValueError(f"tolerance must be a relative tolerance 0 < tolerance < 1, got {tolerance!r}")
    rows, cols, has_surface = _field_surface(surface_map, truth, bounds)
    err = map_errors(surface_map, truth, field=bounds)
    ok = np.abs(err["relative_error"]) <= tolerance
    grid = np.zeros(surface_map.shape, bool)
    grid[err["rows"][ok], err["cols"][ok]] = True
    value = _share_of_field(grid, rows, cols, has_surface)
    return (value, grid) if return_grid else value


def _field_surface(surface_map: SurfaceMap, truth, bounds):
    """The field's cell rows and cols, and which of their centre directions meet a surface."""
    fn, _ = _truth_function(truth)
    rows, cols = _field_cells(surface_map, bounds)
    az = surface_map.azimuth_min + (cols + 0.5) * surface_map.resolution
    el = surface_map.elevation_max - (rows + 0.5) * surface_map.resolution
    t_field, _ = fn(directions_from_angles(az[None, :], el[:, None]).reshape(-1, 3))
    t_field = np.asarray(t_field, float).reshape(len(rows), len(cols))
    has_surface = np.isfinite(t_field) & (t_field > 0)
    if not has_surface.any():
        raise ValueError("no direction of the field meets a surface of the scene: coverage is undefined")
    return rows, cols, has_surface


def _share_of_field(grid: np.ndarray, rows: np.ndarray, cols: np.ndarray, has_surface: np.ndarray) -> float:
    """Share of the field's surface directions whose cell is set in ``grid`` (outside the map: unset)."""
    r_in = (rows >= 0) & (rows < grid.shape[0])
    c_in = (cols >= 0) & (cols < grid.shape[1])
    # count only cells of the field whose own centre direction meets a surface
    sub = grid[np.ix_(rows[r_in], cols[c_in])] & has_surface[np.ix_(r_in, c_in)]
    return float(np.count_nonzero(sub)) / int(np.count_nonzero(has_surface))


def mapped_fraction(surface_map: SurfaceMap, truth, *, field=FIELD_OF_INTEREST_RAD) -> float:
    """Share of the field of interest's directions that hold an estimate, right or wrong.

    The fraction an error over the map's cells in the field was measured over: the
    companion of every accuracy figure of the map, so that a stricter merge filter
    cannot make the map look more accurate unseen. The directions counted are those of
    :func:`coverage` (cell centres of the field whose ray from home meets a surface).

    Parameters
    ----------
    surface_map : SurfaceMap
    truth : Scene, GroundTruth or callable
        See :func:`true_ranges`.
    field : (az_min, az_max, el_min, el_max), rad
        Default the field of interest.

    Returns
    -------
    fraction : float, 0..1

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 6.3 (Figure 10).
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    bounds = check_field(field)
    rows, cols, has_surface = _field_surface(surface_map, truth, bounds)
    return _share_of_field(np.asarray(surface_map.mapped, bool), rows, cols, has_surface)


def depth_errors(surface_map: SurfaceMap, truth, *, field=None, gross_threshold: float = 0.05) -> dict:
    """Relative depth errors of the map, overall and per object.

    Parameters
    ----------
    surface_map : SurfaceMap
    truth : Scene, GroundTruth or callable
        See :func:`true_ranges`; per-object figures need object ids (a scene).
    field : (az_min, az_max, el_min, el_max), rad, optional
        Only cells inside this field (default: the whole map).
    gross_threshold : float
        A cell whose relative error exceeds this (default 0.05) is a gross error.

    Returns
    -------
    dict
        ``n`` mapped cells evaluated; ``mean_abs_rel_error``, ``median_abs_rel_error``,
        ``rms_rel_error`` (over cells with a true surface); ``gross_error_fraction``
        (cells beyond the threshold or with no surface behind them, over ``n``);
        ``n_no_surface``; ``gross_threshold``; ``per_object``: for each object name
        ``{n, mean_abs_rel_error, median_abs_rel_error, gross_error_fraction}``
        (NaN when it has no cell). Fractions, not percent.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 6.3 ("the predicted depths
       agree favorably with known object distances").
    """
    if isinstance(gross_threshold, bool) or not isinstance(gross_threshold, (int, float)) \
            or not 0 < gross_threshold < 1:
        raise ValueError(f"gross_threshold must be a relative error 0 < threshold < 1, got {gross_threshold!r}")
    err = map_errors(surface_map, truth, field=field)
    rel = err["relative_error"]
    has = np.isfinite(rel)
    a = np.abs(rel[has])
    n = int(rel.size)

    def summary(abs_err, n_total, n_missing):
        if n_total == 0:
            return {"n": 0, "mean_abs_rel_error": math.nan, "median_abs_rel_error": math.nan,
                    "gross_error_fraction": math.nan}
        return {"n": int(n_total),
                "mean_abs_rel_error": float(abs_err.mean()) if abs_err.size else math.nan,
                "median_abs_rel_error": float(np.median(abs_err)) if abs_err.size else math.nan,
                "gross_error_fraction": float(np.count_nonzero(abs_err > gross_threshold) + n_missing) / n_total}

    out = summary(a, n, int(np.count_nonzero(~has)))
    out["rms_rel_error"] = float(np.sqrt(np.mean(a ** 2))) if a.size else math.nan
    out["n_no_surface"] = int(np.count_nonzero(~has))
    out["gross_threshold"] = float(gross_threshold)
    per_object = {}
    if err["object_id"] is not None and err["object_names"] is not None:
        ids = err["object_id"]
        for k, name in enumerate(err["object_names"]):
            sel = ids == k
            per_object[name] = summary(np.abs(rel[sel]), int(np.count_nonzero(sel)), 0)
    out["per_object"] = per_object
    return out
