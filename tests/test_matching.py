"""Tests of the seeded stereo matcher (vsrlib.observer.cues.matching.*) and the Motorcycle
check (vsrlib.evaluate.motorcycle).

Test pairs are synthesised here: a band-limited random texture is taken as
the right image and the left image is resampled from it with cv2.remap for a
known disparity field, so the truth never comes from the matcher.
"""

import cv2
import numpy as np
import pytest

from vsrlib.observer.cues.matching.refine import refine_disparity
from vsrlib.observer.cues.matching.result import MatchResult
from vsrlib.observer.cues.matching.seeded import match_seeded
from vsrlib.observer.cues.matching.sgm import OUTSIDE, aggregate
from vsrlib.observer.cues.matching.triangulate import depth_to_disparity, disparity_to_points
from vsrlib.evaluate.motorcycle import (bad_pixel_rate, coarse_prior_from_truth,
                             compare_on_motorcycle, density)

# --------------------------------------------------------------------------
# synthetic pairs


def band_limited_texture(shape, rng):
    """Fine plus coarse Gaussian-filtered noise, grey levels around 128."""
    fine = cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0), 1.5)
    coarse = cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0), 6.0)
    texture = fine / fine.std() + 0.5 * coarse / coarse.std()
    return 128.0 + 35.0 * texture / texture.std()


def render_pair(disparity, rng, *, noise=1.0, margin=160):
    """Left and right uint8 images for a left-image disparity field (px).

    The right image shows the texture at columns ``margin ..``; left pixel
    (r, c) shows the texture point that right pixel (r, c - d) shows.
    """
    height, width = disparity.shape
    texture = band_limited_texture((height, width + margin), rng).astype(np.float32)
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    map_x = cols - disparity.astype(np.float32) + margin
    left = cv2.remap(texture, map_x, rows, cv2.INTER_CUBIC)
    right = texture[:, margin:margin + width]

    def to_uint8(image):
        noisy = image + rng.normal(0.0, noise, image.shape)
        return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)

    return to_uint8(left), to_uint8(right)


def cell_prior(disparity, *, cells=10, bin_px=8):
    """Piecewise-constant prior: per-cell median rounded to bin_px (test's own)."""
    height, width = disparity.shape
    prior = np.empty((height, width))
    row_edges = np.linspace(0, height, cells + 1).astype(int)
    col_edges = np.linspace(0, width, cells + 1).astype(int)
    for r0, r1 in zip(row_edges[:-1], row_edges[1:]):
        for c0, c1 in zip(col_edges[:-1], col_edges[1:]):
            median = np.median(disparity[r0:r1, c0:c1])
            prior[r0:r1, c0:c1] = bin_px * round(median / bin_px)
    return prior


@pytest.fixture(scope="module")
def slanted_plane():
    height = width = 256
    cols = np.arange(width, dtype=np.float64)
    truth = np.broadcast_to(40.0 + 30.0 * cols / (width - 1), (height, width)).copy()
    left, right = render_pair(truth, np.random.default_rng(20240601))
    return left, right, truth


def interior(shape, *, border=16, left_border=80):
    keep = np.zeros(shape, dtype=bool)
    keep[border:-border, left_border:-border] = True
    return keep


# --------------------------------------------------------------------------
# accuracy


@pytest.mark.parametrize("backend", ["numpy", "opencv"])
def test_slanted_plane_recovered_from_coarse_prior(slanted_plane, backend):
    left, right, truth = slanted_plane
    prior = cell_prior(truth)
    assert np.abs(prior - truth).max() <= 5.5  # the prior is coarse, not the answer
    result = match_seeded(left, right, prior, backend=backend)
    assert result.backend == backend
    assert isinstance(result, MatchResult)
    assert result.disparity.shape == truth.shape and result.disparity.dtype == np.float32
    keep = interior(truth.shape)
    assert result.valid[keep].mean() >= 0.90
    error = np.abs(result.disparity - truth)[keep & result.valid]
    assert np.median(error) < 0.2
    assert np.mean(error > 1.0) < 0.01
    np.testing.assert_array_equal(result.valid, np.isfinite(result.disparity))
    assert np.all(np.isnan(result.cost[~result.valid]))


