"""Evaluation of the local surface patch (seeded stereo) against ground truth.

:mod:`vsrlib.observer.estimate.stereo` sees only the images and motor positions; here its
:class:`~vsrlib.observer.estimate.stereo.LocalSurface` is compared with the truth of the head state
it was grabbed in (``world.truth`` with ``local_surface.state``): the true depth,
object and surface normal of every left-image pixel, and whether the right camera
sees the same surface point.

Definitions (all fractions, not percent):

* relative depth error of a valid pixel: ``|Z_est - Z_true| / Z_true``, with Z the
  depth along the left camera's optical axis; a *gross* error exceeds 5%;
* coverage of an object: the share of the object's left-image pixels whose depth
  is within 1% of the truth (a pixel with no estimate counts as not covered);
  ``within`` restricts the pixels counted, e.g. to those the right camera also sees
  (:func:`surface_truth` ``stereo_visible``) or to surfaces facing the camera
  (``front_facing``: the box's front face, not its grazing side);
* barrel curvature: a circle fitted to the patch's points on the barrel in the home
  frame's horizontal (x, z) plane, against the same fit on the true points of the
  same pixels and the radius of the scene's cylinder.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 (step 3) and 6.3
   (Figures 8 and 11, footnote 2).
"""

from __future__ import annotations

import math

import numpy as np

from vsrlib.common.head import BASELINE_M, camera2home
from vsrlib.common.optics import PRINCIPAL_POINT, focal_length_px, pixel_directions
from vsrlib.common.transforms import invert_transform, rotate_vectors, transform_points

__all__ = [
    "surface_truth", "object_mask", "patch_errors", "coverage_by_object", "window_holds_truth", "object_table",
    "fit_circle", "barrel_curvature", "stereo_metrics", "search_depth_range",
]

GROSS_REL_ERROR = 0.05
COVERAGE_REL_TOLERANCE = 0.01
FRONT_FACING_COS = math.cos(math.radians(25.0))


def _ground_truth(truth):
    """A GroundTruth from a VirtualHead (``.truth``) or a GroundTruth itself."""
    gt = getattr(truth, "truth", truth)
    if not all(hasattr(gt, name) for name in ("maps", "depth_map", "raycast", "scene")):
        raise TypeError("truth must be a vsrlib.world.render.VirtualHead or its GroundTruth (world.truth), "
                        f"got {type(truth).__name__}")
    return gt


def _check_surface(local_surface):
    for name in ("P_left", "valid", "state", "disparity"):
        if not hasattr(local_surface, name):
            raise TypeError(f"local_surface must be a vsrlib.observer.estimate.stereo.LocalSurface (it lacks .{name}), "
                            f"got {type(local_surface).__name__}")
    return local_surface


