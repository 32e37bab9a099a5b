"""Surface continuation: dominant planes of the matched disparity, matched along each plane."""

import cv2
import numpy as np
import pytest

from vsrlib.observer.cues.matching.seeded import match_seeded
from vsrlib.observer.estimate import continuation as cont


def _slanted_pair(shape=(160, 224), plane=(0.0, 0.5, 12.0), seed=0):
    """A random texture seen on a plane ``d = a col + b row + c`` (px): left(r, c) = right(r, c - d)."""
    rng = np.random.default_rng(seed)
    H, W = shape
    right = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.2)
    right = cv2.normalize(right, None, 20, 235, cv2.NORM_MINMAX)
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float32)
    a, b, c = plane
    disparity = a * cols + b * rows + c
    left = cv2.remap(right, cols - disparity, rows, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return np.clip(left, 0, 255).astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8), disparity


def test_dominant_planes_recover_two_planes_among_outliers():
    rng = np.random.default_rng(1)
    H, W = 120, 160
    rows, cols = np.mgrid[0:H, 0:W].astype(float)
    disparity = np.where(cols < 90, 30.0 + 0.02 * cols, 10.0 + 0.6 * rows)
    disparity += rng.normal(0, 0.1, disparity.shape)
    outliers = rng.random(disparity.shape) < 0.05
    disparity[outliers] = rng.uniform(0, 80, outliers.sum())
    planes, labels = cont.dominant_planes(disparity, np.ones((H, W), bool), max_planes=4, min_share=0.1)
    assert len(planes) == 2
    found = sorted((round(p.a, 2), round(p.b, 2)) for p in planes)
    assert found == [(0.0, 0.6), (0.02, 0.0)]
    left_plane = next(p for p in planes if p.b < 0.1)
    assert abs(left_plane.c - 30.0) < 0.05 and left_plane.rms_px < 0.15
    # the inliers are the plane's own pixels, not the outliers
    assert np.mean(labels[outliers] >= 0) < 0.05
    assert np.mean(labels[~outliers] >= 0) > 0.95


def test_dominant_planes_offer_nothing_without_support():
    disparity = np.full((50, 60), 20.0)
    valid = np.zeros((50, 60), bool)
    valid[10, 10:15] = True
    planes, labels = cont.dominant_planes(disparity, valid)
    assert planes == [] and (labels == -1).all()


def test_continuation_matches_a_slanted_plane_beyond_the_first_window():
    # a surface whose disparity grows by 0.5 px per row: one constant prior holds a band of
    # it; the continuation of the plane matched in that band reaches the rest
    left, right, truth = _slanted_pair()
    prior = np.full(left.shape, 52.0)
    first = match_seeded(left, right, prior, half_width=6, backend="opencv", refine_window=9)
    grown, source, planes = cont.grow_matches(left, right, first, max_planes=2, reach_px=48, refine_window=9)
    inside = np.zeros(left.shape, bool)
    inside[10:-10, 80:-10] = True  # right pixels inside the image for every row
    good_first = inside & first.valid & (np.abs(first.disparity - truth) <= 0.5)
    good = inside & grown.valid & (np.abs(grown.disparity - truth) <= 0.5)
    assert good_first.sum() < 0.4 * inside.sum()
    assert good.sum() > 2 * good_first.sum()
    assert abs(planes[0].b - 0.5) < 0.02
    added = inside & grown.valid & ~first.valid
    assert np.median(np.abs(grown.disparity[added] - truth[added])) < 0.15
    assert (source[added] == 1).all()


def test_grow_matches_replaces_first_matches_only_on_the_plane():
    left, right, truth = _slanted_pair()
    first = match_seeded(left, right, np.full(left.shape, 52.0), half_width=6, backend="opencv", refine_window=9)
    grown, source, planes = cont.grow_matches(left, right, first, max_planes=2, refine_window=9)
    kept = first.valid & (source == 0)
    np.testing.assert_array_equal(grown.disparity[kept], first.disparity[kept])
    # a first match replaced gave way to a match within on_plane_px (0.5) of the plane, and a better one
    replaced = first.valid & (source > 0)
    assert replaced.any()
    plane = cont.plane_disparity(planes[0], left.shape)
    assert (np.abs(grown.disparity[replaced] - plane[replaced]) <= 0.5 + 1e-4).all()
    err_first = np.abs(first.disparity - truth)[replaced]
    err_grown = np.abs(grown.disparity - truth)[replaced]
    assert np.median(err_grown) < 0.5 * np.median(err_first)
    # the input is not changed
    assert np.isnan(first.disparity[~first.valid]).all()


def test_grow_matches_with_no_plane_is_a_copy():
    left, right, _ = _slanted_pair(shape=(64, 96))
    first = match_seeded(left, right, np.full(left.shape, 30.0), backend="opencv")
    grown, source, planes = cont.grow_matches(left, right, first, max_planes=0)
    assert planes == [] and not source.any()
    np.testing.assert_array_equal(grown.valid, first.valid)
    assert grown.disparity is not first.disparity


def test_match_along_plane_measures_the_plane_itself():
    left, right, truth = _slanted_pair(plane=(0.03, 0.4, 8.0))
    plane = cont.Plane(0.03, 0.4, 8.2, 0, 0.0)  # 0.2 px off: the matcher measures, the plane only seeds
    mask = np.zeros(left.shape, bool)
    mask[20:-20, 100:-20] = True
    result, cost = cont.match_along_plane(left, right, plane, mask, refine_window=9)
    assert result.valid[mask].mean() > 0.9
    err = np.abs(result.disparity - truth)[result.valid]
    assert np.median(err) < 0.1
    assert np.isfinite(cost[result.valid]).all() and np.isinf(cost[~result.valid]).all()
    assert not result.valid[~mask].any()


@pytest.mark.parametrize("kwargs, message", [
    ({"max_planes": 20}, r"max_planes must be"),
    ({"min_share": 0.0}, r"min_share must be"),
    ({"tolerance_px": -1.0}, r"tolerance_px must be"),
])
def test_dominant_planes_reject_bad_options(kwargs, message):
    with pytest.raises(ValueError, match=message):
        cont.dominant_planes(np.zeros((20, 20)), np.ones((20, 20), bool), **kwargs)


def test_dominant_planes_reject_arrays_of_two_shapes():
    with pytest.raises(ValueError, match=r"disparity and valid must be \(H, W\) arrays of one shape"):
        cont.dominant_planes(np.zeros((20, 20)), np.ones((20, 21), bool))


def test_grow_matches_rejects_bad_input():
    left, right, _ = _slanted_pair(shape=(64, 96))
    first = match_seeded(left, right, np.full(left.shape, 30.0), backend="opencv")
    with pytest.raises(TypeError, match="result must be a MatchResult"):
        cont.grow_matches(left, right, first.disparity)
    with pytest.raises(ValueError, match="reach_px must be"):
        cont.grow_matches(left, right, first, reach_px=0)
