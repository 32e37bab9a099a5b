"""What the home origin sees: the fine focus lattice and the home-visibility merge filter.

The map is a range image about the home origin, its points come from the left camera 0.14 m
to the left of it: beside a thin near surface the left camera sees wall the home origin does
not. ``hidden_from_home`` is checked against an oracle that samples each line of sight in
3-D; on the thin-occluders scene the filter is checked against ray casting from home.
"""

import math

import numpy as np
import pytest

from vsrlib.common.head import BASELINE_M, HeadState, camera2home
from vsrlib.common.optics import PRINCIPAL_POINT, focal_length_px, pixel_directions
from vsrlib.evaluate.fixation import calibrate_for_fixation
from vsrlib.observer.cues.focus_grid import focus_grid, overlapping_windows
from vsrlib.observer.estimate.home_visibility import (HOME_VISIBILITY_RIM_PX, behind_the_map, hidden_from_home,
                                                    nearest_by_rows)
from vsrlib.observer.estimate.merge_filter import MergeFilterOptions, reliable_stereo_points
from vsrlib.observer.estimate.seed_hypotheses import FINE_GRID, fine_prior
from vsrlib.observer.estimate.stereo import estimate_local_surface
from vsrlib.observer.map.field import directions_from_angles
from vsrlib.observer.map.patch import SurfacePatch
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene

from conftest import REPO

F_PX = focal_length_px(0.0175)
HOME_LEFT = (BASELINE_M / 2, 0.0, 0.0)


@pytest.fixture(scope="module")
def calibration():
    return calibrate_for_fixation(seed=0, quick=True)


def _seen_free_oracle(disparity, row, col, *, samples=4000, tolerance=1e-3):
    """Whether the left camera saw the whole line of sight from home to pixel (row, col) free.

    The line is sampled in 3-D and each sample projected into the left image: it is seen
    free where it lies nearer than the surface the left camera saw at that pixel.
    """
    d_p = disparity[row, col]
    Z = F_PX * BASELINE_M / d_p
    P = np.array([(col - PRINCIPAL_POINT[0]) * Z / F_PX, 0.0, Z])
    H = np.asarray(HOME_LEFT)
    s = np.linspace(1e-3, 1.0, samples, endpoint=False)
    Q = H + s[:, None] * (P - H)
    u = np.rint(Q[:, 0] / Q[:, 2] * F_PX + PRINCIPAL_POINT[0]).astype(int)
    inside = (u > col) & (u < disparity.shape[1])
    seen_depth = F_PX * BASELINE_M / disparity[row, u[inside]]
    return bool(np.all(Q[inside, 2] < seen_depth * (1 + tolerance)))


def _wall_and_pole(shape=(8, 400), wall=100.0, pole=160.0, pole_cols=(200, 218)):
    d = np.full(shape, wall)
    d[:, pole_cols[0]:pole_cols[1]] = pole
    return d


def test_hidden_from_home_agrees_with_the_sampled_lines_of_sight():
    d = _wall_and_pole()
    hidden = hidden_from_home(d, HOME_LEFT, edge_px=0, margin_px=0.5)
    oracle = np.array([not _seen_free_oracle(d, 0, c) for c in range(d.shape[1])])
    # the strip left of the pole, (160 - 100) / 2 = 30 px wide; 1 px of rounding at its ends
    disagree = np.flatnonzero(hidden[0] != oracle)
    assert oracle.sum() >= 25 and hidden[0].sum() >= 25
    assert disagree.size <= 2 and all(abs(c - 170) <= 1 or abs(c - 199) <= 1 for c in disagree)
    assert (hidden == hidden[0]).all()            # rows are independent
    assert not hidden[:, 200:].any()              # the pole and what lies right of it are seen


def test_the_edge_allowance_widens_the_strip_by_at_most_its_width():
    d = _wall_and_pole()
    strict = hidden_from_home(d, HOME_LEFT, edge_px=0)
    wide = hidden_from_home(d, HOME_LEFT, edge_px=6)
    assert (wide >= strict).all()
    extra = np.flatnonzero(wide[0] & ~strict[0])
    assert extra.size <= 8 and (extra < 200).all()       # on the hidden side only


def test_a_slanted_surface_does_not_hide_itself():
    # a receding wall whose disparity grows by 0.4 px per column (a corridor's side wall)
    d = np.tile(60.0 + 0.4 * np.arange(400.0), (4, 1))
    assert not hidden_from_home(d, HOME_LEFT).any()
    assert not any(not _seen_free_oracle(d, 0, c) for c in range(0, 400, 7))


