"""The seeded-stereo pipeline (vsrlib.observer.estimate.stereo.estimate_local_surface) on rendered scenes.

Step 3 of Abbott & Ahuja (1988): after fixation, vergence zero, a focus depth grid
seeds the stereo matcher. Every assertion compares the patch with the world's ground
truth (vsrlib.evaluate.stereo); the algorithm never sees it.
"""

import dataclasses
import math

import numpy as np
import pytest

from vsrlib.common.head import BASELINE_M
from vsrlib.common.optics import focal_length_px
from vsrlib.observer.estimate import seeds, stereo
from vsrlib.evaluate import stereo as evaluate_stereo
from vsrlib.evaluate.fixation import calibrate_for_fixation
from vsrlib.observer.fixate.fixation import fixate
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import scene_from_dict


@pytest.fixture(scope="session")
def calibration():
    """The observer's focus calibration at 105 and 17.5 mm (quick: three distances)."""
    return calibrate_for_fixation(seed=0, quick=True)


def fixated(scene, calibration, *, seed=1):
    world = VirtualHead(scene, seed=seed)
    record = fixate(world.device, "left_centre", calibration)
    assert record.success, record.reason
    return world, record


# ------------------------------------------------------------------ synthetic scenes
SLANTED_PLANE = {"scene": {"name": "slanted_plane"}, "objects": [
    # 3 m wide, its depth growing by 1.8 m from left to right (31 deg to the image plane)
    {"name": "slanted", "type": "plane", "corner": [-1.5, -1.2, 2.0], "edge_u": [3.0, 0.0, 1.8],
     "edge_v": [0.0, 2.4, 0.0], "texture": {"seed": 21, "mean": 0.5, "contrast": 0.3}}]}

CYLINDER_BEFORE_WALL = {"scene": {"name": "cylinder_before_wall"}, "objects": [
    {"name": "wall", "type": "plane", "corner": [-3.0, -1.5, 3.5], "edge_u": [6.0, 0.0, 0.0],
     "edge_v": [0.0, 3.0, 0.0], "texture": {"seed": 31, "mean": 0.55, "contrast": 0.3}},
    {"name": "cylinder", "type": "cylinder", "center_x": -0.1, "center_z": 2.6, "radius": 0.2,
     "y_min": -0.6, "y_max": 0.6, "texture": {"seed": 32, "mean": 0.5, "contrast": 0.3}}]}


def test_slanted_plane_recovered_from_the_focus_grid(calibration):
    world, record = fixated(scene_from_dict(SLANTED_PLANE), calibration)
    ls = stereo.estimate_local_surface(world.device, calibration, fixation_point_home=record.fixation_point_home,
                                       mode="full_grid")
    # the full-grid mode reads only the left grid, so the right one is not swept
    assert ls.grid_right is None and ls.frames == ls.grid_left.frames + 2
    truth = evaluate_stereo.surface_truth(ls, world)
    # the plane's disparity spans about 20 px: no single window of +-6 px would hold it
    true_d = truth["disparity"][truth["stereo_visible"]]
    assert np.ptp(true_d) > 2 * ls.half_width + 1
    errors = evaluate_stereo.patch_errors(ls, world, truth_maps=truth)
    assert ls.valid[truth["stereo_visible"]].mean() > 0.9
    assert not ls.valid[~truth["stereo_visible"]].any() or ls.valid[~truth["stereo_visible"]].mean() < 0.02
    # measured mean 5.9e-4 and gross 5e-5 over 72 % of the image: bounds a few times those
    assert errors["mean_abs_rel_error"] < 2e-3
    assert errors["gross_error_fraction"] < 5e-4
    # the slant itself: depth against column fitted on the patch matches the truth's
    rows, cols = np.nonzero(ls.valid)
    slope_est = np.polyfit(cols, ls.P_left[..., 2][ls.valid], 1)[0]
    slope_true = np.polyfit(cols, truth["depth"][ls.valid], 1)[0]
    assert slope_est == pytest.approx(slope_true, rel=0.02)


