"""Verged stereo (vsrlib.observer.estimate.verged; estimate_local_surface(vergence_reset=False)).

The paper's future work (Section 6.2): stereo on the verged pair, rectified from the
head's own geometry, instead of resetting the vergence to zero. The rectification is
checked against the world's ground truth (true 3-D points and their true projections;
the observer never sees them), then one lab fixation is estimated both ways.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from vsrlib.common.head import BASELINE_M, HeadState, camera2home, command
from vsrlib.common.optics import focal_length_px, intrinsics, project
from vsrlib.common.transforms import invert_transform, rotate_vectors, transform_points
from vsrlib.evaluate import stereo as evaluate_stereo
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.observer.estimate import seeds, stereo, verged
from vsrlib.observer.estimate.merge_filter import reliable_stereo_points
from vsrlib.observer.loop import reconstruct
from vsrlib.world.render import VirtualHead

CALIBRATION = Path(__file__).resolve().parents[1] / "results" / "02_focus_search" / "focus_calibration.json"
ZOOM = 0.0175
# the lab's first fixation leaves pan -1.286 deg and 3.17 deg of vergence per camera
FIXATED = command(HeadState(), pan=math.radians(-1.286), vergence=math.radians(3.17), zoom=ZOOM)
ASYMMETRIC = command(FIXATED, tilt=math.radians(5.0), vergence_left=math.radians(1.5),
                     vergence_right=math.radians(4.5))


def _true_points(world, state, step=8):
    """True surface points seen by the left camera's own pixels (every ``step``-th), (N, 3) home, m."""
    P = world.truth.points_home("left", state)[::step, ::step].reshape(-1, 3)
    return P[np.all(np.isfinite(P), axis=1)]


@pytest.mark.parametrize("state", [FIXATED, ASYMMETRIC], ids=["fixated", "asymmetric_tilted"])
def test_rectification_puts_true_projections_on_one_row(lab_world, state):
    rect = verged.rectify_from_head(state)
    P = _true_points(lab_world, state)
    own = {side: project(transform_points(invert_transform(T), P), ZOOM)
           for side, T in (("left", rect.left_cam2home), ("right", rect.right_cam2home))}
    # verged, the two projections of a point lie up to several rows apart...
    assert np.nanmax(np.abs(own["left"][:, 0] - own["right"][:, 0])) > 2.0
    rectified = {side: verged.rectify_pixels(own[side], rect, side) for side in own}
    inside = np.all(np.isfinite(rectified["left"]) & np.isfinite(rectified["right"]), axis=1)
    assert inside.mean() > 0.95
    # ...rectified, on one row: measured 2.3e-13 px (rounding only) on both states; the
    # brief asks for 0.1 px; bound 1e-10 px
    assert np.max(np.abs(rectified["left"][inside, 0] - rectified["right"][inside, 0])) < 1e-10
    # the rectified cameras are the rectified pixels' own cameras (same points, same pixels,
    # through the rectified camera matrix: the datasheet's, its principal point moved right)
    via_pose = project(transform_points(invert_transform(rect.rect_left2home), P), ZOOM) + [0.0, rect.column_shift]
    assert np.nanmax(np.abs(via_pose - rectified["left"])) < 1e-10
    # the wider rectified images hold every pixel of both cameras
    for side in ("left", "right"):
        edge = np.concatenate([np.stack([np.arange(512), np.zeros(512)], -1),
                               np.stack([np.arange(512), np.full(512, 511)], -1)])
        moved = verged.rectify_pixels(edge, rect, side)
        assert moved[:, 1].min() >= -1e-6 and moved[:, 1].max() <= rect.shape[1] - 1 + 1e-6
    # the image maps agree with the point mapping: measured 3.0e-5 px (float32 maps)
    rows, cols = np.mgrid[0:512:9, 0:512:9]
    back = verged.rectify_pixels(rect.maps_left[rows, cols][..., ::-1], rect, "left")
    assert np.max(np.abs(back - np.stack([rows, cols], -1))) < 1e-4
    # the optic points do not move and stay BASELINE_M apart
    assert np.allclose(rect.rect_left2home[:3, 3], rect.left_cam2home[:3, 3], atol=1e-15)
    assert np.linalg.norm(rect.rect_right2home[:3, 3] - rect.rect_left2home[:3, 3]) == pytest.approx(BASELINE_M,
                                                                                                     rel=1e-12)


