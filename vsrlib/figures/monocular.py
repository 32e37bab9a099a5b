"""Figure of monocular focus on the map's holes (notebook 08): what the views cost and added.

:func:`plot_monocular` draws :func:`vsrlib.evaluate.monocular_sweep.monocular_rows`: per scene,
each seed's coverage before and after the views (a grey line joining one seed's two runs),
and the accuracy of the cells the views added (share within 1 % of the true range, and beyond
5 %), with the views' frames per percentage point of coverage written under each scene.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3 and 7.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vsrlib.figures.tables import check_table

__all__ = ["plot_monocular"]

_NEEDED = ("scene", "coverage_before", "coverage_after", "added_within_1pct", "added_gross", "frames_views",
           "coverage_gain")


def _coverage_panel(ax, rows: pd.DataFrame, scenes: list) -> None:
    for k, scene in enumerate(scenes):
        g = rows[rows["scene"] == scene]
        before, after = (100.0 * g[c].to_numpy(float) for c in ("coverage_before", "coverage_after"))
        for b, a in zip(before, after):
            ax.plot([k - 0.18, k + 0.18], [b, a], color="0.75", lw=0.8, zorder=1)
        ax.scatter(np.full(before.size, k - 0.18), before, s=14, color="C0", zorder=2,
                   label="the loop's map" if k == 0 else None)
        ax.scatter(np.full(after.size, k + 0.18), after, s=14, color="C2", zorder=2,
                   label="after the monocular views" if k == 0 else None)
        gain = g["coverage_gain"].to_numpy(float)
        frames = g["frames_views"].to_numpy(float)
        per_point = np.nanmedian(frames[gain > 0] / (100 * gain[gain > 0])) if np.any(gain > 0) else np.nan
        ax.annotate(f"+{100 * np.nanmedian(gain):.1f} pt\n{per_point:.0f} fr/pt", (k, 2), ha="center", fontsize=7)
    ax.set_ylim(0, 100)
    ax.set_ylabel("coverage within 1 % (% of the field)")


def _accuracy_panel(ax, rows: pd.DataFrame, scenes: list) -> None:
    for column, colour, label, dx in (("added_within_1pct", "C2", "added cells within 1 %", -0.12),
                                      ("added_gross", "C3", "added cells beyond 5 %", 0.12)):
        for k, scene in enumerate(scenes):
            values = 100.0 * rows.loc[rows["scene"] == scene, column].to_numpy(float)
            ax.scatter(np.full(values.size, k + dx), values, s=14, color=colour, label=label if k == 0 else None)
    ax.set_ylim(-2, 102)
    ax.set_ylabel("% of the cells the views added")


def plot_monocular(rows: pd.DataFrame, *, title: str = ""):
    """Coverage before and after the monocular views, and the accuracy of what they added, per scene and seed.

    Parameters
    ----------
    rows : pandas.DataFrame
        From :func:`vsrlib.evaluate.monocular_sweep.monocular_rows`.
    title : str

    Returns
    -------
    fig : matplotlib Figure
        Two panels, scenes along the x axis: each seed's coverage (%) before and after (the
        median gain in points and the views' frames per point written at the bottom), and
        the added cells' shares within 1 % and beyond 5 % of the true range; without rows,
        one line saying so.
    """
    if isinstance(rows, pd.DataFrame) and not len(rows) and set(_NEEDED) <= set(rows.columns):
        fig, ax = plt.subplots(figsize=(7.0, 1.6))   # a sweep without such rows: say so, no empty axes
        ax.axis("off")
        ax.text(0.5, 0.5, "no sweep rows with monocular views: run `make sweep`", ha="center", va="center")
        return fig
    check_table("rows", rows, list(_NEEDED), "vsrlib.evaluate.monocular_sweep.monocular_rows")
    scenes = list(dict.fromkeys(rows["scene"]))
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 1.6 * len(scenes)) * 1.6, 4.0))
    for ax, draw in zip(axes, (_coverage_panel, _accuracy_panel)):
        draw(ax, rows, scenes)
        ax.set_xticks(range(len(scenes)), scenes, rotation=20, ha="right")
        ax.set_xlim(-0.6, len(scenes) - 0.4)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
