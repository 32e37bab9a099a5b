"""The fixation budget: what a longer scan buys, from a sweep's table.

The paper stops after six fixations (Section 6.3). Issue-level bounds on coverage
(e.g. 90 % of the field within 1 % on every lab seed) can be asked of a six-fixation
run or of a longer one, provided the cost of the extra coverage is said. The sweep
runs the same loop with a larger budget (``fixations = 12``) beside its six-fixation
rows of the same scene, seed and variant; this module pairs them:

* :func:`budget_rows`: per scene and seed, the coverage after the reference budget
  (read from the long run's own curve, and checked against the short run's row: the
  loop's choices do not depend on the budget, so the two agree when the same code on the
  same machine made them), the
  coverage at the end of the long run, when the loop stopped and why, the frames the
  extra fixations grabbed (long run's frames minus the short run's) and the frames per
  added percent of the field, and the fixation at which each bound was first reached;
* :func:`budget_summary`: the same per scene, over seeds (medians, the worst seed, the
  seeds meeting each bound);
* :func:`budget_curves`: per scene and fixation, the median, lowest and highest
  coverage over seeds (the figure's bands).

Seconds are not here: a table holds no timings (they are machine dependent; the sweep's
``timings.csv`` has them).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4.1.2 (criterion 8, new
   area) and 6.3 (six fixations, Figures 9 and 10).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from vsrlib.evaluate.sweep_summary import PAPER_FIXATIONS, _median, _number, _numbers, select_rows, tidy_table
from vsrlib.evaluate.variants import coverage_list, fixations_to_reach

__all__ = ["AFTER_FAILURE_LOOPS", "BUDGET_COLUMNS", "bound_name", "budget_rows", "budget_summary", "budget_curves", "budget_object_coverage",
           "budget_scene_files", "budget_metrics"]

AFTER_FAILURE_LOOPS = ("leave", "retry", "retry_registration")
"""The loops after a failed fixation the sweep runs (its ``after_failure``; the same as
``vsrlib.study.sweep_config.AFTER_FAILURE``, which the tests check): the neighbourhood left,
only the tried directions left, or those only after a failed registration."""

BUDGET_COLUMNS = ("scene", "seed", "fixations_run", "stop_reason", "coverage_reference_run",
                  "coverage_at_reference", "same_first_fixations", "coverage", "added_coverage",
                  "frames_reference_run", "frames", "extra_frames", "frames_per_added_percent",
                  "field_mean_abs_rel_error", "field_gross_error_fraction", "mapped_fraction")
"""The columns of :func:`budget_rows` before the per-bound ``fixations_to_<bound>`` ones."""

_AGREE = 1e-9
"""Two coverages of the same fixation agree when they differ by less than this (they are
computed by the same code on the same map, so they agree exactly when the runs do)."""


def _check_budget(fixations, reference_fixations) -> None:
    for name, value in (("fixations", fixations), ("reference_fixations", reference_fixations)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a fixation count >= 1, got {value!r}")
    if fixations <= reference_fixations:
        raise ValueError(f"fixations ({fixations}) must exceed reference_fixations ({reference_fixations}): "
                         "the budget compared is the longer one")


def _check_bounds(bounds) -> tuple:
    bounds = tuple(bounds)
    for b in bounds:
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not 0 < b <= 1:
            raise ValueError(f"bounds must be coverages in (0, 1], got {b!r}")
    return bounds


def _percent(bound: float) -> str:
    return f"{100 * bound:g}pct"      # no dot: metrics.json keys are read as dotted paths


def bound_name(bound: float) -> str:
    """The column of the fixation at which ``bound`` was reached, e.g. ``fixations_to_90pct``."""
    return f"fixations_to_{_percent(bound)}"


def _rows_of_budget(table, fixations, mode, continuation, noise_sigma, quick, after_failure="leave",
                    visibility="none"):
    """The reconstruct rows of one budget (fixations asked) and loop variant."""
    rows = select_rows(tidy_table(table), stage="reconstruct", mode=mode, noise_sigma=noise_sigma, quick=quick,
                       continuation=continuation, after_failure=after_failure, visibility=visibility)
    return rows[rows["fixations"] == fixations]


def budget_scene_files(table: pd.DataFrame, *, fixations: int = 12, mode: str = "full_grid",
                       continuation: str = "planes", noise_sigma: float = 1.0, quick: bool | None = False,
                       after_failure: str = "leave", visibility: str = "none") -> dict:
    """``{scene name: scene file as the table names it}`` of the long runs, in the table's order."""
    picked = _rows_of_budget(table, fixations, mode, continuation, noise_sigma, quick, after_failure, visibility)
    return dict(zip(picked["scene_name"], picked["scene"]))


