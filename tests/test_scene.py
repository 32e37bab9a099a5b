"""Scenes: validated scene files, analytic ray casting, textures (docs/architecture.md, "The lab scene").

Intersections are checked against line-plane and line-cylinder algebra written out
here, independently of :mod:`vsrlib.world.scene`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsrlib.world.scene import Box, Cylinder, Plane, SceneError, load_scene, scene_from_dict
from vsrlib.world.texture import Texture, albedo

# --------------------------------------------------------------------- scene files
GOOD = """\
[scene]
name = "test room"

[lighting]
ambient = 0.4

[[objects]]
name = "wall"
type = "plane"
corner = [-1.0, -1.0, 3.0]
edge_u = [2.0, 0.0, 0.0]
edge_v = [0.0, 2.0, 0.0]
texture = { seed = 3, contrast = 0.2 }

[[objects]]
name = "post"
type = "cylinder"
center_x = 0.0
center_z = 2.0
radius = 0.1
y_min = -0.5
y_max = 0.5

[[objects]]
name = "crate"
type = "box"
min = [0.3, 0.0, 2.2]
max = [0.6, 0.3, 2.5]
"""


def write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_good_file_loads(tmp_path):
    scene = load_scene(write(tmp_path, GOOD, "good.toml"))
    assert scene.name == "test room"
    assert scene.object_names == ["wall", "post", "crate"]
    assert [type(o) for o in scene.objects] == [Plane, Cylinder, Box]
    assert scene.lighting.ambient == 0.4
    assert scene.objects[0].texture.contrast == 0.2
    assert scene.object_index("crate") == 2
    with pytest.raises(KeyError, match="no object named 'door'"):
        scene.object_index("door")


@pytest.mark.parametrize("old, new, match", [
    # unknown key: names the file, the object, the key and its value
    ('radius = 0.1', 'radius = 0.1\ncolour = 3',
     r"bad\.toml: objects\[1\] \(post\): unknown key 'colour' = 3 \(allowed: .*radius"),
    # wrong type
    ('radius = 0.1', 'radius = "big"',
     r"bad\.toml: objects\[1\] \(post\): key 'radius' = 'big': expected a positive radius in metres"),
    # negative radius
    ('radius = 0.1', 'radius = -0.1', r"bad\.toml: objects\[1\] \(post\): key 'radius' = -0\.1: expected a positive"),
    # missing key
    ('y_max = 0.5\n', '', r"bad\.toml: objects\[1\] \(post\): missing required key 'y_max'"),
    ('type = "box"\n', '', r"bad\.toml: objects\[2\] \(crate\): missing required key 'type'"),
    # unknown primitive type
    ('type = "cylinder"', 'type = "sphere"',
     r"objects\[1\] \(post\): key 'type' = 'sphere': expected one of \['box', 'cylinder', 'plane'\]"),
    # malformed vector
    ('corner = [-1.0, -1.0, 3.0]', 'corner = [-1.0, 3.0]',
     r"objects\[0\] \(wall\): key 'corner' = \[-1\.0, 3\.0\]: expected a list of 3 numbers"),
    # degenerate geometry
    ('edge_v = [0.0, 2.0, 0.0]', 'edge_v = [4.0, 0.0, 0.0]',
     r"objects\[0\] \(wall\): key 'edge_v' = \[4\.0, 0\.0, 0\.0\]: expected an edge not parallel"),
    ('max = [0.6, 0.3, 2.5]', 'max = [0.6, 0.3, 2.0]',
     r"objects\[2\] \(crate\): key 'max' = \[0\.6, 0\.3, 2\.0\]: expected every component greater than min"),
    ('y_max = 0.5', 'y_max = -0.7', r"key 'y_max' = -0\.7: expected a value greater than y_min \(-0\.5\)"),
    # texture and lighting values
    ('contrast = 0.2', 'contrast = 2', r"objects\[0\] \(wall\)\.texture: key 'contrast' = 2: expected a relative"),
    ('contrast = 0.2', 'wavelength_min = 0.1, wavelength_max = 0.01',
     r"texture: key 'wavelength_max' = 0\.01: expected at least wavelength_min \(0\.1\)"),
    ('ambient = 0.4', 'ambient = 1.5',
     r"bad\.toml: top level\.lighting: key 'ambient' = 1\.5: expected a fraction 0\.\.1"),
    ('[lighting]', '[camera]\nzoom = 1\n[lighting]', r"bad\.toml: top level: unknown key 'camera' = \{'zoom': 1\}"),
])
def test_malformed_scene_file_names_file_key_and_value(tmp_path, old, new, match):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(SceneError, match=match):
        load_scene(path)


def test_every_problem_is_reported_at_once(tmp_path):
    text = GOOD.replace("radius = 0.1", 'radius = -2').replace("contrast = 0.2", "contrast = -1")
    with pytest.raises(SceneError, match=r"2 problem\(s\) in scene .*bad\.toml") as err:
        load_scene(write(tmp_path, text))
    assert "'radius' = -2" in str(err.value) and "'contrast' = -1" in str(err.value)


def test_duplicate_names(tmp_path):
    path = write(tmp_path, GOOD.replace('name = "post"', 'name = "wall"'))
    with pytest.raises(SceneError, match=r"bad\.toml: object names must be unique, repeated: \['wall'\]"):
        load_scene(path)


def test_bad_toml(tmp_path):
    path = write(tmp_path, GOOD.replace('name = "test room"', 'name = "test room'))
    with pytest.raises(SceneError, match=r"bad\.toml: not valid TOML"):
        load_scene(path)


def test_missing_file(tmp_path):
    with pytest.raises(SceneError, match=r"nope\.toml: cannot read scene file"):
        load_scene(tmp_path / "nope.toml")


def test_scene_errors_are_value_errors():
    # callers may catch ValueError; and a dict source is named too
    with pytest.raises(ValueError, match=r"<dict>: top level: missing required key 'objects'"):
        scene_from_dict({"scene": {"name": "x"}})


# ----------------------------------------------------------------- the lab scene
def test_lab_scene_matches_the_design(lab_scene):
    assert lab_scene.object_names == ["rear_wall", "table", "barrel", "box"]
    wall, table, barrel, box = lab_scene.objects
    np.testing.assert_allclose(wall.corner, [-3.0, -1.5, 3.6])
    np.testing.assert_allclose(wall.corner + wall.edge_u + wall.edge_v, [3.0, 1.0, 3.6])
    np.testing.assert_allclose([table.min, table.max], [[-1.2, 0.30, 2.00], [1.2, 1.00, 3.40]])
    assert (barrel.center_x, barrel.center_z, barrel.radius, barrel.y_min, barrel.y_max) == \
        (0.02, 2.62, 0.12, -0.35, 0.30)
    np.testing.assert_allclose([box.min, box.max], [[0.30, 0.00, 2.90], [0.70, 0.30, 3.20]])


def test_figure5_left_centre_is_hidden_from_the_right_camera(lab_scene):
    """Section 6.3: pan 0, parallel axes; the left centre ray meets the wall, and the
    right camera's line of sight to that wall point is blocked by the barrel."""
    left, right = np.array([-0.14, 0.0, 0.0]), np.array([0.14, 0.0, 0.0])
    hit = lab_scene.raycast(left, [[0.0, 0.0, 1.0]])
    assert lab_scene.object_names[hit.object_id[0]] == "rear_wall"
    assert hit.t[0] == pytest.approx(3.6, abs=1e-12)
    P = left + hit.t[0] * np.array([0.0, 0.0, 1.0])
    # it passes 4 cm left of the barrel (axis x = 0.02, radius 0.12)
    assert (0.02 - 0.12) - P[0] == pytest.approx(0.04, abs=1e-12)
    to_P = P - right
    seen = lab_scene.raycast(right, [to_P / np.linalg.norm(to_P)])
    assert lab_scene.object_names[seen.object_id[0]] == "barrel"
    assert seen.t[0] < np.linalg.norm(to_P) - 0.5
    # own algebra: the top-view segment right -> P passes within the barrel's radius,
    # at height 0, inside the barrel's -0.35..0.30
    d = to_P[[0, 2]] / np.linalg.norm(to_P[[0, 2]])
    w = np.array([0.02, 2.62]) - right[[0, 2]]
    miss_distance = abs(w[0] * d[1] - w[1] * d[0])
    assert miss_distance < 0.12