def surface_truth(local_surface, truth) -> dict:
    """Per-pixel truth for the left image of a local surface's stereo pair.

    Parameters
    ----------
    local_surface : LocalSurface
    truth : VirtualHead or GroundTruth

    Returns
    -------
    dict
        ``depth`` (H, W) m (inf where no surface), ``disparity`` (H, W) px (the
        parallel pair's true disparity ``f B / Z``, NaN where no surface),
        ``object_id`` (H, W) int (-1 no surface), ``object_names`` list,
        ``points_home`` (H, W, 3) m, ``front_facing`` (H, W) bool (surface normal
        within 25 deg of the optical axis), ``stereo_visible`` (H, W) bool (the
        surface point lies inside the right image and the right camera sees it,
        within 1% of its depth).

    Notes
    -----
    For verged stereo (``local_surface.rectification`` set) the left image is the
    rectified one: the truth is ray cast through the rectified left camera's pixels
    (``local_surface.left_cam2home``), and ``stereo_visible`` also asks that both
    rectified pixels be real ones (:attr:`~vsrlib.observer.estimate.verged.Rectification.valid_left`,
    ``valid_right``) and the point lie inside the rectified right image.
    """
    gt = _ground_truth(truth)
    ls = _check_surface(local_surface)
    rect = getattr(ls, "rectification", None)
    if rect is not None:
        return _rectified_truth(ls, gt, rect)
    state = ls.state
    H, W = ls.valid.shape
    maps = gt.maps("left", state)
    depth = maps["depth"]
    f_px = focal_length_px(state.zoom)
    with np.errstate(divide="ignore", invalid="ignore"):
        disparity = np.where(np.isfinite(depth) & (depth > 0), f_px * BASELINE_M / depth, np.nan)

    left2home = camera2home(state, "left")
    rows, cols = np.mgrid[0:H, 0:W]
    d_cam = pixel_directions(state.zoom, rows, cols)
    d_unit = d_cam / np.linalg.norm(d_cam, axis=-1, keepdims=True)
    d_home = rotate_vectors(left2home, d_unit.reshape(-1, 3))
    hits = gt.raycast(left2home[:3, 3], d_home)
    axis_home = left2home[:3, 2]
    with np.errstate(invalid="ignore"):
        facing = np.abs(hits.normal @ axis_home) >= FRONT_FACING_COS
    front_facing = (facing & (hits.object_id >= 0)).reshape(H, W)

    P_left = d_cam * np.where(np.isfinite(depth), depth, np.nan)[..., None]
    P_home = transform_points(left2home, P_left)
    # seen by the right camera: inside its image and not hidden by a nearer surface
    home2right = invert_transform(camera2home(state, "right"))
    P_right = transform_points(home2right, P_home)
    with np.errstate(invalid="ignore", divide="ignore"):
        col_r = P_right[..., 0] / P_right[..., 2] * f_px + PRINCIPAL_POINT[0]
        row_r = P_right[..., 1] / P_right[..., 2] * f_px + PRINCIPAL_POINT[1]
        inside = (P_right[..., 2] > 0) & (col_r >= -0.5) & (col_r < W - 0.5) & (row_r >= -0.5) & (row_r < H - 0.5)
    depth_right = gt.depth_map("right", state)
    ri = np.clip(np.rint(np.nan_to_num(row_r)), 0, H - 1).astype(int)
    ci = np.clip(np.rint(np.nan_to_num(col_r)), 0, W - 1).astype(int)
    with np.errstate(invalid="ignore"):
        seen = np.abs(depth_right[ri, ci] - P_right[..., 2]) <= 0.01 * P_right[..., 2]
    return {"depth": depth, "disparity": disparity, "object_id": maps["object_id"].astype(int),
            "object_names": list(gt.scene.object_names), "points_home": P_home,
            "front_facing": front_facing, "stereo_visible": inside & seen}


def _rectified_truth(ls, gt, rect) -> dict:
    """:func:`surface_truth` of a verged surface: the rectified left camera's rays, the verged right camera."""
    state = ls.state
    H, W = ls.valid.shape                          # the rectified images: wider than the sensor
    H_src, W_src = rect.source_shape
    f_px = focal_length_px(state.zoom)
    left2home = np.asarray(ls.left_cam2home, float)
    rows, cols = np.mgrid[0:H, 0:W]
    d_cam = rect.pixel_directions(rows, cols)
    d_unit = d_cam / np.linalg.norm(d_cam, axis=-1, keepdims=True)
    d_home = rotate_vectors(left2home, d_unit.reshape(-1, 3))
    hits = gt.raycast(left2home[:3, 3], d_home)
    depth = (hits.t * d_unit.reshape(-1, 3)[:, 2]).reshape(H, W)
    object_id = hits.object_id.astype(int).reshape(H, W)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        disparity = np.where(np.isfinite(depth) & (depth > 0), f_px * BASELINE_M / depth, np.nan)
        facing = np.abs(hits.normal @ left2home[:3, 2]) >= FRONT_FACING_COS
    front_facing = (facing & (hits.object_id >= 0)).reshape(H, W)
    P_home = transform_points(left2home, d_cam * np.where(np.isfinite(depth), depth, np.nan)[..., None])
    # seen by the right camera: in its own image and not hidden there, and a real pixel of both rectified images
    P_right = transform_points(invert_transform(camera2home(state, "right")), P_home)
    P_rect_right = transform_points(invert_transform(rect.rect_right2home), P_home)
    with np.errstate(invalid="ignore", divide="ignore"):
        col_r = P_right[..., 0] / P_right[..., 2] * f_px + PRINCIPAL_POINT[0]
        row_r = P_right[..., 1] / P_right[..., 2] * f_px + PRINCIPAL_POINT[1]
        col_rr = rect.project(P_rect_right)[..., 1]           # the rectified right camera's column
        inside = ((P_right[..., 2] > 0) & (col_r >= -0.5) & (col_r < W_src - 0.5) & (row_r >= -0.5)
                  & (row_r < H_src - 0.5))
        inside &= (P_rect_right[..., 2] > 0) & (col_rr >= -0.5) & (col_rr < W - 0.5)
    depth_right = gt.depth_map("right", state)
    ri = np.clip(np.rint(np.nan_to_num(row_r)), 0, H_src - 1).astype(int)
    ci = np.clip(np.rint(np.nan_to_num(col_r)), 0, W_src - 1).astype(int)
    cri = np.clip(np.rint(np.nan_to_num(col_rr)), 0, W - 1).astype(int)
    with np.errstate(invalid="ignore"):
        seen = np.abs(depth_right[ri, ci] - P_right[..., 2]) <= 0.01 * P_right[..., 2]
    real = rect.valid_left & rect.valid_right[rows, cri]
    return {"depth": depth, "disparity": disparity, "object_id": object_id,
            "object_names": list(gt.scene.object_names), "points_home": P_home,
            "front_facing": front_facing, "stereo_visible": inside & seen & real}


