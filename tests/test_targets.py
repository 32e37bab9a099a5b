"""Tests of target selection on the border of the map (Sections 4.1.2, 5 step 1, 6.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsrlib.common import head
from vsrlib.observer.map.field import directions_from_angles
from vsrlib.observer.map.occlusion import line_of_sight_blocked, predict_occlusion
from vsrlib.observer.map.patch import SurfacePatch
from vsrlib.observer.map import surface_map as sm
from vsrlib.observer.select import targets as tg

DEG = math.pi / 180.0
STATE = head.HeadState()
LEFT, RIGHT = head.left_cam2home(STATE), head.right_cam2home(STATE)


def frontal(z, az_deg, el_deg, resolution=0.1 * DEG):
    """Cell-centre points of the frontal plane at depth z over a rectangle of directions."""
    (a0, a1), (e0, e1) = np.radians(az_deg), np.radians(el_deg)
    az, el = np.meshgrid(np.arange(a0 + resolution / 2, a1, resolution),
                         np.arange(e0 + resolution / 2, e1, resolution))
    d = directions_from_angles(az.ravel(), el.ravel())
    return d * (z / d[:, 2])[:, None]


def add(m, P, fixation=0):
    m.add_patch(SurfacePatch(P, np.ones(len(P)), fixation, "stereo", LEFT, RIGHT, 0.0175))


def two_candidate_map():
    """A near plate (z = 2.0 m) on the left and a far wall patch (z = 3.5 m) on the right."""
    m = sm.SurfaceMap(azimuth_range=(-25 * DEG, 25 * DEG), elevation_range=(-12 * DEG, 12 * DEG))
    add(m, frontal(2.0, (-12, -8), (-2, 2)), fixation=0)
    add(m, frontal(3.5, (8, 12), (-2, 2)), fixation=1)
    return m


def direction(az_deg, el_deg, r):
    return directions_from_angles(az_deg * DEG, el_deg * DEG) * r


def check_terms(choice, Pi, P0):
    """The reported terms of f recomputed from the chosen border point."""
    P = choice.border_point_home
    k1, k2, k3 = choice.weights
    R = np.linalg.norm(P)
    a_i = math.acos(np.clip(P @ Pi / R / np.linalg.norm(Pi), -1, 1))
    a_0 = math.acos(np.clip(P @ P0 / R / np.linalg.norm(P0), -1, 1))
    np.testing.assert_allclose(choice.terms, [k1 * R, k2 * a_i, k3 * a_0], rtol=1e-6, atol=1e-9)
    assert choice.f == pytest.approx(sum(choice.terms))


def test_k1_dominant_picks_the_nearer_candidate():
    m = two_candidate_map()
    far_point = direction(10, 0, 3.5 / math.cos(10 * DEG))
    choice = tg.select_target(m, far_point, far_point, k1=1.0, k2=0.0, k3=0.0)
    assert choice and choice.found
    assert choice.border_azimuth < 0 and choice.range_m < 2.1          # the near plate
    # the nearest border cell of a frontal plate is the one closest to straight ahead
    assert choice.border_azimuth == pytest.approx(-8.05 * DEG) and abs(choice.border_elevation) < 0.1 * DEG
    check_terms(choice, far_point, far_point)
    # and its f is the minimum over every border point
    b = m.border()
    assert choice.f <= np.min(np.linalg.norm(b.points_home, axis=1)) + 1e-12


def test_k3_dominant_picks_the_candidate_closer_to_the_first_fixation():
    m = two_candidate_map()
    near_point = direction(-10, 0, 2.0 / math.cos(10 * DEG))
    first = direction(10, 0, 3.5 / math.cos(10 * DEG))                  # P0 on the far patch
    choice = tg.select_target(m, near_point, first, k1=0.0, k2=0.0, k3=1.0)
    assert choice.border_azimuth > 0 and choice.range_m > 3.4          # the far patch
    assert choice.angle_first_rad < 2.1 * DEG
    check_terms(choice, near_point, first)
    # k2 dominant: the candidate closer to the current fixation (the near plate)
    choice2 = tg.select_target(m, near_point, first, k1=0.0, k2=1.0, k3=0.0)
    assert choice2.border_azimuth < 0
    check_terms(choice2, near_point, first)


def test_target_lies_just_past_the_edge_at_the_extrapolated_range():
    m = two_candidate_map()
    far_point = direction(10, 0, 3.5 / math.cos(10 * DEG))
    step = 1.0 * DEG
    choice = tg.select_target(m, far_point, far_point, k1=1.0, k2=0.0, k3=0.0, step=step)
    np.testing.assert_allclose(choice.outward, [1.0, 0.0], atol=1e-9)   # right edge of the plate
    assert choice.target_azimuth == pytest.approx(choice.border_azimuth + step, abs=1e-9)
    assert choice.target_elevation == pytest.approx(choice.border_elevation, abs=1e-9)
    assert not m.is_mapped(choice.target_azimuth, choice.target_elevation)
    # the plate is frontal at 2.0 m: the extrapolated target is on that plane
    assert choice.prediction_method == "plane"
    assert choice.target_home[2] == pytest.approx(2.0, rel=1e-6)
    assert choice.target_range == pytest.approx(np.linalg.norm(choice.target_home))
    # symmetric fixation: pan and tilt are the target's direction, vergence atan(b/2/R)
    pan, tilt, verg = tg.symmetric_fixation(choice.target_home)
    assert (pan, tilt) == pytest.approx((choice.target_azimuth, choice.target_elevation))
    assert verg == pytest.approx(math.atan(0.14 / choice.target_range))
    assert choice.candidates_considered == len(m.border())
    assert choice.candidates_tried >= 1


def test_occluded_and_excluded_directions_are_skipped():
    m = two_candidate_map()
    far_point = direction(10, 0, 3.5 / math.cos(10 * DEG))
    best = tg.select_target(m, far_point, far_point, k1=1.0, k2=0.0, k3=0.0)
    # mark the unmapped cells right of the plate occluded: the plate's right edge is skipped
    AZ, EL = np.meshgrid(m.azimuths, m.elevations)
    occluded = (AZ > -8 * DEG) & (AZ < -4 * DEG) & ~m.mapped
    choice = tg.select_target(m, far_point, far_point, k1=1.0, k2=0.0, k3=0.0, occlusion=occluded)
    assert choice.skipped["occluded"] > 0
    assert not occluded[m.cell_index(choice.target_azimuth, choice.target_elevation)[:2]]
    assert choice.f >= best.f and choice.border_azimuth < -8 * DEG + 0.1 * DEG
    # a target tried before is excluded, with its neighbourhood
    again = tg.select_target(m, far_point, far_point, k1=1.0, k2=0.0, k3=0.0, exclude_home=best.target_home[None])
    assert again.skipped["excluded"] > 0
    assert tg.angle_between(again.target_home, best.target_home) >= 0.5 * DEG
    # an OcclusionPrediction is accepted as well
    occ = predict_occlusion(m, LEFT, RIGHT, 0.0175)
    assert tg.select_target(m, far_point, far_point, occlusion=occ).found


def test_field_and_travel_limits_are_respected():
    m = two_candidate_map()
    far_point = direction(10, 0, 3.5 / math.cos(10 * DEG))
    field = (0.0, 25 * DEG, -10 * DEG, 10 * DEG)
    choice = tg.select_target(m, far_point, far_point, k1=1.0, k2=0.0, k3=0.0, field=field)
    assert choice.border_azimuth > 0 and choice.skipped["field"] > 0   # the plate lies outside
    assert field[0] <= choice.target_azimuth <= field[1]
    # a patch at the end of the pan travel: the outward step past 90 deg is refused
    wide = sm.SurfaceMap.for_travel_range(resolution=0.25 * DEG)
    az, el = np.meshgrid(np.arange(86.125, 89.9, 0.25) * DEG, np.arange(-1.875, 2, 0.25) * DEG)
    add(wide, directions_from_angles(az, el).reshape(-1, 3) * 3.0)   # 16 x 16 cells at 3 m
    here = direction(88, 0, 3.0)
    choice = tg.select_target(wide, here, here, k1=0.0, k2=0.0, k3=1.0)
    assert choice.found and choice.skipped["limits"] > 0
    assert abs(choice.target_azimuth) <= head.PAN_LIMIT_RAD


def test_line_of_sight_check_drops_targets_the_map_hides():
    """Figure 3 geometry: the wall's right edge extends behind box B for the right camera."""
    x_a = 0.14 - 0.14 * 3.6 / 2.5
    m = sm.SurfaceMap(azimuth_range=(-15 * DEG, 15 * DEG), elevation_range=(-10 * DEG, 10 * DEG))
    AZ, EL = np.meshgrid(m.azimuths, m.elevations)
    d = directions_from_angles(AZ, EL).reshape(-1, 3)
    PA, PB = d * (3.6 / d[:, 2])[:, None], d * (2.5 / d[:, 2])[:, None]
    in_b = (PB[:, 0] >= 0) & (PB[:, 0] <= 0.5) & (np.abs(PB[:, 1]) <= 0.3)
    in_a = (PA[:, 0] >= -1.0) & (PA[:, 0] <= x_a) & (np.abs(PA[:, 1]) <= 0.3) & ~in_b
    add(m, np.concatenate([PA[in_a], PB[in_b]]))
    first = direction(-3, 0, 3.6 / math.cos(3 * DEG))                  # P0 on the wall, near its right edge
    blind = tg.select_target(m, first, first, k1=0.0, k2=0.0, k3=1.0, check_line_of_sight=False)
    assert blind.border_point_home[2] == pytest.approx(3.6) and blind.outward[0] > 0.9
    assert line_of_sight_blocked(m, blind.target_home, tg._optic_points(blind.target_azimuth,
                                                                          blind.target_elevation)[1])
    seen = tg.select_target(m, first, first, k1=0.0, k2=0.0, k3=1.0)
    assert seen.skipped["line_of_sight"] > 0
    assert seen.f > blind.f
    left_o, right_o = tg._optic_points(seen.target_azimuth, seen.target_elevation)
    assert not line_of_sight_blocked(m, seen.target_home, left_o)
    assert not line_of_sight_blocked(m, seen.target_home, right_o)