def budget_rows(table: pd.DataFrame, *, fixations: int = 12, reference_fixations: int = PAPER_FIXATIONS,
                mode: str = "full_grid", continuation: str = "planes", noise_sigma: float = 1.0,
                bounds=(0.85, 0.90), quick: bool | None = False, after_failure: str = "leave",
                visibility: str = "none") -> pd.DataFrame:
    """Per scene and seed, the long run beside the reference run of the same task otherwise.

    Parameters
    ----------
    table : pandas.DataFrame
        A sweep's table (tidied or not).
    fixations, reference_fixations : int
        The long budget and the reference one (the paper's six).
    mode, continuation : str
        The loop's mode and surface continuation of the rows compared.
    noise_sigma : float
        Grey levels.
    bounds : sequence of float
        Coverages (0..1) whose first fixation is reported (``fixations_to_<bound>``;
        missing where the run never reached it).
    quick : bool or None
        The quick tasks' rows instead of the full ones (None: both).
    after_failure : {'leave', 'retry', 'retry_registration'}
        The long runs' rule after a failed fixation (the sweep's ``after_failure``); the
        reference rows are always the loop the six-fixation rows ran ('leave'), so for
        the others they agree only where no retried failure changed the first fixations.
    visibility : {'none', 'home'}
        The long runs' map: every point kept, or only those home sees (the sweep's
        ``visibility``); the reference rows are always 'none'.

    Returns
    -------
    pandas.DataFrame
        :data:`BUDGET_COLUMNS` and one ``fixations_to_<bound>`` per bound. ``coverage``
        (share of the field within 1 % of the true range) and the errors are the long
        run's; ``coverage_at_reference`` its coverage after ``reference_fixations``,
        ``coverage_reference_run`` the reference row's (NaN where that seed has none);
        ``same_first_fixations`` whether the two agree (they do when both rows were made
        by the same code on the same machine: the loop's choices do not depend on its
        budget; a row made by other code, or on another machine, may differ);
        ``added_coverage`` the long run's coverage minus its own at ``reference_fixations``;
        ``extra_frames`` the long run's frames minus the reference run's, only where the
        two agree (NaN elsewhere), and ``frames_per_added_percent`` those frames over the
        added coverage in percent of the field (NaN where nothing was added). Empty (with
        these columns) when the table has no long row.
    """
    _check_budget(fixations, reference_fixations)
    bounds = _check_bounds(bounds)
    long_rows = _rows_of_budget(table, fixations, mode, continuation, noise_sigma, quick, after_failure, visibility)
    ref_rows = _rows_of_budget(table, reference_fixations, mode, continuation, noise_sigma, quick)
    records = []
    scene_order = {name: k for k, name in enumerate(dict.fromkeys(long_rows["scene_name"]))}
    ordered = long_rows.assign(_scene=long_rows["scene_name"].map(scene_order)).sort_values(["_scene", "seed"],
                                                                                            kind="stable")
    for _, row in ordered.iterrows():
        curve = coverage_list(row.get("coverage_by_fixation"))
        ref = ref_rows[(ref_rows["scene_name"] == row["scene_name"]) & (ref_rows["seed"] == row["seed"])]
        ref_cov = float(_numbers(ref, "coverage")[0]) if len(ref) else math.nan
        ref_frames = float(_numbers(ref, "frames")[0]) if len(ref) else math.nan
        at_ref = curve[reference_fixations - 1] if len(curve) >= reference_fixations else \
            (curve[-1] if curve else math.nan)
        cov, frames = float(row["coverage"]), float(row["frames"])
        same = bool(abs(at_ref - ref_cov) < _AGREE) if math.isfinite(ref_cov) else False
        # the extra frames are the reference row's only when that row is the long run's beginning
        added = cov - at_ref
        extra = frames - ref_frames if same else math.nan
        records.append({
            "scene": row["scene_name"], "seed": int(row["seed"]), "fixations_run": len(curve),
            "stop_reason": row.get("stop_reason"), "coverage_reference_run": ref_cov, "coverage_at_reference": at_ref,
            "same_first_fixations": same,
            "coverage": cov, "added_coverage": added, "frames_reference_run": ref_frames, "frames": frames,
            "extra_frames": extra,
            "frames_per_added_percent": extra / (100 * added) if added > 0 and math.isfinite(extra) else math.nan,
            **{c: _number(row.get(c))
               for c in ("field_mean_abs_rel_error", "field_gross_error_fraction", "mapped_fraction")},
            **{bound_name(b): fixations_to_reach(curve, b) for b in bounds}})
    columns = list(BUDGET_COLUMNS) + [bound_name(b) for b in bounds]
    frame = pd.DataFrame(records, columns=columns)
    return frame.astype({bound_name(b): "Int64" for b in bounds} | {"seed": int, "fixations_run": int})


