"""Figures of the robustness notebook (08): claims as distributions over seeds, noise and scenes.

Each function draws a table made by :mod:`vsrlib.evaluate.sweep_summary` from the sweep's
table (the figures were scored against ground truth there; nothing here reads truth):

* :func:`plot_seed_distributions`: per scene and mode, a box of the seeds' values with
  every seed drawn as a point (the reference seed, that of the single-run notebooks,
  marked), for the coverage, the map's mean and gross error and the fixations completed;
* :func:`plot_noise_series`: the focus search's and the map's figures against sensor noise;
* :func:`plot_stage_failures`: which stage fails where, as shares of the runs.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 and 6.3.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

__all__ = ["SEED_PANELS", "NOISE_PANELS", "NOISE_LEVELS", "plot_seed_distributions", "plot_noise_series", "plot_stage_failures"]

SEED_PANELS = (
    ("coverage", "coverage of the field (within 1 %)", "percent"),
    ("field_mean_abs_rel_error", "map mean |relative error| (field)", "log"),
    ("field_gross_error_fraction", "map gross errors (> 5 %)", "percent"),
    ("successful_fixations", "fixations that succeeded", "count"),
)
"""(column, axis label, scale) of the panels of :func:`plot_seed_distributions`."""

NOISE_PANELS = (
    ("median_abs_rel_depth_error_105mm_held_out", "focus search: median |relative depth error|\n(105 mm, held out)",
     "log"),
    ("found_fraction_105mm_held_out", "focus search: share of searches with a peak", "percent"),
    ("field_mean_abs_rel_error", "map: mean |relative error| (field)", "log"),
    ("coverage", "map: coverage of the field (within 1 %)", "percent"),
)
"""(figure, axis label, scale) of the panels of :func:`plot_noise_series`."""

NOISE_LEVELS = (0.0, 1.0, 2.0, 4.0, 8.0)
"""The study's noise series (grey levels): always on the x axis of :func:`plot_noise_series`."""

_MODE_COLOURS = {"paper": "tab:blue", "full_grid": "tab:green"}
_JITTER_SEED = 0   # the points' jitter is seeded: the same table draws the same picture


def _need(frame, columns, what: str) -> pd.DataFrame:
    if not isinstance(frame, pd.DataFrame):
        raise TypeError(f"{what} must be a pandas DataFrame, got {type(frame).__name__}")
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ValueError(f"{what} lacks column(s) {missing} (has {list(frame.columns)})")
    return frame


def _scale_axis(ax, scale: str, axis: str = "x") -> None:
    """Log, percent (from 0) or count (integers from 0) along ``axis``."""
    from matplotlib.ticker import MaxNLocator, NullFormatter, PercentFormatter

    which = ax.xaxis if axis == "x" else ax.yaxis
    low = ax.set_xlim if axis == "x" else ax.set_ylim
    if scale == "log":
        (ax.set_xscale if axis == "x" else ax.set_yscale)("log")
        which.set_minor_formatter(NullFormatter())     # labelled minor ticks overlap over a short range
    elif scale == "percent":
        which.set_major_formatter(PercentFormatter(1.0))
        top = ax.dataLim.x1 if axis == "x" else ax.dataLim.y1
        top = 1.08 * top if np.isfinite(top) and top > 0 else 0.01
        low(0, top)
    elif scale == "count":
        which.set_major_locator(MaxNLocator(integer=True))
        low(left=-0.3) if axis == "x" else low(bottom=-0.3)


def _strip(ax, position: float, values: np.ndarray, seeds: np.ndarray, colour: str, highlight_seed, *,
           rng, label=None) -> None:
    """One horizontal box of the finite values, every value a jittered point; the highlight seed in red."""
    finite = np.isfinite(values)
    if finite.sum() >= 2:
        ax.boxplot(values[finite], positions=[position], orientation="horizontal", widths=0.6, showfliers=False,
                   patch_artist=True, boxprops=dict(facecolor=colour, alpha=0.2), medianprops=dict(color=colour))
    xy = (values, position + rng.uniform(-0.18, 0.18, values.size))
    ax.scatter(*(v[finite] for v in xy), s=14, color=colour, alpha=0.8, zorder=3, label=label)
    marked = finite & (seeds == highlight_seed)
    if marked.any():
        ax.scatter(*(v[marked] for v in xy), s=50, marker="D", facecolor="none", edgecolor="red", zorder=4,
                   label=f"seed {highlight_seed}" if label else None)


