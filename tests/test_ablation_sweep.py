"""The abstract's claim per scene from a sweep's ablation rows (vsrlib.evaluate.ablation_sweep).

The rows are made the way the sweep makes them: ``ablation_claim`` on constructed ablation
tables and paired errors, flattened (``sweep_stages.flatten``), stored as records and
written as a table (``sweep_store.table_frame``), then read back from CSV as the notebook
reads it. The counts and medians are checked against the constructed values.
"""

from __future__ import annotations

import math

import pandas as pd
import pytest

from vsrlib.evaluate import ablation as ea
from vsrlib.evaluate import ablation_sweep as eas
from vsrlib.observer.ablation import SINGLE_CUE_METHODS
from vsrlib.study.sweep_stages import flatten
from vsrlib.study.sweep_store import table_frame

COVERAGE = {"focus_only": 0.47, "focus_only_fine": 0.52, "vergence_only": 5e-5, "stereo_frontal": 0.02,
            "stereo_uniform": 0.057}


def _row(integrated_cov, full_cov, uniform_err, integrated_err, *, scan="paper", coverage=None):
    """One ablation row: the maps' coverage; on the cells shared with uniform stereo, its error and theirs.

    ``scan='paper'``: the paper-mode and full-grid maps (``integrated_cov``, ``full_cov``);
    ``scan='full'``: the full mode's map alone (``full_cov``), beside the single cues' ``coverage``.
    """
    maps = ({"integrated": integrated_cov, "integrated_full_grid": full_cov} if scan == "paper"
            else {"integrated_full": full_cov})
    methods = {**(coverage or COVERAGE), **maps}
    table = pd.DataFrame([{"method": m, "cue": m.split("_")[0], "coverage": c, "mean_abs_rel_error": 0.001,
                           "gross_error_fraction": 0.0, "frames": 10, "cells": 100, "points": 1000}
                          for m, c in methods.items()])
    row = {"ablation": {m: {"coverage": c} for m, c in methods.items()}}
    for ref in maps:
        paired = pd.DataFrame([{"method": m, "reference": ref, "common_cells": n, "mean_abs_rel_error": e,
                                "reference_mean_abs_rel_error": r, "gross_error_fraction": 0.0,
                                "reference_gross_error_fraction": 0.0}
                               for m, n, e, r in (("focus_only_fine", 30000, 0.008, 0.0005),
                                                  ("vergence_only", 6, 0.0001, 0.0002),
                                                  ("stereo_uniform", 5000, uniform_err, integrated_err))],
                              columns=list(ea.PAIRED_COLUMNS))
        row[ref] = ea.ablation_claim(table, paired, integrated=ref)
    return flatten(row)


def _sweep_table(tmp_path, rows, *, scans=None):
    """A table of ablation rows; ``scans`` (one per row) gives the task's scan, None a row made before it."""
    scans = scans or [None] * len(rows)
    records = [{"task_id": f"t{i}", "status": "ok", "row": row,
                "task": {"stage": "ablation", "scene": f"scenes/{scene}.toml", "fixations": 6, "seed": seed,
                         "noise_sigma": 1.0, "quick": False, **({"scan": scan} if scan else {})}}
               for i, ((scene, seed, row), scan) in enumerate(zip(rows, scans))]
    path = tmp_path / "table.csv"
    table_frame(records).to_csv(path, index=False)
    return pd.read_csv(path)


@pytest.fixture
def table(tmp_path):
    return _sweep_table(tmp_path, [
        ("lab", 0, _row(0.29, 0.80, 0.00027, 0.00045)),   # paper map below the focus grids; worse than uniform
        ("lab", 1, _row(0.30, 0.82, 0.00027, 0.00020)),
        ("lab", 2, _row(0.31, 0.40, 0.00027, 0.00020)),   # full grid below focus_only_fine (0.52)
        ("corridor", 0, _row(0.60, 0.90, 0.00030, 0.00010)),
    ])