def test_nothing_left_to_map():
    P = direction(0, 0, 3.0)
    empty = sm.SurfaceMap(azimuth_range=(-2 * DEG, 2 * DEG), elevation_range=(-1 * DEG, 1 * DEG))
    choice = tg.select_target(empty, P, P)
    assert not choice and "empty" in choice.reason and choice.target_home is None
    full = sm.SurfaceMap(azimuth_range=(-2 * DEG, 2 * DEG), elevation_range=(-1 * DEG, 1 * DEG))
    add(full, frontal(3.0, (-2, 2), (-1, 1)))
    assert full.n_mapped == full.n_cells
    choice = tg.select_target(full, P, P)
    assert not choice.found and "complete" in choice.reason
    # every border direction already mapped or outside the field
    m = two_candidate_map()
    choice = tg.select_target(m, P, P, field=(-1 * DEG, 1 * DEG, -1 * DEG, 1 * DEG))
    assert not choice.found and choice.candidates_valid == 0 and "no candidate left" in choice.reason
    assert choice.as_dict()["found"] is False


def test_bad_input_is_refused():
    m = two_candidate_map()
    P = direction(0, 0, 3.0)
    with pytest.raises(ValueError, match="k1 must be >= 0"):
        tg.select_target(m, P, P, k1=-1.0)
    with pytest.raises(ValueError, match="k3 must be a finite number >= 0"):
        tg.select_target(m, P, P, k3=math.nan)
    with pytest.raises(ValueError, match="all zero"):
        tg.select_target(m, P, P, k1=0, k2=0, k3=0)
    with pytest.raises(TypeError, match="k2 must be a number"):
        tg.select_target(m, P, P, k2="1")
    with pytest.raises(ValueError, match=r"current_fixation_home must be a finite 3-D point"):
        tg.select_target(m, P[:2], P)
    with pytest.raises(ValueError, match="first_fixation_home is at the platform centre"):
        tg.select_target(m, P, np.zeros(3))
    with pytest.raises(ValueError, match="step must be an angle in rad"):
        tg.select_target(m, P, P, step=1.0)                            # degrees by mistake
    with pytest.raises(ValueError, match="occlusion must be an OcclusionPrediction or a bool array"):
        tg.select_target(m, P, P, occlusion=np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="field azimuth must be"):
        tg.select_target(m, P, P, field=(-30, 30, -10, 10))
    with pytest.raises(TypeError, match="surface_map must be a SurfaceMap"):
        tg.select_target(None, P, P)