def plot_seed_distributions(rows: pd.DataFrame, *, highlight_seed: int = 0, limits: dict | None = None,
                            panels=SEED_PANELS, title: str = "Per scene and mode, over seeds (noise 1 grey level)"):
    """Box and strip plots of the per-seed figures, one row of boxes per (scene, mode).

    Parameters
    ----------
    rows : pandas.DataFrame
        One row per run: ``scene`` (name), ``mode``, ``seed`` and the panels' columns
        (:func:`vsrlib.evaluate.sweep_summary.seed_rows`); coverage and gross errors are
        fractions, errors relative.
    highlight_seed : int
        The seed marked with a red diamond (the single-run notebooks' seed).
    limits : dict, optional
        ``{column: value}``: a dashed line per panel (a claim's threshold, from the
        reproduction config; none by default).
    panels : sequence of (column, label, scale)
        Scale ``percent``, ``log`` or ``count``.
    title : str

    Returns
    -------
    fig : matplotlib Figure
        One axes per panel; boxes along y, the first group at the top.
    """
    rows = _need(rows, ["scene", "mode", "seed", *(p[0] for p in panels)], "rows")
    groups = list(dict.fromkeys(zip(rows["scene"], rows["mode"])))
    if not groups:
        raise ValueError("rows is empty: no run to draw")
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 0.5 * len(groups) + 1.8), sharey=True,
                             squeeze=False)
    rng = np.random.default_rng(_JITTER_SEED)
    for ax, (column, label, scale) in zip(axes[0], panels):
        seen = set()
        for k, (scene, mode) in enumerate(groups):
            group = rows[(rows["scene"] == scene) & (rows["mode"] == mode)]
            values = pd.to_numeric(group[column], errors="coerce").to_numpy(float)
            _strip(ax, -k, values, group["seed"].to_numpy(int), _MODE_COLOURS.get(mode, "0.4"), highlight_seed,
                   rng=rng, label=None if mode in seen else mode)
            seen.add(mode)
            if not np.isfinite(values).any():
                ax.text(0.02, -k, "no value", transform=ax.get_yaxis_transform(), va="center", fontsize=8,
                        color="0.4")
        if limits and column in limits:
            ax.axvline(limits[column], color="k", ls="--", lw=1, label="a claim's limit")
        _scale_axis(ax, scale)
        ax.set_xlabel(label)
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks([-k for k in range(len(groups))], [f"{s} / {m}" for s, m in groups])
    handles = {h.get_label(): h for ax in axes[0] for h in ax.get_legend_handles_labels()[0]}
    fig.legend(handles.values(), handles.keys(), loc="upper right", fontsize=8, ncol=len(handles))
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    return fig


