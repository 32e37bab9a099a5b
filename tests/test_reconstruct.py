"""The active reconstruction loop (vsrlib.observer.loop) against ground truth.

The lab runs are short (two fixations, the paper's first two: the barrel after an
occlusion found by focus, then the wall after an occlusion found from the map before the
right camera is focused); a wall-only scene checks the loop where nothing occludes.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vsrlib import evaluate
from vsrlib.observer import loop as rc
from vsrlib.observer.estimate import merge_filter as mf
from vsrlib.observer.select.map_check import map_occlusion_check
from vsrlib.observer.select.targets import TargetWeights
from vsrlib.observer.cues.vergence import optic_point
from vsrlib.common.head import HeadState, camera2home
from vsrlib.observer.cues.matching.triangulate import disparity_to_points
from vsrlib.common.optics import PRINCIPAL_POINT, focal_length_px
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import scene_from_dict
from vsrlib.observer.estimate.seeds import SeedGrid
from vsrlib.observer.estimate.stereo import LocalSurface
from vsrlib.observer.map.io import load_map
from vsrlib.observer.map.patch import patch_from_camera_points
from vsrlib.observer.map.surface_map import SurfaceMap

LAB_SEED = 3


@pytest.fixture(scope="module")
def calibration():
    return evaluate.calibrate_for_fixation(seed=5, quick=False)


@pytest.fixture(scope="module")
def lab_run(lab_scene, calibration):
    """Two fixations of the paper's order on the lab scene."""
    world = VirtualHead(lab_scene, seed=LAB_SEED)
    run = rc.reconstruct(world.device, calibration, fixations=2, mode="paper", progress=False)
    return world, run


# ----------------------------------------------------------------- the paper's order
def test_log_has_one_row_per_fixation_with_every_column(lab_run):
    _, run = lab_run
    assert list(run.log.columns) == list(rc.LOG_COLUMNS)
    assert list(run.log["fixation"]) == [1, 2]
    assert run.log["success"].all()
    assert list(run.occlusions.columns) == list(rc.OCCLUSION_COLUMNS)
    assert len(run.maps) == len(run.records) == len(run.surfaces) == 2
    # the three terms of f are logged for the selected target and add up to f
    second = run.log.iloc[1]
    assert math.isclose(second.term_range + second.term_current + second.term_first, second.f, rel_tol=1e-9)
    assert second.target_source == "border" and second.patch_points > 0 and second.frames > 0
    # criterion 8 is logged beside f: the score ranked by is f + k4 (1 - U)
    assert 0.0 <= second.unmapped_fraction <= 1.0
    assert math.isclose(second.score, second.f + second.term_unmapped, rel_tol=1e-9)
    assert math.isclose(second.term_unmapped, run.parameters["k4"] * (1 - second.unmapped_fraction),
                        rel_tol=1e-9, abs_tol=1e-12)
    # a fixation is unproductive exactly when it added fewer than min_new_cells cells
    assert list(run.log["unproductive"][1:]) == list(run.log["cells_new"][1:] < run.parameters["min_new_cells"])
    assert run.parameters["step_rad"] == rc.DEFAULT_STEPS_RAD["paper"]


def test_first_fixation_is_the_barrel_after_an_occlusion_found_by_focus(lab_run):
    world, run = lab_run
    first = run.log.iloc[0]
    assert first.target_source == "left_centre"
    assert first.occlusion_detected_by == "focus"
    occ = run.occlusions[run.occlusions.fixation == 1]
    assert list(occ.how) == ["focus"] and list(occ.blocked_side) == ["right"]
    # truth: the first target (the wall point at the left image centre) is hidden from the
    # right camera, and the fixation landed on the barrel
    hit = evaluate.fixation_range_errors(world, run.records[0])
    assert hit["object_left"] == hit["object_right"] == "barrel"
    np.testing.assert_allclose(run.first_fixation_home, run.records[0].fixation_point_home)


