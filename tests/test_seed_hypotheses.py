"""Several initial disparity estimates per pixel (vsrlib.observer.estimate.seed_hypotheses)."""

import cv2
import numpy as np
import pytest

from vsrlib.observer.estimate import seed_hypotheses as sh
from vsrlib.observer.estimate import seeds


def test_cell_and_neighbour_hypotheses_follow_the_grid():
    cells = np.arange(12, dtype=float).reshape(3, 4) * 10 + 20
    mask = np.ones((3, 4), bool)
    mask[1, 2] = False
    priors = sh.hypothesis_priors(cells, mask, image_shape=(30, 40))
    assert set(priors) == set(sh.HYPOTHESES)
    # "cell" is the prior of seeds.prior_disparity with the same seeds
    grid = seeds.SeedGrid(np.where(mask, 1.0 / cells, np.nan), mask, None, "full_grid")
    expected, _ = seeds.prior_disparity(grid, focal_px=1.0, baseline_m=1.0, image_shape=(30, 40))
    np.testing.assert_allclose(priors["cell"], expected, equal_nan=True)
    # a neighbour hypothesis carries the neighbouring cell's seed over this cell's pixels
    assert priors["left"][15, 5] != priors["left"][15, 5]            # no cell left of column 0
    assert priors["left"][15, 15] == cells[1, 0]
    assert priors["right"][5, 15] == cells[0, 2]
    assert priors["up"][25, 35] == cells[1, 3]
    assert priors["down"][5, 35] == cells[1, 3]
    # the unseeded cell (1, 2) gets its neighbours' seeds but not its own
    assert np.isnan(priors["cell"][15, 25])
    assert priors["left"][15, 25] == cells[1, 1] and priors["up"][15, 25] == cells[0, 2]
    # ... and a neighbour that is unseeded offers nothing
    assert np.isnan(priors["right"][15, 15])


def test_bilinear_hypothesis_is_exact_for_a_plane():
    # disparity linear in the image (a plane seen by a parallel pair), sampled at cell centres
    n, m, H, W = 5, 6, 50, 60
    centre_rows = (np.arange(n) + 0.5) * H / n - 0.5
    centre_cols = (np.arange(m) + 0.5) * W / m - 0.5
    plane = lambda r, c: 40.0 + 0.3 * r - 0.2 * c  # noqa: E731
    cells = plane(centre_rows[:, None], centre_cols[None, :])
    prior = sh.hypothesis_priors(cells, np.ones((n, m), bool), image_shape=(H, W), hypotheses=["bilinear"],
                                 block=None)["bilinear"]
    rows, cols = np.mgrid[0:H, 0:W]
    inner = ((rows >= centre_rows[0]) & (rows <= centre_rows[-1]) & (cols >= centre_cols[0])
             & (cols <= centre_cols[-1]))
    np.testing.assert_allclose(prior[inner], plane(rows, cols)[inner], atol=1e-4)
    # made constant over 4 x 16 blocks (one StereoSGBM call each), it stays within the
    # plane's change over half a block
    blocks = sh.hypothesis_priors(cells, np.ones((n, m), bool), image_shape=(H, W), hypotheses=["bilinear"],
                                  block=(4, 16))["bilinear"]
    assert np.abs(blocks - plane(rows, cols))[inner].max() <= 0.3 * 2 + 0.2 * 8 + 1e-6
    assert len(np.unique(blocks[:4, :16])) == 1
    # the cell prior is off by up to half a cell's change
    cell = sh.hypothesis_priors(cells, np.ones((n, m), bool), image_shape=(H, W), hypotheses="cell")["cell"]
    assert np.abs(cell - plane(rows, cols))[inner].max() > 1.0


