"""The virtual imaging system (Section 6.1; docs/architecture.md, "Images"), against truth computed
here, independently of the renderer.

* depth: our own pinhole camera (pan, tilt, vergence worked out by hand) and our own
  line-plane, slab and line-cylinder algebra for the lab scene;
* aiming: our own trigonometry for pan, tilt and vergence;
* defocus: our own disk blur (the disk's transfer function 2 J1(pi d rho) / (pi d rho),
  applied by FFT), fitted to rendered frontal planes, against c = D |s - v| / v;
* focus: our own gradient-energy sharpness.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage, optimize
from scipy.special import j1

from vsrlib.common import optics
from vsrlib.common.head import (PAN_STEP_RAD, TILT_STEP_RAD, VERGENCE_STEP_RAD, HeadState, command,
                         left_cam2home, right_cam2home)
from vsrlib.world.render import VirtualHead, centre_window
from vsrlib.world.scene import scene_from_dict
from vsrlib.common.transforms import invert_transform, transform_points

DEG = math.pi / 180.0
PITCH = 6.6e-3 / 512
CENTRE = 255.5          # principal point (row and col) of the 512 x 512 sensor
TELE = 0.105
WIDE = 0.0175


# ----------------------------------------------------------- own camera and scene
def own_camera(state, side):
    """Optic point and the camera's right, down and forward axes in home, by hand:
    vergence turns each camera inward about its vertical axis, then tilt (positive
    up) about the platform's x axis, then pan (positive right) about home y."""
    p, t, v = state.pan, state.tilt, state.vergence(side)
    inward = 1.0 if side == "left" else -1.0       # the left camera turns towards +x
    head = {"optic": np.array([-0.14 * inward, 0.0, 0.0]),
            "right": np.array([math.cos(v), 0.0, -inward * math.sin(v)]),
            "down": np.array([0.0, 1.0, 0.0]),
            "forward": np.array([inward * math.sin(v), 0.0, math.cos(v)])}

    def to_home(x):
        x = np.array([x[0], x[1] * math.cos(t) - x[2] * math.sin(t), x[1] * math.sin(t) + x[2] * math.cos(t)])
        return np.array([x[0] * math.cos(p) + x[2] * math.sin(p), x[1], -x[0] * math.sin(p) + x[2] * math.cos(p)])

    return {k: to_home(x) for k, x in head.items()}


def own_pixel_ray(cam, zoom, row, col):
    f = zoom / PITCH
    d = cam["right"] * (col - CENTRE) / f + cam["down"] * (row - CENTRE) / f + cam["forward"]
    return cam["optic"], d / np.linalg.norm(d)


def own_project(cam, zoom, P):
    rel = P - cam["optic"]
    x, y, z = rel @ cam["right"], rel @ cam["down"], rel @ cam["forward"]
    f = zoom / PITCH
    return CENTRE + f * y / z, CENTRE + f * x / z


def hit_plane_z(o, d, z, x_range, y_range):
    if d[2] == 0:
        return math.inf
    t = (z - o[2]) / d[2]
    P = o + t * d
    return t if t > 0 and x_range[0] <= P[0] <= x_range[1] and y_range[0] <= P[1] <= y_range[1] else math.inf


def hit_box(o, d, lo, hi):
    """Slab method: the latest entry into the three slabs, if before the earliest exit."""
    t_enter, t_exit = -math.inf, math.inf
    for k in range(3):
        if d[k] == 0:
            if not lo[k] <= o[k] <= hi[k]:
                return math.inf
            continue
        a, b = sorted(((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]))
        t_enter, t_exit = max(t_enter, a), min(t_exit, b)
    return t_enter if 0 < t_enter <= t_exit else math.inf


