"""Monocular focus where stereo cannot see (issue 14, item 2): holes, one aimed 105 mm view, the fill.

Checked against ground truth: the depths a view keeps, the points home cannot see, and the
cells a fill adds to a map made by the loop.
"""

import math

import numpy as np
import pytest

from vsrlib.common.head import ZOOM_MAX_M, ZOOM_MIN_M, camera2home
from vsrlib.common.optics import pixel_directions
from vsrlib.common.transforms import transform_points
from vsrlib.evaluate.fixation import calibrate_for_fixation
from vsrlib.evaluate.mapping import true_ranges
from vsrlib.evaluate.monocular import added_cell_errors, fill_metrics
from vsrlib.observer.cues.focus_peak import CORE_BLUR_PX, blur_px_per_step
from vsrlib.observer.estimate.monocular import (FocusRangeError, agreeing_windows, bracketed_peaks,
                                                depth_edge_windows, hidden_behind, monocular_view,
                                                nearer_than_sweep, pixel_depths, sweep_end_depths, sweep_steps_for)
from vsrlib.observer.fill import FILL_COLUMNS, MonocularOptions, fill_by_monocular_focus
from vsrlib.observer.loop import reconstruct
from vsrlib.observer.map.field import angles_from_points, directions_from_angles
from vsrlib.observer.map.surface_map import CELL_ARRAYS, SurfaceMap
from vsrlib.observer.select.gaps import LONG_VIEW_RAD, gap_targets
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene

from conftest import REPO


@pytest.fixture(scope="module")
def calibration():
    return calibrate_for_fixation(seed=0, quick=True)


def _wall_map(range_m=3.0, hole=None):
    """A map holding a frontal wall at ``range_m`` over az -10..10, el -5..5 deg, less a hole (rows, cols)."""
    m = SurfaceMap()
    az, el = np.meshgrid(m.azimuths, m.elevations)
    mapped = (np.abs(az) <= math.radians(10)) & (np.abs(el) <= math.radians(5))
    if hole is not None:
        mapped[hole] = False
    rows, cols = np.nonzero(mapped)
    d = directions_from_angles(az[rows, cols], el[rows, cols])
    point = d * (range_m / d[:, 2:3])
    n = len(rows)
    cells = {"rows": rows, "cols": cols, "point": point, "weight": np.ones(n), "dominant_weight": np.ones(n),
             "fixation": np.ones(n, np.int32), "cue": np.zeros(n, np.int8), "count": np.ones(n, np.int32)}
    assert set(cells) - {"rows", "cols"} == set(CELL_ARRAYS)
    return SurfaceMap.from_mapped_cells(cells, azimuth_min=m.azimuth_min, elevation_max=m.elevation_max,
                                        shape=m.shape, resolution=m.resolution, relative_tolerance=0.02,
                                        discontinuity=0.05)


# ------------------------------------------------------------------------- the holes
def _near_hole(targets):
    return [t for t in targets if abs(math.degrees(t.azimuth) - 2.0) < 1.5 and abs(math.degrees(t.elevation)) < 1.5]


def test_a_hole_in_a_wall_gives_targets_at_its_centre_with_the_walls_ranges():
    m = _wall_map()
    r0, c0 = np.searchsorted(-m.elevations, 0.0), np.searchsorted(m.azimuths, math.radians(2.0))
    holed = _wall_map(hole=(slice(r0 - 10, r0 + 10), slice(c0 - 10, c0 + 10)))
    assert _near_hole(gap_targets(m, min_cells=50)) == []     # the whole wall: targets only round its rim
    targets = _near_hole(gap_targets(holed, min_cells=50))
    # the 20 x 20 cells of the hole, in one tile or in the parts the tiles cut it into
    assert sum(t.unmapped_cells for t in targets) == 400
    az = sum(t.azimuth * t.unmapped_cells for t in targets) / 400
    el = sum(t.elevation * t.unmapped_cells for t in targets) / 400
    assert math.degrees(az) == pytest.approx(2.0, abs=0.06) and math.degrees(el) == pytest.approx(0.0, abs=0.06)
    # the wall's ranges round the hole (3 m on the axis, a little more off it), widened by 15 %
    for t in targets:
        assert t.range_m[0] == pytest.approx(3.0 * 0.85, rel=0.01) and 3.0 * 1.15 < t.range_m[1] < 3.1 * 1.15
        assert np.linalg.norm(t.point_home) == pytest.approx(np.mean(t.range_m))
    tried = [(t.azimuth, t.elevation) for t in targets]
    assert _near_hole(gap_targets(holed, min_cells=50, tried=tried)) == []