# ------------------------------------------------- criterion 8 and wider exclusions
def test_unmapped_view_fraction_counts_the_unknown_share_of_the_view():
    m = two_candidate_map()                              # near plate over az -12..-8, el -2..2 deg
    far_away = tg.unmapped_view_fraction(m, [0.0], [10 * DEG], half_width=1 * DEG)
    inside = tg.unmapped_view_fraction(m, [-10 * DEG], [0.0], half_width=1 * DEG)
    on_edge = tg.unmapped_view_fraction(m, [-8 * DEG], [0.0], half_width=2 * DEG)
    assert far_away[0] == 1.0 and inside[0] == 0.0
    assert on_edge[0] == pytest.approx(0.5, abs=0.05)   # half the view lies on the plate
    # only in-field directions count: a field ending at the plate's right edge leaves the view
    # on the plate alone
    clipped = tg.unmapped_view_fraction(m, [-8 * DEG], [0.0], half_width=2 * DEG,
                                        field=(-20 * DEG, -8 * DEG, -2 * DEG, 2 * DEG))
    assert clipped[0] < 0.1
    # per view: a view half outside the field uncovers half as much as one inside it
    field = (-30 * DEG, 30 * DEG, -10 * DEG, 10 * DEG)
    inside_field = tg.unmapped_view_fraction(m, [0.0], [0.0], half_width=2 * DEG, field=field, per="view")
    half_out = tg.unmapped_view_fraction(m, [0.0], [10 * DEG], half_width=2 * DEG, field=field, per="view")
    per_field = tg.unmapped_view_fraction(m, [0.0], [10 * DEG], half_width=2 * DEG, field=field)
    assert inside_field[0] == pytest.approx(1.0, abs=0.03)
    assert half_out[0] == pytest.approx(0.5, abs=0.05) and per_field[0] == 1.0
    with pytest.raises(ValueError, match="half_width must be an angle in rad"):
        tg.unmapped_view_fraction(m, [0.0], [0.0], half_width=10.0)
    with pytest.raises(ValueError, match="per must be 'field' or 'view'"):
        tg.unmapped_view_fraction(m, [0.0], [0.0], per="cells")
    # directions known hidden or searched in vain are not there to be uncovered
    hidden = np.zeros(m.shape, bool)
    hidden[:, m.azimuths < 0.0] = True
    halved = tg.unmapped_view_fraction(m, [0.0], [0.0], half_width=2 * DEG, field=field, per="view",
                                       exclude=hidden)
    assert halved[0] == pytest.approx(0.5, abs=0.05)
    with pytest.raises(ValueError, match="exclude must have the map's shape"):
        tg.unmapped_view_fraction(m, [0.0], [0.0], exclude=np.zeros((3, 3), bool))


