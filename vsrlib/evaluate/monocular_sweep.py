"""The sweep's ``monocular`` rows: what views of the map's holes by focus bought, per scene and zoom.

Each row with ``monocular = N`` ran the loop, then N views
(:func:`vsrlib.observer.fill.fill_by_monocular_focus`) and was scored by ground truth twice:
the loop's map (``monocular.before.*``) and the filled map (the row's own figures), with the
cells the views added scored on their own (``monocular.added.*``: their share within 1 % of
the true range, and beyond 5 %). Here those figures are gathered per scene over the seeds.
Nothing is the observer's own flag.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of focus,
   camera vergence, and stereo", ICCV 1988, Sections 2.3 and 7.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from vsrlib.evaluate.sweep_summary import _median, _plain_number, select_rows, tidy_table

__all__ = ["MONOCULAR_COLUMNS", "monocular_rows", "monocular_summary", "monocular_metrics", "compare_zooms",
           "zoom_comparison_metrics"]

MONOCULAR_COLUMNS = {
    "coverage_before": "monocular.before.coverage", "coverage_after": "coverage",
    "gross_before": "monocular.before.field_gross_error_fraction", "gross_after": "field_gross_error_fraction",
    "mae_before": "monocular.before.field_mean_abs_rel_error", "mae_after": "field_mean_abs_rel_error",
    "frames_loop": "monocular.before.frames", "frames_views": "monocular.frames",
    "views_merged": "monocular.views_merged", "added_cells": "monocular.added.cells",
    "added_within_1pct": "monocular.added.within_1pct", "added_gross": "monocular.added.gross_fraction",
}
"""Per run: name here -> the sweep's column (coverage: share of the field within 1 % of the true
range; errors over the mapped share of the field)."""


def monocular_rows(table: pd.DataFrame, *, views: int, fixations: int = 12, mode: str = "full_grid",
                   continuation: str = "planes", after_failure: str = "retry_registration", noise_sigma: float = 1.0,
                   quick: bool | None = False, zoom_mm: float = 105.0) -> pd.DataFrame:
    """One row per scene and seed of the runs with ``monocular = views`` at ``monocular_zoom = zoom_mm``.

    Returns
    -------
    pandas.DataFrame
        ``scene``, ``seed`` and the figures of :data:`MONOCULAR_COLUMNS`, plus ``coverage_gain``;
        empty (with these columns) when the table has none.
    """
    if isinstance(views, bool) or not isinstance(views, (int, np.integer)) or views < 1:
        raise ValueError(f"views must be a number of views >= 1, got {views!r}")
    rows = select_rows(tidy_table(table), stage="reconstruct", mode=mode, noise_sigma=noise_sigma, quick=quick,
                       continuation=continuation, after_failure=after_failure, monocular=views,
                       monocular_zoom=float(zoom_mm))
    rows = rows[rows["fixations"] == fixations]
    out = pd.DataFrame({"scene": rows["scene_name"], "seed": rows["seed"].astype(int)})
    for name, column in MONOCULAR_COLUMNS.items():
        out[name] = pd.to_numeric(rows[column], errors="coerce") if column in rows else np.nan
    out["coverage_gain"] = out["coverage_after"] - out["coverage_before"]
    return out.reset_index(drop=True)


def monocular_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Per scene, :func:`monocular_rows` over its seeds: medians, and the worst seed where it matters.

    Returns
    -------
    pandas.DataFrame
        ``scene``, ``seeds``; the medians of coverage before and after, of the gain, of the
        errors before and after, of the frames (loop, views) and of the added cells, their
        share within 1 % and beyond 5 %; ``added_within_1pct_worst``, ``added_gross_worst``,
        ``gain_worst``; ``frames_per_coverage_point`` (median of the views' frames over the
        gain in percentage points, seeds with a gain only).
    """
    records = []
    for scene in dict.fromkeys(rows["scene"]):
        g = rows[rows["scene"] == scene]
        gain = g["coverage_gain"].to_numpy(float)
        per_point = g["frames_views"].to_numpy(float)[gain > 0] / (100.0 * gain[gain > 0])
        record = {"scene": scene, "seeds": int(len(g))}
        record.update({name: _median(g[name].to_numpy(float)) for name in
                       ("coverage_before", "coverage_after", "coverage_gain", "gross_before", "gross_after",
                        "mae_before", "mae_after", "frames_loop", "frames_views", "views_merged", "added_cells",
                        "added_within_1pct", "added_gross")})
        record.update({"gain_worst": float(np.nanmin(gain)) if len(g) else np.nan,
                       "added_within_1pct_worst": float(np.nanmin(g["added_within_1pct"])) if len(g) else np.nan,
                       "added_gross_worst": float(np.nanmax(g["added_gross"])) if len(g) else np.nan,
                       "frames_per_coverage_point": _median(per_point)})
        records.append(record)
    columns = ["scene", "seeds", "coverage_before", "coverage_after", "coverage_gain", "gain_worst", "gross_before",
               "gross_after", "mae_before", "mae_after", "frames_loop", "frames_views", "frames_per_coverage_point",
               "views_merged", "added_cells", "added_within_1pct", "added_within_1pct_worst", "added_gross",
               "added_gross_worst"]
    return pd.DataFrame(records, columns=columns)