# -------------------------------------------------------- primitives vs own algebra
def rays_towards(rng, origin_box, target_lo, target_hi, n):
    origins = rng.uniform(*origin_box, size=(n, 3))
    targets = rng.uniform(target_lo, target_hi, size=(n, 3))
    d = targets - origins
    return origins, d / np.linalg.norm(d, axis=1, keepdims=True)


def own_plane_hit(o, d, corner, eu, ev):
    """Solve o + t d = corner + a eu + b ev for (a, b, t)."""
    a, b, t = np.linalg.solve(np.column_stack([eu, ev, -d]), o - corner)
    return t if (t > 0 and 0 <= a <= 1 and 0 <= b <= 1) else math.inf, a, b


def test_oblique_plane_against_line_plane_algebra():
    rng = np.random.default_rng(1)
    corner, eu, ev = np.array([-0.5, -0.4, 2.0]), np.array([1.2, 0.1, 0.5]), np.array([0.3, 0.9, -0.2])
    plane = Plane("p", Texture(), corner, eu, ev)
    origins, dirs = rays_towards(rng, ([-1, -1, -1], [1, 1, 0]), [-0.8, -0.6, 1.5], [1.5, 1.2, 2.8], 300)
    n = np.cross(eu, ev) / np.linalg.norm(np.cross(eu, ev))
    hits_seen = 0
    for o, d in zip(origins, dirs):
        h = plane.intersect(o, d[None])
        t, a, b = own_plane_hit(o, d, corner, eu, ev)
        if math.isinf(t):
            assert h.object_id[0] == -1 and math.isinf(h.t[0])
            continue
        hits_seen += 1
        assert h.object_id[0] == 0 and h.t[0] == pytest.approx(t, rel=1e-12)
        assert h.u[0] == pytest.approx(a * np.linalg.norm(eu), abs=1e-12)
        assert h.v[0] == pytest.approx(b * np.linalg.norm(ev), abs=1e-12)
        np.testing.assert_allclose(h.normal[0], n if d @ n < 0 else -n, atol=1e-15)   # faces the ray
    assert 50 < hits_seen < 290


