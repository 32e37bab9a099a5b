"""The interactive head (vsrlib.study.explore) driven without a browser.

Sliders are set programmatically, exactly as a drag would set them; the device state,
the images and the fixation patch are checked against the head's limits and against
the world's truth (tests may read truth; the explorer may not).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from vsrlib.study import explore
from vsrlib.common import head
from vsrlib.evaluate import fixation as evaluate_fixation
from vsrlib.evaluate import focus as evaluate_focus
from vsrlib.study.explore import CONTROLS, ExploreHead, control_command, control_specs, controls_from_state
from vsrlib.world.render import VirtualHead


@pytest.fixture(scope="module")
def calibration():
    """The observer's focus calibration, measured on the card of Section 6.1 (quick set)."""
    return evaluate_fixation.calibrate_for_fixation(seed=3, quick=True)


@pytest.fixture
def world(lab_scene):
    return VirtualHead(lab_scene, seed=11)


@pytest.fixture
def explorer(world, calibration):
    return ExploreHead(world.device, calibration, use_pyvista=False)


def _png_shape(data: bytes):
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None, "not a PNG"
    return img.shape


# ------------------------------------------------------------------ controls
def test_control_limits_are_the_heads_travel_limits():
    specs = control_specs()
    assert tuple(specs) == CONTROLS
    limits = {"pan": (-head.PAN_LIMIT_RAD, head.PAN_LIMIT_RAD), "tilt": (-head.TILT_LIMIT_RAD, head.TILT_LIMIT_RAD),
              "vergence": (0.0, head.VERGENCE_LIMIT_RAD), "vergence_left": (0.0, head.VERGENCE_LIMIT_RAD),
              "vergence_right": (0.0, head.VERGENCE_LIMIT_RAD), "zoom": (head.ZOOM_MIN_M, head.ZOOM_MAX_M),
              "focus_left": (0, head.FOCUS_STEPS), "focus_right": (0, head.FOCUS_STEPS),
              "f_number": (head.F_NUMBER_MIN, head.F_NUMBER_MAX)}
    for name, (lo, hi) in limits.items():
        spec = specs[name]
        assert math.isclose(control_command(name, spec.minimum)[name], lo, abs_tol=1e-12)
        assert math.isclose(control_command(name, spec.maximum)[name], hi, abs_tol=1e-12)
        # the slider ends are accepted by the head; one slider step beyond is refused
        head.command(head.HeadState(), **control_command(name, spec.minimum))
        head.command(head.HeadState(), **control_command(name, spec.maximum))
        with pytest.raises(head.MotorLimitError, match="outside the travel limits"):
            head.command(head.HeadState(), **control_command(name, spec.maximum + spec.step))


def test_controls_show_the_state_they_command():
    state = head.command(head.HeadState(), pan=math.radians(12.345), tilt=math.radians(-3.2),
                         vergence_left=math.radians(1.5), vergence_right=math.radians(2.25), zoom=0.0503,
                         focus_left=321, focus_right=654, f_number=4.0)
    values = controls_from_state(state)
    again = head.HeadState()
    for name in CONTROLS:
        if name != "vergence":
            again = head.command(again, **control_command(name, values[name]))
    assert again == state


def test_bad_input_is_named(world, calibration):
    with pytest.raises(TypeError, match="needs the observer's HeadDevice"):
        ExploreHead(world, calibration)
    with pytest.raises(TypeError, match="calibration must be a vsrlib.observer.cues.calibration.LensCalibration"):
        ExploreHead(world.device, "results/02_focus_search/focus_calibration.json")
    with pytest.raises(ValueError, match="criterion must be one of"):
        ExploreHead(world.device, calibration, criterion="sharpness")
    with pytest.raises(ValueError, match="stereo_mode must be one of"):
        ExploreHead(world.device, calibration, stereo_mode="full")
    with pytest.raises(ValueError, match="control must be one of"):
        control_command("roll", 1.0)
    with pytest.raises(TypeError, match="control pan needs a number"):
        control_command("pan", "10")
    with pytest.raises(ValueError, match="samples must be an integer 3..1001"):
        explore.focus_sweep(world.device, calibration, samples=2)