def test_claim_table_counts_each_part_of_the_claim_per_scene_and_map(table):
    claims = eas.claim_table(table)
    assert list(claims.columns) == list(eas.CLAIM_COLUMNS)
    assert list(zip(claims["scene"], claims["integrated"])) == [
        ("lab", "integrated"), ("lab", "integrated_full_grid"),
        ("corridor", "integrated"), ("corridor", "integrated_full_grid")]
    lab = claims[claims.scene == "lab"].set_index("integrated")
    # paper mode never beats the fine focus grid's 0.52 on coverage; it is worse than uniform stereo on seed 0
    assert lab.loc["integrated", ["seeds", "coverage_holds", "shared_holds", "claim_holds"]].tolist() == [3, 0, 2, 0]
    assert lab.loc["integrated", "worse_on_shared_cells"] == "stereo_uniform 1/3"
    # full grid: coverage on seeds 0 and 1, shared on 1 and 2, both only on seed 1
    assert lab.loc["integrated_full_grid", ["coverage_holds", "shared_holds", "claim_holds"]].tolist() == [2, 2, 1]
    assert lab.loc["integrated_full_grid", "coverage_median"] == pytest.approx(0.80)
    assert lab.loc["integrated", "best_single_cue"] == "focus_only_fine"
    assert lab.loc["integrated", "best_single_cue_coverage_median"] == pytest.approx(0.52)
    corridor = claims[claims.scene == "corridor"].set_index("integrated")
    assert corridor.loc["integrated", "claim_holds"] == 1 and corridor.loc["integrated", "worse_on_shared_cells"] == ""


def test_shared_cell_table_keeps_the_cues_compared_and_their_error_ratio(table):
    shared = eas.shared_cell_table(table)
    assert list(shared.columns) == list(eas.SHARED_COLUMNS)
    lab = shared[(shared.scene == "lab") & (shared.integrated == "integrated")].set_index("cue")
    # vergence shares 6 cells: never compared
    assert list(lab.index) == ["focus_only_fine", "stereo_uniform"]
    assert lab.loc["stereo_uniform", ["seeds_compared", "no_worse"]].tolist() == [3, 2]
    assert lab.loc["stereo_uniform", "error_ratio_median"] == pytest.approx(0.0002 / 0.00027)
    assert lab.loc["stereo_uniform", "common_cells_median"] == 5000
    assert set(shared["cue"]) <= set(SINGLE_CUE_METHODS)


def test_gallery_metrics_and_an_empty_or_mixed_table(table):
    m = eas.gallery_claim_metrics(eas.claim_table(table))
    assert m["lab"]["integrated_full_grid"]["claim_holds"] == 1 and m["corridor"]["integrated"]["seeds"] == 1
    assert math.isclose(m["lab"]["integrated"]["best_single_cue_coverage_median"], 0.52)
    reconstruct_only = table.assign(stage="reconstruct")
    assert eas.claim_table(reconstruct_only).empty and eas.shared_cell_table(reconstruct_only).empty
    twice = pd.concat([table, table.assign(quick=True)]).reset_index(drop=True)
    with pytest.raises(ValueError, match="several ablation rows for scene 'lab', seed 0"):
        eas.claim_table(twice, quick=None)
    with pytest.raises(ValueError, match=r"lack the column\(s\) \['integrated.claim_holds'"):
        eas.claim_table(table.drop(columns=["integrated.claim_holds"]))
    with pytest.raises(TypeError, match="claims must be the DataFrame of claim_table"):
        eas.gallery_claim_metrics(table)


