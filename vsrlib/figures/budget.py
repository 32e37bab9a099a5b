"""Figures of the fixation budget (notebook 08): coverage against fixations, and where it is lost.

:func:`plot_budget_curves` draws :func:`vsrlib.evaluate.budget.budget_curves` (the median,
lowest and highest coverage over seeds after each fixation of the long runs), one panel per
scene, with the coverage bounds asked, the reference budget and each scene's textured bound
(:func:`vsrlib.evaluate.field_composition.textured_bound`); :func:`plot_coverage_loss` the
share of the field each object loses (:func:`vsrlib.evaluate.field_composition.coverage_loss`).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 6.3 (six fixations).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vsrlib.figures.tables import check_table

__all__ = ["plot_budget_curves", "plot_coverage_loss"]


def _panels(n: int, *, width: float = 4.2, height: float = 3.2):
    columns = min(n, 3)
    rows = -(-n // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(width * columns, height * rows), squeeze=False)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat)[:n]


_LOOP_COLOURS = ("C0", "C1", "C4", "C5")
"""One colour per loop after a failure (C2 is the textured bound's, C3 the reference budget's)."""


def plot_budget_curves(curves: pd.DataFrame, *, bounds=(0.85, 0.90), reference_fixations: int = 6,
                       textured: dict | None = None, title: str = ""):
    """Coverage after each fixation of the long runs, one panel per scene.

    Parameters
    ----------
    curves : pandas.DataFrame
        From :func:`vsrlib.evaluate.budget.budget_curves`: ``scene``, ``fixation``,
        ``median``, ``low``, ``high`` (0..1) and ``seeds``; with ``after_failure``, a line
        (and band) per loop.
    bounds : sequence of float
        Coverages drawn as dashed lines (0..1).
    reference_fixations : int
        The reference budget, drawn as a vertical line.
    textured : dict, optional
        ``{scene: textured bound (0..1)}``, drawn as a dotted line where below 1.
    title : str

    Returns
    -------
    fig : matplotlib Figure
        Coverage in % against the fixation number: the median line and the band of the
        lowest to highest seed, labelled with the seed count.

    Raises
    ------
    ValueError
        ``curves`` is empty or lacks a column.
    """
    check_table("curves", curves, ["scene", "fixation", "median", "low", "high", "seeds"],
                "vsrlib.evaluate.budget.budget_curves")
    scenes = list(dict.fromkeys(curves["scene"]))
    fig, axes = _panels(len(scenes))
    loops = list(dict.fromkeys(curves["after_failure"])) if "after_failure" in curves else [None]
    for ax, scene in zip(axes, scenes):
        k = np.arange(1, 2)
        for c, loop in enumerate(loops):
            line = curves[(curves["scene"] == scene) & ((curves["after_failure"] == loop) if loop else True)]
            if not len(line):
                continue
            line = line.sort_values("fixation")
            k = np.union1d(k, line["fixation"].to_numpy(int))
            name = f"after a failure: {loop}, " if loop and len(loops) > 1 else ""
            x = line["fixation"].to_numpy(int)
            colour = _LOOP_COLOURS[c % len(_LOOP_COLOURS)]
            ax.fill_between(x, 100 * line["low"].astype(float), 100 * line["high"].astype(float), color=colour,
                            alpha=0.2, label="lowest to highest seed" if c == 0 else None)
            ax.plot(x, 100 * line["median"].astype(float), "o-", color=colour, ms=3,
                    label=f"{name}median ({int(line['seeds'].max())} seeds)")
        for j, b in enumerate(bounds):
            ax.axhline(100 * b, color="k", ls="--", lw=0.8, alpha=0.4 + 0.3 * j)
            above = j == len(bounds) - 1      # the highest bound's label above its line, the others below
            ax.text(k[0], 100 * b + (0.8 if above else -4.5), f"{100 * b:.0f} %", fontsize=7, alpha=0.7)
        ax.axvline(reference_fixations, color="C3", lw=0.8, alpha=0.6, label=f"{reference_fixations} fixations")
        bound = (textured or {}).get(scene)
        if bound is not None and bound < 1 - 1e-6:      # the shares of a textured field sum to 1 in floats
            ax.axhline(100 * bound, color="C2", ls=":", lw=1.5, label=f"textured field {100 * bound:.0f} %")
        ax.set_title(scene)
        ax.set_xlabel("fixation")
        ax.set_ylabel("coverage (within 1 %), %")
        ax.set_ylim(0, 100)
        ax.set_xticks(np.arange(1, k.max() + 1, 1 if k.max() <= 12 else 2))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title or "coverage after each fixation of the longer scan")
    fig.tight_layout()
    return fig


def plot_coverage_loss(losses: pd.DataFrame, *, top: int = 5, title: str = ""):
    """The share of the field each object loses (not covered within 1 %), one panel per scene.

    Parameters
    ----------
    losses : pandas.DataFrame
        The tables of :func:`vsrlib.evaluate.field_composition.coverage_loss`, stacked
        with a ``scene`` column: ``object``, ``field_share``, ``covered_share`` and
        ``lost_share`` (0..1).
    top : int
        Objects drawn per scene (the largest losses; the rest summed as "others").
    title : str

    Returns
    -------
    fig : matplotlib Figure
        Horizontal bars in % of the field: covered and lost, per object.

    Raises
    ------
    ValueError
        ``losses`` is empty or lacks a column, or ``top`` is not a positive integer.
    """
    check_table("losses", losses, ["scene", "object", "field_share", "covered_share", "lost_share"],
                "vsrlib.evaluate.field_composition.coverage_loss")
    if isinstance(top, bool) or not isinstance(top, int) or top < 1:
        raise ValueError(f"top must be a positive integer, got {top!r}")
    scenes = list(dict.fromkeys(losses["scene"]))
    fig, axes = _panels(len(scenes), width=4.6, height=2.6)
    for ax, scene in zip(axes, scenes):
        rows = losses[losses["scene"] == scene].sort_values("lost_share", ascending=False, kind="stable")
        shown = rows.head(top)
        names, covered, lost = list(shown["object"]), list(shown["covered_share"]), list(shown["lost_share"])
        if len(rows) > top:
            rest = rows.iloc[top:]
            names.append(f"{len(rest)} other" + ("s" if len(rest) > 1 else ""))
            covered.append(rest["covered_share"].sum())
            lost.append(rest["lost_share"].sum())
        y = np.arange(len(names))[::-1]
        ax.barh(y, 100 * np.asarray(covered), color="C0", label="covered")
        ax.barh(y, 100 * np.asarray(lost), left=100 * np.asarray(covered), color="C3", alpha=0.7, label="lost")
        ax.set_yticks(y, names, fontsize=8)
        ax.set_xlim(left=0)
        ax.set_xlabel("share of the field, %")
        ax.set_title(f"{scene}: lost {100 * rows['lost_share'].sum():.0f} % of the field")
        ax.grid(axis="x", alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title or "where coverage is lost, per object")
    fig.tight_layout()
    return fig