@pytest.mark.parametrize("backend", ["numpy", "opencv"])
def test_cylinder_in_front_of_plane(backend):
    height, width = 200, 320
    rng = np.random.default_rng(7)
    cols = np.arange(width, dtype=np.float64)
    centre, radius = 180.0, 60.0
    x = (cols - centre) / radius
    background = 30.0 + 4.0 * cols / width
    bump = 44.0 + 10.0 * np.sqrt(np.clip(1.0 - x ** 2, 0.0, None))
    row_truth = np.where(np.abs(x) < 1.0, bump, background)
    truth = np.broadcast_to(row_truth, (height, width)).copy()
    left, right = render_pair(truth, rng)
    prior = cell_prior(truth)
    result = match_seeded(left, right, prior, half_width=8, backend=backend)
    # The surface of the cylinder, where the coarse prior's window held the truth.
    surface = np.zeros(truth.shape, dtype=bool)
    surface[12:-12, :] = np.abs(x) < 0.9
    surface &= np.abs(truth - np.rint(prior)) <= 8 - 2
    assert surface.sum() > 0.5 * np.sum(np.abs(x) < 0.9) * (height - 24)
    assert result.valid[surface].mean() > 0.85
    error = np.abs(result.disparity - truth)[surface & result.valid]
    assert np.median(error) < 0.25
    assert np.percentile(error, 95) < 1.0
    # The curvature is recovered, not flattened: centre nearer than the flanks.
    centre_cols = np.abs(x) < 0.1
    flank_cols = (np.abs(x) > 0.7) & (np.abs(x) < 0.85)
    centre_d = np.nanmedian(result.disparity[20:-20][:, centre_cols])
    flank_d = np.nanmedian(result.disparity[20:-20][:, flank_cols])
    assert centre_d - flank_d == pytest.approx(
        np.median(truth[0, centre_cols]) - np.median(truth[0, flank_cols]), abs=0.5)


def test_smoothness_compares_absolute_disparities_across_seed_cells():
    # Constant disparity 37 px.  Only the left image columns < 60 are
    # textured; the rest of both images is flat and noise-free, so at
    # columns >= 100 every candidate costs the same and only the SGM paths
    # entering from the textured side decide.  The prior is 32 px left of
    # column 100 and 40 px right of it: the same absolute disparity 37 is
    # label 11 on the left (window 26..38) and label 3 on the right (window
    # 34..46).  A recursion that compared labels would give 45 px there.
    height, width, true_d, textured, boundary = 64, 160, 37, 60, 100
    rng = np.random.default_rng(3)
    texture = np.rint(np.clip(band_limited_texture((height, width), rng), 0, 255))
    right = np.full((height, width), 128, dtype=np.uint8)
    right[:, :textured - true_d] = texture[:, :textured - true_d]
    left = np.full_like(right, 128)
    left[:, true_d:] = right[:, :width - true_d]  # left(c) = right(c - 37)
    left[:, :true_d] = texture[:, width - true_d:]
    prior = np.where(np.arange(width)[None, :] < boundary, 32.0, 40.0) * np.ones((height, 1))
    result = match_seeded(left, right, prior, max_cost_ratio=None, uniqueness=0.0,
                          lr_tolerance=100.0, subpixel=False, backend="numpy")
    textured_side = result.disparity[8:-8, 45:55]
    np.testing.assert_array_equal(textured_side, true_d)
    flat_side = result.disparity[8:-8, boundary:boundary + 40]
    np.testing.assert_array_equal(flat_side, true_d)


