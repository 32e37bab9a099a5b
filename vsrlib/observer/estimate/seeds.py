"""Seeds for stereo from the focus grid (paper Section 5 step 3 and Section 6.3).

After fixation the vergence is reset to zero (the paper's stereo module required
parallel axes, Section 6.2) and a coarse grid of depth estimates is derived from
focus. The paper's rule, Section 6.3:

* find the grid cell of the fixation point;
* find the largest rectangle of grid cells containing it whose focus depth
  estimates are the same;
* mask every cell outside it (no stereo correspondences are considered there);
* replace the cells inside with the more accurate depth from fixation.

:func:`paper_seeds` implements that rule; :func:`full_grid_seeds` is an extension in
which every confident cell seeds its own window; :func:`frontal_seeds` is the
frontal-plane estimate of Figure 11. :func:`prior_disparity` turns seeds into the
per-pixel initial disparity and mask that
:func:`vsrlib.observer.cues.matching.seeded.match_seeded` takes. All of these work on
small grids of numbers and grab no images; running stereo on the head with them is
:mod:`vsrlib.observer.estimate.stereo`.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 (step 3), 6.2, 6.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsrlib.common.validate import check_grid_shape, check_number

__all__ = [
    "SeedGrid", "grid_cell_of", "depth_classes", "largest_uniform_rectangle", "paper_seeds", "full_grid_seeds",
    "frontal_seeds", "prior_disparity",
]


@dataclass
class SeedGrid:
    """Initial depth estimates for stereo on an n x m grid of image cells.

    Attributes
    ----------
    depth_m : (n, m) float ndarray, m
        Seed depth of each cell; NaN where masked out.
    mask : (n, m) bool ndarray
        True where stereo may look for correspondences.
    rectangle : tuple of int or None
        (i0, i1, j0, j1), rows i0..i1-1 and columns j0..j1-1 of the grid, for the
        paper's rule; None for the other modes.
    mode : str
        "paper", "full_grid", "frontal" or "uniform".
    """

    depth_m: np.ndarray
    mask: np.ndarray
    rectangle: tuple | None
    mode: str

    @property
    def shape(self) -> tuple:
        """(n, m): the grid's cells."""
        return self.depth_m.shape


def _check_grid(name: str, grid) -> np.ndarray:
    """A grid of values per cell as a float (n, m) array with at least one cell."""
    grid = np.asarray(grid, dtype=float)
    if grid.ndim != 2 or grid.shape[0] < 1 or grid.shape[1] < 1:
        raise ValueError(f"{name} must be a 2-D grid (n, m), got shape {grid.shape}")
    return grid