def test_cylinder_in_front_of_a_wall_keeps_its_curvature(calibration):
    world, record = fixated(scene_from_dict(CYLINDER_BEFORE_WALL), calibration)
    ls = stereo.estimate_local_surface(world.device, calibration, fixation_point_home=record.fixation_point_home,
                                       mode="paper")
    truth = evaluate_stereo.surface_truth(ls, world)
    on_cylinder = evaluate_stereo.object_mask(truth, "cylinder")
    # the fixation is on the cylinder, so the paper's rectangle keeps to it
    assert ls.valid[on_cylinder].mean() > 0.6
    assert not (ls.valid & ~on_cylinder).any() or (ls.valid & ~on_cylinder).sum() < 0.01 * ls.valid.sum()
    errors = evaluate_stereo.patch_errors(ls, world, truth_maps=truth)
    # measured mean 9.9e-4 and gross 2.5e-3 over 36 % of the image (the cylinder's share kept above)
    assert errors["mean_abs_rel_error"] < 3e-3
    assert errors["gross_error_fraction"] < 0.008
    fit = evaluate_stereo.barrel_curvature(ls, world, object_name="cylinder", truth_maps=truth)
    # measured radius 0.2013 (0.7 % off), centre 1 mm off: a few times those
    assert fit["estimated"]["radius_m"] == pytest.approx(0.2, rel=0.03)
    assert fit["estimated"]["centre_z_m"] == pytest.approx(2.6, abs=0.005)
    # a flat patch would not fit a line this badly: the curvature is in the data
    assert fit["flat_rms_m"] > 3 * fit["estimated"]["median_abs_residual_m"]


# ------------------------------------------------------------------ the lab scene
@pytest.fixture(scope="module")
def lab_fixation(lab_scene, calibration):
    world = VirtualHead(lab_scene, seed=0)
    record = fixate(world.device, "left_centre", calibration)
    assert record.success, record.reason
    return world, record


@pytest.fixture(scope="module")
def lab_paper(lab_fixation, calibration):
    world, record = lab_fixation
    world.device.set_state(record.final_state)
    ls = stereo.estimate_local_surface(world.device, calibration, fixation_point_home=record.fixation_point_home,
                                       mode="paper")
    return world, ls, evaluate_stereo.surface_truth(ls, world)


def test_paper_mode_on_the_lab_scene(lab_paper):
    world, ls, truth = lab_paper
    # parallel axes at the shortest focal length (Section 6.2)
    assert ls.state.vergence_left == 0.0 and ls.state.vergence_right == 0.0
    assert ls.state.zoom == pytest.approx(0.0175)
    assert ls.frames == ls.grid_left.frames + ls.grid_right.frames + 2
    i0, i1, j0, j1 = ls.seeds.rectangle
    assert i0 <= ls.fixation_cell[0] < i1 and j0 <= ls.fixation_cell[1] < j1
    assert np.allclose(ls.seeds.depth_m[ls.seeds.mask], ls.fixation_depth_m)
    errors = evaluate_stereo.patch_errors(ls, world, truth_maps=truth)
    # measured: 11.9 % of the image kept (the barrel is about 17 %), mean 8.1e-4, no gross error;
    # a floor on what was kept, and an error bound three times the measured one
    assert errors["valid_fraction"] > 0.08
    assert errors["mean_abs_rel_error"] <= 2.4e-3
    assert errors["gross_error_fraction"] <= 1e-3
    # nothing outside the seeded rectangle
    assert not ls.valid[~np.isfinite(ls.prior)].any()


def test_paper_mode_patch_shows_the_barrel_curvature(lab_paper):
    world, ls, truth = lab_paper
    fit = evaluate_stereo.barrel_curvature(ls, world, truth_maps=truth)
    # measured 0.1189 m against 0.12 m (0.9 % off): three times that
    assert fit["estimated"]["radius_m"] == pytest.approx(fit["scene_radius_m"], rel=0.03)
    assert fit["flat_rms_m"] > 5 * fit["estimated"]["median_abs_residual_m"]