# ------------------------------------------------------------------ sliders -> device -> images
def test_sliders_move_the_device_and_refresh_the_images(explorer, world):
    device = world.device
    assert explorer.widget_count > 30
    before = (explorer.images["left"].value, explorer.images["right"].value)
    assert _png_shape(before[0]) == (512, 512)
    frames = device.frames_grabbed

    explorer.controls["pan"].value = 4.25
    assert device.state.pan_steps == 4250                       # 0.001 deg per step
    explorer.controls["tilt"].value = -2.5
    assert device.state.tilt_steps == -2500
    explorer.controls["zoom"].value = 50.0
    assert device.state.zoom_steps == 5000
    explorer.controls["focus_right"].value = 700
    assert (device.state.focus_left, device.state.focus_right) == (500, 700)
    explorer.controls["f_number"].value = 5.6
    assert device.state.f_number_steps == 560
    # every change grabbed a new pair and showed it
    assert device.frames_grabbed == frames + 2 * 5
    assert explorer.images["left"].value != before[0] and explorer.images["right"].value != before[1]
    left, right = explorer.last_pair
    r, c, h, w = explorer.window
    assert explorer.last_criteria["left"] == pytest.approx(explore.CRITERIA["tenengrad"](left[r:r + h, c:c + w]))
    assert not explorer.errors

    # with live images off, a change moves the motor but grabs nothing
    explorer.live.value = False
    frames = device.frames_grabbed
    explorer.controls["pan"].value = 0.0
    assert device.state.pan_steps == 0 and device.frames_grabbed == frames


def test_a_slider_cannot_command_past_a_limit(explorer, world):
    device = world.device
    for name, beyond, expected in (("pan", 1000.0, head.PAN_LIMIT_RAD), ("tilt", -1000.0, -head.TILT_LIMIT_RAD),
                                   ("zoom", 1.0, head.ZOOM_MIN_M), ("focus_left", 5000, head.FOCUS_STEPS),
                                   ("f_number", 99.0, head.F_NUMBER_MAX), ("vergence", 40.0, head.VERGENCE_LIMIT_RAD)):
        explorer.controls[name].value = beyond
        spec = control_specs()[name]
        assert explorer.controls[name].value in (spec.minimum, spec.maximum)   # clamped by the slider
        physical = {"pan": device.state.pan, "tilt": device.state.tilt, "zoom": device.state.zoom,
                    "focus_left": device.state.focus_left, "f_number": device.state.f_number,
                    "vergence": device.state.vergence_left}[name]
        assert math.isclose(physical, expected, rel_tol=1e-9, abs_tol=1e-12)
    assert not explorer.errors, explorer.errors


def test_a_refused_command_is_a_message_not_a_traceback(explorer, world):
    state = world.device.state
    assert explorer.command(pan=math.radians(120.0)) is None
    assert world.device.state == state
    assert explorer.errors and "outside the travel limits" in explorer.errors[-1]
    assert "outside the travel limits" in explorer.messages.outputs[-1]["text"]
    explorer.clear_messages()
    assert explorer.messages.outputs == ()


def test_vergence_symmetric_then_per_camera(explorer, world):
    device = world.device
    explorer.controls["vergence"].value = 3.0
    assert device.state.vergence_left_steps == device.state.vergence_right_steps == 300
    assert explorer.controls["vergence_left"].value == pytest.approx(3.0)
    assert explorer.controls["vergence_left"].disabled and not explorer.controls["vergence"].disabled
    explorer.independent_vergence.value = True
    assert explorer.controls["vergence"].disabled and not explorer.controls["vergence_left"].disabled
    explorer.controls["vergence_left"].value = 1.25
    assert (device.state.vergence_left_steps, device.state.vergence_right_steps) == (125, 300)
    explorer.independent_vergence.value = False          # back to symmetric: both take the symmetric value
    assert device.state.vergence_left_steps == device.state.vergence_right_steps == 300
    explorer.reset()
    assert device.state == explorer.initial_state
    assert explorer.controls["vergence"].value == 0.0


def test_focus_sweep_peak_is_the_true_focus_step(explorer, world):
    """At the start the left centre window sees the rear wall alone (Figure 5): the sweep's
    peak lies within a quarter of a sample spacing of the step that truly focuses it."""
    explorer.sweep_samples.value = 41
    sweep = explorer.focus_sweep()
    assert sweep.frames == 2 * 41 and sweep.spacing == 25.0
    assert world.device.state.focus_left == 500           # the motors went back
    true_step = evaluate_focus.true_focus_step(world, "left", sweep.window)
    assert abs(sweep.peak_step["left"] - true_step) <= sweep.spacing / 4
    true_depth = evaluate_focus.window_depth(world, "left", sweep.window)
    assert abs(sweep.peak_depth_m["left"] - true_depth) / true_depth < 0.03
    assert _png_shape(explorer.sweep_image.value)[0] > 100


