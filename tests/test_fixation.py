"""Tests of fixation: vergence geometry and aiming (vsrlib.observer.cues.vergence), NCC registration
(vsrlib.observer.cues.registration), exploratory fixation (vsrlib.observer.fixate.fixation) and its
record (vsrlib.observer.fixate.record).

Truth (ray casting, true ranges) is used here and in vsrlib.evaluate.fixation only.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from vsrlib.observer.cues.registration import ncc_score, register_vergence
from vsrlib.observer.cues.vergence import (aim_at, aim_camera_at, axis_point, optic_point, optical_axis,
                                          vergence_geometry, vergence_point, vergence_ranges)
from vsrlib.observer.fixate.fixation import fixate, measure_attempt, ranges_agree
from vsrlib.observer.fixate.record import FixationRecord
from vsrlib.evaluate import fixation as ev
from vsrlib.common.head import (BASELINE_M, PAN_STEP_RAD, VERGENCE_STEP_RAD, HeadState, MotorLimitError, camera2head,
                         command, head2home)
from vsrlib.world.render import VirtualHead, centre_window
from vsrlib.world.scene import load_scene, scene_from_dict

LAB = Path(__file__).resolve().parents[1] / "scenes" / "lab.toml"


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def calibration():
    """The observer's focus calibration, measured on a card at known distances (Section 6.1)."""
    return ev.calibrate_for_fixation(seed=5, quick=False)


@pytest.fixture(scope="module")
def lab():
    return load_scene(LAB)


def occluder_scene(wall_z=3.1, post_x=0.0, post_z=1.9, radius=0.09):
    """A second scene: a vertical post (cylinder) in front of a textured wall."""
    return scene_from_dict({
        "scene": {"name": "post before wall"},
        "objects": [
            {"name": "wall", "type": "plane", "corner": [-3.0, -1.5, wall_z], "edge_u": [6.0, 0.0, 0.0],
             "edge_v": [0.0, 3.0, 0.0], "texture": {"seed": 21}},
            {"name": "post", "type": "cylinder", "center_x": post_x, "center_z": post_z, "radius": radius,
             "y_min": -1.0, "y_max": 1.0, "texture": {"seed": 22}},
        ]}, source="<test occluder scene>")


def frontal_wall(z):
    return scene_from_dict({"scene": {"name": "wall"}, "objects": [
        {"name": "wall", "type": "plane", "corner": [-3.0, -2.0, z], "edge_u": [6.0, 0.0, 0.0],
         "edge_v": [0.0, 4.0, 0.0], "texture": {"seed": 31}}]})


# ------------------------------------------------------------- vergence geometry
def test_vergence_geometry_matches_axis_intersection():
    rng = np.random.default_rng(1)
    for _ in range(50):
        a, b = rng.uniform(math.radians(70), math.radians(90), 2)
        g = vergence_geometry(a, b)
        # intersect the two axes directly in the head's x-z plane
        o_l, o_r = np.array([-BASELINE_M / 2, 0.0]), np.array([BASELINE_M / 2, 0.0])
        d_l, d_r = np.array([math.cos(a), math.sin(a)]), np.array([-math.cos(b), math.sin(b)])
        t = np.linalg.solve(np.column_stack([d_l, -d_r]), o_r - o_l)
        X = o_l + t[0] * d_l
        assert np.allclose(g.point_head[[0, 2]], X, atol=1e-9)
        assert g.range_left == pytest.approx(t[0], rel=1e-12)
        assert g.range_right == pytest.approx(t[1], rel=1e-12)
        assert g.vergence_angle == pytest.approx(math.pi - a - b)


def test_vergence_geometry_symmetric_case():
    v = math.radians(3.0)
    g = vergence_geometry(math.pi / 2 - v, math.pi / 2 - v)
    assert g.point_head[0] == pytest.approx(0.0, abs=1e-12)
    assert g.point_head[2] == pytest.approx((BASELINE_M / 2) / math.tan(v), rel=1e-12)
    assert g.range_left == pytest.approx((BASELINE_M / 2) / math.sin(v), rel=1e-12)


