"""Variants of the loop side by side (vsrlib.evaluate.variants, vsrlib.figures.variants) and the
report's future-work section (vsrlib.study.report), on tables whose answers are known."""

from __future__ import annotations

import json
import math

import matplotlib
import pandas as pd
import pytest

from vsrlib.evaluate.variants import coverage_curves, fixations_to_reach, variant_summary
from vsrlib.figures.variants import plot_coverage_curves, plot_variant_summary
from vsrlib.study import report as rep
from vsrlib.study import reproduce as rp

matplotlib.use("Agg")


def test_fixations_to_reach_is_the_first_fixation_at_the_target():
    assert fixations_to_reach([0.1, 0.2, 0.3], 0.2) == 2
    assert fixations_to_reach([0.1, 0.2, 0.3], 0.1) == 1
    assert fixations_to_reach([0.1, 0.2], 0.25) is None
    assert fixations_to_reach([], 0.0) is None
    with pytest.raises(ValueError, match="target must be a coverage"):
        fixations_to_reach([0.1], 1.5)


def _table():
    """A sweep table of two scenes: 3 seeds of reset and 2 of verged stereo on each, known figures."""
    rows = []
    for scene, base in (("scenes/a.toml", 0.2), ("scenes/b.toml", 0.5)):
        for seed in range(3):
            rows.append({"stage": "reconstruct", "scene": scene, "mode": "paper", "fixations": 6, "seed": seed,
                         "noise_sigma": 1.0, "quick": False, "stereo": "reset", "coverage": base + 0.01 * seed,
                         "field_mean_abs_rel_error": 1e-3, "field_gross_error_fraction": 0.0, "frames": 600,
                         "fixations_run": 6, "successful_fixations": 6,
                         "coverage_by_fixation": json.dumps([base / 2, base + 0.01 * seed])})
        for seed, error in ((0, 8e-4), (1, 2e-3)):
            rows.append({"stage": "reconstruct", "scene": scene, "mode": "paper", "fixations": 6, "seed": seed,
                         "noise_sigma": 1.0, "quick": False, "stereo": "verged", "coverage": base - 0.1,
                         "field_mean_abs_rel_error": error, "field_gross_error_fraction": 0.01, "frames": 540,
                         "fixations_run": 6, "successful_fixations": 6,
                         "coverage_by_fixation": json.dumps([base - 0.15, base - 0.1])})
        # the image-structure targets on the paper's pair: in neither side of the stereo comparison
        rows.append({**rows[-1], "seed": 0, "stereo": "reset", "targets": "image", "coverage": 0.9,
                     "field_mean_abs_rel_error": 5e-4, "frames": 300, "coverage_by_fixation": "[0.5, 0.9]"})
    rows.append({**rows[0], "stage": "focus", "scene": None, "mode": None, "stereo": None})
    return pd.DataFrame(rows)


def test_variant_summary_medians_and_paired_seeds():
    summary = variant_summary(_table())
    assert list(summary["scene"]) == ["a", "a", "b", "b"] and list(summary["value"]) == ["reset", "verged"] * 2
    a_ref, a_var = summary.iloc[0], summary.iloc[1]
    assert a_ref.seeds == 3 and a_ref.coverage == pytest.approx(0.21) and a_ref.frames_per_fixation == 100
    assert a_var.seeds == 2 and a_var.coverage == pytest.approx(0.1) and a_var.frames_per_fixation == 90
    assert a_var.field_mean_abs_rel_error == pytest.approx(1.4e-3)
    # seed 0: verged 8e-4 <= 1e-3; seed 1: 2e-3 > 1e-3
    assert a_var.error_no_worse == 1 and a_var.paired_seeds == 2 and pd.isna(a_ref.error_no_worse)
    assert a_var.reached_reference == 0 and pd.isna(a_var.fixations_to_reference)   # verged never reached 0.2


def test_variant_summary_of_one_variant_keeps_the_others_at_the_papers_values():
    summary = variant_summary(_table(), parameter="targets", reference="geometry", variant="image")
    assert list(summary["value"]) == ["geometry", "image"] * 2
    geometry, image = summary.iloc[0], summary.iloc[1]
    # the verged rows are no geometry reference: only the 3 reset seeds
    assert geometry.seeds == 3 and geometry.coverage == pytest.approx(0.21)
    assert image.seeds == 1 and image.coverage == pytest.approx(0.9) and image.frames_per_fixation == 50
    assert image.error_no_worse == 1 and image.paired_seeds == 1
    # seed 0's geometry run covered 0.2 (scene a) after its fixations; the image run had 0.5 after its first
    assert image.reached_reference == 1 and image.fixations_to_reference == 1


