"""Figures of the six-fixation notebook: Figures 3, 9 and 10, coverage, 3-D views.

Everything is drawn from what the observer built (a :class:`vsrlib.observer.map.surface_map.SurfaceMap`,
a :class:`vsrlib.observer.loop.Reconstruction`, an
:class:`vsrlib.observer.map.occlusion.OcclusionPrediction`); figures of merit computed against
truth are passed in as tables.

Maps are shown as panoramas over the direction grid about home: azimuth to the right,
elevation up, like an image seen from the platform. Figure 10 of the paper shows
*disparities* ("for display purposes we have shown a map of the disparities, which are
reciprocally related to depth", footnote 2 of Section 6.3): the panoramas here show the
disparity a point at that range would have at 17.5 mm with the 0.28 m baseline,
``f B / range``, so that the barrel's 7 cm of curvature shows.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Figures 3, 8, 9 and 10; Section 6.3.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from vsrlib.common.head import BASELINE_M, ZOOM_MIN_M
from vsrlib.common.optics import focal_length_px
from vsrlib.figures.offscreen import render_png
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, angles_from_points, check_field
from vsrlib.observer.map.occlusion import OcclusionPrediction
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["disparity_like", "plot_map_panorama", "plot_map_after", "plot_figure3", "plot_fixation_top_view",
           "plot_coverage", "plot_map_3d", "render_map_pyvista", "plot_map_3d_view"]


def _check_map(surface_map) -> SurfaceMap:
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    return surface_map


def disparity_like(range_m, *, zoom_m: float = ZOOM_MIN_M, baseline_m: float = BASELINE_M) -> np.ndarray:
    """``f B / range`` (px): the parallel-axes disparity of a point at ``range_m`` (m)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return focal_length_px(zoom_m) * baseline_m / np.asarray(range_m, float)


def _direction_deg(P):
    az, el, _ = angles_from_points(np.asarray(P, float))
    return np.degrees(az), np.degrees(el)


def _draw_field(ax, field):
    from matplotlib.patches import Rectangle

    az0, az1, el0, el1 = np.degrees(check_field(field))
    ax.add_patch(Rectangle((az0, el0), az1 - az0, el1 - el0, fill=False, ls="--", lw=1.0, ec="k"))


def _draw_fixations(ax, points, *, color="r"):
    if points is None:
        return
    P = np.asarray(points, float).reshape(-1, 3)
    for k, p in enumerate(P, start=1):
        if not np.all(np.isfinite(p)):
            continue
        az, el = _direction_deg(p)
        ax.plot(az, el, "+", color=color, ms=10, mew=2)
        ax.annotate(str(k), (az, el), textcoords="offset points", xytext=(4, 4), color=color, fontsize=10,
                    fontweight="bold")


def plot_map_panorama(surface_map: SurfaceMap, *, quantity: str = "disparity", field=FIELD_OF_INTEREST_RAD,
                      fixation_points=None, ax=None, title: str | None = None, vmin=None, vmax=None,
                      margin_deg: float = 3.0):
    """The map as a panorama in azimuth and elevation about home.

    Parameters
    ----------
    surface_map : SurfaceMap
    quantity : {'disparity', 'range', 'fixation'}
        Colour by the disparity-like ``f B / range`` at 17.5 mm (px, as the paper's
        Figures 8 to 10), by range (m), or by the fixation each cell came from.
    field : (az_min, az_max, el_min, el_max), rad
        Drawn dashed; the view spans it plus ``margin_deg``.
    fixation_points : (n, 3) array_like, m, optional
        Numbered on the panorama (NaN rows skipped).
    ax : matplotlib Axes, optional

    Returns
    -------
    fig : matplotlib Figure
    """
    surface_map = _check_map(surface_map)
    if quantity not in ("disparity", "range", "fixation"):
        raise ValueError(f"quantity must be 'disparity', 'range' or 'fixation', got {quantity!r}")
    if ax is None:
        fig, ax = plt.subplots(figsize=(11, 4.4))
    else:
        fig = ax.figure
    r = surface_map.range_grid()
    extent = np.degrees(surface_map.extent)
    if quantity == "disparity":
        data, cmap, label = disparity_like(r), "viridis", "f B / range at 17.5 mm (px)"
    elif quantity == "range":
        data, cmap, label = r, "viridis_r", "range from the platform (m)"
    else:
        fx = surface_map.fixation_grid().astype(float)
        data, cmap, label = np.where(fx >= 0, fx + 1, np.nan), "tab10", "fixation"
        n = int(np.nanmax(data)) if np.isfinite(data).any() else 1
        vmin, vmax = 0.5, max(n, 1) + 0.5
    im = ax.imshow(data, extent=extent, origin="upper", cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest",
                   aspect="equal")
    cb = fig.colorbar(im, ax=ax, shrink=0.85, pad=0.02)
    cb.set_label(label)
    if quantity == "fixation":
        cb.set_ticks(np.arange(1, int(vmax - 0.5) + 1))
    _draw_field(ax, field)
    _draw_fixations(ax, fixation_points, color="r" if quantity != "fixation" else "k")
    az0, az1, el0, el1 = np.degrees(check_field(field))
    ax.set_xlim(az0 - margin_deg, az1 + margin_deg)
    ax.set_ylim(el0 - margin_deg, el1 + margin_deg)
    ax.set_xlabel("azimuth about home (deg, right +)")
    ax.set_ylabel("elevation (deg, up +)")
    ax.set_title(title or f"composite map: {surface_map.n_mapped} cells")
    return fig