# ------------------------------------------------------------------ the fixate button
def test_fixate_button_produces_a_patch_on_the_barrel(explorer, world):
    device = world.device
    explorer.on_fixate_clicked(None)
    record, surface = explorer.last_record, explorer.last_surface
    assert not explorer.errors, explorer.errors
    assert record is not None and record.success and surface is not None
    s = explorer.last_summary
    assert s["frames"] == s["fixation_frames"] + s["patch_frames"] == record.frames + surface.frames
    assert s["occlusions"] == len(record.occlusions) >= 1 and s["attempts"] >= 2
    # truth: the fixation is on the barrel, its range right to 0.5 %
    m = evaluate_fixation.fixation_metrics(world, record)
    assert m["fixation_object_left"] == m["fixation_object_right"] == "barrel"
    assert m["fixation_range_rel_error"] <= 0.005
    # truth: the patch lies on the surfaces the left camera sees, and mostly on the barrel
    maps = world.truth.maps("left", surface.state)
    valid = surface.valid
    assert 0.05 < s["patch_valid_fraction"] == surface.valid_fraction
    rel = np.abs(surface.P_left[..., 2][valid] - maps["depth"][valid]) / maps["depth"][valid]
    assert np.median(rel) < 0.01
    barrel = world.truth.scene.object_index("barrel")
    on_barrel = maps["object_id"] == barrel
    assert np.mean(on_barrel[valid]) > 0.9
    assert np.sum(valid & on_barrel) > 0.5 * np.sum(on_barrel)     # and covers most of it
    # the controls show where fixation left the motors: parallel axes, 17.5 mm
    assert explorer.controls["vergence"].value == 0.0 and explorer.controls["zoom"].value == pytest.approx(17.5)
    assert explorer.controls["focus_left"].value == device.state.focus_left
    assert explorer.controls["pan"].value == pytest.approx(math.degrees(device.state.pan))
    assert _png_shape(explorer.patch_image.value)[0] > 100
    assert "patch valid fraction" in explorer.summary_html.value
    assert not explorer.fixate_button.disabled


# ------------------------------------------------------------------ pictures
def test_pyvista_rendering_never_raises():
    """pyvista renders off screen when it can; without it (or OpenGL) the result is None and a note."""
    g = np.mgrid[0:40, 0:40].astype(float)
    P = np.stack([g[1] * 0.01, g[0] * 0.01, np.full((40, 40), 2.5)], axis=-1)
    empty = SimpleNamespace(P_home=P, valid=np.zeros((40, 40), bool))
    png, note = explore.pyvista_patch_png(empty)
    assert png is None and (note == "pyvista: no valid points to draw" or note.startswith("pyvista not available"))
    surface = SimpleNamespace(P_home=P, valid=np.ones((40, 40), bool))
    png, note = explore.pyvista_patch_png(surface, fixation_point_home=(0.2, 0.2, 2.5), window_size=(160, 120))
    if png is None:
        # a machine without pyvista or OpenGL: say so (a visible skip, not a silent pass)
        assert note.startswith("pyvista not available here (")
        pytest.skip(note)
    assert note.endswith(": 1600 points")
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape[:2] == (120, 160)
    # something was drawn: the points and the red fixation marker are not the background
    background = np.median(image.reshape(-1, 3), axis=0)
    drawn = np.any(np.abs(image.astype(int) - background) > 30, axis=-1)
    assert 0.01 < drawn.mean() < 0.9
    b, gr, r = (image[..., k].astype(int) for k in range(3))
    assert np.any((r > 150) & (gr < 80) & (b < 80)), "the red fixation marker is missing"


def test_image_png_outlines_the_window():
    img = np.full((64, 64), 100, np.uint8)
    out = cv2.imdecode(np.frombuffer(explore.image_png(img, window=(20, 20, 16, 16)), np.uint8), cv2.IMREAD_UNCHANGED)
    assert out.shape == (64, 64) and out[19, 25] == 255 and out[18, 25] == 0 and out[28, 28] == 100
    with pytest.raises(ValueError, match="8-bit grey image"):
        explore.image_png(np.zeros((4, 4, 3), np.uint8))


# ------------------------------------------------------------------ live images: preview, then full


