"""The map as the home origin sees it, against the map as merged: what ``visibility = "home"`` changes.

The composite map holds one range per direction about the home origin (Section 5 step 3.3),
but its points come from the left camera, 0.14 m to the left of home: beside a thin near
surface (a pole, a slat) the left camera sees wall that the home origin does not, and those
points put the wall's range on the pole's directions, gross errors that no cue's noise
explains. The sweep's ``visibility = "home"`` rows merge only the points whose line of sight
from home the left camera saw free
(:func:`vsrlib.observer.estimate.home_visibility.hidden_from_home`), with a fine focus lattice as
one more stereo hypothesis so that thin surfaces are matched and seen to hide. Here each such
row is paired, by scene and seed, with the row of the same task but ``visibility = "none"``,
and both are scored by ground truth (the rows' coverage and errors), never by the observer's
own flags.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of focus,
   camera vergence, and stereo", ICCV 1988, Section 5 (step 3.3) and Figure 3.
"""

from __future__ import annotations

import pandas as pd

from vsrlib.evaluate.sweep_summary import _plain_number
from vsrlib.evaluate.variant_pairs import PAIR_FIGURES, paired_rows, paired_summary

__all__ = ["VISIBILITY_FIGURES", "visibility_rows", "visibility_summary", "visibility_metrics"]

VISIBILITY_FIGURES = PAIR_FIGURES
"""The figures of each run compared (:data:`vsrlib.evaluate.variant_pairs.PAIR_FIGURES`)."""
VISIBILITIES = ("none", "home")


def visibility_rows(table: pd.DataFrame, *, fixations: int, mode: str = "full_grid", continuation: str = "planes",
                    after_failure: str = "leave", noise_sigma: float = 1.0,
                    quick: bool | None = False) -> pd.DataFrame:
    """Per scene and seed, the run with ``visibility = "home"`` beside the same run without.

    Parameters
    ----------
    table : pandas.DataFrame
        A sweep's table (tidied or not).
    fixations : int
        The runs' fixation budget.
    mode, continuation, after_failure : str
        The loop of the rows compared (the sweep's parameters).
    noise_sigma : float
        Grey levels.
    quick : bool or None
        The quick tasks' rows instead of the full ones (None: both).

    Returns
    -------
    pandas.DataFrame
        ``scene``, ``seed``, and for each of :data:`VISIBILITY_FIGURES` its ``<figure>_none``
        and ``<figure>_home``: one row per scene and seed that has both; empty (with these
        columns) when the table has no ``home`` row of this loop
        (:func:`vsrlib.evaluate.variant_pairs.paired_rows`).
    """
    return paired_rows(table, "visibility", VISIBILITIES, fixations=fixations, mode=mode, continuation=continuation,
                       after_failure=after_failure, noise_sigma=noise_sigma, quick=quick)


def visibility_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Per scene, :func:`visibility_rows` over its seeds.

    Returns
    -------
    pandas.DataFrame
        One row per scene and ``visibility`` (none, home): ``seeds``, the median and worst
        (lowest coverage, highest error) of coverage and of both errors, the median
        ``mapped_fraction`` and ``frames``; on the home rows, ``gross_no_worse`` and
        ``coverage_no_worse`` (seeds on which home's figure was at least as good as the same
        seed's without) and ``frames_change`` (median over seeds of the frames' difference)
        (:func:`vsrlib.evaluate.variant_pairs.paired_summary`).
    """
    return paired_summary(rows, "visibility", VISIBILITIES)


def visibility_metrics(summary: pd.DataFrame) -> dict:
    """The summary as ``metrics.json`` figures.

    Returns
    -------
    dict
        ``by_scene``: ``{scene: {visibility: {column: value}}}`` (NaN as None); and over the
        scenes, for each visibility, the highest median gross-error share
        (``<visibility>_max_scene_median_gross``) and the lowest median coverage
        (``<visibility>_min_scene_median_coverage``); None without rows.
    """
    out = {"by_scene": {}}
    for _, row in summary.iterrows():
        figures = {k: _plain_number(v) for k, v in row.items() if k not in ("scene", "visibility")}
        out["by_scene"].setdefault(row["scene"], {})[row["visibility"]] = figures
    for value in ("none", "home"):
        part = summary[summary["visibility"] == value]
        empty = not len(part)
        out[f"{value}_max_scene_median_gross"] = (None if empty else
                                                  _plain_number(part["field_gross_error_fraction"].max()))
        out[f"{value}_min_scene_median_coverage"] = None if empty else _plain_number(part["coverage"].min())
    return out
