"""The scene gallery (``scenes/*.toml``, issue #13): each scene is what its header says.

Every gallery scene loads; every ray of the field of interest meets a surface; the depth
range over the field is the one its header and ``scenes/README.md`` state; and each scene
has the property it exists to test (slanted walls, half-occlusion for each camera, clutter
at several depths, a blank region, near objects), all measured by ray casting the scene.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from vsrlib.common.head import HeadState, camera2home
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, directions_from_angles
from vsrlib.world.scene import Box, Cylinder, Plane, load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"
NOT_GALLERY = {"calibration.toml"}
NEW_SCENES = ["corridor", "thin_occluders", "clutter", "low_texture", "near_objects"]
DEPTH_LINE = re.compile(r"^# Depth \(home z of the surfaces the field's rays meet\): ([\d.]+) \.\. ([\d.]+) m$",
                        re.MULTILINE)
DEPTH_TOL_M = 0.05
"""The stated depths are rounded to 0.05 m."""


def gallery_files() -> list[Path]:
    return sorted(p for p in SCENES.glob("*.toml") if p.name not in NOT_GALLERY)


def field_directions(n_az: int = 241, n_el: int = 81) -> np.ndarray:
    """(n_el * n_az, 3) unit directions on a grid over the field of interest (0.25 deg steps)."""
    az_min, az_max, el_min, el_max = FIELD_OF_INTEREST_RAD
    az, el = np.linspace(az_min, az_max, n_az), np.linspace(el_min, el_max, n_el)
    return directions_from_angles(az[None, :], el[:, None]).reshape(-1, 3)


def camera_origins() -> dict[str, np.ndarray]:
    """Home origin and the two cameras' optic points at the start pose (m)."""
    state = HeadState()
    return {"home": np.zeros(3), **{side: camera2home(state, side)[:3, 3] for side in ("left", "right")}}


def field_hits(scene, origin=np.zeros(3)):
    """Ray cast of the field's directions from ``origin``: the hits and the hits' home z (m)."""
    D = field_directions()
    hits = scene.raycast(origin, D)
    return hits, origin[2] + hits.t * D[:, 2]


def stated_depth(path: Path) -> tuple[float, float]:
    found = DEPTH_LINE.findall(path.read_text(encoding="utf-8"))
    assert len(found) == 1, f"{path.name}: needs one header line '# Depth (...): A .. B m'"
    return float(found[0][0]), float(found[0][1])


def readme_table() -> dict[str, tuple[float, float]]:
    """Gallery table of scenes/README.md: file name -> (z min, z max) in m."""
    text = (SCENES / "README.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `([\w.-]+\.toml)` \|.*\| ([\d.]+) \.\. ([\d.]+) \|$", text, re.MULTILINE)
    return {name: (float(lo), float(hi)) for name, lo, hi in rows}


@pytest.fixture(scope="module")
def scenes():
    return {p.stem: load_scene(p) for p in gallery_files()}


def test_the_gallery_has_the_new_scenes(scenes):
    assert set(NEW_SCENES) <= set(scenes)


@pytest.mark.parametrize("name", NEW_SCENES)
def test_every_object_has_its_own_seed(name, scenes):
    seeds = [o.texture.seed for o in scenes[name].objects]
    assert len(set(seeds)) == len(seeds)


@pytest.mark.parametrize("path", gallery_files(), ids=lambda p: p.stem)
def test_every_ray_of_the_field_meets_a_surface(path, scenes):
    scene = scenes[path.stem]
    for where, origin in camera_origins().items():
        hits, _ = field_hits(scene, origin)
        assert np.count_nonzero(hits.object_id < 0) == 0, f"{path.name}: rays from {where} miss"


@pytest.mark.parametrize("name", NEW_SCENES)
def test_depth_range_is_the_stated_one(name, scenes):
    _, z = field_hits(scenes[name])
    lo, hi = stated_depth(SCENES / f"{name}.toml")
    assert abs(z.min() - lo) <= DEPTH_TOL_M and abs(z.max() - hi) <= DEPTH_TOL_M, (z.min(), z.max())


def test_readme_table_lists_exactly_the_gallery_with_its_depths(scenes):
    table = readme_table()
    assert sorted(table) == [p.name for p in gallery_files()]
    for file, (lo, hi) in table.items():
        _, z = field_hits(scenes[Path(file).stem])
        assert abs(z.min() - lo) <= DEPTH_TOL_M and abs(z.max() - hi) <= DEPTH_TOL_M, (file, z.min(), z.max())


def test_readme_says_calibration_is_not_a_gallery_scene():
    text = (SCENES / "README.md").read_text(encoding="utf-8")
    assert "`calibration.toml` is not a gallery scene" in text