def reference_sgm(cost, base, active, p1, p2, directions):
    """Plain-loop SGM over absolute disparities (the test's own).

    ``cost`` (H, W, K) with label k at pixel p meaning disparity
    ``base[p] + k``; returns the summed path costs (H, W, K) at active
    pixels.  A path restarts (L = C) after an inactive or outside pixel.
    """
    height, width, n_labels = cost.shape
    total = np.zeros(cost.shape, dtype=np.int64)
    for dr, dc in directions:
        path = np.zeros(cost.shape, dtype=np.int64)
        rows = range(height) if dr >= 0 else range(height - 1, -1, -1)
        cols = range(width) if dc >= 0 else range(width - 1, -1, -1)
        order = [(r, c) for r in rows for c in cols] if dr != 0 else \
                [(r, c) for c in cols for r in rows]
        for r, c in order:
            if not active[r, c]:
                continue
            qr, qc = r - dr, c - dc
            if not (0 <= qr < height and 0 <= qc < width and active[qr, qc]):
                path[r, c] = cost[r, c]
                continue
            previous = path[qr, qc]
            lowest = previous.min()
            for k in range(n_labels):
                d = base[r, c] + k
                options = []
                for j in range(n_labels):
                    jump = abs(d - (base[qr, qc] + j))
                    penalty = 0 if jump == 0 else (p1 if jump == 1 else p2)
                    options.append(previous[j] + penalty)
                path[r, c, k] = cost[r, c, k] + min(options) - lowest
        total += path
    return total


