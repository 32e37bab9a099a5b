"""The fixation budget (vsrlib.evaluate.budget, vsrlib.figures.budget) on tables whose answers are known,
and the field's composition (vsrlib.evaluate.field_composition) against the scene's geometry."""

from __future__ import annotations

import json
import math

import matplotlib
import numpy as np
import pandas as pd
import pytest

from vsrlib.evaluate import budget as eb
from vsrlib.evaluate.field_composition import coverage_loss, field_composition, textured_bound
from vsrlib.evaluate.variants import coverage_curves, variant_summary
from vsrlib.figures.budget import plot_budget_curves, plot_coverage_loss
from vsrlib.world.scene import load_scene, scene_from_dict

matplotlib.use("Agg")


def _row(scene, seed, fixations, curve, frames, continuation="planes", **figures):
    return {"stage": "reconstruct", "scene": f"scenes/{scene}.toml", "mode": "full_grid", "fixations": fixations,
            "seed": seed, "noise_sigma": 1.0, "quick": False, "continuation": continuation,
            "coverage": curve[-1], "coverage_by_fixation": json.dumps(curve), "frames": frames,
            "field_mean_abs_rel_error": figures.get("error", 4e-4), "field_gross_error_fraction": 1e-4,
            "mapped_fraction": curve[-1] + 0.001, "successful_fixations": len(curve), "fixations_run": len(curve),
            "stop_reason": figures.get("stop", f"{len(curve)} fixation(s) done"),
            "coverage_by_object.wall": figures.get("wall", curve[-1]), "coverage_by_object.box": 0.5}


def _table():
    """Scene a: seed 0 agrees with its reference row and gains 10 % for 300 frames; seed 1's reference row
    was made by other code (its coverage after 2 differs) and the long run stops early at 0.92. Scene b:
    one seed that never reaches 85 %. Noise: the continuation-free rows, which the budget never reads."""
    return pd.DataFrame([
        _row("a", 0, 2, [0.5, 0.8], 200), _row("a", 0, 4, [0.5, 0.8, 0.88, 0.9], 500),
        _row("a", 1, 2, [0.5, 0.81], 210),
        _row("a", 1, 4, [0.5, 0.79, 0.92], 400, stop="the reachable field is mapped"),
        _row("b", 0, 2, [0.3, 0.5], 200), _row("b", 0, 4, [0.3, 0.5, 0.6, 0.6], 480, error=9e-4),
        _row("a", 0, 2, [0.4, 0.7], 200, continuation="none"),
    ])


def test_budget_rows_pair_the_long_run_with_its_reference():
    rows = eb.budget_rows(_table(), fixations=4, reference_fixations=2)
    assert list(zip(rows["scene"], rows["seed"])) == [("a", 0), ("a", 1), ("b", 0)]
    a0, a1, b0 = (rows.iloc[i] for i in range(3))
    assert a0.same_first_fixations and a0.coverage_at_reference == 0.8 and a0.coverage == 0.9
    assert a0.extra_frames == 300 and a0.frames_per_added_percent == pytest.approx(300 / 10)
    assert a0["fixations_to_85pct"] == 3 and a0["fixations_to_90pct"] == 4
    # the reference row of seed 1 is not this run's beginning: no frame difference is claimed
    assert not a1.same_first_fixations and a1.coverage_reference_run == 0.81 and a1.coverage_at_reference == 0.79
    assert math.isnan(a1.extra_frames) and math.isnan(a1.frames_per_added_percent)
    assert a1.added_coverage == pytest.approx(0.13) and a1.fixations_run == 3
    assert pd.isna(b0["fixations_to_85pct"]) and b0.field_mean_abs_rel_error == 9e-4