# ------------------------------------------------------------------ each scene's property
def test_corridor_walls_are_slanted_and_seen_obliquely(scenes):
    scene = scenes["corridor"]
    D = field_directions()
    hits, z = field_hits(scene)
    for name in ("left_wall", "right_wall", "end_wall"):
        wall = scene.objects[scene.object_index(name)]
        assert isinstance(wall, Plane)
        for edge in (wall.edge_u, wall.edge_v):
            if name == "end_wall" and edge is wall.edge_v:
                continue                       # the end wall is turned about the vertical only
            assert np.count_nonzero(np.abs(edge) > 1e-9) >= 2, f"{name}: an axis-aligned edge {edge}"
    side = np.isin(hits.object_id, [scene.object_index("left_wall"), scene.object_index("right_wall")])
    cos_incidence = np.abs(np.sum(hits.normal * D, axis=1))
    # the side walls fill about half the field, nearly all of it at over 60 deg incidence
    assert side.mean() > 0.4
    assert np.mean(cos_incidence[side] < 0.5) > 0.9
    assert z[side].min() < 1.7 and z[side].max() > 5.5


def _visible_from(scene, origin, points, object_id):
    """Whether each point (N, 3), lying on object ``object_id``, is seen from ``origin``."""
    ray = points - origin
    dist = np.linalg.norm(ray, axis=1)
    hits = scene.raycast(origin, ray / dist[:, None])
    return (hits.object_id == object_id) & (np.abs(hits.t - dist) < 1e-6 * (1 + dist))


def test_thin_occluders_hide_from_each_camera_what_the_other_sees(scenes):
    scene = scenes["thin_occluders"]
    origins = camera_origins()
    occluders = [scene.object_index(o.name) for o in scene.objects if o.name not in ("rear_wall", "board")]
    hidden = {}
    for seer, other in (("left", "right"), ("right", "left")):
        hits, _ = field_hits(scene, origins[seer])
        D = field_directions()
        back = np.flatnonzero(np.isin(hits.object_id, [scene.object_index("rear_wall"), scene.object_index("board")]))
        P = origins[seer] + hits.t[back, None] * D[back]
        seen = np.zeros(len(back), bool)
        for obj in np.unique(hits.object_id[back]):
            sel = hits.object_id[back] == obj
            seen[sel] = _visible_from(scene, origins[other], P[sel], obj)
        # what blocks the other camera's view of the points it cannot see
        to = P[~seen] - origins[other]
        blocker = scene.raycast(origins[other], to / np.linalg.norm(to, axis=1)[:, None]).object_id
        hidden[other] = {scene.objects[i].name for i in np.unique(blocker) if i in occluders}
        assert np.count_nonzero(np.isin(blocker, occluders)) > 100, seer
    # every pole and the vertical slat hides something from each camera
    for name in ("pole_1", "pole_2", "pole_3", "pole_4", "vertical_slat"):
        assert name in hidden["left"] and name in hidden["right"], hidden
    for name in ("pole_1", "pole_2", "pole_3", "pole_4"):
        assert isinstance(scene.objects[scene.object_index(name)], Cylinder)
        assert scene.objects[scene.object_index(name)].radius <= 0.025


def test_clutter_has_six_or_more_objects_at_several_depths(scenes):
    scene = scenes["clutter"]
    hits, z = field_hits(scene)
    background = {scene.object_index("rear_wall"), scene.object_index("table")}
    seen = [i for i in np.unique(hits.object_id) if i not in background]
    assert len(seen) >= 6
    assert {Box, Cylinder, Plane} <= {type(scene.objects[i]) for i in seen}
    depths = np.array([np.median(z[hits.object_id == i]) for i in seen])
    assert depths.max() - depths.min() > 1.0
    assert len(np.unique(np.floor(depths / 0.3))) >= 4     # at least four 0.3 m depth bands


def test_low_texture_has_a_blank_region_beside_textured_ones(scenes):
    scene = scenes["low_texture"]
    hits, _ = field_hits(scene)
    contrast = np.array([o.texture.contrast for o in scene.objects])[hits.object_id]
    blank, faint, textured = contrast == 0.0, (contrast > 0) & (contrast <= 0.05), contrast >= 0.2
    assert blank.mean() > 0.3 and faint.mean() > 0.03 and textured.mean() > 0.3
    # the blank region is one block of the field, with textured directions on both sides of it
    grid = blank.reshape(81, 241)
    cols = np.flatnonzero(grid[40])
    assert cols.size > 60 and np.all(np.diff(cols) == 1)
    assert textured.reshape(81, 241)[40, cols.max() + 1]


def test_near_objects_are_between_0_8_and_1_5_m(scenes):
    scene = scenes["near_objects"]
    hits, z = field_hits(scene)
    wall = scene.object_index("rear_wall")
    near = (hits.object_id != wall)
    assert near.mean() > 0.3
    assert z[near].min() >= 0.8 - 1e-9 and z[near].max() <= 1.5 + 1e-9
    assert z[near].min() < 0.85 and z[near].max() > 1.4