@pytest.mark.parametrize("paths", [4, 8])
def test_aggregation_matches_plain_loop_reference(paths):
    rng = np.random.default_rng(11 + paths)
    height, width, n_labels = 9, 13, 5
    base = np.repeat(np.repeat(rng.integers(10, 22, (3, 4)), 3, axis=0), 4, axis=1)[:height, :width]
    active = rng.random((height, width)) > 0.15
    cost = rng.integers(0, 49, (height, width, n_labels))
    cost[rng.random(cost.shape) < 0.1] = OUTSIDE  # clipped windows
    padded = np.full((height, n_labels + 2, width), OUTSIDE, dtype=np.int16)
    padded[:, 1:-1, :] = cost.transpose(0, 2, 1)
    padded[~active.repeat(n_labels + 2).reshape(height, width, -1).transpose(0, 2, 1)] = OUTSIDE
    result = aggregate(padded, np.where(active, base, 0), active, 7, 40, paths)
    directions = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    if paths == 8:
        directions += [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    expected = reference_sgm(np.where(active[..., None], cost, OUTSIDE), base, active,
                             7, 40, directions)
    np.testing.assert_array_equal(result.transpose(0, 2, 1)[active], expected[active])


# --------------------------------------------------------------------------
# the search never leaves its windows


def test_search_windows_and_evaluation_count(slanted_plane):
    left, right, truth = slanted_plane
    height, width = truth.shape
    half_width = 5
    prior = cell_prior(truth)
    prior[:, :20] = 12.0          # windows clipped at the image's left edge
    prior[:10, 20:40] = -2.0      # clipped at disparity 0
    prior[200:, 200:] = np.nan    # no prior
    prior[10:20, 0:5] = 40.0      # empty window: right pixel would be off-image
    mask = np.ones((height, width), dtype=bool)
    mask[100:130, 100:180] = False
    result = match_seeded(left, right, prior, half_width=half_width, mask=mask, backend="numpy")

    cols = np.arange(width)[None, :] * np.ones((height, 1), dtype=int)
    rounded = np.rint(np.nan_to_num(prior, nan=0.0)).astype(int)
    low = np.maximum(rounded - half_width, 0)
    high = np.minimum(rounded + half_width, cols)
    matched = mask & np.isfinite(prior) & (low <= high)
    assert not matched[10:20, 0:5].any()
    np.testing.assert_array_equal(result.searched_min, np.where(matched, low, -1))
    np.testing.assert_array_equal(result.searched_max, np.where(matched, high, -1))
    assert result.searched_min.dtype == np.int32 and result.searched_max.dtype == np.int32
    assert result.evaluations == int(np.sum((high - low + 1)[matched]))
    assert result.evaluations < height * width * (2 * half_width + 1)

    valid = result.valid
    assert not valid[~matched].any()
    d = result.disparity[valid]
    assert np.all(d >= result.searched_min[valid])
    assert np.all(d <= result.searched_max[valid])


@pytest.mark.parametrize("backend", ["numpy", "opencv"])
def test_wrong_prior_mostly_invalid(slanted_plane, backend):
    left, right, truth = slanted_plane
    for offset in (+25.0, -25.0):
        prior = cell_prior(truth) + offset
        result = match_seeded(left, right, prior, backend=backend)
        assert result.valid.mean() < 0.10, offset
        if result.valid.any():
            # Whatever survives is no more often confidently wrong than right.
            error = np.abs(result.disparity - truth)[result.valid]
            assert np.mean(error > 2.0) <= 1.0


@pytest.mark.parametrize("backend", ["numpy", "opencv"])
def test_frontal_prior_recovers_only_surfaces_near_its_depth(backend):
    # Figure 11 of the paper: a frontal-surface prior (one disparity for the
    # whole image) gives reliable disparities only near that depth.
    height, width = 192, 320
    truth = np.where(np.arange(width)[None, :] < 160, 40.0, 64.0) * np.ones((height, 1))
    left, right = render_pair(truth, np.random.default_rng(5))
    result = match_seeded(left, right, np.full(truth.shape, 42.0), backend=backend)
    near = np.zeros(truth.shape, dtype=bool)
    near[16:-16, 60:150] = True
    far = np.zeros(truth.shape, dtype=bool)
    far[16:-16, 176:-16] = True
    assert result.valid[near].mean() > 0.9
    assert np.median(np.abs(result.disparity - truth)[near & result.valid]) < 0.2
    assert result.valid[far].mean() < 0.1


def test_default_mask_is_finite_prior(slanted_plane):
    left, right, truth = slanted_plane
    prior = cell_prior(truth)
    prior[:, 128:] = np.nan
    result = match_seeded(left, right, prior)
    assert not result.valid[:, 128:].any()
    assert (result.searched_min[:, 128:] == -1).all()
    assert result.valid[16:-16, 80:120].mean() > 0.9


# --------------------------------------------------------------------------
# errors


def test_input_errors():
    image = np.zeros((20, 30), dtype=np.uint8)
    prior = np.full((20, 30), 5.0)
    with pytest.raises(ValueError, match=r"same shape.*\(20, 30\).*\(20, 31\)"):
        match_seeded(image, np.zeros((20, 31), np.uint8), prior)
    with pytest.raises(ValueError, match="2-D grey"):
        match_seeded(np.zeros((20, 30, 3), np.uint8), np.zeros((20, 30, 3), np.uint8), prior)
    with pytest.raises(ValueError, match=r"initial_disparity must have the images' shape"):
        match_seeded(image, image, np.full((20, 29), 5.0))
    with pytest.raises(ValueError, match="mask is empty"):
        match_seeded(image, image, prior, mask=np.zeros((20, 30), bool))
    with pytest.raises(ValueError, match="mask is empty"):
        match_seeded(image, image, np.full((20, 30), np.nan))
    with pytest.raises(ValueError, match=r"mask must have the images' shape"):
        match_seeded(image, image, prior, mask=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="half_width must be an integer >= 1"):
        match_seeded(image, image, prior, half_width=0)
    with pytest.raises(ValueError, match="block_size must be an odd integer >= 3"):
        match_seeded(image, image, prior, block_size=6)
    with pytest.raises(ValueError, match="block_size must be an odd integer >= 3"):
        match_seeded(image, image, prior, block_size=1)
    with pytest.raises(ValueError, match=r"outside the possible disparity range 0\.\.29"):
        match_seeded(image, image, np.full((20, 30), 30.0))
    with pytest.raises(ValueError, match="p1 <= p2"):
        match_seeded(image, image, prior, p1=10.0, p2=5.0)
    with pytest.raises(ValueError, match=r"uniqueness must be >= 0 and < 1, got 1.0"):
        match_seeded(image, image, prior, uniqueness=1.0)
    with pytest.raises(TypeError, match="lr_tolerance must be a number"):
        match_seeded(image, image, prior, lr_tolerance="1")


# --------------------------------------------------------------------------
# geometry


def test_disparity_to_points_by_hand():
    disparity = np.full((3, 4), np.nan)
    disparity[1, 2] = 140.0
    disparity[2, 3] = 70.0
    disparity[0, 0] = 0.0
    disparity[0, 1] = -3.0
    points = disparity_to_points(disparity, focal_px=1000.0, baseline_m=0.28,
                                 principal_point=(1.5, 1.0))
    assert points.shape == (3, 4, 3)
    # Z = 1000 * 0.28 / 140 = 2 m; X = (2 - 1.5) * 2 / 1000; Y = (1 - 1) * 2 / 1000.
    np.testing.assert_allclose(points[1, 2], [0.001, 0.0, 2.0])
    # Z = 4 m; X = (3 - 1.5) * 4 / 1000 = 0.006; Y = (2 - 1) * 4 / 1000 = 0.004.
    np.testing.assert_allclose(points[2, 3], [0.006, 0.004, 4.0])
    assert np.isnan(points[0, 0]).all() and np.isnan(points[0, 1]).all()
    assert np.isnan(points[0, 2]).all()
    with pytest.raises(ValueError, match="principal_point"):
        disparity_to_points(disparity, focal_px=1.0, baseline_m=1.0, principal_point=(1.0,))
    with pytest.raises(ValueError, match="focal_px"):
        disparity_to_points(disparity, focal_px=0.0, baseline_m=1.0, principal_point=(0, 0))


def test_depth_to_disparity_by_hand():
    # docs/architecture.md: 17.5 mm lens, 1358 px, 0.28 m baseline: 155 px at 2.45 m.
    assert depth_to_disparity(2.45, focal_px=1358.0, baseline_m=0.28) == pytest.approx(155.2, abs=0.1)
    out = depth_to_disparity(np.array([2.0, 0.0, np.inf, -1.0]), focal_px=1000.0, baseline_m=0.28)
    np.testing.assert_allclose(out[0], 140.0)
    assert np.isnan(out[1:]).all()
    with pytest.raises(ValueError, match="baseline_m"):
        depth_to_disparity(1.0, focal_px=1.0, baseline_m=-1.0)


# --------------------------------------------------------------------------
# real-data helpers


def test_coarse_prior_from_truth_by_hand():
    inf = np.inf
    truth = np.array([
        [10.0, 11.0, inf, inf],
        [13.0, inf, inf, inf],
        [20.0, 21.0, 5.0, 5.0],
        [22.0, 23.0, 5.0, 40.0],
    ])
    prior = coarse_prior_from_truth(truth, grid=(2, 2), bin_px=8)
    expected = np.array([
        [8.0, 8.0, np.nan, np.nan],     # median 11 -> 8; no finite truth -> NaN
        [8.0, 8.0, np.nan, np.nan],
        [24.0, 24.0, 8.0, 8.0],          # median 21.5 -> 24; median 5 -> 8
        [24.0, 24.0, 8.0, 8.0],
    ])
    np.testing.assert_array_equal(prior, expected)
    with pytest.raises(ValueError, match="grid"):
        coarse_prior_from_truth(truth, grid=(0, 2))


def test_bad_pixel_rate_and_density_by_hand():
    estimate = np.array([[1.0, np.nan], [3.0, 10.0]])
    truth = np.array([[1.5, 2.0], [np.inf, 7.0]])
    # Known truth at three pixels: good (0.5 px), missing (bad), 3 px off (bad).
    assert bad_pixel_rate(estimate, truth) == pytest.approx(2 / 3)
    assert bad_pixel_rate(estimate, truth, threshold=3.0) == pytest.approx(1 / 3)
    assert density(estimate, truth) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="same shape"):
        bad_pixel_rate(estimate, truth[:1])
    with pytest.raises(ValueError, match="no finite value"):
        density(estimate, np.full((2, 2), np.inf))