def test_budget_summary_counts_the_seeds_at_each_bound():
    summary = eb.budget_summary(eb.budget_rows(_table(), fixations=4, reference_fixations=2)).set_index("scene")
    a = summary.loc["a"]
    assert a.seeds == 2 and a.coverage == pytest.approx(0.91) and a.coverage_worst == 0.9
    assert a.coverage_worst_seed == 0 and a.seeds_at_90pct == 2 and a.seeds_at_85pct == 2
    assert a.median_fixations_to_90pct == pytest.approx(3.5) and a.same_first_fixations == 1
    assert a.extra_frames == 300 and a.field_mean_abs_rel_error_worst == 4e-4
    assert summary.loc["b", "seeds_at_85pct"] == 0 and math.isnan(summary.loc["b", "median_fixations_to_85pct"])
    metrics = eb.budget_metrics(summary.reset_index())
    assert metrics["b"]["median_fixations_to_85pct"] is None and metrics["a"]["seeds"] == 2
    json.dumps(metrics)                                 # metrics.json can hold it


def test_budget_curves_keep_a_stopped_run_at_its_final_coverage():
    curves = eb.budget_curves(_table(), fixations=4)
    a = curves[curves["scene"] == "a"].set_index("fixation")
    assert list(a.index) == [1, 2, 3, 4]
    assert a.loc[2, "low"] == 0.79 and a.loc[2, "high"] == 0.8
    assert a.loc[4, "median"] == pytest.approx(0.91) and a.loc[4, "seeds"] == 1     # seed 1 stopped after 3
    assert eb.budget_object_coverage(_table(), fixations=4) == {"a": {"wall": pytest.approx(0.91), "box": 0.5},
                                                               "b": {"wall": 0.6, "box": 0.5}}
    assert eb.budget_scene_files(_table(), fixations=4) == {"a": "scenes/a.toml", "b": "scenes/b.toml"}


def test_the_retrying_loop_has_its_own_budget_rows_against_the_same_reference():
    table = pd.concat([_table(), pd.DataFrame([{**_row("a", 0, 4, [0.5, 0.8, 0.95, 0.97], 520),
                                                "after_failure": "retry"}])], ignore_index=True)
    leave = eb.budget_rows(table, fixations=4, reference_fixations=2)
    retry = eb.budget_rows(table, fixations=4, reference_fixations=2, after_failure="retry")
    assert len(leave) == 3 and list(leave["coverage"])[0] == 0.9                 # the retry row is not among them
    assert len(retry) == 1 and retry.iloc[0].coverage == 0.97 and retry.iloc[0].same_first_fixations
    assert retry.iloc[0].extra_frames == 320                                      # against the same 2-fixation row
    curves = eb.budget_curves(table, fixations=4)
    assert set(curves["after_failure"]) == {"leave", "retry"}
    assert curves[(curves["after_failure"] == "retry")]["median"].max() == 0.97
    fig = plot_budget_curves(curves, reference_fixations=2)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any(label.startswith("after a failure: retry, median (1 seeds)") for label in labels)


def test_budget_refuses_budgets_that_compare_nothing():
    with pytest.raises(ValueError, match=r"fixations \(2\) must exceed reference_fixations \(2\)"):
        eb.budget_rows(_table(), fixations=2, reference_fixations=2)
    with pytest.raises(ValueError, match="reference_fixations must be a fixation count"):
        eb.budget_rows(_table(), fixations=4, reference_fixations=0)
    with pytest.raises(ValueError, match="bounds must be coverages"):
        eb.budget_rows(_table(), fixations=4, reference_fixations=2, bounds=(1.5,))
    assert eb.budget_rows(_table(), fixations=8, reference_fixations=2).empty


def test_a_variant_is_compared_on_its_references_budget():
    """The longer runs of the continuation are in neither side of the continuation's comparison."""
    table = _table()
    summary = variant_summary(table, parameter="continuation", reference="none", variant="planes", mode="full_grid")
    planes = summary[summary["value"] == "planes"].set_index("scene")
    assert list(planes.index) == ["a", "b"] and planes.loc["a", "seeds"] == 2       # the two-fixation rows only
    assert planes.loc["a", "coverage"] == pytest.approx(0.805)
    curves = coverage_curves(table, parameter="continuation", reference="none", variant="planes", mode="full_grid")
    assert curves["fixation"].max() == 2