def test_frontal_seed_recovers_only_the_box_front(lab_fixation, lab_paper, calibration):
    # Figure 11: a frontal plane at 2.9 m over the whole image, on the same head state.
    world, record = lab_fixation
    world.device.set_state(record.final_state)
    frontal = stereo.estimate_local_surface(world.device, calibration, fixation_point_home=record.fixation_point_home,
                                            mode="frontal", frontal_depth_m=2.9)
    assert frontal.frames == 2 and frontal.grid_left is None
    truth = evaluate_stereo.surface_truth(frontal, world)
    coverage = evaluate_stereo.coverage_by_object(frontal, world, truth_maps=truth)
    visible = evaluate_stereo.coverage_by_object(frontal, world, within="stereo_visible", truth_maps=truth)
    front = evaluate_stereo.coverage_by_object(frontal, world, within="front_facing", truth_maps=truth)
    assert front["box"] >= 0.5
    for name in ("barrel", "rear_wall"):
        assert coverage[name] <= 0.10 and visible[name] <= 0.10, name
    # the integrated seeds do recover the barrel from the same head state
    _, paper, paper_truth = lab_paper
    assert evaluate_stereo.coverage_by_object(paper, world, truth_maps=paper_truth)["barrel"] >= 0.5
    # and reseeding the integrated pair with the frontal plane fails the same way
    again = stereo.reseed(paper, seeds.frontal_seeds(2.9))
    assert again.frames == 0
    again_cov = evaluate_stereo.coverage_by_object(again, world, truth_maps=paper_truth)
    assert again_cov["barrel"] <= 0.10 and again_cov["rear_wall"] <= 0.10
    # why, by construction: the window of a 2.9 m seed (+-6 px, edges rejected) reaches
    # f B / (d0 +- 5 px) only, and no barrel or wall pixel has its true disparity there
    fB = focal_length_px(0.0175) * BASELINE_M
    d0 = round(fB / 2.9)
    near, far = evaluate_stereo.search_depth_range(frontal)
    assert (near, far) == pytest.approx((fB / (d0 + 5), fB / (d0 - 5)), rel=1e-12)
    in_window = evaluate_stereo.window_holds_truth(frontal, world, truth_maps=truth)
    assert in_window["barrel"] == 0.0 and in_window["rear_wall"] == 0.0 and in_window["box"] > 0.5
    unseeded = dataclasses.replace(frontal, prior=np.full_like(frontal.prior, np.nan))
    assert all(math.isnan(v) for v in evaluate_stereo.search_depth_range(unseeded))


# ------------------------------------------------------------------ errors
def test_pipeline_errors(lab_scene, calibration):
    world = VirtualHead(lab_scene, seed=0)
    device = world.device
    with pytest.raises(ValueError, match="mode must be one of"):
        stereo.estimate_local_surface(device, calibration, mode="stereo")
    with pytest.raises(ValueError, match="backend must be one of"):
        stereo.estimate_local_surface(device, calibration, mode="frontal", backend="cuda")
    with pytest.raises(ValueError, match="paper mode needs fixation_point_home"):
        stereo.estimate_local_surface(device, calibration, mode="paper")
    frames = device.frames_grabbed
    with pytest.raises(ValueError, match="behind the left camera"):
        stereo.estimate_local_surface(device, calibration, fixation_point_home=[0.0, 0.0, -2.0])
    with pytest.raises(ValueError, match="projects outside it"):
        stereo.estimate_local_surface(device, calibration, fixation_point_home=[5.0, 0.0, 2.0])
    with pytest.raises(ValueError, match="finite 3-D point"):
        stereo.estimate_local_surface(device, calibration, fixation_point_home=[0.0, math.nan, 2.0])
    with pytest.raises(ValueError, match="frontal_depth_m must be > 0"):
        stereo.estimate_local_surface(device, calibration, mode="frontal", frontal_depth_m=-1.0)
    with pytest.raises(ValueError, match="uniform_disparity_px > 0"):
        stereo.estimate_local_surface(device, calibration, mode="uniform")
    assert device.frames_grabbed == frames  # refused before any frame was grabbed


def test_match_pair_errors():
    image = np.full((64, 96), 128, np.uint8)
    pose = np.eye(4)
    with pytest.raises(ValueError, match="same shape"):
        stereo.match_pair(image, image[:, :90], seeds.frontal_seeds(2.9), zoom_m=0.0175, left_cam2home=pose)
    with pytest.raises(TypeError, match="seeds must be a SeedGrid"):
        stereo.match_pair(image, image, np.ones((10, 10)), zoom_m=0.0175, left_cam2home=pose)
    empty = seeds.SeedGrid(np.full((10, 10), np.nan), np.zeros((10, 10), bool), None, "paper")
    with pytest.raises(ValueError, match="mask is empty"):
        stereo.match_pair(image, image, empty, zoom_m=0.0175, left_cam2home=pose)
    # a seed at 0.3 m asks for 1267 px of disparity in a 96 px wide image
    with pytest.raises(ValueError, match="outside the possible disparity range"):
        stereo.match_pair(image, image, seeds.frontal_seeds(0.3), zoom_m=0.0175, left_cam2home=pose)
    with pytest.raises(TypeError, match="LocalSurface"):
        stereo.reseed("not a surface", seeds.frontal_seeds(2.9))