def test_opencv_rectified_cameras_are_the_datasheet_cameras_at_symmetric_vergence():
    rect = verged.rectify_from_head(FIXATED)
    K = intrinsics(ZOOM)
    P1, P2 = rect.opencv_projections
    assert np.allclose(P1[:, :3], K, atol=1e-9) and np.allclose(P2[:, :3], K, atol=1e-9)
    assert P2[0, 3] == pytest.approx(-focal_length_px(ZOOM) * BASELINE_M, rel=1e-12)
    # the images are wider by the columns each camera's inward turn adds, on both sides alike:
    # f tan(3.17 deg) = 75 px at the image centre, more at the keystoned corners
    shift = rect.column_shift
    assert rect.source_camera_matrix.tolist() == K.tolist()
    assert np.allclose(rect.camera_matrix, K + [[0, 0, shift], [0, 0, 0], [0, 0, 0]], atol=1e-12)
    assert focal_length_px(ZOOM) * math.tan(math.radians(3.17)) < shift < 1.1 * focal_length_px(ZOOM) * math.tan(
        math.radians(3.17)) + 1
    assert rect.shape == (512, 512 + 2 * shift)
    assert verged.rectify_from_head(command(FIXATED, vergence=0.0)).shape == (512, 512)
    # symmetric vergence: the rectified pair is the pair the paper's reset would grab
    reset = command(FIXATED, vergence=0.0)
    assert np.allclose(rect.rect_left2home, camera2home(reset, "left"), atol=1e-12)
    assert np.allclose(rect.rect_right2home, camera2home(reset, "right"), atol=1e-12)


@pytest.mark.parametrize("state", [FIXATED, ASYMMETRIC], ids=["fixated", "asymmetric_tilted"])
def test_true_correspondences_triangulate_to_the_true_points(lab_world, state):
    rect = verged.rectify_from_head(state)
    rows, cols = np.mgrid[0:rect.shape[0], 0:rect.shape[1]]
    sample = (rows % 4 == 0) & (cols % 4 == 0) & rect.valid_left
    d_cam = rect.pixel_directions(rows[sample], cols[sample])
    d_cam /= np.linalg.norm(d_cam, axis=-1, keepdims=True)
    d_home = rotate_vectors(rect.rect_left2home, d_cam)
    hits = lab_world.truth.raycast(rect.rect_left2home[:3, 3], d_home)
    P_true = rect.rect_left2home[:3, 3] + d_home * hits.t[:, None]
    right_pixel = project(transform_points(invert_transform(rect.rect_right2home), P_true), ZOOM)
    right_pixel[:, 1] += rect.column_shift                                   # the rectified camera matrix
    assert np.nanmax(np.abs(right_pixel[:, 0] - rows[sample])) < 1e-10      # one row (measured 2.8e-13 px)
    disparity = np.full(rect.shape, np.nan)
    disparity[sample] = cols[sample] - right_pixel[:, 1]
    P_rect_left, P_home = verged.rectified_points(disparity, rect)
    hit = np.isfinite(hits.t)
    assert hit.mean() > 0.99
    error = np.linalg.norm(P_home[sample][hit] - P_true[hit], axis=1)
    # measured 7e-14 m at most (rounding): bound 1e-11 m
    assert np.max(error) < 1e-11
    assert np.allclose(transform_points(rect.rect_left2home, P_rect_left[sample][hit]), P_true[hit], atol=1e-11)