def hit_barrel(o, d, cx=0.02, cz=2.62, r=0.12, y0=-0.35, y1=0.30):
    best = math.inf
    ox, oz = o[0] - cx, o[2] - cz
    a, b, c = d[0] ** 2 + d[2] ** 2, 2 * (d[0] * ox + d[2] * oz), ox ** 2 + oz ** 2 - r ** 2
    disc = b * b - 4 * a * c
    if disc >= 0 and a > 0:
        t = (-b - math.sqrt(disc)) / (2 * a)
        if t > 0 and y0 <= o[1] + t * d[1] <= y1:
            best = t
    for yc in (y0, y1):
        if d[1] != 0:
            t = (yc - o[1]) / d[1]
            if 0 < t < best and (ox + t * d[0]) ** 2 + (oz + t * d[2]) ** 2 <= r * r:
                best = t
    return best


def own_lab_raycast(o, d):
    """(name, range) of the nearest lab-scene surface along a ray, from docs/architecture.md's table."""
    candidates = {
        "rear_wall": hit_plane_z(o, d, 3.6, (-3.0, 3.0), (-1.5, 1.0)),
        "table": hit_box(o, d, (-1.2, 0.30, 2.00), (1.2, 1.00, 3.40)),
        "barrel": hit_barrel(o, d),
        "box": hit_box(o, d, (0.30, 0.00, 2.90), (0.70, 0.30, 3.20)),
    }
    name = min(candidates, key=candidates.get)
    return (name, candidates[name]) if math.isfinite(candidates[name]) else (None, math.inf)


# ------------------------------------------------------------------------ 1. depth
DEPTH_STATES = {   # name: (commands, the surfaces in view)
    "rest, 17.5 mm": (dict(zoom=WIDE), {"rear_wall", "table", "barrel", "box"}),
    "pan 3, tilt -4, verged, 50 mm": (dict(pan=3 * DEG, tilt=-4 * DEG, vergence_left=2 * DEG, vergence_right=1 * DEG,
                                           zoom=0.05), {"rear_wall", "table", "barrel", "box"}),
    "pan 5.5, tilt -2.5, verged, 105 mm": (dict(pan=5.5 * DEG, tilt=-2.5 * DEG, vergence=0.5 * DEG, zoom=TELE),
                                           {"rear_wall", "barrel", "box"}),
}
TARGETS = {"rear_wall": [(-0.6, -0.5, 3.6), (0.9, 0.2, 3.6)], "barrel": [(0.02, -0.1, 2.5), (-0.05, 0.2, 2.51)],
           "box": [(0.5, 0.15, 2.9), (0.62, 0.05, 2.9)], "table": [(-0.4, 0.3, 2.5), (0.9, 0.3, 2.3)]}


@pytest.mark.parametrize("name", list(DEPTH_STATES))
def test_depth_of_known_pixels_matches_analytic_intersection(lab_world, name):
    commands, in_view = DEPTH_STATES[name]
    state = command(HeadState(), **commands)
    ids = {n: i for i, n in enumerate(lab_world.truth.scene.object_names)}
    checked = {n: 0 for n in ids}
    rng = np.random.default_rng(11)
    for side in ("left", "right"):
        truth = lab_world.truth.maps(side, state)
        cam = own_camera(state, side)
        # pixels on chosen surface points, plus random pixels
        pixels = [(round(r), round(c)) for pts in TARGETS.values() for P in pts
                  for r, c in [own_project(cam, state.zoom, np.array(P))] if 0 <= r < 511.5 and 0 <= c < 511.5]
        pixels += [tuple(p) for p in rng.integers(0, 512, size=(300, 2))]
        for row, col in pixels:
            o, d = own_pixel_ray(cam, state.zoom, row, col)
            surface, rng_m = own_lab_raycast(o, d)
            if surface is None:
                assert truth["object_id"][row, col] == -1 and np.isinf(truth["depth"][row, col])
                continue
            assert truth["object_id"][row, col] == ids[surface], (side, row, col, surface)
            assert abs(truth["range"][row, col] - rng_m) < 1e-6
            assert abs(truth["depth"][row, col] - rng_m * (d @ cam["forward"])) < 1e-6
            checked[surface] += 1
    # every surface in view was checked, at chosen and random pixels
    assert {n for n, k in checked.items() if k >= 2} == in_view, checked