def test_vergence_geometry_rejects_parallel_and_bad_angles():
    with pytest.raises(ValueError, match="parallel or diverge"):
        vergence_geometry(math.pi / 2, math.pi / 2)
    with pytest.raises(ValueError, match=r"camera angle a must be .* \(0, pi\)"):
        vergence_geometry(-0.1, 1.0)
    with pytest.raises(ValueError, match="parallel or diverge"):
        vergence_point(HeadState())
    assert vergence_ranges(HeadState()) == (math.inf, math.inf)


def test_vergence_point_of_head_state_lies_on_both_axes():
    state = command(HeadState(), pan=math.radians(7.3), tilt=math.radians(-4.1),
                    vergence_left=math.radians(2.5), vergence_right=math.radians(3.7))
    V = vergence_point(state)
    r_l, r_r = vergence_ranges(state)
    for side, r in (("left", r_l), ("right", r_r)):
        assert np.allclose(axis_point(state, side, r), V, atol=1e-9)


# ------------------------------------------------------------------------ aiming
def test_aim_round_trip_within_motor_resolution():
    rng = np.random.default_rng(2)
    for _ in range(60):
        P = np.array([rng.uniform(-2.0, 2.0), rng.uniform(-0.8, 0.8), rng.uniform(0.8, 5.0)])
        aim = aim_at(P)
        # unquantised: exact
        g = vergence_geometry(math.pi / 2 - aim.vergence_left, math.pi / 2 - aim.vergence_right)
        V = (head2home(aim.pan, aim.tilt) @ np.append(g.point_head, 1.0))[:3]
        assert np.allclose(V, P, atol=1e-9)
        # quantised by the motors: along the midline by at most half a vergence step of range
        state = aim.quantised()
        V = vergence_point(state)
        d = np.linalg.norm(P)
        along = d ** 2 / (BASELINE_M / 2) * VERGENCE_STEP_RAD / 2 * 1.05
        across = d * PAN_STEP_RAD * 1.5
        assert np.linalg.norm(V - P) <= along + across
        # the reported ranges along the axes are the distances to the point of vergence
        for side, r in zip(("left", "right"), vergence_ranges(state)):
            assert np.linalg.norm(V - optic_point(state, side)) == pytest.approx(r, rel=1e-9)


@pytest.mark.parametrize("side", ["left", "right"])
def test_aim_camera_at_puts_point_on_that_axis(side):
    rng = np.random.default_rng(3)
    for _ in range(30):
        P = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-0.6, 0.6), rng.uniform(1.0, 4.0)])
        v = rng.uniform(0.0, math.radians(4.0))
        aim = aim_camera_at(P, side, vergence=v)
        A = head2home(aim.pan, aim.tilt) @ camera2head(side, v)
        w = P - A[:3, 3]
        assert w @ A[:3, 2] > 0
        assert np.linalg.norm(w - (w @ A[:3, 2]) * A[:3, 2]) < 1e-9
        state = aim.quantised()
        o, d = optic_point(state, side), optical_axis(state, side)
        w = P - o
        miss = np.linalg.norm(w - (w @ d) * d)
        assert miss <= np.linalg.norm(w) * (2 * PAN_STEP_RAD + VERGENCE_STEP_RAD)


def test_targets_outside_travel_limits_are_refused_clearly():
    with pytest.raises(MotorLimitError, match="too near"):
        aim_at([0.0, 0.0, 0.4])          # needs 19 deg vergence
    with pytest.raises(MotorLimitError, match="pan .* past the \\+-90 deg"):
        aim_at([0.3, 0.0, -2.0])         # behind the platform
    with pytest.raises(MotorLimitError, match="pan .* past the \\+-90 deg"):
        aim_at([3.0, 0.0, -0.05])        # just past pan 90 deg
    with pytest.raises(MotorLimitError, match="tilt .* past the \\+-30 deg"):
        aim_at([0.0, -2.0, 2.0])
    with pytest.raises(ValueError, match="target_home must be a finite 3-D point"):
        aim_at([1.0, 2.0])
    with pytest.raises(ValueError, match="platform centre"):
        aim_at([0.0, 0.0, 0.0])
    with pytest.raises(MotorLimitError, match="tilt"):
        aim_camera_at([0.0, -3.0, 1.0], "left")
    assert issubclass(MotorLimitError, ValueError)


