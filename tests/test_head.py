"""The motorised head: step quantisation, travel limits, and the focus motor (Section 6.1).

The lens law is recomputed here by hand from a motor's offset and gain; the hidden
truth is read only through ``VirtualHead.truth``, as tests may.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsrlib.common.head import (FOCUS_STEPS, PAN_STEP_RAD, TILT_STEP_RAD, VERGENCE_STEP_RAD, HeadState,
                         MotorLimitError, command)
from vsrlib.common.optics import NOMINAL_FOCUS_MOTOR

DEG = math.pi / 180.0


def lens_in_focus_distance(motor, step, f):
    """u = 1 / (1/f - 1/s), s = f + (f / 105 mm)^2 (offset + gain * step); inf past infinity."""
    s = f + (f / 0.105) ** 2 * (motor.offset_m + motor.gain_m_per_step * step)
    return math.inf if s <= f else 1.0 / (1.0 / f - 1.0 / s)


# -------------------------------------------------------------------- quantisation
@pytest.mark.parametrize("motor, step", [("pan", PAN_STEP_RAD), ("tilt", TILT_STEP_RAD),
                                         ("vergence_left", VERGENCE_STEP_RAD)])
def test_commands_are_quantised_to_one_step(motor, step):
    rng = np.random.default_rng(3)
    for value in rng.uniform(0.0, 14.0, 25) * DEG:
        state = command(HeadState(), **{motor: value})
        reached = getattr(state, motor)
        assert abs(reached - value) <= 0.5 * step * (1 + 1e-9)
        assert getattr(state, motor + "_steps") == round(value / step)


def test_symmetric_vergence_sets_both_and_focus_sets_both():
    state = command(HeadState(), vergence=2.347 * DEG, focus=321)
    assert state.vergence_left_steps == state.vergence_right_steps == 235
    assert state.focus("left") == state.focus("right") == 321
    with pytest.raises(ValueError, match="either vergence .* or vergence_left/vergence_right"):
        command(HeadState(), vergence=0.01, vergence_left=0.02)


def test_zoom_and_aperture_units():
    state = command(HeadState(), zoom=0.05, f_number=2.8)
    assert state.zoom == pytest.approx(0.05, abs=5e-6)
    assert state.f_number == pytest.approx(2.8, abs=5e-3)


def test_pinhole_key_ignores_focus_and_aperture():
    a = command(HeadState(), pan=0.1, focus=100, f_number=2.0)
    b = command(a, focus=900, f_number=8.0)
    assert a.key("left") == b.key("left")
    assert a.key("left") != command(a, vergence_left=0.01).key("left")
    assert a.key("right") == command(a, vergence_left=0.01).key("right")


# each travel limit, how to read it back from the state, one step of that motor, and which
# side of the range it is (+1: the upper limit, -1: the lower)
TRAVEL_LIMITS = [
    ("pan", 90 * DEG, lambda s: [s.pan], PAN_STEP_RAD, +1),
    ("pan", -90 * DEG, lambda s: [s.pan], PAN_STEP_RAD, -1),
    ("tilt", 30 * DEG, lambda s: [s.tilt], TILT_STEP_RAD, +1),
    ("tilt", -30 * DEG, lambda s: [s.tilt], TILT_STEP_RAD, -1),
    ("vergence", 0.0, lambda s: [s.vergence_left, s.vergence_right], VERGENCE_STEP_RAD, -1),
    ("vergence", 15 * DEG, lambda s: [s.vergence_left, s.vergence_right], VERGENCE_STEP_RAD, +1),
    ("zoom", 0.0175, lambda s: [s.zoom], 1e-5, -1),
    ("zoom", 0.105, lambda s: [s.zoom], 1e-5, +1),
    ("focus", 0, lambda s: [s.focus("left"), s.focus("right")], 1.0, -1),
    ("focus", FOCUS_STEPS, lambda s: [s.focus("left"), s.focus("right")], 1.0, +1),
    ("f_number", 1.4, lambda s: [s.f_number], 0.01, -1),
    ("f_number", 16.0, lambda s: [s.f_number], 0.01, +1),
]


@pytest.mark.parametrize("motor, limit, read_back, step, side", TRAVEL_LIMITS)
def test_travel_limits_are_reachable(motor, limit, read_back, step, side):
    """Each limit is reached exactly (within rounding) and one step beyond it is refused."""
    state = command(HeadState(), **{motor: limit})
    for reached in read_back(state):
        assert reached == pytest.approx(limit, abs=1e-9 + 1e-6 * step)
    # the focus motor takes whole steps only; the others round, so go one and a half steps out
    beyond = limit + side * (1 if motor == "focus" else 1.5 * step)
    with pytest.raises(MotorLimitError, match="outside the travel limits"):
        command(HeadState(), **{motor: beyond})


# ------------------------------------------------------------------ limit refusals
@pytest.mark.parametrize("commands, match", [
    (dict(pan=95 * DEG), r"pan command 95\.0000 deg is outside the travel limits -90\.0000\.\.90\.0000 deg"),
    (dict(tilt=-31 * DEG), r"tilt command -31\.0000 deg .* -30\.0000\.\.30\.0000 deg"),
    (dict(vergence=-1 * DEG), r"vergence_left command -1\.0000 deg .* 0\.0000\.\.15\.0000 deg"),
    (dict(vergence_right=16 * DEG), r"vergence_right command 16\.0000 deg .* 0\.0000\.\.15\.0000 deg"),
    (dict(zoom=0.200), r"zoom command 200\.0000 mm .* 17\.5000\.\.105\.0000 mm"),
    (dict(focus=5000), r"focus_left command 5000\.0000 steps .* 0\.0000\.\.1000\.0000 steps"),
    (dict(focus_right=-1), r"focus_right command -1\.0000 steps .* 0\.0000\.\.1000\.0000 steps"),
    (dict(f_number=1.0), r"f_number command 1\.0000 .* 1\.4000\.\.16\.0000"),
    (dict(pan=math.nan), r"pan command nan is not a finite number"),
])
def test_out_of_range_command_is_refused_and_nothing_moves(lab_world, commands, match):
    device = lab_world.device
    before = device.move(pan=5 * DEG, vergence=1 * DEG, zoom=0.05, focus=400, f_number=4.0)
    # a valid part of the same command must not move either
    valid_part = {"f_number": 5.6} if "f_number" not in commands else {"zoom": 0.06}
    with pytest.raises(MotorLimitError, match=match):
        device.move(**valid_part, **commands)
    assert device.state == before
    with pytest.raises(MotorLimitError, match=match):
        device.move(**commands)
    assert device.state == before


@pytest.mark.parametrize("commands, error, match", [
    (dict(pan="10"), TypeError, r"pan command must be a number, got str '10'"),
    (dict(focus=10.5), TypeError, r"focus_left command must be an integer motor step, got 10\.5"),
    (dict(zoom=True), TypeError, r"zoom command must be a number, got bool"),
])
def test_wrong_type_command_is_refused(lab_world, commands, error, match):
    before = lab_world.device.state
    with pytest.raises(error, match=match):
        lab_world.device.move(**commands)
    assert lab_world.device.state == before


# ---------------------------------------------------------------------- focus motor
def test_true_focus_motor_differs_from_the_datasheet(lab_world):
    true = lab_world.truth.focus_motor
    assert true != NOMINAL_FOCUS_MOTOR
    # a little different, so that calibration matters but the datasheet is a fair start
    assert true.offset_m != NOMINAL_FOCUS_MOTOR.offset_m
    assert true.gain_m_per_step != NOMINAL_FOCUS_MOTOR.gain_m_per_step
    assert abs(true.gain_m_per_step / NOMINAL_FOCUS_MOTOR.gain_m_per_step - 1) < 0.1
    # the observer's device exposes the datasheet only
    assert lab_world.device.nominal_focus_motor == NOMINAL_FOCUS_MOTOR
    assert not hasattr(lab_world.device, "truth") and not hasattr(lab_world.device, "focus_motor")


@pytest.mark.parametrize("zoom", [0.0175, 0.05, 0.105])
def test_focus_range_from_one_metre_to_past_infinity(lab_world, zoom):
    for motor in (lab_world.truth.focus_motor, NOMINAL_FOCUS_MOTOR):
        u_near = float(motor.in_focus_distance(FOCUS_STEPS, zoom))
        assert u_near == pytest.approx(lens_in_focus_distance(motor, FOCUS_STEPS, zoom), rel=1e-12)
        assert 0.8 < u_near < 1.25                      # nearest focus about 1 m
        assert math.isinf(float(motor.in_focus_distance(0, zoom)))   # step 0: past infinity
    # true in-focus distance: the lens law, monotone (nearer with each step) over the range
    steps = np.arange(FOCUS_STEPS + 1)
    u = lab_world.truth.in_focus_distance(steps, zoom)
    finite = np.isfinite(u)
    assert finite[-1] and not finite[0]
    assert np.all(np.diff(u[finite]) < 0)
    for k in (20, 137, 500, 999):
        assert u[k] == pytest.approx(lens_in_focus_distance(lab_world.truth.focus_motor, k, zoom), rel=1e-12)


@pytest.mark.parametrize("distance", [1.1, 2.45, 2.9, 3.6, 8.0])
def test_best_focus_step_is_the_nearest_in_focus_distance(lab_world, distance):
    motor = lab_world.truth.focus_motor
    errors = [abs(lens_in_focus_distance(motor, k, 0.105) - distance) for k in range(FOCUS_STEPS + 1)]
    assert lab_world.truth.best_focus_step(distance, 0.105) == int(np.argmin(errors))