def plot_noise_series(values: pd.DataFrame, *, highlight_seed: int = 0, panels=NOISE_PANELS,
                      title: str = "Against sensor noise (grey levels of read noise)"):
    """Per-seed figures against noise: a strip of seeds at each level and the median line.

    Parameters
    ----------
    values : pandas.DataFrame
        ``figure``, ``noise_sigma`` (grey levels), ``seed``, ``value``
        (:func:`vsrlib.evaluate.sweep_summary.noise_values`).
    highlight_seed : int
        The seed marked with a red diamond.
    panels : sequence of (figure, label, scale)
    title : str

    Returns
    -------
    fig : matplotlib Figure
        One axes per panel (2 columns); x is the noise in grey levels (ticks at
        :data:`NOISE_LEVELS` and any other level in the table); the median line is
        labelled ``median``.
    """
    values = _need(values, ["figure", "noise_sigma", "seed", "value"], "values")
    ncols = 2
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(11, 3.6 * nrows), squeeze=False)
    rng = np.random.default_rng(_JITTER_SEED)
    for ax, (figure, label, scale) in zip(axes.flat, panels):
        rows = values[values["figure"] == figure]
        levels = sorted(set(rows["noise_sigma"].astype(float)))
        medians = []
        for level in levels:
            at = rows[np.isclose(rows["noise_sigma"].astype(float), level)]
            v = at["value"].to_numpy(float)
            # strips without boxes: at 5 seeds a box says less than the points
            jitter = rng.uniform(-0.12, 0.12, v.size)
            ax.scatter(level + jitter, v, s=14, color="tab:blue", alpha=0.7, zorder=3)
            mark = at["seed"].to_numpy(int) == highlight_seed
            ax.scatter(level + jitter[mark], v[mark], s=50, marker="D", facecolor="none", edgecolor="red", zorder=4)
            medians.append(float(np.nanmedian(v)) if np.isfinite(v).any() else math.nan)
        ax.plot(levels, medians, "-", marker="_", ms=22, mew=2, color="tab:blue", lw=1.5, label="median")
        if not levels:
            ax.text(0.5, 0.5, "not in the table", transform=ax.transAxes, ha="center", color="0.4")
        _scale_axis(ax, scale, axis="y")
        ticks = sorted(set(levels) | set(NOISE_LEVELS))
        ax.set_xticks(ticks)
        ax.set_xlim(min(ticks) - 0.6, max(ticks) + 0.6)
        ax.set_xlabel("sensor noise (grey levels)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


_FAILURE_BARS = (("first_fixation_failed", "first fixation failed", "tab:red"),
                 ("first_patch_empty", "first patch without a valid pixel", "tab:orange"),
                 ("not_all_fixations", "a fixation failed", "gold"),
                 ("task_failed", "task raised an error", "0.3"))


def plot_stage_failures(failures: pd.DataFrame, *, title: str = "Which stage fails where (share of the runs)"):
    """Grouped horizontal bars per (scene, mode): the shares of runs failing at each stage.

    Parameters
    ----------
    failures : pandas.DataFrame
        The reconstruct rows of :func:`vsrlib.evaluate.sweep_summary.stage_failures`
        (``scene``, ``mode``, ``runs``, ``failed_tasks``, ``first_fixation_failed``,
        ``first_patch_empty``, ``all_fixations_succeeded``); other stages' rows are left out.
    title : str

    Returns
    -------
    fig : matplotlib Figure
        One axes; x from 0 to 1; one bar per share and group (a group's task failures
        over its runs and failed tasks).
    """
    need = ["scene", "mode", "runs", "failed_tasks", "first_fixation_failed", "first_patch_empty",
            "all_fixations_succeeded"]
    frame = _need(failures, need, "failures")
    if "stage" in frame.columns:
        frame = frame[frame["stage"] == "reconstruct"]
    if not len(frame):
        raise ValueError("failures has no reconstruct row to draw")
    total = (frame["runs"] + frame["failed_tasks"]).to_numpy(float)
    shares = {"first_fixation_failed": frame["first_fixation_failed"].to_numpy(float),
              "first_patch_empty": frame["first_patch_empty"].to_numpy(float),
              "not_all_fixations": 1.0 - frame["all_fixations_succeeded"].to_numpy(float),
              "task_failed": np.divide(frame["failed_tasks"].to_numpy(float), total, out=np.zeros(len(frame)),
                                       where=total > 0)}
    y = -np.arange(len(frame), dtype=float)
    height = 0.8 / len(_FAILURE_BARS)
    fig, ax = plt.subplots(figsize=(8, 0.55 * len(frame) + 1.6))
    for j, (key, label, colour) in enumerate(_FAILURE_BARS):
        ax.barh(y + 0.4 - (j + 0.5) * height, np.nan_to_num(shares[key]), height=height, color=colour, label=label)
    for k in np.flatnonzero(np.nansum(np.vstack(list(shares.values())), axis=0) == 0):
        ax.text(0.01, y[k], "no failure", va="center", fontsize=8, color="0.4")
    ax.set_yticks(y, [f"{s} / {m} ({int(n)})" for s, m, n in zip(frame["scene"], frame["mode"], total)])
    ax.set_xlim(0, 1)
    from matplotlib.ticker import PercentFormatter

    ax.xaxis.set_major_formatter(PercentFormatter(1.0))
    ax.set_xlabel("share of the runs (runs in brackets)")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12 - 0.4 / (len(frame) + 2)), fontsize=8, ncol=2)
    ax.set_title(title)
    fig.tight_layout()
    return fig