# ------------------------------------------------------------------ registration
def test_ncc_score():
    rng = np.random.default_rng(4)
    a = rng.integers(0, 255, (48, 48)).astype(np.uint8)
    assert ncc_score(a, a) == pytest.approx(1.0, abs=1e-5)
    assert ncc_score(a, np.roll(a, 5, axis=1)) < 0.3
    assert ncc_score(a, a, method="ccorr") == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(ValueError, match="same shape"):
        ncc_score(a, a[:40])
    with pytest.raises(ValueError, match="method must be"):
        ncc_score(a, a, method="sad")


@pytest.mark.parametrize("wall_z, x, offset", [(2.2, 0.10, 4), (3.0, -0.25, -5)])
def test_register_vergence_picks_the_registered_vergence(wall_z, x, offset):
    world = VirtualHead(frontal_wall(wall_z), seed=8)
    device = world.device
    device.move(zoom=0.105, f_number=2.8)
    P = np.array([x, 0.05, wall_z])
    device.move(**aim_at(P).command())
    for side in ("left", "right"):   # focus set from truth: this test is about NCC only
        r = np.linalg.norm(P - optic_point(device.state, side))
        device.move(**{f"focus_{side}": world.truth.best_focus_step(r, 0.105)})
    base = device.state.vergence_left_steps
    device.move(vergence=(base + offset) * VERGENCE_STEP_RAD)
    curve = register_vergence(device, half_range_steps=8)
    # truth: the whole step whose point of vergence is nearest the wall along the midline
    mid = head2home(device.state.pan, device.state.tilt)[:3, 2]
    true_d = world.truth.raycast(np.zeros(3), mid[None]).t[0]
    steps = np.arange(base - 20, base + 21)
    implied = [np.linalg.norm(vergence_point(device.state, vergence_left=s * VERGENCE_STEP_RAD,
                                                vergence_right=s * VERGENCE_STEP_RAD)) for s in steps]
    best_true = steps[np.argmin(np.abs(np.array(implied) - true_d))]
    assert abs(round(curve.best_vergence_rad / VERGENCE_STEP_RAD) - best_true) <= 1
    assert device.state.vergence_left == pytest.approx(curve.best_vergence_rad)
    assert curve.peak_interior and curve.best_score > 0.6
    v = curve.refined_vergence_rad
    d_refined = np.linalg.norm(vergence_point(device.state, vergence_left=v, vergence_right=v))
    assert abs(d_refined - true_d) / true_d < 0.002
    assert curve.frames == 2 * len(curve.score)


# ------------------------------------------------- occlusion detection vs truth
def _window_object(world, state, side):
    ids = world.truth.maps(side, state, centre_window(48))["object_id"]
    return int(ids.flat[0]) if np.all(ids == ids.flat[0]) else None


def test_occlusion_detected_exactly_when_one_view_is_blocked(calibration):
    scene = occluder_scene()
    world = VirtualHead(scene, seed=9)
    device = world.device
    device.move(zoom=0.105, f_number=2.8)
    wall, post = scene.object_index("wall"), scene.object_index("post")
    seen = {"left": 0, "right": 0, "both": 0, "none": 0}
    candidates = [np.array([x, 0.1, 3.1]) for x in (-0.30, -0.12, -0.04, 0.0, 0.05, 0.13, 0.35)]
    # and points on the post's surface (centre x 0, z 1.9, radius 0.09)
    candidates += [np.array([x, y, 1.9 - math.sqrt(0.09 ** 2 - x ** 2)]) for x, y in ((-0.06, -0.2), (0.04, 0.0))]
    checked = 0
    for P in candidates:
        state = aim_at(P).quantised(device.state)
        # skip targets whose centre windows straddle an edge: focus there is ambiguous by design
        objs = {s: _window_object(world, state, s) for s in ("left", "right")}
        if None in objs.values():
            continue
        attempt = measure_attempt(device, P, calibration)
        blocked = ev.blocked_sides(world, attempt.state, P)
        truly = [s for s in ("left", "right") if blocked[s]]
        disagree = [s for s in ("left", "right") if not getattr(attempt, f"agree_{s}")]
        assert disagree == truly, (P, blocked, attempt.row())
        # an occlusion (one camera's view blocked) is inferred exactly when truth says so
        assert attempt.blocked_side == (truly[0] if len(truly) == 1 else None)
        for side in truly:   # a blocked camera sees the post, nearer than the target
            assert objs[side] == post
            assert getattr(attempt, f"focus_range_{side}") < getattr(attempt, f"vergence_range_{side}")
        if not truly:
            assert objs["left"] == objs["right"] in (wall, post)
        seen["none" if not truly else truly[0] if len(truly) == 1 else "both"] += 1
        checked += 1
    assert seen["left"] >= 1 and seen["right"] >= 1 and seen["none"] >= 2, seen
    assert checked >= 6