# --------------------------------------------------------------- the field's composition
def test_low_texture_field_share_matches_the_boards_angles():
    """The blank board and the box in front of it fill the board's azimuth span at every elevation of the
    field (the board is taller than the field there): atan(-1.5 / 3.0) .. atan(0.2 / 3.0) of 60 deg."""
    composition = field_composition(load_scene("scenes/low_texture.toml")).set_index("object")
    assert composition["field_share"].sum() == pytest.approx(1.0)
    span = math.degrees(math.atan(0.2 / 3.0) + math.atan(1.5 / 3.0)) / 60.0
    both = composition.loc["blank_board", "field_share"] + composition.loc["box_in_front", "field_share"]
    assert both == pytest.approx(span, abs=2e-3)                     # 0.1 deg cells: a column is 1/600
    assert composition.loc["blank_board", "texture_contrast"] == 0.0
    bound = textured_bound(composition.reset_index())
    assert bound == pytest.approx(1.0 - composition.loc["blank_board", "field_share"])
    assert bound < 0.85 < textured_bound(composition.reset_index(), max_contrast=0.0) + 0.3
    # the faint panel (contrast 0.02) counts as textured unless the threshold says otherwise
    assert textured_bound(composition.reset_index(), max_contrast=0.05) == pytest.approx(
        bound - composition.loc["faint_panel", "field_share"])


def test_coverage_loss_sums_to_the_coverage_and_names_what_is_missing():
    data = {"scene": {"name": "two walls"},
            "objects": [{"name": "left", "type": "plane", "corner": [-3.0, -1.5, 3.0], "edge_u": [3.0, 0.0, 0.0],
                         "edge_v": [0.0, 3.0, 0.0]},
                        {"name": "right", "type": "plane", "corner": [0.0, -1.5, 3.0], "edge_u": [3.0, 0.0, 0.0],
                         "edge_v": [0.0, 3.0, 0.0], "texture": {"contrast": 0.0}},
                        {"name": "behind", "type": "plane", "corner": [-3.0, -1.5, 5.0], "edge_u": [6.0, 0.0, 0.0],
                         "edge_v": [0.0, 3.0, 0.0]}]}
    composition = field_composition(scene_from_dict(data))
    shares = composition.set_index("object")["field_share"]
    assert shares["left"] == pytest.approx(0.5, abs=2e-3) and shares["right"] == pytest.approx(0.5, abs=2e-3)
    assert shares["behind"] == 0.0                                     # hidden behind the two walls
    loss = coverage_loss(composition, {"left": 0.9, "right": 0.0})
    assert list(loss["object"]) == ["right", "left"]                    # the blank wall loses most
    assert loss["covered_share"].sum() == pytest.approx(0.9 * shares["left"])
    assert textured_bound(composition) == pytest.approx(shares["left"])
    with pytest.raises(ValueError, match=r"no coverage for \['right'\]"):
        coverage_loss(composition, {"left": 0.9})
    with pytest.raises(ValueError, match="max_contrast must be a relative contrast"):
        textured_bound(composition, max_contrast=-0.1)
    with pytest.raises(TypeError, match="scene must be a vsrlib.world.scene.Scene"):
        field_composition("scenes/lab.toml")


def test_budget_figures_draw_a_panel_per_scene():
    curves = eb.budget_curves(_table(), fixations=4)
    fig = plot_budget_curves(curves, reference_fixations=2, textured={"a": 0.56, "b": 1.0})
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["a", "b"]
    assert any("textured field 56 %" in t.get_text() for t in axes[0].get_legend().get_texts())
    assert not any("textured" in t.get_text() for t in axes[1].get_legend().get_texts())
    losses = pd.DataFrame({"scene": ["a"] * 3, "object": ["x", "y", "z"], "field_share": [0.5, 0.3, 0.2],
                           "covered_share": [0.1, 0.3, 0.2], "lost_share": [0.4, 0.0, 0.0]})
    fig = plot_coverage_loss(losses, top=2)
    labels = [t.get_text() for t in fig.axes[0].get_yticklabels()]
    assert labels == ["x", "y", "1 other"] and "lost 40 %" in fig.axes[0].get_title()     # largest loss on top
    with pytest.raises(ValueError, match="curves must be a non-empty table"):
        plot_budget_curves(curves.iloc[:0])
    with pytest.raises(ValueError, match="top must be a positive integer"):
        plot_coverage_loss(losses, top=0)
    assert np.isfinite(curves["median"]).all()
