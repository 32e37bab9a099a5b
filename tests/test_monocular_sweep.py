"""The sweep's monocular rows (vsrlib.evaluate.monocular_sweep, vsrlib.figures.monocular) on tables whose
answers are known, and the sweep's ``monocular`` parameter."""

from __future__ import annotations

import matplotlib
import pandas as pd
import pytest

from vsrlib.evaluate import monocular_sweep as ms
from vsrlib.figures.monocular import plot_monocular
from vsrlib.study import sweep_config as sc

matplotlib.use("Agg")


def _row(scene, seed, before, after, within, gross, frames, *, monocular=8, fixations=12, zoom=None):
    zoom = {} if zoom is None else {"monocular_zoom": zoom}     # a row made before the zoom was a parameter: none
    return {"stage": "reconstruct", "scene": f"scenes/{scene}.toml", "mode": "full_grid", "fixations": fixations,
            "seed": seed, "noise_sigma": 1.0, "quick": False, "continuation": "planes",
            "after_failure": "retry_registration", "visibility": "none", "monocular": monocular, **zoom,
            "coverage": after, "field_gross_error_fraction": 1e-4, "field_mean_abs_rel_error": 4e-4,
            "monocular.before.coverage": before, "monocular.before.field_gross_error_fraction": 5e-5,
            "monocular.before.field_mean_abs_rel_error": 3e-4, "monocular.before.frames": 1000,
            "monocular.frames": frames, "monocular.views_merged": 8, "monocular.added.cells": 2000,
            "monocular.added.within_1pct": within, "monocular.added.gross_fraction": gross}


def _table():
    """thin: two seeds, gains 2 and 4 points; lab: one seed, 0.5 point; and a row without views (left out)."""
    return pd.DataFrame([_row("thin", 0, 0.60, 0.62, 1.0, 0.0, 300), _row("thin", 1, 0.58, 0.62, 0.98, 0.01, 320),
                         _row("lab", 0, 0.91, 0.915, 0.97, 0.03, 340),
                         _row("lab", 1, 0.90, 0.90, 1.0, 0.0, 0, monocular=0)])


def test_monocular_rows_and_summary_per_scene():
    rows = ms.monocular_rows(_table(), views=8)
    assert list(zip(rows["scene"], rows["seed"])) == [("thin", 0), ("thin", 1), ("lab", 0)]
    assert rows["coverage_gain"].round(6).tolist() == [0.02, 0.04, 0.005]
    summary = ms.monocular_summary(rows).set_index("scene")
    thin = summary.loc["thin"]
    assert thin.seeds == 2 and thin.coverage_gain == pytest.approx(0.03) and thin.gain_worst == pytest.approx(0.02)
    assert thin.added_within_1pct == pytest.approx(0.99) and thin.added_within_1pct_worst == pytest.approx(0.98)
    assert thin.added_gross_worst == pytest.approx(0.01)
    # frames per point: 300 / 2 and 320 / 4, the median of the two
    assert thin.frames_per_coverage_point == pytest.approx((150 + 80) / 2)
    m = ms.monocular_metrics(ms.monocular_summary(rows))
    assert m["min_scene_median_added_within_1pct"] == pytest.approx(0.97)
    assert m["max_scene_median_added_gross"] == pytest.approx(0.03)
    assert m["min_scene_median_gain"] == pytest.approx(0.005) and m["max_scene_median_gain"] == pytest.approx(0.03)
    assert m["by_scene"]["lab"]["seeds"] == 1
    assert ms.monocular_rows(_table(), views=4).empty and ms.monocular_metrics(
        ms.monocular_summary(ms.monocular_rows(_table(), views=4)))["min_scene_median_gain"] is None


def test_monocular_needs_a_view_count_and_the_figure_a_table():
    with pytest.raises(ValueError, match="views must be a number of views >= 1"):
        ms.monocular_rows(_table(), views=0)
    with pytest.raises(ValueError, match="monocular_rows"):
        plot_monocular(pd.DataFrame())
    fig = plot_monocular(ms.monocular_rows(_table(), views=8), title="t")
    assert len(fig.axes) == 2 and fig.axes[0].get_ylim() == (0.0, 100.0)
    empty = plot_monocular(ms.monocular_rows(_table(), views=4))
    assert "no sweep rows with monocular views" in empty.axes[0].texts[0].get_text()