def test_gap_targets_refuse_what_they_cannot_use():
    with pytest.raises(TypeError, match="surface_map must be a SurfaceMap"):
        gap_targets(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="range_margin"):
        gap_targets(SurfaceMap(), range_margin=2.0)
    assert gap_targets(SurfaceMap()) == []              # an empty map: no range to sweep about
    assert math.degrees(LONG_VIEW_RAD) == pytest.approx(3.6, abs=0.05)


# ------------------------------------------------------------------- one view's parts
def test_sweep_steps_are_spaced_by_the_peak_half_width_and_refuse_what_the_lens_cannot_focus(calibration):
    cal = calibration.at(ZOOM_MAX_M)
    steps = sweep_steps_for(cal, (3.0, 3.6), 2.8, max_frames=200)
    half = CORE_BLUR_PX / blur_px_per_step(cal, 2.8)
    assert np.median(np.diff(steps)) == pytest.approx(half, rel=0.2)
    assert cal.distance(steps[-1]) == pytest.approx(3.0, rel=0.01) and cal.distance(steps[0]) == pytest.approx(
        3.6, rel=0.01)
    assert sweep_steps_for(cal, (1.5, 4.5), 2.8, max_frames=20).size == 20
    with pytest.raises(FocusRangeError, match="outside what the lens can focus at 105 mm"):
        sweep_steps_for(cal, (0.5, 0.8), 2.8)          # nearer than the lens's closest focus (about 1 m)
    with pytest.raises(ValueError, match=r"range_m must be \(near, far\) with near < far"):
        sweep_steps_for(cal, (3.0, 2.0), 2.8)


def test_windows_are_kept_where_neighbours_agree_and_pixels_interpolated_between_them():
    depth = np.full((8, 8), 3.0) + np.linspace(0, 0.07, 8)[None, :]   # a slanted plane: 1 % per window
    depth[4, 4] = 1.5                                                 # a mixed window
    depth[0, 7] = np.nan
    kept = agreeing_windows(depth)
    assert not kept[4, 4] and not kept[0, 7] and kept[2, 2] and kept.sum() == 62
    windows = [(r * 64, c * 64, 64, 64) for r in range(8) for c in range(8)]
    pixels = pixel_depths(np.where(kept, depth, np.nan), windows)
    # between window centres the plane is linear: the interpolation gives it exactly
    cols = np.arange(32, 448)
    expected = 3.0 + 0.01 * (cols - 31.5) / 64.0
    assert np.allclose(pixels[96, cols], expected, atol=1e-9)
    assert np.isnan(pixels[4 * 64 + 32, 4 * 64 + 32])                 # round the dropped window
    step = np.where(np.arange(8)[None, :] < 4, 2.0, 3.0) * np.ones((8, 1))
    across = pixel_depths(step, windows)
    assert np.isnan(across[100, 4 * 64 - 10]) and np.isfinite(across[100, 100])   # no depth across an edge


class _Swept:
    """A focus grid's sweep alone: criterion values (k, n, m) at focus steps (k,)."""

    def __init__(self, steps, values):
        self.sweep_steps, self.values = np.asarray(steps), np.asarray(values, float)


def test_a_peak_at_an_end_of_the_sweep_is_a_bound_not_a_depth(calibration):
    cal = calibration.at(ZOOM_MAX_M)
    steps = np.array([300, 310, 320, 330, 340])              # swept in this order; larger steps focus nearer
    assert cal.distance(340) < cal.distance(300)
    rising = [1.0, 2.0, 3.0, 4.0, 5.0]                       # largest at the nearest step
    falling = rising[::-1]                                   # largest at the farthest
    peaked = [1.0, 3.0, 5.0, 3.0, 1.0]
    flat = [5.0, 5.0, 5.0, 5.0, 5.1]                         # a blank window: no prominence
    values = np.array([rising, falling, peaked, flat]).T.reshape(5, 2, 2)
    grid = _Swept(steps, values)
    assert bracketed_peaks(grid).tolist() == [[False, False], [True, False]]
    ends = sweep_end_depths(grid, cal)
    assert ends[0, 0] == pytest.approx(float(cal.distance(340))) and ends[0, 1] == pytest.approx(
        float(cal.distance(300)))
    assert np.isnan(ends[1]).all()                           # bracketed, or blank
    assert nearer_than_sweep(grid, cal).tolist() == [[True, False], [False, False]]
    # the order of the sweep does not matter
    order = [4, 0, 3, 1, 2]
    shuffled = _Swept(steps[order], values[order])
    assert np.array_equal(bracketed_peaks(shuffled), bracketed_peaks(grid))
    assert np.allclose(sweep_end_depths(shuffled, cal), ends, equal_nan=True)