def object_mask(truth_maps: dict, name: str) -> np.ndarray:
    """(H, W) bool: the left-image pixels of the named object (from :func:`surface_truth`)."""
    names = truth_maps["object_names"]
    if name not in names:
        raise ValueError(f"no object named {name!r} in the scene; objects: {names}")
    return truth_maps["object_id"] == names.index(name)


def _rel_error(local_surface, depth_true):
    Z = local_surface.P_left[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(Z - depth_true) / depth_true
    # a valid estimate where there is no surface is as wrong as it gets
    return np.where(local_surface.valid & ~np.isfinite(depth_true), np.inf, rel)


def patch_errors(local_surface, truth, *, gross: float = GROSS_REL_ERROR, truth_maps: dict | None = None) -> dict:
    """Depth errors of a local surface patch on its valid pixels.

    Parameters
    ----------
    local_surface : LocalSurface
    truth : VirtualHead or GroundTruth
    gross : float
        Relative error above which an estimate is a gross error (default 5%).
    truth_maps : dict, optional
        The output of :func:`surface_truth` (computed when not given).

    Returns
    -------
    dict
        ``valid_fraction`` (of the image), ``valid_px``, ``mean_abs_rel_error``,
        ``median_abs_rel_error``, ``gross_error_fraction`` (of valid pixels),
        ``mean_abs_disparity_error_px`` and ``per_object``: for each object name
        ``{"pixels", "valid_px", "mean_abs_rel_error", "gross_error_fraction"}``
        (errors NaN where the object has no valid pixel).
    """
    if not 0 < gross < 1:
        raise ValueError(f"gross must be a fraction in (0, 1), got {gross!r}")
    ls = _check_surface(local_surface)
    tm = truth_maps if truth_maps is not None else surface_truth(ls, truth)
    rel = _rel_error(ls, tm["depth"])
    valid = ls.valid
    with np.errstate(invalid="ignore"):
        disp_err = np.abs(ls.disparity - tm["disparity"])

    def summary(sel):
        r = rel[sel & valid]
        if r.size == 0:
            return math.nan, math.nan, math.nan
        return float(np.mean(np.where(np.isfinite(r), r, 1.0))), float(np.median(r)), float(np.mean(r > gross))

    mean, median, gross_fraction = summary(np.ones_like(valid))
    per_object = {}
    for k, name in enumerate(tm["object_names"]):
        sel = tm["object_id"] == k
        m, _, g = summary(sel)
        per_object[name] = {"pixels": int(sel.sum()), "valid_px": int((sel & valid).sum()),
                            "mean_abs_rel_error": m, "gross_error_fraction": g}
    finite = valid & np.isfinite(disp_err)
    return {"valid_fraction": float(valid.mean()), "valid_px": int(valid.sum()),
            "mean_abs_rel_error": mean, "median_abs_rel_error": median, "gross_error_fraction": gross_fraction,
            "mean_abs_disparity_error_px": float(disp_err[finite].mean()) if finite.any() else math.nan,
            "per_object": per_object}


def coverage_by_object(local_surface, truth, *, tolerance: float = COVERAGE_REL_TOLERANCE, within=None,
                       truth_maps: dict | None = None) -> dict:
    """Share of each object's left-image pixels recovered within ``tolerance`` of the true depth.

    Parameters
    ----------
    local_surface : LocalSurface
    truth : VirtualHead or GroundTruth
    tolerance : float
        Largest relative depth error of a covered pixel (default 1%).
    within : (H, W) bool ndarray or str, optional
        Count only these pixels: a mask, or the name of a mask of
        :func:`surface_truth` (``"stereo_visible"``, ``"front_facing"``).
    truth_maps : dict, optional
        The output of :func:`surface_truth`.

    Returns
    -------
    dict
        ``{object name: fraction}`` (NaN for an object with no counted pixel).
    """
    if not 0 < tolerance < 1:
        raise ValueError(f"tolerance must be a fraction in (0, 1), got {tolerance!r}")
    ls = _check_surface(local_surface)
    tm = truth_maps if truth_maps is not None else surface_truth(ls, truth)
    if within is None:
        counted = np.ones(ls.valid.shape, bool)
    elif isinstance(within, str):
        if within not in ("stereo_visible", "front_facing"):
            raise ValueError(f"within must be a mask or one of 'stereo_visible', 'front_facing'; got {within!r}")
        counted = tm[within]
    else:
        counted = np.asarray(within, bool)
        if counted.shape != ls.valid.shape:
            raise ValueError(f"within must have the image's shape {ls.valid.shape}, got {counted.shape}")
    with np.errstate(invalid="ignore"):
        covered = ls.valid & (_rel_error(ls, tm["depth"]) <= tolerance)
    out = {}
    for k, name in enumerate(tm["object_names"]):
        sel = (tm["object_id"] == k) & counted
        out[name] = float(covered[sel].mean()) if sel.any() else math.nan
    return out


def window_holds_truth(local_surface, truth, *, truth_maps: dict | None = None) -> dict:
    """Share of each object's pixels whose true disparity lies inside the search window.

    The window at a pixel is ``round(prior) - h + 1 .. round(prior) + h - 1`` px (its
    edges are rejected by the matcher, :mod:`vsrlib.observer.cues.matching` test (i)), with
    ``h = local_surface.half_width``; a masked-out pixel has none. This is *why* a
    seed recovers a surface or not: stereo cannot find a disparity it never searches.

    Returns
    -------
    dict
        ``{object name: fraction}`` (NaN for an object with no pixel).
    """
    ls = _check_surface(local_surface)
    tm = truth_maps if truth_maps is not None else surface_truth(ls, truth)
    centre = np.rint(ls.prior)
    with np.errstate(invalid="ignore"):
        inside = np.abs(tm["disparity"] - centre) <= ls.half_width - 1
    inside &= np.isfinite(ls.prior)
    out = {}
    for k, name in enumerate(tm["object_names"]):
        sel = tm["object_id"] == k
        out[name] = float(inside[sel].mean()) if sel.any() else math.nan
    return out


def object_table(local_surface, truth, *, truth_maps: dict | None = None):
    """pandas DataFrame, one row per scene object: pixels, valid, coverage, errors.

    Columns: ``object``, ``pixels`` (in the left image), ``in_window`` (share whose
    true disparity the search window holds, :func:`window_holds_truth`), ``valid_px``,
    ``coverage`` (all pixels), ``coverage_stereo_visible``,
    ``coverage_front_facing``, ``mean_abs_rel_error``, ``gross_error_fraction``.
    """
    import pandas as pd

    tm = truth_maps if truth_maps is not None else surface_truth(local_surface, truth)
    errors = patch_errors(local_surface, truth, truth_maps=tm)["per_object"]
    cov = coverage_by_object(local_surface, truth, truth_maps=tm)
    cov_vis = coverage_by_object(local_surface, truth, within="stereo_visible", truth_maps=tm)
    cov_front = coverage_by_object(local_surface, truth, within="front_facing", truth_maps=tm)
    in_window = window_holds_truth(local_surface, truth, truth_maps=tm)
    rows = [{"object": name, "pixels": e["pixels"], "in_window": in_window[name], "valid_px": e["valid_px"],
             "coverage": cov[name],
             "coverage_stereo_visible": cov_vis[name], "coverage_front_facing": cov_front[name],
             "mean_abs_rel_error": e["mean_abs_rel_error"], "gross_error_fraction": e["gross_error_fraction"]}
            for name, e in errors.items()]
    return pd.DataFrame(rows)


def fit_circle(x, z, *, robust_scale_m: float | None = 0.005) -> dict:
    """Least-squares circle through points (x, z) of a horizontal cross-section.

    An algebraic (Kasa) fit starts a geometric least-squares fit
    (scipy.optimize.least_squares on the distances to the circle) with a robust
    soft-L1 loss of scale ``robust_scale_m``, so that a few stray points at the
    occluding edges do not bend the circle.

    Parameters
    ----------
    x, z : (N,) float array_like, m
    robust_scale_m : float, m
        Residual beyond which points count less (soft L1); None for plain least squares.

    Returns
    -------
    dict
        ``centre_x_m``, ``centre_z_m``, ``radius_m``, ``rms_residual_m``,
        ``median_abs_residual_m``, ``points`` and ``arc_deg`` (the angle the points
        span, seen from the centre).

    Raises
    ------
    ValueError
        Fewer than 3 finite points.
    """
    from scipy.optimize import least_squares

    x = np.asarray(x, float).ravel()
    z = np.asarray(z, float).ravel()
    if x.shape != z.shape:
        raise ValueError(f"x and z must have the same length, got {x.size} and {z.size}")
    keep = np.isfinite(x) & np.isfinite(z)
    x, z = x[keep], z[keep]
    if x.size < 3:
        raise ValueError(f"a circle fit needs at least 3 finite points, got {x.size}")
    A = np.column_stack([x, z, np.ones_like(x)])
    b = x ** 2 + z ** 2
    (a1, a2, a3), *_ = np.linalg.lstsq(A, b, rcond=None)
    cx, cz = a1 / 2, a2 / 2
    r = math.sqrt(max(a3 + cx ** 2 + cz ** 2, 1e-12))
    options = {"loss": "soft_l1", "f_scale": float(robust_scale_m)} if robust_scale_m else {}
    fit = least_squares(lambda p: np.hypot(x - p[0], z - p[1]) - p[2], [cx, cz, r], **options)
    cx, cz, r = fit.x
    residual = np.hypot(x - cx, z - cz) - r
    # the arc spanned, from the largest gap between the points' angles about the centre
    angles = np.sort(np.arctan2(z - cz, x - cx))
    gaps = np.diff(np.r_[angles, angles[0] + 2 * math.pi])
    return {"centre_x_m": float(cx), "centre_z_m": float(cz), "radius_m": float(abs(r)),
            "rms_residual_m": float(np.sqrt(np.mean(residual ** 2))),
            "median_abs_residual_m": float(np.median(np.abs(residual))), "points": int(x.size),
            "arc_deg": float(np.degrees(2 * math.pi - gaps.max()))}


def barrel_curvature(local_surface, truth, *, object_name: str = "barrel", truth_maps: dict | None = None) -> dict:
    """Curvature evidence: circle fits to the barrel's cross-section from the patch and from truth.

    The patch's valid points on the object (selected by the true object id) are
    fitted in the home frame's (x, z) plane; so are the true points of the same
    pixels. The scene's radius is reported when the object is a cylinder.

    Returns
    -------
    dict
        ``estimated`` and ``true_points`` (outputs of :func:`fit_circle`),
        ``scene_radius_m`` (NaN if the object has no radius),
        ``radius_rel_error`` (estimated against the scene radius), and ``flat_rms_m``:
        the RMS distance of the estimated points from their best straight line,
        which a flat (uncurved) patch would make about as small as the circle's.
    """
    gt = _ground_truth(truth)
    ls = _check_surface(local_surface)
    tm = truth_maps if truth_maps is not None else surface_truth(ls, gt)
    names = tm["object_names"]
    if object_name not in names:
        raise ValueError(f"no object named {object_name!r} in the scene; objects: {names}")
    sel = ls.valid & (tm["object_id"] == names.index(object_name)) & np.isfinite(ls.P_home[..., 0])
    if sel.sum() < 3:
        raise ValueError(f"the patch has {int(sel.sum())} valid points on {object_name!r}: nothing to fit")
    est = fit_circle(ls.P_home[..., 0][sel], ls.P_home[..., 2][sel])
    true_fit = fit_circle(tm["points_home"][..., 0][sel], tm["points_home"][..., 2][sel])
    obj = gt.scene.objects[names.index(object_name)]
    radius = float(getattr(obj, "radius", math.nan))
    x, z = ls.P_home[..., 0][sel], ls.P_home[..., 2][sel]
    line = np.polyfit(x, z, 1)
    flat_rms = float(np.sqrt(np.mean((z - np.polyval(line, x)) ** 2)))
    return {"estimated": est, "true_points": true_fit, "scene_radius_m": radius,
            "radius_rel_error": abs(est["radius_m"] - radius) / radius if radius > 0 else math.nan,
            "flat_rms_m": flat_rms}


def stereo_metrics(local_surface, truth, *, truth_maps: dict | None = None) -> dict:
    """Flat metrics of one patch for metrics.json (fractions; no timings).

    Keys ``patch_mean_abs_rel_error``, ``patch_median_abs_rel_error``,
    ``patch_gross_error_fraction``, ``patch_valid_fraction``, ``patch_valid_px``,
    ``patch_mean_abs_disparity_error_px``, ``frames``, ``error_by_object``,
    ``coverage_by_object`` and ``valid_fraction_by_object`` (share of each object's
    pixels with an estimate: what its errors were measured over; NaN for an object
    not in the image).
    """
    tm = truth_maps if truth_maps is not None else surface_truth(local_surface, truth)
    e = patch_errors(local_surface, truth, truth_maps=tm)
    return {
        "patch_mean_abs_rel_error": e["mean_abs_rel_error"],
        "patch_median_abs_rel_error": e["median_abs_rel_error"],
        "patch_gross_error_fraction": e["gross_error_fraction"],
        "patch_valid_fraction": e["valid_fraction"],
        "patch_valid_px": e["valid_px"],
        "patch_mean_abs_disparity_error_px": e["mean_abs_disparity_error_px"],
        "frames": int(local_surface.frames),
        "error_by_object": {k: {"mean_abs_rel_error": v["mean_abs_rel_error"],
                                "gross_error_fraction": v["gross_error_fraction"], "valid_px": v["valid_px"]}
                            for k, v in e["per_object"].items()},
        "coverage_by_object": coverage_by_object(local_surface, truth, truth_maps=tm),
        "valid_fraction_by_object": {k: v["valid_px"] / v["pixels"] if v["pixels"] else math.nan
                                     for k, v in e["per_object"].items()},
    }


def search_depth_range(local_surface) -> tuple[float, float]:
    """Nearest and farthest depth (m) any of the patch's search windows can reach.

    The window at a pixel is ``round(prior) - h + 1 .. round(prior) + h - 1`` px
    (:func:`window_holds_truth`); a disparity d is the depth ``f B / d`` of the
    parallel pair. A surface outside this range cannot be recovered whatever the
    matcher does: with a frontal seed at 2.9 m and h = 6 px this is what makes the
    barrel and the wall fail in Figure 11, by construction.

    Returns
    -------
    (near_m, far_m) : tuple of float, m
        NaN, NaN when no pixel was searched.
    """
    ls = _check_surface(local_surface)
    prior = np.asarray(ls.prior, float)
    seeded = prior[np.isfinite(prior)]
    if seeded.size == 0:
        return math.nan, math.nan
    fB = focal_length_px(ls.state.zoom) * BASELINE_M
    largest = float(np.rint(seeded).max()) + ls.half_width - 1
    smallest = float(np.rint(seeded).min()) - ls.half_width + 1
    return fB / largest, (fB / smallest if smallest > 0 else math.inf)
