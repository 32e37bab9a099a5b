"""The seeding rule of Section 6.3 on hand-made focus grids."""

import numpy as np
import pytest

from vsrlib.observer.estimate.seeds import (depth_classes, frontal_seeds, full_grid_seeds, grid_cell_of,
                                            largest_uniform_rectangle, paper_seeds, prior_disparity)


def brute_force_rectangle(classes, cell):
    """Independent reference: check every rectangle cell by cell."""
    n, m = classes.shape
    i, j = cell
    best = None
    for i0 in range(n):
        for i1 in range(i0 + 1, n + 1):
            for j0 in range(m):
                for j1 in range(j0 + 1, m + 1):
                    if not (i0 <= i < i1 and j0 <= j < j1):
                        continue
                    block = classes[i0:i1, j0:j1]
                    if np.all(block == classes[i, j]):
                        area = (i1 - i0) * (j1 - j0)
                        if best is None or area > best[0]:
                            best = (area, (i0, i1, j0, j1))
    return best


def test_rectangle_in_a_block_grid():
    classes = np.zeros((10, 10), int)
    classes[2:7, 3:9] = 5          # the barrel-like block
    classes[4, 8] = 6              # a notch
    rect = largest_uniform_rectangle(classes, (4, 4))
    area, _ = brute_force_rectangle(classes, (4, 4))
    i0, i1, j0, j1 = rect
    assert (i1 - i0) * (j1 - j0) == area
    assert i0 <= 4 < i1 and j0 <= 4 < j1
    assert np.all(classes[i0:i1, j0:j1] == 5)


@pytest.mark.parametrize("seed", range(6))
def test_rectangle_matches_brute_force_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    classes = rng.integers(0, 2, (7, 9))
    cell = (int(rng.integers(0, 7)), int(rng.integers(0, 9)))
    rect = largest_uniform_rectangle(classes, cell)
    area, _ = brute_force_rectangle(classes, cell)
    i0, i1, j0, j1 = rect
    assert (i1 - i0) * (j1 - j0) == area
    assert np.all(classes[i0:i1, j0:j1] == classes[cell])


def test_rectangle_ties_are_deterministic_and_prefer_square():
    # a plus-shaped region: a 1 x 3 row and a 3 x 1 column tie with area 3
    classes = np.ones((3, 3), int)
    classes[1, :] = 0
    classes[:, 1] = 0
    rect = largest_uniform_rectangle(classes, (1, 1))
    assert rect in {(1, 2, 0, 3), (0, 3, 1, 2)}
    assert rect == largest_uniform_rectangle(classes.copy(), (1, 1))
    # 2 x 2 beats 1 x 4 at equal area
    classes = np.zeros((4, 4), int)
    classes[0, :] = 1
    classes[2:, 2:] = 1
    classes[1, :] = 2
    assert largest_uniform_rectangle(np.where(classes == 2, 9, classes), (3, 3)) == (2, 4, 2, 4)


def test_fixation_cell_at_the_border():
    classes = np.full((10, 10), 3)
    classes[:, 5:] = 4
    assert largest_uniform_rectangle(classes, (0, 0)) == (0, 10, 0, 5)
    assert largest_uniform_rectangle(classes, (9, 9)) == (0, 10, 5, 10)


def test_rectangle_errors():
    classes = np.zeros((4, 4), int)
    with pytest.raises(ValueError, match="outside the 4 x 4 grid"):
        largest_uniform_rectangle(classes, (4, 0))
    classes[1, 1] = -1
    with pytest.raises(ValueError, match="no depth estimate"):
        largest_uniform_rectangle(classes, (1, 1))
    with pytest.raises(ValueError, match="2-D grid"):
        largest_uniform_rectangle(np.zeros(4), (0, 0))


def test_paper_seeds_replace_rectangle_with_fixation_depth():
    grid = np.full((10, 10), 3.6)
    grid[1:8, 4:7] = 2.50          # barrel column
    grid[5, 5] = 2.52              # within the same 5 % class
    seeds = paper_seeds(grid, 2.506, (4, 5))
    assert seeds.rectangle == (1, 8, 4, 7)
    assert seeds.mask.sum() == 21
    assert np.allclose(seeds.depth_m[seeds.mask], 2.506)
    assert np.all(np.isnan(seeds.depth_m[~seeds.mask]))


def test_depth_classes_and_nan():
    cls = depth_classes([[2.0, 2.02], [3.6, np.nan]], relative_width=0.05)
    assert cls[0, 0] == cls[0, 1]
    assert cls[1, 0] != cls[0, 0]
    assert cls[1, 1] == -1
    with pytest.raises(ValueError, match="relative_width"):
        depth_classes([1.0], relative_width=1.5)


def test_grid_cell_of():
    assert grid_cell_of((255.5, 255.5), (10, 10)) == (4, 4)
    assert grid_cell_of((0, 511), (10, 10)) == (0, 9)
    with pytest.raises(ValueError, match="off the 512 x 512 image"):
        grid_cell_of((-1, 10), (10, 10))


def test_full_grid_and_frontal_seeds_and_prior():
    grid = np.array([[2.0, np.nan], [3.0, 4.0]])
    conf = np.array([[0.9, 0.0], [0.1, 0.5]])
    seeds = full_grid_seeds(grid, conf, min_confidence=0.2)
    assert seeds.mask.tolist() == [[True, False], [False, True]]
    with pytest.raises(ValueError, match="does not match grid shape"):
        full_grid_seeds(grid, conf[:1])
    prior, mask = prior_disparity(seeds, focal_px=1000.0, baseline_m=0.28, image_shape=(4, 6))
    assert prior.shape == (4, 6)
    assert np.isclose(prior[0, 0], 1000 * 0.28 / 2.0)
    assert np.isclose(prior[3, 5], 1000 * 0.28 / 4.0)
    assert np.all(np.isnan(prior[0:2, 3:6])) and not mask[0, 4]
    front = frontal_seeds(2.9)
    prior, mask = prior_disparity(front, focal_px=1357.6, baseline_m=0.28)
    assert mask.all() and np.allclose(prior, 1357.6 * 0.28 / 2.9)
    with pytest.raises(ValueError, match="depth_m must be > 0"):
        frontal_seeds(-1.0)
    with pytest.raises(ValueError, match="grid_shape must be two positive integers"):
        frontal_seeds(2.9, (0, 10))


def test_seeds_outside_the_grid_or_image_are_refused():
    grid = np.full((10, 10), 3.6)
    with pytest.raises(ValueError, match=r"fixation cell \(10, 3\) lies outside the 10 x 10 grid"):
        paper_seeds(grid, 3.6, (10, 3))
    with pytest.raises(ValueError, match=r"fixation cell \(2, -1\) lies outside"):
        paper_seeds(grid, 3.6, (2, -1))
    with pytest.raises(ValueError, match="fixation_depth_m must be a finite number > 0"):
        paper_seeds(grid, float("nan"), (2, 2))
    with pytest.raises(ValueError, match=r"off the 512 x 512 image"):
        grid_cell_of((100.0, 512.0), (10, 10))
    with pytest.raises(ValueError, match="focal_px must be > 0"):
        prior_disparity(frontal_seeds(2.9), focal_px=0.0, baseline_m=0.28)
    with pytest.raises(ValueError, match="2-D grid"):
        paper_seeds(np.full(10, 3.6), 3.6, (0, 0))