def test_criterion_8_term_moves_the_choice_towards_the_unknown_field():
    m = sm.SurfaceMap(azimuth_range=(-25 * DEG, 25 * DEG), elevation_range=(-12 * DEG, 12 * DEG))
    add(m, frontal(2.0, (-4, 4), (-2, 2)), fixation=0)
    field = (-5 * DEG, 25 * DEG, -4 * DEG, 4 * DEG)      # the unknown field lies to the right
    P = direction(0, 0, 2.0)
    plain = tg.select_target(m, P, P, k1=1.0, k2=0.0, k3=0.0, field=field)
    # by range alone, the nearest border points of a frontal plate are on its top or bottom edge
    assert abs(plain.border_elevation) > 1.5 * DEG and abs(plain.border_azimuth) < 0.5 * DEG
    assert plain.term_unmapped == 0.0 and plain.score == pytest.approx(plain.f)
    wide = tg.select_target(m, P, P, k1=1.0, k2=0.0, k3=0.0, k4=5.0, field=field)
    assert wide.border_azimuth > 3.5 * DEG                # the right edge: its view holds more unknown
    np.testing.assert_allclose(wide.outward, [1.0, 0.0], atol=1e-9)
    assert wide.unmapped_fraction > 0.5
    check_terms(wide, P, P)                               # the paper's f is still reported as such
    assert wide.term_unmapped == pytest.approx(5.0 * (1.0 - wide.unmapped_fraction))
    assert wide.score == pytest.approx(wide.f + wide.term_unmapped)
    with pytest.raises(ValueError, match="k4 must be >= 0"):
        tg.select_target(m, P, P, k4=-1.0)


def test_per_point_exclusion_radii():
    m = two_candidate_map()
    far_point = direction(10, 0, 3.5 / math.cos(10 * DEG))
    best = tg.select_target(m, far_point, far_point, k1=1.0, k2=0.0, k3=0.0)
    # a wide radius round the chosen border point leaves the whole near plate's border
    wide = tg.select_target(m, far_point, far_point, k1=1.0, k2=0.0, k3=0.0,
                            exclude_home=[best.border_point_home, far_point], exclude_radius=[10 * DEG, 0.0])
    assert wide.border_azimuth > 0 and wide.range_m > 3.4 and wide.skipped["excluded"] > 0
    with pytest.raises(ValueError, match="exclude_radius must be an angle in rad"):
        tg.select_target(m, far_point, far_point, exclude_home=[far_point], exclude_radius=[0.1, 0.2])