def grid_cell_of(pixel, grid_shape, image_shape=(512, 512)) -> tuple[int, int]:
    """Grid cell (i, j) containing an image pixel (row, col).

    Cells split the image into ``grid_shape`` equal parts, as the focus grid does.

    Raises
    ------
    ValueError
        The pixel lies off the image, or ``grid_shape`` is not two positive integers.
    """
    n, m = check_grid_shape("grid_shape", grid_shape)
    r, c = float(pixel[0]), float(pixel[1])
    H, W = image_shape
    if not (0 <= r < H and 0 <= c < W):
        raise ValueError(f"pixel (row, col) = ({r}, {c}) lies off the {H} x {W} image")
    return int(r * n // H), int(c * m // W)


def depth_classes(depth_m, *, relative_width: float = 0.05) -> np.ndarray:
    """Quantise depths into classes of equal relative width.

    Two focus estimates are "the same" (Section 6.3) when they fall in one class.

    Parameters
    ----------
    depth_m : float array_like, m
        Depths (any shape); NaN or <= 0 where there is none.
    relative_width : float
        Class width as a fraction of depth, in (0, 1); pick it near the focus grid's
        own depth resolution.

    Returns
    -------
    int64 ndarray (shape of ``depth_m``)
        ``round(log(depth) / log(1 + relative_width))``; -1 where there is no depth.
    """
    depth = np.asarray(depth_m, float)
    relative_width = check_number("relative_width", relative_width, lo=0, hi=1, lo_open=True, hi_open=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        cls = np.round(np.log(depth) / np.log1p(relative_width))
    return np.where(np.isfinite(cls) & (depth > 0), cls, -1).astype(np.int64)


def largest_uniform_rectangle(classes, cell) -> tuple[int, int, int, int]:
    """Largest rectangle of cells that contains ``cell`` and all share its class.

    Parameters
    ----------
    classes : (n, m) int array_like
        Depth class of each cell; -1 means no estimate (never part of a rectangle).
    cell : (int, int)
        The fixation cell (i, j).

    Returns
    -------
    (i0, i1, j0, j1) : tuple of int
        Rows i0..i1-1 and columns j0..j1-1. Ties in area go to the squarer
        rectangle, then to the one nearest the top-left, so the result is
        deterministic.

    Raises
    ------
    ValueError
        ``cell`` lies outside the grid or has no estimate.
    """
    classes = np.asarray(classes)
    if classes.ndim != 2:
        raise ValueError(f"classes must be a 2-D grid, got shape {classes.shape}")
    n, m = classes.shape
    i, j = int(cell[0]), int(cell[1])
    if not (0 <= i < n and 0 <= j < m):
        raise ValueError(f"fixation cell {(i, j)} lies outside the {n} x {m} grid")
    if classes[i, j] < 0:
        raise ValueError(f"fixation cell {(i, j)} has no depth estimate")
    same = (classes == classes[i, j]).astype(np.int64)
    # summed-area table: a rectangle is uniform when its sum equals its area
    sat = np.zeros((n + 1, m + 1), np.int64)
    sat[1:, 1:] = same.cumsum(0).cumsum(1)
    best, best_key = None, None
    for i0 in range(0, i + 1):
        for i1 in range(i + 1, n + 1):
            for j0 in range(0, j + 1):
                for j1 in range(j + 1, m + 1):
                    area = (i1 - i0) * (j1 - j0)
                    total = sat[i1, j1] - sat[i0, j1] - sat[i1, j0] + sat[i0, j0]
                    if total != area:
                        continue
                    key = (-area, abs((i1 - i0) - (j1 - j0)), i0, j0)
                    if best_key is None or key < best_key:
                        best, best_key = (i0, i1, j0, j1), key
    return best


def paper_seeds(grid_depth_m, fixation_depth_m: float, fixation_cell, *,
                relative_width: float = 0.05) -> SeedGrid:
    """The paper's seeding rule (Section 6.3) on a focus depth grid.

    Parameters
    ----------
    grid_depth_m : (n, m) float array_like, m
        Focus depth estimate of each cell (NaN where focus found no peak).
    fixation_depth_m : float, m
        The more accurate depth of the fixation point (from fixation).
    fixation_cell : (int, int)
        Grid cell of the fixation point (see :func:`grid_cell_of`).
    relative_width : float
        Width of a depth class as a fraction of depth (see :func:`depth_classes`).

    Returns
    -------
    SeedGrid
        Inside the largest same-depth rectangle round the fixation cell, every cell
        carries ``fixation_depth_m``; every other cell is masked out.
    """
    grid = _check_grid("grid_depth_m", grid_depth_m)
    fixation_depth_m = check_number("fixation_depth_m", fixation_depth_m, lo=0, lo_open=True)
    classes = depth_classes(grid, relative_width=relative_width)
    i0, i1, j0, j1 = largest_uniform_rectangle(classes, fixation_cell)
    mask = np.zeros(grid.shape, bool)
    mask[i0:i1, j0:j1] = True
    depth = np.where(mask, fixation_depth_m, np.nan)
    return SeedGrid(depth, mask, (i0, i1, j0, j1), "paper")


def full_grid_seeds(grid_depth_m, confidence, *, min_confidence: float = 0.2,
                    fixation_depth_m: float | None = None, fixation_cell=None) -> SeedGrid:
    """Every confident focus cell seeds its own window (an extension of the paper).

    Parameters
    ----------
    grid_depth_m : (n, m) float array_like, m
        Focus depth estimate of each cell (NaN where focus found no peak).
    confidence : (n, m) float array_like
        Focus-peak prominence of each cell, 0..1.
    min_confidence : float
        Cells below it (or without an estimate) are masked out.
    fixation_depth_m : float, m, optional
        With ``fixation_cell``: the depth that cell carries (from fixation).
    fixation_cell : (int, int), optional
        Grid cell of the fixation point.

    Returns
    -------
    SeedGrid
        Mode "full_grid", no rectangle.
    """
    grid = _check_grid("grid_depth_m", grid_depth_m)
    conf = np.asarray(confidence, float)
    if conf.shape != grid.shape:
        raise ValueError(f"confidence shape {conf.shape} does not match grid shape {grid.shape}")
    min_confidence = check_number("min_confidence", min_confidence, lo=0, hi=1)
    mask = np.isfinite(grid) & (grid > 0) & (conf >= min_confidence)
    depth = np.where(mask, grid, np.nan)
    if fixation_cell is not None and fixation_depth_m is not None:
        i, j = fixation_cell
        depth[i, j] = fixation_depth_m
        mask[i, j] = True
    return SeedGrid(depth, mask, None, "full_grid")


def frontal_seeds(depth_m: float, grid_shape=(10, 10)) -> SeedGrid:
    """A frontal surface at one depth over the whole image (the input of Figure 11).

    Parameters
    ----------
    depth_m : float, m
        Depth of the plane along the optical axis (> 0).
    grid_shape : (int, int)
        Cells of the seed grid.

    Returns
    -------
    SeedGrid
        Every cell at ``depth_m``, none masked out; mode "frontal".
    """
    depth_m = check_number("depth_m", depth_m, lo=0, lo_open=True)
    n, m = check_grid_shape("grid_shape", grid_shape)
    return SeedGrid(np.full((n, m), depth_m), np.ones((n, m), bool), None, "frontal")


def prior_disparity(seeds: SeedGrid, *, focal_px: float, baseline_m: float,
                    image_shape=(512, 512)) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel initial disparity (px) and mask from a seed grid (parallel axes).

    Each cell's seed depth Z becomes the disparity ``focal_px * baseline_m / Z``
    over the cell's pixels.

    Returns
    -------
    prior : (H, W) float ndarray, px
        NaN where masked out.
    mask : (H, W) bool ndarray
    """
    focal_px = check_number("focal_px", focal_px, lo=0, lo_open=True)
    baseline_m = check_number("baseline_m", baseline_m, lo=0, lo_open=True)
    H, W = image_shape
    n, m = seeds.shape
    rows = np.arange(H) * n // H
    cols = np.arange(W) * m // W
    depth = seeds.depth_m[rows[:, None], cols[None, :]]
    mask = seeds.mask[rows[:, None], cols[None, :]] & np.isfinite(depth)
    with np.errstate(divide="ignore", invalid="ignore"):
        prior = np.where(mask, focal_px * baseline_m / depth, np.nan)
    return prior, mask