def monocular_metrics(summary: pd.DataFrame) -> dict:
    """The summary as ``metrics.json`` figures.

    Returns
    -------
    dict
        ``by_scene`` (``{scene: {column: value}}``, NaN as None) and over the scenes:
        ``min_scene_median_added_within_1pct``, ``max_scene_median_added_gross``,
        ``min_scene_median_gain``, ``max_scene_median_gain``, ``min_scene_median_added_cells``,
        ``min_scene_median_coverage_after`` (None without rows).
    """
    out = {"by_scene": {row["scene"]: {k: _plain_number(v) for k, v in row.items() if k != "scene"}
                        for _, row in summary.iterrows()}}
    empty = not len(summary)
    for key, column, how in (("min_scene_median_added_within_1pct", "added_within_1pct", "min"),
                             ("max_scene_median_added_gross", "added_gross", "max"),
                             ("min_scene_median_gain", "coverage_gain", "min"),
                             ("max_scene_median_gain", "coverage_gain", "max"),
                             ("min_scene_median_added_cells", "added_cells", "min"),
                             ("min_scene_median_coverage_after", "coverage_after", "min")):
        out[key] = None if empty else _plain_number(getattr(summary[column], how)())
    return out


def compare_zooms(long_rows: pd.DataFrame, wide_rows: pd.DataFrame) -> pd.DataFrame:
    """Two fills of the same loops, seed by seed: views at one zoom against views at another.

    Parameters
    ----------
    long_rows, wide_rows : pandas.DataFrame
        :func:`monocular_rows` of each (e.g. 8 views at 105 mm, 16 at 35 mm); only the seeds
        both hold are compared, so each pair starts from the same loop's map.

    Returns
    -------
    pandas.DataFrame
        Per scene: ``seeds`` (paired), medians of ``coverage_before`` and of each fill's
        ``coverage_after_long`` / ``_wide``, ``frames_views_long`` / ``_wide``,
        ``frames_per_point_long`` / ``_wide`` (frames per percentage point gained),
        ``added_within_1pct_long`` / ``_wide``, ``added_gross_long`` / ``_wide``,
        ``wide_no_less`` (seeds on which the wide fill covers at least as much: a map
        without holes gains nothing either way) and ``wide_better`` (no less on every
        seed, and more on the median).
    """
    merged = long_rows.merge(wide_rows, on=["scene", "seed"], suffixes=("_long", "_wide"))
    records = []
    for scene in dict.fromkeys(merged["scene"]):
        g = merged[merged["scene"] == scene]
        record = {"scene": scene, "seeds": int(len(g)),
                  "coverage_before": _median(g["coverage_before_long"].to_numpy(float))}
        for side in ("long", "wide"):
            gain = g[f"coverage_gain_{side}"].to_numpy(float)
            frames = g[f"frames_views_{side}"].to_numpy(float)
            record.update({f"coverage_after_{side}": _median(g[f"coverage_after_{side}"].to_numpy(float)),
                           f"frames_views_{side}": _median(frames),
                           f"frames_per_point_{side}": _median(frames[gain > 0] / (100.0 * gain[gain > 0])),
                           f"added_within_1pct_{side}": _median(g[f"added_within_1pct_{side}"].to_numpy(float)),
                           f"added_gross_{side}": _median(g[f"added_gross_{side}"].to_numpy(float))})
        record["wide_no_less"] = int((g["coverage_after_wide"] >= g["coverage_after_long"]).sum())
        record["wide_better"] = bool(record["wide_no_less"] == len(g) and len(g)
                                     and record["coverage_after_wide"] > record["coverage_after_long"])
        records.append(record)
    columns = ["scene", "seeds", "coverage_before"] + [f"{name}_{side}" for name in (
        "coverage_after", "frames_views", "frames_per_point", "added_within_1pct", "added_gross")
        for side in ("long", "wide")] + ["wide_no_less", "wide_better"]
    return pd.DataFrame(records, columns=columns)


def zoom_comparison_metrics(comparison: pd.DataFrame) -> dict:
    """:func:`compare_zooms` as ``metrics.json`` figures: ``by_scene``, ``scenes``, ``pairs``,
    ``scenes_wide_better`` (scenes whose ``wide_better`` holds) and ``min_scene_coverage_after_wide``
    (None without rows)."""
    out = {"by_scene": {row["scene"]: {k: _plain_number(v) for k, v in row.items() if k != "scene"}
                        for _, row in comparison.iterrows()},
           "scenes": int(len(comparison)), "pairs": int(comparison["seeds"].sum()) if len(comparison) else 0}
    out["scenes_wide_better"] = int(comparison["wide_better"].astype(bool).sum())
    out["min_scene_coverage_after_wide"] = (_plain_number(comparison["coverage_after_wide"].min())
                                            if len(comparison) else None)
    return out