def test_rear_wall_depth_is_exactly_its_distance_at_rest(lab_world):
    """At rest the wall is frontal: every wall pixel has depth 3.6 m, including the centre."""
    maps = lab_world.truth.maps("left")
    wall = maps["object_id"] == lab_world.truth.scene.object_index("rear_wall")
    assert wall[255:257, 255:257].all() and wall.mean() > 0.4
    np.testing.assert_allclose(maps["depth"][wall], 3.6, atol=1e-9)
    # range grows off axis as 1 / cos of the angle to the axis
    rows, cols = np.nonzero(wall)
    off_axis = np.hypot(rows - CENTRE, cols - CENTRE) * PITCH / WIDE
    np.testing.assert_allclose(maps["range"][wall], 3.6 * np.sqrt(1 + off_axis ** 2), rtol=1e-12)


# ------------------------------------------------------------------------ 2. aiming
def own_fixation_angles(P):
    """Pan, tilt and symmetric vergence that put P on both optical axes (Figure 1):
    pan to P's azimuth, tilt to its elevation, verge by atan(b/2 / range)."""
    pan = math.atan2(P[0], P[2])
    ahead = math.hypot(P[0], P[2])
    tilt = math.atan2(-P[1], ahead)                    # positive tilt looks up (-y)
    return pan, tilt, math.atan2(0.14, math.hypot(ahead, P[1]))


@pytest.mark.parametrize("zoom", [TELE, WIDE])
@pytest.mark.parametrize("P", [(0.02, -0.1, 2.5), (0.5, 0.15, 2.9), (-0.8, -0.4, 3.6), (0.3, 0.0, 1.2)])
def test_aiming_at_a_point_centres_it_within_one_step(lab_world, zoom, P):
    P = np.array(P)
    pan, tilt, verge = own_fixation_angles(P)
    state = lab_world.device.move(pan=pan, tilt=tilt, vergence=verge, zoom=zoom)
    f_px = state.zoom / PITCH
    # quantisation leaves at most half a step of each motor: pan and vergence act
    # across the image, tilt along it
    bound_col = f_px * 0.5 * (PAN_STEP_RAD + VERGENCE_STEP_RAD) * 1.001
    bound_row = f_px * 0.5 * TILT_STEP_RAD * 1.001
    for cam2home in (left_cam2home(state), right_cam2home(state)):
        row, col = optics.project(transform_points(invert_transform(cam2home), P), state.zoom)
        assert abs(col - CENTRE) <= bound_col and abs(row - CENTRE) <= bound_row, (row, col)
        assert math.hypot(row - CENTRE, col - CENTRE) <= f_px * VERGENCE_STEP_RAD   # one step: 1.4 px at 105 mm


def test_one_camera_aims_by_its_own_vergence(lab_world):
    """Asymmetric vergence: the left camera alone turns to the box's front face."""
    P = np.array([0.5, 0.0, 2.9])
    verge_left = math.atan2(P[0] + 0.14, P[2])          # azimuth from the left optic point
    state = lab_world.device.move(vergence_left=verge_left, vergence_right=0.0, zoom=TELE)
    row, col = optics.project(transform_points(invert_transform(left_cam2home(state)), P), TELE)
    assert abs(row - CENTRE) < 1e-9
    assert abs(col - CENTRE) <= 0.5 * VERGENCE_STEP_RAD * TELE / PITCH * 1.001
    # the pixel's true surface point is that point, to the quantisation of the aim
    P_seen = lab_world.truth.points_home("left", window=(256, 256, 1, 1))[0, 0]
    assert np.linalg.norm(P_seen - P) < 3 * 2.9 * VERGENCE_STEP_RAD


# ---------------------------------------------------------------- 3. window = crop
WINDOWS = [(0, 0, 48, 48), (464, 464, 48, 48), (0, 464, 48, 48), (464, 0, 31, 48), (232, 232, 48, 48),
           (100, 0, 1, 512), (300, 17, 61, 5)]


def crop(image, window):
    r, c, h, w = window
    return image[r:r + h, c:c + w]