def plot_map_after(reconstruction, k: int, *, title: str | None = None, field=None):
    """The map after fixation ``k`` (1-based): disparity-like panorama and provenance.

    This is the paper's Figure 9 for ``k = 2`` ("shown merged with the previous depth
    map") and Figure 10 for the last fixation.
    """
    maps = reconstruction.maps
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= len(maps):
        raise ValueError(f"k must be a fixation number 1..{len(maps)}, got {k!r}")
    field = field if field is not None else tuple(reconstruction.parameters.get("field_rad", FIELD_OF_INTEREST_RAD))
    m = maps[k - 1]
    points = reconstruction.fixation_points()[:k]
    fig, axes = plt.subplots(2, 1, figsize=(11, 8.4))
    # one colour scale for every fixation's figure: that of the final map
    final = maps[-1]
    d = disparity_like(final.range_grid()[final.mapped]) if final.n_mapped else np.zeros(0)
    vmin, vmax = (float(np.percentile(d, 1)), float(np.percentile(d, 99))) if d.size else (None, None)
    plot_map_panorama(m, quantity="disparity", field=field, fixation_points=points, ax=axes[0], vmin=vmin,
                      vmax=vmax, title=title or f"map after fixation {k}: {m.n_mapped} cells (disparity-like)")
    plot_map_panorama(m, quantity="fixation", field=field, fixation_points=points, ax=axes[1],
                      title="which fixation each cell comes from (dominant contribution)")
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------- Figure 3
def _segment_colours(labels: np.ndarray):
    """RGB image of segment labels (-1 transparent-white), stable colours by label."""
    cmap = plt.get_cmap("tab20")
    rgb = np.ones(labels.shape + (3,))
    ok = labels >= 0
    rgb[ok] = np.asarray(cmap((labels[ok] % 20) / 19.0))[:, :3]
    return rgb