def _decoded(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def test_a_slider_move_shows_the_preview_then_the_full_frames(explorer, world):
    device = world.device
    assert explorer.shown == "full" and "full" in explorer.image_labels["left"].value
    assert all(explorer.controls[name].continuous_update for name in CONTROLS)   # a drag reports as it goes
    labels, images = [], []

    def seen(change):
        labels.append(explorer.image_labels["left"].value)
        images.append(change["new"])

    explorer.images["left"].observe(seen, names="value")
    frames, pixels = device.frames_grabbed, device.pixels_grabbed
    explorer.controls["pan"].value = 6.0
    # no event loop runs here: the preview, then at once the full frames
    assert len(labels) == 2 and "preview 1/4" in labels[0] and "full" in labels[1]
    assert explorer.shown == "full" and "full" in explorer.image_labels["right"].value
    assert device.frames_grabbed == frames + 2 and device.pixels_grabbed == pixels + 2 * 512 * 512
    # the preview is sent at its own size (the page draws it as large as the full frame)
    preview_png, full_png = _decoded(images[0]), _decoded(images[1])
    assert preview_png.shape == (128, 128) and full_png.shape == (512, 512)
    left_preview = explorer.last_preview[0]
    assert left_preview.shape == (128, 128)
    r, c, h, w = explorer.window
    away = np.ones((128, 128), bool)
    away[r // 4 - 2:(r + h) // 4 + 2, c // 4 - 2:(c + w) // 4 + 2] = False   # the window's outline
    assert np.array_equal(preview_png[away], np.rint(left_preview)[away])
    outline = preview_png[r // 4 - 1, c // 4:(c + w) // 4]
    assert np.all(outline == 255)                     # white, just outside the 12 x 12 preview pixels
    blocks = explorer.last_pair[0].astype(float).reshape(128, 4, 128, 4).mean(axis=(1, 3))
    assert np.abs(left_preview - blocks).mean() < 5.0
    # the criterion is the full frame's
    assert explorer.last_criteria["left"] == pytest.approx(explore.CRITERIA["tenengrad"](
        explorer.last_pair[0][r:r + h, c:c + w]))
    assert not explorer.errors


def test_in_an_event_loop_the_full_frames_wait_until_the_slider_is_still(world, calibration):
    """In JupyterLab the kernel's event loop runs: the preview answers each move, and one full
    pair follows once the slider has been still for refine_delay_s (no timing is asserted:
    the loop runs a timer before any later one)."""
    import asyncio

    explorer = ExploreHead(world.device, calibration, use_pyvista=False, refine_delay_s=0.05)
    device = world.device

    async def drag():
        frames = device.frames_grabbed
        for pan in (1.0, 1.5, 2.0):                 # three moves of one drag, no pause
            explorer.controls["pan"].value = pan
            assert explorer.shown == "preview 1/4"
        assert device.frames_grabbed == frames       # previews only, so far
        await asyncio.sleep(0.3)
        assert explorer.shown == "full" and device.frames_grabbed == frames + 2   # one full pair
        assert explorer.status_html.value.count("pan 2.000 deg") == 1

    asyncio.run(drag())
    assert not explorer.errors


def test_without_a_preview_a_release_grabs_the_full_pair(world, calibration):
    explorer = ExploreHead(world.device, calibration, use_pyvista=False, preview_decimation=None)
    assert not any(explorer.controls[name].continuous_update for name in CONTROLS)
    frames = world.device.frames_grabbed
    explorer.controls["tilt"].value = -1.5
    assert explorer.shown == "full" and explorer.last_preview is None
    assert world.device.frames_grabbed == frames + 2


def test_preview_options_are_checked(world, calibration):
    with pytest.raises(ValueError, match=r"preview decimation must be one of \(2, 4, 8, 16\)"):
        ExploreHead(world.device, calibration, preview_decimation=3)
    with pytest.raises(ValueError, match=r"refine_delay_s must be a number of seconds in 0..10"):
        ExploreHead(world.device, calibration, refine_delay_s=-1.0)
    with pytest.raises(ValueError, match=r"preview_png needs a square preview whose side divides 512"):
        explore.preview_png(np.zeros((100, 100)))


def test_only_the_explorer_uses_previews():
    """The preview is for people: no module of the observer calls grab_preview."""
    from pathlib import Path

    import vsrlib.observer

    root = Path(vsrlib.observer.__file__).parent
    users = [str(p.relative_to(root)) for p in root.rglob("*.py")
             if "grab_preview" in p.read_text() and p.name != "device.py"]
    assert users == []