@pytest.mark.parametrize("label, commands", [
    ("17.5 mm f/1.4", dict(pan=-4 * DEG, zoom=WIDE, f_number=1.4, focus=300)),
    ("105 mm f/2.8 focused on the barrel", dict(zoom=TELE, f_number=2.8, vergence=3.2 * DEG)),
    ("105 mm f/2.8 defocused", dict(zoom=TELE, f_number=2.8, focus=900, tilt=-2 * DEG)),
])
def test_window_equals_crop_of_frame_bit_for_bit(lab_scene, label, commands):
    state = command(HeadState(), **commands)
    if "focus" not in commands:
        world = VirtualHead(lab_scene, seed=3)
        state = command(state, focus=world.truth.best_focus_step(2.5, TELE))
    frame = VirtualHead(lab_scene, seed=3).truth.render(state, "left", noise_seed=99)
    for window in WINDOWS:
        # a fresh world each time: nothing is shared with the frame's render
        part = VirtualHead(lab_scene, seed=3).truth.render(state, "left", window, noise_seed=99)
        np.testing.assert_array_equal(part, crop(frame, window), err_msg=f"{label} {window}")
    # the defocused state really is blurred (the check is not trivially about sharp images)
    if "defocused" in label:
        sharp = VirtualHead(lab_scene, seed=3).truth.sharp_image("left", state)
        assert np.abs(frame - sharp).mean() > 3


def test_grabbed_window_equals_crop_of_grabbed_frame(lab_scene):
    """Through the observer's device too: the n-th grab of two worlds with one seed."""
    a, b = VirtualHead(lab_scene, seed=21), VirtualHead(lab_scene, seed=21)
    for world in (a, b):
        world.device.move(zoom=0.06, pan=2 * DEG, focus=650, f_number=2.0)
    frame = a.device.grab("right")
    window = (10, 400, 90, 112)
    np.testing.assert_array_equal(b.device.grab("right", window), crop(frame, window))
    assert a.device.frames_grabbed == b.device.frames_grabbed == 1


# ------------------------------------------------------------------- 4. blur size
def frontal_plane(distance, *, mean=0.5, contrast=0.5, seed=17, x_max=3.0, extra=()):
    """A scene of one large textured frontal plane at ``distance`` (m), plus ``extra`` objects."""
    objects = [{"name": "plane", "type": "plane", "corner": [-3.0, -3.0, distance],
                "edge_u": [x_max + 3.0, 0.0, 0.0], "edge_v": [0.0, 6.0, 0.0],
                "texture": {"seed": seed, "mean": mean, "contrast": contrast}}]
    return scene_from_dict({"scene": {"name": f"plane at {distance} m"}, "objects": objects + list(extra)})


def own_disk_blur(image, diameter_px):
    """Uniform disk blur by FFT (periodic): transfer function 2 J1(pi d rho) / (pi d rho)."""
    fy = np.fft.fftfreq(image.shape[0])[:, None]
    fx = np.fft.fftfreq(image.shape[1])[None, :]
    x = np.pi * diameter_px * np.hypot(fx, fy)
    with np.errstate(invalid="ignore", divide="ignore"):
        otf = np.where(x > 1e-9, 2 * j1(x) / x, 1.0)
    return np.real(np.fft.ifft2(np.fft.fft2(image) * otf))


def fit_blur_diameter(rendered, sharp, guess):
    """Diameter d minimising || rendered - disk_d * sharp || over the window interior."""
    margin = int(2 * guess + 8)                          # clear of the FFT's wrap-around
    inner = (slice(margin, -margin), slice(margin, -margin))

    def cost(d):
        return np.mean((rendered[inner] - own_disk_blur(sharp, d)[inner]) ** 2)

    grid = np.geomspace(0.3 * guess, 3 * guess, 25)
    k = int(np.argmin([cost(d) for d in grid]))
    res = optimize.minimize_scalar(cost, bounds=(grid[max(k - 1, 0)], grid[min(k + 1, 24)]), method="bounded",
                                   options={"xatol": 1e-3 * guess})
    return res.x


