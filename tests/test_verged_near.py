"""Verged stereo at a near fixation (``estimate_local_surface(verge_below_overlap=...)``, the
sweep's ``stereo = "verged_near"``), against ground truth: a textured plane's true depth.

The reset (parallel) pair shares ``W - f B / Z`` of its columns at depth ``Z``: 37 of 512 at
0.8 m. The verged pair, rectified onto images wide enough for both cameras' views, has the
whole fixated plane in both. Measured when written (noise 1, seed 0, the frontal seeding at the
fixation depth and the planes' continuation, so that only the pair differs): at 0.8 m the verged
pair puts 124 000 pixels within 1 % of the true depth, the reset pair 18 000 (37 columns of 512
rows); at 2.5 m the option leaves the reset pair. (The frontal seeds lie at the fixation depth
along the verged camera's own axis, a plane turned 10 deg from the wall, so the seeded matching
holds the wall's middle only, and the continuation carries it on.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vsrlib.common.head import BASELINE_M, HeadState, camera2home, command
from vsrlib.common.optics import SENSOR_PX, focal_length_px, pixel_directions, project
from vsrlib.common.transforms import invert_transform, transform_points
from vsrlib.evaluate import stereo as evaluate_stereo
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.observer.cues.vergence import aim_at
from vsrlib.observer.estimate.continuation import CONTINUATION_PLANES
from vsrlib.observer.estimate.merge_filter import MergeFilterOptions, reliable_stereo_points
from vsrlib.observer.estimate.stereo import NEAR_OVERLAP, estimate_local_surface, reset_overlap
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import scene_from_dict

CALIBRATION = Path(__file__).resolve().parents[1] / "results" / "02_focus_search" / "focus_calibration.json"
ZOOM = 0.0175


def wall(z):
    return scene_from_dict({"scene": {"name": "near wall"}, "objects": [
        {"name": "wall", "type": "plane", "corner": [-3.0, -2.0, z], "edge_u": [6.0, 0.0, 0.0],
         "edge_v": [0.0, 4.0, 0.0], "texture": {"seed": 31, "contrast": 0.3}}]})


# ------------------------------------------------------------------ reset_overlap
@pytest.mark.parametrize("z", [0.8, 1.48, 2.5, 6.0])
def test_reset_overlap_is_the_share_of_columns_both_cameras_see(z):
    """Against the geometry: the left image's columns whose point at depth z projects into the right image."""
    reset = command(HeadState(), pan=0.2, tilt=0.05, zoom=ZOOM)
    left2home, right2home = camera2home(reset, "left"), camera2home(reset, "right")
    cols = np.arange(SENSOR_PX)
    P_left = pixel_directions(ZOOM, np.full(SENSOR_PX, 255.5), cols) * z
    col_right = project(transform_points(invert_transform(right2home), transform_points(left2home, P_left)), ZOOM)[:, 1]
    shared = np.mean((col_right >= -0.5) & (col_right < SENSOR_PX - 0.5))
    overlap = reset_overlap(reset, transform_points(left2home, [0.0, 0.0, z]), zoom_m=ZOOM)
    assert overlap == pytest.approx(shared, abs=1.5 / SENSOR_PX)
    assert overlap == pytest.approx(1 - focal_length_px(ZOOM) * BASELINE_M / (z * SENSOR_PX), abs=1e-12)


def test_reset_overlap_behind_the_camera_and_bad_input():
    state = HeadState()
    assert reset_overlap(state, [0.0, 0.0, -1.0]) == -np.inf
    with pytest.raises(ValueError, match="fixation_point_home"):
        reset_overlap(state, [0.0, 1.0])


# ------------------------------------------------------------------ the pair at a near and a far plane
def _fixated_surface(z, *, verge_below_overlap, vergence_reset=True):
    """The head aimed at a plane z m ahead (lenses at 17.5 mm), then step 3 in the frontal mode at z."""
    calibration = LensCalibration.load(CALIBRATION)
    world = VirtualHead(wall(z), seed=0, noise_sigma=1.0)
    target = np.array([0.0, 0.0, z])
    world.device.move(zoom=ZOOM, **aim_at(target).command())
    surface = estimate_local_surface(world.device, calibration, fixation_point_home=target, mode="frontal",
                                     frontal_depth_m=z, verge_below_overlap=verge_below_overlap,
                                     vergence_reset=vergence_reset, continuation=CONTINUATION_PLANES)
    return world, surface


def _within_one_percent(world, surface) -> np.ndarray:
    depth = evaluate_stereo.surface_truth(surface, world)["depth"]
    with np.errstate(invalid="ignore"):
        return surface.valid & (np.abs(surface.P_left[..., 2] - depth) <= 0.01 * depth)


@pytest.fixture(scope="module")
def near_pairs():
    return {name: _fixated_surface(0.8, verge_below_overlap=overlap) for name, overlap in
            (("reset", 0.0), ("verged_near", NEAR_OVERLAP))}


def test_at_a_near_plane_the_verged_pair_is_matched_and_sees_the_plane(near_pairs):
    (world, reset), (_, verged) = near_pairs["reset"], near_pairs["verged_near"]
    assert reset.rectification is None and verged.rectification is not None
    assert verged.state.vergence_left > 0.15               # the fixation's vergence: atan(0.14 / 0.8)
    correct = {name: int(_within_one_percent(w, s).sum()) for name, (w, s) in near_pairs.items()}
    # measured 124 115 against 18 253 pixels: the reset pair shares 37 of its 512 columns at 0.8 m
    assert correct["verged_near"] >= 5 * correct["reset"] and correct["verged_near"] >= 90_000
    truth = evaluate_stereo.surface_truth(verged, world)
    with np.errstate(invalid="ignore"):
        rel = np.abs(verged.P_left[..., 2] - truth["depth"])[verged.valid] / truth["depth"][verged.valid]
    assert np.median(rel) < 5e-4 and np.mean(rel > 0.05) < 1e-3          # measured 8.6e-5 and 0


def test_home_visibility_keeps_the_verged_near_plane(near_pairs):
    """A verged pair's rectified cameras sit at the optic points, so home lies on their baseline."""
    world, verged = near_pairs["verged_near"]
    origin = transform_points(invert_transform(verged.left_cam2home), np.zeros(3))
    assert origin[1:] == pytest.approx([0.0, 0.0], abs=1e-12) and origin[0] == pytest.approx(BASELINE_M / 2)
    plain, _ = reliable_stereo_points(verged)
    home, _ = reliable_stereo_points(verged, options=MergeFilterOptions(home_visibility=True),
                                     surface_map=SurfaceMap())
    # a frontal plane hides nothing from home: the filter keeps nearly all of it (measured all)
    assert home.sum() >= 0.9 * plain.sum() and not (home & ~plain).any()
    assert _within_one_percent(world, verged)[home].mean() > 0.99


def test_at_a_far_plane_the_reset_pair_is_kept():
    _, far = _fixated_surface(2.5, verge_below_overlap=NEAR_OVERLAP)
    _, paper = _fixated_surface(2.5, verge_below_overlap=0.0)
    assert far.rectification is None and far.state.vergence_left == 0.0
    assert np.array_equal(far.disparity, paper.disparity, equal_nan=True)


def test_verge_below_overlap_must_be_a_share():
    calibration = LensCalibration.load(CALIBRATION)
    device = VirtualHead(wall(2.0), seed=0).device
    with pytest.raises(ValueError, match="verge_below_overlap"):
        estimate_local_surface(device, calibration, mode="frontal", verge_below_overlap=1.5)
    assert device.frames_grabbed == 0
