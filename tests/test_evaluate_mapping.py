"""Tests of the map's evaluation: coverage of the field of interest and depth errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

import vsrlib.evaluate.mapping as em
from vsrlib.common import head
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, directions_from_angles
from vsrlib.observer.map.patch import SurfacePatch
from vsrlib.observer.map import surface_map as sm
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene

DEG = math.pi / 180.0
SCENE = load_scene("scenes/lab.toml")
STATE = head.HeadState()
LEFT, RIGHT = head.left_cam2home(STATE), head.right_cam2home(STATE)


def lab_map(*, noise=0.0, seed=0, az_deg=(-30, 30), el_deg=(-10, 10), **map_options):
    """A map of the lab scene from rays cast at the cell centres (relative range noise)."""
    m = sm.SurfaceMap(**map_options)
    AZ, EL = np.meshgrid(m.azimuths, m.elevations)
    inside = (AZ >= az_deg[0] * DEG) & (AZ <= az_deg[1] * DEG) & (EL >= el_deg[0] * DEG) & (EL <= el_deg[1] * DEG)
    d = directions_from_angles(AZ[inside], EL[inside])
    hits = SCENE.raycast(np.zeros(3), d)
    ok = np.isfinite(hits.t)
    t = hits.t[ok] * (1.0 + noise * np.random.default_rng(seed).standard_normal(np.count_nonzero(ok)))
    m.add_patch(SurfacePatch(d[ok] * t[:, None], np.ones(t.size), 0, "stereo", LEFT, RIGHT, 0.0175))
    return m


def test_perfect_map_of_the_lab_covers_the_field():
    m = lab_map()
    assert em.coverage(m, SCENE) == pytest.approx(1.0, abs=1e-9)
    err = em.depth_errors(m, SCENE, field=FIELD_OF_INTEREST_RAD)
    assert err["n"] == 600 * 200
    assert err["mean_abs_rel_error"] < 1e-12 and err["gross_error_fraction"] == 0.0
    assert set(err["per_object"]) == {"rear_wall", "table", "barrel", "box"}
    assert all(v["n"] > 1000 for v in err["per_object"].values())
    assert sum(v["n"] for v in err["per_object"].values()) == err["n"]
    # the same through a GroundTruth object
    truth = VirtualHead(SCENE).truth
    assert em.coverage(m, truth) == pytest.approx(1.0, abs=1e-9)


def test_empty_map_covers_nothing():
    m = sm.SurfaceMap()
    assert em.coverage(m, SCENE) == 0.0
    err = em.depth_errors(m, SCENE)
    assert err["n"] == 0 and math.isnan(err["mean_abs_rel_error"])


def test_noisy_maps_give_the_expected_statistics():
    # 1% relative noise: |N(0, 1%)| <= 1% for 68.27% of the directions, mean |error| 0.798%
    m = lab_map(noise=0.01, seed=1)
    assert em.coverage(m, SCENE) == pytest.approx(0.6827, abs=0.006)
    err = em.depth_errors(m, SCENE)
    assert err["mean_abs_rel_error"] == pytest.approx(0.01 * math.sqrt(2 / math.pi), rel=0.02)
    assert err["rms_rel_error"] == pytest.approx(0.01, rel=0.02)
    assert err["gross_error_fraction"] < 1e-4
    # 2.5% noise: beyond 5% (2 sigma) for 4.55% of the cells, on every object
    err = em.depth_errors(lab_map(noise=0.025, seed=2), SCENE)
    assert err["gross_error_fraction"] == pytest.approx(0.0455, abs=0.003)
    for name, obj in err["per_object"].items():
        assert obj["gross_error_fraction"] == pytest.approx(0.0455, abs=0.02), name
    # a tighter tolerance covers less
    assert em.coverage(m, SCENE, tolerance=0.005) == pytest.approx(0.383, abs=0.006)


def test_partial_maps_cover_their_share_of_the_field():
    half = lab_map(az_deg=(-30, 0))
    assert em.coverage(half, SCENE) == pytest.approx(0.5, abs=1e-9)
    # a grid narrower than the field: the field's directions outside it are not covered
    narrow = lab_map(azimuth_range=(-10 * DEG, 10 * DEG), elevation_range=(-12 * DEG, 12 * DEG))
    assert em.coverage(narrow, SCENE) == pytest.approx(20 / 60, abs=1e-9)
    value, grid = em.coverage(narrow, SCENE, return_grid=True)
    assert grid.shape == narrow.shape and np.count_nonzero(grid) == 200 * 200
    # a gross error is not coverage
    bad = lab_map()
    P = bad.points().points_home
    bad.add_patch(SurfacePatch(P[:1000] * 1.5, np.ones(1000), 1, "focus", LEFT, RIGHT, 0.0175))
    assert bad.history[-1].n_rejected == 1000                     # not more confident: kept out
    worse = sm.SurfaceMap()
    worse.add_patch(SurfacePatch(np.concatenate([P[:1000] * 1.5, P[1000:]]), np.ones(len(P)), 0, "stereo",
                                    LEFT, RIGHT, 0.0175))
    assert em.coverage(worse, SCENE) == pytest.approx(1.0 - 1000 / (600 * 200), abs=1e-9)
    err = em.depth_errors(worse, SCENE)
    assert err["gross_error_fraction"] == pytest.approx(1000 / err["n"])


def test_mapped_fraction_counts_estimates_right_or_wrong():
    """What an error over the map is measured over: every mapped direction, whatever its error."""
    assert em.mapped_fraction(lab_map(), SCENE) == pytest.approx(1.0, abs=1e-9)
    noisy = lab_map(noise=0.01, seed=1)
    assert em.mapped_fraction(noisy, SCENE) == pytest.approx(1.0, abs=1e-9)
    assert em.coverage(noisy, SCENE) < 0.7                  # only 68 % within 1 %, but all mapped
    assert em.mapped_fraction(lab_map(az_deg=(-30, 0)), SCENE) == pytest.approx(0.5, abs=1e-9)
    narrow = lab_map(azimuth_range=(-10 * DEG, 10 * DEG), elevation_range=(-12 * DEG, 12 * DEG))
    assert em.mapped_fraction(narrow, SCENE) == pytest.approx(20 / 60, abs=1e-9)
    assert em.mapped_fraction(sm.SurfaceMap(), SCENE) == 0.0
    with pytest.raises(TypeError, match="surface_map must be a SurfaceMap"):
        em.mapped_fraction("map", SCENE)


def test_true_ranges_and_function_truth():
    d = directions_from_angles(np.array([-10 * DEG, 0.0, 40 * DEG]), np.zeros(3))
    t, ids = em.true_ranges(SCENE, d)
    assert t[0] == pytest.approx(3.6 / math.cos(10 * DEG)) and SCENE.object_names[ids[0]] == "rear_wall"
    # straight ahead: the barrel's front (axis x = 0.02 m, z = 2.62 m, radius 0.12 m)
    assert t[1] == pytest.approx(2.62 - math.sqrt(0.12 ** 2 - 0.02 ** 2)) and SCENE.object_names[ids[1]] == "barrel"
    assert np.isinf(t[2]) and ids[2] == -1                       # past the wall's edge

    def frontal(directions):
        return 3.0 / directions[:, 2]

    m = sm.SurfaceMap()
    AZ, EL = np.meshgrid(m.azimuths, m.elevations)
    dd = directions_from_angles(AZ, EL).reshape(-1, 3)
    m.add_patch(SurfacePatch(dd * frontal(dd)[:, None], np.ones(len(dd)), 0, "stereo", LEFT, RIGHT, 0.0175))
    assert em.coverage(m, frontal) == pytest.approx(1.0)
    err = em.depth_errors(m, frontal)
    assert err["per_object"] == {} and err["mean_abs_rel_error"] < 1e-12


def test_bad_input_is_refused():
    m = sm.SurfaceMap()
    with pytest.raises(ValueError, match="tolerance must be a relative tolerance"):
        em.coverage(m, SCENE, tolerance=1.0)
    with pytest.raises(ValueError, match="radians"):
        em.coverage(m, SCENE, field=(-30, 30, -10, 10))
    with pytest.raises(ValueError, match="4 values"):
        em.coverage(m, SCENE, field=(0.0, 0.1))
    with pytest.raises(TypeError, match="truth must be a vsrlib.world.scene.Scene"):
        em.coverage(m, "scenes/lab.toml")
    with pytest.raises(TypeError, match="surface_map must be a SurfaceMap"):
        em.depth_errors(None, SCENE)
    with pytest.raises(ValueError, match="gross_threshold must be"):
        em.depth_errors(m, SCENE, gross_threshold=5)
    with pytest.raises(ValueError, match="no direction of the field meets a surface"):
        em.coverage(m, lambda d: np.full(len(d), np.inf))