def test_pixels_from_outside_the_source_are_masked():
    rect = verged.rectify_from_head(FIXATED)
    image = np.full((512, 512), 200, np.uint8)
    left, right = verged.rectify_pair(image, image, rect)
    for warped, valid, maps in ((left, rect.valid_left, rect.maps_left), (right, rect.valid_right, rect.maps_right)):
        assert np.all(warped[valid] == 200) and np.all(warped[~valid] == 0)
        x, y = maps[..., 0], maps[..., 1]
        slack = 1.0 / 32.0   # cv2.remap's sub-pixel resolution
        inner = (x >= slack) & (x <= 511 - slack) & (y >= slack) & (y <= 511 - slack)
        outer = (x >= -slack) & (x <= 511 + slack) & (y >= -slack) & (y <= 511 + slack)
        assert np.all(valid[inner]) and not np.any(valid & ~outer)
    # 3.17 deg of vergence at 17.5 mm: the left camera's pixels begin at its left edge ray,
    # the right camera's end at its right edge ray, both column_shift px into the wider image
    f, shift = focal_length_px(ZOOM), rect.column_shift
    edge = shift + 255.5 + f * math.tan(math.atan(-255.5 / f) + math.radians(3.17))
    real_left = np.flatnonzero(rect.valid_left[256])
    assert real_left.min() == pytest.approx(edge, abs=1.0) and real_left.max() >= rect.shape[1] - 2
    assert real_left.size == real_left.max() - real_left.min() + 1
    right_edge = shift + 255.5 + f * math.tan(math.atan(255.5 / f) - math.radians(3.17))
    real_right = np.flatnonzero(rect.valid_right[256])
    assert real_right.min() <= 1 and real_right.max() == pytest.approx(right_edge, abs=1.0)
    # a per-pixel map of the camera's own image comes through as NaN outside
    seeds_rect = verged.to_rectified(np.ones((512, 512)), rect)
    assert np.all(np.isnan(seeds_rect[~rect.valid_left])) and np.all(seeds_rect[rect.valid_left] == 1.0)
    # nothing within MATCH_MARGIN_PX of an invented pixel is matched, in either image
    margin = verged.MATCH_MARGIN_PX
    ok = verged.matchable(np.full(rect.shape, 100.0), rect)
    first_real = int(np.flatnonzero(rect.valid_left[256])[0])
    assert not ok[256, :first_real + margin].any()
    assert ok[256, first_real + margin + 1:real_right.max() + 100 - margin].all()
    # 100 px of disparity: the right pixel is c - 100, past the right camera's last real pixel beyond
    assert not ok[256, real_right.max() + 100 - margin + 1:].any()
    disparity = np.full(rect.shape, 100.0)
    kept = verged.drop_unseen_matches(disparity, rect)
    assert kept[256, first_real + margin + 1] and not kept[256, real_right.max() + 100 - margin + 1:].any()


def test_fixation_cell_by_focus():
    grid = np.full((10, 10), 3.6)
    grid[:, 5:7] = 2.5                   # the fixated object right of the centre
    grid[:, 4] = 3.1                     # a mixed cell at its rim
    # at the centre (the corner of four cells) the agreeing cell wins
    assert verged.fixation_cell_by_focus((255.5, 255.5), grid, 2.53) == (4, 5)
    # well inside a cell: that cell, as in the paper, whatever its depth
    assert verged.fixation_cell_by_focus((230.0, 230.0), grid, 2.53) == (4, 4)
    grid[4, 5] = np.nan
    assert verged.fixation_cell_by_focus((255.5, 255.5), grid, 2.53) == (5, 5)   # the other agreeing cell


def test_bad_input_raises():
    rect = verged.rectify_from_head(FIXATED)
    image = np.zeros((512, 512), np.uint8)
    with pytest.raises(TypeError, match="HeadState"):
        verged.rectify_from_head("fixated")
    with pytest.raises(ValueError, match="rectification's shape"):
        verged.rectify_pair(image, image[:, :500], rect)
    with pytest.raises(TypeError, match="Rectification"):
        verged.rectify_pair(image, image, object())
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\) positions"):
        verged.rectify_pixels(np.zeros((4, 3)), rect, "left")
    with pytest.raises(ValueError, match="camera side"):
        verged.rectify_pixels(np.zeros((4, 2)), rect, "middle")
    with pytest.raises(ValueError, match=r"\(n, m\) grid"):
        verged.rectified_cell_disparity(np.ones(10), rect)
    with pytest.raises(ValueError, match="margin must be an integer"):
        verged.matchable(np.zeros(rect.shape), rect, margin=-1)
    with pytest.raises(ValueError, match="lies off the"):
        verged.fixation_cell_by_focus((600.0, 10.0), np.ones((10, 10)), 2.0)
    with pytest.raises(TypeError, match="Rectification"):
        stereo.match_rectified(image, image, seeds.frontal_seeds(2.9), None)
    with pytest.raises(ValueError, match=r"rectified pair must be .*\(512, 670\)"):
        stereo.match_rectified(image, image, seeds.frontal_seeds(2.9), rect)      # the cameras' own images
    empty = seeds.SeedGrid(np.full((10, 10), np.nan), np.zeros((10, 10), bool), None, "paper")
    wide = np.zeros(rect.shape, np.uint8)
    with pytest.raises(ValueError, match="mask is empty"):
        stereo.match_rectified(wide, wide, empty, rect)