def test_windows_across_a_depth_edge_are_found_on_both_sides():
    depth = np.full((6, 6), 3.0)
    depth[:, :2] = 1.5                                       # a near surface on the left two columns
    depth[0, 5] = np.nan
    depth[5, 5] = 3.2                                        # 6.7 %: a slant, not an edge
    edge = depth_edge_windows(depth)
    assert edge[:, 1].all() and edge[:, 2].all()             # both sides of the edge
    assert not edge[:, 0].any() and not edge[:, 3:].any()    # a missing neighbour or a slant is no edge
    assert edge.sum() == 12


def test_pixels_beyond_the_outermost_window_centres_get_no_depth_unless_asked():
    windows = [(r * 64, c * 64, 64, 64) for r in range(8) for c in range(8)]
    depth = np.full((8, 8), 3.0)
    inner = pixel_depths(depth, windows)
    assert np.isnan(inner[:32]).all() and np.isnan(inner[:, 480:]).all()     # centres at 31.5 .. 479.5
    assert np.isfinite(inner[32:480, 32:480]).all()
    assert np.isfinite(pixel_depths(depth, windows, beyond_centres=True)).all()


def test_a_point_behind_a_surface_in_its_direction_is_hidden():
    d = directions_from_angles(np.radians([0.0, 1.0]), np.radians([0.0, 0.0]))
    surface = d[:1] * 1.5                               # a surface at 1.5 m straight ahead
    points = np.vstack([d[0] * 3.0, d[0] * 1.52, d[1] * 3.0])
    assert hidden_behind(points, surface, margin=0.04).tolist() == [True, False, False]
    assert hidden_behind(points, np.zeros((0, 3))).tolist() == [False, False, False]


# --------------------------------------------------------------------- one aimed view
def test_a_long_view_beside_a_pole_keeps_accurate_depths_and_nothing_home_cannot_see(calibration):
    """Thin occluders: the wall just beside pole_4 (0.85 m right, 2.5 m ahead, the wall at 3.5 m)."""
    scene = load_scene(REPO / "scenes" / "thin_occluders.toml")
    world = VirtualHead(scene, seed=3)
    view = monocular_view(world.device, calibration, (1.24, 0.0, 3.5), range_m=(3.0, 4.2))
    assert world.device.state.zoom == pytest.approx(ZOOM_MIN_M) and view.state.zoom == pytest.approx(ZOOM_MAX_M)
    assert view.frames == world.device.frames_grabbed == 28      # 17 at 105 mm and 11 at 17.5 mm (measured)
    truth = world.truth.maps("left", view.state)
    objects = {scene.object_names[i] for i in np.unique(truth["object_id"]) if i >= 0}
    assert objects == {"rear_wall", "pole_4"}
    kept = np.isfinite(view.P_left).all(axis=2) & (view.confidence > 0)
    rel = (view.P_left[..., 2] - truth["depth"]) / truth["depth"]
    # measured: 79 896 pixels kept, all within 0.15 % of the true depth
    assert kept.sum() > 60000 and np.abs(rel[kept]).max() < 0.005
    assert np.all(view.sigma_m[kept] > 0) and np.all(np.isnan(view.sigma_m[~kept]))

    def home_sees(P_left):
        az, el, r = angles_from_points(transform_points(camera2home(view.state, "left"), P_left))
        t, _ = true_ranges(scene, directions_from_angles(az, el))
        return np.abs(r - t) <= 0.05 * t

    assert home_sees(view.P_left[kept]).all()           # measured: not one kept point is hidden from home
    # without the line-of-sight test many of the kept depths would have been the wall behind the pole
    g = view.grid
    measured = np.where(bracketed_peaks(g), g.depth_m, np.nan)
    beside = np.where(np.isfinite(measured), measured, sweep_end_depths(g, calibration.at(ZOOM_MAX_M)))
    windows = agreeing_windows(measured) & ~depth_edge_windows(beside)
    before = pixel_depths(np.where(windows, measured, np.nan), g.cell_windows)
    dropped = np.isfinite(before) & ~kept
    rows, cols = np.nonzero(dropped)
    P = pixel_directions(ZOOM_MAX_M, rows, cols) * before[rows, cols][:, None]
    assert view.pixels_hidden == dropped.sum() > 50000
    assert np.mean(~home_sees(P)) > 0.5                 # measured 0.61: conservative, but it drops the hidden