@pytest.mark.parametrize("target_px", [0.5, 1, 2, 5, 10, 20])
def test_blur_diameter_matches_thin_lens_formula(target_px):
    distance, f, N = 2.0, TELE, 2.8
    world = VirtualHead(frontal_plane(distance), seed=1, noise_sigma=0.0)
    motor = world.truth.focus_motor
    best = world.truth.best_focus_step(distance, f)
    steps = np.arange(best, 1001)                        # focused nearer than the plane
    c = optics.blur_diameter_px(distance, motor.sensor_distance(steps, f), f, N)
    step = int(steps[np.argmin(np.abs(c - target_px))])
    c_formula = float(optics.blur_diameter_px(distance, motor.sensor_distance(step, f), f, N))
    assert abs(c_formula - target_px) < 0.2 * target_px   # the motor reaches the blur asked for
    state = command(HeadState(), zoom=f, f_number=N, focus=step)
    window = (128, 128, 256, 256)
    rendered = world.truth.render(state, "left", window, noise_sigma=0.0).astype(float)
    sharp = world.truth.sharp_image("left", state, window)
    d = fit_blur_diameter(rendered, sharp, c_formula)
    assert abs(d - c_formula) / c_formula < 0.10, (step, c_formula, d)


# ------------------------------------------------------------ 5. sharpest step
def gradient_energy(image):
    image = image.astype(float)
    return (np.diff(image, axis=0) ** 2).sum() + (np.diff(image, axis=1) ** 2).sum()


@pytest.mark.parametrize("distance", [1.6, 2.6, 3.4])
def test_sharpest_step_is_the_true_best_focus_step(distance):
    world = VirtualHead(frontal_plane(distance), seed=2, noise_sigma=0.0)
    best = world.truth.best_focus_step(distance, TELE)
    steps = np.arange(best - 6, best + 7)
    state = command(HeadState(), zoom=TELE, f_number=2.8)
    energy = [gradient_energy(world.truth.render(command(state, focus=int(k)), "left", centre_window(64),
                                                 noise_sigma=0.0)) for k in steps]
    assert abs(int(steps[np.argmax(energy)]) - best) <= 1
    # a real peak: six steps (2 px of blur) away the image is clearly less sharp
    assert max(energy[0], energy[-1]) < 0.8 * max(energy)


# -------------------------------------------------------------- 6. occlusion edges
def occlusion_world(near_z=2.6, far_z=3.0):
    """A bright near plane covering x < -0.14 (the left half of the left camera's view at
    rest) in front of a dark far plane."""
    near = {"name": "near", "type": "plane", "corner": [-3.0, -3.0, near_z], "edge_u": [2.86, 0.0, 0.0],
            "edge_v": [0.0, 6.0, 0.0], "texture": {"seed": 5, "mean": 0.9, "contrast": 0.15}}
    scene = frontal_plane(far_z, mean=0.15, contrast=0.3, extra=[near])
    return VirtualHead(scene, seed=4, noise_sigma=0.0)


def edge_distances(object_id, near_id):
    """Distance (px) of each pixel to the other side of the occlusion edge."""
    near = object_id == near_id
    return ndimage.distance_transform_edt(~near), ndimage.distance_transform_edt(near)


def test_defocused_near_edge_spreads_over_the_far_surface():
    world = occlusion_world()
    near_id = world.truth.scene.object_index("near")
    state = command(HeadState(), zoom=TELE, f_number=2.8, focus=world.truth.best_focus_step(3.0, TELE))
    window = (192, 192, 128, 128)
    rendered = world.truth.render(state, "left", window, noise_sigma=0.0).astype(float)
    sharp = world.truth.sharp_image("left", state, window)
    oid = world.truth.maps("left", state, window)["object_id"]
    to_near, _ = edge_distances(oid, near_id)            # for far pixels: distance to the near edge
    c_near = float(optics.blur_diameter_px(2.6, world.truth.focus_motor.sensor_distance(state.focus_left, TELE),
                                           TELE, 2.8))
    assert 10 < c_near < 25
    far = oid != near_id
    change = np.abs(rendered - sharp)
    beside = far & (to_near <= 3)
    untouched = far & (to_near >= c_near / 2 + 3)
    assert beside.sum() > 200 and untouched.sum() > 2000
    # the bright near edge spills tens of grey levels onto the far pixels beside it
    assert change[beside].mean() > 20 and (rendered - sharp)[beside].mean() > 20
    # farther than its blur radius the in-focus far plane is as sharp as the pinhole image
    assert change[untouched].mean() < 1.0