def test_vergence_reset_must_be_a_bool(lab_world):
    cal = LensCalibration.load(CALIBRATION)
    device = lab_world.device
    frames = device.frames_grabbed
    with pytest.raises(ValueError, match="vergence_reset must be True"):
        stereo.estimate_local_surface(device, cal, mode="frontal", vergence_reset="no")
    with pytest.raises(ValueError, match=r"vergence_reset'\] must be True"):
        reconstruct(device, cal, fixations=1, stereo_options={"vergence_reset": 0}, progress=False)
    assert device.frames_grabbed == frames and device.state == HeadState()


# ------------------------------------------------------------------ one lab fixation, both ways
@pytest.fixture(scope="module")
def lab_both(lab_scene):
    """The paper's first lab fixation (seed 0), its local surface verged (through the loop) and reset."""
    cal = LensCalibration.load(CALIBRATION)
    world = VirtualHead(lab_scene, seed=0)
    run = reconstruct(world.device, cal, fixations=1, stereo_options={"vergence_reset": False}, progress=False)
    record, verged_surface = run.records[0], run.surfaces[0]
    assert record.success, record.reason
    world.device.set_state(record.final_state)
    reset = stereo.estimate_local_surface(world.device, cal, fixation_point_home=record.fixation_point_home,
                                          right_grid=False)
    return world, run, record, verged_surface, reset


def test_verged_stereo_on_the_lab_matches_the_reset(lab_both):
    world, run, record, ls, reset = lab_both
    rect = ls.rectification
    assert rect is not None and reset.rectification is None
    # no vergence move: the pair is the verged pair the fixation left
    assert (ls.state.vergence_left_steps, ls.state.vergence_right_steps) == \
        (record.final_state.vergence_left_steps, record.final_state.vergence_right_steps) != (0, 0)
    assert reset.state.vergence_left == 0.0
    # frames, honestly: one pair in either mode (fixation grabs none at 17.5 mm), so the
    # verged mode saves the vergence move, not frames: grid sweep + 2 both ways
    assert ls.frames == ls.grid_left.frames + 2 == reset.frames
    assert run.log.loc[0, "frames_stereo"] == ls.frames
    m_verged = evaluate_stereo.stereo_metrics(ls, world)
    m_reset = evaluate_stereo.stereo_metrics(reset, world)
    # measured (seed 0): verged mean 2.15e-3, gross 4.9e-3 (wall pixels by the barrel's
    # right rim inside the seeded rectangle); the verged image is wider (670 columns), so
    # its valid share is compared as a count of pixels
    assert m_verged["patch_mean_abs_rel_error"] <= 4 * m_reset["patch_mean_abs_rel_error"]
    assert m_verged["patch_mean_abs_rel_error"] <= 6e-3
    assert m_verged["patch_gross_error_fraction"] <= 1.5e-2
    assert ls.valid.sum() >= 0.8 * reset.valid.sum()
    # what the merge filter keeps is as good as the reset's: measured 4.5e-4 against 4.3e-4
    rel = {}
    for name, surface in (("verged", ls), ("reset", reset)):
        truth = evaluate_stereo.surface_truth(surface, world)
        keep, _ = reliable_stereo_points(surface)
        rel[name] = np.abs(surface.P_left[..., 2][keep] - truth["depth"][keep]) / truth["depth"][keep]
    assert rel["verged"].size >= 0.8 * rel["reset"].size
    assert rel["verged"].mean() <= 2 * rel["reset"].mean() and np.mean(rel["verged"] > 0.05) <= 1e-3