# -------------------------------------------------------------- full fixations
def test_lab_run_of_section_6_3(lab, calibration):
    world = VirtualHead(lab, seed=0)
    record = fixate(world.device, "left_centre", calibration)
    m = ev.fixation_metrics(world, record)
    assert record.success, record.reason
    # the first attempt detects the occlusion by the barrel; truth agrees the right view is blocked
    assert m["occlusion_detected_first_attempt"]
    assert record.occlusions[0].blocked_side == "right" == m["first_attempt_blocked_truth"]
    assert m["first_blocking_object"] == "barrel"
    # the occluded point P is stored: on the wall, 3.6 m
    assert record.occlusions[0].occluded_point_home[2] == pytest.approx(3.6, rel=0.005)
    # the nearer point fixated: both centres on the barrel; measured range errors 9.7e-5
    # (centres) and 8.6e-5 (vergence), bounds about four times that
    assert m["fixation_object_left"] == m["fixation_object_right"] == "barrel"
    assert m["fixation_range_rel_error"] < 4e-4
    assert m["vergence_depth_rel_error"] < 4e-4
    assert record.attempts[-1].agreement and len(record.attempts) == 2
    # lenses back at the shortest focal length, focused near the fixation range
    assert record.final_state.zoom == pytest.approx(0.0175)
    cal17 = calibration.at(0.0175)
    assert cal17.distance(record.final_state.focus_left) == pytest.approx(record.fixation_range_left, rel=0.05)
    assert record.frames == world.device.frames_grabbed
    # the record: table, row, JSON round trip
    table = record.attempts_frame()
    assert list(table["agreement"]) == [False, True]
    row = record.to_row()
    assert row["attempts"] == 2 and row["occlusion_detected_first_attempt"] and row["frames"] == record.frames
    sources = set(record.estimates_frame()["source"])
    assert sources == {"focus_left", "focus_right", "vergence"}


def test_record_json_round_trip(lab, calibration, tmp_path):
    world = VirtualHead(lab, seed=1)
    record = fixate(world.device, "left_centre", calibration, max_attempts=3)
    path = record.save(tmp_path / "record.json")
    again = FixationRecord.load(path)
    assert again.to_row() == record.to_row()
    assert again.to_dict() == record.to_dict()
    assert again.final_state == record.final_state
    np.testing.assert_allclose(again.ncc.score, record.ncc.score)
    with pytest.raises(ValueError, match="cannot read fixation record"):
        FixationRecord.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        FixationRecord.load(tmp_path / "bad.json")


def test_second_scene_left_view_blocked(calibration):
    """A post at 1.6 m before a wall at 2.7 m; the target on the wall is hidden from the left camera."""
    scene = occluder_scene(wall_z=2.7, post_x=-0.08, post_z=1.6, radius=0.07)
    world = VirtualHead(scene, seed=10)
    # a wall point whose line of sight from the left camera (when fixated) crosses the post
    P = np.array([0.0, 0.05, 2.7])
    state = aim_at(P).quantised()
    blocked = ev.blocked_sides(world, state, P)
    assert blocked == {"left": True, "right": False}
    record = fixate(world.device, P, calibration)
    m = ev.fixation_metrics(world, record)
    assert record.success, record.reason
    assert record.occlusions[0].attempt == 1 and record.occlusions[0].blocked_side == "left"
    assert m["first_attempt_blocked_truth"] == "left"
    assert m["fixation_object_left"] == m["fixation_object_right"] == "post"
    # measured 3.3e-4 and 3.1e-4 (a post at 1.6 m): bounds about four times that
    assert m["fixation_range_rel_error"] < 1.2e-3
    assert m["vergence_depth_rel_error"] < 1.2e-3