def _seeds_reaching(values: np.ndarray, bound: float) -> int:
    return int(np.sum(values >= bound - 1e-12))


def budget_summary(rows: pd.DataFrame, *, bounds=(0.85, 0.90)) -> pd.DataFrame:
    """Per scene, :func:`budget_rows` over its seeds.

    Returns
    -------
    pandas.DataFrame
        One row per scene: ``seeds``; the median coverage after the reference budget
        (``coverage_at_reference``) and at the end (``coverage``), the lowest final
        coverage and its seed; per bound the seeds whose final coverage met it
        (``seeds_at_<bound>``, e.g. ``seeds_at_90pct``) and the median fixation at which
        those first did; ``same_first_fixations`` (seeds whose reference coverage agrees
        with the reference run's); the medians of ``extra_frames``,
        ``frames_per_added_percent``, ``field_mean_abs_rel_error``,
        ``field_gross_error_fraction``, ``mapped_fraction`` (the share of the field the
        errors are measured over) and ``fixations_run``; the worst seed's
        ``field_mean_abs_rel_error_worst`` and ``field_gross_error_fraction_worst``.
    """
    bounds = _check_bounds(bounds)
    records = []
    for scene in dict.fromkeys(rows["scene"]):
        group = rows[rows["scene"] == scene]
        cov = group["coverage"].to_numpy(float)
        worst = int(np.argmin(cov))
        record = {"scene": scene, "seeds": int(len(group)),
                  "coverage_at_reference": _median(group["coverage_at_reference"].to_numpy(float)),
                  "coverage": _median(cov), "coverage_worst": float(cov[worst]),
                  "coverage_worst_seed": int(group["seed"].iloc[worst])}
        for b in bounds:
            reached = pd.to_numeric(group[bound_name(b)], errors="coerce").to_numpy(float)
            record[f"seeds_at_{_percent(b)}"] = _seeds_reaching(cov, b)
            record[f"median_{bound_name(b)}"] = _median(reached)
        record["same_first_fixations"] = int((group["same_first_fixations"] == True).sum())   # noqa: E712
        for column in ("extra_frames", "frames_per_added_percent", "field_mean_abs_rel_error",
                       "field_gross_error_fraction", "mapped_fraction", "fixations_run"):
            record[column] = _median(group[column].to_numpy(float))
        for column in ("field_mean_abs_rel_error", "field_gross_error_fraction"):
            values = group[column].to_numpy(float)
            record[f"{column}_worst"] = float(np.nanmax(values)) if np.isfinite(values).any() else math.nan
        records.append(record)
    return pd.DataFrame(records)


