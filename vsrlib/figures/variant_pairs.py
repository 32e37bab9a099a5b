"""Figure of one loop parameter at two values (notebook 08): each seed's run at both.

:func:`plot_paired` draws :func:`vsrlib.evaluate.variant_pairs.paired_rows`: per scene, each
seed's coverage and gross-error share at the parameter's first and second value, a grey line
joining the two runs of one seed, so that a change that holds on most seeds reads as most lines
slanting the same way.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vsrlib.figures.tables import check_table

__all__ = ["plot_paired"]

_PANELS = (("coverage", "coverage within 1 % (% of the field)", 100.0, "linear"),
           ("field_gross_error_fraction", "gross errors (% of the mapped field)", 100.0, "symlog"))


def _pairs(ax, rows: pd.DataFrame, figure: str, scale: float, scenes: list, parameter: str, values) -> None:
    for k, scene in enumerate(scenes):
        group = rows[rows["scene"] == scene]
        before = group[f"{figure}_{values[0]}"].to_numpy(float) * scale
        after = group[f"{figure}_{values[1]}"].to_numpy(float) * scale
        x0, x1 = k - 0.18, k + 0.18
        for b, a in zip(before, after):
            ax.plot([x0, x1], [b, a], color="0.75", lw=0.8, zorder=1)
        ax.scatter(np.full(before.size, x0), before, s=14, color="C0", zorder=2,
                   label=f"{parameter} = {values[0]}" if k == 0 else None)
        ax.scatter(np.full(after.size, x1), after, s=14, color="C1", zorder=2,
                   label=f"{parameter} = {values[1]}" if k == 0 else None)


def plot_paired(rows: pd.DataFrame, *, parameter: str, values: tuple, gross_bound: float = 0.001, title: str = ""):
    """Coverage and gross errors per scene and seed, at a loop parameter's two values.

    Parameters
    ----------
    rows : pandas.DataFrame
        From :func:`vsrlib.evaluate.variant_pairs.paired_rows`.
    parameter : str
        The parameter compared (for the legend).
    values : (first, second)
        Its two values, as in the rows' columns ``<figure>_<value>``.
    gross_bound : float
        The gross-error bound drawn as a dashed line (a fraction, 0.001 = 0.1 %).
    title : str

    Returns
    -------
    fig : matplotlib Figure
        Two panels: coverage (%) and gross errors (% of the mapped cells in the field, a
        symmetric-log axis: zero is drawn), scenes along the x axis.
    """
    need = ["scene"] + [f"{f}_{v}" for f, *_ in _PANELS for v in values]
    check_table("rows", rows, need, "vsrlib.evaluate.variant_pairs.paired_rows")
    scenes = list(dict.fromkeys(rows["scene"]))
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 1.6 * len(scenes)) * 1.6, 4.0))
    for ax, (figure, label, scale, axis_scale) in zip(axes, _PANELS):
        _pairs(ax, rows, figure, scale, scenes, parameter, values)
        ax.set_xticks(range(len(scenes)), scenes, rotation=20, ha="right")
        ax.set_xlim(-0.6, len(scenes) - 0.4)
        ax.set_ylabel(label)
        if axis_scale == "symlog":
            ax.set_yscale("symlog", linthresh=0.01)
            ax.set_ylim(bottom=0)
            ax.axhline(100.0 * gross_bound, color="C3", ls="--", lw=1, label=f"{100 * gross_bound:g} % bound")
        else:
            ax.set_ylim(0, 100)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
