"""Variants of the loop side by side: the paper's version against an extension, on one scan or a sweep.

The paper's future work (verged stereo, Section 6.2; the image-structure criteria 2 and 5
of Section 4.1.2) is each an option of :func:`vsrlib.observer.loop.reconstruct`. Whether
an option helps is measured here against ground truth, never by the observer's flags:

* :func:`run_summary`: one run's frames and seconds per fixation, its coverage after each
  fixation, and the final map's errors with the share of the field they were measured
  over;
* :func:`fixations_to_reach`: how many fixations a run needed to reach a coverage (e.g.
  the paper's six-fixation coverage);
* :func:`variant_summary`: the same figures over the seeds of a sweep's table, per scene
  and variant (``stereo`` = reset | verged, ``targets`` = geometry | image, ``estimation``
  = two_step | joint, ``fusion`` = confidence | inverse_variance, ``continuation`` = none |
  planes), with the seeds on which the variant's error was no worse than the
  reference's and the fixations it needed to reach the reference's final coverage;
* :func:`coverage_curves`: the median coverage after each fixation, per scene and value.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4.1.2, 5 and 6.2.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd

from vsrlib.evaluate.reconstruction import reconstruction_metrics
from vsrlib.evaluate.sweep_summary import VARIANT_DEFAULTS, _median, _numbers, select_rows, tidy_table

__all__ = ["RUN_FIGURES", "run_summary", "fixations_to_reach", "coverage_list", "variant_summary", "coverage_curves"]

RUN_FIGURES = ("fixations", "successful_fixations", "frames", "frames_per_fixation", "frames_stereo_per_fixation",
               "coverage", "mapped_fraction", "field_mean_abs_rel_error", "field_gross_error_fraction")
"""The figures of :func:`run_summary` that go into ``metrics.json`` (no timings)."""


def run_summary(world, run) -> dict:
    """One run's cost and gain against ground truth.

    Parameters
    ----------
    world : VirtualHead
        The world the run observed (its truth scores the map).
    run : Reconstruction

    Returns
    -------
    dict
        :data:`RUN_FIGURES` (frames: grabbed by the head over the run; coverage: share of
        the field of interest within 1 % of the true range; ``mapped_fraction``: share
        holding any estimate, what the ``field_*`` errors are measured over),
        ``coverage_by_fixation`` (list), ``stop_reason``, and ``seconds`` and
        ``seconds_per_fixation`` (wall time; machine dependent, not for ``metrics.json``).
    """
    metrics = reconstruction_metrics(world, run)
    log = run.log
    n = max(len(log), 1)
    return {
        "fixations": int(len(log)), "successful_fixations": int(log["success"].astype(bool).sum()),
        "frames": int(log["frames"].sum()), "frames_per_fixation": float(log["frames"].sum() / n),
        "frames_stereo_per_fixation": float(pd.to_numeric(log["frames_stereo"]).fillna(0).sum() / n),
        "coverage": float(metrics["coverage"]), "mapped_fraction": float(metrics.get("mapped_fraction", math.nan)),
        "field_mean_abs_rel_error": float(metrics.get("field_mean_abs_rel_error", math.nan)),
        "field_gross_error_fraction": float(metrics.get("field_gross_error_fraction", math.nan)),
        "coverage_by_fixation": [float(c) for c in metrics["coverage_by_fixation"]],
        "stop_reason": run.stop_reason,
        "seconds": float(log["seconds"].sum()), "seconds_per_fixation": float(log["seconds"].sum() / n),
    }


def fixations_to_reach(coverage_by_fixation, target: float) -> int | None:
    """The first fixation (1-based) after which coverage reached ``target``; None if it never did.

    Parameters
    ----------
    coverage_by_fixation : sequence of float
        Coverage (0..1) after each fixation.
    target : float
        0..1.
    """
    if not isinstance(target, (int, float)) or isinstance(target, bool) or not 0 <= target <= 1:
        raise ValueError(f"target must be a coverage in 0..1, got {target!r}")
    reached = np.flatnonzero(np.asarray(list(coverage_by_fixation), float) >= target - 1e-12)
    return int(reached[0]) + 1 if reached.size else None


def _variant_rows(table: pd.DataFrame, parameter: str, variant, mode: str, noise_sigma: float) -> pd.DataFrame:
    # the other variant parameters at their paper values, this one at ``variant``
    rows = select_rows(table, stage="reconstruct", mode=mode, noise_sigma=noise_sigma, **{parameter: None})
    return rows[rows[parameter] == variant]


def _on_budget(rows: pd.DataFrame, reference: pd.DataFrame) -> pd.DataFrame:
    """The rows of the fixation budgets the reference's rows ran: a variant is compared on the
    reference's budget (the sweep also gives some variants a longer one, notebook 08's budget)."""
    return rows[rows["fixations"].isin(set(reference["fixations"]))]


def _group_figures(rows: pd.DataFrame) -> dict:
    """The seeds' count and medians of one scene and value (NaN where no row holds the figure)."""
    fixations = _numbers(rows, "fixations_run" if "fixations_run" in rows else "fixations")
    return {"seeds": int(len(rows)),
            **{name: _median(_numbers(rows, name))
               for name in ("coverage", "field_mean_abs_rel_error", "field_gross_error_fraction")},
            "frames_per_fixation": _median(_numbers(rows, "frames") / fixations)}


def coverage_list(value) -> list:
    """A row's ``coverage_by_fixation`` as floats (the table holds it as JSON text; blank: [])."""
    if isinstance(value, str):
        return [float(c) for c in json.loads(value)]
    return [] if value is None or (isinstance(value, float) and math.isnan(value)) else [float(c) for c in value]


