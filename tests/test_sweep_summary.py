"""The sweep's summaries (vsrlib.evaluate.sweep_summary) and their figures (vsrlib.figures.robustness).

The tables are made here by hand, in the sweep's own format (records turned into the table
by :func:`vsrlib.study.sweep_store.table_frame`, and through ``table.csv`` and back), with
values chosen so that every answer is known: medians, the worst seed, k of N with a
coverage floor that fails, a missing figure and a failed task.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from vsrlib.evaluate import sweep_summary as ss  # noqa: E402
from vsrlib.figures import robustness as rf  # noqa: E402
from vsrlib.study.sweep_store import table_frame  # noqa: E402

PARAMS = dict(stage=None, scene=None, mode=None, fixations=None, seed=None, noise_sigma=1.0, quick=False)


def record(task_id, row, status="ok", **task):
    return {"task_id": task_id, "task": {**PARAMS, **task}, "status": status, "row": row if status == "ok" else {},
            "error": "" if status == "ok" else "Traceback ...", "seconds": 1.0, "worker": "w"}


def recon(seed, *, scene="scenes/lab.toml", mode="paper", noise=1.0, quick=False, **figures):
    """A reconstruct record; its row repeats ``fixations`` and ``mode`` as the stage's figures do."""
    row = {"coverage": 0.3, "field_mean_abs_rel_error": 0.001, "field_gross_error_fraction": 0.0,
           "mapped_fraction": 0.3, "successful_fixations": 6, "fixations": 6, "mode": mode,
           "stop_reason": "6 fixation(s) done", "first_fixation.success": True,
           "first_patch.patch_valid_fraction": 0.12, "first_fixation_object": "barrel", **figures}
    tid = f"r-{scene}-{mode}-{noise}-{seed}-{quick}"
    return record(tid, row, stage="reconstruct", scene=scene, mode=mode, fixations=6, seed=seed, noise_sigma=noise,
                  quick=quick)


def focus(seed, *, noise=1.0, error=2e-4, found=1.0, quick=False):
    return record(f"f-{noise}-{seed}-{quick}", {"median_abs_rel_depth_error_105mm_held_out": error,
                                                 "found_fraction_105mm_held_out": found},
                  stage="focus", seed=seed, noise_sigma=noise, quick=quick)


LAB_COVERAGE = [0.3, 0.1, 0.5, 0.2, 0.4]            # median 0.3, worst 0.1 at seed 1
LAB_ERROR = [1e-3, 2e-3, math.nan, 5e-4, 4e-3]      # finite median 1.5e-3, worst 4e-3 at seed 4; seed 2 no map
LAB_DONE = [6, 6, 5, 6, 6]                          # seed 2 lost a fixation


def lab_records():
    recs = [recon(s, coverage=c, field_mean_abs_rel_error=e, successful_fixations=d,
                  mapped_fraction=0.0 if math.isnan(e) else 0.3)
            for s, (c, e, d) in enumerate(zip(LAB_COVERAGE, LAB_ERROR, LAB_DONE))]
    recs += [recon(s, mode="full_grid", scene="elsewhere/corridor.toml", coverage=0.8 + 0.01 * s) for s in range(3)]
    recs += [recon(0, noise=2.0, coverage=0.9), recon(0, quick=True, coverage=0.95)]   # not noise 1 / quick
    return recs


@pytest.fixture
def table():
    return table_frame(lab_records())


def test_a_figure_named_like_a_parameter_gets_the_suffix_run(table, tmp_path):
    """The reconstruct stage's ``fixations`` and ``mode`` figures would repeat the parameters' names."""
    assert not table.columns.duplicated().any()
    assert {"fixations_run", "mode_run"} <= set(table.columns)
    path = tmp_path / "table.csv"
    table.to_csv(path, index=False)
    for frame in (ss.tidy_table(table), ss.read_sweep_table(path)):
        assert not frame.columns.duplicated().any()
        assert (frame.loc[frame["stage"] == "reconstruct", "fixations"] == 6).all()
        assert set(frame["scene_name"]) == {"lab", "corridor"}
        lab = frame[(frame["scene_name"] == "lab") & (frame["noise_sigma"] == 1.0) & ~frame["quick"]]
        assert lab.sort_values("seed")["all_fixations_succeeded"].tolist() == [True, True, False, True, True]
        assert frame["first_fixation.success"].map(type).eq(bool).all()


