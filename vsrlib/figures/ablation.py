"""Figures of the integration ablation (notebook 07): bars per method, maps side by side.

The bars are drawn from the table of :func:`vsrlib.evaluate.ablation.ablation_table`; the
panoramas from each method's :class:`~vsrlib.observer.map.surface_map.SurfaceMap` (range-coloured, one
colour scale for all) and, for the accuracy panels, from the codes of
:func:`vsrlib.evaluate.ablation.accuracy_grid` (computed against truth by the caller).
Panoramas are in azimuth and elevation about home, azimuth to the right and elevation
up, with the field of interest dashed.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, the abstract, Sections 6.3 (Figures 10
   and 11) and 7.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.patches import Patch, Rectangle

from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, angles_from_points, check_field
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["CUE_COLOURS", "plot_ablation_bars", "plot_ablation_panoramas", "plot_ablation_accuracy",
           "plot_gallery_claims"]

CUE_COLOURS = {"focus": "tab:orange", "vergence": "tab:purple", "stereo": "tab:blue", "integrated": "tab:green"}
"""Bar colour of each cue."""

_ACCURACY_COLOURS = ("white", "tab:green", "gold", "tab:red")


def _check_table(table):
    import pandas as pd

    need = {"method", "cue", "coverage", "mean_abs_rel_error", "gross_error_fraction", "frames"}
    if not isinstance(table, pd.DataFrame) or not need <= set(table.columns):
        raise TypeError(f"table must be the DataFrame of vsrlib.evaluate.ablation.ablation_table "
                        f"(columns {sorted(need)})")
    return table


def _check_maps(maps) -> dict:
    if not isinstance(maps, dict) or not maps:
        raise ValueError("maps must be a non-empty dict of method -> SurfaceMap")
    for name, m in maps.items():
        if not isinstance(m, SurfaceMap):
            raise TypeError(f"maps[{name!r}] must be a SurfaceMap, got {type(m).__name__}")
    return maps


def plot_ablation_bars(table, *, title: str = "The same scan with each cue alone and together"):
    """Coverage, mean |relative error|, gross errors and frames per method, one bar each.

    Parameters
    ----------
    table : pandas.DataFrame
        From :func:`vsrlib.evaluate.ablation.ablation_table`.
    title : str

    Returns
    -------
    fig : matplotlib Figure
    """
    table = _check_table(table)
    names = list(table["method"])
    colours = [CUE_COLOURS.get(c, "0.5") for c in table["cue"]]
    y = np.arange(len(names))
    panels = (("coverage", "coverage of the field (within 1 %)", False, lambda v: f"{100 * v:.2f} %"),
              ("mean_abs_rel_error", "mean |relative depth error|", True, lambda v: f"{100 * v:.3g} %"),
              ("gross_error_fraction", "gross errors (> 5 %) of the map", False, lambda v: f"{100 * v:.2g} %"),
              ("frames", "frames grabbed", True, lambda v: f"{v:.0f}"))
    fig, axes = plt.subplots(1, len(panels), figsize=(17, 0.55 * len(names) + 1.8), sharey=True)
    for ax, (column, label, log, fmt) in zip(axes, panels):
        values = table[column].to_numpy(float)
        shown = np.where(np.isfinite(values), values, 0.0)
        if log:
            positive = shown[shown > 0]
            floor = positive.min() / 3 if positive.size else 1e-6
            shown = np.where(shown > 0, shown, floor)
            ax.set_xscale("log")
        ax.barh(y, shown, color=colours)
        for yi, v, s in zip(y, values, shown):
            ax.text(s, yi, " " + (fmt(v) if math.isfinite(v) else "n/a"), va="center", fontsize=8)
        ax.set_xlabel(label)
        ax.grid(axis="x", alpha=0.3)
        if column in ("coverage", "gross_error_fraction"):
            ax.set_xlim(0, max(1e-3, float(np.nanmax(shown)) * 1.35))
        else:
            lo, hi = ax.get_xlim()
            ax.set_xlim(lo, hi * 4)
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    handles = [Patch(color=c, label=cue) for cue, c in CUE_COLOURS.items() if cue in set(table["cue"])]
    fig.legend(handles=handles, loc="upper right", fontsize=8, ncol=len(handles))
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _panel_layout(n: int):
    cols = 2 if n > 1 else 1
    rows = math.ceil(n / cols)
    return rows, cols


def _decorate(ax, surface_map, field, fixation_points, margin_deg):
    az0, az1, el0, el1 = np.degrees(check_field(field))
    ax.add_patch(Rectangle((az0, el0), az1 - az0, el1 - el0, fill=False, ls="--", lw=1.0, ec="k"))
    if fixation_points is not None and len(fixation_points):
        P = np.asarray(fixation_points, float).reshape(-1, 3)
        P = P[np.all(np.isfinite(P), axis=1)]
        if len(P):
            az, el, _ = angles_from_points(P)
            ax.plot(np.degrees(az), np.degrees(el), "+", color="r", ms=8, mew=1.5)
    ax.set_xlim(az0 - margin_deg, az1 + margin_deg)
    ax.set_ylim(el0 - margin_deg, el1 + margin_deg)
    ax.set_xlabel("azimuth (deg)", fontsize=8)
    ax.set_ylabel("elevation (deg)", fontsize=8)
    ax.tick_params(labelsize=7)


def plot_ablation_panoramas(maps: dict, *, fixation_points=None, field=FIELD_OF_INTEREST_RAD, captions=None,
                            vmin: float | None = None, vmax: float | None = None, margin_deg: float = 2.0,
                            title: str = "Each method's map, coloured by range (one scale)"):
    """Every method's map side by side as a range-coloured panorama about home.

    Parameters
    ----------
    maps : dict of str -> SurfaceMap
    fixation_points : (n, 3) array_like, m, optional
        Marked with red crosses on every panel (the scan's fixation points).
    field : (az_min, az_max, el_min, el_max), rad
        Drawn dashed.
    captions : dict of str -> str, optional
        A second title line per method (e.g. its coverage).
    vmin, vmax : float, m, optional
        Range scale; default the 1st and 99th percentiles over all maps.
    margin_deg : float
        View beyond the field.

    Returns
    -------
    fig : matplotlib Figure
    """
    maps = _check_maps(maps)
    ranges = [m.range_grid()[m.mapped] for m in maps.values()]
    values = np.concatenate(ranges) if any(r.size for r in ranges) else np.array([2.0, 4.0])
    lo, hi = np.nanpercentile(values, [1, 99])
    vmin = float(lo) if vmin is None else vmin
    vmax = float(hi) if vmax is None else vmax
    rows, cols = _panel_layout(len(maps))
    fig, axes = plt.subplots(rows, cols, figsize=(7.2 * cols, 2.9 * rows + 0.6), squeeze=False, layout="constrained")
    im = None
    for ax, (name, m) in zip(axes.flat, maps.items()):
        r = np.where(m.mapped, m.range_grid(), np.nan)
        im = ax.imshow(r, extent=np.degrees(m.extent), origin="upper", cmap="viridis_r", vmin=vmin, vmax=vmax,
                       interpolation="nearest", aspect="equal")
        _decorate(ax, m, field, fixation_points, margin_deg)
        extra = f"\n{captions[name]}" if captions and name in captions else ""
        ax.set_title(f"{name}{extra}", fontsize=9)
    for ax in list(axes.flat)[len(maps):]:
        ax.set_visible(False)
    fig.colorbar(im, ax=list(axes.flat), shrink=0.7, label="range from the platform (m)")
    fig.suptitle(title)
    return fig


def plot_ablation_accuracy(maps: dict, codes: dict, *, fixation_points=None, field=FIELD_OF_INTEREST_RAD,
                           captions=None, margin_deg: float = 2.0,
                           title: str = "Each method's map against truth"):
    """Every method's map coloured by its accuracy: within 1 %, 1 to 5 %, beyond 5 %.

    Parameters
    ----------
    maps : dict of str -> SurfaceMap
        Gives each panel's direction grid.
    codes : dict of str -> (n_el, n_az) int ndarray
        From :func:`vsrlib.evaluate.ablation.accuracy_grid` (0 no estimate, 1 within
        1 %, 2 within 5 %, 3 beyond).
    fixation_points, field, captions, margin_deg :
        As :func:`plot_ablation_panoramas`.

    Returns
    -------
    fig : matplotlib Figure
    """
    maps = _check_maps(maps)
    if not isinstance(codes, dict) or set(codes) != set(maps):
        raise ValueError(f"codes must be a dict with the same methods as maps ({list(maps)})")
    cmap = ListedColormap(_ACCURACY_COLOURS)
    norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5, 3.5], cmap.N)
    rows, cols = _panel_layout(len(maps))
    fig, axes = plt.subplots(rows, cols, figsize=(7.2 * cols, 2.9 * rows + 0.9), squeeze=False, layout="constrained")
    for ax, (name, m) in zip(axes.flat, maps.items()):
        c = np.asarray(codes[name])
        if c.shape != m.shape:
            raise ValueError(f"codes[{name!r}] has shape {c.shape}, the map {m.shape}")
        ax.imshow(c, extent=np.degrees(m.extent), origin="upper", cmap=cmap, norm=norm, interpolation="nearest",
                  aspect="equal")
        _decorate(ax, m, field, fixation_points, margin_deg)
        extra = f"\n{captions[name]}" if captions and name in captions else ""
        ax.set_title(f"{name}{extra}", fontsize=9)
    for ax in list(axes.flat)[len(maps):]:
        ax.set_visible(False)
    handles = [Patch(facecolor=col, edgecolor="0.5", label=label)
               for col, label in zip(_ACCURACY_COLOURS[1:], ("within 1 %", "1 to 5 %", "over 5 % (gross)"))]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, bbox_to_anchor=(0.5, -0.02))
    fig.suptitle(title)
    return fig


_MAP_STYLE = {"integrated": ("paper mode", "tab:green", "paper"),
              "integrated_full_grid": ("full-grid mode", "darkgreen", "paper"),
              "integrated_full": ("full mode, own scan", "tab:olive", "full")}
"""Each integrated map's label, colour and the scan its single cues revisited."""
_SCAN_CUE_STYLE = {"paper": ("best single cue, paper scan", CUE_COLOURS["focus"]),
                   "full": ("best single cue, full mode's scan", "navajowhite")}


def _coverage_bars(claims) -> list:
    """(label, colour, value column, frame rows, map name or None): the bars of each scene, in order."""
    present = [m for m in _MAP_STYLE if m in set(claims["integrated"])]
    bars = []
    for scan, (cue_label, cue_colour) in _SCAN_CUE_STYLE.items():
        maps = [m for m in present if _MAP_STYLE[m][2] == scan]
        for m in maps:
            bars.append((_MAP_STYLE[m][0], _MAP_STYLE[m][1], "coverage_median", claims[claims["integrated"] == m], m))
        if maps:
            bars.append((cue_label, cue_colour, "best_single_cue_coverage_median",
                         claims[claims["integrated"] == maps[0]], None))
    return bars


def plot_gallery_claims(claims, shared, *, title: str = "The abstract's claim on every scene of the sweep"):
    """Per scene: coverage of the integrated maps beside the best single cue, and errors on shared cells.

    Left, the median coverage over seeds of each integrated map and, per scan, of the
    single cue of highest median coverage over that scan, with the seeds on which the
    whole claim holds written beside each map's bar (``k/n``). Right, per single cue compared on shared cells, the median
    ratio of the map's mean error to the cue's there (log scale; right of 1 the map is
    worse), with the seeds on which the map was no worse.

    Parameters
    ----------
    claims : pandas.DataFrame
        From :func:`vsrlib.evaluate.ablation_sweep.claim_table`.
    shared : pandas.DataFrame
        From :func:`vsrlib.evaluate.ablation_sweep.shared_cell_table`.
    title : str

    Returns
    -------
    fig : matplotlib Figure
    """
    import pandas as pd

    for name, frame, need in (("claims", claims, {"scene", "integrated", "seeds", "claim_holds", "coverage_median",
                                                   "best_single_cue", "best_single_cue_coverage_median"}),
                              ("shared", shared, {"scene", "integrated", "cue", "seeds_compared", "no_worse",
                                                  "error_ratio_median"})):
        if not isinstance(frame, pd.DataFrame) or not need <= set(frame.columns):
            raise TypeError(f"{name} must be the DataFrame of vsrlib.evaluate.ablation_sweep "
                            f"(columns {', '.join(sorted(need))})")
    scenes = list(dict.fromkeys(claims["scene"]))
    rows = [(s, r) for s in scenes for r in shared[shared["scene"] == s].itertuples()]
    fig, (left, right) = plt.subplots(1, 2, figsize=(15, max(1.4 * len(scenes), 0.22 * len(rows), 1.0) + 2.2))
    y = np.arange(len(scenes))
    bars = _coverage_bars(claims)
    height = 0.84 / max(len(bars), 1)
    for i, (label, colour, column, frame, integrated) in enumerate(bars):
        part = frame.set_index("scene").reindex(scenes)
        values = part[column].to_numpy(float)
        yi = y + (i - (len(bars) - 1) / 2) * height
        left.barh(yi, np.nan_to_num(values), height, color=colour, label=label)
        for yk, v, row in zip(yi, values, part.itertuples()):
            if not math.isfinite(v):
                continue
            text = (f" {v:.2f}, claim {int(row.claim_holds)}/{int(row.seeds)}" if integrated
                    else f" {v:.2f} ({row.best_single_cue})")
            left.text(v, yk, text, va="center", fontsize=7)
    left.set_yticks(y, scenes)
    left.invert_yaxis()
    left.set_xlim(0, 1.45)
    left.set_xlabel("coverage of the field within 1 % (median over seeds)")
    left.legend(loc="lower right", fontsize=8)
    left.grid(axis="x", alpha=0.3)
    labels = [f"{s}: {r.cue} ({_MAP_STYLE[r.integrated][0]})" for s, r in rows]
    ratios = np.array([r.error_ratio_median for _, r in rows], dtype=float)
    yy = np.arange(len(rows))
    colours = [_MAP_STYLE[r.integrated][1] for _, r in rows]
    right.barh(yy, np.where(np.isfinite(ratios), ratios, 1.0) - 1.0, left=1.0, color=colours)
    for yi, v, (_, r) in zip(yy, ratios, rows):
        right.text(max(v, 1.0) if math.isfinite(v) else 1.0, yi,
                   f" {v:.2f}, no worse {r.no_worse}/{r.seeds_compared}", va="center", fontsize=7)
    right.axvline(1.0, color="k", lw=0.8)
    right.set_xscale("log")
    finite = ratios[np.isfinite(ratios) & (ratios > 0)]
    right.set_xlim(min(finite.min(), 1.0) / 2 if finite.size else 0.1,
                   max(finite.max(), 1.0) * 8 if finite.size else 10.0)   # room for the labels
    right.set_yticks(yy, labels, fontsize=7)
    right.invert_yaxis()
    right.set_xlabel("map's mean error / cue's, on the cells both mapped (median over seeds)")
    right.grid(axis="x", alpha=0.3)
    if not rows:
        right.text(0.5, 0.5, "no single cue shares enough cells", transform=right.transAxes, ha="center")
    fig.suptitle(title)
    fig.tight_layout()
    return fig
