"""Tests of fixation nearer than the lenses focus (vsrlib.observer.fixate.near and
``fixate(near_fixation=True)``), against ground truth: the plane's true range, ray casting.

Measured when written (noise 1, seeds 0 and 1): the left centre ranged by stereo at 17.5 mm
within 0.025 % of the true range for planes at 0.7 to 0.9 m, and the fixation point within
0.011 % of the plane's depth, in 52 frames; the paper's fixation finds no focus peak there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vsrlib.common.head import FOCUS_STEPS, camera2home
from vsrlib.evaluate import fixation as ev
from vsrlib.observer.cues.focus_search import FocusResult
from vsrlib.observer.cues.vergence import aim_at
from vsrlib.observer.fixate.fixation import fixate
from vsrlib.observer.fixate.near import NEAR_ZOOM_M, nearer_than_focus, range_left_centre, triangulate_rays
from vsrlib.observer.fixate.record import FixationRecord
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene, scene_from_dict

NEAR_OBJECTS = Path(__file__).resolve().parents[1] / "scenes" / "near_objects.toml"


@pytest.fixture(scope="module")
def calibration():
    return ev.calibrate_for_fixation(seed=5, quick=False)


def wall(z, *, contrast=0.3):
    return scene_from_dict({"scene": {"name": "near wall"}, "objects": [
        {"name": "wall", "type": "plane", "corner": [-3.0, -2.0, z], "edge_u": [6.0, 0.0, 0.0],
         "edge_v": [0.0, 4.0, 0.0], "texture": {"seed": 31, "contrast": contrast}}]})


def _result(values, *, found=False):
    steps = [0, 250, 500, 750, FOCUS_STEPS]
    return FocusResult(found=found, step=float("nan"), depth_m=float("nan"), confidence=0.0, frames=len(steps),
                       samples=list(zip(steps, values)), levels=[steps])


# ------------------------------------------------------------ nearer_than_focus
def test_a_criterion_rising_to_the_nearest_step_says_nearer_than_focus():
    assert nearer_than_focus(_result([1.0, 1.2, 1.5, 2.2, 4.0]))


@pytest.mark.parametrize("values, found", [
    ([1.0, 2.0, 4.0, 2.0, 1.0], False),      # a peak inside the range, not found (say, by the budget)
    ([1.0, 1.2, 1.5, 2.2, 4.0], True),       # a peak was found
    ([1.00, 1.01, 1.02, 1.03, 1.05], False),  # flat: a blank surface says nothing about range
    ([4.0, 2.2, 1.5, 1.2, 1.0], False),      # rising to the far end
])
def test_other_criteria_do_not(values, found):
    assert not nearer_than_focus(_result(values, found=found))


# ------------------------------------------------------------ triangulation
def test_two_rays_meet_where_they_were_drawn_through():
    P = np.array([0.1, -0.2, 0.9])
    oa, ob = np.array([-0.14, 0.0, 0.0]), np.array([0.14, 0.0, 0.0])
    ta, tb, gap = triangulate_rays(oa, 2 * (P - oa), ob, P - ob)
    assert ta == pytest.approx(np.linalg.norm(P - oa)) and tb == pytest.approx(np.linalg.norm(P - ob))
    assert gap == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(triangulate_rays(oa, [0, 0, 1], ob, [0, 0, 2])[0])


# ------------------------------------------------------------ ranging and fixating
@pytest.mark.parametrize("z", [0.7, 0.9])
def test_the_left_centre_is_ranged_by_stereo_below_the_nearest_focus(z):
    head = VirtualHead(wall(z), seed=0, noise_sigma=1.0).device
    head.move(zoom=NEAR_ZOOM_M, focus=FOCUS_STEPS, f_number=2.8, **aim_at([0.0, 0.0, 1.0]).command())
    match = range_left_centre(head)
    L2home = camera2home(head.state, "left")
    true_range = (z - L2home[2, 3]) / L2home[2, 2]   # along the left axis to the plane z
    assert match.frames == 2 and match.score > 0.9
    assert abs(match.range_m - true_range) / true_range < 2e-3   # measured 0.025 %


def test_a_blank_surface_is_not_ranged():
    head = VirtualHead(wall(0.8, contrast=0.0), seed=0, noise_sigma=1.0).device
    head.move(zoom=NEAR_ZOOM_M, focus=FOCUS_STEPS, **aim_at([0.0, 0.0, 1.0]).command())
    match = range_left_centre(head)
    assert match.point_home is None and np.isnan(match.range_m)
    assert "no match" in match.reason or "more than one place" in match.reason


def test_range_left_centre_refuses_a_bad_window():
    head = VirtualHead(wall(0.8), seed=0).device
    with pytest.raises(ValueError, match="window_px"):
        range_left_centre(head, window_px=4)


def test_a_plane_nearer_than_the_focus_is_fixated_by_vergence(calibration, tmp_path):
    z = 0.8
    paper = fixate(VirtualHead(wall(z), seed=1, noise_sigma=1.0).device, [0.05, 0.02, 1.0], calibration)
    assert not paper.success and "neither camera found a focus peak" in paper.reason
    record = fixate(VirtualHead(wall(z), seed=1, noise_sigma=1.0).device, [0.05, 0.02, 1.0], calibration,
                    near_fixation=True)
    assert record.success and record.reason.startswith("nearer than the lens focuses")
    assert abs(record.fixation_point_home[2] - z) / z < 1e-3      # measured 0.011 %
    assert record.parameters["near_fixation"] is True
    assert any(e.source == "stereo_left" for e in record.estimates)
    assert record.attempts[0].nearer_than_focus == ("left", "right")        # both criteria rose to the nearest step
    again = FixationRecord.load(record.save(tmp_path / "near.json"))
    assert again.attempts[0].nearer_than_focus == ("left", "right") and again.reason == record.reason


def test_the_paper_start_on_a_near_box_is_fixated(calibration):
    """near_objects: the left camera's centre at the start (pan 0) lies on the near box's
    front face (z = 0.80 m), nearer than the lenses focus."""
    scene = load_scene(NEAR_OBJECTS)
    head = VirtualHead(scene, seed=0, noise_sigma=1.0).device
    head.move(pan=np.radians(-9.0))
    L2home = camera2home(head.state, "left")
    assert scene.object_names[scene.raycast(L2home[:3, 3], L2home[:3, 2][None]).object_id[0]] == "near_box"
    record = fixate(head, "left_centre", calibration, near_fixation=True)
    assert record.success
    F = record.fixation_point_home
    hit = scene.raycast(np.zeros(3), (F / np.linalg.norm(F))[None])
    assert scene.object_names[hit.object_id[0]] == "near_box"
    assert abs(np.linalg.norm(F) - hit.t[0]) / hit.t[0] < 2e-3


def test_near_fixation_must_be_a_bool(calibration):
    head = VirtualHead(wall(0.8), seed=0).device
    with pytest.raises(TypeError, match="near_fixation must be True or False"):
        fixate(head, [0.0, 0.0, 1.0], calibration, near_fixation="yes")