def test_unobstructed_target_fixates_at_first_attempt(calibration):
    world = VirtualHead(occluder_scene(wall_z=3.4, post_x=0.5, post_z=2.0), seed=11)
    P = np.array([-0.2, 0.1, 3.4])
    record = fixate(world.device, P, calibration)
    assert record.success and not record.occlusions and len(record.attempts) == 1
    m = ev.fixation_metrics(world, record)
    # measured 5.9e-4 (a wall at 3.4 m, where a focus step is worth more depth): about 3.5 times that
    assert m["fixation_object_left"] == "wall" and m["fixation_range_rel_error"] < 2e-3


def test_fixation_that_cannot_settle_ends_with_a_record(lab, calibration):
    world = VirtualHead(lab, seed=2)
    record = fixate(world.device, "left_centre", calibration, max_attempts=1)
    assert not record.success
    assert "did not agree in 1 attempt" in record.reason
    assert record.occlusions and record.ncc is None and record.fixation_point_home is None
    assert record.final_state.zoom == pytest.approx(0.0175)   # lenses still returned
    row = record.to_row()
    assert row["success"] is False and math.isnan(row["fixation_distance_m"])


def test_focus_finding_nothing_ends_with_a_record(calibration):
    # nothing at the image centre: only a small card far to the side
    scene = scene_from_dict({"scene": {"name": "empty"}, "objects": [
        {"name": "card", "type": "plane", "corner": [4.0, -0.5, 3.0], "edge_u": [1.0, 0.0, 0.0],
         "edge_v": [0.0, 1.0, 0.0]}]})
    world = VirtualHead(scene, seed=12)
    record = fixate(world.device, "left_centre", calibration)
    assert not record.success and "no focus peak" in record.reason
    assert record.attempts == []


def test_fixate_refuses_bad_input_before_moving(calibration):
    world = VirtualHead(frontal_wall(3.0), seed=13)
    before = world.device.state
    with pytest.raises(MotorLimitError, match="too near"):
        fixate(world.device, [0.0, 0.0, 0.3], calibration)
    with pytest.raises(ValueError, match="'left_centre'"):
        fixate(world.device, "centre", calibration)
    with pytest.raises(ValueError, match="max_attempts must be"):
        fixate(world.device, [0.0, 0.0, 3.0], calibration, max_attempts=0)
    with pytest.raises(ValueError, match="agreement must be"):
        fixate(world.device, [0.0, 0.0, 3.0], calibration, agreement=2.0)
    with pytest.raises(ValueError, match="zoom_m must be"):
        fixate(world.device, [0.0, 0.0, 3.0], calibration, zoom_m=0.2)
    with pytest.raises(ValueError, match="ncc_method must be"):
        fixate(world.device, [0.0, 0.0, 3.0], calibration, ncc_method="sad")
    with pytest.raises(ValueError, match=r"ncc_window_px must be >= 8 and <= 512, got 4"):
        fixate(world.device, [0.0, 0.0, 3.0], calibration, ncc_window_px=4)
    with pytest.raises(TypeError, match=r"max_attempts must be an integer, got float 2.5"):
        fixate(world.device, [0.0, 0.0, 3.0], calibration, max_attempts=2.5)
    with pytest.raises(TypeError, match="focus_options must be a dict"):
        fixate(world.device, [0.0, 0.0, 3.0], calibration, focus_options=[("window", None)])
    assert world.device.state == before and world.device.frames_grabbed == 0


def test_ranges_agree_threshold():
    assert ranges_agree(2.52, 2.50, agreement=0.02)
    assert not ranges_agree(2.60, 2.50, agreement=0.02)
    assert not ranges_agree(float("nan"), 2.5)
    assert ranges_agree(2.60, 2.50, agreement=0.02, rms_residual_m=0.04)  # widened by 3 x rms
