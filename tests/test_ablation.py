"""The integration ablation (vsrlib.observer.ablation, vsrlib.evaluate.ablation) against ground truth.

One short run on the lab scene (two fixations of the integrated system, then the
vergence-only and frontal-stereo revisits of its scan) checks the table and the claim's
direction where it must hold: the integrated map covers more of the field within 1 % than
one point per fixation or the frontal plane of Figure 11. The focus-only conversion and
the verdict logic are checked on constructed inputs.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from vsrlib.observer import ablation as ab
from vsrlib import evaluate
from vsrlib.evaluate import ablation as ea
from vsrlib.observer.cues.focus_grid import FocusGrid, grid_windows
from vsrlib.common.head import BASELINE_M
from vsrlib.common.optics import focal_length_px, project
from vsrlib.world.render import VirtualHead

SEED = 3


@pytest.fixture(scope="module")
def calibration():
    return evaluate.calibrate_for_fixation(seed=5, quick=True)


@pytest.fixture(scope="module")
def short_run(lab_scene, calibration):
    """Two fixations; vergence-only and frontal stereo over their scan; the table."""
    table, abl = ea.run_ablation(lab_scene, calibration, seed=SEED, fixations=2,
                                 methods=("focus_only", "vergence_only", "stereo_frontal", "stereo_uniform",
                                          "integrated"),
                                 return_ablation=True)
    return table, abl


def test_table_has_one_row_per_method_and_every_column(short_run):
    table, abl = short_run
    assert list(table.columns) == list(ea.ABLATION_COLUMNS)
    assert list(table["method"]) == ["focus_only", "vergence_only", "stereo_frontal", "stereo_uniform", "integrated"]
    assert set(abl.runs) == set(table["method"])
    for column in ("coverage", "gross_error_fraction"):
        assert table[column].between(0, 1).all()
    assert (table["frames"] > 0).all() and (table["seconds"] > 0).all()


def test_integrated_covers_more_than_vergence_alone_and_the_frontal_plane(short_run):
    table, _ = short_run
    cov = table.set_index("method")["coverage"]
    assert cov["integrated"] > cov["stereo_frontal"]
    assert cov["integrated"] > cov["vergence_only"]
    # two fixations at 17.5 mm cover a few percent of the 60 x 20 deg field, not more than
    # the two images can see (22 x 22 deg each)
    assert 0.02 < cov["integrated"] < 2 * (22 * 22) / (60 * 20)
    # and the integrated map is accurate where it exists (the paper-mode patches)
    row = table.set_index("method").loc["integrated"]
    assert row.mean_abs_rel_error < 0.003 and row.gross_error_fraction < 0.005


def test_single_cues_revisit_the_scan_on_their_own_devices(short_run):
    table, abl = short_run
    n = len(abl.scan)
    assert 1 <= n <= 2
    frames = table.set_index("method")["frames"]
    # stereo alone grabs one pair per head state of the scan, and no focus grid
    assert frames["stereo_frontal"] == frames["stereo_uniform"] == 2 * n
    # vergence alone grabs two centre windows per vergence step of each registration
    curves = abl.runs["vergence_only"].products
    assert frames["vergence_only"] == sum(c.frames for c in curves) == sum(2 * len(c.vergence_rad) for c in curves)
    assert frames["integrated"] == int(abl.reconstruction.log["frames"].sum())
    # the revisited stereo pairs were grabbed at the integrated run's stereo head states
    for step, surface in zip(abl.scan.steps, abl.runs["stereo_frontal"].products):
        assert (surface.state.pan_steps, surface.state.tilt_steps, surface.state.zoom_steps) == \
            (step.stereo_state.pan_steps, step.stereo_state.tilt_steps, step.stereo_state.zoom_steps)
        assert surface.seeds.mode == "frontal" and np.allclose(surface.seeds.depth_m, 2.9)


def test_vergence_alone_gives_one_accurate_point_per_fixation(short_run, lab_scene):
    table, abl = short_run
    run = abl.runs["vergence_only"]
    assert run.points == len(abl.scan) and run.surface_map.n_mapped == len(abl.scan)
    # each point is the registered vergence point: on the surface within 0.5 % (as notebook 03)
    err = evaluate.map_errors(run.surface_map, lab_scene)
    assert np.all(np.abs(err["relative_error"]) < 0.005)
    # a point per fixation is a vanishing share of the field's 0.1 deg directions
    assert table.set_index("method").loc["vergence_only", "coverage"] <= len(abl.scan) / 100_000


def test_focus_alone_is_right_on_frontal_surfaces_and_wrong_across_depth_edges(short_run):
    table, abl = short_run
    row = table.set_index("method").loc["focus_only"]
    # one sweep of the left lens per head state (the focus grid's frames), nothing else
    assert row.frames == sum(g.frames for g in abl.runs["focus_only"].products)
    assert all(g.grid == (10, 10) for g in abl.runs["focus_only"].products)
    # most of its cells are the frontal rear wall, where a cell's depth holds for all its
    # pixels: the median error is within the 1 % of coverage ...
    assert row.median_abs_rel_error < 0.01 and row.coverage > 0
    # ... but the cells straddling the barrel's edges and the grazing table top are gross
    # errors (over 5 %), unlike the integrated map's
    assert row.gross_error_fraction > 0.05 > 10 * table.set_index("method").loc["integrated", "gross_error_fraction"]


def test_uniform_guess_defaults_to_the_first_fixation_depth(short_run):
    _, abl = short_run
    params = abl.runs["stereo_uniform"].parameters
    first = abl.scan.steps[0]
    assert math.isclose(params["uniform_depth_m"], first.fixation_depth_m, rel_tol=1e-9)
    assert math.isclose(params["uniform_disparity_px"],
                        focal_length_px(first.stereo_state.zoom) * BASELINE_M / first.fixation_depth_m)


def test_metrics_entry_and_verdict_are_computed_from_the_table(short_run):
    table, _ = short_run
    metrics = ea.ablation_metrics(table)
    assert set(metrics) == set(table["method"])
    assert set(metrics["integrated"]) >= {"coverage", "mean_abs_rel_error", "gross_error_fraction", "frames"}
    verdict = ea.ablation_verdict(table)
    assert "stereo_frontal" not in verdict["not_beaten_on_coverage"]
    assert "vergence_only" not in verdict["not_beaten_on_coverage"]
    assert verdict["integrated_beats_every_single_cue_on_coverage"] == (not verdict["not_beaten_on_coverage"])


# ------------------------------------------------------------- constructed inputs
def _table(rows):
    return pd.DataFrame([dict(zip(("method", "cue", "coverage", "mean_abs_rel_error", "gross_error_fraction",
                                   "frames"), r)) for r in rows])


def test_verdict_names_the_methods_that_are_not_beaten():
    table = _table([("focus_only", "focus", 0.30, 0.03, 0.20, 55),
                    ("stereo_frontal", "stereo", 0.02, 0.0008, 0.0, 10),
                    ("vergence_only", "vergence", 0.0, math.nan, math.nan, 170),
                    ("integrated", "integrated", 0.13, 0.0012, 0.0001, 566)])
    v = ea.ablation_verdict(table)
    assert v["integrated_beats_every_single_cue_on_coverage"] is False
    assert v["not_beaten_on_coverage"] == ["focus_only"]
    # stereo_frontal has the lower mean error and no gross error; vergence without an
    # estimate in the field has no error to compare and counts as beaten
    assert v["integrated_beats_every_single_cue_on_error"] is False
    assert v["not_beaten_on_error"] == ["stereo_frontal"]
    better = table.copy()
    better.loc[better.method == "integrated", ["coverage", "mean_abs_rel_error", "gross_error_fraction"]] = \
        [0.5, 0.0005, 0.0]
    v = ea.ablation_verdict(better)
    assert v["integrated_beats_every_single_cue_on_coverage"] and v["integrated_beats_every_single_cue_on_error"]
    assert v["not_beaten_on_coverage"] == v["not_beaten_on_error"] == []


def test_focus_grid_points_put_each_cell_depth_on_its_pixels():
    n = m = 4
    depth = np.array([[2.0, 2.5, 3.0, np.nan]] * n)
    conf = np.where(np.isfinite(depth), 0.6, 0.0)
    grid = FocusGrid(depth_m=depth, confidence=conf, steps=np.zeros((n, m)), cell_windows=grid_windows((n, m)),
                     frames=11, grid=(n, m))
    P, c = ab.focus_grid_points(grid, 0.0175)
    assert P.shape == (512, 512, 3) and c.shape == (512, 512)
    # the depth along the optical axis is the cell's; the points project back onto their pixels
    np.testing.assert_allclose(P[:, :128, 2], 2.0)
    np.testing.assert_allclose(P[:, 256:384, 2], 3.0)
    assert np.all(np.isnan(P[:, 384:])) and np.all(c[:, 384:] == 0) and np.all(c[:, :384] == 0.6)
    rows, cols = np.mgrid[0:512:37, 0:384:29]
    rc = project(P[rows, cols], 0.0175)
    np.testing.assert_allclose(rc[..., 0], rows, atol=1e-9)
    np.testing.assert_allclose(rc[..., 1], cols, atol=1e-9)


def test_on_the_full_modes_scan_every_single_cue_revisits_that_loops_head_states(lab_scene, calibration):
    """scan='full': the full grid with continuation makes the scan; the cues follow its fixations."""
    table, abl = ea.run_ablation(lab_scene, calibration, seed=SEED, fixations=2, scan="full",
                                 methods=("stereo_uniform", "integrated_full"), return_ablation=True)
    assert list(table["method"]) == ["stereo_uniform", "integrated_full"]
    assert abl.parameters["scan"] == "full" and abl.reconstruction.parameters["mode"] == "full_grid"
    assert abl.reconstruction.parameters["stereo_options"]["continuation"] == ab.CONTINUATION_PLANES
    assert len(abl.scan) == abl.reconstruction.n_fixations == 2
    for step, surface in zip(abl.scan.steps, abl.runs["stereo_uniform"].products):   # focused at the guess
        assert (surface.state.pan_steps, surface.state.tilt_steps, surface.state.zoom_steps) == \
            (step.stereo_state.pan_steps, step.stereo_state.tilt_steps, step.stereo_state.zoom_steps)
    # checked against truth: the full mode maps far more of the field than one guessed disparity, and
    # on the cells both mapped its error stays within a few times the 0.03-0.05 % the runs measure
    by = table.set_index("method")
    assert by.loc["integrated_full", "coverage"] > 3 * by.loc["stereo_uniform", "coverage"]
    paired = ea.paired_errors(abl, lab_scene, reference="integrated_full").set_index("method")
    assert paired.loc["stereo_uniform", "common_cells"] >= ea.MIN_SHARED_CELLS
    assert paired.loc["stereo_uniform", "reference_mean_abs_rel_error"] < 0.001
    claim = ea.ablation_claim(table, paired.reset_index(), integrated="integrated_full")
    assert claim["beats_every_single_cue_on_coverage"]


def test_bad_input_is_refused_with_a_clear_message(lab_scene, calibration):
    device = VirtualHead(lab_scene, seed=0).device
    with pytest.raises(ValueError, match="unknown method"):
        ab.run_methods(lambda name: device, calibration, methods=("stereo_only",))
    with pytest.raises(ValueError, match="scan must be one of"):
        ab.run_methods(lambda name: device, calibration, scan="wide")
    with pytest.raises(ValueError, match=r"\['integrated'\] do not run on the 'full' scan"):
        ab.run_methods(lambda name: device, calibration, scan="full", methods=("integrated", "stereo_uniform"))
    with pytest.raises(ValueError, match=r"\['integrated_full'\] do not run on the 'paper' scan"):
        ab.run_methods(lambda name: device, calibration, methods=("integrated_full",))
    with pytest.raises(TypeError, match="new_device must be a callable"):
        ab.run_methods(device, calibration)
    with pytest.raises(ValueError, match="reconstruct_options must not set 'mode'"):
        ab.run_methods(lambda name: device, calibration, reconstruct_options={"mode": "full_grid"})
    with pytest.raises(TypeError, match="calibration must be a vsrlib.observer.cues.calibration.LensCalibration"):
        ab.run_methods(lambda name: device, "focus_calibration.json")
    with pytest.raises(ValueError, match="fine_grid must be two positive integers"):
        ab.run_methods(lambda name: device, calibration, fine_grid=(0, 32))
    with pytest.raises(TypeError, match="scan must be a vsrlib.observer.ablation.Scan"):
        ab.scan_stereo_only(device, calibration, [])
    scan = ab.Scan([ab.ScanStep(0, device.state, None, np.array([0.0, 0.0, 2.5]), math.nan)])
    with pytest.raises(ValueError, match="seeding must be 'frontal' or 'uniform'"):
        ab.scan_stereo_only(device, calibration, scan, seeding="focus")
    with pytest.raises(ValueError, match="first fixation has no depth; give uniform_disparity_px"):
        ab.scan_stereo_only(device, calibration, scan, seeding="uniform")
    with pytest.raises(ValueError, match="uniform_disparity_px must be a finite number > 0"):
        ab.scan_stereo_only(device, calibration, scan, seeding="uniform", uniform_disparity_px=-5.0)
    with pytest.raises(TypeError, match="scene must be a vsrlib.world.scene.Scene"):
        ea.run_ablation("scenes/lab.toml", calibration)
    with pytest.raises(ValueError, match="has no 'integrated' row"):
        ea.ablation_verdict(_table([("focus_only", "focus", 0.3, 0.03, 0.2, 55)]))


def _paired(reference, rows):
    """A paired_errors frame: (method, common cells, cue's mean error, reference's mean error)."""
    return pd.DataFrame([{"method": m, "reference": reference, "common_cells": n, "mean_abs_rel_error": e,
                          "reference_mean_abs_rel_error": r, "gross_error_fraction": 0.0,
                          "reference_gross_error_fraction": 0.0} for m, n, e, r in rows],
                        columns=list(ea.PAIRED_COLUMNS))


def test_shared_cell_verdict_compares_only_cues_with_enough_shared_cells():
    paired = _paired("integrated", [("focus_only", 30000, 0.014, 0.0005),
                                    ("vergence_only", 2, 0.0001, 0.0002),       # too few cells to say anything
                                    ("stereo_frontal", 0, math.nan, math.nan),
                                    ("stereo_uniform", 5418, 0.00027, 0.00045),  # the measured lab case
                                    ("integrated_full_grid", 33000, 0.0004, 0.0005)])  # not a single cue
    v = ea.shared_cell_verdict(paired)
    assert v == {"no_worse_on_shared_cells": False, "worse_on_shared_cells": ["stereo_uniform"],
                 "compared_on_shared_cells": ["focus_only", "stereo_uniform"]}
    # equal errors are no worse; with the bar at 6000 cells the uniform stereo is not compared
    paired.loc[paired.method == "stereo_uniform", "reference_mean_abs_rel_error"] = 0.00027
    assert ea.shared_cell_verdict(paired)["no_worse_on_shared_cells"] is True
    assert ea.shared_cell_verdict(_paired("integrated", [("stereo_uniform", 5418, 0.0002, 0.0009)]),
                                  min_shared_cells=6000)["compared_on_shared_cells"] == []
    with pytest.raises(ValueError, match="min_shared_cells must be a positive integer"):
        ea.shared_cell_verdict(paired, min_shared_cells=0)
    with pytest.raises(TypeError, match="paired must be the DataFrame of paired_errors"):
        ea.shared_cell_verdict(_table([("focus_only", "focus", 0.3, 0.03, 0.2, 55)]))


def test_the_claim_needs_both_coverage_and_no_worse_shared_errors():
    table = _table([("focus_only_fine", "focus", 0.52, 0.0145, 0.045, 66),
                    ("stereo_uniform", "stereo", 0.057, 0.001, 0.0025, 12),
                    ("integrated_full_grid", "integrated", 0.80, 0.0006, 0.0001, 502)])
    paired = _paired("integrated_full_grid", [("focus_only_fine", 63000, 0.0076, 0.00056),
                                              ("stereo_uniform", 6403, 0.00025, 0.00035)])
    claim = ea.ablation_claim(table, paired, integrated="integrated_full_grid")
    assert claim["beats_every_single_cue_on_coverage"] is True
    assert claim["no_worse_on_shared_cells"] is False and claim["claim_holds"] is False
    assert claim["best_single_cue"] == "focus_only_fine" and claim["best_single_cue_coverage"] == 0.52
    assert claim["shared"]["stereo_uniform"] == {"common_cells": 6403, "mean_abs_rel_error": 0.00025,
                                                 "integrated_mean_abs_rel_error": 0.00035}
    paired.loc[paired.method == "stereo_uniform", "reference_mean_abs_rel_error"] = 0.0002
    assert ea.ablation_claim(table, paired, integrated="integrated_full_grid")["claim_holds"] is True
    lower = table.copy()
    lower.loc[lower.method == "integrated_full_grid", "coverage"] = 0.5
    claim = ea.ablation_claim(lower, paired, integrated="integrated_full_grid")
    assert claim["claim_holds"] is False and claim["not_beaten_on_coverage"] == ["focus_only_fine"]
    with pytest.raises(ValueError, match=r"paired was computed against \['integrated_full_grid'\], not 'integrated'"):
        ea.ablation_claim(table, paired, integrated="integrated")