def test_the_merge_filters_rim_keeps_a_slanted_surface_and_the_hidden_side():
    # the merge filter's rim (16 px, margin 0.5 px per column of it) on the receding wall and the pole
    rim = {"edge_px": HOME_VISIBILITY_RIM_PX, "edge_margin_px": 0.5 * HOME_VISIBILITY_RIM_PX}
    slanted = np.tile(60.0 + 0.4 * np.arange(400.0), (4, 1))
    assert not hidden_from_home(slanted, HOME_LEFT, **rim).any()
    d = _wall_and_pole()
    strict = hidden_from_home(d, HOME_LEFT, edge_px=0)
    extra = np.flatnonzero(hidden_from_home(d, HOME_LEFT, **rim)[0] & ~strict[0])
    assert 0 < extra.size <= HOME_VISIBILITY_RIM_PX and (extra < 200).all()


def test_a_line_of_sight_leaving_the_image_counts_as_hidden_only_if_a_nearer_surface_could_be_there():
    d = np.full((4, 400), 100.0)
    # the nearest surface at 160 px: from column u the line of sight reaches it at u + 30
    hidden = hidden_from_home(d, HOME_LEFT, edge_px=0, nearest_px=160.0)
    assert hidden[:, 370:].all() and not hidden[:, :370].any()
    assert not hidden_from_home(d, HOME_LEFT, edge_px=0).any()          # None: counted free
    per_row = hidden_from_home(d, HOME_LEFT, edge_px=0, nearest_px=np.array([160.0, 160.0, 100.0, np.nan]))
    assert per_row[:2, 370:].all() and not per_row[:2, :370].any() and not per_row[2:].any()


def test_a_pole_just_outside_the_image_hides_what_the_nearest_surface_bounds():
    full = _wall_and_pole(shape=(2, 440), pole_cols=(405, 423))
    truly = hidden_from_home(full, HOME_LEFT, edge_px=0)[:, :400]     # what the pole hides, in view
    crop = full[:, :400]                                                # the image ends before the pole
    assert truly.sum() >= 2 * 24
    assert not hidden_from_home(crop, HOME_LEFT, edge_px=0)[truly].any()
    assert hidden_from_home(crop, HOME_LEFT, edge_px=0, nearest_px=160.0)[truly].all()


def test_nearest_by_rows_takes_a_band_of_rows_round_each_row():
    d = np.full((64, 50), 100.0)
    d[:16, :10] = 200.0                 # a near surface in the top rows
    d[48:] = np.nan                     # no match in the bottom rows
    own = nearest_by_rows(d, band=0)
    assert own[:16] == pytest.approx(200.0) and own[16:48] == pytest.approx(100.0)
    assert np.isnan(own[48:]).all()
    banded = nearest_by_rows(d, band=16)
    assert banded[16:32] == pytest.approx(200.0) and banded[32:48] == pytest.approx(100.0)


def test_focus_evidence_hides_only_with_its_margin():
    d = np.full((2, 300), 100.0)
    focus = np.full(d.shape, np.nan)
    focus[:, 150:170] = 150.0                     # a pole stereo missed, ranged by focus
    hidden = hidden_from_home(d, HOME_LEFT, focus_disparity=focus, edge_px=0)
    assert hidden[0, 140].item() and not hidden[0, 100].item()
    near = np.where(np.isfinite(focus), 105.0, np.nan)  # 5 % nearer: within the 10 % margin
    assert not hidden_from_home(d, HOME_LEFT, focus_disparity=near, edge_px=0).any()


def test_hidden_from_home_rejects_bad_input():
    with pytest.raises(ValueError, match="baseline"):
        hidden_from_home(np.ones((2, 2)), (0.14, 0.0, 0.1))
    with pytest.raises(ValueError, match="nearest_px must be a number or one per row"):
        hidden_from_home(np.ones((2, 2)), HOME_LEFT, nearest_px=np.ones(3))
    with pytest.raises(ValueError, match="focus_disparity must have"):
        hidden_from_home(np.ones((2, 2)), HOME_LEFT, focus_disparity=np.ones((3, 2)))
    with pytest.raises(ValueError, match="home_visibility must be True or False"):
        MergeFilterOptions(home_visibility="yes")


