"""Occlusion predicted from the composite map: projection onto both image planes (Figure 3).

Section 5, step 1 examines the map for occlusions before choosing a target: the map is
projected onto the image planes of both cameras, and where two surface patches are
contiguous in one image but separated in the other, "the intervening region ... is
assumed to be occluded" (:func:`predict_occlusion`). Section 6.3 checks a single scene
location against the map before focusing the second camera
(:func:`line_of_sight_blocked`, :func:`count_occluders`).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5 (step 1, Figure 3) and
   Section 6.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vsrlib.common.optics import SENSOR_PX, focal_length_px, pixel_directions, project
from vsrlib.common.transforms import invert_transform, transform_points
from vsrlib.common.validate import check_number, check_side
from vsrlib.observer.map.checks import as_float_array, check_rigid_transform
from vsrlib.observer.map.field import angles_from_points
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["OcclusionPrediction", "predict_occlusion", "line_of_sight_blocked", "count_occluders"]


@dataclass(frozen=True)
class OcclusionPrediction:
    """Occlusion regions predicted from the map for one head state (Figure 3).

    Attributes
    ----------
    bin_px : int
        Side of the square image bins the map was projected into (px).
    image_shape : (int, int)
        (height, width) of the camera images (px).
    left_labels, right_labels : (Hb, Wb) int ndarray
        Segment of the nearest map point projected into each bin, -1 for none.
    left_depth, right_depth : (Hb, Wb) float ndarray, m
        Its depth along the camera's optical axis, NaN for none.
    hidden_from_right : (Hb, Wb) bool ndarray
        Bins of the *left* image between two segments that are contiguous in the
        right image: scene the left camera may see and the right camera cannot.
    hidden_from_left : (Hb, Wb) bool ndarray
        The same for the right image.
    occluded : (n_el, n_az) bool ndarray
        Unmapped cells of the map's direction grid inside those regions.
    transitions : (K, 5) int ndarray
        The occlusions found: (image 0 left / 1 right, bin row, segment a,
        segment b, gap in bins), a left of b.
    grid : (float, float, float)
        (az_min, el_max, resolution) in rad of the map's direction grid, for the
        direction queries.
    """

    bin_px: int
    image_shape: tuple
    left_labels: np.ndarray
    right_labels: np.ndarray
    left_depth: np.ndarray
    right_depth: np.ndarray
    hidden_from_right: np.ndarray
    hidden_from_left: np.ndarray
    occluded: np.ndarray
    transitions: np.ndarray
    grid: tuple = field(repr=False)

    @property
    def any(self) -> bool:
        """Whether any occlusion region was found."""
        return bool(self.hidden_from_right.any() or self.hidden_from_left.any())

    @property
    def directions(self) -> np.ndarray:
        """(M, 2) float: (azimuth, elevation) in rad of the occluded map cells."""
        az0, el_top, res = self.grid
        rows, cols = np.nonzero(self.occluded)
        return np.stack([az0 + (cols + 0.5) * res, el_top - (rows + 0.5) * res], axis=1)

    def is_occluded(self, azimuth, elevation) -> np.ndarray:
        """Whether directions (rad, broadcast) fall in an occluded cell."""
        az0, el_top, res = self.grid
        az, el = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
        with np.errstate(invalid="ignore"):
            c = np.floor((az - az0) / res)
            r = np.floor((el_top - el) / res)
            inside = (c >= 0) & (c < self.occluded.shape[1]) & (r >= 0) & (r < self.occluded.shape[0])
        rr = np.where(inside, r, 0).astype(np.int64)
        cc = np.where(inside, c, 0).astype(np.int64)
        return inside & self.occluded[rr, cc]

    def pixel_mask(self, side: str) -> np.ndarray:
        """(H, W) bool over the full ``side`` image: pixels hidden from the other camera."""
        mask = self.hidden_from_right if check_side(side) == "left" else self.hidden_from_left
        full = np.repeat(np.repeat(mask, self.bin_px, axis=0), self.bin_px, axis=1)
        return full[: self.image_shape[0], : self.image_shape[1]]


def _zbuffer(P_home, labels, cam2home, zoom_m, image_shape, bin_px):
    """Nearest segment label and depth per image bin of the map's points."""
    P_cam = transform_points(invert_transform(cam2home), P_home)
    rc = project(P_cam, zoom_m)
    h, w = image_shape
    hb, wb = -(-h // bin_px), -(-w // bin_px)
    with np.errstate(invalid="ignore"):
        ok = (np.all(np.isfinite(rc), axis=1) & (rc[:, 0] >= -0.5) & (rc[:, 0] < h - 0.5)
              & (rc[:, 1] >= -0.5) & (rc[:, 1] < w - 0.5))
    br = np.floor((rc[ok, 0] + 0.5) / bin_px).astype(np.int64)
    bc = np.floor((rc[ok, 1] + 0.5) / bin_px).astype(np.int64)
    z = P_cam[ok, 2]
    key = br * wb + bc
    order = np.lexsort((z, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]] if order.size else np.zeros(0, bool)
    nearest = order[first]
    lab_img = np.full((hb, wb), -1, np.int64)
    dep_img = np.full((hb, wb), np.nan)
    lab_img.flat[key[nearest]] = labels[ok][nearest]
    dep_img.flat[key[nearest]] = z[nearest]
    return lab_img, dep_img


def _transitions(lab_img):
    """Consecutive labelled bins along each row whose labels differ: (row, col_a, col_b, la, lb)."""
    idx = np.flatnonzero(lab_img.ravel() >= 0)
    wb = lab_img.shape[1]
    rows, cols = np.divmod(idx, wb)
    same = rows[1:] == rows[:-1]
    la, lb = lab_img.flat[idx[:-1]], lab_img.flat[idx[1:]]
    sel = same & (la != lb)
    return rows[:-1][sel], cols[:-1][sel], cols[1:][sel], la[sel], lb[sel]


def _check_image_shape(image_shape) -> tuple[int, int]:
    """(height, width) in px, both >= 1."""
    try:
        h, w = (int(v) for v in image_shape)
    except (TypeError, ValueError):
        raise TypeError(f"image_shape must be (height, width) in px, got {image_shape!r}") from None
    if h < 1 or w < 1:
        raise ValueError(f"image_shape must be positive, got {image_shape!r}")
    return h, w


def _separated_here_contiguous_there(labels_x, labels_y, n_seg: int, *, contiguity_bins: int, row_tolerance: int):
    """Transitions of image x whose two segments are separated there and contiguous in image y.

    Returns (row, col_a, col_b, label_a, label_b, gap) of the selected transitions of
    ``labels_x`` (gap: empty bins between a and b), each (K,).
    """
    row_x, ca, cb, la, lb = _transitions(labels_x)
    row_y, ya, yb, ma, mb = _transitions(labels_y)
    contiguous = (yb - ya - 1) <= contiguity_bins
    # one key per (bin row, segment a, segment b); rows of y within the tolerance match
    keys_y = [((row_y[contiguous] + k) * n_seg + ma[contiguous]) * n_seg + mb[contiguous]
              for k in range(-row_tolerance, row_tolerance + 1)]
    keys_y = np.unique(np.concatenate(keys_y)) if keys_y else np.zeros(0, np.int64)
    gap = cb - ca - 1
    keys_x = (row_x * n_seg + la) * n_seg + lb
    sel = (gap > contiguity_bins) & np.isin(keys_x, keys_y)
    return row_x[sel], ca[sel], cb[sel], la[sel], lb[sel], gap[sel]


def _gap_bins(g_row, g_a, g_gap):
    """Every bin (row, col) inside the gaps, and the gap each belongs to."""
    rep = np.repeat(np.arange(g_row.size), g_gap)
    offs = np.arange(rep.size) - np.repeat(np.cumsum(g_gap) - g_gap, g_gap)
    return g_row[rep], g_a[rep] + 1 + offs, rep


def _mark_hidden_cells(surface_map: SurfaceMap, occluded, bins_r, bins_c, z_a, z_b, cam2home, zoom_m: float, *,
                       bin_px: int, n_sub: int, depth_samples: int):
    """Mark in ``occluded`` the unmapped cells the rays through bins meet between depths z_a and z_b.

    Each bin is sampled by ``n_sub`` x ``n_sub`` pixel rays, each ray at
    ``depth_samples`` depths from the occluder's to the surface's behind (the hidden
    scene lies between them).
    """
    sub = (np.arange(n_sub) + 0.5) / n_sub * bin_px - 0.5
    pr = bins_r[:, None, None] * bin_px + sub[None, :, None]
    pc = bins_c[:, None, None] * bin_px + sub[None, None, :]
    rays = pixel_directions(zoom_m, pr, pc)                    # (n, s, s, 3)
    frac = np.linspace(0.0, 1.0, depth_samples)
    z = z_a[:, None] + (z_b - z_a)[:, None] * frac[None, :]    # (n, d)
    P_cam = rays[:, :, :, None, :] * z[:, None, None, :, None]
    P_home = transform_points(cam2home, P_cam.reshape(-1, 3))
    az, el, _ = angles_from_points(P_home)
    rr, cc, inside = surface_map.cell_index(az, el)
    rr, cc = rr[inside], cc[inside]
    free = ~surface_map.mapped[rr, cc]
    occluded[rr[free], cc[free]] = True


def _hidden_in_image(surface_map: SurfaceMap, views, x_side: str, y_side: str, image_code: int, occluded, cam2home,
                     zoom_m: float, *, n_seg: int, n_sub: int, bin_px: int, contiguity_bins: int, row_tolerance: int,
                     depth_samples: int):
    """The bins of image ``x_side`` hidden from camera ``y_side``, and the transitions found.

    Marks the unmapped map cells seen through them in ``occluded``. Returns the bin
    mask and a (K, 5) int array (image_code, row, segment a, segment b, gap), or None.
    """
    lab_x, dep_x = views[x_side]
    g_row, g_a, g_b, g_la, g_lb, g_gap = _separated_here_contiguous_there(
        lab_x, views[y_side][0], n_seg, contiguity_bins=contiguity_bins, row_tolerance=row_tolerance)
    mask = np.zeros(lab_x.shape, bool)
    if not g_row.size:
        return mask, None
    found = np.stack([np.full(g_row.size, image_code), g_row, g_la, g_lb, g_gap], axis=1)
    bins_r, bins_c, rep = _gap_bins(g_row, g_a, g_gap)
    mask[bins_r, bins_c] = True
    _mark_hidden_cells(surface_map, occluded, bins_r, bins_c, dep_x[g_row, g_a][rep], dep_x[g_row, g_b][rep],
                       cam2home, zoom_m, bin_px=bin_px, n_sub=n_sub, depth_samples=depth_samples)
    return mask, found


def predict_occlusion(surface_map: SurfaceMap, left_cam2home, right_cam2home, zoom_m: float, *,
                      image_shape=(SENSOR_PX, SENSOR_PX), bin_px: int | None = None, contiguity_bins: int = 1,
                      row_tolerance: int = 1, depth_samples: int = 5) -> OcclusionPrediction:
    """Predict occlusion regions by projecting the map onto both image planes (Figure 3).

    The map's points are projected (pinhole, :func:`vsrlib.common.optics.project`) into
    both cameras of a head state and z-buffered into square bins of ``bin_px``
    pixels, each keeping the segment
    (:meth:`~vsrlib.observer.map.surface_map.SurfaceMap.segments`) of its nearest
    point. Along each bin row, consecutive labelled bins of two different segments
    a, b are a *transition*. When a and b are contiguous in one image (at most
    ``contiguity_bins`` empty bins between them, on the same bin row within
    ``row_tolerance``) and separated by a wider gap in the other, the gap in the
    other image is occluded: that camera sees scene there which the first cannot
    (Section 5, step 1: "the intervening region ... is assumed to be occluded").

    The occluded bins are turned into directions about home by casting their
    pixels' rays to depths sampled between the depths of the two bounding
    segments (the hidden scene lies between the occluder and the surface behind),
    and the unmapped map cells they fall in are marked; targets there are not
    chosen (:func:`vsrlib.observer.select.targets.select_target`).

    Parameters
    ----------
    surface_map : SurfaceMap
    left_cam2home, right_cam2home : (4, 4) float ndarray
        Camera-to-home transforms of the (candidate) head state.
    zoom_m : float, m
        Focal length of the lenses.
    image_shape : (int, int), px
        Image (height, width), default the 512 x 512 sensor.
    bin_px : int, px, optional
        Bin size; default 1.5 map cells as seen at this zoom, so that the projected
        cells leave no holes inside a segment.
    contiguity_bins : int
        Gap (in bins) up to which two segments count as contiguous.
    row_tolerance : int
        Bin rows of slack between the images (vertical disparity under vergence).
    depth_samples : int
        Depths sampled across an occluded gap.

    Returns
    -------
    OcclusionPrediction

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5, step 1 and Figure 3.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    cams = {"left": check_rigid_transform("left_cam2home", left_cam2home),
            "right": check_rigid_transform("right_cam2home", right_cam2home)}
    zoom_m = check_number("zoom_m", zoom_m, lo=0, lo_open=True)
    h, w = _check_image_shape(image_shape)
    f_px = focal_length_px(zoom_m)
    if bin_px is None:
        bin_px = max(1, int(math.ceil(1.5 * f_px * surface_map.resolution)))
    steps = {"bin_px": check_number("bin_px", bin_px, lo=1, integer=True),
             "contiguity_bins": check_number("contiguity_bins", contiguity_bins, lo=0, integer=True),
             "row_tolerance": check_number("row_tolerance", row_tolerance, lo=0, integer=True),
             "depth_samples": check_number("depth_samples", depth_samples, lo=1, integer=True)}
    bin_px = steps["bin_px"]
    mp = surface_map.points()
    seg = surface_map.segments()[mp.rows, mp.cols]
    views = {side: _zbuffer(mp.points_home, seg, cams[side], zoom_m, (h, w), bin_px) for side in cams}
    occluded = np.zeros(surface_map.shape, bool)
    hidden, found = {}, []
    n_seg = int(seg.max()) + 2 if seg.size else 2
    n_sub = max(1, int(math.ceil(2.0 * bin_px / (f_px * surface_map.resolution))))
    for image_code, (x_side, y_side) in enumerate((("left", "right"), ("right", "left"))):
        hidden[x_side], transitions = _hidden_in_image(surface_map, views, x_side, y_side, image_code, occluded,
                                                       cams[x_side], zoom_m, n_seg=n_seg, n_sub=n_sub, **steps)
        if transitions is not None:
            found.append(transitions)
    transitions = np.concatenate(found) if found else np.zeros((0, 5), np.int64)
    return OcclusionPrediction(
        bin_px=bin_px, image_shape=(h, w), left_labels=views["left"][0], right_labels=views["right"][0],
        left_depth=views["left"][1], right_depth=views["right"][1], hidden_from_right=hidden["left"],
        hidden_from_left=hidden["right"], occluded=occluded, transitions=transitions.astype(np.int64),
        grid=(surface_map.azimuth_min, surface_map.elevation_max, surface_map.resolution))


def line_of_sight_blocked(surface_map: SurfaceMap, P_home, viewpoint, *, angular_radius: float | None = None,
                          depth_margin: float = 0.05, min_points: int = 2) -> np.ndarray:
    """Whether the map hides points from a viewpoint (an optic point).

    A point is hidden when at least ``min_points`` map points lie within
    ``angular_radius`` of the line of sight from the viewpoint to it and nearer
    than its distance by more than ``depth_margin`` (relative). This is the check of
    Section 6.3: "the system compares this scene location with its internal surface
    map, and detects the occlusion before focusing the right camera".

    Parameters
    ----------
    surface_map : SurfaceMap
    P_home : (3,) or (M, 3) float ndarray, m
        Points to test, home frame.
    viewpoint : (3,) or (4, 4) float ndarray
        The optic point in the home frame (m), or a camera-to-home transform whose
        origin is used (orientation does not matter: the test is not limited to the
        camera's field of view).
    angular_radius : float, rad, optional
        Default: the map's resolution (points of a mapped surface are at most
        about 0.7 of a cell apart as seen along a line of sight).
    depth_margin : float
        Relative distance margin (default 5%).
    min_points : int
        Occluding points needed (so that one outlier does not hide a target).

    Returns
    -------
    blocked : bool ndarray, shape (M,) (or a bool for a single point)

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 5 (step 1) and 6.3.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    Q = as_float_array("P_home", P_home)
    single = Q.shape == (3,)
    Q = Q.reshape(1, 3) if single else Q
    if Q.ndim != 2 or Q.shape[1] != 3 or not np.all(np.isfinite(Q)):
        raise ValueError(f"P_home must be finite with shape (3,) or (M, 3), got {np.shape(P_home)}")
    V = as_float_array("viewpoint", viewpoint)
    if V.shape == (4, 4):
        V = check_rigid_transform("viewpoint", V)[:3, 3]
    elif V.shape != (3,) or not np.all(np.isfinite(V)):
        raise ValueError(f"viewpoint must be a point (3,) or a 4 x 4 cam2home transform, got shape {V.shape}")
    radius = (surface_map.resolution if angular_radius is None
              else check_number("angular_radius", angular_radius, lo=0, lo_open=True))
    depth_margin = check_number("depth_margin", depth_margin, lo=0)
    min_points = check_number("min_points", min_points, lo=1, integer=True)
    blocked = count_occluders(surface_map.to_point_cloud(), Q, V, radius, depth_margin) >= min_points
    return bool(blocked[0]) if single else blocked


def count_occluders(cloud: np.ndarray, Q: np.ndarray, V: np.ndarray, radius: float,
                    depth_margin: float) -> np.ndarray:
    """Count, per point, the map points that lie on its line of sight from a viewpoint and nearer.

    Parameters
    ----------
    cloud : (N, 3) float ndarray, m
        Map points, home frame (:meth:`~vsrlib.observer.map.surface_map.SurfaceMap.to_point_cloud`).
    Q : (M, 3) float ndarray, m
        Points to test, home frame.
    V : (3,) float ndarray, m
        The viewpoint (an optic point), home frame.
    radius : float, rad
        Angular radius about each line of sight from V.
    depth_margin : float
        A map point counts when it is nearer to V than the tested point by more than
        this fraction of the tested point's distance.

    Returns
    -------
    counts : (M,) int64 ndarray

    Notes
    -----
    No argument checks (callers pass checked arrays; :func:`line_of_sight_blocked`
    is the checked entry point). The cloud is processed in chunks of about 4e6
    point pairs.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 6.3.
    """
    M = cloud - V
    dist_m = np.linalg.norm(M, axis=1)
    U = M / np.where(dist_m > 0, dist_m, 1.0)[:, None]
    Qv = Q - V
    dist_q = np.linalg.norm(Qv, axis=1)
    W = Qv / np.where(dist_q > 0, dist_q, 1.0)[:, None]
    cos_r = math.cos(radius)
    counts = np.zeros(len(Q), np.int64)
    chunk = max(1, 4_000_000 // max(1, len(Q)))
    for s in range(0, len(M), chunk):
        Us, ds = U[s:s + chunk], dist_m[s:s + chunk]
        near_line = (Us @ W.T) >= cos_r
        nearer = ds[:, None] < dist_q[None, :] * (1.0 - depth_margin)
        counts += np.count_nonzero(near_line & nearer, axis=0)
    return counts