def own_box_hit(o, d, lo, hi):
    """Nearest of the six face rectangles ahead of o (face 2k: -axis k, 2k + 1: +axis k)."""
    best = (math.inf, -1)
    for k in range(3):
        for side, plane in ((0, lo[k]), (1, hi[k])):
            if d[k] == 0:
                continue
            t = (plane - o[k]) / d[k]
            P = o + t * d
            others = [j for j in range(3) if j != k]
            inside = all(lo[j] - 1e-12 <= P[j] <= hi[j] + 1e-12 for j in others)
            if t > 1e-9 and inside and t < best[0]:
                best = (t, 2 * k + side)
    return best


def test_box_against_six_face_planes():
    rng = np.random.default_rng(2)
    lo, hi = np.array([0.3, 0.0, 2.9]), np.array([0.7, 0.3, 3.2])
    box = Box("b", Texture(), lo, hi)
    origins, dirs = rays_towards(rng, ([-2, -1, 1], [2, 1, 4.5]), lo - 0.1, hi + 0.1, 400)
    inside_origin = np.all((origins > lo) & (origins < hi), axis=1)
    hits_seen = 0
    for o, d in zip(origins[~inside_origin], dirs[~inside_origin]):
        h = box.intersect(o, d[None])
        t, face = own_box_hit(o, d, lo, hi)
        if math.isinf(t):
            assert h.object_id[0] == -1
            continue
        hits_seen += 1
        assert h.t[0] == pytest.approx(t, rel=1e-12) and h.face[0] == face
        k, side = divmod(face, 2)
        normal = np.zeros(3)
        normal[k] = 1.0 if side else -1.0
        np.testing.assert_array_equal(h.normal[0], normal)
        rel = o + t * d - lo
        others = [j for j in range(3) if j != k]
        assert (h.u[0], h.v[0]) == pytest.approx((rel[others[0]], rel[others[1]]), abs=1e-12)
    assert hits_seen > 150