def _coverage_lists(rows: pd.DataFrame) -> pd.Series:
    """Each row's coverage after each fixation, by seed."""
    column = rows["coverage_by_fixation"] if "coverage_by_fixation" in rows else pd.Series([[]] * len(rows))
    return pd.Series([coverage_list(v) for v in column], index=rows["seed"].to_numpy())


def _reaching(ref: pd.DataFrame, var: pd.DataFrame) -> dict:
    """On the seeds both hold: how many of the variant's runs reached the reference's final coverage, and
    the median fixation at which they did."""
    target = ref.set_index("seed")["coverage"].astype(float)
    curves = _coverage_lists(var)
    needed = [fixations_to_reach(curves[seed], min(max(target[seed], 0.0), 1.0))
              for seed in curves.index if seed in target.index and math.isfinite(target[seed])]
    reached = [n for n in needed if n is not None]
    return {"reached_reference": len(reached), "fixations_to_reference": _median(np.asarray(reached, float))}


def variant_summary(table: pd.DataFrame, *, parameter: str = "stereo", reference="reset", variant="verged",
                    mode: str = "paper", noise_sigma: float = 1.0) -> pd.DataFrame:
    """Per scene, the median figures over seeds of a reference and a variant, from a sweep's table.

    Parameters
    ----------
    table : pandas.DataFrame
        A sweep's table (tidied or not).
    parameter : {'stereo', 'targets', 'estimation', 'fusion', 'continuation'}
        The task parameter that names the variant; the others are at their paper
        values (:data:`vsrlib.evaluate.sweep_summary.VARIANT_DEFAULTS`).
    reference, variant :
        Its two values compared.
    mode : str
        The loop's mode of the rows compared.
    noise_sigma : float
        Grey levels.

    Returns
    -------
    pandas.DataFrame
        One row per scene and value: ``scene``, ``value``, ``seeds``, the medians of
        ``coverage``, ``field_mean_abs_rel_error``, ``field_gross_error_fraction`` and
        ``frames_per_fixation``; on the variant's rows, ``error_no_worse`` (seeds where its
        mean error was at most the reference's on the same seed), ``paired_seeds``,
        ``reached_reference`` (seeds on which it reached the reference's final coverage
        within its fixations) and ``fixations_to_reference`` (the median fixation at which
        those did).
        Empty when the table has no row of the variant.

    Raises
    ------
    ValueError
        ``parameter`` is not a column of the table.
    """
    if parameter not in VARIANT_DEFAULTS:
        raise ValueError(f"parameter must be a variant of the loop, one of {list(VARIANT_DEFAULTS)}, "
                         f"got {parameter!r}")
    tidy = tidy_table(table)
    records = []
    ref_all = _variant_rows(tidy, parameter, reference, mode, noise_sigma)
    var_all = _on_budget(_variant_rows(tidy, parameter, variant, mode, noise_sigma), ref_all)
    for scene in dict.fromkeys(var_all["scene_name"]):
        ref, var = ref_all[ref_all["scene_name"] == scene], var_all[var_all["scene_name"] == scene]
        paired = ref.set_index("seed")["field_mean_abs_rel_error"].astype(float).to_frame("ref").join(
            var.set_index("seed")["field_mean_abs_rel_error"].astype(float).to_frame("var"), how="inner")
        records.append({"scene": scene, "value": reference, **_group_figures(ref)})
        records.append({"scene": scene, "value": variant, **_group_figures(var),
                        "error_no_worse": int(((paired["var"] <= paired["ref"]) |
                                               (paired["ref"].isna() & paired["var"].isna())).sum()),
                        "paired_seeds": int(len(paired)), **_reaching(ref, var)})
    columns = ["scene", "value", "seeds", "coverage", "field_mean_abs_rel_error", "field_gross_error_fraction",
               "frames_per_fixation", "error_no_worse", "paired_seeds", "reached_reference", "fixations_to_reference"]
    return pd.DataFrame(records, columns=columns).astype({"error_no_worse": "Int64", "paired_seeds": "Int64",
                                                          "reached_reference": "Int64"})


def coverage_curves(table: pd.DataFrame, *, parameter: str = "stereo", reference="reset", variant="verged",
                    mode: str = "paper", noise_sigma: float = 1.0) -> pd.DataFrame:
    """Per scene and value, the median over seeds of the coverage after each fixation.

    Parameters are those of :func:`variant_summary`.

    Returns
    -------
    pandas.DataFrame
        Columns ``scene``, ``value``, ``fixation`` (1-based), ``coverage`` (median, 0..1)
        and ``seeds`` (runs that made that many fixations).
    """
    if parameter not in VARIANT_DEFAULTS:
        raise ValueError(f"parameter must be a variant of the loop, one of {list(VARIANT_DEFAULTS)}, "
                         f"got {parameter!r}")
    tidy = tidy_table(table)
    records = []
    ref_all = _variant_rows(tidy, parameter, reference, mode, noise_sigma)
    for value in (reference, variant):
        rows = _on_budget(_variant_rows(tidy, parameter, value, mode, noise_sigma), ref_all)
        for scene in dict.fromkeys(rows["scene_name"]):
            curves = _coverage_lists(rows[rows["scene_name"] == scene])
            for k in range(max((len(c) for c in curves), default=0)):
                at_k = np.asarray([c[k] for c in curves if len(c) > k], float)
                records.append({"scene": scene, "value": value, "fixation": k + 1, "coverage": _median(at_k),
                                "seeds": int(at_k.size)})
    return pd.DataFrame(records, columns=["scene", "value", "fixation", "coverage", "seeds"])
