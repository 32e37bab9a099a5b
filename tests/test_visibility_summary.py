"""The home-visibility comparison (vsrlib.evaluate.visibility, vsrlib.figures.visibility) on tables whose
answers are known: each home row paired with the same task's row without, by scene and seed."""

from __future__ import annotations

import json

import matplotlib
import pandas as pd
import pytest

from vsrlib.evaluate import visibility as ev
from vsrlib.figures.visibility import plot_visibility

matplotlib.use("Agg")


def _row(scene, seed, visibility, coverage, gross, frames, *, fixations=6, after_failure="leave"):
    return {"stage": "reconstruct", "scene": f"scenes/{scene}.toml", "mode": "full_grid", "fixations": fixations,
            "seed": seed, "noise_sigma": 1.0, "quick": False, "continuation": "planes",
            "after_failure": after_failure, "visibility": visibility, "coverage": coverage,
            "coverage_by_fixation": json.dumps([coverage]), "frames": frames, "field_mean_abs_rel_error": 10 * gross,
            "field_gross_error_fraction": gross, "mapped_fraction": coverage + 0.01, "fixations_run": fixations}


def _table():
    """Scene thin: home removes most gross errors on both seeds, loses coverage on seed 1. Scene lab:
    one seed, unchanged but for 12 frames. Noise: a twelve-fixation home row (another loop) and a home
    row without its partner (seed 2)."""
    return pd.DataFrame([
        _row("thin", 0, "none", 0.50, 0.10, 500), _row("thin", 0, "home", 0.55, 0.004, 520),
        _row("thin", 1, "none", 0.52, 0.12, 480), _row("thin", 1, "home", 0.51, 0.006, 560),
        _row("lab", 0, "none", 0.86, 1e-4, 502), _row("lab", 0, "home", 0.86, 1e-4, 514),
        _row("thin", 2, "home", 0.6, 0.0, 500),
        _row("thin", 0, "home", 0.7, 0.0, 900, fixations=12, after_failure="retry_registration"),
    ])


def test_visibility_rows_pair_each_home_run_with_the_same_task_without():
    rows = ev.visibility_rows(_table(), fixations=6)
    assert list(zip(rows["scene"], rows["seed"])) == [("thin", 0), ("thin", 1), ("lab", 0)]
    first = rows.iloc[0]
    assert first.coverage_none == 0.50 and first.coverage_home == 0.55 and first.frames_home == 520
    assert ev.visibility_rows(_table(), fixations=12, after_failure="retry_registration").empty


def test_visibility_summary_counts_the_seeds_that_are_no_worse():
    summary = ev.visibility_summary(ev.visibility_rows(_table(), fixations=6))
    thin_home = summary[(summary["scene"] == "thin") & (summary["visibility"] == "home")].iloc[0]
    thin_none = summary[(summary["scene"] == "thin") & (summary["visibility"] == "none")].iloc[0]
    assert thin_home.seeds == 2 and thin_home.gross_no_worse == 2 and thin_home.coverage_no_worse == 1
    assert thin_home.field_gross_error_fraction == pytest.approx(0.005)
    assert thin_home.field_gross_error_fraction_worst == pytest.approx(0.006)
    assert thin_none.coverage_worst == 0.50 and thin_home.frames_change == pytest.approx(50.0)
    assert pd.isna(thin_none.gross_no_worse)
    metrics = ev.visibility_metrics(summary)
    assert metrics["home_max_scene_median_gross"] == pytest.approx(0.005)
    assert metrics["none_max_scene_median_gross"] == pytest.approx(0.11)
    assert metrics["home_min_scene_median_coverage"] == pytest.approx(0.53)
    assert metrics["by_scene"]["lab"]["home"]["frames_change"] == 12.0
    assert metrics["by_scene"]["lab"]["none"]["gross_no_worse"] is None
    json.dumps(metrics)                                                   # plain numbers only


def test_visibility_needs_a_fixation_count_and_the_figure_a_table():
    with pytest.raises(ValueError, match="fixations must be a fixation count"):
        ev.visibility_rows(_table(), fixations=0)
    with pytest.raises(ValueError, match="rows must be a non-empty table"):
        plot_visibility(pd.DataFrame())
    fig = plot_visibility(ev.visibility_rows(_table(), fixations=6), title="t")
    assert len(fig.axes) == 2 and fig.axes[0].get_ylabel().startswith("coverage")