def own_cylinder_hit(o, d, cx, cz, r, y0, y1):
    best = (math.inf, -1)
    ox, oz = o[0] - cx, o[2] - cz
    a, b, c = d[0] ** 2 + d[2] ** 2, 2 * (d[0] * ox + d[2] * oz), ox ** 2 + oz ** 2 - r ** 2
    disc = b * b - 4 * a * c
    if a > 0 and disc >= 0:
        for t in ((-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)):
            if t > 1e-9 and y0 <= o[1] + t * d[1] <= y1 and t < best[0]:
                best = (t, 0)
    for face, yc in ((1, y0), (2, y1)):
        if d[1] != 0:
            t = (yc - o[1]) / d[1]
            if t > 1e-9 and (ox + t * d[0]) ** 2 + (oz + t * d[2]) ** 2 <= r * r and t < best[0]:
                best = (t, face)
    return best


def test_cylinder_against_line_cylinder_algebra():
    rng = np.random.default_rng(3)
    cx, cz, r, y0, y1 = 0.02, 2.62, 0.12, -0.35, 0.30
    cyl = Cylinder("c", Texture(), cx, cz, r, y0, y1)
    origins, dirs = rays_towards(rng, ([-1, -1.5, 0], [1, 1.5, 2.2]), [-0.15, -0.5, 2.45], [0.2, 0.45, 2.8], 1500)
    hits_seen = {0: 0, 1: 0, 2: 0}
    for o, d in zip(origins, dirs):
        h = cyl.intersect(o, d[None])
        t, face = own_cylinder_hit(o, d, cx, cz, r, y0, y1)
        if math.isinf(t):
            assert h.object_id[0] == -1
            continue
        hits_seen[face] += 1
        assert h.t[0] == pytest.approx(t, rel=1e-10) and h.face[0] == face
        P = o + t * d
        if face == 0:
            np.testing.assert_allclose(h.normal[0], [(P[0] - cx) / r, 0, (P[2] - cz) / r], atol=1e-9)
            # arc length from the side facing the platform (-z), positive towards +x
            assert h.u[0] == pytest.approx(r * math.atan2(P[0] - cx, -(P[2] - cz)), abs=1e-9)
            assert h.v[0] == pytest.approx(P[1], abs=1e-12)
        else:
            np.testing.assert_array_equal(h.normal[0], [0, -1.0 if face == 1 else 1.0, 0])
    assert min(hits_seen.values()) > 10, hits_seen


