"""Tests of the composite surface map and occlusion prediction (Sections 4, 5; Figure 3)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vsrlib.common import head
from vsrlib.common.transforms import invert_transform, transform_points
from vsrlib.observer.map import surface_map as sm
from vsrlib.observer.map.field import angles_from_points, directions_from_angles
from vsrlib.observer.map.io import load_map, save_map, write_ply
from vsrlib.observer.map.occlusion import count_occluders, line_of_sight_blocked, predict_occlusion
from vsrlib.observer.map.patch import SurfacePatch, patch_from_camera_points
from vsrlib.observer.map.range_prediction import predict_range

DEG = math.pi / 180.0
STATE = head.HeadState()
LEFT, RIGHT = head.left_cam2home(STATE), head.right_cam2home(STATE)
ZOOM = 0.0175


# ---------------------------------------------------------------------------- helpers
def plane_points(normal, point, az_range_deg, el_range_deg, *, per_cell=1.0, resolution=0.1 * DEG, rng=None,
                 noise=0.0):
    """Points of a plane seen from home over a rectangle of directions.

    ``per_cell`` > 1 samples random directions (that many per 0.1 deg cell on
    average); otherwise the cell centres of a grid aligned with the map's.
    ``noise`` is a relative range noise (standard deviation).
    """
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    (a0, a1), (e0, e1) = np.radians(az_range_deg), np.radians(el_range_deg)
    if per_cell > 1:
        count = int(per_cell * (a1 - a0) * (e1 - e0) / resolution ** 2)
        az = rng.uniform(a0, a1, count)
        el = rng.uniform(e0, e1, count)
    else:
        az_c = np.arange(a0 + resolution / 2, a1, resolution)
        el_c = np.arange(e0 + resolution / 2, e1, resolution)
        az, el = (v.ravel() for v in np.meshgrid(az_c, el_c))
    d = directions_from_angles(az, el)
    t = (n @ np.asarray(point, float)) / (d @ n)
    if noise:
        t = t * (1.0 + noise * rng.standard_normal(t.size))
    return d * t[:, None]


def patch(P, *, confidence=None, fixation=0, cue="stereo"):
    c = np.ones(len(P)) if confidence is None else np.broadcast_to(confidence, (len(P),)).astype(float)
    return SurfacePatch(P, c, fixation, cue, LEFT, RIGHT, ZOOM)


def plane_distance(P, normal, point):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    return (P - np.asarray(point, float)) @ n


def small_map(**kw):
    return sm.SurfaceMap(azimuth_range=(-20 * DEG, 20 * DEG), elevation_range=(-12 * DEG, 12 * DEG), **kw)


# ---------------------------------------------------------------------- conventions
def test_directions_and_angles_round_trip():
    rng = np.random.default_rng(1)
    az, el = rng.uniform(-1.5, 1.5, 100), rng.uniform(-1.2, 1.2, 100)
    r = rng.uniform(0.5, 5.0, 100)
    P = directions_from_angles(az, el) * r[:, None]
    az2, el2, r2 = angles_from_points(P)
    np.testing.assert_allclose([az2, el2, r2], [az, el, r], atol=1e-12)
    # azimuth positive to the right (+x), elevation positive up (-y)
    np.testing.assert_allclose(directions_from_angles(10 * DEG, 0.0)[0], math.sin(10 * DEG))
    assert directions_from_angles(0.0, 10 * DEG)[1] < 0


def test_grid_geometry_and_is_mapped():
    m = small_map()
    assert m.shape == (240, 400)
    assert m.azimuths[0] == pytest.approx(-20 * DEG + 0.05 * DEG)
    assert m.elevations[0] == pytest.approx(12 * DEG - 0.05 * DEG)  # row 0 is the top
    P = plane_points([0, 0, -1], [0, 0, 3.0], (-2, 2), (-1, 1))
    m.add_patch(patch(P))
    assert m.n_mapped == 40 * 20
    got = m.is_mapped(np.array([0.0, 3 * DEG, 0.0, 30 * DEG]), np.array([0.0, 0.0, 1.5 * DEG, 0.0]))
    assert got.tolist() == [True, False, False, False]


# ------------------------------------------------------------------------- merging
def test_merging_two_overlapping_patches_of_a_plane_gives_the_plane():
    rng = np.random.default_rng(7)
    normal, point = [0.35, -0.2, -1.0], [0.0, 0.0, 3.0]
    noise = 0.003
    P1 = plane_points(normal, point, (-10, 2), (-5, 5), per_cell=4, rng=rng, noise=noise)
    P2 = plane_points(normal, point, (-2, 10), (-5, 5), per_cell=4, rng=rng, noise=noise)
    m = small_map()
    r1 = m.add_patch(patch(P1, confidence=rng.uniform(0.5, 1.0, len(P1)), fixation=0))
    r2 = m.add_patch(patch(P2, confidence=rng.uniform(0.5, 1.0, len(P2)), fixation=1))
    assert r1.n_new == r1.n_cells and r1.n_merged == 0
    # the overlap (-2..2 deg of azimuth) is merged, nothing rejected
    assert r2.n_merged == pytest.approx(40 * 100, rel=0.05)
    assert r2.n_rejected == r2.n_replaced == 0
    mp = m.points()
    assert set(np.unique(mp.fixation)) == {0, 1}
    # every cell's point lies on the plane; a least-squares plane through them is the plane
    dist = plane_distance(mp.points_home, normal, point)
    d_unit = mp.points_home / mp.range[:, None]
    n_unit = np.asarray(normal) / np.linalg.norm(normal)
    sigma_point = np.sqrt(np.mean((noise * mp.range * (d_unit @ n_unit)) ** 2))   # one point: ~9 mm
    assert np.sqrt(np.mean(dist ** 2)) < 0.6 * sigma_point       # about 4 points averaged per cell
    centroid = mp.points_home.mean(axis=0)
    _, _, vt = np.linalg.svd(mp.points_home - centroid, full_matrices=False)
    n_true = np.asarray(normal) / np.linalg.norm(normal)
    assert abs(abs(vt[2] @ n_true) - 1.0) < 1e-5           # normal within 0.26 deg
    assert abs(plane_distance(centroid[None], normal, point)[0]) < 5e-4
    # cells seen twice average two estimates: smaller residuals than cells seen once
    twice = mp.count == 2
    assert np.count_nonzero(twice) > 3000
    rms_twice = np.sqrt(np.mean(dist[twice] ** 2))
    rms_once = np.sqrt(np.mean(dist[~twice] ** 2))
    assert rms_twice < 0.85 * rms_once


def test_disagreeing_estimate_rejected_unless_more_confident():
    normal, point = [0, 0, -1], [0, 0, 3.0]
    P = plane_points(normal, point, (-3, 3), (-2, 2))
    m = small_map()
    m.add_patch(patch(P, confidence=0.8, fixation=0))
    before = m.range_grid()
    far = P * 1.2
    weak = m.add_patch(patch(far, confidence=0.3, fixation=1))
    assert weak.n_rejected == weak.n_cells == len(P)
    np.testing.assert_array_equal(m.range_grid(), before)
    strong = m.add_patch(patch(np.repeat(far, 2, axis=0), confidence=1.0, fixation=2, cue="focus"))
    assert strong.n_replaced == len(P)
    mp = m.points()
    assert np.all(mp.fixation == 2) and np.all(mp.cue_names == "focus")
    np.testing.assert_allclose(np.sort(mp.range), np.sort(np.linalg.norm(far, axis=1)), rtol=1e-12)
    assert len(m.history) == 3


def test_within_patch_outliers_are_dropped_by_the_weighted_median():
    d = directions_from_angles(0.02 * DEG, 0.03 * DEG)       # all four in one cell
    P = np.stack([d * 2.50, d * 2.51, d * 2.49, d * 3.60])
    m = small_map()
    rep = m.add_patch(patch(P))
    assert rep.n_cells == 1 and rep.n_inconsistent == 1
    assert m.points().range[0] == pytest.approx(2.50, abs=1e-9)


def test_patch_from_camera_points_is_a_rigid_transform_keeping_pixels():
    state = head.command(head.HeadState(), pan=10 * DEG, tilt=-3 * DEG)
    L, R = head.left_cam2home(state), head.right_cam2home(state)
    H, W = 6, 8
    rows, cols = np.mgrid[0:H, 0:W]
    P_left = np.stack([(cols - 4.0) * 0.01, (rows - 3.0) * 0.01, np.full((H, W), 2.5)], axis=-1)
    conf = np.full((H, W), 0.9)
    P_left[1, 2] = np.nan
    conf[4, 5] = 0.0
    p = patch_from_camera_points(P_left, conf, L, R, zoom_m=ZOOM, fixation=3, origin=(100, 200))
    assert len(p) == H * W - 2
    valid = np.ones((H, W), bool)
    valid[1, 2] = valid[4, 5] = False
    np.testing.assert_allclose(p.points_home, transform_points(L, P_left[valid]), atol=1e-12)
    np.testing.assert_array_equal(p.rows, rows[valid] + 100)
    np.testing.assert_array_equal(p.cols, cols[valid] + 200)
    # back to the camera frame: the same points
    np.testing.assert_allclose(transform_points(invert_transform(L), p.points_home), P_left[valid], atol=1e-12)
    assert p.fixation == 3 and p.cue == "stereo"


# ---------------------------------------------------------------------- bad input
def test_bad_patches_are_refused_with_clear_errors():
    P = plane_points([0, 0, -1], [0, 0, 3.0], (-1, 1), (-1, 1))
    ones = np.ones(len(P))
    with pytest.raises(ValueError, match=r"points_home must have shape \(N, 3\)"):
        SurfacePatch(P[:, :2], ones, 0, "stereo", LEFT, RIGHT, ZOOM)
    with pytest.raises(ValueError, match="confidence must have shape"):
        SurfacePatch(P, ones[:-1], 0, "stereo", LEFT, RIGHT, ZOOM)
    with pytest.raises(ValueError, match="within 0..1"):
        SurfacePatch(P, ones * 1.5, 0, "stereo", LEFT, RIGHT, ZOOM)
    with pytest.raises(ValueError, match="zero for every point"):
        SurfacePatch(P, ones * 0, 0, "stereo", LEFT, RIGHT, ZOOM)
    with pytest.raises(ValueError, match="cue must be one of"):
        SurfacePatch(P, ones, 0, "sonar", LEFT, RIGHT, ZOOM)
    with pytest.raises(ValueError, match="fixation must be an integer >= 0"):
        SurfacePatch(P, ones, -1, "stereo", LEFT, RIGHT, ZOOM)
    with pytest.raises(ValueError, match="left_cam2home must be a rigid transform"):
        SurfacePatch(P, ones, 0, "stereo", LEFT * 2, RIGHT, ZOOM)
    with pytest.raises(ValueError, match="right_cam2home must be a 4 x 4"):
        SurfacePatch(P, ones, 0, "stereo", LEFT, RIGHT[:3], ZOOM)
    with pytest.raises(ValueError, match="points_home must be finite"):
        SurfacePatch(np.full((3, 3), np.nan), np.ones(3), 0, "stereo", LEFT, RIGHT, ZOOM)
    with pytest.raises(ValueError, match="P_left has no valid point"):
        patch_from_camera_points(np.full((4, 4, 3), np.nan), np.ones((4, 4)), LEFT, RIGHT, zoom_m=ZOOM,
                                    fixation=0)
    with pytest.raises(ValueError, match=r"P_left must have shape \(H, W, 3\)"):
        patch_from_camera_points(np.zeros((4, 3)), np.ones(4), LEFT, RIGHT, zoom_m=ZOOM, fixation=0)
    with pytest.raises(TypeError, match="add_patch needs a SurfacePatch"):
        small_map().add_patch(P)


def test_bad_map_parameters_are_refused():
    with pytest.raises(ValueError, match="resolution must be at most 5 deg"):
        sm.SurfaceMap(resolution=0.1)                                # degrees by mistake
    with pytest.raises(ValueError, match="azimuth_range must be"):
        sm.SurfaceMap(azimuth_range=(-45, 45))
    with pytest.raises(ValueError, match="relative_tolerance must be > 0"):
        sm.SurfaceMap(relative_tolerance=-0.1)
    with pytest.raises(ValueError, match="neighbours must be >= 3"):
        predict_range(small_map(), 0.0, 0.0, neighbours=1)


# ---------------------------------------------------------- segments and the border
def test_segments_split_at_depth_discontinuities():
    m = small_map()
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 2.5], (-4, 0), (-2, 2))))
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 3.6], (0, 4), (-2, 2))))
    labels = m.segments()
    near = labels[m.is_mapped(*np.meshgrid(m.azimuths, m.elevations)) & (m.range_grid() < 3.0)]
    far = labels[m.range_grid() > 3.0]
    assert len(np.unique(near)) == 1 and len(np.unique(far)) == 1 and near[0] != far[0]
    assert labels.max() == 1


def test_border_is_the_perimeter_with_outward_directions():
    m = small_map()
    P = plane_points([0, 0, -1], [0, 0, 3.0], (-5, 5), (-3, 3))
    az, el, _ = angles_from_points(P)
    hole = (np.abs(az) < 0.12 * DEG) & (np.abs(el) < 0.12 * DEG)   # 2 x 2 dropout inside
    speck = plane_points([0, 0, -1], [0, 0, 3.0], (10, 10.2), (8, 8.2))  # 2 x 2 isolated cells
    m.add_patch(patch(np.concatenate([P[~hole], speck])))
    b = m.border()
    # 100 x 60 cells: the perimeter has 2 * (100 + 60) - 4 cells; the hole and the speck are not border
    assert len(b) == 2 * (100 + 60) - 4
    assert np.all(np.abs(b.azimuth) <= 5 * DEG) and np.all(np.abs(b.elevation) <= 3 * DEG)
    np.testing.assert_allclose(np.linalg.norm(b.outward, axis=1), 1.0)
    left = np.isclose(b.azimuth, -4.95 * DEG) & (np.abs(b.elevation) < 2.5 * DEG)
    top = np.isclose(b.elevation, 2.95 * DEG) & (np.abs(b.azimuth) < 4.5 * DEG)
    np.testing.assert_allclose(b.outward[left], [[-1.0, 0.0]] * np.count_nonzero(left), atol=1e-9)
    np.testing.assert_allclose(b.outward[top], [[0.0, 1.0]] * np.count_nonzero(top), atol=1e-9)
    assert b.filled[m.cell_index(0.0, 0.0)[:2]]                 # the hole counts as mapped
    assert not np.any(m.border(min_hole_cells=5).filled[m.cell_index(10.1 * DEG, 8.1 * DEG)[:2]])


# ---------------------------------------------------------------- extrapolation
@pytest.mark.parametrize("normal", [[0, 0, -1], [math.sin(35 * DEG), 0, -math.cos(35 * DEG)],
                                    [0, -math.sin(40 * DEG), -math.cos(40 * DEG)], [0.3, 0.25, -1.0]],
                         ids=["frontal", "slanted-azimuth", "slanted-elevation", "oblique"])
def test_predict_range_extends_a_plane_past_the_border(normal):
    point = [0.0, 0.0, 3.0]
    m = small_map()
    m.add_patch(patch(plane_points(normal, point, (-8, 0), (-4, 4))))
    az = np.array([0.5, 1.0, 2.0, 1.0, 1.0]) * DEG
    el = np.array([0.0, 0.0, 0.0, 2.0, -3.0]) * DEG
    pred = predict_range(m, az, el, full_output=True)
    d = directions_from_angles(az, el)
    n = np.asarray(normal) / np.linalg.norm(normal)
    true = (n @ point) / (d @ n)
    assert np.all(pred.method == 1)                               # a plane fit, not the fallback
    np.testing.assert_allclose(pred.range, true, rtol=1e-6)
    np.testing.assert_allclose(pred.points_home, d * true[:, None], rtol=1e-6)
    # with 0.3% range noise the extrapolation 1 deg past the border is still within 0.5%
    noisy = small_map()
    noisy.add_patch(patch(plane_points(normal, point, (-8, 0), (-4, 4), per_cell=3,
                                       rng=np.random.default_rng(3), noise=0.003)))
    np.testing.assert_allclose(predict_range(noisy, az[:2], el[:2]), true[:2], rtol=0.005)


def test_predict_range_follows_the_nearest_surface_and_falls_back_when_grazing():
    m = small_map()
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 2.5], (-6, -1), (-3, 3))))   # near plate
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 3.6], (1, 6), (-3, 3))))     # far wall
    r = predict_range(m, np.array([-0.6, 0.6]) * DEG, np.zeros(2))
    np.testing.assert_allclose(r, [2.5 / math.cos(0.6 * DEG), 3.6 / math.cos(0.6 * DEG)], rtol=1e-6)
    # seeded from a wall cell, the same direction extends the wall instead of the plate
    wall_cell = m.cell_index(1.05 * DEG, 0.05 * DEG)[:2]
    seeded = predict_range(m, -0.6 * DEG, 0.0, seed_cells=(wall_cell[0][None], wall_cell[1][None]))
    np.testing.assert_allclose(seeded, 3.6 / math.cos(0.6 * DEG), rtol=1e-6)
    with pytest.raises(ValueError, match="seed_cells must be two integer arrays"):
        predict_range(m, np.zeros(2), np.zeros(2), seed_cells=(np.zeros(1, int), np.zeros(1, int)))
    # a floor seen at grazing incidence (85 deg from its normal): the plane is not trusted
    floor = small_map()
    floor.add_patch(patch(plane_points([0, -1, 0], [0, 0.3, 0], (-3, 3), (-11, -5.5))))
    pred = predict_range(floor, 0.0, -5.0 * DEG, full_output=True)
    assert pred.method == 2 and np.isfinite(pred.range)
    # nothing within the search radius: NaN
    assert np.isnan(predict_range(m, 15 * DEG, 10 * DEG))


# ------------------------------------------------------------------ Figure 3
def figure3_map():
    """Box A (a far frontal surface, z = 3.6) and box B (near, z = 2.5) as in Figure 3.

    B's left edge is at x = 0. A is mapped only where both cameras see it: the right
    camera's ray past B's left edge meets A at x_A = 0.14 - 0.14 * 3.6 / 2.5.
    """
    x_a = 0.14 - 0.14 * 3.6 / 2.5
    m = sm.SurfaceMap(azimuth_range=(-15 * DEG, 15 * DEG), elevation_range=(-10 * DEG, 10 * DEG))
    AZ, EL = np.meshgrid(m.azimuths, m.elevations)
    d = directions_from_angles(AZ, EL).reshape(-1, 3)

    def frontal(z, x0, x1):
        P = d * (z / d[:, 2])[:, None]
        return P, (P[:, 0] >= x0) & (P[:, 0] <= x1) & (np.abs(P[:, 1]) <= 0.3)

    PA, in_a = frontal(3.6, -1.0, x_a)
    PB, in_b = frontal(2.5, 0.0, 0.5)
    m.add_patch(patch(np.concatenate([PA[in_a & ~in_b], PB[in_b]])))
    return m, x_a, AZ, EL


def test_occlusion_prediction_on_the_geometry_of_figure_3():
    m, x_a, AZ, EL = figure3_map()
    occ = predict_occlusion(m, LEFT, RIGHT, ZOOM)
    # B's left side region is seen by the left camera and not by the right one
    assert occ.any and occ.hidden_from_right.sum() > 0 and occ.hidden_from_left.sum() == 0
    assert np.all(occ.transitions[:, 0] == 0)                     # found in the left image
    # the unmapped directions between A and B (from home) are the occluded region
    truth = (AZ > math.atan2(x_a, 3.6)) & (AZ < 0.0) & (np.abs(EL) < math.atan2(0.3, 3.6))
    hit = np.count_nonzero(occ.occluded & truth)
    assert hit / np.count_nonzero(truth) > 0.9                    # recall
    assert hit / np.count_nonzero(occ.occluded) > 0.9             # precision
    assert not np.any(occ.occluded & m.mapped)
    assert occ.is_occluded(-0.5 * DEG, 0.0) and not occ.is_occluded(-5 * DEG, 0.0)
    dirs = occ.directions
    assert dirs.shape == (np.count_nonzero(occ.occluded), 2)
    mask = occ.pixel_mask("left")
    assert mask.shape == (512, 512) and mask.any() and not occ.pixel_mask("right").any()
    # the occluded pixels of the left image lie between the images of A's edge and B's edge
    cols = np.nonzero(mask[256])[0]
    col_a = head_project(LEFT, [x_a, 0.0, 3.6])[1]
    col_b = head_project(LEFT, [0.0, 0.0, 2.5])[1]
    assert col_a - occ.bin_px <= cols.min() and cols.max() <= col_b + occ.bin_px


def head_project(cam2home, P_home):
    from vsrlib.common.optics import project
    return project(transform_points(invert_transform(cam2home), np.asarray(P_home, float)), ZOOM)


def test_no_occlusion_predicted_when_both_cameras_see_the_gap():
    # B moved right (x 0.31..0.44 m) so that the wall between A (x <= 0.19 m) and B is
    # visible to both cameras: A and B are separated in both images
    m = sm.SurfaceMap(azimuth_range=(-15 * DEG, 15 * DEG), elevation_range=(-10 * DEG, 10 * DEG))
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 3.6], (-10, 3), (-4, 4))))
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 2.5], (7, 10), (-4, 4))))
    occ = predict_occlusion(m, LEFT, RIGHT, ZOOM)
    for labels in (occ.left_labels, occ.right_labels):          # both surfaces in view on one row
        assert set(np.unique(labels[labels.shape[0] // 2])) == {-1, 0, 1}
    assert not occ.any and not occ.occluded.any() and len(occ.transitions) == 0


def test_line_of_sight_blocked_by_the_near_box():
    m, x_a, _, _ = figure3_map()
    wall_point = np.array([0.03, 0.0, 3.6])      # behind B's left edge as seen from the right
    assert line_of_sight_blocked(m, wall_point, RIGHT)
    assert not line_of_sight_blocked(m, wall_point, LEFT)
    # a point on the mapped surface itself is not hidden, nor one in front of everything
    got = line_of_sight_blocked(m, np.array([[-0.5, 0.0, 3.6], [0.2, 0.0, 2.0]]), RIGHT[:3, 3])
    assert got.tolist() == [False, False]
    with pytest.raises(ValueError, match="viewpoint must be a point"):
        line_of_sight_blocked(m, wall_point, np.zeros(2))


def test_count_occluders_counts_nearer_points_on_each_line_of_sight():
    # from the origin: three points on the z axis nearer than (1 - 5%) of 4 m, one at the
    # target's own distance, one behind it; one point on the line to (1, 0, 4) at half its distance
    cloud = np.array([[0, 0, 1.0], [0, 0, 2.0], [0, 0, 3.0], [0, 0, 4.0], [0, 0, 5.0], [0.5, 0, 2.0]])
    Q = np.array([[0, 0, 4.0], [1.0, 0, 4.0], [0, 1.0, 4.0]])
    counts = count_occluders(cloud, Q, np.zeros(3), 1 * DEG, 0.05)
    assert counts.tolist() == [3, 1, 0]
    # without the margin the point at the target's distance is still not nearer; a wider cone
    # about (1, 0, 4) (14 deg from the z axis) takes in none of the axis points at 10 deg
    assert count_occluders(cloud, Q, np.zeros(3), 10 * DEG, 0.0).tolist() == [3, 1, 0]
    # the viewpoint moved onto the far side: only the point at 5 m lies between it and (0, 0, 4)
    assert count_occluders(cloud, Q[:1], np.array([0, 0, 6.0]), 1 * DEG, 0.05).tolist() == [1]


# ------------------------------------------------------------ export, copy, save
def parse_ply(path):
    lines = open(path, encoding="ascii").read().splitlines()
    assert lines[0] == "ply" and lines[1] == "format ascii 1.0"
    end = lines.index("end_header")
    counts = {ln.split()[1]: int(ln.split()[2]) for ln in lines[:end] if ln.startswith("element")}
    props = [ln.split()[-1] for ln in lines[:end] if ln.startswith("property") and "list" not in ln]
    body = lines[end + 1:]
    nv = counts["vertex"]
    V = np.array([[float(x) for x in ln.split()] for ln in body[:nv]]).reshape(nv, len(props))
    F = np.array([[int(x) for x in ln.split()] for ln in body[nv:nv + counts.get("face", 0)]], dtype=np.int64)
    assert len(body) == nv + counts.get("face", 0)
    return props, V, F.reshape(-1, 4)


def test_ply_round_trip(tmp_path):
    m = small_map()
    m.add_patch(patch(plane_points([0.2, 0, -1], [0, 0, 3.0], (-2, 0), (-1, 1)), confidence=0.7, fixation=0))
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 2.0], (0, 2), (-1, 1)), confidence=0.9, fixation=4,
                      cue="focus"))
    path = write_ply(m, tmp_path / "map.ply")
    assert [p.name for p in tmp_path.iterdir()] == ["map.ply"]     # no temporary file left
    props, V, F = parse_ply(path)
    assert props == ["x", "y", "z", "weight", "fixation", "cue"]
    mp = m.points()
    np.testing.assert_allclose(V[:, :3], mp.points_home, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(V[:, 3], mp.weight, rtol=1e-5)
    np.testing.assert_array_equal(V[:, 4], mp.fixation)
    np.testing.assert_array_equal(V[:, 5], mp.cue)
    assert set(V[:, 5]) == {0, 1}
    # triangles: 2 per 2 x 2 block of cells within each surface, none across the depth edge
    assert np.all(F[:, 0] == 3)
    verts, faces = m.to_mesh()
    np.testing.assert_array_equal(F[:, 1:], faces)
    assert len(faces) == 2 * (2 * 19 * 19)
    assert np.all(np.ptp(np.linalg.norm(verts[faces], axis=2), axis=1) < 0.1)
    props2, V2, F2 = parse_ply(write_ply(m, tmp_path / "points.ply", faces=False))
    assert len(V2) == len(mp) and len(F2) == 0


def test_save_load_and_copy(tmp_path):
    m = small_map()
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 3.0], (-2, 2), (-1, 1)), confidence=0.6, fixation=2))
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 3.0], (0, 4), (-1, 1)), confidence=0.8, fixation=3,
                      cue="vergence"))
    path = save_map(m, tmp_path / "map.npz")
    m2 = load_map(path)
    assert m2.shape == m.shape and m2.extent == pytest.approx(m.extent)
    for grid in ("range_grid", "weight_grid", "fixation_grid", "cue_grid", "count_grid"):
        np.testing.assert_array_equal(getattr(m2, grid)(), getattr(m, grid)())
    assert m2.history == m.history
    c = m.copy()
    c.add_patch(patch(plane_points([0, 0, -1], [0, 0, 3.0], (5, 6), (-1, 1))))
    assert c.n_mapped > m.n_mapped and m.n_mapped == m2.n_mapped
    assert len(c.history) == 3 and len(m.history) == 2
    with pytest.raises(ValueError, match="saved as .npz"):
        save_map(m, tmp_path / "map.txt")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cannot read a surface map"):
        load_map(tmp_path / "junk.npz")
    saved = dict(np.load(path))
    meta = json.loads(str(saved["meta"]))
    np.savez(tmp_path / "future.npz", **{**saved, "meta": np.array(json.dumps({**meta, "format_version": 99}))})
    with pytest.raises(ValueError, match="surface map format 99, this code reads 1"):
        load_map(tmp_path / "future.npz")
    np.savez(tmp_path / "other.npz", rows=saved["rows"])
    with pytest.raises(ValueError, match="not a surface map file"):
        load_map(tmp_path / "other.npz")


def test_cell_state_accessors():
    m = small_map()
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 3.0], (-1, 1), (-1, 1)), confidence=0.5, fixation=1))
    view = m.cell_points
    with pytest.raises(ValueError):
        view[0, 0, 0] = 1.0                                          # read-only
    mapped = m.mapped
    np.testing.assert_array_equal(view[mapped], m.point_grid()[mapped])
    assert not view[~mapped].any()                                   # zeros where unmapped
    cells = m.mapped_cells()
    assert set(cells) == {"rows", "cols", *sm.CELL_ARRAYS} and len(cells["rows"]) == m.n_mapped == 400
    rebuilt = sm.SurfaceMap.from_mapped_cells(cells, azimuth_min=m.azimuth_min, elevation_max=m.elevation_max,
                                              shape=m.shape, resolution=m.resolution,
                                              relative_tolerance=m.relative_tolerance,
                                              discontinuity=m.discontinuity, history=m.history)
    for grid in ("range_grid", "weight_grid", "fixation_grid", "cue_grid", "count_grid", "segments"):
        np.testing.assert_array_equal(getattr(rebuilt, grid)(), getattr(m, grid)())


def test_map_functions_refuse_a_non_map():
    for call in (lambda: predict_range("map", 0.0, 0.0), lambda: predict_occlusion(None, LEFT, RIGHT, ZOOM),
                 lambda: line_of_sight_blocked([], np.zeros(3), LEFT)):
        with pytest.raises(TypeError, match="surface_map must be a SurfaceMap"):
            call()


def test_to_pyvista():
    pytest.importorskip("pyvista")
    m = small_map()
    m.add_patch(patch(plane_points([0, 0, -1], [0, 0, 3.0], (-1, 1), (-1, 1))))
    poly = m.to_pyvista()
    assert poly.n_points == m.n_mapped == 400 and poly.n_cells == 2 * 19 * 19
    np.testing.assert_allclose(poly.point_data["range"], m.points().range)


def test_a_million_directions():
    m = sm.SurfaceMap.for_travel_range()
    assert m.n_cells > 1_500_000
    rng = np.random.default_rng(0)
    P = plane_points([0, 0, -1], [0, 0, 3.0], (-60, 60), (-25, 25), per_cell=1.0)
    rep = m.add_patch(patch(P, confidence=rng.uniform(0.2, 1.0, len(P))))
    assert len(P) > 500_000 and rep.n_new == len(P) and m.n_mapped == len(P)
    b = m.border()
    assert len(b) == 2 * (1200 + 500) - 4
    assert np.isfinite(predict_range(m, 61 * DEG, 0.0))