def test_coverage_curves_are_the_medians_after_each_fixation():
    curves = coverage_curves(_table())
    a = curves[curves["scene"] == "a"].set_index(["value", "fixation"])
    assert a.loc[("reset", 1), "coverage"] == pytest.approx(0.1) and a.loc[("reset", 1), "seeds"] == 3
    assert a.loc[("reset", 2), "coverage"] == pytest.approx(0.21)
    assert a.loc[("verged", 2), "coverage"] == pytest.approx(0.1) and a.loc[("verged", 2), "seeds"] == 2
    with pytest.raises(ValueError, match="parameter must be a variant"):
        coverage_curves(_table(), parameter="mode")


def test_variant_summary_without_the_variant_is_empty_and_a_bad_parameter_is_named():
    table = _table()
    assert variant_summary(table[table["stereo"] != "verged"]).empty
    with pytest.raises(ValueError, match="parameter must be a variant of the loop.*got 'seed'"):
        variant_summary(table, parameter="seed")


def test_plot_coverage_curves_draws_a_panel_per_scene_and_a_line_per_value():
    fig = plot_coverage_curves(coverage_curves(_table()))
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 2 and len(visible[0].lines) == 2
    assert [t.get_text() for t in visible[0].get_legend().get_texts()] == ["reset (3 seeds)", "verged (2 seeds)"]
    with pytest.raises(ValueError, match="lacks the column"):
        plot_coverage_curves(pd.DataFrame({"scene": ["a"]}))


def test_plot_variant_summary_draws_a_bar_per_scene_and_value():
    fig = plot_variant_summary(variant_summary(_table()))
    assert len(fig.axes) == 4 and len(fig.axes[0].patches) == 4
    assert fig.axes[0].get_legend().get_texts()[1].get_text() == "verged (2 seeds)"
    with pytest.raises(ValueError, match="non-empty table"):
        plot_variant_summary(pd.DataFrame())
    with pytest.raises(ValueError, match="lacks the column"):
        plot_variant_summary(variant_summary(_table()).drop(columns="coverage"))


def _config(tmp_path, future: str):
    nb = tmp_path / "n.ipynb"
    nb.write_text("{}")
    path = tmp_path / "r.toml"
    path.write_text(f'[notebooks.n]\npath = "{nb}"\noutputs = ["metrics.json"]\n\n{future}')
    return path


def test_future_work_items_are_checked_when_loaded(tmp_path):
    good = '[[future_work]]\nsection = "6.2"\nstatement = "s"\nbuilt = "b"\nnotebook = "n"\nvariant = "v"\n'
    assert rp.load_config(_config(tmp_path, good)).future_work[0].variant == "v"
    with pytest.raises(rp.ReproduceError, match=r"future_work\[0\].*unknown \['threshold'\]"):
        rp.load_config(_config(tmp_path, good + "threshold = 1\n"))
    with pytest.raises(rp.ReproduceError, match="notebook = 'm': no such notebook"):
        rp.load_config(_config(tmp_path, good.replace('notebook = "n"', 'notebook = "m"')))


def test_future_work_section_shows_paper_then_variant(tmp_path):
    config = rp.load_config(_config(tmp_path, '[[future_work]]\nsection = "6.2"\nstatement = "verge"\nbuilt = "b"\n'
                                              'notebook = "n"\nvariant = "verged"\nsweep = "sweep_verged"\n'))
    run = {"coverage": 0.25, "field_mean_abs_rel_error": 5e-4, "field_gross_error_fraction": 0.0,
           "frames_per_fixation": 100.0, "fixations_to_reach_paper": 6}
    metrics = {"n": {"fixations": 6, "variants": {"paper": run, "verged": {**run, "coverage": 0.2,
                                                                          "fixations_to_reach_paper": None}},
                     "sweep_verged": {"lab.reset": {"coverage": 0.3, "seeds": 20},
                                      "lab.verged": {"coverage": 0.1, "seeds": 20,
                                                     "field_mean_abs_rel_error": math.nan},
                                      "corridor.reset": {"coverage": 0.4, "seeds": 20},
                                      "corridor.verged": {"coverage": 0.5, "seeds": 19, "reached_reference": 12,
                                                          "paired_seeds": 19, "fixations_to_reference": 4.5},
                                      # sorted keys put this variant first: its paired seeds say it is the variant
                                      "clutter.joint": {"coverage": 0.2, "seeds": 20, "paired_seeds": 20,
                                                        "reached_reference": 18, "fixations_to_reference": 4},
                                      "clutter.two_step": {"coverage": 0.1, "seeds": 20, "paired_seeds": None}}}}
    text = "\n".join(rep._future_work_section(config, metrics))
    assert "coverage 25.0% → 20.0%" in text and "not reached in 6 fixations" in text
    assert "lab: coverage 30.0% → 10.0%, error — → — (20 seeds)" in text
    assert ("corridor: coverage 40.0% → 50.0%, error — → — (19 seeds; the reference's coverage reached on 12 of 19, "
            "median fixation 4.5)") in text
    assert "clutter: coverage 10.0% → 20.0%, error — → — (20 seeds; the reference's coverage reached on 18 of 20" in text
    assert "not measured (run the notebook)" in "\n".join(rep._future_work_section(config, {"n": None}))