def test_nearest_object_wins(lab_scene):
    """Scene.raycast keeps, per ray, the nearest of the objects' own hits."""
    rng = np.random.default_rng(4)
    origin = np.array([-0.14, 0.0, 0.0])
    d = rng.normal([0.0, 0.05, 1.0], [0.15, 0.1, 0.0], size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = lab_scene.raycast(origin, d)
    each = np.stack([obj.intersect(origin, d).t for obj in lab_scene.objects])
    nearest = np.argmin(each, axis=0)
    hit_any = np.isfinite(each.min(axis=0))
    np.testing.assert_array_equal(hits.object_id, np.where(hit_any, nearest, -1))
    np.testing.assert_array_equal(hits.t, each.min(axis=0))
    assert len(np.unique(hits.object_id)) == 4     # all four objects seen


def test_each_ray_depends_on_itself_only(lab_scene):
    """A ray's result (and radiance) is bit for bit the same whichever rays it is cast
    with: the condition for a window to equal the crop of the frame."""
    rows, cols = np.mgrid[0:512, 0:512]
    f = 0.0175 / (6.6e-3 / 512)
    d = np.stack([(cols - 255.5) / f, (rows - 255.5) / f, np.ones_like(rows, float)], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origin = np.array([-0.14, 0.0, 0.0])
    full = lab_scene.raycast(origin, d)
    footprint = full.t * 1e-3
    rad = lab_scene.radiance(full, footprint)
    rng = np.random.default_rng(0)
    window = (rows[300:348, 200:248] * 512 + cols[300:348, 200:248]).ravel()
    for pick in (window, np.sort(rng.choice(d.shape[0], 5000, replace=False)), np.array([123456])):
        part = lab_scene.raycast(origin, d[pick])
        for name in ("t", "object_id", "face", "u", "v", "normal"):
            np.testing.assert_array_equal(getattr(part, name), getattr(full, name)[pick], err_msg=name)
        np.testing.assert_array_equal(lab_scene.radiance(part, footprint[pick]), rad[pick])
    assert np.all(rad[full.object_id == -1] == 0) and rad.max() < 255


# ------------------------------------------------------------------------- textures
def test_albedo_statistics_and_prefilter():
    rng = np.random.default_rng(6)
    tex = Texture(seed=5, mean=0.5, contrast=0.2, wavelength_min_m=1e-3, wavelength_max_m=0.128)
    u, v = rng.uniform(0, 5, 20000), rng.uniform(0, 5, 20000)
    sharp = albedo(tex, u, v, np.full(u.size, 1e-5))
    assert sharp.dtype == np.float32 and 0.02 <= sharp.min() and sharp.max() <= 1.0
    assert sharp.mean() == pytest.approx(0.5, abs=0.01)
    assert sharp.std() == pytest.approx(0.5 * 0.2, rel=0.15)     # contrast is relative to the mean
    # a footprint of 8 mm attenuates the 1..4 mm octaves (gain exp(-3 (8/4)^2) < 1e-5)
    blurred = albedo(tex, u, v, np.full(u.size, 8e-3))
    remaining = np.exp(-3 * (8e-3 / tex.wavelengths) ** 2)
    assert blurred.std() / sharp.std() == pytest.approx(np.sqrt(np.mean(remaining ** 2)), rel=0.15)
    # past every octave only the mean remains
    np.testing.assert_array_equal(albedo(tex, u, v, np.full(u.size, 10.0)), np.float32(0.5))


def test_albedo_is_band_limited_and_multiscale():
    tex = Texture(seed=8, mean=0.5, contrast=0.1, wavelength_min_m=2e-3, wavelength_max_m=0.128)
    step = 0.25e-3
    n = 2048
    g = np.arange(n) * step
    line = albedo(tex, g, np.full(n, 0.37), np.zeros(n)).astype(float)
    power = np.abs(np.fft.rfft(line - line.mean())) ** 2
    freq = np.fft.rfftfreq(n, step)                    # cycles per metre
    # little energy above two octaves past the finest band (1 / 0.5 mm)
    assert power[freq > 2.0 / tex.wavelength_min_m].sum() < 0.01 * power.sum()
    # and energy in both the finest and the coarse bands
    fine = power[(freq > 0.5 / 2e-3) & (freq < 2 / 2e-3)].sum()
    coarse = power[(freq > 0.5 / 0.064) & (freq < 2 / 0.064)].sum()
    assert fine > 0.02 * power.sum() and coarse > 0.02 * power.sum()


def test_albedo_is_per_pixel():
    rng = np.random.default_rng(7)
    tex = Texture(seed=2)
    u, v = rng.uniform(-10, 90, 50000), rng.uniform(-90, 10, 50000)
    fp = rng.uniform(1e-4, 2e-2, 50000)
    full = albedo(tex, u, v, fp)
    for pick in (np.arange(17000, 17100), rng.choice(u.size, 3000, replace=False)):
        np.testing.assert_array_equal(albedo(tex, u[pick], v[pick], fp[pick]), full[pick])