def test_defocused_far_surface_does_not_spread_over_a_sharp_near_edge():
    world = occlusion_world()
    near_id = world.truth.scene.object_index("near")
    state = command(HeadState(), zoom=TELE, f_number=2.8, focus=world.truth.best_focus_step(2.6, TELE))
    window = (192, 192, 128, 128)
    rendered = world.truth.render(state, "left", window, noise_sigma=0.0).astype(float)
    sharp = world.truth.sharp_image("left", state, window)
    oid = world.truth.maps("left", state, window)["object_id"]
    to_near, to_far = edge_distances(oid, near_id)
    c_far = float(optics.blur_diameter_px(3.0, world.truth.focus_motor.sensor_distance(state.focus_left, TELE),
                                          TELE, 2.8))
    assert 8 < c_far < 25
    near, far = oid == near_id, oid != near_id
    edge_near = near & (to_far <= 3)
    assert edge_near.sum() > 200
    # the near pixels next to the edge keep their own sharp values: no dark far light on them
    assert np.abs(rendered - sharp)[edge_near].mean() < 1.0
    assert np.abs(rendered - sharp)[edge_near].max() < 1.5
    # and the sharp near edge does not spill onto the far side either
    far_mean = sharp[far].mean()
    assert (rendered[far & (to_near <= 2)] - far_mean).mean() < 10
    # while the far plane itself is blurred
    assert np.abs(rendered - sharp)[far & (to_near > c_far / 2 + 3)].mean() > 1.0


# ----------------------------------------------------------------- 7. noise, seeds
def test_same_seed_same_bytes_different_seed_different_noise(lab_scene):
    def grabs(seed):
        world = VirtualHead(lab_scene, seed=seed)
        world.device.move(zoom=TELE, f_number=2.8, focus=470)
        return [world.device.grab(side, centre_window(96)) for side in ("left", "right", "left")]

    a, b, c = grabs(5), grabs(5), grabs(6)
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    # another seed: the same scene, different noise (std of the difference ~ sqrt(2) sigma)
    diff = a[0].astype(float) - c[0].astype(float)
    assert abs(diff.mean()) < 0.1
    assert diff.std() == pytest.approx(math.sqrt(2 * (1 + 1 / 12)), rel=0.1)
    # and within one world each grab gets fresh noise
    repeat = a[2].astype(float) - a[0].astype(float)
    assert abs(repeat.mean()) < 0.1 and repeat.std() > 1.0


def test_a_pair_is_two_grabs_bit_for_bit(lab_scene):
    """grab_pair renders both cameras at once, with exactly the bytes and counts of two grabs."""
    paired, single = VirtualHead(lab_scene, seed=9), VirtualHead(lab_scene, seed=9)
    for commands, window in ((dict(pan=0.03), None), (dict(focus_left=420), None),
                             (dict(zoom=TELE, f_number=2.8, focus=470), centre_window(96))):
        for world in (paired, single):
            world.device.move(**commands)
        left, right = paired.device.grab_pair(window)
        assert left.tobytes() == single.device.grab("left", window).tobytes()
        assert right.tobytes() == single.device.grab("right", window).tobytes()
        assert left.shape == right.shape == ((512, 512) if window is None else (96, 96))
    assert paired.device.frames_grabbed == single.device.frames_grabbed == 6
    assert paired.device.pixels_grabbed == single.device.pixels_grabbed
    # and the next grab's noise continues from the same count
    assert paired.device.grab("left").tobytes() == single.device.grab("left").tobytes()
    with pytest.raises(ValueError):
        paired.device.grab_pair((500, 500, 48, 48))


