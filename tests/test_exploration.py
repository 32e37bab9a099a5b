"""Targets in the unknown field (vsrlib.observer.select.exploration) and the loop that uses them.

The loop used to stop where the map's border offered nothing: a first fixation that found
no focus peak ended the run with an empty map (the low-texture scene, 20 of 20 seeds), and
a used-up border ended it with most of the field unknown (the clutter scene, after two
fixations). Checked here on synthetic maps and, against ground truth, on the low-texture
scene, whose straight-ahead direction is a blank board.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from vsrlib import evaluate
from vsrlib.evaluate.reconstruction import reconstruction_metrics
from vsrlib.common import head
from vsrlib.observer import loop as rc
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, directions_from_angles
from vsrlib.observer.map.patch import SurfacePatch
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.observer.select import exploration as ex
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import scene_from_dict

DEG = math.pi / 180.0
ROOT = Path(__file__).resolve().parents[1]
STATE = head.HeadState()


def wall_map(az_deg, el_deg=(-12, 12), z=3.0):
    """A map holding a frontal wall at depth z (m) over a rectangle of directions (deg)."""
    m = SurfaceMap()
    (a0, a1), (e0, e1) = np.radians(az_deg), np.radians(el_deg)
    r = m.resolution
    az, el = np.meshgrid(np.arange(a0 + r / 2, a1, r), np.arange(e0 + r / 2, e1, r))
    d = directions_from_angles(az.ravel(), el.ravel())
    P = d * (z / d[:, 2])[:, None]
    m.add_patch(SurfacePatch(P, np.ones(len(P)), 0, "stereo", head.left_cam2home(STATE),
                             head.right_cam2home(STATE), 0.0175))
    return m


def test_lattice_covers_the_field_edges_included():
    az, el = ex.exploration_directions(FIELD_OF_INTEREST_RAD, spacing=10 * DEG)
    assert np.isclose(az.min(), -30 * DEG) and np.isclose(az.max(), 30 * DEG)
    assert np.isclose(el.min(), -10 * DEG) and np.isclose(el.max(), 10 * DEG)
    steps = np.diff(np.unique(np.round(az, 12)))
    assert steps.max() <= 10 * DEG + 1e-12 and len(az) == 7 * 3
    with pytest.raises(ValueError, match="spacing"):
        ex.exploration_directions(FIELD_OF_INTEREST_RAD, spacing=0.0)


def test_nominal_range_from_the_map_or_the_calibration_span():
    assert ex.nominal_range(SurfaceMap(), [1.5, 2.0, 4.5]) == pytest.approx(math.sqrt(1.5 * 4.5))
    assert ex.nominal_range(wall_map((-5, 5), (-1, 1), z=2.0), [1.5, 4.5]) == pytest.approx(2.0, rel=3e-3)
    with pytest.raises(ValueError, match="calibration_distances_m"):
        ex.nominal_range(SurfaceMap(), [])


def test_empty_map_chooses_straight_ahead_then_its_neighbour():
    choice = ex.select_exploration_target(SurfaceMap(), None, field=FIELD_OF_INTEREST_RAD, range_m=2.5)
    assert choice.found and choice.prediction_method == ex.EXPLORATION_METHOD
    assert choice.target_azimuth == pytest.approx(0.0, abs=1e-9)
    assert choice.target_elevation == pytest.approx(0.0, abs=1e-9)
    assert np.linalg.norm(choice.target_home) == pytest.approx(2.5)
    again = ex.select_exploration_target(SurfaceMap(), None, field=FIELD_OF_INTEREST_RAD, range_m=2.5,
                                         exclude_home=choice.target_home[None])
    assert again.found and 5 * DEG < abs(again.target_azimuth) < 15 * DEG


def test_the_view_chosen_uncovers_the_unknown_half_of_the_field():
    m = wall_map((-2, 45))                       # everything right of az -2 deg is mapped
    Pi = directions_from_angles(10 * DEG, 0.0) * 3.0
    choice = ex.select_exploration_target(m, Pi, field=FIELD_OF_INTEREST_RAD, range_m=3.0)
    assert choice.found and choice.target_azimuth < -10 * DEG
    assert choice.unmapped_fraction > 0.5
    assert choice.score == pytest.approx(choice.term_unmapped + choice.f)


def test_a_mapped_field_has_no_reachable_view_left():
    choice = ex.select_exploration_target(wall_map((-45, 45)), None, field=FIELD_OF_INTEREST_RAD, range_m=3.0)
    assert not choice.found and "reachable field is mapped" in choice.reason
    # views whose unknown part is all hidden (avoid) do not count either
    m = wall_map((-2, 45))
    avoid = ~m.mapped
    choice = ex.select_exploration_target(m, None, field=FIELD_OF_INTEREST_RAD, range_m=3.0, avoid=avoid)
    assert not choice.found


def test_bad_options_are_named():
    with pytest.raises(ValueError, match="range_m"):
        ex.select_exploration_target(SurfaceMap(), None, field=FIELD_OF_INTEREST_RAD, range_m=0.0)
    with pytest.raises(TypeError, match="surface_map"):
        ex.select_exploration_target(None, None, field=FIELD_OF_INTEREST_RAD, range_m=2.0)
    with pytest.raises(ValueError, match="field"):
        ex.select_exploration_target(SurfaceMap(), None, field=(1.0, 0.0, 0.0, 0.1), range_m=2.0)


@pytest.fixture(scope="module")
def low_texture_run():
    """Two paper-mode fixations on the low-texture scene: the left image centre is a blank board."""
    scene = scene_from_dict(tomllib.loads((ROOT / "scenes" / "low_texture.toml").read_text()),
                            source="scenes/low_texture.toml")
    calibration = evaluate.calibrate_for_fixation(seed=5, quick=False)
    world = VirtualHead(scene, seed=0, noise_sigma=1.0)
    return world, rc.reconstruct(world.device, calibration, fixations=2, mode="paper", progress=False)


def test_a_failed_start_is_replaced_by_a_view_of_the_unknown_field(low_texture_run):
    world, run = low_texture_run
    first = run.log.iloc[0]
    # the paper's start found no focus peak (truth: a surface with no texture there), so the
    # first fixation went on to a view of the unknown field and the run did not end
    assert first.success and first.target_source == "exploration" and first.fixation_retries >= 1
    assert len(run.log) == 2 and run.stop_reason == "2 fixation(s) done"
    m = reconstruction_metrics(world, run)
    assert m["coverage"] > 0.03                       # measured 0.104 (seed 0, six fixations)
    assert m["field_mean_abs_rel_error"] < 2e-3 and m["field_gross_error_fraction"] < 1e-3
