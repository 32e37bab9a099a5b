"""One loop parameter at two values, paired by scene and seed: what the second value changes.

A sweep row of an extension (``visibility = "home"``, ``near = "stereo"``) is paired with the
row of the same task at the parameter's first value, on the same scene and seed, so that a
change is measured on the same scene draw; both are scored by ground truth (the rows'
coverage and errors), never by the observer's own flags. :func:`paired_rows` makes the pairs,
:func:`paired_summary` counts them per scene.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from vsrlib.evaluate.sweep_summary import _median, select_rows, tidy_table

__all__ = ["PAIR_FIGURES", "paired_rows", "paired_summary"]

PAIR_FIGURES = ("coverage", "field_mean_abs_rel_error", "field_gross_error_fraction", "mapped_fraction",
                "frames", "fixations_run")
"""The figures of each run compared (coverage: share of the field within 1 % of the true range;
the errors over the mapped share of the field, ``mapped_fraction``)."""


def paired_rows(table: pd.DataFrame, parameter: str, values: tuple, *, fixations: int,
                figures: tuple = PAIR_FIGURES, **selection) -> pd.DataFrame:
    """Per scene and seed, the reconstruct row at ``values[1]`` of ``parameter`` beside the same at ``values[0]``.

    Parameters
    ----------
    table : pandas.DataFrame
        A sweep's table (tidied or not).
    parameter : str
        A loop parameter of :func:`vsrlib.evaluate.sweep_summary.select_rows`.
    values : (first, second)
        Its two values compared.
    fixations : int
        The runs' fixation budget.
    figures : tuple of str
        The row columns compared.
    **selection
        The other parameters of :func:`~vsrlib.evaluate.sweep_summary.select_rows` (mode,
        continuation, after_failure, noise_sigma, quick, ...).

    Returns
    -------
    pandas.DataFrame
        ``scene``, ``seed``, and for each figure ``<figure>_<first>`` and ``<figure>_<second>``:
        one row per scene and seed that has both; empty (with these columns) when none has.
    """
    if isinstance(fixations, bool) or not isinstance(fixations, (int, np.integer)) or fixations < 1:
        raise ValueError(f"fixations must be a fixation count >= 1, got {fixations!r}")
    if len(values) != 2:
        raise ValueError(f"values must be the parameter's two values compared, got {values!r}")
    tidy = tidy_table(table)
    parts = {}
    for value in values:
        rows = select_rows(tidy, stage="reconstruct", **{**selection, parameter: value})
        rows = rows[rows["fixations"] == fixations]
        frame = pd.DataFrame({"scene": rows["scene_name"], "seed": rows["seed"].astype(int)})
        for figure in figures:
            frame[f"{figure}_{value}"] = pd.to_numeric(rows[figure], errors="coerce") if figure in rows else np.nan
        parts[value] = frame
    columns = ["scene", "seed"] + [f"{f}_{v}" for f in figures for v in values]
    paired = parts[values[1]].merge(parts[values[0]], on=["scene", "seed"], how="inner", sort=False)
    return paired.reindex(columns=columns).reset_index(drop=True)


def paired_summary(rows: pd.DataFrame, parameter: str, values: tuple) -> pd.DataFrame:
    """Per scene, :func:`paired_rows` (of :data:`PAIR_FIGURES`) over its seeds.

    Returns
    -------
    pandas.DataFrame
        One row per scene and value (column ``parameter``): ``seeds``, the median and worst
        (lowest coverage, highest error) of coverage and of both errors, the median
        ``mapped_fraction`` and ``frames``; on the second value's rows, ``gross_no_worse`` and
        ``coverage_no_worse`` (seeds on which its figure was at least as good as the same
        seed's at the first value) and ``frames_change`` (median over seeds of the frames'
        difference).
    """
    first, second = values
    records = []
    for scene in dict.fromkeys(rows["scene"]):
        group = rows[rows["scene"] == scene]
        for value in values:
            cov = group[f"coverage_{value}"].to_numpy(float)
            mae = group[f"field_mean_abs_rel_error_{value}"].to_numpy(float)
            gross = group[f"field_gross_error_fraction_{value}"].to_numpy(float)
            record = {"scene": scene, parameter: value, "seeds": int(len(group)),
                      "coverage": _median(cov), "coverage_worst": float(np.nanmin(cov)),
                      "field_mean_abs_rel_error": _median(mae), "field_mean_abs_rel_error_worst": float(np.nanmax(mae)),
                      "field_gross_error_fraction": _median(gross),
                      "field_gross_error_fraction_worst": float(np.nanmax(gross)),
                      "mapped_fraction": _median(group[f"mapped_fraction_{value}"].to_numpy(float)),
                      "frames": _median(group[f"frames_{value}"].to_numpy(float))}
            if value == second:
                record["gross_no_worse"] = int(np.sum(gross <= group[f"field_gross_error_fraction_{first}"]
                                                      .to_numpy(float)))
                record["coverage_no_worse"] = int(np.sum(cov >= group[f"coverage_{first}"].to_numpy(float)))
                record["frames_change"] = _median(group[f"frames_{second}"].to_numpy(float)
                                                  - group[f"frames_{first}"].to_numpy(float))
            records.append(record)
    columns = ["scene", parameter, "seeds", "coverage", "coverage_worst", "field_mean_abs_rel_error",
               "field_mean_abs_rel_error_worst", "field_gross_error_fraction", "field_gross_error_fraction_worst",
               "mapped_fraction", "frames", "gross_no_worse", "coverage_no_worse", "frames_change"]
    return pd.DataFrame(records, columns=columns).astype({"gross_no_worse": "Int64", "coverage_no_worse": "Int64"})