def test_overlapping_windows_hold_every_band_one_window_wide():
    windows = overlapping_windows((63, 63))
    assert len(windows) == 63 * 63
    assert {w[2] for w in windows} == {16} and {w[3] for w in windows} == {16}
    starts = sorted({w[1] for w in windows})
    assert starts[0] == 0 and starts[-1] + 16 == 512 and set(np.diff(starts)) == {8}
    with pytest.raises(ValueError, match="overlapping grid"):
        overlapping_windows((200, 10))


def test_fine_prior_takes_the_window_centred_nearest():
    windows = overlapping_windows((3, 3), size=64)       # 32 px windows every 16 px
    depth = np.arange(1.0, 10.0).reshape(3, 3)
    prior = fine_prior(depth, np.ones((3, 3)), windows, focal_px=100.0, baseline_m=1.0, image_shape=(64, 64))
    assert prior[0, 0] == pytest.approx(100.0 / 1.0)     # centre (16, 16)
    assert prior[32, 32] == pytest.approx(100.0 / 5.0)   # centre (32, 32)
    assert prior[63, 63] == pytest.approx(100.0 / 9.0)
    low = fine_prior(depth, np.full((3, 3), 0.1), windows, focal_px=100.0, baseline_m=1.0, image_shape=(64, 64))
    assert np.isnan(low).all()
    with pytest.raises(ValueError, match="windows must hold"):
        fine_prior(depth, np.ones((3, 3)), windows[:4], focal_px=100.0, baseline_m=1.0)


def _thin_view(calibration, *, fine_grid):
    world = VirtualHead(load_scene(REPO / "scenes" / "thin_occluders.toml"), seed=0)
    world.device.move(pan=math.radians(-2.3), zoom=0.0175, vergence=0.0)
    surface = estimate_local_surface(world.device, calibration, mode="full_grid", continuation=8,
                                     fine_grid=fine_grid)
    return world, surface


def _left_truth(world, surface):
    """True depth (m) and object of every left-image pixel of the pair."""
    H, W = surface.disparity.shape
    rows, cols = np.mgrid[0:H, 0:W]
    D = pixel_directions(surface.state.zoom, rows.ravel(), cols.ravel()).reshape(-1, 3)
    R, o = surface.left_cam2home[:3, :3], surface.left_cam2home[:3, 3]
    hits = world.truth.scene.raycast(o, D @ R.T)
    depth = (hits.t * D[:, 2] / np.linalg.norm(D, axis=1)).reshape(H, W)
    return depth, hits.object_id.reshape(H, W)


def _hidden_from_home_truth(world, surface, keep):
    """Of the kept points, those behind a nearer surface seen from home (ray cast from the origin)."""
    P = surface.P_home[keep]
    r = np.linalg.norm(P, axis=1)
    t = world.truth.scene.raycast(np.zeros(3), P / r[:, None]).t
    return t < 0.95 * r


def test_the_fine_lattice_ranges_a_pole_the_coarse_grid_misses(calibration):
    world, surface = _thin_view(calibration, fine_grid=FINE_GRID)
    depth, ids = _left_truth(world, surface)
    names = world.truth.scene.object_names
    fine, coarse = surface.grid_left.fine, surface.grid_left
    assert fine.frames == 0 and coarse.frames == coarse.sweep_steps.size   # no frame of its own
    f_px = focal_length_px(surface.state.zoom)
    true_disparity = f_px * BASELINE_M / depth
    cols = np.arange(depth.shape[1])[None, :]
    # the pole pixels the right camera sees too
    poles = np.isin(ids, [names.index(n) for n in names if n.startswith("pole")]) & (cols - true_disparity >= 0)
    fine_px = fine_prior(fine.depth_m, fine.confidence, fine.cell_windows, focal_px=f_px, baseline_m=BASELINE_M)
    coarse_px = fine_prior(coarse.depth_m, coarse.confidence, coarse.cell_windows, focal_px=f_px,
                           baseline_m=BASELINE_M)
    # a prior within the matcher's 6 px window: measured 0.44 of them (fine), 0.06 (coarse)
    in_window_fine = np.mean(np.abs(fine_px[poles] - true_disparity[poles]) <= 6)
    in_window_coarse = np.mean(np.abs(coarse_px[poles] - true_disparity[poles]) <= 6)
    assert poles.sum() > 5000
    assert in_window_fine > 0.3 and in_window_coarse < 0.15