def test_motorcycle_oracle_and_pair_priors_against_full_range_sgbm():
    # The question at full size (about 4 s). With the ORACLE prior (cell medians of
    # the truth) both seeded backends' bad-2.0 are no worse than full-range SGBM's: measured
    # numpy 0.1828, opencv 0.1811, SGBM 0.1835 (margins 0.0007 and 0.0024), so no slack is
    # allowed. With the prior from the pair itself (a 4x reduced SGBM match, no truth read)
    # the seeded matcher is worse: measured opencv 0.1943, numpy 0.1964, i.e. 0.011 and 0.013
    # above SGBM; the bound (0.03 above) catches a pair prior that stops working, the lower
    # one a pair prior that secretly reads the truth. Times are in benchmarks/bench_stereo.py.
    table = compare_on_motorcycle().set_index("method")
    assert table.attrs["image_shape"] == (500, 741)
    assert list(table.index) == ["seeded_numpy_oracle", "seeded_opencv_oracle", "seeded_numpy_pair",
                                 "seeded_opencv_pair", "sgbm_full"]
    sgbm = table.loc["sgbm_full", "bad2"]
    for backend in ("numpy", "opencv"):
        oracle, pair = table.loc[f"seeded_{backend}_oracle"], table.loc[f"seeded_{backend}_pair"]
        assert oracle["bad2"] <= sgbm, backend
        assert oracle["density"] >= table.loc["sgbm_full", "density"], backend
        assert sgbm + 0.005 < pair["bad2"] < sgbm + 0.03, backend
        # the seeded search costs fewer evaluations than the full range, its prior's match included
        assert oracle["evaluations"] < pair["evaluations"] < table.loc["sgbm_full", "evaluations"], backend
    assert list(table["prior"]) == ["oracle", "oracle", "pair", "pair", "none"]


