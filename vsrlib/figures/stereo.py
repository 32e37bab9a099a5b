"""Figures of the stereo notebooks (04 focus grid and stereo, 06 frontal failure).

Drawn from :class:`vsrlib.observer.estimate.stereo.LocalSurface` objects; truth arrays, where a figure
sets an estimate beside the truth, come from :mod:`vsrlib.evaluate.stereo` and are
passed in.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 6.3, Figures 7, 8 and 11
   (footnote 2: disparities are shown because the depth of a curved surface looks flat).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from vsrlib.figures.offscreen import RENDER_TIMEOUT_S, render_png
from vsrlib.observer.estimate.seeds import depth_classes

__all__ = [
    "plot_focus_grids", "plot_seed_mask", "plot_disparity_map", "plot_patch_3d", "render_patch_pyvista",
    "plot_disparity_profile", "plot_cross_section", "plot_surfaces_side_by_side", "plot_coverage_bars",
    "plot_motorcycle_table",
]


def _cell_edges(n, size):
    return np.arange(n + 1) * size // n


def _draw_grid(ax, image, depth_m, classes, *, title, rectangle=None, fixation_cell=None):
    n, m = depth_m.shape
    H, W = image.shape
    ax.imshow(image, cmap="gray", vmin=0, vmax=255)
    rows, cols = _cell_edges(n, H), _cell_edges(m, W)
    known = sorted({int(c) for c in classes.ravel() if c >= 0})
    cmap = plt.get_cmap("tab10")
    colour_of = {c: cmap(k % 10) for k, c in enumerate(known)}
    for i in range(n):
        for j in range(m):
            r0, r1, c0, c1 = rows[i], rows[i + 1], cols[j], cols[j + 1]
            c = int(classes[i, j])
            face = (*colour_of[c][:3], 0.35) if c >= 0 else (0.2, 0.2, 0.2, 0.55)
            ax.add_patch(plt.Rectangle((c0 - 0.5, r0 - 0.5), c1 - c0, r1 - r0, facecolor=face,
                                       edgecolor="white", linewidth=0.4))
            label = f"{depth_m[i, j]:.2f}" if np.isfinite(depth_m[i, j]) else "-"
            ax.text((c0 + c1) / 2, (r0 + r1) / 2, label, ha="center", va="center", fontsize=6, color="white",
                    fontweight="bold")
    if rectangle is not None:
        i0, i1, j0, j1 = rectangle
        ax.add_patch(plt.Rectangle((cols[j0] - 0.5, rows[i0] - 0.5), cols[j1] - cols[j0], rows[i1] - rows[i0],
                                   fill=False, edgecolor="yellow", linewidth=2.5, label="chosen rectangle"))
    if fixation_cell is not None:
        i, j = fixation_cell
        ax.add_patch(plt.Rectangle((cols[j] - 0.5, rows[i] - 0.5), cols[j + 1] - cols[j], rows[i + 1] - rows[i],
                                   fill=False, edgecolor="red", linewidth=2.0, linestyle="--",
                                   label="fixation cell"))
    if rectangle is not None or fixation_cell is not None:
        ax.legend(loc="lower left", fontsize=7)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def plot_focus_grids(local_surface, *, relative_width: float = 0.05):
    """The 10 x 10 focus depth grids over the left and right images.

    Cells are coloured by depth class (two cells share a colour when the paper's
    rule counts their depths as the same) and labelled with the focus depth (m);
    dark cells have no focus peak. The left panel shows the chosen rectangle and the
    fixation cell.
    """
    ls = local_surface
    if ls.grid_left is None or ls.grid_right is None:
        raise ValueError(f"this local surface ({ls.seeds.mode} mode) has no focus grids")
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.2))
    for ax, side, image, grid in ((axes[0], "left", ls.left, ls.grid_left), (axes[1], "right", ls.right,
                                                                             ls.grid_right)):
        classes = depth_classes(grid.depth_m, relative_width=relative_width)
        _draw_grid(ax, image, grid.depth_m, classes,
                   title=f"{side} image: focus depth grid (m), classes {relative_width:.0%} wide",
                   rectangle=ls.seeds.rectangle if side == "left" else None,
                   fixation_cell=ls.fixation_cell if side == "left" else None)
    fig.suptitle("Step 3.1: coarse depth estimates from focus (Section 6.3)")
    fig.tight_layout()
    return fig


def plot_seed_mask(local_surface):
    """The seeds given to stereo: the mask over the left image and the prior disparity (px)."""
    ls = local_surface
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.6))
    shade = np.where(np.isfinite(ls.prior), ls.left, ls.left // 4)
    axes[0].imshow(shade, cmap="gray", vmin=0, vmax=255)
    axes[0].set_title("mask: no correspondences are considered in the dark part", fontsize=9)
    im = axes[1].imshow(ls.prior, cmap="viridis")
    axes[1].set_title(f"initial disparity (px), {ls.seeds.mode} seeds; search +-{ls.half_width} px", fontsize=9)
    fig.colorbar(im, ax=axes[1], shrink=0.8, label="px")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    return fig


def _patch_box(valid, pad=12):
    rows, cols = np.nonzero(valid)
    if rows.size == 0:
        return 0, valid.shape[0], 0, valid.shape[1]
    return (max(rows.min() - pad, 0), min(rows.max() + pad + 1, valid.shape[0]),
            max(cols.min() - pad, 0), min(cols.max() + pad + 1, valid.shape[1]))


def plot_disparity_map(local_surface, *, title: str = "Figure 8: disparity of the local surface patch"):
    """Figure 8: the patch's disparity (px) over the left image, whole and enlarged.

    Disparities, as in the paper (footnote 2): depth over the barrel changes by a few
    centimetres against 2.5 m and looks flat; disparity shows the curvature.
    """
    ls = local_surface
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2), layout="constrained")
    vmin, vmax = (np.nanpercentile(ls.disparity, [1, 99]) if ls.valid.any() else (0, 1))
    for ax, box in ((axes[0], (0, ls.valid.shape[0], 0, ls.valid.shape[1])), (axes[1], _patch_box(ls.valid))):
        r0, r1, c0, c1 = box
        ax.imshow(ls.left[r0:r1, c0:c1], cmap="gray", vmin=0, vmax=255, alpha=0.5,
                  extent=(c0 - 0.5, c1 - 0.5, r1 - 0.5, r0 - 0.5))
        im = ax.imshow(ls.disparity[r0:r1, c0:c1], cmap="turbo", vmin=vmin, vmax=vmax,
                       extent=(c0 - 0.5, c1 - 0.5, r1 - 0.5, r0 - 0.5), interpolation="nearest")
        ax.set_xlabel("column (px)")
        ax.set_ylabel("row (px)")
    axes[0].set_title(f"whole left image: {ls.valid.mean():.1%} valid", fontsize=9)
    axes[1].set_title("the patch, enlarged", fontsize=9)
    fig.colorbar(im, ax=axes, shrink=0.8, label="disparity (px)")
    fig.suptitle(title)
    return fig


def plot_patch_3d(local_surface, *, step: int = 3, title: str = "Figure 8 as a 3-D patch (left camera frame)"):
    """The patch's points in the left camera frame, a matplotlib 3-D scatter.

    Axes: x right, z forward (depth), up = -y; coloured by disparity. Every
    ``step``-th pixel in each direction.
    """
    ls = local_surface
    P = ls.P_left[::step, ::step].reshape(-1, 3)
    d = ls.disparity[::step, ::step].ravel()
    keep = np.isfinite(P).all(axis=1)
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    if keep.any():
        sc = ax.scatter(P[keep, 0], P[keep, 2], -P[keep, 1], c=d[keep], cmap="turbo", s=1.5, linewidths=0)
        fig.colorbar(sc, ax=ax, shrink=0.6, label="disparity (px)")
        # equal scale on x and z, so that the barrel's curvature is seen as it is
        x, z = P[keep, 0], P[keep, 2]
        half = max(np.ptp(x), np.ptp(z)) / 2 + 0.02
        ax.set_xlim(x.mean() - half, x.mean() + half)
        ax.set_ylim(z.mean() - half, z.mean() + half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z, depth (m)")
    ax.set_zlabel("up, -y (m)")
    ax.view_init(elev=35, azim=-60)
    ax.set_title(title, fontsize=10)
    return fig


def render_patch_pyvista(local_surface, path, *, step: int = 2, timeout_s: float = RENDER_TIMEOUT_S) -> bool:
    """An off-screen pyvista render of the patch's points (x, depth, up), saved as a PNG.

    Drawn by :func:`vsrlib.figures.offscreen.render_png` in a child process, so that a
    missing or broken OpenGL stack cannot take the notebook down. Returns True when the
    picture was written, False otherwise (the matplotlib view of :func:`plot_patch_3d`
    stands in).
    """
    ls = local_surface
    P = ls.P_left[::step, ::step].reshape(-1, 3)
    d = ls.disparity[::step, ::step].ravel()
    keep = np.isfinite(P).all(axis=1)
    if not keep.any():
        return False
    shown = np.column_stack([P[keep, 0], P[keep, 2], -P[keep, 1]])
    centre = (shown.min(axis=0) + shown.max(axis=0)) / 2          # pyvista's centre: its bounds' middle
    span = max(float(np.ptp(shown, axis=0).max()), 0.1)
    # from in front of the patch, a little to the left and above (x, depth, up)
    camera = [centre + np.array([-0.8, -2.0, 1.0]) * span, centre, (0.0, 0.0, 1.0)]
    png, _ = render_png(shown, d[keep], scalar_title="disparity (px)", camera_position=camera, cmap="turbo",
                        point_size=3.0, window_size=(900, 700), axes=True, timeout_s=timeout_s)
    if png is None:
        return False
    Path(path).write_bytes(png)
    return True


def plot_disparity_profile(local_surface, true_disparity, true_depth, row: int, *, columns=None):
    """Disparity and depth along one image row: the patch against truth.

    Parameters
    ----------
    local_surface : LocalSurface
    true_disparity, true_depth : (H, W) ndarray, px and m
        From :func:`vsrlib.evaluate.stereo.surface_truth`.
    row : int
        Image row.
    columns : slice, optional
        Columns to draw (default: the patch's extent on that row, padded).
    """
    ls = local_surface
    H, W = ls.valid.shape
    if not 0 <= row < H:
        raise ValueError(f"row must be in 0..{H - 1}, got {row}")
    if columns is None:
        cols = np.flatnonzero(ls.valid[row])
        columns = slice(max(cols.min() - 20, 0), min(cols.max() + 21, W)) if cols.size else slice(0, W)
    c = np.arange(W)[columns]
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    axes[0].plot(c, true_disparity[row, columns], color="0.3", lw=1.5, label="truth")
    axes[0].plot(c, ls.disparity[row, columns], ".", ms=2.5, color="tab:red", label="stereo patch")
    axes[0].set_ylabel("disparity (px)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"row {row}: the barrel's curvature is plain in disparity (footnote 2)", fontsize=10)
    axes[1].plot(c, true_depth[row, columns], color="0.3", lw=1.5, label="truth")
    axes[1].plot(c, ls.P_left[row, columns, 2], ".", ms=2.5, color="tab:red", label="stereo patch")
    axes[1].set_ylabel("depth z (m)")
    axes[1].set_xlabel("column (px)")
    finite = np.isfinite(true_depth[row, columns])
    if finite.any():
        axes[1].set_ylim(0.0, max(np.nanmax(true_depth[row, columns]) * 1.1, 1.0))
    z = ls.P_left[row, columns, 2]
    if np.isfinite(z).any():
        axes[1].set_title(f"the same in depth from 0 m: the patch's {np.nanmax(z) - np.nanmin(z):.3f} m of "
                          f"depth change at {np.nanmedian(z):.2f} m looks flat", fontsize=10)
    fig.tight_layout()
    return fig


def plot_cross_section(local_surface, object_mask, curvature: dict, *, true_points_home=None):
    """Top view (x against z, home frame) of the patch's points on an object and the fitted circles.

    ``object_mask`` (H, W) selects the pixels (from the evaluation); ``curvature`` is
    the output of :func:`vsrlib.evaluate.stereo.barrel_curvature`.
    """
    ls = local_surface
    sel = object_mask & ls.valid
    fig, ax = plt.subplots(figsize=(6.5, 6))
    ax.plot(ls.P_home[..., 0][sel][::7], ls.P_home[..., 2][sel][::7], ".", ms=1.5, color="tab:red",
            label="patch points (every 7th)")
    t = np.linspace(0, 2 * math.pi, 361)
    for key, style, name in (("estimated", "-", "circle fitted to the patch"),
                             ("true_points", "--", "circle fitted to true points")):
        fit = curvature[key]
        ax.plot(fit["centre_x_m"] + fit["radius_m"] * np.cos(t), fit["centre_z_m"] + fit["radius_m"] * np.sin(t),
                style, lw=1.2, label=f"{name}: r = {fit['radius_m'] * 100:.2f} cm")
    if true_points_home is not None:
        ax.plot(true_points_home[..., 0][sel][::29], true_points_home[..., 2][sel][::29], "k+", ms=3,
                label="true points (every 29th)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    # z grows upwards: the platform is below the picture, as in the paper's top view (Figure 4)
    ax.set_title(f"barrel cross-section; scene radius {curvature['scene_radius_m'] * 100:.1f} cm", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


def plot_surfaces_side_by_side(surfaces: dict, *, title: str = "Figure 11"):
    """Disparity maps of several local surfaces of one pair, one panel each, one colour scale.

    ``surfaces`` maps a panel title to a LocalSurface.
    """
    n = len(surfaces)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n + 1.2, 5.0), squeeze=False, layout="constrained")
    values = np.concatenate([ls.disparity[ls.valid] for ls in surfaces.values()] + [np.array([np.nan])])
    vmin, vmax = (np.nanpercentile(values, [1, 99]) if np.isfinite(values).any() else (0, 1))
    im = None
    for ax, (name, ls) in zip(axes[0], surfaces.items()):
        ax.imshow(ls.left, cmap="gray", vmin=0, vmax=255, alpha=0.45)
        im = ax.imshow(ls.disparity, cmap="turbo", vmin=vmin, vmax=vmax, interpolation="nearest")
        ax.set_title(f"{name}\n{ls.valid.mean():.1%} of the image valid", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=list(axes[0]), shrink=0.8, label="disparity (px)")
    fig.suptitle(title)
    return fig


def plot_coverage_bars(coverage: dict, *, ylabel: str = "coverage (depth within 1% of truth)", title: str = "",
                       reference: float | None = None):
    """Grouped bars: ``coverage[mode][object] -> fraction``; ``reference`` (a fraction) is drawn
    as a dotted line when given (the claims' thresholds live in ``notebooks/reproduce.toml``)."""
    modes = list(coverage)
    objects = list(next(iter(coverage.values())))
    x = np.arange(len(objects))
    width = 0.8 / len(modes)
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for k, mode in enumerate(modes):
        vals = [coverage[mode][o] for o in objects]
        bars = ax.bar(x + (k - (len(modes) - 1) / 2) * width, np.nan_to_num(vals), width, label=mode)
        for b, v in zip(bars, vals):
            ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 0.01, f"{v:.2f}", ha="center", fontsize=7)
    if reference is not None:
        ax.axhline(reference, color="0.4", lw=0.8, ls=":", label=f"{reference:.0%}")
    ax.set_xticks(x, objects)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_motorcycle_table(table):
    """Bad-2.0 and density of each method on Motorcycle (a table of
    :func:`vsrlib.evaluate.motorcycle.compare_on_motorcycle`), coloured by the
    source of the seeded matcher's prior (oracle, the pair itself, none).

    The table's timings are not drawn: a committed figure must not change from run to
    run (``benchmarks/bench_stereo.py`` measures the speed)."""
    panels = [("bad2", "bad-2.0 (missing counts as bad)"), ("density", "density")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.8 * len(panels), 4.0))
    by_prior = {"oracle": "tab:gray", "pair": "tab:blue", "none": "tab:orange"}
    colours = [by_prior.get(p, "tab:green") for p in table.get("prior", ["none"] * len(table))]
    for ax, (column, label) in zip(axes, panels):
        ax.bar(table["method"], table[column], color=colours)
        top = 1.05
        for k, v in enumerate(table[column]):
            ax.text(k, v + 0.01 * top, f"{v:.3f}", ha="center", fontsize=8)
        ax.set_ylabel(label)
        ax.set_ylim(0, top)
        ax.tick_params(axis="x", labelsize=8, labelrotation=30)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in by_prior.values()]
    axes[0].legend(handles, ["prior from truth (oracle)", "prior from the pair", "no prior (full range)"],
                   fontsize=7, loc="upper left")
    fig.suptitle(f"Middlebury 2014 Motorcycle {table.attrs.get('image_shape')}: seeded (10 x 10 prior, "
                 f"+-{table.attrs.get('half_width')} px) against full-range SGBM", fontsize=10)
    fig.tight_layout()
    return fig