@pytest.mark.parametrize("sigma", [1.0, 4.0])
def test_noise_std_matches_noise_sigma_on_a_flat_region(sigma):
    world = VirtualHead(frontal_plane(2.5, contrast=0.0), seed=8, noise_sigma=sigma)
    world.device.move(zoom=0.05)
    window = (128, 128, 256, 256)
    image = world.device.grab("left", window).astype(float)
    level = world.truth.sharp_image("left", window=window)
    assert np.ptp(level) < 1e-3                          # really flat, well inside 0..255
    assert 30 < level.mean() < 220
    # rounding to 8 bits adds 1/12 of a grey level squared
    assert image.std() == pytest.approx(math.sqrt(sigma ** 2 + 1 / 12), rel=0.05)
    assert image.std() == pytest.approx(sigma, rel=0.10)
    assert image.mean() == pytest.approx(level.mean(), abs=0.05 * sigma + 0.05)
    # white: neighbouring pixels are uncorrelated
    z = image - image.mean()
    assert abs((z[:, 1:] * z[:, :-1]).mean() / z.var()) < 0.03
    # noise free, the same flat region renders to one grey level
    assert np.ptp(world.truth.render(world.device.state, "left", window, noise_sigma=0.0)) == 0


# ------------------------------------------------------------------ 8. bad windows
@pytest.mark.parametrize("window, match", [
    ((500, 0, 48, 48), r"window \(row, col, height, width\) = \(500, 0, 48, 48\) lies off the 512 x 512 image"),
    ((-1, 10, 48, 48), r"lies off the 512 x 512 image"),
    ((0, 480, 48, 48), r"col \+ width <= 512"),
    ((0, 0, 0, 48), r"must have positive height and width"),
    ((0.5, 0, 48, 48), r"must be integers"),
    ((0, 0, 48), r"window must be \(row, col, height, width\)"),
])
def test_window_off_the_image_raises(lab_world, window, match):
    with pytest.raises(ValueError, match=match):
        lab_world.device.grab("left", window)
    with pytest.raises(ValueError, match=match):
        lab_world.truth.maps("left", window=window)
    assert lab_world.device.frames_grabbed == 0


def test_unknown_camera_side_raises(lab_world):
    with pytest.raises(ValueError, match=r"camera side must be one of \('left', 'right'\), got 'centre'"):
        lab_world.device.grab("centre")


def test_world_parameters_are_checked(lab_scene):
    with pytest.raises(ValueError, match="seed must be a non-negative integer, got -1"):
        VirtualHead(lab_scene, seed=-1)
    with pytest.raises(ValueError, match="noise_sigma must be a number of grey levels"):
        VirtualHead(lab_scene, noise_sigma=-0.5)


# ------------------------------------------------------------------ 9. previews (for people)
def block_means(image, d):
    """The d x d block means of a frame: what a sensor with d times the pitch would read."""
    n = image.shape[0] // d
    return np.asarray(image, float).reshape(n, d, n, d).mean(axis=(1, 3))


PREVIEW_STATES = {
    "rest, the wall in focus": dict(),
    "panned and tilted": dict(pan=7 * DEG, tilt=-3 * DEG),
    "near focus at f/1.4": dict(pan=-4 * DEG, focus=950),
}
# Mean absolute difference (grey levels) between a noise-free preview and the block means of
# the noise-free full frame, measured on these states and on 105 mm f/2.8 and 50 mm f/8 ones:
# at most 1.7 (d = 2), 2.4 (d = 4), 3.0 (d = 8); the bound is twice that. The difference is
# the texture's pre-filter (a smooth low-pass for the wide pixel, not the box of the block
# mean), the ray through the block's centre at object edges, and the occlusion layers, which
# bin blur diameters on a scale that is not the same in block widths. A preview one preview
# pixel off differs from the block means by 5 to 11 grey levels on these states.
PREVIEW_MAD_BOUND = {2: 3.5, 4: 5.0, 8: 6.0}


