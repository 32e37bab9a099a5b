"""The bowed hidden focus motor (vsrlib.world.focus_motor) and the calibration scored out of sample.

A lens-law fit can only be judged where it was not fitted: between its calibration
distances, and on a lens whose hidden law is not the model's form. The bowed motor is
checked against its own definition (the effective step), against the linear motor it
bends, and through the world it drives; the calibration is then measured on both.
"""

from __future__ import annotations

import numpy as np
import pytest

from vsrlib.common.head import FOCUS_STEPS
from vsrlib.evaluate.focus import calibration_errors, held_out_distances
from vsrlib.observer.cues.calibration import LensCalibration, fit_focus_model
from vsrlib.observer.cues.focus_calibration import calibrate_focus
from vsrlib.world.focus_motor import BowedFocusMotor, bowed
from vsrlib.world.rig import calibration_rig, calibration_target

LINEAR = calibration_rig(2.5).truth.focus_motor          # the default world's hidden motor
DISTANCES = [1.8, 2.3, 2.9, 3.6, 4.5]


def test_the_bow_is_zero_at_the_ends_and_as_given_at_mid_travel():
    motor = bowed(LINEAR, 3.0)
    np.testing.assert_allclose(motor.effective_step([0, FOCUS_STEPS // 2, FOCUS_STEPS]), [0.0, 503.0, 1000.0])
    for zoom in (0.105, 0.0175):
        for step in (0, 1000):
            assert motor.extension(step, zoom) == pytest.approx(LINEAR.extension(step, zoom), rel=1e-12)
        # the step for a distance inverts the law exactly
        steps = motor.step_for_distance(np.array([1.2, 2.0, 3.3, 8.0]), zoom)
        np.testing.assert_allclose(motor.in_focus_distance(steps, zoom), [1.2, 2.0, 3.3, 8.0], rtol=1e-12)
        # about 4 b x (1 - x) steps fewer than the linear motor needs (a bow of 3 steps)
        linear = LINEAR.step_for_distance(np.array([2.0, 3.3]), zoom)
        x = linear / FOCUS_STEPS
        np.testing.assert_allclose(linear - motor.step_for_distance(np.array([2.0, 3.3]), zoom),
                                   12.0 * x * (1 - x), rtol=0.02)


def test_no_bow_is_the_linear_motor():
    motor = bowed(LINEAR, 0.0)
    u = np.array([1.1, 2.5, 4.0])
    for zoom in (0.105, 0.05, 0.0175):
        np.testing.assert_allclose(motor.step_for_distance(u, zoom), LINEAR.step_for_distance(u, zoom), rtol=1e-13)
        np.testing.assert_allclose(motor.in_focus_distance([100, 600], zoom), LINEAR.in_focus_distance([100, 600], zoom))


def test_the_world_focuses_by_the_bowed_law():
    world = calibration_rig(2.5, focus_motor=bowed(LINEAR, 3.0))
    assert isinstance(world.truth.focus_motor, BowedFocusMotor)
    step = world.truth.best_focus_step(2.5, 0.105)
    assert step == int(np.rint(bowed(LINEAR, 3.0).step_for_distance(2.5, 0.105)))
    assert step == calibration_rig(2.5).truth.best_focus_step(2.5, 0.105) - 3   # 4 * 3 * 0.385 * 0.615 = 2.8


def test_bad_bows_are_refused():
    with pytest.raises(TypeError, match="motor must be a vsrlib.common.optics.FocusMotor, got str"):
        bowed("linear", 3.0)
    with pytest.raises(ValueError, match=r"bow_steps must be >= -50.0 and <= 50.0, got 80"):
        bowed(LINEAR, 80)


def test_held_out_distances_are_the_midpoints():
    assert held_out_distances([4.5, 1.5, 2.1, 1.8]) == [1.65, 1.95, 3.3]
    with pytest.raises(ValueError, match="at least two different positive distances"):
        held_out_distances([2.0, 2.0])


def test_an_exact_fit_is_exact_out_of_sample_only_when_the_law_has_the_model_form():
    """Fitted on the true steps at the calibration distances (no measurement error), the model
    is exact between them on the linear motor, and off by the bow's curvature on the bowed one."""
    held = held_out_distances(DISTANCES)
    worst = {}
    for bow in (0.0, 3.0):
        motor = bowed(LINEAR, bow)
        fit = fit_focus_model(motor.step_for_distance(np.array(DISTANCES), 0.105), DISTANCES, 0.105)
        errors = calibration_errors(LensCalibration.from_calibrations([fit]), calibration_rig(2.5, focus_motor=motor),
                                    held)[105.0]
        # the evaluation's figure is the model's distance at the true best step, against the distance
        by_hand = (fit.distance(motor.step_for_distance(np.array(held), 0.105)) - np.array(held)) / np.array(held)
        np.testing.assert_allclose(errors["rel_depth_error"], by_hand, rtol=1e-9, atol=1e-15)
        worst[bow] = errors["max_abs_rel_error"]
    assert worst[0.0] < 1e-12
    # measured 4.4e-4: the straight line cannot follow a 3-step bow
    assert 2e-4 < worst[3.0] < 2e-3


def test_calibration_on_the_bowed_lens_is_worse_out_of_sample_than_on_the_linear_one():
    """The whole Section 6.1 procedure on images, with each hidden motor, scored between the distances."""
    held = held_out_distances(DISTANCES)
    scores = {}
    for bow in (0.0, 3.0):
        motor = bowed(LINEAR, bow)
        lens = calibrate_focus(calibration_target(seed=3, focus_motor=motor), DISTANCES, zooms_m=(0.105,), cells=1,
                               sweep_samples=9)
        scores[bow] = calibration_errors(lens, calibration_rig(2.5, focus_motor=motor), held)[105.0]
    # measured: 4.0e-5 on the linear motor (measurement error only) and 4.3e-4 on the bowed one
    assert scores[0.0]["max_abs_rel_error"] < 2e-4
    assert 3e-4 < scores[3.0]["max_abs_rel_error"] < 2e-3
    assert scores[3.0]["max_abs_rel_error"] > 4 * scores[0.0]["max_abs_rel_error"]
