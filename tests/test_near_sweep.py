"""The near-fixation comparison (vsrlib.evaluate.near_sweep) and the sweep's ``near`` parameter, on
tables whose answers are known: each near = stereo row paired with the same task's row at near = none,
by visibility, scene and seed."""

from __future__ import annotations

import json

import matplotlib
import pandas as pd
import pytest

from vsrlib.evaluate import near_sweep as ev
from vsrlib.figures.variant_pairs import plot_paired
from vsrlib.study import sweep_config as sc

matplotlib.use("Agg")


def _row(seed, visibility, near, coverage, gross, frames, succeeded, *, scene="near_objects", fixations=12):
    row = {"stage": "reconstruct", "scene": f"scenes/{scene}.toml", "mode": "full_grid", "fixations": fixations,
           "seed": seed, "noise_sigma": 1.0, "quick": False, "continuation": "planes",
           "after_failure": "retry_registration", "visibility": visibility, "coverage": coverage, "frames": frames,
           "field_mean_abs_rel_error": 10 * gross, "field_gross_error_fraction": gross,
           "mapped_fraction": coverage + 0.01, "fixations_run": fixations, "successful_fixations": succeeded}
    return row if near is None else {**row, "near": near}      # None: a row made before the parameter


def _table():
    """near_objects: stereo gains 0.10 and 0.04 of coverage (visibility none), 0.07 (home, one seed);
    a stereo row without its partner (seed 2); lab rows without near rows."""
    return pd.DataFrame([
        _row(0, "none", None, 0.37, 0.002, 1100, 9), _row(0, "none", "stereo", 0.47, 0.008, 1200, 12),
        _row(1, "none", None, 0.35, 0.003, 1300, 10), _row(1, "none", "stereo", 0.39, 0.004, 1000, 12),
        _row(0, "home", None, 0.34, 0.0001, 1200, 9), _row(0, "home", "stereo", 0.41, 0.0003, 1270, 12),
        _row(2, "none", "stereo", 0.5, 0.0, 1000, 12), _row(0, "none", None, 0.9, 0.0, 900, 11, scene="lab"),
    ])


def test_near_rows_pair_each_stereo_run_with_the_same_task_without():
    rows = ev.near_rows(_table(), fixations=12)
    assert list(zip(rows["visibility"], rows["seed"])) == [("none", 0), ("none", 1), ("home", 0)]
    first = rows.iloc[0]
    assert first.coverage_none == 0.37 and first.coverage_stereo == 0.47 and first.successful_fixations_stereo == 12
    assert ev.near_rows(_table(), fixations=6).empty


def test_near_summary_and_metrics():
    summary = ev.near_summary(ev.near_rows(_table(), fixations=12))
    stereo = summary[(summary["visibility"] == "none") & (summary["near"] == "stereo")].iloc[0]
    assert stereo.seeds == 2 and stereo.coverage == pytest.approx(0.43) and stereo.coverage_no_worse == 2
    assert stereo.gross_no_worse == 0 and stereo.frames_change == pytest.approx(-100.0)
    assert stereo.successful_fixations == 12
    metrics = ev.near_metrics(summary)
    assert metrics["none_coverage_gain_min"] == pytest.approx(0.07)
    assert metrics["home_coverage_gain_min"] == pytest.approx(0.07)
    assert metrics["none_max_scene_median_gross"] == pytest.approx(0.006)
    assert metrics["home_scenes"] == 1
    assert metrics["by_scene"]["home"]["near_objects"]["none"]["gross_no_worse"] is None
    json.dumps(metrics)                                                   # plain numbers only
    empty = ev.near_metrics(ev.near_summary(ev.near_rows(_table(), fixations=6)))
    assert empty["none_scenes"] == 0 and empty["none_coverage_gain_min"] is None


def test_the_figure_draws_the_pairs():
    rows = ev.near_rows(_table(), fixations=12)
    fig = plot_paired(rows, parameter="near", values=ev.NEAR_VALUES, title="t")
    assert len(fig.axes) == 2 and fig.axes[0].get_legend_handles_labels()[1][:2] == ["near = none", "near = stereo"]


def test_the_sweeps_near_parameter(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nname = "s"\n[[grid]]\nstage = "reconstruct"\nnear = "focus"\n')
    with pytest.raises(sc.SweepConfigError, match=r"near must be one of \['none', 'stereo'\]"):
        sc.load_sweep_config(path)
    task = dict(sc.expand_block({"stage": "reconstruct"}, "t")[0])
    assert task["near"] == "none"
    old = {k: v for k, v in task.items() if k != "near"}
    assert sc.task_id(task, {}) == sc.task_id(old, {}) != sc.task_id({**task, "near": "stereo"}, {})


def _verged_table():
    """near_objects, all near = stereo: verged_near gains 0.15 and 0.05 (visibility none) and 0.20 (home) of
    coverage; a verged_near row at near = none (no partner of this comparison); a reset row without its partner."""
    rows = [(0, "none", "reset", 0.47, 0.005), (0, "none", "verged_near", 0.62, 0.001),
            (1, "none", "reset", 0.45, 0.004), (1, "none", "verged_near", 0.50, 0.002),
            (0, "home", "reset", 0.41, 0.0003), (0, "home", "verged_near", 0.61, 0.0008),
            (2, "none", "reset", 0.44, 0.004)]
    table = [{**_row(seed, visibility, "stereo", coverage, gross, 1000, 12), "stereo": stereo}
             for seed, visibility, stereo, coverage, gross in rows]
    table.append({**_row(3, "none", "none", 0.3, 0.0, 900, 9), "stereo": "verged_near"})
    table.append({**_row(3, "none", "stereo", 0.9, 0.0, 900, 12), "stereo": "reset"})
    return pd.DataFrame(table)


def test_the_verged_comparison_pairs_the_pairs_at_near_stereo():
    rows = ev.near_rows(_verged_table(), fixations=12, compare="verged")
    assert list(zip(rows["visibility"], rows["seed"])) == [("none", 0), ("none", 1), ("home", 0)]
    assert rows.iloc[0].coverage_reset == 0.47 and rows.iloc[0].coverage_verged_near == 0.62
    summary = ev.near_summary(rows, compare="verged")
    assert set(summary["stereo"]) == {"reset", "verged_near"}
    metrics = ev.near_metrics(summary, compare="verged")
    assert metrics["none_coverage_gain_min"] == pytest.approx(0.10)        # medians 0.56 against 0.46
    assert metrics["home_coverage_gain_min"] == pytest.approx(0.20)
    assert metrics["home_max_scene_median_gross"] == pytest.approx(0.0008)
    assert metrics["by_scene"]["none"]["near_objects"]["verged_near"]["seeds"] == 2
    with pytest.raises(ValueError, match=r"compare must be one of \['near', 'verged'\]"):
        ev.near_rows(_verged_table(), fixations=12, compare="crossed")
