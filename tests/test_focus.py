"""Tests of the focus cue (vsrlib.observer.cues.focus_*): criteria, peak fits, the coarse-to-fine
search, the focus grid.

Ground truth (true distances, the hidden focus motor) is used here and in
vsrlib.evaluate.focus only; the functions under test see only ``world.device``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsrlib.observer.cues.focus_criteria import CRITERIA, laplacian_energy, tenengrad, texture_snr, variance
from vsrlib.observer.cues.focus_grid import cell_values, focus_grid, grid_windows
from vsrlib.observer.cues.focus_peak import fit_peak
from vsrlib.observer.cues.focus_search import search_focus, sweep_criteria
from vsrlib.observer.cues.calibration import CalibrationError, FocusCalibration, LensCalibration
from vsrlib.evaluate.focus import focus_grid_truth
from vsrlib.world.rig import calibration_rig
from vsrlib.common.head import HeadState, command
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import scene_from_dict

ZOOMS = (0.105, 0.0175)


def working_state(zoom=0.105, f_number=2.8):
    return command(HeadState(), zoom=zoom, f_number=f_number, focus=500)


def rig(distance, *, seed=1, noise=1.0, zoom=0.105, f_number=2.8, texture_seed=41):
    return calibration_rig(distance, seed=seed, noise_sigma=noise, texture_seed=texture_seed,
                           state=working_state(zoom, f_number))


@pytest.fixture(scope="module")
def exact_calibration():
    """A calibration equal to the hidden motor: isolates the search from the lens-law fit."""
    motor = VirtualHead(scene_from_dict({"scene": {"name": "x"}, "objects": [
        {"name": "p", "type": "plane", "corner": [-1, -1, 3], "edge_u": [2, 0, 0], "edge_v": [0, 2, 0]}]})
    ).truth.focus_motor
    return LensCalibration.from_calibrations([FocusCalibration.from_motor(motor, z) for z in ZOOMS])


def textureless(noise):
    scene = scene_from_dict({"scene": {"name": "blank card"}, "objects": [
        {"name": "card", "type": "plane", "corner": [-3, -3, 2.5], "edge_u": [6, 0, 0], "edge_v": [0, 6, 0],
         "texture": {"seed": 3, "contrast": 0.0}}]})
    return VirtualHead(scene, seed=2, noise_sigma=noise, state=working_state())


# ----------------------------------------------------------------------- criteria
@pytest.mark.parametrize("name", sorted(CRITERIA))
def test_each_criterion_peaks_at_true_focus(name):
    world = rig(2.7, seed=4)
    true_step = float(world.truth.focus_motor.step_for_distance(2.7, 0.105))
    near = np.arange(int(true_step) - 25, int(true_step) + 27)
    far = np.arange(0, 1001, 100)
    steps = np.unique(np.concatenate([near, far]))
    values = sweep_criteria(world.device, "left", steps, criteria=[name])[name]
    assert abs(steps[np.argmax(values)] - true_step) <= 1.0
    # and the peak is a clear one: 100 steps (34 px of blur) from focus the criterion is well below it
    assert values[np.abs(steps - true_step) >= 100].max() < 0.9 * values.max()


def test_criteria_reject_bad_windows():
    with pytest.raises(ValueError, match="2-D grey window"):
        tenengrad(np.zeros(48))
    with pytest.raises(ValueError, match="at least 8 x 8"):
        variance(np.zeros((4, 40)))
    with pytest.raises(TypeError, match="numeric window"):
        laplacian_energy(np.full((10, 10), "a"))


def test_criteria_of_uniform_window_are_zero():
    flat = np.full((48, 48), 120, np.uint8)
    for name, fn in CRITERIA.items():
        assert fn(flat) == pytest.approx(0.0, abs=1e-12), name


def test_fit_peak_recovers_lorentzian_vertex():
    x = np.array([300.0, 306.0, 312.0])
    y = 1000.0 / (1.0 + ((x - 304.3) / 8.0) ** 2)
    fit = fit_peak(x, y)
    assert fit.ok and fit.step == pytest.approx(304.3, abs=1e-9) and fit.half_width == pytest.approx(8.0)
    assert not fit_peak(x, [1.0, 0.5, 1.0]).ok          # a minimum is no peak
    with pytest.raises(ValueError, match="peak model"):
        fit_peak(x, y, model="cubic")


# ------------------------------------------------------------------------- search
def test_search_agrees_with_exhaustive_sweep(exact_calibration):
    for distance in (2.15, 3.35):
        world = rig(distance, seed=7)
        device = world.device
        true_step = float(world.truth.focus_motor.step_for_distance(distance, 0.105))
        around = np.arange(int(true_step) - 100, int(true_step) + 101)
        sweep = sweep_criteria(device, "left", around, criteria=["tenengrad"])["tenengrad"]
        best = around[np.argmax(sweep)]
        frames0 = device.frames_grabbed
        result = search_focus(device, "left", exact_calibration)
        assert result.found
        assert abs(result.step - best) <= 1.0
        assert result.frames == device.frames_grabbed - frames0 <= 11
        assert result.frames * 10 < around.size           # a small fraction of the sweep's frames
        assert device.state.focus_left == round(result.step)
        assert device.state.f_number == pytest.approx(2.8)  # aperture restored after the coarse pass
        assert len(result.samples) == result.frames == sum(len(level) for level in result.levels)
        assert result.levels[0] == [0, 250, 500, 750, 1000]
        assert 0.5 < result.confidence <= 1.0


# measured medians 1.3e-4 (noise 1) and 4.4e-4 (noise 4): limits about 3.5 times those
@pytest.mark.parametrize("noise, limit", [(1.0, 5e-4), (4.0, 1.5e-3)])
def test_search_depth_accuracy_at_105mm(exact_calibration, noise, limit):
    errors = []
    for i, distance in enumerate((2.0, 2.45, 2.9, 3.6)):
        world = rig(distance, seed=11 + i, noise=noise)
        result = search_focus(world.device, "left", exact_calibration)
        assert result.found and result.frames <= 11
        errors.append(abs(result.depth_m - distance) / distance)
    assert np.median(errors) <= limit


def test_search_on_the_right_camera_moves_only_its_lens(exact_calibration):
    world = rig(3.0, seed=2)
    result = search_focus(world.device, "right", exact_calibration)
    # measured 7.2e-4 off at 3.0 m: about 3.5 times that
    assert result.found and result.depth_m == pytest.approx(3.0, rel=2.5e-3)
    assert world.device.state.focus_left == 500


@pytest.mark.parametrize("noise", [1.0, 4.0])
@pytest.mark.parametrize("criterion", sorted(CRITERIA))
def test_textureless_window_has_no_peak(exact_calibration, noise, criterion):
    world = textureless(noise)
    result = search_focus(world.device, "left", exact_calibration, criterion=criterion)
    assert not result.found
    assert result.confidence == 0.0
    assert math.isnan(result.depth_m) and math.isnan(result.step)
    assert world.device.state.focus_left == 500                  # left where it was
    assert world.device.state.f_number == pytest.approx(2.8)


def test_target_nearer_than_the_focus_range_has_no_peak(exact_calibration):
    """At 105 mm step 1000 focuses about 1.01 m: a target at 0.95 m has its peak past the end."""
    world = rig(0.95, seed=6)
    assert world.truth.focus_motor.step_for_distance(0.95, 0.105) > 1000
    result = search_focus(world.device, "left", exact_calibration)
    assert not result.found and result.confidence == 0.0 and math.isnan(result.depth_m)


def test_window_off_image_raises_before_grabbing(exact_calibration):
    world = rig(2.5)
    with pytest.raises(ValueError, match="off the 512 x 512 image"):
        search_focus(world.device, "left", exact_calibration, window=(480, 480, 48, 48))
    with pytest.raises(ValueError, match="at least 8 px"):
        search_focus(world.device, "left", exact_calibration, window=(100, 100, 4, 48))
    assert world.device.frames_grabbed == 0


def test_search_refuses_bad_options(exact_calibration):
    world = rig(2.5)
    device = world.device
    with pytest.raises(ValueError, match="criterion must be one of"):
        search_focus(device, "left", exact_calibration, criterion="sharpness")
    with pytest.raises(ValueError, match="camera side"):
        search_focus(device, "middle", exact_calibration)
    with pytest.raises(ValueError, match="max_frames"):
        search_focus(device, "left", exact_calibration, max_frames=4)
    with pytest.raises(ValueError, match="tolerance"):
        search_focus(device, "left", exact_calibration, tolerance=0.0)
    with pytest.raises(TypeError, match="LensCalibration"):
        search_focus(device, "left", exact_calibration.at(0.105))
    device.move(zoom=0.05)
    with pytest.raises(CalibrationError, match="no focus calibration at zoom 50.00 mm"):
        search_focus(device, "left", exact_calibration)
    assert device.frames_grabbed == 0


def test_search_is_deterministic(exact_calibration):
    a = search_focus(rig(2.8, seed=9).device, "left", exact_calibration)
    b = search_focus(rig(2.8, seed=9).device, "left", exact_calibration)
    assert a.samples == b.samples and a.step == b.step


# --------------------------------------------------------------------- focus grid
def test_focus_grid_on_a_frontal_plane(exact_calibration):
    world = rig(2.6, seed=5, zoom=0.0175, f_number=1.4)
    steps = np.arange(0, 1001, 125)
    grid = focus_grid(world.device, "left", exact_calibration, grid=(4, 5), steps=steps)
    assert grid.depth_m.shape == grid.confidence.shape == grid.steps.shape == (4, 5)
    assert grid.frames == steps.size == world.device.frames_grabbed
    assert len(grid.cell_windows) == 20 and grid.cell_windows[0][:2] == (0, 0)
    truth = focus_grid_truth(grid, world, "left")
    assert truth["found"].all()
    assert np.nanmax(np.abs(truth["rel_error"])) < 0.02          # coarse, as at 17.5 mm it should be
    assert (grid.confidence > 0.5).all()
    assert world.device.state.focus_left == 500


def test_focus_grid_two_depths_and_a_blank_region(exact_calibration):
    """Left half near textured card, right half a blank wall: depths where there is texture only."""
    scene = scene_from_dict({"scene": {"name": "two cards"}, "objects": [
        {"name": "near", "type": "plane", "corner": [-3, -3, 2.2], "edge_u": [2.86, 0, 0], "edge_v": [0, 6, 0],
         "texture": {"seed": 5}},
        {"name": "blank", "type": "plane", "corner": [-3, -3, 3.4], "edge_u": [6, 0, 0], "edge_v": [0, 6, 0],
         "texture": {"seed": 6, "contrast": 0.0}}]})
    world = VirtualHead(scene, seed=3, state=working_state(0.0175, 1.4))
    grid = focus_grid(world.device, "left", exact_calibration, grid=(2, 4), steps=np.arange(0, 1001, 125))
    assert np.all(np.abs(grid.depth_m[:, 0] - 2.2) / 2.2 < 0.02)
    assert np.all(np.isnan(grid.depth_m[:, 3])) and np.all(grid.confidence[:, 3] == 0)


def test_focus_grid_refuses_bad_input(exact_calibration):
    device = rig(2.5, zoom=0.0175).device
    with pytest.raises(ValueError, match="grid"):
        focus_grid(device, "left", exact_calibration, grid=(0, 10))
    with pytest.raises(ValueError, match="at least 3 distinct"):
        focus_grid(device, "left", exact_calibration, steps=[100, 100, 200])
    with pytest.raises(ValueError, match="0..1000"):
        focus_grid(device, "left", exact_calibration, steps=[0, 500, 1200])
    with pytest.raises(TypeError, match="integer focus steps"):
        focus_grid(device, "left", exact_calibration, steps=[0.5, 500, 900])
    assert device.frames_grabbed == 0


def test_grid_cell_values_equal_the_criteria_on_each_crop():
    rng = np.random.default_rng(11)
    frame = np.clip(rng.normal(120, 30, (512, 512)), 0, 255).astype(np.uint8)
    cells = grid_windows((10, 10))
    values, snr = cell_values(frame, cells, (10, 10), tenengrad)
    for k in (0, 37, 99):
        r, c, h, w = cells[k]
        crop = frame[r:r + h, c:c + w]
        assert values.flat[k] == pytest.approx(tenengrad(crop), rel=1e-10)
        assert snr.flat[k] == pytest.approx(texture_snr(crop), rel=1e-9)
    # any other criterion is evaluated on the crops themselves
    other, _ = cell_values(frame, cells, (10, 10), variance)
    r, c, h, w = cells[5]
    assert other.flat[5] == pytest.approx(variance(frame[r:r + h, c:c + w]))