def test_second_fixation_story_occlusion_detected_from_the_map(lab_run):
    """Section 6.3: the left camera's point is hidden from the right camera; the map says so
    before the right camera is focused, and the system rotates on to fixate the wall."""
    world, run = lab_run
    second = run.log.iloc[1]
    assert "map" in second.occlusion_detected_by and second.occlusions_map >= 1
    assert run.occlusion_predicted_from_map
    blocked = [c for c in run.map_checks[1] if c.blocked]
    assert blocked and not run.map_checks[1][-1].blocked
    for check in blocked:
        # truth: the point the map said was hidden is hidden from that camera
        origin = optic_point(check.state, check.blocked_side)
        assert evaluate.line_of_sight_blocked(world, origin, check.occluded_point_home)
        # the map's blocker is the barrel (the first patch), nearer than the occluded point
        assert np.linalg.norm(check.blocking_point_home) < np.linalg.norm(check.occluded_point_home) - 0.5
    # the retry stepped further past the border, outward (left) from the barrel
    assert second.step_deg > 1.0
    assert second.fixation_azimuth_deg < run.log.iloc[0].fixation_azimuth_deg - 1.0
    hit = evaluate.fixation_range_errors(world, run.records[1])
    assert hit["object_left"] == hit["object_right"] == "rear_wall"


def test_maps_are_copies_that_grow_and_are_accurate(lab_run):
    world, run = lab_run
    m1, m2 = run.maps
    assert 0 < m1.n_mapped < m2.n_mapped
    assert m2.mapped[m1.mapped].all()
    assert run.log.iloc[1].cells_new == m2.n_mapped - m1.n_mapped
    e = evaluate.depth_errors(m2, world.truth)
    # measured: mean 4.8e-4 and no gross error over 12.7 % of the field (3.9 % after the first);
    # the error three times that, and a floor on what was mapped, so that a merge filter keeping
    # half as much cannot pass with a better error
    assert e["mean_abs_rel_error"] <= 1.5e-3
    assert e["gross_error_fraction"] <= 1e-3
    assert evaluate.mapped_fraction(m2, world.truth) >= 0.09
    assert e["per_object"]["barrel"]["n"] > 3000 and e["per_object"]["rear_wall"]["n"] > 7000
    assert evaluate.coverage(m2, world.truth) > evaluate.coverage(m1, world.truth)