def test_verged_matches_use_real_pixels_only(lab_both):
    _, _, _, ls, _ = lab_both
    rect = ls.rectification
    assert not ls.valid[~rect.valid_left].any()
    assert not np.isfinite(ls.prior[~rect.valid_left]).any()
    r, c = np.nonzero(ls.valid)
    right_col = c - ls.disparity[r, c]
    assert rect.valid_right[r, np.floor(right_col).astype(int)].all()
    assert rect.valid_right[r, np.ceil(right_col).astype(int)].all()
    # the points are the rectified left camera's, in home through its pose
    assert np.allclose(transform_points(ls.left_cam2home, ls.P_left[ls.valid]), ls.P_home[ls.valid], atol=1e-12)
    assert np.array_equal(ls.left_cam2home, rect.rect_left2home)


def test_reseeding_a_verged_pair_stays_in_its_frame(lab_both):
    world, _, _, ls, _ = lab_both
    truth = evaluate_stereo.surface_truth(ls, world)
    # Figure 11 on the verged pair: a frontal plane at 2.9 m finds the box, not the barrel
    frontal = stereo.reseed(ls, seeds.frontal_seeds(2.9))
    assert frontal.frames == 0 and frontal.rectification is ls.rectification
    coverage = evaluate_stereo.coverage_by_object(frontal, world, truth_maps=truth)
    assert coverage["barrel"] <= 0.10 and coverage["box"] >= 0.3   # measured 0 and 0.47
    assert evaluate_stereo.coverage_by_object(ls, world, truth_maps=truth)["barrel"] >= 0.5   # measured 0.70
    # every confident cell with the full-grid hypotheses: measured valid 0.654, mean 6.9e-3
    full = stereo.reseed(ls, seeds.full_grid_seeds(ls.grid_left.depth_m, ls.grid_left.confidence),
                         hypotheses=("cell", "bilinear", "left", "right", "up", "down"))
    errors = evaluate_stereo.patch_errors(full, world, truth_maps=truth)
    assert errors["valid_fraction"] > 0.5 and errors["mean_abs_rel_error"] < 2e-2
    assert not full.valid[~ls.rectification.valid_left].any()


def test_verged_frontal_mode_grabs_one_pair_and_keeps_the_vergence(lab_world):
    cal = LensCalibration.load(CALIBRATION)
    device = lab_world.device
    device.set_state(FIXATED)
    ls = stereo.estimate_local_surface(device, cal, mode="frontal", frontal_depth_m=2.9, vergence_reset=False)
    assert ls.frames == 2 and ls.grid_left is None and ls.rectification is not None
    assert ls.state.vergence_left_steps == FIXATED.vergence_left_steps == ls.state.vergence_right_steps
    # no fixation point: both lenses at the seeds' depth
    assert ls.state.focus_left == ls.state.focus_right == round(float(cal.at(ZOOM).step_for(2.9)))
    assert ls.valid.any() and not ls.valid[~ls.rectification.valid_left].any()


def test_surface_continuation_on_the_verged_pair(lab_scene):
    """The continuation of the matched planes (vsrlib.observer.estimate.continuation) on the rectified verged
    pair of the lab's first fixation, full grid, against the matching alone; real pixels only."""
    cal = LensCalibration.load(CALIBRATION)
    kept = {}
    for planes in (0, stereo.CONTINUATION_PLANES):
        world = VirtualHead(lab_scene, seed=0)
        world.device.set_state(FIXATED)
        ls = stereo.estimate_local_surface(world.device, cal, mode="full_grid", vergence_reset=False,
                                           continuation=planes)
        truth = evaluate_stereo.surface_truth(ls, world)
        keep, _ = reliable_stereo_points(ls)
        rel = np.abs(ls.P_left[..., 2][keep] - truth["depth"][keep]) / truth["depth"][keep]
        kept[planes] = (keep.mean(), rel.mean(), np.mean(rel > 0.05))
        assert not ls.valid[~ls.rectification.valid_left].any()
    (share0, err0, _), (share, err, gross) = kept[0], kept[stereo.CONTINUATION_PLANES]
    # measured: kept share of the image 0.484 -> 0.533, mean error 7.1e-4 -> 5.8e-4, no gross error
    assert share > 1.05 * share0 and err <= err0 and gross <= 1e-3