def test_pair_prior_reads_no_truth_and_resembles_the_oracle():
    """The pair prior is made from the images alone and lands on the oracle's value in most cells."""
    from vsrlib.evaluate.motorcycle import coarse_prior_from_pair, load_motorcycle

    left, right, truth = load_motorcycle()
    prior, evaluations = coarse_prior_from_pair(left, right, num_disparities=64)
    oracle = coarse_prior_from_truth(truth)
    centres = [(e[:-1] + e[1:]) // 2 for e in (np.rint(np.linspace(0, n, 11)).astype(int) for n in left.shape)]
    cells = np.ix_(*centres)                                    # one pixel per cell of the 10 x 10 grid
    # measured: 70 % of the cells exactly, 94 % within one bin of 8 px
    assert np.mean(prior[cells] == oracle[cells]) >= 0.5
    assert np.mean(np.abs(prior[cells] - oracle[cells]) <= 8.0) >= 0.85
    assert evaluations == (500 // 4) * (741 // 4) * 16
    # it comes from the images: a pair of identical images has zero disparity everywhere
    flat, _ = coarse_prior_from_pair(left, left, num_disparities=64)
    assert np.nanmax(np.abs(flat)) == 0.0
    with pytest.raises(ValueError, match="factor must be >= 2, got 1"):
        coarse_prior_from_pair(left, right, num_disparities=64, factor=1)


def test_motorcycle_comparison_reduced():
    # Half resolution keeps this under a second; the full-size run is in
    # benchmarks/bench_stereo.py.
    table = compare_on_motorcycle(downsample=2, half_width=8, bin_px=4)
    assert list(table.columns) == ["method", "prior", "labels", "bad2", "density", "evaluations", "seconds",
                                   "cpu_seconds"]
    assert list(table["method"]) == ["seeded_numpy_oracle", "seeded_opencv_oracle", "seeded_numpy_pair",
                                     "seeded_opencv_pair", "sgbm_full"]
    for row in table.itertuples():
        assert 0.0 <= row.bad2 <= 1.0 and 0.0 <= row.density <= 1.0
        assert row.bad2 >= 1.0 - row.density - 1e-12  # missing pixels count as bad
        assert row.seconds > 0.0
    by_method = table.set_index("method")
    # measured at half size: numpy oracle 0.168, SGBM 0.179, opencv pair prior 0.230
    assert by_method.loc["seeded_numpy_oracle", "bad2"] < 0.19 and by_method.loc["sgbm_full", "bad2"] < 0.20
    assert by_method.loc["seeded_numpy_oracle", "density"] > 0.9
    assert by_method.loc["seeded_opencv_pair", "bad2"] < 0.26
    assert table.attrs["sgbm_num_disparities"] % 16 == 0
    assert compare_on_motorcycle(downsample=2, half_width=8, bin_px=4, priors=("pair",),
                                 backends=("opencv",))["method"].tolist() == ["seeded_opencv_pair", "sgbm_full"]
    with pytest.raises(ValueError, match="backends must be"):
        compare_on_motorcycle(backends=("gpu",))
    with pytest.raises(ValueError, match="priors must be"):
        compare_on_motorcycle(priors=("focus",))


# --------------------------------------------------------------------------
# the OpenCV backend


def test_opencv_backend_accepts_only_its_windows(slanted_plane):
    left, right, truth = slanted_plane
    height, width = truth.shape
    half_width = 6
    prior = cell_prior(truth)
    prior[:, :20] = 12.0          # windows clipped at the image's left edge
    prior[200:, 200:] = np.nan    # no prior
    mask = np.ones((height, width), dtype=bool)
    mask[100:130, 100:180] = False
    result = match_seeded(left, right, prior, half_width=half_width, mask=mask, backend="opencv")
    assert result.backend == "opencv"
    cols = np.arange(width)[None, :] * np.ones((height, 1), dtype=int)
    rounded = np.rint(np.nan_to_num(prior, nan=0.0)).astype(int)
    low = np.maximum(rounded - half_width, 0)
    high = np.minimum(rounded + half_width, cols)
    matched = mask & np.isfinite(prior) & (low <= high)
    np.testing.assert_array_equal(result.searched_min, np.where(matched, low, -1))
    np.testing.assert_array_equal(result.searched_max, np.where(matched, high, -1))
    valid = result.valid
    assert not valid[~matched].any()
    d = result.disparity[valid]
    assert np.all(d >= result.searched_min[valid]) and np.all(d <= result.searched_max[valid])
    # StereoSGBM computes 16 disparities from the window's low end: the window and 3 more
    evaluated = matched
    np.testing.assert_array_equal(result.computed_min[evaluated], (rounded - half_width)[evaluated])
    np.testing.assert_array_equal(result.computed_max[evaluated], (rounded - half_width + 15)[evaluated])
    assert result.evaluations >= int(np.sum((high - low + 1)[matched]))
    # and it is accurate where the window holds the truth
    keep = interior(truth.shape) & matched
    assert result.valid[keep].mean() > 0.85
    error = np.abs(result.disparity - truth)[keep & result.valid]
    assert np.median(error) < 0.25 and np.mean(error > 1.0) < 0.02


def test_opencv_backend_matches_a_narrow_rectangle_at_the_right_edge(slanted_plane):
    """A seeded rectangle two columns wide at the image's right edge (seen in a verged pair) once
    gave StereoSGBM a crop too narrow for its disparities (cv2.error); it is matched now."""
    left, right, truth = slanted_plane
    prior = np.full(truth.shape, np.nan)
    prior[100:140, -2:] = np.rint(truth[100:140, -2:])
    result = match_seeded(left, right, prior, backend="opencv")      # raised cv2.error before
    valid = result.valid
    assert valid[100:140, -2].mean() > 0.9 and not valid[:100].any() and not valid[140:].any()
    d = result.disparity[valid]
    assert np.all((d >= result.searched_min[valid]) & (d <= result.searched_max[valid]))
    # the second-last column is matched and accurate (measured: all 40 rows, within 0.35 px)
    assert np.median(np.abs(result.disparity - truth)[100:140, -2][valid[100:140, -2]]) < 0.5


def test_opencv_evidence_test_rejects_a_wrong_prior_and_keeps_a_right_one(slanted_plane):
    # Seeded 20 px off, no window holds the truth.  StereoSGBM alone strings
    # chance agreements into confident disparities; the evidence test on its
    # lattice rejects them, and keeps nearly all of a right prior's matches.
    left, right, truth = slanted_plane
    keep = interior(truth.shape)
    wrong = cell_prior(truth) + 20.0
    without = match_seeded(left, right, wrong, backend="opencv", max_cost_ratio=None)
    error = np.abs(without.disparity - truth)[without.valid]
    assert without.valid.mean() > 0.3 and np.mean(error > 2.0) > 0.9  # what (iii) is for
    with_test = match_seeded(left, right, wrong, backend="opencv")
    assert with_test.valid.mean() < 0.03
    assert not (with_test.valid & ~without.valid).any()  # it only removes pixels
    right_prior = match_seeded(left, right, cell_prior(truth), backend="opencv")
    right_without = match_seeded(left, right, cell_prior(truth), backend="opencv", max_cost_ratio=None)
    assert right_prior.valid[keep].mean() > 0.98 * right_without.valid[keep].mean()
    # A stride-1 lattice is the per-pixel test; it decides the same way.
    per_pixel = match_seeded(left, right, wrong, backend="opencv", evidence_stride=1)
    assert per_pixel.valid.mean() < 0.03


def test_numpy_backend_reports_its_evaluated_windows(slanted_plane):
    left, right, truth = slanted_plane
    result = match_seeded(left, right, cell_prior(truth), backend="numpy")
    assert result.backend == "numpy"
    np.testing.assert_array_equal(result.computed_min, result.searched_min)
    np.testing.assert_array_equal(result.computed_max, result.searched_max)


def test_backend_errors():
    image = np.zeros((20, 30), dtype=np.uint8)
    prior = np.full((20, 30), 5.0)
    with pytest.raises(ValueError, match="backend must be one of"):
        match_seeded(image, image, prior, backend="cuda")
    with pytest.raises(ValueError, match="sgbm_block_size must be an odd integer"):
        match_seeded(image, image, prior, backend="opencv", sgbm_block_size=4)
    with pytest.raises(ValueError, match="sgbm_margin must be an integer"):
        match_seeded(image, image, prior, backend="opencv", sgbm_margin=-1)
    with pytest.raises(ValueError, match="evidence_stride must be an integer 1..16"):
        match_seeded(image, image, prior, backend="opencv", evidence_stride=0)
    with pytest.raises(ValueError, match="max_cost_ratio must be > 0 or None"):
        match_seeded(image, image, prior, backend="opencv", max_cost_ratio=0.0)
    with pytest.raises(ValueError, match="evidence_window must be an odd integer"):
        match_seeded(image, image, prior, backend="opencv", evidence_window=60)
    with pytest.raises(ValueError, match="same shape"):
        match_seeded(image, np.zeros((20, 31), np.uint8), prior, backend="opencv")


# --------------------------------------------------------------------------
# sub-pixel refinement


@pytest.mark.parametrize("backend", ["numpy", "opencv"])
def test_refinement_removes_the_pixel_locking_bias(backend):
    # a frontal plane between whole pixels: a parabola through whole-pixel costs locks
    # onto whole pixels (the wall and the box front of the lab are frontal)
    truth = np.full((160, 256), 50.3)
    left, right = render_pair(truth, np.random.default_rng(7))
    prior = np.full(truth.shape, 48.0)
    plain = match_seeded(left, right, prior, backend=backend)
    refined = match_seeded(left, right, prior, backend=backend, refine_window=9)
    inner = interior(truth.shape) & plain.valid & refined.valid
    assert inner.mean() > 0.4
    err_plain = np.abs(plain.disparity - truth)[inner]
    err_refined = np.abs(refined.disparity - truth)[inner]
    assert np.mean(err_plain) > 0.1                         # the bias is there to remove
    assert np.mean(err_refined) < 0.5 * np.mean(err_plain)
    assert np.mean(err_refined) < 0.07                      # px
    # the refinement keeps validity and never leaves the searched windows
    np.testing.assert_array_equal(plain.valid, refined.valid)
    ok = refined.valid
    assert np.all(refined.disparity[ok] >= refined.searched_min[ok])
    assert np.all(refined.disparity[ok] <= refined.searched_max[ok])
    # the function alone: the true disparity is (nearly) a fixed point, and NaN stays NaN
    exact = np.where(interior(truth.shape), truth, np.nan)
    again = refine_disparity(left, right, exact)
    assert np.nanmean(np.abs(again - truth)) < 0.08          # its noise floor here
    assert np.isnan(again[~interior(truth.shape)]).all()


def test_refinement_errors(slanted_plane):
    left, right, truth = slanted_plane
    with pytest.raises(ValueError, match="refine_window must be an odd integer 3..31"):
        match_seeded(left, right, cell_prior(truth), refine_window=8)
    with pytest.raises(ValueError, match="window must be an odd integer 3..31"):
        refine_disparity(left, right, truth, window=1)
    with pytest.raises(ValueError, match="iterations must be an integer 1..10"):
        refine_disparity(left, right, truth, iterations=0)
    with pytest.raises(ValueError, match="disparity must have the images' shape"):
        refine_disparity(left, right, truth[:10])