def test_the_text_says_per_scene_whether_the_claim_holds_and_why_not(table):
    text = eas.gallery_claim_text(eas.gallery_claim_metrics(eas.claim_table(table)))
    lab, corridor = text.splitlines()
    assert lab.startswith("- **lab**: paper mode holds on none (coverage above every single cue on 0, median 0.300 "
                          "against 0.520 for focus_only_fine; no worse on shared cells on 2; "
                          "worse than stereo_uniform 1/3)")
    assert "full-grid mode holds on 1 of 3 seeds" in lab
    assert corridor == "- **corridor**: paper mode holds on every seed (1); full-grid mode holds on every seed (1)."
    assert eas.gallery_claim_text({}) == "No ablation rows in the sweep's table."


def test_the_full_mode_is_compared_with_the_single_cues_of_its_own_scan(tmp_path):
    """Rows of both scans side by side: each map is counted on its scan's rows, against its scan's cues."""
    own_scan = {**COVERAGE, "focus_only_fine": 0.73, "stereo_uniform": 0.05}   # the cues over the full mode's views
    table = _sweep_table(tmp_path, [
        ("lab", 0, _row(0.29, 0.80, 0.00027, 0.00045)),                            # made before scans existed
        ("lab", 1, _row(0.30, 0.82, 0.00027, 0.00020)),
        ("lab", 0, _row(None, 0.86, 0.00037, 0.00034, scan="full", coverage=own_scan)),
        ("lab", 1, _row(None, 0.70, 0.00037, 0.00034, scan="full", coverage=own_scan)),   # below 0.73
    ], scans=[None, "paper", "full", "full"])
    claims = eas.claim_table(table)
    assert list(claims["integrated"]) == ["integrated", "integrated_full_grid", "integrated_full"]
    full = claims.set_index("integrated").loc["integrated_full"]
    assert full[["seeds", "coverage_holds", "shared_holds", "claim_holds"]].tolist() == [2, 1, 2, 1]
    assert full["best_single_cue"] == "focus_only_fine"
    assert full["best_single_cue_coverage_median"] == pytest.approx(0.73)   # not the paper scan's 0.52
    paper = claims.set_index("integrated").loc["integrated"]
    assert paper["seeds"] == 2 and paper["best_single_cue_coverage_median"] == pytest.approx(0.52)
    shared = eas.shared_cell_table(table)
    uniform = shared[(shared.integrated == "integrated_full") & (shared.cue == "stereo_uniform")].iloc[0]
    assert uniform["error_ratio_median"] == pytest.approx(0.00034 / 0.00037) and uniform["no_worse"] == 2
    assert "the full mode on its own scan holds on 1 of 2 seeds" in eas.gallery_claim_text(
        eas.gallery_claim_metrics(claims))
    assert len(eas.ablation_rows(table, scan="full")) == 2 and len(eas.ablation_rows(table)) == 2


def test_the_committed_full_scan_rows_ran_the_same_loop_as_the_continuation_rows():
    """The committed sweep: the ablation's integrated full mode is the full grid with continuation, row for row.

    Its coverage on every scene and seed equals that of the reconstruct stage's six-fixation
    continuation row of the same scene and seed (the same loop on the same world), so the
    ablation's claim is about the loop notebooks 08 and 09 report.
    """
    from vsrlib.evaluate.sweep_summary import read_sweep_table, select_rows
    from vsrlib.study.reproduce import REPO_ROOT

    path = REPO_ROOT / "results" / "sweep" / "gallery" / "table.csv"
    if not path.is_file():
        pytest.skip("no committed sweep table")
    table = read_sweep_table(path)
    full = select_rows(table, stage="ablation", scan="full", noise_sigma=1.0)
    if full.empty:
        pytest.skip("the committed sweep has no full-scan ablation rows")
    loop = select_rows(table, stage="reconstruct", mode="full_grid", continuation="planes", fixations=6,
                       noise_sigma=1.0).set_index(["scene_name", "seed"])["coverage"]
    ablation = full.set_index(["scene_name", "seed"])["ablation.integrated_full.coverage"]
    both = ablation.to_frame("ablation").join(loop.to_frame("loop"), how="inner")
    assert len(both) == len(full)
    assert (both["ablation"] == both["loop"]).all()
