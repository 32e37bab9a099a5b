"""What the near-range extensions change, each against the loop without it, paired by scene and seed.

Two extensions are for surfaces nearer than the lenses focus, and both are compared the same
way (:data:`NEAR_COMPARISONS`):

* ``near``: the focus motor reaches about 1 m, so the paper's fixation has no focus peak on a
  nearer target and fails; ``near = "stereo"`` ranges the left image centre by stereo at
  17.5 mm and fixates it by vergence (:mod:`vsrlib.observer.fixate.near`), against
  ``near = "none"``;
* ``verged``: after such a fixation the paper's reset pair shares few columns at the fixation
  depth (37 of 512 at 0.8 m); ``stereo = "verged_near"`` matches the verged pair there
  (:func:`vsrlib.observer.estimate.stereo.estimate_local_surface`'s ``verge_below_overlap``),
  against ``stereo = "reset"``, both with ``near = "stereo"``.

Each sweep row of the second value is paired with the row of the same task at the first, for
the map as merged (``visibility = "none"``) and as the home origin sees it (``"home"``), and
both are scored by ground truth (the rows' coverage and errors).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of focus,
   camera vergence, and stereo", ICCV 1988, Sections 2.2.1, 5 (step 2) and 6.2.
"""

from __future__ import annotations

import pandas as pd

from vsrlib.evaluate.sweep_summary import _plain_number
from vsrlib.evaluate.variant_pairs import PAIR_FIGURES, paired_rows, paired_summary
from vsrlib.evaluate.visibility import VISIBILITIES

__all__ = ["NEAR_VALUES", "NEAR_FIGURES", "NEAR_COMPARISONS", "near_rows", "near_summary", "near_metrics"]

NEAR_VALUES = ("none", "stereo")
NEAR_FIGURES = PAIR_FIGURES + ("successful_fixations",)
"""The figures compared (:data:`vsrlib.evaluate.variant_pairs.PAIR_FIGURES`, and the fixations
that succeeded)."""

NEAR_COMPARISONS = {"near": ("near", NEAR_VALUES, {}),
                    "verged": ("stereo", ("reset", "verged_near"), {"near": "stereo"})}
"""Per comparison: the sweep parameter, its two values (without, with) and the parameters both
rows hold fixed."""


def _comparison(compare: str) -> tuple:
    if compare not in NEAR_COMPARISONS:
        raise ValueError(f"compare must be one of {list(NEAR_COMPARISONS)}, got {compare!r}")
    return NEAR_COMPARISONS[compare]


def near_rows(table: pd.DataFrame, *, fixations: int, compare: str = "near", mode: str = "full_grid",
              continuation: str = "planes", after_failure: str = "retry_registration", monocular: int = 0,
              monocular_zoom: float = 105.0, noise_sigma: float = 1.0, quick: bool | None = False) -> pd.DataFrame:
    """Per visibility, scene and seed, the run with an extension beside the same run without.

    Parameters
    ----------
    table : pandas.DataFrame
        A sweep's table (tidied or not).
    fixations : int
        The runs' fixation budget.
    compare : {"near", "verged"}
        The extension (:data:`NEAR_COMPARISONS`).
    mode, continuation, after_failure : str
        The loop of the rows compared (the sweep's parameters).
    monocular, monocular_zoom : int, float
        Its views of the map's holes by monocular focus after the loop, and their focal
        length (mm); default none.
    noise_sigma : float
        Grey levels.
    quick : bool or None
        The quick tasks' rows instead of the full ones (None: both).

    Returns
    -------
    pandas.DataFrame
        ``visibility``, ``scene``, ``seed`` and for each of :data:`NEAR_FIGURES` its
        ``<figure>_<value>`` for both values (``<figure>_none`` and ``<figure>_stereo`` for
        ``near``); empty when no row has the extension.
    """
    parameter, values, fixed = _comparison(compare)
    parts = [paired_rows(table, parameter, values, fixations=fixations, figures=NEAR_FIGURES, mode=mode,
                         continuation=continuation, after_failure=after_failure, noise_sigma=noise_sigma,
                         quick=quick, visibility=visibility, monocular=monocular,
                         monocular_zoom=monocular_zoom, **fixed).assign(visibility=visibility)
             for visibility in VISIBILITIES]
    rows = pd.concat(parts, ignore_index=True)
    return rows[["visibility"] + [c for c in rows.columns if c != "visibility"]]


def near_summary(rows: pd.DataFrame, *, compare: str = "near") -> pd.DataFrame:
    """Per visibility and scene, :func:`near_rows` over its seeds.

    Returns
    -------
    pandas.DataFrame
        :func:`vsrlib.evaluate.variant_pairs.paired_summary` per visibility (column
        ``visibility`` first, then the comparison's parameter), with the median
        ``successful_fixations`` of each value.
    """
    parameter, values, _ = _comparison(compare)
    parts = []
    for visibility in dict.fromkeys(rows["visibility"]):
        group = rows[rows["visibility"] == visibility]
        summary = paired_summary(group, parameter, values)
        summary.insert(0, "visibility", visibility)
        summary["successful_fixations"] = [
            group.loc[group["scene"] == scene, f"successful_fixations_{value}"].median()
            for scene, value in zip(summary["scene"], summary[parameter])]
        parts.append(summary)
    if not parts:
        return pd.DataFrame(columns=["visibility", "scene", parameter, "seeds", "coverage"])
    return pd.concat(parts, ignore_index=True)


def near_metrics(summary: pd.DataFrame, *, compare: str = "near") -> dict:
    """The summary as ``metrics.json`` figures.

    Returns
    -------
    dict
        ``by_scene``: ``{visibility: {scene: {value: {column: value}}}}`` (NaN as None); per
        visibility, over its scenes, ``<visibility>_coverage_gain_min`` (the least gain of the
        median coverage, with the extension minus without), ``<visibility>_max_scene_median_gross``
        (the highest median gross-error share with it) and ``<visibility>_scenes`` (None and 0
        without rows).
    """
    parameter, (without, with_), _ = _comparison(compare)
    out = {"by_scene": {}}
    for _, row in summary.iterrows():
        figures = {k: _plain_number(v) for k, v in row.items() if k not in ("visibility", "scene", parameter)}
        out["by_scene"].setdefault(row["visibility"], {}).setdefault(row["scene"], {})[row[parameter]] = figures
    for visibility in VISIBILITIES:
        part = summary[summary["visibility"] == visibility]
        extended = part[part[parameter] == with_].set_index("scene")
        plain = part[part[parameter] == without].set_index("scene")
        empty = not len(extended)
        gain = None if empty else _plain_number((extended["coverage"] - plain["coverage"]).min())
        out[f"{visibility}_coverage_gain_min"] = gain
        out[f"{visibility}_max_scene_median_gross"] = (None if empty else
                                                       _plain_number(extended["field_gross_error_fraction"].max()))
        out[f"{visibility}_scenes"] = 0 if empty else int(len(extended))
    return out
