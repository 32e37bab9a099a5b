"""Figure of the map as the home origin sees it (notebook 08): each seed's run with and without.

:func:`plot_visibility` draws :func:`vsrlib.evaluate.visibility.visibility_rows`: per scene, each
seed's coverage and gross-error share without (``visibility = "none"``) and with the home
visibility filter (``"home"``), a grey line joining the two runs of one seed, so that a change
that holds on most seeds reads as most lines slanting the same way.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5 (step 3.3).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vsrlib.figures.tables import check_table

__all__ = ["plot_visibility"]

_PANELS = (("coverage", "coverage within 1 % (% of the field)", 100.0, "linear"),
           ("field_gross_error_fraction", "gross errors (% of the mapped field)", 100.0, "symlog"))
_COLOURS = {"none": "C0", "home": "C1"}


def _pairs(ax, rows: pd.DataFrame, figure: str, scale: float, scenes: list) -> None:
    for k, scene in enumerate(scenes):
        group = rows[rows["scene"] == scene]
        before = group[f"{figure}_none"].to_numpy(float) * scale
        after = group[f"{figure}_home"].to_numpy(float) * scale
        x0, x1 = k - 0.18, k + 0.18
        for b, a in zip(before, after):
            ax.plot([x0, x1], [b, a], color="0.75", lw=0.8, zorder=1)
        ax.scatter(np.full(before.size, x0), before, s=14, color=_COLOURS["none"], zorder=2,
                   label="visibility = none" if k == 0 else None)
        ax.scatter(np.full(after.size, x1), after, s=14, color=_COLOURS["home"], zorder=2,
                   label="visibility = home" if k == 0 else None)


def plot_visibility(rows: pd.DataFrame, *, gross_bound: float = 0.001, title: str = ""):
    """Coverage and gross errors per scene and seed, without and with the home visibility filter.

    Parameters
    ----------
    rows : pandas.DataFrame
        From :func:`vsrlib.evaluate.visibility.visibility_rows`.
    gross_bound : float
        The gross-error bound drawn as a dashed line (a fraction, 0.001 = 0.1 %).
    title : str

    Returns
    -------
    fig : matplotlib Figure
        Two panels: coverage (%) and gross errors (% of the mapped cells in the field, a
        symmetric-log axis: zero is drawn), scenes along the x axis.
    """
    need = ["scene"] + [f"{f}_{v}" for f, *_ in _PANELS for v in ("none", "home")]
    check_table("rows", rows, need, "vsrlib.evaluate.visibility.visibility_rows")
    scenes = list(dict.fromkeys(rows["scene"]))
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 1.6 * len(scenes)) * 1.6, 4.0))
    for ax, (figure, label, scale, axis_scale) in zip(axes, _PANELS):
        _pairs(ax, rows, figure, scale, scenes)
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