@pytest.mark.parametrize("label", list(PREVIEW_STATES))
def test_preview_is_the_full_frame_on_a_coarser_pixel_grid(lab_scene, label):
    world = VirtualHead(lab_scene, seed=4)
    state = command(HeadState(), **PREVIEW_STATES[label])
    full = world.render(state, "left", noise_sigma=0.0)
    for d, bound in PREVIEW_MAD_BOUND.items():
        preview = world.preview(state, "left", decimation=d, noise_sigma=0.0)
        assert preview.shape == (512 // d, 512 // d) and preview.dtype == np.float64
        assert 0.0 <= preview.min() and preview.max() <= 255.0
        reference = block_means(full, d)
        assert np.abs(preview - reference).mean() < bound, (label, d)
        # the same exposure: the means agree far better than the pixels
        assert abs(preview.mean() - reference.mean()) < 0.2 * bound, (label, d)
        if d == 4:
            # the bound is tight enough to see a preview one preview pixel off
            assert np.abs(preview[:, 1:] - reference[:, :-1]).mean() > bound, label


def test_preview_noise_is_that_of_a_block_mean(lab_scene):
    """Read noise sigma per sensor pixel becomes sigma / d per preview pixel (the mean of d**2
    independent pixels), drawn from the seed like a frame's."""
    world = VirtualHead(lab_scene, seed=4, noise_sigma=4.0)
    state = HeadState()
    clean = world.preview(state, "right", decimation=4, noise_sigma=0.0)
    noisy = world.preview(state, "right", decimation=4, noise_seed=12)
    noise = noisy - clean
    # 16384 samples: the standard deviation is known to 0.6 %
    assert noise.std() == pytest.approx(4.0 / 4, rel=0.03)
    assert abs(noise.mean()) < 0.03
    assert np.array_equal(noisy, world.preview(state, "right", decimation=4, noise_seed=12))   # pure
    assert not np.array_equal(noisy, world.preview(state, "right", decimation=4, noise_seed=13))


def test_previews_leave_the_grabs_and_their_noise_alone(lab_scene):
    """A preview is not counted as a frame and takes its noise from its own counter: the grabs
    after previews are those of a head that made none, byte for byte."""
    plain, previewing = VirtualHead(lab_scene, seed=9), VirtualHead(lab_scene, seed=9)
    shown = []
    for commands in (dict(pan=0.03), dict(focus_left=420), dict(zoom=0.05, f_number=4.0)):
        for world in (plain, previewing):
            world.device.move(**commands)
        shown.append(previewing.device.grab_preview("left"))
        shown.append(previewing.device.grab_preview("right", decimation=8))
        pair = previewing.device.grab_pair()
        assert [a.tobytes() for a in pair] == [a.tobytes() for a in plain.device.grab_pair()]
        window = centre_window(48)
        assert previewing.device.grab("left", window).tobytes() == plain.device.grab("left", window).tobytes()
    assert previewing.device.frames_grabbed == plain.device.frames_grabbed == 9
    assert previewing.device.pixels_grabbed == plain.device.pixels_grabbed
    assert shown[0].shape == (128, 128) and shown[1].shape == (64, 64)
    # each preview has fresh noise: two of the same state differ by about sqrt(2) sigma / d
    again = previewing.device.grab_preview("left", decimation=8)
    assert 0.1 < np.std(again - previewing.device.grab_preview("left", decimation=8)) < 0.3


@pytest.mark.parametrize("decimation", [0, 1, 3, 5, 32, 4.0, True, "4", None])
def test_a_bad_preview_decimation_is_refused(lab_world, decimation):
    with pytest.raises(ValueError, match=r"preview decimation must be one of \(2, 4, 8, 16\) .*got "):
        lab_world.device.grab_preview("left", decimation=decimation)
    with pytest.raises(ValueError, match=r"preview decimation must be one of"):
        lab_world.preview(HeadState(), "left", decimation=decimation)
    with pytest.raises(ValueError, match=r"camera side must be one of"):
        lab_world.device.grab_preview("centre")