def test_missing_table_says_to_run_make_sweep(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no sweep table .*nothing.csv: run `make sweep`"):
        ss.read_sweep_table(tmp_path / "nothing.csv")
    assert ss.read_sweep_failures(tmp_path / "nothing.csv").empty
    with pytest.raises(ValueError, match=r"lacks the sweep's parameter column\(s\) \['stage'"):
        ss.tidy_table(pd.DataFrame({"coverage": [0.1]}))


def test_seed_summary_gives_median_worst_and_which_seed(table):
    summary = ss.seed_summary(table)
    assert list(zip(summary["scene"], summary["mode"])) == [("lab", "paper"), ("corridor", "full_grid")]
    lab = summary.iloc[0]
    assert lab["seeds"] == 5                                    # noise 2 and the quick task left out
    assert lab["coverage_median"] == pytest.approx(0.3)
    assert lab["coverage_worst"] == pytest.approx(0.1) and lab["coverage_worst_seed"] == 1
    assert lab["field_mean_abs_rel_error_median"] == pytest.approx(1.5e-3)
    assert lab["field_mean_abs_rel_error_worst"] == pytest.approx(4e-3) and lab["field_mean_abs_rel_error_worst_seed"] == 4
    assert lab["no_map_seeds"] == 1
    assert lab["all_fixations_succeeded"] == pytest.approx(0.8)
    corridor = summary.iloc[1]
    assert corridor["seeds"] == 3 and corridor["coverage_worst_seed"] == 0
    assert corridor["coverage_median"] == pytest.approx(0.81)
    # the other noise level and the quick rows are there when asked for
    assert ss.seed_summary(table, noise_sigma=2.0)["coverage_median"].tolist() == [0.9]
    assert ss.seed_summary(table, quick=True)["coverage_median"].tolist() == [0.95]
    with pytest.raises(ValueError, match=r"several rows for seed\(s\) \[0\] of scene 'lab', mode 'paper'"):
        ss.seed_summary(table, quick=None)              # the quick lab row is seed 0 again
    assert len(ss.seed_rows(table)) == 8


def test_noise_series_medians_and_spread_per_level():
    recs = [focus(s, noise=n, error=(1 + n) * 1e-4 * (1 + s), found=1.0 - 0.1 * (n == 8.0) * s)
            for n in (0.0, 1.0, 8.0) for s in range(3)]
    recs += [recon(s, noise=n, field_mean_abs_rel_error=(1 + n) * 1e-4, coverage=0.3 - 0.01 * n) for n in (0.0, 4.0)
             for s in range(2)]
    series = ss.noise_series(table_frame(recs)).set_index(["figure", "noise_sigma"])
    focus_error = series.loc["median_abs_rel_depth_error_105mm_held_out"]
    assert focus_error.index.tolist() == [0.0, 1.0, 8.0]
    assert focus_error.loc[8.0, "median"] == pytest.approx(9 * 2e-4)        # seeds 1e-4 * 9 * (1, 2, 3)
    assert focus_error.loc[8.0, "min"] == pytest.approx(9e-4) and focus_error.loc[8.0, "max"] == pytest.approx(27e-4)
    assert series.loc[("found_fraction_105mm_held_out", 8.0), "median"] == pytest.approx(0.9)
    assert series.loc[("coverage", 4.0), "median"] == pytest.approx(0.26)
    assert series.loc[("field_mean_abs_rel_error", 4.0), "seeds"] == 2
    values = ss.noise_values(table_frame(recs))
    assert len(values) == 2 * 9 + 2 * 4 and set(values["stage"]) == {"focus", "reconstruct"}


def test_stage_failures_counts_each_stage(table):
    recs = lab_records()[:5] + [
        recon(5, **{"first_fixation.success": False, "first_patch.patch_valid_fraction": math.nan,
                    "successful_fixations": 0, "fixations": 1, "coverage": 0.0,
                    "stop_reason": "the first fixation failed: no focus peak"}),
        recon(6, **{"first_patch.patch_valid_fraction": 0.0, "stop_reason": "no target left: none"}),
        focus(0, found=0.8), focus(1, found=1.0)]
    failures = pd.DataFrame([{**PARAMS, "stage": "reconstruct", "scene": "scenes/lab.toml", "mode": "paper",
                              "seed": 7, "error": "boom"}])
    failures["scene_name"] = "lab"
    frame = ss.stage_failures(table_frame(recs), failures)
    lab = frame[frame["stage"] == "reconstruct"].iloc[0]
    assert lab["runs"] == 7 and lab["failed_tasks"] == 1
    assert lab["first_fixation_failed"] == pytest.approx(1 / 7)
    assert lab["first_patch_empty"] == pytest.approx(2 / 7)               # no patch, and an empty one
    assert lab["all_fixations_succeeded"] == pytest.approx(5 / 7)        # seed 2 lost one, seed 5 failed
    assert lab["stop_reasons"] == "6 fixation(s) done: 5; no target left: 1; the first fixation failed: 1"
    rig = frame[frame["stage"] == "focus"].iloc[0]
    assert rig["runs"] == 2 and rig["focus_searches_missed"] == pytest.approx(0.1)
    assert ss.stop_category("no target left: the border is empty") == "no target left"


# --------------------------------------------------------------------------- k of N
def claim(column, comparison, threshold, *, coverage_column=None, coverage_min=None, quick=None, **sel):
    sweep = {"stage": "reconstruct", "column": column, "mode": "paper", **sel}
    if coverage_column:
        sweep["coverage_column"] = coverage_column
    return SimpleNamespace(metric=column, comparison=comparison, threshold=threshold, coverage_min=coverage_min,
                           quick=quick or {}, sweep=sweep)


def test_k_of_n_with_a_coverage_floor_that_fails_a_missing_figure_and_a_failed_task():
    errors = [1e-3, 1e-3, 1e-3, 5e-3, math.nan, 1e-3]
    mapped = [0.3, 0.3, 0.1, 0.3, 0.3, 0.3]        # seed 2 keeps too little: below the floor
    recs = [recon(s, field_mean_abs_rel_error=e, mapped_fraction=m) for s, (e, m) in enumerate(zip(errors, mapped))]
    failures = pd.DataFrame([{**PARAMS, "stage": "reconstruct", "scene": "scenes/lab.toml", "mode": "paper",
                              "seed": 9, "error": "boom", "scene_name": "lab"}])
    c = claim("field_mean_abs_rel_error", "<=", 1.5e-3, coverage_column="mapped_fraction", coverage_min=0.2)
    result = ss.claim_k_of_n(c, table_frame(recs), failures=failures)
    assert (result.k, result.n) == (3, 7) and result.describe() == "3 of 7"
    assert result.holding == (0, 1, 5) and result.below_floor == (2,) and result.missing == (4,)
    assert result.failed_tasks == (9,) and result.reference_holds is True
    assert result.median == pytest.approx(1e-3) and (result.worst, result.worst_seed) == (pytest.approx(5e-3), 3)
    assert result.holds_for_reference_only is True          # seed 0 holds, 3 of 7 is not most
    # without the floor the floor's seed holds; with a quick criterion, quick rows use it
    loose = claim("field_mean_abs_rel_error", "<=", 1.5e-3, coverage_column="mapped_fraction", coverage_min=0.05)
    assert ss.claim_k_of_n(loose, table_frame(recs)).k == 4
    quick_recs = [recon(s, quick=True, field_mean_abs_rel_error=1e-3, mapped_fraction=0.1) for s in range(2)]
    q = claim("field_mean_abs_rel_error", "<=", 1.5e-3, coverage_column="mapped_fraction", coverage_min=0.2,
              quick={"coverage_min": 0.09})
    assert ss.claim_k_of_n(q, table_frame(quick_recs)).n == 0                 # full rows only by default
    assert ss.claim_k_of_n(q, table_frame(quick_recs), quick=True).k == 2     # held to the quick floor


def test_k_of_n_on_text_and_bool_figures_through_the_csv(tmp_path):
    objects = ["barrel", "barrel", "rear_wall", "barrel"]
    side = [True, False, True, True]
    recs = [recon(s, first_fixation_object=o, **{"first_fixation.occlusion_side_correct": c})
            for s, (o, c) in enumerate(zip(objects, side))]
    path = tmp_path / "table.csv"
    table_frame(recs).to_csv(path, index=False)
    table = ss.read_sweep_table(path)
    on_barrel = ss.claim_k_of_n(claim("first_fixation_object", "==", "barrel"), table)
    assert (on_barrel.k, on_barrel.n, on_barrel.median) == (3, 4, None)
    side_ok = ss.claim_k_of_n(claim("first_fixation.occlusion_side_correct", "==", True), table)
    assert side_ok.holding == (0, 2, 3) and not side_ok.holds_for_reference_only
    # a scene and mode other than the selector's (the report's per-scene table)
    assert ss.claim_k_of_n(claim("first_fixation_object", "==", "barrel"), table, scene="corridor").n == 0
    assert ss.claim_k_of_n(claim("first_fixation_object", "==", "barrel"), table, mode="full_grid").n == 0


def test_k_of_n_refuses_what_it_cannot_count(table):
    with pytest.raises(ValueError, match="has no sweep selector"):
        ss.claim_k_of_n(SimpleNamespace(metric="m", comparison="<=", threshold=1, coverage_min=None, sweep={}), table)
    with pytest.raises(ValueError, match="has a coverage floor; its sweep selector needs coverage_column"):
        ss.claim_k_of_n(claim("coverage", ">=", 0.1, coverage_min=0.2), table)
    with pytest.raises(ValueError, match="has no column 'no_such_figure'"):
        ss.claim_k_of_n(claim("no_such_figure", "<=", 1.0), table)
    # the same seed run with 2 fixations: the table's fixations column holds the fixations a run tried
    short = recon(0, fixations=2, successful_fixations=2)
    twice = table_frame([recon(0), {**short, "task_id": "again", "task": {**short["task"], "fixations": 2}}])
    with pytest.raises(ValueError, match="several rows for one seed .* add fixations = N"):
        ss.claim_k_of_n(claim("coverage", ">=", 0.1), twice)
    assert ss.claim_k_of_n(claim("coverage", ">=", 0.1, fixations=6), twice).n == 1
    # the ablation's two scans: a claim counts the rows of its selector's scan (default paper mode's)
    rows = [{"task_id": f"a{scan}{seed}", "status": "ok", "row": {"integrated_full.claim_holds": holds},
             "task": {"stage": "ablation", "scene": "scenes/lab.toml", "fixations": 6, "seed": seed,
                      "noise_sigma": 1.0, "quick": False, **({"scan": scan} if scan else {})}}
            for scan, seed, holds in ((None, 0, None), ("full", 0, True), ("full", 1, False))]
    on_full = claim("integrated_full.claim_holds", "==", True, stage="ablation", mode=None, scan="full")
    assert ss.claim_k_of_n(on_full, table_frame(rows)).describe() == "1 of 2"
    on_paper = claim("integrated_full.claim_holds", "==", True, stage="ablation", mode=None)
    assert ss.claim_k_of_n(on_paper, table_frame(rows)).n == 1


def test_robustness_metrics_nest_the_summaries(table):
    m = ss.robustness_metrics(table)
    assert m["rows_read"] == len(lab_records()) and m["rows_by_stage"] == {"reconstruct": len(lab_records())}
    lab = m["by_scene"]["lab"]["paper"]
    assert lab["coverage_worst_seed"] == 1 and lab["first_fixation_failed"] == 0.0
    assert m["by_scene"]["corridor"]["full_grid"]["seeds"] == 3
    assert ss.table_overview(table)["rows"].sum() == len(lab_records())


# ------------------------------------------------------------------------- figures
@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def test_seed_distributions_draw_every_seed_and_mark_the_reference(table):
    rows = ss.seed_rows(table)
    fig = rf.plot_seed_distributions(rows, highlight_seed=1, limits={"coverage": 0.85})
    axes = fig.axes
    assert [ax.get_xlabel() for ax in axes] == [p[1] for p in rf.SEED_PANELS]
    assert [t.get_text() for t in axes[0].get_yticklabels()] == ["lab / paper", "corridor / full_grid"]
    # the coverage points are the table's values (seed 1's marked), the limit line at 0.85
    points = np.concatenate([c.get_offsets()[:, 0] for c in axes[0].collections if c.get_offsets().size])
    assert sorted(set(np.round(points, 6))) == sorted(set(LAB_COVERAGE) | {0.8, 0.81, 0.82})
    assert any(np.allclose(line.get_xdata(), 0.85) for line in axes[0].get_lines())
    assert axes[1].get_xscale() == "log"
    with pytest.raises(ValueError, match=r"rows lacks column\(s\) \['coverage'"):
        rf.plot_seed_distributions(rows.drop(columns="coverage"))


def test_noise_series_plots_the_median_through_the_levels():
    recs = [focus(s, noise=n, error=(1 + n) * 1e-4) for n in (0.0, 2.0, 8.0) for s in range(2)]
    fig = rf.plot_noise_series(ss.noise_values(table_frame(recs)))
    ax = fig.axes[0]
    median = next(line for line in ax.get_lines() if line.get_label() == "median")
    assert median.get_xdata().tolist() == [0.0, 2.0, 8.0]
    assert np.allclose(median.get_ydata(), [1e-4, 3e-4, 9e-4])
    assert ax.get_xlabel() == "sensor noise (grey levels)" and ax.get_yscale() == "log"


def test_stage_failures_bars_are_the_shares():
    recs = [recon(0), recon(1, **{"first_fixation.success": False, "successful_fixations": 0})]
    frame = ss.stage_failures(table_frame(recs))
    fig = rf.plot_stage_failures(frame)
    widths = sorted(p.get_width() for p in fig.axes[0].patches)
    assert widths == pytest.approx([0.0, 0.0, 0.5, 0.5])     # first fixation failed, a fixation failed
    assert fig.axes[0].get_yticklabels()[0].get_text() == "lab / paper (2)"


def test_a_run_that_stops_early_has_not_made_its_fixations():
    """Two successful fixations of the six asked for ("no target left") is not "every fixation succeeded"."""
    early = recon(0, successful_fixations=2, fixations=2, stop_reason="no target left: ...")
    quick = recon(1, quick=True, successful_fixations=2, fixations=2)
    frame = ss.tidy_table(table_frame([early, quick]))
    assert frame["fixations_requested"].tolist() == [6, 2]
    assert frame["all_fixations_succeeded"].tolist() == [False, True]
