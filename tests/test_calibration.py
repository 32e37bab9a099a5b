"""Tests of vsrlib.observer.cues.calibration (the lens-law fit, storage) and
vsrlib.observer.cues.focus_calibration.calibrate_focus.

The hidden focus motor is read through the world's truth here only, to check what the
observer recovered from images of a target at known distances.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vsrlib.observer.cues.calibration import (CalibrationError, FocusCalibration, LensCalibration, fit_focus_model,
                                              zoom_key)
from vsrlib.evaluate.focus import calibration_errors
from vsrlib.world.rig import calibration_rig, calibration_target
from vsrlib.observer.cues.focus_calibration import calibrate_focus
from vsrlib.observer.cues.focus_search import search_focus
from vsrlib.common.head import HeadState, command
from vsrlib.common.optics import NOMINAL_FOCUS_MOTOR, FocusMotor

MADE_UP = FocusMotor(offset_m=-0.17e-3, gain_m_per_step=12.1e-6)


@pytest.fixture(scope="module")
def simulator_calibration():
    """Calibration on the simulator at 105 mm: five target placements (Section 6.1)."""
    return calibrate_focus(calibration_target(seed=3), [1.8, 2.3, 2.9, 3.6, 4.5], zooms_m=(0.105,), cells=1,
                           sweep_samples=9)


# ------------------------------------------------------------------------ the fit
@pytest.mark.parametrize("zoom", [0.105, 0.0175, 0.05])
def test_fit_recovers_a_motor_from_exact_pairs(zoom):
    distances = np.array([1.5, 2.0, 2.8, 3.7, 5.0])
    steps = MADE_UP.step_for_distance(distances, zoom)
    cal = fit_focus_model(steps, distances, zoom)
    assert cal.offset_m == pytest.approx(MADE_UP.offset_m, rel=1e-9)
    assert cal.gain_m_per_step == pytest.approx(MADE_UP.gain_m_per_step, rel=1e-9)
    assert cal.rms_residual_m < 1e-9 and cal.max_abs_relative_residual < 1e-12
    assert cal.distance(steps[2]) == pytest.approx(2.8, rel=1e-9)
    assert cal.step_for(2.8) == pytest.approx(steps[2], rel=1e-9)
    assert np.isinf(cal.distance(-100.0))                       # focused past infinity


def test_fit_residuals_report_a_bad_measurement():
    distances = np.array([1.5, 2.0, 2.8, 3.7, 5.0])
    steps = MADE_UP.step_for_distance(distances, 0.105)
    steps[2] += 3.0                                              # one measurement three steps off
    cal = fit_focus_model(steps, distances, 0.105)
    assert np.argmax(np.abs(cal.residual_steps)) == 2
    assert abs(cal.residual_steps[2]) > 1.5
    assert cal.rms_residual_m > 1e-3


def test_fit_refuses_too_little_or_implausible_data():
    with pytest.raises(CalibrationError, match="at least 3"):
        fit_focus_model([300.0, 400.0], [3.0, 2.3], 0.105)
    with pytest.raises(CalibrationError, match="all be equal"):
        fit_focus_model([300.0, 301.0, 299.0], [3.0, 3.0, 3.0], 0.105)
    with pytest.raises(CalibrationError, match="wrong way"):
        fit_focus_model([300.0, 400.0, 500.0], [2.0, 3.0, 4.0], 0.105)
    with pytest.raises(CalibrationError, match="off the datasheet"):
        fit_focus_model([100.0, 110.0, 120.0], [4.0, 3.0, 2.0], 0.105)
    with pytest.raises(CalibrationError, match="exceed the focal length"):
        fit_focus_model([100.0, 110.0, 120.0], [4.0, 3.0, 0.1], 0.105)
    with pytest.raises(ValueError, match="outside the lens range"):
        fit_focus_model([100.0, 110.0, 120.0], [4.0, 3.0, 2.0], 0.2)


def test_lens_calibration_at_needs_a_calibrated_zoom():
    lens = LensCalibration.nominal((0.105, 0.0175))
    assert lens.at(0.105).zoom_steps == zoom_key(0.105) == HeadState(zoom_steps=10500).zoom_steps
    assert lens.at(0.0175 + 2e-6).zoom_m == pytest.approx(0.0175)   # the zoom motor's own quantisation
    message = r"no focus calibration at zoom 60.00 mm \(calibrated zooms: 105.00 mm, 17.50 mm\)"
    with pytest.raises(CalibrationError, match=message):
        lens.at(0.06)


# ---------------------------------------------------------------- on the simulator
def test_calibration_round_trip_on_the_simulator(simulator_calibration):
    world = calibration_rig(2.5)                    # any world: same hidden motor
    errors = calibration_errors(simulator_calibration, world)[105.0]
    assert errors["max_abs_rel_error"] < 0.002      # the requirement: under 0.2 %
    assert abs(errors["gain_rel_error"]) < 0.002
    # it really learnt something: the datasheet alone is far worse
    nominal = calibration_errors(LensCalibration.nominal((0.105,)), world, errors["distances_m"])[105.0]
    assert nominal["max_abs_rel_error"] > 10 * errors["max_abs_rel_error"]
    assert nominal["max_abs_rel_error"] > 0.004   # the datasheet is 0.6 % off at 1.8 m
    cal = simulator_calibration.at(0.105)
    assert cal.frames > 0 and cal.criterion == "tenengrad" and cal.f_number == pytest.approx(1.4)
    assert np.max(np.abs(cal.residual_steps)) < 0.5


def test_calibrated_search_measures_new_distances(simulator_calibration):
    for distance in (2.2, 3.3):
        world = calibration_rig(distance, seed=8, texture_seed=77,
                                state=command(HeadState(), zoom=0.105, f_number=2.8))
        result = search_focus(world.device, "left", simulator_calibration)
        assert result.found and abs(result.depth_m - distance) / distance < 0.003


def test_calibrate_focus_refuses_bad_input():
    place = calibration_target()
    with pytest.raises(ValueError, match="at least 3"):
        calibrate_focus(place, [2.0, 3.0])
    with pytest.raises(TypeError, match="place_target must be a callable"):
        calibrate_focus("rig", [2.0, 3.0, 4.0])
    with pytest.raises(ValueError, match="cells must be an odd"):
        calibrate_focus(place, [2.0, 3.0, 4.0], cells=2)
    with pytest.raises(ValueError, match="window must be an integer of at least 8 px"):
        calibrate_focus(place, [2.0, 3.0, 4.0], window=4)


# ------------------------------------------------------------------------ storage
def test_save_load_round_trip(simulator_calibration, tmp_path):
    path = simulator_calibration.save(tmp_path / "sub" / "focus_calibration.json")
    loaded = LensCalibration.load(path)
    assert loaded == simulator_calibration
    assert loaded.at(0.105).distance(300.5) == simulator_calibration.at(0.105).distance(300.5)
    assert not list(path.parent.glob(".*.tmp"))      # the atomic write left no temporary file


def _write(tmp_path, data, name="cal.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_malformed_calibration_files_give_clear_errors(simulator_calibration, tmp_path):
    good = simulator_calibration.as_dict()
    with pytest.raises(FileNotFoundError, match="does not exist; run notebook 02_focus_search"):
        LensCalibration.load(tmp_path / "missing.json")
    with pytest.raises(CalibrationError, match="not a JSON focus calibration"):
        LensCalibration.load(_write(tmp_path, "{not json"))
    with pytest.raises(CalibrationError, match="format: expected 'vsr-focus-calibration'"):
        LensCalibration.load(_write(tmp_path, {**good, "format": "other"}))
    with pytest.raises(CalibrationError, match="version: expected 1"):
        LensCalibration.load(_write(tmp_path, {**good, "version": 7}))
    bad = json.loads(json.dumps(good))
    del bad["calibrations"][0]["gain_m_per_step"]
    with pytest.raises(CalibrationError, match=r"calibrations\[0\]: missing required key 'gain_m_per_step'"):
        LensCalibration.load(_write(tmp_path, bad))
    bad = json.loads(json.dumps(good))
    bad["calibrations"][0]["gain_m_per_step"] = -1e-5
    with pytest.raises(CalibrationError, match="gain_m_per_step must be positive"):
        LensCalibration.load(_write(tmp_path, bad))
    bad = json.loads(json.dumps(good))
    bad["calibrations"][0]["offset_m"] = "small"
    with pytest.raises(CalibrationError, match=r"calibrations\[0\].offset_m: expected a finite number"):
        LensCalibration.load(_write(tmp_path, bad))
    bad = json.loads(json.dumps(good))
    bad["calibrations"][0]["zoom_steps"] = 1750
    with pytest.raises(CalibrationError, match="does not match zoom_m"):
        LensCalibration.load(_write(tmp_path, bad))
    bad = json.loads(json.dumps(good))
    bad["calibrations"][0]["colour"] = "red"
    with pytest.raises(CalibrationError, match="unknown keys"):
        LensCalibration.load(_write(tmp_path, bad))


def test_focus_calibration_validates_fields():
    with pytest.raises(CalibrationError, match="must pair up"):
        FocusCalibration(zoom_m=0.105, offset_m=0.0, gain_m_per_step=1e-5, distances_m=(2.0,), steps=())
    with pytest.raises(ValueError, match="must exceed the focal length"):
        FocusCalibration.from_motor(NOMINAL_FOCUS_MOTOR, 0.105).step_for(0.05)


# ------------------------------------------------------- a zoom between calibrated ones
@pytest.fixture(scope="module")
def two_zoom_calibration():
    from vsrlib.evaluate.fixation import calibrate_for_fixation

    return calibrate_for_fixation(seed=0, quick=True)


def test_with_zoom_models_a_zoom_between_two_calibrated_ones(two_zoom_calibration):
    lens = two_zoom_calibration.with_zoom(0.035)
    assert lens is not two_zoom_calibration and 0.035 not in two_zoom_calibration.zooms_m
    assert lens.zooms_m == pytest.approx([0.105, 0.035, 0.0175])
    assert two_zoom_calibration.with_zoom(0.105) is two_zoom_calibration      # calibrated: unchanged
    cal = lens.at(0.035)
    assert cal.distances_m == () and cal.rms_residual_m >= two_zoom_calibration.at(0.105).rms_residual_m
    # against the hidden motor: as good as the calibrated zooms at their own distances
    world = calibration_rig(2.5)
    errors = calibration_errors(lens, world, [1.5, 2.0, 2.6, 3.3, 4.5])
    assert errors[35.0]["max_abs_rel_error"] < 2 * max(errors[105.0]["max_abs_rel_error"],
                                                       errors[17.5]["max_abs_rel_error"])
    assert errors[35.0]["max_abs_rel_error"] < 5e-4      # measured 1.0e-4 (105 mm: 1.7e-5, 17.5 mm: 1.2e-4)
    # and a focus search at 35 mm through it ranges a distance it never saw
    world = calibration_rig(2.2, seed=8, texture_seed=77, state=command(HeadState(), zoom=0.035, f_number=1.4))
    result = search_focus(world.device, "left", lens)
    assert result.found and abs(result.depth_m - 2.2) / 2.2 < 2e-3   # measured 4e-5; 5e-4 at 3.5 m


def test_with_zoom_refuses_what_the_calibrations_do_not_support():
    one = LensCalibration.nominal((0.105,))
    with pytest.raises(CalibrationError, match=r"zoom 35.00 mm is not between two calibrated zooms "
                                               r"\(calibrated: 105.00 mm\)"):
        one.with_zoom(0.035)
    apart = LensCalibration.from_calibrations([FocusCalibration.from_motor(NOMINAL_FOCUS_MOTOR, 0.105),
                                               FocusCalibration.from_motor(MADE_UP, 0.0175)])
    with pytest.raises(CalibrationError, match=r"disagree on the focus gain by .* %.*calibrate 35.00 mm"):
        apart.with_zoom(0.035)
    with pytest.raises(ValueError, match="outside the lens range"):
        one.with_zoom(0.2)