def test_home_visibility_drops_what_the_poles_hide_from_home(calibration):
    world, surface = _thin_view(calibration, fine_grid=FINE_GRID)
    keep_all, _ = reliable_stereo_points(surface)
    keep_home, _ = reliable_stereo_points(surface, options=MergeFilterOptions(home_visibility=True))
    assert (keep_home <= keep_all).all()
    hidden_all = _hidden_from_home_truth(world, surface, keep_all).sum()
    hidden_home = _hidden_from_home_truth(world, surface, keep_home).sum()
    lost = keep_all & ~keep_home
    lost_visible = (~_hidden_from_home_truth(world, surface, lost)).sum()
    # measured (seed 0): 8 443 hidden points kept before, none after (532 before the rim of 16 px and
    # the right edge's strip). The test is conservative (a line of sight that passes behind a pole,
    # as the left camera sees it, counts as hidden: how deep the pole is, no camera saw; and one
    # that leaves the image before it comes as near as the row's nearest pole), so it drops 31 494
    # of the 139 397 points (0.23), 0.73 of them in fact visible from home: the price on a view of
    # poles, where the strip at the right edge is (174 - 109) / 2 = 33 px wide (medians over rows)
    assert hidden_all > 3000
    assert hidden_home < 0.01 * hidden_all
    assert lost.sum() < 0.3 * keep_all.sum()
    assert lost_visible < 0.85 * lost.sum()


def test_fine_grid_needs_a_focus_grid_and_the_parallel_pair(lab_world, calibration):
    with pytest.raises(ValueError, match="fine_grid needs a focus grid"):
        estimate_local_surface(lab_world.device, calibration, mode="frontal", fine_grid=FINE_GRID)
    with pytest.raises(ValueError, match="parallel pair"):
        estimate_local_surface(lab_world.device, calibration, mode="full_grid", fine_grid=FINE_GRID,
                               vergence_reset=False)
    with pytest.raises(ValueError, match="fine_grid must be"):
        focus_grid(lab_world.device, "left", calibration, fine_grid=(0, 3))


def test_behind_the_map_is_what_lies_farther_than_a_mapped_surface():
    surface_map = SurfaceMap()
    state = HeadState()
    # a pole mapped at 2.0 m over azimuth 0..0.5 deg, elevation -1..1 deg
    az, el = np.meshgrid(np.radians(np.arange(0.02, 0.5, 0.05)), np.radians(np.arange(-1.0, 1.0, 0.05)))
    d = directions_from_angles(az.ravel(), el.ravel())
    surface_map.add_patch(SurfacePatch(2.0 * d, np.ones(len(d)), 0, "stereo", camera2home(state, "left"),
                                       camera2home(state, "right"), 0.0175))
    pole = directions_from_angles(np.radians(0.25), 0.0)
    beside = directions_from_angles(np.radians(2.0), 0.0)
    points = np.stack([3.0 * pole, 2.03 * pole, 1.5 * pole, 3.0 * beside, np.full(3, np.nan)])
    # the wall behind the pole is hidden; within the map's 2 % tolerance, nearer, or unmapped, not
    assert behind_the_map(surface_map, points).tolist() == [True, False, False, False, False]
    assert behind_the_map(surface_map, points.reshape(5, 1, 3)).shape == (5, 1)
    with pytest.raises(ValueError, match="P_home must be an"):
        behind_the_map(surface_map, np.ones((4, 2)))
    with pytest.raises(TypeError, match="surface_map must be a SurfaceMap"):
        behind_the_map(None, points)


def test_the_six_fixation_map_of_thin_occluders_as_home_sees_it(calibration):
    # the sweep's visibility = home loop (full grid, continuation, fine lattice, the filter), scored
    # by truth: before the rim of 16 px, the right edge's strip and behind_the_map, the six-fixation
    # map had 0.86 % gross errors (the sweep's median); measured here (seed 0, the quick calibration)
    # 0.002 % gross, 0.049 % mean error, coverage 0.536
    from vsrlib.evaluate.reconstruction import reconstruction_metrics
    from vsrlib.observer.estimate.continuation import CONTINUATION_PLANES
    from vsrlib.observer.loop import reconstruct

    world = VirtualHead(load_scene(REPO / "scenes" / "thin_occluders.toml"), seed=0)
    run = reconstruct(world.device, calibration, fixations=6, mode="full_grid", progress=False,
                      stereo_options={"vergence_reset": True, "continuation": CONTINUATION_PLANES,
                                      "fine_grid": FINE_GRID},
                      merge_filter=MergeFilterOptions(home_visibility=True))
    metrics = reconstruction_metrics(world, run)
    assert metrics["field_gross_error_fraction"] < 0.0005
    assert metrics["field_mean_abs_rel_error"] < 0.001
    assert metrics["coverage"] > 0.45