def step_pair(disparity_left_half=20, disparity_right_half=44, size=(96, 160), seed=0):
    """Textured pair of two fronto-parallel planes meeting at column size[1] // 2."""
    rng = np.random.default_rng(seed)
    H, W = size
    margin = 64
    texture = cv2.GaussianBlur(rng.normal(size=(H, W + margin)).astype(np.float32), (0, 0), 1.2)
    texture = np.clip(128 + 40 * texture / texture.std(), 0, 255)
    truth = np.where(np.arange(W) < W // 2, disparity_left_half, disparity_right_half).astype(float)
    truth = np.broadcast_to(truth, (H, W))
    cols = np.arange(W)[None, :] - truth.astype(int) + margin
    left = texture[np.arange(H)[:, None], cols]
    right = texture[:, margin:]
    noise = rng.normal(0, 1.0, (2, H, W))
    return (np.clip(np.rint(left + noise[0]), 0, 255).astype(np.uint8),
            np.clip(np.rint(right + noise[1]), 0, 255).astype(np.uint8), truth)


def test_neighbour_hypotheses_recover_a_cell_that_straddles_a_depth_edge():
    left, right, truth = step_pair()
    # 1 x 5 grid of 32 px cells; the edge at column 80 splits the middle cell, whose seed
    # (as focus gives a mixed cell) lies between the two surfaces, in neither window
    cells = np.array([[20.0, 20.0, 32.0, 44.0, 44.0]])
    mask = np.ones_like(cells, bool)
    priors = sh.hypothesis_priors(cells, mask, image_shape=left.shape, hypotheses=sh.DEFAULT_HYPOTHESES)
    opts = dict(half_width=6, evidence_window=31)
    single, _ = sh.match_hypotheses(left, right, {"cell": priors["cell"]}, **opts)
    merged, source = sh.match_hypotheses(left, right, priors, **opts)
    middle = (slice(8, -8), slice(64 + 4, 96 - 4))                    # the mixed cell, off its edges
    correct_single = single.valid[middle] & (np.abs(single.disparity - truth)[middle] < 1.0)
    correct_merged = merged.valid[middle] & (np.abs(merged.disparity - truth)[middle] < 1.0)
    assert correct_single.mean() < 0.2
    assert correct_merged.mean() > 0.7
    # no confident wrong disparities there, and the pixels say which hypothesis won
    assert np.mean(merged.valid[middle] & ~(np.abs(merged.disparity - truth)[middle] < 1.0)) < 0.05
    names = list(priors)
    won = source[middle][correct_merged]
    assert set(np.unique(won)) <= {names.index("left"), names.index("right")}
    # the windows searched span every hypothesis tried at a pixel
    assert np.all(merged.searched_min[middle] <= 20 - 6 + 1) and np.all(merged.searched_max[middle] >= 44 + 6 - 1)


def test_local_census_cost_is_lowest_at_the_true_disparity():
    left, right, truth = step_pair()
    true_cost = sh.local_census_cost(left, right, truth)
    off_cost = sh.local_census_cost(left, right, truth + 5)
    inner = (slice(10, -10), slice(60, -10))
    assert np.all(true_cost[inner] < off_cost[inner])
    # a right pixel off the image has no cost
    assert np.isinf(sh.local_census_cost(left, right, np.full(left.shape, 200.0))).all()


def test_hypothesis_errors():
    cells = np.full((2, 2), 30.0)
    with pytest.raises(ValueError, match="hypotheses must be distinct names"):
        sh.hypothesis_priors(cells, np.ones((2, 2), bool), hypotheses=["cell", "diagonal"])
    with pytest.raises(ValueError, match="hypotheses must be distinct names"):
        sh.hypothesis_priors(cells, np.ones((2, 2), bool), hypotheses=["cell", "cell"])
    with pytest.raises(ValueError, match="must be \\(n, m\\) arrays of one shape"):
        sh.hypothesis_priors(cells, np.ones((3, 2), bool))
    image = np.zeros((20, 30), np.uint8)
    with pytest.raises(ValueError, match="priors must be a non-empty dict"):
        sh.match_hypotheses(image, image, {})
    with pytest.raises(ValueError, match="prior 'cell' has shape"):
        sh.match_hypotheses(image, image, {"cell": np.full((10, 10), 5.0)})
