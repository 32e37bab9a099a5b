"""Fixation and estimation as one criterion (vsrlib.observer.estimate.joint, Section 4.2.2).

The pieces on inputs whose answers are known; the whole on the lab scene against its truth.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vsrlib.common.head import VERGENCE_STEP_RAD, HeadState
from vsrlib.evaluate.stereo import stereo_metrics
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.observer.cues.registration import NCCCurve
from vsrlib.observer.cues.vergence import optic_point, vergence_ranges
from vsrlib.observer.estimate.joint import (MAX_DISAGREEMENT, JointWeights, candidate_vergences, coarseness,
                                            joint_criterion, ncc_at)
from vsrlib.observer.estimate.stereo import LocalSurface
from vsrlib.observer.loop import reconstruct

CALIBRATION = Path(__file__).resolve().parents[1] / "results" / "02_focus_search" / "focus_calibration.json"


def _surface(disparity, valid) -> LocalSurface:
    """A LocalSurface carrying only a disparity map (what :func:`coarseness` reads)."""
    h, w = disparity.shape
    nan3 = np.full((h, w, 3), np.nan)
    return LocalSurface(disparity.astype(np.float32), valid, nan3, nan3, disparity, None, None, None, None,
                        np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8), np.eye(4), None, 0)


def test_coarseness_is_zero_on_a_smooth_surface_and_counts_unmatched_and_rough_pixels():
    rows, cols = np.mgrid[0:64, 0:64]
    plane = 20.0 + 0.05 * cols + 0.02 * rows               # a slanted plane: smooth
    valid = np.ones(plane.shape, bool)
    assert coarseness(_surface(plane, valid)) == pytest.approx(0.0, abs=1e-3)
    half = valid.copy()
    half[:, 32:] = False                                  # unmatched pixels are coarse
    assert coarseness(_surface(plane, half)) == pytest.approx(0.5, abs=0.03)
    noisy = plane + np.random.default_rng(0).normal(0.0, 3.0, plane.shape)     # 3 px noise: mostly coarse
    assert 0.8 < coarseness(_surface(noisy, valid)) < 0.95        # expected 0.87 for Gaussian noise
    with pytest.raises(ValueError, match="roughness_px"):
        coarseness(_surface(plane, valid), roughness_px=0)


def _curve(peak_step: float = 315.3) -> NCCCurve:
    steps = np.arange(310, 321)
    score = 0.9 - 0.01 * (steps - peak_step) ** 2
    i = int(np.argmax(score))
    return NCCCurve(steps * VERGENCE_STEP_RAD, score, i, steps[i] * VERGENCE_STEP_RAD, peak_step * VERGENCE_STEP_RAD)


def test_ncc_at_is_the_parabola_through_the_nearest_samples():
    curve = _curve()
    assert ncc_at(curve, curve.refined_vergence_rad) == pytest.approx(0.9)          # the vertex, not a chord
    assert ncc_at(curve, curve.vergence_rad[2]) == pytest.approx(curve.score[2])
    with pytest.raises(ValueError, match="outside the curve"):
        ncc_at(curve, curve.vergence_rad[-1] + VERGENCE_STEP_RAD)


def test_candidate_vergences_hold_the_registered_one_its_neighbours_and_the_focus_agreeing_one():
    curve = _curve()
    state = HeadState(vergence_left_steps=315, vergence_right_steps=315)
    v_true = 314.2 * VERGENCE_STEP_RAD
    focus_range = vergence_ranges(state, vergence_left=v_true, vergence_right=v_true)[0]
    v = candidate_vergences(curve, state, focus_range, neighbours=1)
    assert v[0] == pytest.approx(curve.refined_vergence_rad)
    assert [round(x / VERGENCE_STEP_RAD) for x in v[1:4]] == [314, 315, 316]
    assert v[4] == pytest.approx(v_true, abs=1e-9)                 # the left range equals the focus range there
    assert len(candidate_vergences(curve, state, 100.0)) == 4       # past the curve: not added


def test_joint_criterion_measures_disagreement_in_tolerances_and_caps_it():
    terms = joint_criterion(focus_range_left_m=2.02, range_vergence_m=2.0, range_stereo_m=math.nan, ncc=0.8,
                            surface_coarseness=0.6, tolerance=0.02, weights=JointWeights(registration=2.0))
    assert terms["vergence"] == pytest.approx(0.5)                 # 2 cm of 2 m at a 2 % tolerance
    assert terms["stereo"] == MAX_DISAGREEMENT                     # no stereo range: the cap
    assert terms["registration"] == pytest.approx(0.4) and terms["coarseness"] == pytest.approx(0.6)
    assert terms["total"] == pytest.approx(0.5 + MAX_DISAGREEMENT + 0.4 + 0.6)
    with pytest.raises(ValueError, match="JointWeights.coarseness"):
        JointWeights(coarseness=-1)


@pytest.fixture(scope="module")
def joint_run(lab_scene):
    from vsrlib.world.render import VirtualHead
    world = VirtualHead(lab_scene, seed=3)
    calibration = LensCalibration.from_dict(json.loads(CALIBRATION.read_text()))
    return world, reconstruct(world.device, calibration, fixations=1, estimation="joint", progress=False)


def test_the_joint_choice_on_lab_is_no_worse_than_the_two_step_state_against_truth(joint_run):
    world, run = joint_run
    joint, record = run.joints[0], run.records[0]
    assert record.success and joint is not None
    two_step, chosen = joint.candidates[0], joint.choice
    # candidate 0 is the two-step loop's own state: its fixation point and its surface
    np.testing.assert_allclose(two_step.fixation_point_home, record.fixation_point_home)
    assert chosen.criterion <= two_step.criterion
    assert run.log["joint_candidates"].iloc[0] == len(joint.candidates) >= 5
    np.testing.assert_allclose(run.first_fixation_home, chosen.fixation_point_home)

    def range_error(point):
        origin = optic_point(record.fixated_state, "left")
        direction = (point - origin) / np.linalg.norm(point - origin)
        t = float(world.truth.raycast(origin, direction[None]).t[0])
        return abs(np.linalg.norm(point - origin) - t) / t

    # measured on seed 3: both within 0.05 % of the true range; the joint point no farther than 0.1 %
    assert range_error(chosen.fixation_point_home) <= max(2 * range_error(two_step.fixation_point_home), 1e-3)
    metrics = stereo_metrics(run.surfaces[0], world)
    assert metrics["patch_mean_abs_rel_error"] < 2e-3 and metrics["patch_gross_error_fraction"] < 0.01
    assert run.surfaces[0] is joint.surface


def test_reconstruct_refuses_an_unknown_estimation(lab_world):
    calibration = LensCalibration.from_dict(json.loads(CALIBRATION.read_text()))
    with pytest.raises(ValueError, match=r"estimation must be one of \('two_step', 'joint'\)"):
        reconstruct(lab_world.device, calibration, fixations=1, estimation="together", progress=False)
