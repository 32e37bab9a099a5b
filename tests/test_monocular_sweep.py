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


def _row(scene, seed, before, after, within, gross, frames, *, monocular=8, fixations=12):
    return {"stage": "reconstruct", "scene": f"scenes/{scene}.toml", "mode": "full_grid", "fixations": fixations,
            "seed": seed, "noise_sigma": 1.0, "quick": False, "continuation": "planes",
            "after_failure": "retry_registration", "visibility": "none", "monocular": monocular,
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