def budget_curves(table: pd.DataFrame, *, fixations: int = 12, mode: str = "full_grid",
                  continuation: str = "planes", noise_sigma: float = 1.0, quick: bool | None = False,
                  after_failure=AFTER_FAILURE_LOOPS, visibility: str = "none") -> pd.DataFrame:
    """Per scene and fixation, the median, lowest and highest coverage over the long runs' seeds.

    Parameters
    ----------
    table : pandas.DataFrame
        The sweep's table; the other parameters select the long rows as :func:`budget_rows` does.
    after_failure : str or sequence of str
        The loops drawn (those with rows), each its own curves.
    visibility : {'none', 'home'}
        The long runs' map (the sweep's ``visibility``).

    Returns
    -------
    pandas.DataFrame
        Columns ``scene``, ``after_failure``, ``fixation`` (1-based), ``median``, ``low``, ``high`` (0..1)
        over every run, a run that stopped before that fixation counting with its final
        coverage (its map no longer changes), and ``seeds`` (runs that made that many
        fixations).
    """
    loops = [after_failure] if isinstance(after_failure, str) else list(after_failure)
    records = []
    for loop in loops:
        picked = _rows_of_budget(table, fixations, mode, continuation, noise_sigma, quick, loop, visibility)
        for scene in dict.fromkeys(picked["scene_name"]):
            curves = [coverage_list(v) for v in picked.loc[picked["scene_name"] == scene, "coverage_by_fixation"]]
            curves = [c for c in curves if c]
            for k in range(max((len(c) for c in curves), default=0)):
                # a run that stopped early (the reachable field mapped) keeps its last map
                at_k = np.asarray([c[min(k, len(c) - 1)] for c in curves], float)
                records.append({"scene": scene, "after_failure": loop, "fixation": k + 1,
                                "median": float(np.median(at_k)), "low": float(at_k.min()),
                                "high": float(at_k.max()), "seeds": int(sum(len(c) > k for c in curves))})
    return pd.DataFrame(records, columns=["scene", "after_failure", "fixation", "median", "low", "high", "seeds"])


def budget_metrics(summary: pd.DataFrame) -> dict:
    """The summary as ``metrics.json`` figures: ``{scene: {column: value}}`` (NaN as None)."""
    def plain(v):
        if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
            return int(v)
        v = float(v)
        return None if math.isnan(v) else v
    return {row["scene"]: {k: plain(v) for k, v in row.items() if k != "scene"} for _, row in summary.iterrows()}


def budget_object_coverage(table: pd.DataFrame, *, fixations: int = 12, mode: str = "full_grid",
                           continuation: str = "planes", noise_sigma: float = 1.0,
                           quick: bool | None = False, after_failure: str = "leave",
                           visibility: str = "none") -> dict:
    """Per scene, the median over the long runs' seeds of each object's coverage.

    Returns
    -------
    dict
        ``{scene: {object: median of coverage_by_object.<object> (0..1)}}``, for the
        objects with a figure (an object with no direction in the field has none).
    """
    picked = _rows_of_budget(table, fixations, mode, continuation, noise_sigma, quick, after_failure, visibility)
    prefix = "coverage_by_object."
    out = {}
    for scene in dict.fromkeys(picked["scene_name"]):
        rows = picked[picked["scene_name"] == scene]
        medians = {c[len(prefix):]: _median(_numbers(rows, c)) for c in rows.columns if c.startswith(prefix)}
        out[scene] = {name: value for name, value in medians.items() if math.isfinite(value)}
    return out
