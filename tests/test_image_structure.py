"""Tests of the image-structure target criteria 2 and 5 of Section 4.1.2 (vsrlib.observer.select.image_structure)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from vsrlib.common import head
from vsrlib.common.optics import focal_length_px
from vsrlib.common.transforms import transform_points
from vsrlib.observer.map import surface_map as sm
from vsrlib.observer.map.field import directions_from_angles
from vsrlib.observer.map.patch import SurfacePatch
from vsrlib.observer.select import image_structure as ims
from vsrlib.observer.select import targets as tg
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene

REPO = Path(__file__).resolve().parents[1]
DEG = math.pi / 180.0
STATE = head.HeadState()
LEFT, RIGHT = head.left_cam2home(STATE), head.right_cam2home(STATE)
F_PX = focal_length_px(head.ZOOM_MIN_M)


def add(m, P, fixation=0):
    m.add_patch(SurfacePatch(P, np.ones(len(P)), fixation, "stereo", LEFT, RIGHT, 0.0175))


def frontal(z, az_deg, el_deg, resolution=0.1 * DEG):
    """Cell-centre points of the frontal plane at depth z over a rectangle of directions."""
    (a0, a1), (e0, e1) = np.radians(az_deg), np.radians(el_deg)
    az, el = np.meshgrid(np.arange(a0 + resolution / 2, a1, resolution),
                         np.arange(e0 + resolution / 2, e1, resolution))
    d = directions_from_angles(az.ravel(), el.ravel())
    return d * (z / d[:, 2])[:, None]


def camera_points(rc, depth, cam2home=LEFT):
    """Home-frame points that project to pixels ``rc`` (N, 2) (row, col) at ``depth`` (m) in a camera."""
    rc = np.asarray(rc, float).reshape(-1, 2)
    P_cam = np.stack([(rc[:, 1] - 255.5) / F_PX * depth, (rc[:, 0] - 255.5) / F_PX * depth,
                      np.full(len(rc), depth)], axis=1)
    return transform_points(cam2home, P_cam)


def noisy(image, sigma, seed):
    g = np.asarray(image, float) + np.random.default_rng(seed).normal(0.0, sigma, np.shape(image))
    return np.clip(np.rint(g), 0, 255).astype(np.uint8)


def half_textured(seed=1):
    """512 x 512 8-bit image: a strong random texture in the left half, blank (grey 120) in the right, noise 1."""
    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.normal(0.0, 40.0, (512, 512)), (0, 0), 1.5)
    base = np.full((512, 512), 120.0)
    base[:, :256] += texture[:, :256]
    return noisy(base, 1.0, seed + 1)


# ------------------------------------------------------------------------------- criterion 2
def test_gradient_energy_of_a_ramp_and_its_usable_pixels():
    a = 1.5                                               # grey levels per column
    ramp = np.tile(np.arange(40) * a, (30, 1))
    energy, usable = ims.gradient_energy(ramp)
    # the 3 x 3 Sobel of a ramp: (1 + 2 + 1) x 2 a in x, 0 in y
    np.testing.assert_allclose(energy[1:-1, 1:-1], (8 * a) ** 2, rtol=1e-12)
    assert not usable[0].any() and not usable[:, -1].any() and usable[1:-1, 1:-1].all()
    valid = np.ones(ramp.shape, bool)
    valid[10, 10] = False                                 # a hole: its 3 x 3 neighbourhood is not usable
    _, usable = ims.gradient_energy(ramp, valid=valid)
    assert np.count_nonzero(~usable[9:12, 9:12]) == 9 and usable[8, 8] and usable[12, 12]


def test_noise_floor_is_the_sensor_noise_where_the_image_is_smooth():
    rng = np.random.default_rng(4)
    flat = 100.0 + rng.normal(0.0, 2.0, (256, 256))
    assert ims.noise_floor_sigma(flat) == pytest.approx(2.0, rel=0.06)
    # texture in half the image does not raise the estimate (the smooth tiles give it)
    img = half_textured(seed=5)
    assert ims.noise_floor_sigma(img) == pytest.approx(1.0, rel=0.1)
    # a smooth grey-level gradient is not noise (Immerkaer's mask is blind to planar grey levels)
    assert ims.noise_floor_sigma(np.add.outer(np.arange(256.0), np.arange(256.0)) * 0.4) == 0.5
    # only tiles inside the mask count: noise of 4 grey levels on the left, 1 on the right
    two = 100.0 + np.concatenate([rng.normal(0.0, 4.0, (256, 128)), rng.normal(0.0, 1.0, (256, 128))], axis=1)
    left_only = np.zeros(two.shape, bool)
    left_only[:, :120] = True
    assert ims.noise_floor_sigma(two) == pytest.approx(1.0, rel=0.06)
    assert ims.noise_floor_sigma(two, valid=left_only) == pytest.approx(4.0, rel=0.06)


def test_score_of_a_grating_against_the_noise_scale():
    """S = x / (x + half_snr), x = mean Sobel energy / (24 sigma^2) - 1, for a known grating."""
    A, period, sigma = 3.0, 17, 1.2
    w = 2 * math.pi / period
    cols = np.arange(512)
    grating = np.tile(128.0 + A * np.sin(w * cols), (512, 1))
    # the Sobel of A sin(w x): 8 A sin(w) cos(w x); its mean square over whole periods 32 A^2 sin^2(w)
    excess = 32 * A ** 2 * math.sin(w) ** 2 / (24 * sigma ** 2) - 1.0
    half_width = math.atan(25 / F_PX)                    # a 51 px window: 3 whole periods
    P = camera_points([[256, 255], [100, 400]], 3.0)
    S = ims.image_structure_score(grating, LEFT, P, noise_sigma=sigma, half_width=half_width, half_snr=4.0)
    np.testing.assert_allclose(S, excess / (excess + 4.0), rtol=1e-9)
    # the same grating at a quarter of the contrast is below the noise's energy: 0
    faint = np.tile(128.0 + A / 4 * np.sin(w * cols), (512, 1))
    assert np.all(ims.image_structure_score(faint, LEFT, P, noise_sigma=sigma, half_width=half_width) == 0.0)


def test_textured_region_scores_high_and_blank_region_low():
    img = half_textured()
    # candidate points in front of the left camera of the head at pan 0, at 3 m and at 2 m
    rc = [[256, 100], [150, 180], [400, 60], [256, 400], [150, 350], [400, 450]]
    for depth in (2.0, 3.0):
        S = ims.image_structure_score(img, LEFT, camera_points(rc, depth))
        assert np.all(S[:3] > 0.8) and np.all(S[3:] < 0.1), S        # measured 0.91..0.93 and 0
    # pose matters: the same pixels seen from the right camera's pose are other points
    S_right = ims.image_structure_score(img, RIGHT, camera_points(rc, 3.0, RIGHT))
    np.testing.assert_allclose(S_right, ims.image_structure_score(img, LEFT, camera_points(rc, 3.0)))
    # the window straddling the two halves scores in between
    middle = ims.image_structure_score(img, LEFT, camera_points([[256, 256]], 3.0))[0]
    assert 0.1 < middle < 0.9


def test_candidates_the_image_does_not_show_get_the_neutral_score():
    img = half_textured()
    ahead = camera_points([[256, 100]], 3.0)[0]
    behind = LEFT[:3, 3] - (ahead - LEFT[:3, 3])           # behind the camera
    off_image = camera_points([[256, 900]], 3.0)[0]        # 388 px right of the sensor's edge
    edge = camera_points([[256, 520]], 3.0)[0]             # 16 of the window's 51 columns on the image
    S = ims.image_structure_score(img, LEFT, np.stack([ahead, behind, off_image, edge]))
    assert S[0] > 0.8 and S[1] == S[2] == S[3] == ims.NEUTRAL_SCORE == 0.5
    S = ims.image_structure_score(img, LEFT, np.stack([behind, off_image]), outside=0.2)
    assert np.all(S == 0.2)
    assert ims.image_structure_score(img, LEFT, np.zeros((0, 3))).shape == (0,)


def test_invalid_pixels_of_a_rectified_image_are_not_texture():
    """The black border of a rectified image would be a strong edge; the valid mask leaves it out."""
    img = noisy(np.full((512, 512), 140.0), 1.0, 9)
    img[:, :200] = 0                                        # no source pixels there
    valid = np.zeros(img.shape, bool)
    valid[:, 200:] = True
    P = camera_points([[256, 215]], 3.0)                    # the window spans the border
    assert ims.image_structure_score(img, LEFT, P, noise_sigma=1.0)[0] > 0.95
    assert ims.image_structure_score(img, LEFT, P, noise_sigma=1.0, valid=valid)[0] < 0.1
    # a window lying mostly on invalid pixels is not measured
    P_out = camera_points([[256, 185]], 3.0)
    assert ims.image_structure_score(img, LEFT, P_out, noise_sigma=1.0, valid=valid)[0] == ims.NEUTRAL_SCORE


def test_rendered_blank_board_and_textured_box_of_the_low_texture_scene():
    """Ground truth from the renderer: windows wholly on the blank board against windows on textured surfaces."""
    scene = load_scene(REPO / "scenes" / "low_texture.toml")
    world = VirtualHead(scene, seed=11)
    world.device.move(pan=-12 * DEG, tilt=0.0, vergence=0.0, zoom=head.ZOOM_MIN_M)
    world.device.move(focus=world.truth.best_focus_step(3.0, head.ZOOM_MIN_M))     # focused on the board
    image = world.device.grab("left")
    cam2home = head.camera2home(world.device.state, "left")
    truth = world.truth.maps("left")
    P = world.truth.points_home("left")
    rows, cols = (a.ravel() for a in np.mgrid[40:472:12, 40:472:12])
    objects = truth["object_id"]
    pure = np.array([np.all(objects[r - 26:r + 27, c - 26:c + 27] == objects[r, c]) for r, c in zip(rows, cols)])
    S = ims.image_structure_score(image, cam2home, P[rows, cols])
    on_board = pure & (objects[rows, cols] == scene.object_index("blank_board"))
    on_box = pure & (objects[rows, cols] == scene.object_index("box_in_front"))
    assert on_board.sum() > 100 and on_box.sum() > 20
    # measured (seeds 11-13): board 90th percentile <= 0.014 (a few windows next to the near box's
    # blurred edge score up to 0.9), box 10th percentile 0.983; the noise estimate 1.04-1.05
    assert np.percentile(S[on_board], 90) < 0.1 and np.percentile(S[on_box], 10) > 0.9
    assert ims.noise_floor_sigma(image) == pytest.approx(1.0, rel=0.15)       # the renderer's read noise


# ------------------------------------------------------------------------------- criterion 5
def step_map():
    """A near plate (2.0 m, az -6..0 deg) touching a far wall patch (3.0 m, az 0..6 deg), el -2..2 deg."""
    m = sm.SurfaceMap(azimuth_range=(-15 * DEG, 15 * DEG), elevation_range=(-8 * DEG, 8 * DEG))
    add(m, np.concatenate([frontal(2.0, (-6, 0), (-2, 2)), frontal(3.0, (0, 6), (-2, 2))]))
    return m


def test_boundary_score_prefers_the_near_side_of_a_known_depth_step():
    m = step_map()
    b = m.border()
    S = ims.boundary_score(m, b.rows, b.cols)
    radius = ims.DEFAULT_BOUNDARY_RADIUS_RAD
    near = b.range < 2.5
    dist = np.abs(b.azimuth)                                 # angular distance from the step (az 0)
    close, away = dist < radius - 0.3 * DEG, dist > radius + 0.1 * DEG
    # beside the step: 1 on the near plate, 0 on the far wall; away from it, no boundary
    assert np.all(S[close & near] == 1.0) and np.all(S[close & ~near] == 0.0)
    assert (close & near).sum() > 20 and (close & ~near).sum() > 20
    assert np.all(S[away] == ims.NEUTRAL_SCORE)
    # a smaller disc finds the boundary only closer to the step
    S_small = ims.boundary_score(m, b.rows, b.cols, radius=0.5 * DEG)
    assert np.all(S_small[dist > 0.6 * DEG] == ims.NEUTRAL_SCORE) and np.all(S_small[(dist < 0.3 * DEG) & near] == 1)
    # a jump smaller than the threshold asked for is no boundary
    assert np.all(ims.boundary_score(m, b.rows, b.cols, discontinuity=0.6) == ims.NEUTRAL_SCORE)


def test_no_boundary_on_a_slanted_surface_a_same_range_gap_or_a_speck():
    m = sm.SurfaceMap(azimuth_range=(-15 * DEG, 15 * DEG), elevation_range=(-8 * DEG, 8 * DEG))
    # a plane seen at grazing incidence (74..84 deg): its range grows up to 1.7 % per 0.1 deg cell,
    # less than the map's discontinuity (5 %), and over 30 % within 2 deg, in one segment
    az, el = np.meshgrid(np.arange(-5.95, 4, 0.1) * DEG, np.arange(-1.95, 2, 0.1) * DEG)
    d = directions_from_angles(az.ravel(), el.ravel())
    n = np.array([math.sin(80 * DEG), 0.0, -math.cos(80 * DEG)])
    t = -2.0 * math.cos(80 * DEG) / (d @ n)                                  # 2 m straight ahead
    add(m, d * t[:, None])
    b = m.border()
    assert len(np.unique(m.segments()[m.mapped])) == 1
    assert np.ptp(b.range) > 0.3 * np.min(b.range)
    jumps = np.abs(np.diff(np.log(m.range_grid()), axis=1))                  # between neighbouring cells
    assert 0.01 < np.nanmax(jumps) < m.discontinuity
    assert np.all(ims.boundary_score(m, b.rows, b.cols) == ims.NEUTRAL_SCORE)
    # two patches of one wall with a gap between them: other segments, but no depth jump
    w = sm.SurfaceMap(azimuth_range=(-15 * DEG, 15 * DEG), elevation_range=(-8 * DEG, 8 * DEG))
    add(w, np.concatenate([frontal(3.0, (-6, -0.5), (-2, 2)), frontal(3.0, (0.5, 6), (-2, 2))]))
    b = w.border()
    assert np.all(ims.boundary_score(w, b.rows, b.cols) == ims.NEUTRAL_SCORE)
    # a speck of 4 cells at another range beside a plate is fewer than min_cells (5)
    s = sm.SurfaceMap(azimuth_range=(-15 * DEG, 15 * DEG), elevation_range=(-8 * DEG, 8 * DEG))
    add(s, np.concatenate([frontal(3.0, (-6, 0), (-2, 2)), frontal(2.0, (0.0, 0.2), (2.0, 2.2))]))
    b = s.border()
    plate = b.range > 2.5                                  # (the speck's own cells see the plate behind them)
    np.testing.assert_array_equal(ims.boundary_score(s, b.rows, b.cols, min_cells=5)[plate], ims.NEUTRAL_SCORE)
    assert np.any(ims.boundary_score(s, b.rows, b.cols, min_cells=4)[plate] == 0.0)


def lab_truth_map():
    """The lab scene as the home origin sees it over az -8..8, el -6..6 deg (ray cast truth), and the object ids."""
    scene = load_scene(REPO / "scenes" / "lab.toml")
    m = sm.SurfaceMap(azimuth_range=(-20 * DEG, 20 * DEG), elevation_range=(-12 * DEG, 12 * DEG))
    AZ, EL = np.meshgrid(np.arange(-7.95, 8, 0.1) * DEG, np.arange(5.95, -6, -0.1) * DEG)
    d = directions_from_angles(AZ, EL).reshape(-1, 3)
    hits = scene.raycast(np.zeros(3), d)
    add(m, d * hits.t[:, None])
    ids = np.full(m.shape, -1)
    rows, cols, _ = m.cell_index(AZ.ravel(), EL.ravel())
    ids[rows, cols] = hits.object_id
    return scene, m, ids


def test_the_lab_barrel_is_the_near_side_of_its_boundary_with_the_wall():
    scene, m, ids = lab_truth_map()
    b = m.border()
    S = ims.boundary_score(m, b.rows, b.cols)
    barrel, wall = scene.object_index("barrel"), scene.object_index("rear_wall")
    on = ids[b.rows, b.cols]
    # barrel border cells within 1 deg of a wall cell score 1, wall border cells within 1 deg of the barrel 0
    AZ = m.azimuths[b.cols]
    barrel_az = m.azimuths[np.nonzero((ids == barrel).any(axis=0))[0]]
    near_edge = np.abs(AZ[:, None] - barrel_az[[0, -1]][None]).min(axis=1) < 1.0 * DEG
    assert np.all(S[(on == barrel) & near_edge] == 1.0) and np.all(S[(on == wall) & near_edge] == 0.0)
    assert np.count_nonzero((on == barrel) & near_edge) > 10 and np.count_nonzero((on == wall) & near_edge) > 10


# ------------------------------------------------------------------------------- in select_target
def both_nan(a, b) -> bool:
    return isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)


def test_zero_weights_give_exactly_the_old_choice_on_the_lab_map():
    """With k5 = k6 = 0 (or k5 without an image) every field of the choice is the one without the new terms."""
    _, m, _ = lab_truth_map()
    P0 = directions_from_angles(-3 * DEG, 5 * DEG) * 3.6
    Pi = directions_from_angles(4 * DEG, -2 * DEG) * 3.6
    image = half_textured()
    for opts in ({}, {"k4": tg.DEFAULT_K4, "unmapped_per": "view"}, {"k1": 0.0, "k2": 0.3, "k3": 1.0}):
        plain = tg.select_target(m, Pi, P0, **opts)
        zero = tg.select_target(m, Pi, P0, **opts, k5=0.0, k6=0.0, image=image, image_cam2home=LEFT)
        unused = tg.select_target(m, Pi, P0, **opts, k5=1.0)                  # k5 without an image
        assert plain.found
        for other in (zero, unused):
            a, b = plain.as_dict(), other.as_dict()
            assert a.keys() == b.keys()
            for key in set(a) - {"k5"}:
                assert a[key] == b[key] or both_nan(a[key], b[key]), key
        assert unused.k5 == 1.0 and math.isnan(unused.image_structure) and unused.term_image == 0.0
        assert math.isnan(zero.image_structure) and math.isnan(zero.boundary)
        assert zero.term_image == zero.term_boundary == 0.0
        assert zero.score == plain.f + plain.term_unmapped


def test_boundary_term_moves_the_choice_to_the_nearer_object():
    scene, m, ids = lab_truth_map()
    P0 = directions_from_angles(-3.0 * DEG, 5.9 * DEG) * 3.6       # on the wall, left of the barrel, top edge
    plain = tg.select_target(m, P0, P0, k1=0.0, k2=0.0, k3=1.0)
    barrel = scene.object_index("barrel")

    def on(choice):
        return ids[m.cell_index(choice.border_azimuth, choice.border_elevation)[:2]]

    assert on(plain) == scene.object_index("rear_wall")
    boundary = tg.select_target(m, P0, P0, k1=0.0, k2=0.0, k3=1.0, k6=0.5)
    assert on(boundary) == barrel and boundary.boundary == 1.0 and boundary.term_boundary == 0.0
    assert boundary.score == pytest.approx(boundary.f)
    # the wall's candidate the plain run chose sits on the far side: its term would be k6 (1 - 0)
    row, col, _ = m.cell_index(plain.border_azimuth, plain.border_elevation)
    assert ims.boundary_score(m, np.array([row]), np.array([col]))[0] == 0.0
    assert plain.f < boundary.f < plain.f + 0.5
    assert boundary.k6 == 0.5 and plain.k6 == 0.0 and math.isnan(plain.boundary)


def test_image_term_moves_the_choice_towards_the_texture():
    m = sm.SurfaceMap(azimuth_range=(-25 * DEG, 25 * DEG), elevation_range=(-12 * DEG, 12 * DEG))
    add(m, frontal(3.0, (-4, 4), (-2, 2)))
    P = directions_from_angles(0.0, 0.0) * 3.0
    rng = np.random.default_rng(3)
    base = np.full((512, 512), 120.0)
    base[200:310, 425:] += cv2.GaussianBlur(rng.normal(0.0, 40.0, (512, 512)), (0, 0), 1.5)[200:310, 425:]
    image = noisy(base, 1.0, 4)                     # texture only right of the plate, about az 5 deg, el 0
    plain = tg.select_target(m, P, P, k1=1.0, k2=0.0, k3=0.0)
    assert abs(plain.border_elevation) > 1.5 * DEG               # by range: the top or bottom edge
    textured = tg.select_target(m, P, P, k1=1.0, k2=0.0, k3=0.0, k5=1.0, image=image, image_cam2home=LEFT)
    np.testing.assert_allclose(textured.outward, [1.0, 0.0], atol=1e-9)          # the right edge
    assert textured.image_structure > 0.8 and textured.k5 == 1.0
    assert textured.term_image == pytest.approx(1.0 - textured.image_structure)
    assert textured.score == pytest.approx(textured.f + textured.term_image)
    # the plain choice's view is blank: its S2 would be near 0
    plain_point = directions_from_angles(plain.target_azimuth, plain.target_elevation) * plain.range_m
    assert ims.image_structure_score(image, LEFT, plain_point[None])[0] < 0.1


def test_bad_input_is_refused():
    img = half_textured()
    P = camera_points([[256, 100]], 3.0)
    with pytest.raises(ValueError, match="image must be a 2-D grey image"):
        ims.image_structure_score(np.zeros((4, 4, 3)), LEFT, P)
    with pytest.raises(ValueError, match="valid must be a bool array of the image's shape"):
        ims.image_structure_score(img, LEFT, P, valid=np.ones((5, 5), bool))
    with pytest.raises(ValueError, match="cam2home must be a rigid transform"):
        ims.image_structure_score(img, 2 * LEFT, P)
    with pytest.raises(ValueError, match=r"points_home must be finite points \(N, 3\)"):
        ims.image_structure_score(img, LEFT, P[:, :2])
    with pytest.raises(ValueError, match="zoom_m must be"):
        ims.image_structure_score(img, LEFT, P, zoom_m=17.5)                     # mm by mistake
    with pytest.raises(ValueError, match="half_snr must be > 0"):
        ims.image_structure_score(img, LEFT, P, half_snr=0.0)
    with pytest.raises(ValueError, match="outside must be >= 0.0 and <= 1.0"):
        ims.image_structure_score(img, LEFT, P, outside=2.0)
    with pytest.raises(ValueError, match="half_width must be"):
        ims.image_structure_score(img, LEFT, P, half_width=25.0)                 # px by mistake
    with pytest.raises(ValueError, match="noise_sigma must be > 0"):
        ims.image_structure_score(img, LEFT, P, noise_sigma=0.0)
    with pytest.raises(ValueError, match="image must be at least 34 x 34 px"):
        ims.noise_floor_sigma(np.zeros((20, 20)))
    with pytest.raises(ValueError, match="valid must hold at least one whole"):
        ims.noise_floor_sigma(img, valid=np.zeros(img.shape, bool))
    m = step_map()
    with pytest.raises(ValueError, match=r"rows must be \(N,\) integer cell indices"):
        ims.boundary_score(m, np.array([10_000]), np.array([0]))
    with pytest.raises(ValueError, match="rows and cols must have the same shape"):
        ims.boundary_score(m, np.array([1, 2]), np.array([0]))
    with pytest.raises(ValueError, match="radius must be"):
        ims.boundary_score(m, np.array([1]), np.array([1]), radius=2.0)          # degrees by mistake
    with pytest.raises(ValueError, match="min_cells must be >= 1"):
        ims.boundary_score(m, np.array([1]), np.array([1]), min_cells=0)
    with pytest.raises(TypeError, match="surface_map must be a SurfaceMap"):
        ims.boundary_score(None, np.array([1]), np.array([1]))
    Q = directions_from_angles(0.0, 0.0) * 3.0
    with pytest.raises(ValueError, match="k5 must be >= 0"):
        tg.select_target(m, Q, Q, k5=-1.0)
    with pytest.raises(ValueError, match="k6 must be a finite number >= 0"):
        tg.select_target(m, Q, Q, k6=math.nan)
    with pytest.raises(ValueError, match="image_cam2home must be given with image"):
        tg.select_target(m, Q, Q, k5=1.0, image=img)
    with pytest.raises(ValueError, match="image_cam2home and image_valid go with an image"):
        tg.select_target(m, Q, Q, image_cam2home=LEFT)
    with pytest.raises(ValueError, match="image_cam2home must be a rigid transform"):
        tg.select_target(m, Q, Q, k5=1.0, image=img, image_cam2home=np.eye(4) * 2)
    with pytest.raises(ValueError, match="image_valid must be a bool array"):
        tg.select_target(m, Q, Q, k5=1.0, image=img, image_cam2home=LEFT, image_valid=np.ones(3))
    with pytest.raises(ValueError, match="image must be a 2-D grey image"):
        tg.select_target(m, Q, Q, k5=1.0, image=np.zeros(3), image_cam2home=LEFT)
    with pytest.raises(ValueError, match="image_zoom_m must be"):
        tg.select_target(m, Q, Q, k5=1.0, image=img, image_cam2home=LEFT, image_zoom_m=17.5)
    with pytest.raises(ValueError, match="boundary_radius must be"):
        tg.select_target(m, Q, Q, k6=1.0, boundary_radius=2.0)
    with pytest.raises(ValueError, match="k5 must be >= 0"):
        tg.TargetWeights(k5=-0.5)
    assert tg.TargetWeights().k5 == tg.TargetWeights().k6 == 0.0