def test_a_view_the_head_cannot_aim_or_focus_moves_nothing(calibration, lab_world):
    from vsrlib.common.head import MotorLimitError

    state = lab_world.device.state
    with pytest.raises(MotorLimitError):
        monocular_view(lab_world.device, calibration, (0.0, -3.0, 1.0), range_m=(2.0, 3.0))   # tilt past 30 deg
    with pytest.raises(FocusRangeError):
        monocular_view(lab_world.device, calibration, (0.0, 0.0, 0.7), range_m=(0.6, 0.8))
    assert lab_world.device.state == state and lab_world.device.frames_grabbed == 0


# ------------------------------------------------------------------------ the fill
def test_a_fill_adds_accurate_cells_to_the_loops_map_and_says_what_it_cost(calibration, lab_scene):
    world = VirtualHead(lab_scene, seed=0)
    run = reconstruct(world.device, calibration, fixations=1, mode="full_grid", progress=False)
    before = run.map.copy()
    frames0 = world.device.frames_grabbed
    fill = fill_by_monocular_focus(world.device, calibration, run.map, options=MonocularOptions(aims=2))
    assert list(fill.log.columns) == list(FILL_COLUMNS) and len(fill.log) == 2
    assert fill.frames == world.device.frames_grabbed - frames0 > 0
    assert world.device.state.zoom == pytest.approx(ZOOM_MIN_M)
    assert np.array_equal(run.map.mapped, before.mapped)          # the loop's map is not changed
    assert np.all(fill.map.mapped >= before.mapped)                # and every cell it held is kept
    assert fill.cells_new == int(fill.map.mapped.sum() - before.mapped.sum())
    field = tuple(run.parameters["field_rad"])
    added = added_cell_errors(before, fill.map, world.truth, field=field)
    # measured (quick calibration): 2 views, 86 frames, 1 110 cells, all within 1 %, coverage +0.92 points
    assert added["cells"] > 800 and added["within_1pct"] >= 0.98 and added["gross_fraction"] <= 0.01
    m = fill_metrics(world, before, fill, field=field)
    assert m["coverage_gain"] > 0.007 and m["frames_per_coverage_point"] == pytest.approx(
        m["frames"] / (100 * m["coverage_gain"]))
    assert set(fill.map.cue_grid()[fill.map.mapped & ~before.mapped].ravel()) == {1}   # cue 'focus'


def test_a_fill_at_35_mm_sees_more_per_frame_through_a_modelled_calibration(calibration, lab_scene):
    assert not any(abs(z - 0.035) < 1e-9 for z in calibration.zooms_m)   # calibrated at 105 and 17.5 mm only
    world = VirtualHead(lab_scene, seed=0)
    run = reconstruct(world.device, calibration, fixations=1, mode="full_grid", progress=False)
    before = run.map.copy()
    fill = fill_by_monocular_focus(world.device, calibration, run.map, options=MonocularOptions(aims=2, zoom_m=0.035))
    assert len(fill.log) == 2 and set(fill.log["reason"]) == {"merged"}
    assert world.device.state.zoom == pytest.approx(ZOOM_MIN_M)
    field = tuple(run.parameters["field_rad"])
    added = added_cell_errors(before, fill.map, world.truth, field=field)
    # measured: 37 frames, 4 359 cells added, 98.7 % within 1 %, none beyond 5 %, coverage +3.58 points
    # (the same two views at 105 mm: 86 frames, 1 110 cells, all within 1 %, +0.92 points)
    assert fill.frames < 60 and added["cells"] > 3000
    assert added["within_1pct"] >= 0.96 and added["gross_fraction"] <= 0.005
    assert fill_metrics(world, before, fill, field=field)["coverage_gain"] > 0.025


def test_fill_options_are_checked():
    with pytest.raises(ValueError, match="aims"):
        MonocularOptions(aims=-1)
    with pytest.raises(ValueError, match="zoom_m"):
        MonocularOptions(zoom_m=0.2)
    with pytest.raises(ValueError, match="f_number"):
        MonocularOptions(f_number=1.0)
    with pytest.raises(ValueError, match="agreement"):
        MonocularOptions(zoom_m=0.035, agreement=0.0)
    with pytest.raises(ValueError, match="grid"):
        MonocularOptions(grid=(0, 4))
    with pytest.raises(TypeError, match="options must be a MonocularOptions"):
        fill_by_monocular_focus(None, None, SurfaceMap(), options={"aims": 2})