def plot_figure3(prediction: OcclusionPrediction, surface_map: SurfaceMap, left_cam2home, right_cam2home, *,
                 left_image=None, right_image=None, title: str | None = None, max_points: int = 20000):
    """Figure 3 on this scene: the map projected onto both image planes, and the occlusion.

    Panels: (a) top view (x against z) of the map's points coloured by segment, with
    both optic points; (b) the map projected onto the left image plane (segments of
    the nearest map point per bin), the region hidden from the right camera hatched
    red; (c) the same for the right image plane, with the region hidden from the left
    camera. Where two segments are contiguous in one image and separated in the
    other, the gap is occluded (Section 5, step 1).

    Parameters
    ----------
    prediction : OcclusionPrediction
        From :func:`vsrlib.observer.map.occlusion.predict_occlusion` for the same map and poses.
    surface_map : SurfaceMap
    left_cam2home, right_cam2home : (4, 4) ndarray
    left_image, right_image : (H, W) uint8 ndarray, optional
        Shown under the projections.

    Returns
    -------
    fig : matplotlib Figure
    """
    if not isinstance(prediction, OcclusionPrediction):
        raise TypeError(f"prediction must be an OcclusionPrediction, got {type(prediction).__name__}")
    surface_map = _check_map(surface_map)
    fig = plt.figure(figsize=(15, 5.2))
    ax_top = fig.add_subplot(1, 3, 1)
    mp = surface_map.points()
    labels = surface_map.segments()[mp.rows, mp.cols]
    step = max(1, len(mp) // max_points)
    P = mp.points_home[::step]
    cmap = plt.get_cmap("tab20")
    ax_top.scatter(P[:, 0], P[:, 2], s=1, c=cmap((labels[::step] % 20) / 19.0), rasterized=True)
    for T, name, colour in ((np.asarray(left_cam2home), "left", "tab:blue"),
                            (np.asarray(right_cam2home), "right", "tab:red")):
        o = T[:3, 3]
        ax_top.plot(o[0], o[2], "^", color=colour, ms=9, label=f"{name} optic point")
        axis = T[:3, 2]
        ax_top.plot([o[0], o[0] + 4.0 * axis[0]], [o[2], o[2] + 4.0 * axis[2]], color=colour, lw=0.6, ls=":")
    occ = prediction.directions
    if len(occ):
        # the occluded directions, drawn at the ranges of the segments that bound them
        r_max = np.nanmax(mp.range) if len(mp) else 4.0
        d = np.stack([np.sin(occ[:, 0]) * np.cos(occ[:, 1]), np.cos(occ[:, 0]) * np.cos(occ[:, 1])], axis=1)
        pts = d[:: max(1, len(d) // 3000)] * r_max
        ax_top.scatter(pts[:, 0], pts[:, 1], s=2, color="crimson", alpha=0.5, label="occluded directions")
    if len(mp):
        x0, x1 = np.percentile(mp.points_home[:, 0], [0.5, 99.5])
        z1 = float(np.max(mp.points_home[:, 2]))
        ax_top.set_xlim(min(x0, -BASELINE_M) - 0.3, max(x1, BASELINE_M) + 0.3)
        ax_top.set_ylim(-0.2, z1 + 0.3)
    ax_top.set_aspect("equal", adjustable="box")
    ax_top.set_xlabel("x (m)")
    ax_top.set_ylabel("z (m)")
    ax_top.set_title("(a) top view of the map")
    ax_top.legend(loc="lower right", fontsize=7)
    for i, (side, labels_img, hidden, image, what) in enumerate((
            ("left", prediction.left_labels, prediction.hidden_from_right, left_image, "hidden from the right camera"),
            ("right", prediction.right_labels, prediction.hidden_from_left, right_image,
             "hidden from the left camera"))):
        ax = fig.add_subplot(1, 3, 2 + i)
        h, w = prediction.image_shape
        if image is not None:
            ax.imshow(image, cmap="gray", extent=(-0.5, w - 0.5, h - 0.5, -0.5), alpha=0.6)
        rgb = _segment_colours(labels_img)
        alpha = np.where(labels_img >= 0, 0.75, 0.0)
        ax.imshow(np.dstack([rgb, alpha]), extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation="nearest")
        if hidden.any():
            red = np.zeros(hidden.shape + (4,))
            red[hidden] = (0.85, 0.0, 0.1, 0.8)
            ax.imshow(red, extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation="nearest")
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_title(f"({'bc'[i]}) map on the {side} image plane; red: {what}", fontsize=9)
        ax.set_xlabel("col (px)")
        ax.set_ylabel("row (px)")
    fig.suptitle(title or f"Figure 3 on the lab scene: {len(prediction.transitions)} occluding transition(s)")
    fig.tight_layout()
    return fig


def plot_fixation_top_view(reconstruction, *, max_points: int = 30000, scene_drawer=None):
    """Top view (x against z) of the final map coloured by fixation, the fixation points
    numbered in order, and every occlusion detected (blocked line of sight drawn from
    the blocked camera's side: solid for 'map', dashed for 'focus').

    ``scene_drawer(ax)``, optional, draws the scene's outlines (e.g. with
    :func:`vsrlib.figures.fixation.draw_scene_top`).
    """
    m = reconstruction.map
    fig, ax = plt.subplots(figsize=(8, 7))
    if scene_drawer is not None:
        scene_drawer(ax)
    if m is not None and m.n_mapped:
        mp = m.points()
        step = max(1, len(mp) // max_points)
        n = max(len(reconstruction.maps), int(mp.fixation.max()) + 1)
        sc = ax.scatter(mp.points_home[::step, 0], mp.points_home[::step, 2], s=1, c=mp.fixation[::step] + 1,
                        cmap="tab10", vmin=0.5, vmax=n + 0.5, rasterized=True)
        cb = fig.colorbar(sc, ax=ax, shrink=0.7, label="fixation")
        cb.set_ticks(np.arange(1, n + 1))
    F = reconstruction.fixation_points()
    ok = np.all(np.isfinite(F), axis=1)
    ax.plot(F[ok, 0], F[ok, 2], "k-", lw=0.8, alpha=0.6)
    for k, p in enumerate(F, start=1):
        if np.all(np.isfinite(p)):
            ax.plot(p[0], p[2], "o", color="k", ms=5)
            ax.annotate(str(k), (p[0], p[2]), textcoords="offset points", xytext=(5, 5), fontweight="bold")
    half = BASELINE_M / 2
    ax.plot([-half, half], [0, 0], "k^", ms=8)
    occ = reconstruction.occlusions
    for _, o in occ.iterrows():
        P = np.array([o.occluded_x_m, o.occluded_y_m, o.occluded_z_m])
        if not np.all(np.isfinite(P)):
            continue
        start = np.array([half if o.blocked_side == "right" else -half, 0.0])
        ax.plot([start[0], P[0]], [start[1], P[2]], color="crimson" if o.how == "map" else "darkorange",
                ls="-" if o.how == "map" else "--", lw=1.0)
        ax.plot(P[0], P[2], "x", color="crimson" if o.how == "map" else "darkorange", ms=8, mew=2)
    ax.plot([], [], color="crimson", label="occlusion detected from the map")
    ax.plot([], [], color="darkorange", ls="--", label="occlusion detected by focus")
    ax.legend(loc="lower left", fontsize=8)
    if m is not None and m.n_mapped:
        P = m.to_point_cloud()
        x0, x1 = np.percentile(P[:, 0], [0.5, 99.5])
        z0, z1 = np.percentile(P[:, 2], [0.5, 99.5])
        ax.set_xlim(x0 - 0.5, x1 + 0.5)
        ax.set_ylim(min(z0, 2.0) - 0.5, z1 + 0.3)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title("fixation order (numbers), the map by fixation, and the occlusions")
    return fig


# ------------------------------------------------------------------ coverage, error
def plot_coverage(tables: dict, *, error_limit: float | None = None, coverage_target: float | None = None,
                  gross_limit: float | None = None):
    """Coverage and depth error against the number of fixations, one line per mode.

    Parameters
    ----------
    tables : dict of str -> pandas.DataFrame
        Per mode, a table with columns ``fixation``, ``coverage`` (fraction of the
        field of interest within 1 %), ``mean_abs_rel_error`` and
        ``gross_error_fraction``; a ``mapped_fraction`` column (share of the field with
        any estimate, what the errors are measured over) is drawn dashed beside the
        coverage.
    error_limit, coverage_target, gross_limit : float, optional
        Reference lines (fractions), drawn only when given: the claims' thresholds
        live in ``notebooks/reproduce.toml``, not here.
    """
    if not isinstance(tables, dict) or not tables:
        raise ValueError("tables must be a non-empty dict of mode -> DataFrame")
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for k, (name, t) in enumerate(tables.items()):
        for ax, col in zip(axes, ("coverage", "mean_abs_rel_error", "gross_error_fraction")):
            ax.plot(t["fixation"], 100 * t[col], "o-", color=f"C{k}", label=name)
        if "mapped_fraction" in t:
            axes[0].plot(t["fixation"], 100 * t["mapped_fraction"], "s--", color=f"C{k}", ms=4,
                         label=f"{name}: mapped (any estimate)")
    axes[0].set_ylabel("share of the field of interest (%)")
    axes[0].set_ylim(0, 100)
    axes[1].set_ylabel("mean |relative depth error| over the map (%)")
    axes[2].set_ylabel("gross errors (> 5 %) (% of the map)")
    for ax, value, what in ((axes[0], coverage_target, "target"), (axes[1], error_limit, "limit"),
                            (axes[2], gross_limit, "limit")):
        if value is not None:
            ax.axhline(100 * value, color="k", ls=":", lw=1, label=f"{what} {100 * value:.2f} %")
    for ax in axes:
        ax.set_xlabel("fixations")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_ylim(bottom=0)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------- 3-D views
def plot_map_3d(surface_map: SurfaceMap, *, max_points: int = 40000, fixation_points=None, elev: float = 18.0,
                azim: float = -70.0, ax=None, title: str | None = None):
    """A 3-D scatter of the map (matplotlib): x right, z forward, up = -y; coloured by range."""
    surface_map = _check_map(surface_map)
    if ax is None:
        fig = plt.figure(figsize=(9, 7))
        ax = fig.add_subplot(projection="3d")
    else:
        fig = ax.figure
    mp = surface_map.points()
    if len(mp):
        step = max(1, len(mp) // max_points)
        P = mp.points_home[::step]
        sc = ax.scatter(P[:, 0], P[:, 2], -P[:, 1], s=0.5, c=mp.range[::step], cmap="viridis_r", rasterized=True)
        fig.colorbar(sc, ax=ax, shrink=0.6, label="range (m)")
    if fixation_points is not None:
        F = np.asarray(fixation_points, float).reshape(-1, 3)
        ok = np.all(np.isfinite(F), axis=1)
        ax.scatter(F[ok, 0], F[ok, 2], -F[ok, 1], color="r", s=30, marker="o", depthshade=False)
        for k in np.flatnonzero(ok):
            ax.text(F[k, 0], F[k, 2], -F[k, 1], f" {k + 1}", color="r", fontsize=10)
    half = BASELINE_M / 2
    ax.scatter([-half, half], [0, 0], [0, 0], color="k", marker="^", s=40, depthshade=False)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_zlabel("up = -y (m)")
    ax.view_init(elev=elev, azim=azim)
    ax.set_title(title or f"composite map in 3-D ({surface_map.n_mapped} cells)")
    return fig


def render_map_pyvista(surface_map: SurfaceMap, path, *, window_size=(1000, 700)) -> Path | None:
    """Render the map's mesh off screen with pyvista into ``path`` (PNG).

    Drawn by :func:`vsrlib.figures.offscreen.render_png` in a child process (a broken
    OpenGL stack cannot take the caller down). Returns the path, or None when pyvista
    (or an off-screen OpenGL context) is not available; use :func:`plot_map_3d` then.
    """
    surface_map = _check_map(surface_map)
    vertices, triangles = surface_map.to_mesh()
    if not len(vertices):
        return None
    # look from behind and above the platform, up = -y
    camera = [(0.0, -1.8, -2.5), (0.0, 0.1, 3.0), (0.0, -1.0, 0.0)]
    png, _ = render_png(vertices, surface_map.points().range, scalar_title="range (m)", faces=triangles,
                        camera_position=camera, cmap="viridis_r", window_size=window_size)
    if png is None:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
    return path


def plot_map_3d_view(surface_map: SurfaceMap, *, fixation_points=None, tmp_png=None):
    """A 3-D view as a matplotlib figure: the pyvista render if it works, else :func:`plot_map_3d`.

    Returns
    -------
    fig : matplotlib Figure
    renderer : str
        'pyvista' or 'matplotlib'.
    """
    import tempfile

    surface_map = _check_map(surface_map)
    with tempfile.TemporaryDirectory() as tmp:
        png = render_map_pyvista(surface_map, Path(tmp_png) if tmp_png else Path(tmp) / "map.png")
        if png is not None and png.is_file():
            image = plt.imread(str(png))
            if image.ndim == 3 and float(np.ptp(image[..., :3])) > 0.05:   # a blank render is not a view
                fig, ax = plt.subplots(figsize=(10, 7))
                ax.imshow(image)
                ax.set_axis_off()
                ax.set_title(f"composite map in 3-D (pyvista mesh, {surface_map.n_mapped} cells)")
                return fig, "pyvista"
    return plot_map_3d(surface_map, fixation_points=fixation_points), "matplotlib"