def test_evaluation_errors(lab_paper):
    world, ls, truth = lab_paper
    with pytest.raises(TypeError, match="VirtualHead or its GroundTruth"):
        evaluate_stereo.surface_truth(ls, object())
    with pytest.raises(ValueError, match="no object named 'drum'"):
        evaluate_stereo.barrel_curvature(ls, world, object_name="drum", truth_maps=truth)
    with pytest.raises(ValueError, match="within must"):
        evaluate_stereo.coverage_by_object(ls, world, within="everywhere", truth_maps=truth)
    with pytest.raises(ValueError, match="at least 3 finite points"):
        evaluate_stereo.fit_circle([0.0, 1.0], [1.0, 0.0])


def test_fit_circle_by_hand():
    angle = np.linspace(-1.0, 1.0, 50)
    x, z = 0.3 + 0.2 * np.cos(angle), 2.0 + 0.2 * np.sin(angle)
    fit = evaluate_stereo.fit_circle(x, z)
    assert fit["radius_m"] == pytest.approx(0.2, abs=1e-9)
    assert (fit["centre_x_m"], fit["centre_z_m"]) == pytest.approx((0.3, 2.0), abs=1e-9)
    assert fit["arc_deg"] == pytest.approx(math.degrees(2.0), rel=1e-6)
    x[:3] += 0.1  # stray points bend the plain fit much more than the robust one
    robust = evaluate_stereo.fit_circle(x, z)["radius_m"]
    plain = evaluate_stereo.fit_circle(x, z, robust_scale_m=None)["radius_m"]
    assert robust == pytest.approx(0.2, rel=0.02)
    assert abs(robust - 0.2) < 0.25 * abs(plain - 0.2)


def test_surface_continuation_maps_the_grazing_table_top(lab_scene, calibration):
    """The continuation of the planes the full grid matched, matched along each plane (an extension,
    Section 4.1.2 criterion 4), against the matching alone on the same view of the lab, with truth."""
    from vsrlib.observer.estimate.merge_filter import reliable_stereo_points

    figures = {}
    for planes in (0, stereo.CONTINUATION_PLANES):
        world = VirtualHead(lab_scene, seed=0)
        ls = stereo.estimate_local_surface(world.device, calibration, mode="full_grid", continuation=planes)
        truth = evaluate_stereo.surface_truth(ls, world)
        keep, _ = reliable_stereo_points(ls)
        rel = np.abs(ls.disparity - truth["disparity"]) / truth["disparity"]
        table = truth["object_id"] == truth["object_names"].index("table")
        good = keep & (rel <= 0.01)
        figures[planes] = {"frames": ls.frames, "good": good.sum(), "table_good": (good & table).sum(),
                           "error": float(np.mean(rel[keep])), "gross": float(np.mean(rel[keep] > 0.05))}
    alone, grown = figures[0], figures[stereo.CONTINUATION_PLANES]
    # measured: pixels kept within 1 % 125 880 -> 146 848, on the table 15 322 -> 26 818, mean error of the
    # kept pixels 9.5e-4 -> 4.8e-4 (matched along a plane, a plane's points sit at one whole disparity: no
    # pixel locking), gross 3.8e-4 -> 7e-6; no frame added
    assert grown["frames"] == alone["frames"]
    assert grown["good"] > 1.08 * alone["good"]
    assert grown["table_good"] > 1.4 * alone["table_good"]
    assert grown["error"] <= 0.75 * alone["error"]
    assert grown["gross"] <= 1e-4


def test_continuation_is_checked(lab_world, calibration):
    with pytest.raises(ValueError, match=r"continuation must be a number of planes 0\.\.16"):
        stereo.estimate_local_surface(lab_world.device, calibration, mode="full_grid", continuation=True)
    with pytest.raises(ValueError, match=r"continuation must be a number of planes 0\.\.16"):
        stereo.estimate_local_surface(lab_world.device, calibration, mode="full_grid", continuation=17)