def test_figure3_view_finds_the_occlusion_beside_the_barrel(lab_run):
    """The map (barrel + wall) projected on the first pair's image planes: the wall strip
    hidden from the right camera is predicted from the left image (Figure 3)."""
    world, run = lab_run
    view = run.occlusion_view(0)
    pred = view["prediction"]
    assert pred.hidden_from_right.any()
    assert pred.occluded.any()
    # truth: most left-image pixels predicted hidden from the right camera are hidden from it
    # (the rest is wall beside the strip that the patches' margins left unmapped)
    state = run.surfaces[0].state
    right = optic_point(state, "right")
    P = world.truth.points_home("left", state)
    rows, cols = np.nonzero(pred.pixel_mask("left"))
    pick = np.arange(0, rows.size, max(1, rows.size // 200))
    hidden = [evaluate.line_of_sight_blocked(world, right, P[r, c]) for r, c in zip(rows[pick], cols[pick])]
    assert np.mean(hidden) >= 0.6
    # and the right image shows no region hidden from the left camera there (nothing occludes
    # the wall from the left camera on the barrel's left side)
    assert pred.hidden_from_left.sum() < 0.2 * pred.hidden_from_right.sum()


def test_save_writes_map_and_logs(lab_run, tmp_path):
    _, run = lab_run
    written = run.save(tmp_path)
    assert {"surface_map.npz", "surface_map.ply", "fixation_log.csv", "occlusion_log.csv", "timings.csv",
            "map_after_fixation_1.npz", "map_after_fixation_2.npz"} <= set(written)
    loaded = load_map(tmp_path / "surface_map.npz")
    np.testing.assert_array_equal(loaded.mapped, run.map.mapped)
    import pandas as pd
    log = pd.read_csv(tmp_path / "fixation_log.csv")
    # the log's bytes do not depend on the run: the seconds are in timings.csv
    assert list(log.columns) == [c for c in rc.LOG_COLUMNS if c != "seconds"] and len(log) == 2
    timings = pd.read_csv(tmp_path / "timings.csv")
    assert list(timings.columns) == ["fixation", "seconds"]
    np.testing.assert_allclose(timings["seconds"], run.log["seconds"], rtol=1e-5)


def test_same_seed_same_result(lab_scene, calibration, lab_run):
    world = VirtualHead(lab_scene, seed=LAB_SEED)
    again = rc.reconstruct(world.device, calibration, fixations=1, progress=False)
    np.testing.assert_array_equal(again.maps[0].point_grid(), lab_run[1].maps[0].point_grid())
    assert again.log.drop(columns="seconds").iloc[0].equals(lab_run[1].log.drop(columns="seconds").iloc[0])


# -------------------------------------------------------------- nothing to occlude
def test_wall_only_scene_grows_outward_without_occlusions(calibration):
    data = {"scene": {"name": "wall only"},
            "objects": [{"name": "rear_wall", "type": "plane", "corner": [-3.0, -1.5, 3.0],
                         "edge_u": [6.0, 0.0, 0.0], "edge_v": [0.0, 2.5, 0.0],
                         "texture": {"seed": 3, "mean": 0.5, "contrast": 0.3}}]}
    world = VirtualHead(scene_from_dict(data), seed=1)
    run = rc.reconstruct(world.device, calibration, fixations=2, mode="full_grid", progress=False)
    assert run.log["success"].all() and len(run.occlusions) == 0
    assert run.log["occlusion_detected_by"].tolist() == ["", ""]
    second = run.log.iloc[1]
    # the target lay just past the first map's border, unmapped before, mapped after
    az, el = math.radians(second.target_azimuth_deg), math.radians(second.target_elevation_deg)
    assert not run.maps[0].is_mapped(az, el) and run.maps[1].is_mapped(az, el)
    assert run.maps[1].n_mapped > 1.2 * run.maps[0].n_mapped
    e = evaluate.depth_errors(run.map, world.truth)
    assert e["mean_abs_rel_error"] < 0.002 and e["gross_error_fraction"] < 0.001


# ----------------------------------------------------------- the map check alone
class _SideRecorder:
    """A device proxy that records which camera each frame is grabbed from."""

    def __init__(self, device):
        self._device = device
        self.sides = []

    def __getattr__(self, name):
        return getattr(self._device, name)

    def grab(self, side, window=None):
        self.sides.append(side)
        return self._device.grab(side, window)

    def grab_pair(self, window=None):
        return self.grab("left", window), self.grab("right", window)


def _barrel_map(world):
    """A map holding the true barrel surface the left camera sees at pan 0 (test-only, from truth)."""
    from vsrlib.observer.map.patch import SurfacePatch

    state = HeadState()
    P = world.truth.points_home("left", state)
    ids = world.truth.maps("left", state)["object_id"]
    pts = P[ids == world.truth.scene.object_index("barrel")]
    m = SurfaceMap()
    m.add_patch(SurfacePatch(pts, np.ones(len(pts)), 0, "stereo", camera2home(state, "left"),
                             camera2home(state, "right"), 0.0175))
    return m


def test_map_check_finds_the_hidden_wall_point_before_the_right_camera_grabs(lab_scene, calibration):
    world = VirtualHead(lab_scene, seed=2)
    device = _SideRecorder(world.device)
    m = _barrel_map(world)
    # aim just left of the barrel, at the barrel's range: the left camera sees the wall behind
    target = np.array([-0.16, 0.0, 2.62])
    check = map_occlusion_check(device, calibration, m, target, clearance=0.0)
    assert check.blocked and check.blocked_side == "right"
    assert set(device.sides) == {"left"}          # decided before the right camera was focused
    assert check.left_range_m > 3.0               # the wall, seen by the left camera
    origin = optic_point(check.state, "right")
    assert evaluate.line_of_sight_blocked(world, origin, check.seen_point_home)
    # an empty map predicts nothing
    assert not map_occlusion_check(world.device, calibration, SurfaceMap(), target).blocked


# ------------------------------------------------------------------ the stereo filter
def _synthetic_surface(disparity, valid, prior=None, images=None):
    h, w = disparity.shape
    f = focal_length_px(0.0175)
    P = disparity_to_points(np.where(valid, disparity, np.nan).astype(np.float32), focal_px=f, baseline_m=0.28,
                            principal_point=PRINCIPAL_POINT)
    state = HeadState()
    prior = np.where(np.isfinite(disparity), disparity, np.nan) if prior is None else prior
    seeds = SeedGrid(np.ones((1, 1)), np.ones((1, 1), bool), None, "full_grid")
    left, right = images if images is not None else (np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8))
    return LocalSurface(disparity.astype(np.float32), valid, P, P, prior, seeds, None, None, None,
                        left, right, camera2home(state, "left"), state, 0)


def _reliable(local_surface, **options):
    """The merge filter with these options (the rest default)."""
    return mf.reliable_stereo_points(local_surface, options=mf.MergeFilterOptions(**options))


def test_reliable_points_drop_pixels_near_disparity_jumps_and_holes():
    d = np.full((60, 80), 120.0)
    d[:, 40:] = 150.0                              # a depth edge at column 40
    valid = np.ones(d.shape, bool)
    valid[10:14, 10:14] = False                    # a hole
    s = _synthetic_surface(d, valid)
    keep, conf = _reliable(s, edge_margin_px=3, disparity_jump_px=1.5, max_hole_px=0)
    assert not keep[:, 36:44].any() and keep[:, 20:30][30:].all()
    assert not keep[9:15, 9:15].any() and not keep[11, 7] and keep[11, 6] and keep[30, 5]
    # by default a hole inside one flat surface is a pinhole: only the hole itself goes
    keep_default, _ = _reliable(s, edge_margin_px=3)
    assert keep_default[11, 9] and keep_default[11, 14] and not keep_default[11, 11]
    assert np.all((conf >= 0) & (conf <= 1)) and np.all(conf[~keep] == 0)
    # a smooth slope below the jump threshold is kept (a slanted surface, e.g. the table top)
    slope = np.tile(100.0 + 0.9 * np.arange(60)[:, None], (1, 80))
    keep_slope, _ = _reliable(_synthetic_surface(slope, np.ones(slope.shape, bool)),
                              edge_margin_px=3, disparity_jump_px=1.5)
    assert keep_slope[3:-3, 3:-3].all()
    keep_all, _ = _reliable(s, edge_margin_px=0)
    np.testing.assert_array_equal(keep_all, valid)
    with pytest.raises(ValueError, match="edge_margin_px must be >= 0 and <= 100"):
        _reliable(s, edge_margin_px=-1)
    with pytest.raises(TypeError, match="local_surface must be a vsrlib.observer.estimate.stereo.LocalSurface"):
        mf.reliable_stereo_points(d)


def test_reliable_points_keep_a_steep_noisy_slope_with_pinholes():
    rng = np.random.default_rng(3)
    rows = np.arange(80)[:, None]
    slope = np.tile(100.0 + 0.9 * rows, (1, 90)) + rng.normal(0, 0.3, (80, 90))   # the table top
    valid = np.ones(slope.shape, bool)
    for r, c in rng.integers(8, 72, size=(60, 2)):                                    # scattered pinholes
        valid[r:r + 2, c:c + 2] = False
    s = _synthetic_surface(np.where(valid, slope, np.nan), valid)
    keep, _ = _reliable(s, max_local_cost_ratio=None)
    inner = (slice(8, -8), slice(8, -8))
    assert keep[inner].sum() >= 0.95 * valid[inner].sum()
    # with every hole an edge, the 6 px margins round them erase most of the surface
    strict, _ = _reliable(s, max_hole_px=0, max_local_cost_ratio=None)
    assert strict[inner].sum() < 0.4 * valid[inner].sum()
    # a jump onto another surface is still an edge, however steep the slope
    stepped = np.where(np.arange(90)[None, :] < 45, slope, slope + 20.0)
    keep_step, _ = _reliable(_synthetic_surface(stepped, np.ones(slope.shape, bool)),
                             max_local_cost_ratio=None)
    assert not keep_step[:, 39:51].any() and keep_step[20:60, 10:30].all()


def test_a_hole_between_two_surfaces_is_not_a_pinhole():
    d = np.full((60, 80), 120.0)
    d[:, 40:] = 150.0
    hole = np.zeros(d.shape, bool)
    hole[28:32, 38:42] = True                                 # a 16 px hole across a depth edge
    valid = ~hole
    s = _synthetic_surface(np.where(valid, d, np.nan), valid)
    keep, _ = _reliable(s, edge_margin_px=3, max_local_cost_ratio=None)
    assert not keep[28:32, 35:45].any() and keep[28:32, 30].all()   # the margin round the hole applies
    # the same hole inside one plane is a pinhole: nothing round it is dropped
    flat = np.where(valid, 120.0, np.nan)
    keep_flat, _ = _reliable(_synthetic_surface(flat, valid), edge_margin_px=3,
                             max_local_cost_ratio=None)
    np.testing.assert_array_equal(keep_flat[5:-5, 5:-5], valid[5:-5, 5:-5])


def test_wide_margin_along_rows_next_to_a_region_searched_in_vain():
    d = np.full((80, 120), 140.0)
    valid = np.ones(d.shape, bool)
    valid[:, 80:] = False                         # searched (prior everywhere) but no disparity
    s = _synthetic_surface(np.where(valid, d, np.nan), valid, prior=np.full(d.shape, 140.0))
    keep, _ = _reliable(s, edge_margin_px=6, failed_margin_px=14, max_local_cost_ratio=None)
    assert not keep[:, 80 - 14:80].any() and keep[20:60, 50:80 - 15].all()
    # not searched there (no prior): the ordinary 6 px margin
    prior = np.where(valid, 140.0, np.nan)
    keep_plain, _ = _reliable(_synthetic_surface(np.where(valid, d, np.nan), valid, prior=prior),
                              edge_margin_px=6, failed_margin_px=14, max_local_cost_ratio=None)
    assert keep_plain[20:60, 80 - 13:80 - 7].all() and not keep_plain[:, 80 - 6:80].any()
    with pytest.raises(ValueError, match="failed_margin_px must be >= 0 and <= 100"):
        _reliable(s, failed_margin_px=-1)
    with pytest.raises(ValueError, match="max_local_cost_ratio must be > 0"):
        _reliable(s, max_local_cost_ratio=0.0)


def test_local_cost_test_drops_a_surface_matched_at_the_wrong_disparity():
    import cv2
    rng = np.random.default_rng(5)
    texture = cv2.GaussianBlur(rng.normal(size=(70, 200)).astype(np.float32), (0, 0), 1.2)
    texture = np.clip(128 + 40 * texture / texture.std(), 0, 255)
    true_d = 30
    right = texture[:, 60:].astype(np.uint8)
    left = texture[:, 60 - true_d:200 - true_d].astype(np.uint8)      # left (r, c) = right (r, c - 30)
    shape = left.shape
    valid = np.ones(shape, bool)
    right_d = _synthetic_surface(np.full(shape, float(true_d)), valid, images=(left, right))
    wrong_d = _synthetic_surface(np.full(shape, float(true_d + 12)), valid, images=(left, right))
    inner = (slice(10, -10), slice(60, -10))
    keep_right, _ = _reliable(right_d)
    keep_wrong, _ = _reliable(wrong_d)
    assert keep_right[inner].mean() > 0.95
    assert keep_wrong[inner].mean() < 0.05
    keep_off, _ = _reliable(wrong_d, max_local_cost_ratio=None)
    assert keep_off[inner].all()


def test_searched_cells_are_those_matched_in_vain():
    d = np.full((64, 160), 100.0)
    valid = np.zeros(d.shape, bool)
    valid[:, 130:] = True          # columns 106..129 were searched (window inside the right image) in vain
    s = _synthetic_surface(d, valid)
    keep, _ = _reliable(s, edge_margin_px=0)
    m = SurfaceMap()
    searched = mf.searched_without_estimate(s, keep, m, half_width=6)
    assert searched.any()
    # the searched-in-vain directions lie left of the kept ones, never on them
    patch = patch_from_camera_points(s.P_left, keep.astype(float), s.left_cam2home, camera2home(s.state, "right"),
                                     zoom_m=0.0175, fixation=0)
    m.add_patch(patch)
    assert not (searched & m.mapped).any()
    cols_searched = np.nonzero(searched)[1]
    cols_mapped = np.nonzero(m.mapped)[1]
    assert cols_searched.max() <= cols_mapped.min() + 1
    # 24 px searched in vain at 1358 px/rad: about 1 deg of azimuth, ten 0.1 deg cells
    assert 8 <= np.ptp(cols_searched) + 1 <= 12


def test_field_mapped_fraction():
    m = SurfaceMap(azimuth_range=(-0.1, 0.1), elevation_range=(-0.1, 0.1), resolution=0.01)
    assert rc.field_mapped_fraction(m, (-0.1, 0.1, -0.1, 0.1)) == 0.0
    m._weight[:, : m.shape[1] // 2] = 1.0       # half the grid holds an estimate
    assert math.isclose(rc.field_mapped_fraction(m, (-0.1, 0.1, -0.1, 0.1)), 0.5)


# --------------------------------------------------------------------- bad input
def test_reconstruct_rejects_bad_options_before_moving(lab_scene, calibration):
    world = VirtualHead(lab_scene, seed=0)
    dev = world.device
    cases = [({"fixations": 0}, ValueError, "fixations must be >= 1 and <= 1000"),
             ({"fixations": 2.5}, TypeError, "fixations must be an integer"),
             ({"mode": "frontal"}, ValueError, r"mode must be one of \('paper', 'full_grid'\)"),
             ({"field": (-30, 30, -10, 10)}, ValueError, "angles are in radians"),
             ({"start": "centre"}, ValueError, "start must be 'left_centre' or a 3-D point"),
             ({"stereo_options": {"mode": "paper"}}, ValueError, "stereo_options must not set 'mode'"),
             ({"surface_map": "map"}, TypeError, "surface_map must be a SurfaceMap"),
             ({"weights": {"k1": 1.0}}, TypeError,
              "weights must be a vsrlib.observer.select.targets.TargetWeights or None, got dict"),
             ({"selection": 0.1}, TypeError, "selection must be a vsrlib.observer.loop.SelectionOptions or None"),
             ({"merge_filter": {"max_hole_px": 1}}, TypeError,
              "merge_filter must be a vsrlib.observer.estimate.merge_filter.MergeFilterOptions or None")]
    for kwargs, error, match in cases:
        with pytest.raises(error, match=match):
            rc.reconstruct(dev, calibration, progress=False, **kwargs)
    with pytest.raises(TypeError, match="calibration must be a vsrlib.observer.cues.calibration.LensCalibration"):
        rc.reconstruct(dev, "calibration.json", progress=False)
    assert dev.frames_grabbed == 0 and dev.state == HeadState()


def test_option_dataclasses_check_their_values_when_made():
    cases = [(TargetWeights, {"k1": 0, "k2": 0, "k3": 0}, ValueError, "k1, k2 and k3 are all zero"),
             (TargetWeights, {"k1": -1}, ValueError, "k1 must be >= 0"),
             (TargetWeights, {"k4": -1}, ValueError, "k4 must be >= 0"),
             (rc.SelectionOptions, {"step": 0.0}, ValueError, "step must be > 0"),
             (rc.SelectionOptions, {"min_new_cells": -5}, ValueError, "min_new_cells must be >= 0"),
             (rc.SelectionOptions, {"unproductive_radius": -0.1}, ValueError, "unproductive_radius must be >= 0"),
             (rc.SelectionOptions, {"unmapped_per": "cells"}, ValueError, "unmapped_per must be 'field' or 'view'"),
             (rc.SelectionOptions, {"max_fixation_retries": -1}, ValueError, "max_fixation_retries must be >= 0"),
             (rc.SelectionOptions, {"complete_fraction": 0.0}, ValueError, "complete_fraction must be > 0"),
             (mf.MergeFilterOptions, {"max_hole_px": -1}, ValueError, "max_hole_px must be >= 0"),
             (mf.MergeFilterOptions, {"failed_margin_px": 1.5}, TypeError, "failed_margin_px must be an integer")]
    for kind, kwargs, error, match in cases:
        with pytest.raises(error, match=match):
            kind(**kwargs)
    with pytest.raises(dataclasses.FrozenInstanceError):
        TargetWeights().k1 = 2.0


def test_selection_defaults_resolve_by_mode():
    for mode in rc.MODES:
        resolved = rc.SelectionOptions().for_mode(mode)
        assert resolved.step == rc.DEFAULT_STEPS_RAD[mode]
        assert resolved.unmapped_per == rc.DEFAULT_UNMAPPED_PER[mode]
        assert resolved.unproductive_radius == rc.DEFAULT_UNPRODUCTIVE_RADIUS_RAD
        # what is given is kept
        given = rc.SelectionOptions(step=0.05, unmapped_per="field").for_mode(mode)
        assert (given.step, given.unmapped_per) == (0.05, "field")
    assert rc.DEFAULT_STEPS_RAD["paper"] != rc.DEFAULT_STEPS_RAD["full_grid"]
    with pytest.raises(ValueError, match="mode must be one of"):
        rc.SelectionOptions().for_mode("frontal")


# ------------------------------------------- the evaluation of a run, and its coverage
def test_run_metrics_state_what_their_errors_were_measured_over(lab_run):
    from vsrlib.evaluate.reconstruction import evaluate_reconstruction, reconstruction_metrics

    world, run = lab_run
    table = evaluate_reconstruction(world, run)
    m = reconstruction_metrics(world, run, table=table)
    # every covered direction is a mapped one; the share mapped grows with the fixations
    assert list(table["mapped_fraction"]) == m["mapped_fraction_by_fixation"]
    assert all(c <= f + 1e-12 for c, f in zip(m["coverage_by_fixation"], m["mapped_fraction_by_fixation"]))
    assert m["mapped_fraction_by_fixation"][0] < m["mapped_fraction"] == m["mapped_fraction_by_fixation"][-1]
    assert m["mapped_fraction"] == pytest.approx(evaluate.mapped_fraction(run.map, world.truth), abs=1e-12)
    # the errors over the field are those of the map's cells in the field
    field = evaluate.depth_errors(run.map, world.truth, field=run.parameters["field_rad"])
    assert m["field_mean_abs_rel_error"] == field["mean_abs_rel_error"] <= 0.0015
    # the map's occlusions are checked against the truth's line of sight, not taken from the observer
    assert m["map_occlusions_checked"] == m["map_occlusions_true"] >= 1 and m["map_occlusions_confirmed"] == 1.0


def test_merging_again_with_the_run_filter_gives_back_the_run_map(lab_run):
    from vsrlib.evaluate.precision import filter_options_at, map_precision_coverage, patch_precision_coverage

    world, run = lab_run
    assert filter_options_at(1.0) == mf.MergeFilterOptions()
    curve = map_precision_coverage(run, world, strictness=(0.0, 1.0, 3.0))
    assert curve["kept_fraction"][1] == pytest.approx(evaluate.mapped_fraction(run.map, world.truth), abs=1e-12)
    assert curve["coverage"][1] == pytest.approx(evaluate.coverage(run.map, world.truth), abs=1e-12)
    # stricter keeps less; no filter keeps more and lets gross errors in
    assert curve["kept_fraction"][0] > curve["kept_fraction"][1] > curve["kept_fraction"][2]
    assert curve["gross_error_fraction"][0] > curve["gross_error_fraction"][1]
    patch = patch_precision_coverage(run.surfaces[0], world, strictness=(0.0, 1.0))
    keep, _ = mf.reliable_stereo_points(run.surfaces[0])
    assert patch["kept_fraction"][1] == pytest.approx(keep.mean(), abs=1e-12)
    assert patch["kept_fraction"][0] == pytest.approx(run.surfaces[0].valid.mean(), abs=1e-12)
    assert patch["mean_abs_rel_error"][1] < patch["mean_abs_rel_error"][0]
    with pytest.raises(ValueError, match="strictness must be >= 0.0 and <= 7.0, got -1"):
        filter_options_at(-1)


def test_a_failed_fixation_leaves_the_failed_radius_and_an_unproductive_one_the_wide_one():
    """leave_tried_directions: the default treats a failure as unproductive (the radius the sweep's rows
    ran with); failed_radius narrows it for failures only, never for a fixation that mapped too little."""
    from types import SimpleNamespace

    from vsrlib.observer.map.surface_map import SurfaceMap
    from vsrlib.observer.select.targets import TargetChoice

    def excluded_after(selection, *, failed, registered=False):
        surface_map = SurfaceMap()
        state = rc.ScanState(surface_map=surface_map, searched=np.zeros(surface_map.shape, bool), stereo_f_number=2.8)
        target, border = np.array([1.0, 0.0, 3.0]), np.array([0.8, 0.0, 3.0])
        step = rc.FixationStep(k=2, row={"cells_new": 0 if failed else 10}, t0=0.0, frames0=0,
                               choice=TargetChoice(found=True, reason="", target_home=target,
                                                   border_point_home=border))
        step.record = None if failed else SimpleNamespace(success=True, fixation_point_home=target, ncc=object())
        if failed and registered:    # focus and vergence agreed, the registration then failed
            step.record = SimpleNamespace(success=False, fixation_point_home=target, ncc=object())
        elif failed:                 # focus failed: no registration was run
            step.record = SimpleNamespace(success=False, fixation_point_home=None, ncc=None)
        rc.leave_tried_directions(SimpleNamespace(selection=selection), state, step)
        return step.row.get("unproductive", False), sorted(set(np.round(state.excluded_radii, 6)))

    wide, tried = rc.DEFAULT_UNPRODUCTIVE_RADIUS_RAD, rc.SelectionOptions().exclude_radius
    assert excluded_after(rc.SelectionOptions(), failed=True) == (True, [round(tried, 6), round(wide, 6)])
    retry = rc.SelectionOptions(failed_radius=tried)
    assert excluded_after(retry, failed=True) == (True, [round(tried, 6)])
    assert excluded_after(retry, failed=False) == (True, [round(tried, 6), round(wide, 6)])
    assert excluded_after(retry, failed=True, registered=True) == (True, [round(tried, 6)])
    # reason-aware: only a failed registration leaves the tried directions alone; a focus failure
    # (a blank surface, one nearer than the lens focuses) leaves its neighbourhood as before
    by_cause = rc.SelectionOptions().retrying_after_failure("registration")
    assert (by_cause.failed_radius, by_cause.failed_causes) == (tried, "registration")
    assert excluded_after(by_cause, failed=True, registered=True) == (True, [round(tried, 6)])
    assert excluded_after(by_cause, failed=True) == (True, [round(tried, 6), round(wide, 6)])
    assert excluded_after(by_cause, failed=False) == (True, [round(tried, 6), round(wide, 6)])
    with pytest.raises(ValueError, match="failed_radius must be >= 0.0 and <= 0.785"):
        rc.SelectionOptions(failed_radius=1.0)
    with pytest.raises(ValueError, match=r"failed_causes must be one of \('any', 'registration'\), got 'focus'"):
        rc.SelectionOptions(failed_causes="focus")
