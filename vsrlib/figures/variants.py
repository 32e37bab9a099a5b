"""Figures of the future-work notebook (09): a variant of the loop beside the paper's, per scene.

:func:`plot_variant_summary` draws the table of
:func:`vsrlib.evaluate.variants.variant_summary` (medians over a sweep's seeds, scored
against ground truth there): coverage, mean and gross error and frames per fixation, one
pair of bars per scene; :func:`plot_coverage_curves` the medians of
:func:`vsrlib.evaluate.variants.coverage_curves`, the coverage after each fixation, one
panel per scene. The coverage after each fixation of single runs is drawn by
:func:`vsrlib.figures.mapping.plot_coverage`.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4.1.2, 4.2.2 and 6.2.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vsrlib.figures.tables import check_table

__all__ = ["VARIANT_PANELS", "plot_variant_summary", "plot_coverage_curves"]

VARIANT_PANELS = (
    ("coverage", "coverage of the field (within 1 %), %", 100.0),
    ("field_mean_abs_rel_error", "map mean |relative error| (field), %", 100.0),
    ("field_gross_error_fraction", "map gross errors (> 5 %), %", 100.0),
    ("frames_per_fixation", "frames per fixation", 1.0),
)
"""(column, axis label, scale) of the panels of :func:`plot_variant_summary`."""


def plot_variant_summary(summary: pd.DataFrame, *, title: str = ""):
    """Medians over seeds of a reference and a variant, per scene, one panel per figure.

    Parameters
    ----------
    summary : pandas.DataFrame
        From :func:`vsrlib.evaluate.variants.variant_summary`: ``scene``, ``value``,
        ``seeds`` and the columns of :data:`VARIANT_PANELS`.
    title : str
        The figure's title.

    Returns
    -------
    fig : matplotlib Figure
        Four panels; bars labelled with the value and its seed count.

    Raises
    ------
    ValueError
        ``summary`` is empty or lacks a column.
    """
    check_table("summary", summary, ["scene", "value", "seeds", *(c for c, _, _ in VARIANT_PANELS)],
                "vsrlib.evaluate.variants.variant_summary")
    scenes = list(dict.fromkeys(summary["scene"]))
    values = list(dict.fromkeys(summary["value"]))
    width = 0.8 / len(values)
    x = np.arange(len(scenes))
    fig, axes = plt.subplots(1, len(VARIANT_PANELS), figsize=(4.2 * len(VARIANT_PANELS), 4.0))
    for ax, (column, label, scale) in zip(axes, VARIANT_PANELS):
        for k, value in enumerate(values):
            rows = summary[summary["value"] == value].set_index("scene").reindex(scenes)
            seeds = int(rows["seeds"].max()) if rows["seeds"].notna().any() else 0
            ax.bar(x + (k - (len(values) - 1) / 2) * width, scale * rows[column].astype(float), width,
                   color=f"C{k}", label=f"{value} ({seeds} seeds)")
        ax.set_xticks(x, scenes, rotation=30, ha="right")
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title or "median over seeds, per scene")
    fig.tight_layout()
    return fig


def plot_coverage_curves(curves: pd.DataFrame, *, title: str = ""):
    """The median coverage after each fixation of a reference and a variant, one panel per scene.

    Parameters
    ----------
    curves : pandas.DataFrame
        From :func:`vsrlib.evaluate.variants.coverage_curves`: ``scene``, ``value``,
        ``fixation``, ``coverage`` (0..1) and ``seeds``.
    title : str

    Returns
    -------
    fig : matplotlib Figure
        Coverage in % against the fixation number; a line per value, labelled with its seeds.

    Raises
    ------
    ValueError
        ``curves`` is empty or lacks a column.
    """
    check_table("curves", curves, ["scene", "value", "fixation", "coverage", "seeds"],
                "vsrlib.evaluate.variants.coverage_curves")
    scenes = list(dict.fromkeys(curves["scene"]))
    columns = min(len(scenes), 3)
    rows_n = -(-len(scenes) // columns)
    fig, axes = plt.subplots(rows_n, columns, figsize=(4.2 * columns, 3.2 * rows_n), squeeze=False, sharex=True)
    for ax, scene in zip(axes.flat, scenes):
        for k, value in enumerate(dict.fromkeys(curves["value"])):
            line = curves[(curves["scene"] == scene) & (curves["value"] == value)]
            if len(line):
                ax.plot(line["fixation"], 100.0 * line["coverage"].astype(float), "o-", color=f"C{k}",
                        label=f"{value} ({int(line['seeds'].max())} seeds)")
        ax.set_title(scene)
        ax.set_xlabel("fixation")
        ax.set_ylabel("coverage (within 1 %), %")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(scenes):]:
        ax.set_visible(False)
    fig.suptitle(title or "median coverage after each fixation")
    fig.tight_layout()
    return fig