def test_the_sweeps_monocular_parameter(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nname = "s"\n[[grid]]\nstage = "reconstruct"\nmonocular = -2\n')
    with pytest.raises(sc.SweepConfigError, match=r"monocular must be a number of views, an integer in 0\.\.64"):
        sc.load_sweep_config(path)
    path.write_text('[sweep]\nname = "s"\n[[grid]]\nstage = "focus"\nmonocular = 8\n')
    with pytest.raises(sc.SweepConfigError, match=r"not \['monocular'\]"):
        sc.load_sweep_config(path)
    # at its default the parameter leaves a task's identity as it was before it existed
    task = dict(sc.expand_block({"stage": "reconstruct"}, "t")[0])
    assert task["monocular"] == 0
    old = {k: v for k, v in task.items() if k != "monocular"}
    assert sc.task_id(task, {}) == sc.task_id(old, {}) != sc.task_id({**task, "monocular": 8}, {})


def test_views_at_two_zooms_are_compared_seed_by_seed():
    wide = [_row("thin", 0, 0.60, 0.70, 0.99, 0.002, 280, monocular=16, zoom=35.0),
            _row("thin", 1, 0.58, 0.61, 0.97, 0.01, 290, monocular=16, zoom=35.0),
            _row("lab", 0, 0.91, 0.915, 0.98, 0.0, 150, monocular=16, zoom=35.0),
            _row("lab", 2, 0.90, 0.95, 1.0, 0.0, 150, monocular=16, zoom=35.0)]      # no 105 mm row: unpaired
    table = pd.concat([_table(), pd.DataFrame(wide)], ignore_index=True)
    long = ms.monocular_rows(table, views=8)                   # the rows without a zoom ran at 105 mm
    assert len(long) == 3 and len(ms.monocular_rows(table, views=16)) == 0
    wide_rows = ms.monocular_rows(table, views=16, zoom_mm=35.0)
    assert sorted(zip(wide_rows["scene"], wide_rows["seed"])) == [("lab", 0), ("lab", 2), ("thin", 0), ("thin", 1)]
    comparison = ms.compare_zooms(long, wide_rows).set_index("scene")
    # thin: 0.70 against 0.62 and 0.61 against 0.62 (one seed less); lab: 0.915 on both (no less, not more)
    assert comparison.loc["thin", "seeds"] == 2 and comparison.loc["lab", "seeds"] == 1
    assert comparison.loc["thin", "wide_no_less"] == 1 and not comparison.loc["thin", "wide_better"]
    assert comparison.loc["lab", "wide_no_less"] == 1 and not comparison.loc["lab", "wide_better"]
    assert comparison.loc["thin", "coverage_after_wide"] == pytest.approx(0.655)
    assert comparison.loc["thin", "frames_per_point_wide"] == pytest.approx((280 / 10 + 290 / 3) / 2)
    m = ms.zoom_comparison_metrics(ms.compare_zooms(long, wide_rows))
    assert m["pairs"] == 3 and m["scenes"] == 2 and m["scenes_wide_better"] == 0
    assert m["min_scene_coverage_after_wide"] == pytest.approx(0.655)
    better = ms.compare_zooms(long[long["scene"] == "thin"], wide_rows[wide_rows["seed"] != 1])
    assert bool(better["wide_better"].iloc[0]) and ms.zoom_comparison_metrics(better)["scenes_wide_better"] == 1
    empty = ms.zoom_comparison_metrics(ms.compare_zooms(long.iloc[0:0], wide_rows))
    assert empty["pairs"] == 0 and empty["min_scene_coverage_after_wide"] is None


def test_the_sweeps_monocular_zoom_parameter(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nname = "s"\n[[grid]]\nstage = "reconstruct"\nmonocular_zoom = 200.0\n')
    with pytest.raises(sc.SweepConfigError, match=r"monocular_zoom must be a focal length in mm, 17\.5\.\.105"):
        sc.load_sweep_config(path)
    task = dict(sc.expand_block({"stage": "reconstruct", "monocular": 8}, "t")[0])
    assert task["monocular_zoom"] == 105.0
    old = {k: v for k, v in task.items() if k != "monocular_zoom"}
    assert sc.task_id(task, {}) == sc.task_id(old, {}) != sc.task_id({**task, "monocular_zoom": 35.0}, {})
    assert dict(sc.expand_block({"stage": "reconstruct", "monocular_zoom": 35}, "t")[0])["monocular_zoom"] == 35.0
