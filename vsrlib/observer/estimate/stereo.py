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
per-pixel initial disparity and mask that :func:`vsrlib.observer.cues.matching.match_seeded`
takes; those work on small grids of numbers and grab no images.

:func:`estimate_local_surface` is the whole of step 3 on the head: vergence to
zero and the lenses to 17.5 mm (Section 6.2), the focus grids of both images
(:func:`vsrlib.observer.cues.focus.focus_grid`), the seeds, one parallel pair focused at the
fixation depth, and :func:`match_pair` (prior, seeded matcher, points in the left
camera and home frames). :func:`reseed` matches the same pair again with other
seeds, grabbing nothing (the frontal plane of Figure 11 on the pair of Figure 8).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 (step 3), 6.2, 6.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsrlib.observer.cues.focus_grid import focus_grid
from vsrlib.common.head import BASELINE_M, FOCUS_STEPS, camera2home
from vsrlib.observer.cues.matching import BACKENDS, disparity_to_points, match_seeded
from vsrlib.common.optics import PRINCIPAL_POINT, focal_length_px
from vsrlib.observer.estimate.seed_hypotheses import DEFAULT_HYPOTHESES, _check_hypotheses, hypothesis_priors, match_hypotheses
from vsrlib.common.transforms import invert_transform, transform_points

__all__ = [
    "SeedGrid", "grid_cell_of", "depth_classes", "largest_uniform_rectangle", "paper_seeds", "full_grid_seeds",
    "frontal_seeds", "prior_disparity", "LocalSurface", "MODES", "REFINE_WINDOW_PX", "match_pair", "reseed", "estimate_local_surface",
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
        return self.depth_m.shape


def _check_grid(name: str, grid) -> np.ndarray:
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
        The pixel lies off the image.
    """
    r, c = float(pixel[0]), float(pixel[1])
    H, W = image_shape
    if not (0 <= r < H and 0 <= c < W):
        raise ValueError(f"pixel (row, col) = ({r}, {c}) lies off the {H} x {W} image")
    n, m = grid_shape
    return int(r * n // H), int(c * m // W)


def depth_classes(depth_m, *, relative_width: float = 0.05) -> np.ndarray:
    """Quantise depths into classes of equal relative width (int grid, -1 for NaN).

    Two focus estimates are "the same" (Section 6.3) when they fall in one class.
    ``relative_width`` is the class width as a fraction of depth; pick it near the
    focus grid's own depth resolution.
    """
    depth = np.asarray(depth_m, float)
    if not 0 < relative_width < 1:
        raise ValueError(f"relative_width must be a fraction in (0, 1), got {relative_width!r}")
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
    if not np.isfinite(fixation_depth_m) or fixation_depth_m <= 0:
        raise ValueError(f"fixation_depth_m must be a positive distance in metres, got {fixation_depth_m!r}")
    classes = depth_classes(grid, relative_width=relative_width)
    i0, i1, j0, j1 = largest_uniform_rectangle(classes, fixation_cell)
    mask = np.zeros(grid.shape, bool)
    mask[i0:i1, j0:j1] = True
    depth = np.where(mask, float(fixation_depth_m), np.nan)
    return SeedGrid(depth, mask, (i0, i1, j0, j1), "paper")


def full_grid_seeds(grid_depth_m, confidence, *, min_confidence: float = 0.2,
                    fixation_depth_m: float | None = None, fixation_cell=None) -> SeedGrid:
    """Every confident focus cell seeds its own window (an extension of the paper).

    Cells with confidence below ``min_confidence`` or no estimate are masked out;
    the fixation cell, when given, carries the fixation depth.
    """
    grid = _check_grid("grid_depth_m", grid_depth_m)
    conf = np.asarray(confidence, float)
    if conf.shape != grid.shape:
        raise ValueError(f"confidence shape {conf.shape} does not match grid shape {grid.shape}")
    if not 0 <= min_confidence <= 1:
        raise ValueError(f"min_confidence must be in 0..1, got {min_confidence!r}")
    mask = np.isfinite(grid) & (grid > 0) & (conf >= min_confidence)
    depth = np.where(mask, grid, np.nan)
    if fixation_cell is not None and fixation_depth_m is not None:
        i, j = fixation_cell
        depth[i, j] = fixation_depth_m
        mask[i, j] = True
    return SeedGrid(depth, mask, None, "full_grid")


def frontal_seeds(depth_m: float, grid_shape=(10, 10)) -> SeedGrid:
    """A frontal surface at one depth over the whole image (the input of Figure 11)."""
    if not np.isfinite(depth_m) or depth_m <= 0:
        raise ValueError(f"depth_m must be a positive distance in metres, got {depth_m!r}")
    n, m = grid_shape
    return SeedGrid(np.full((n, m), float(depth_m)), np.ones((n, m), bool), None, "frontal")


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
    if focal_px <= 0 or baseline_m <= 0:
        raise ValueError(f"focal_px and baseline_m must be positive, got {focal_px!r} and {baseline_m!r}")
    H, W = image_shape
    n, m = seeds.shape
    rows = np.arange(H) * n // H
    cols = np.arange(W) * m // W
    depth = seeds.depth_m[rows[:, None], cols[None, :]]
    mask = seeds.mask[rows[:, None], cols[None, :]] & np.isfinite(depth)
    with np.errstate(divide="ignore", invalid="ignore"):
        prior = np.where(mask, focal_px * baseline_m / depth, np.nan)
    return prior, mask


# ------------------------------------------------------------ local surface estimation
@dataclass
class LocalSurface:
    """A local surface patch from one fixation (Section 5 step 3).

    Attributes
    ----------
    disparity : (H, W) float32 ndarray, px
        Left-image disparity of the parallel pair; NaN where invalid.
    valid : (H, W) bool ndarray
    P_left : (H, W, 3) float ndarray, m
        Points in the left camera frame of the stereo pair (NaN where invalid).
    P_home : (H, W, 3) float ndarray, m
        The same points in the home frame.
    prior : (H, W) float ndarray, px
        The initial disparity given to the matcher (NaN where masked out).
    seeds : SeedGrid
    grid_left, grid_right : FocusGrid
        The focus depth grids of both images (None in the frontal and uniform modes).
    fixation_cell : (int, int) or None
    left, right : (H, W) uint8 ndarray
        The stereo pair.
    left_cam2home : (4, 4) ndarray
        Pose of the left camera when the pair was grabbed.
    state : HeadState
        Head state of the pair (vergence zero).
    frames : int
        Frames grabbed for this patch (grids and pair).
    fixation_depth_m : float or None, m
        Depth of the fixation point along the left optical axis of the parallel pair.
    match : MatchResult or None
        The matcher's full output (searched windows, evaluations, backend).
    half_width : int, px
        Search half-width about each pixel's prior.
    fixation_pixel : (float, float) or None, px
        (row, col) of the fixation point in the left image of the parallel pair.
    """

    disparity: np.ndarray
    valid: np.ndarray
    P_left: np.ndarray
    P_home: np.ndarray
    prior: np.ndarray
    seeds: SeedGrid
    grid_left: object
    grid_right: object
    fixation_cell: tuple | None
    left: np.ndarray
    right: np.ndarray
    left_cam2home: np.ndarray
    state: object
    frames: int
    fixation_depth_m: float | None = None
    match: object = None
    half_width: int = 6
    fixation_pixel: tuple | None = None

    @property
    def valid_fraction(self) -> float:
        """Share of the image with a disparity."""
        return float(self.valid.mean())

    @property
    def mode(self) -> str:
        """The seeding mode ("paper", "full_grid", "frontal" or "uniform")."""
        return self.seeds.mode


MODES = ("paper", "full_grid", "frontal", "uniform")

REFINE_WINDOW_PX = 9
"""Window (px) of the sub-pixel refinement (:func:`vsrlib.observer.cues.matching.refine_disparity`) that
step 3 applies to the matcher's output. On the lab scene (a full-grid view at 17.5 mm, the
cell hypothesis alone) it takes the mean relative depth error of the merged pixels from
0.11 % to 0.04 % with the OpenCV backend: a parabola through whole-pixel costs is biased
towards whole pixels."""


def _default_hypotheses(mode: str) -> tuple:
    """Initial estimates per pixel by seeding mode: several in the full-grid mode, the cell's own else."""
    return DEFAULT_HYPOTHESES if mode == "full_grid" else ("cell",)


def _fixation_in_left(fixation_point_home, left_cam2home, f_px, shape, grid):
    """Depth (m) of the fixation point in the left camera, its pixel (row, col) and grid cell.

    The cell is None when the pixel lies off the image.
    """

    P = np.asarray(fixation_point_home, float)
    if P.shape != (3,) or not np.all(np.isfinite(P)):
        raise ValueError(f"fixation_point_home must be a finite point (x, y, z) in metres, got {P.tolist()!r}")
    P_left = transform_points(invert_transform(left_cam2home), P)
    depth = float(P_left[2])
    if depth <= 0:
        raise ValueError(f"fixation_point_home {P.tolist()} lies behind the left camera (depth {depth:.3f} m)")
    pix = (P_left[1] / depth * f_px + PRINCIPAL_POINT[1], P_left[0] / depth * f_px + PRINCIPAL_POINT[0])
    pix = (float(pix[0]), float(pix[1]))
    cell = grid_cell_of(pix, grid, shape) if 0 <= pix[0] < shape[0] and 0 <= pix[1] < shape[1] else None
    return depth, pix, cell


def match_pair(left, right, seeds: SeedGrid, *, zoom_m: float, left_cam2home, half_width: int = 6,
               backend: str = "numpy", matcher_options: dict | None = None, hypotheses=("cell",)):
    """Seeded matching of a parallel pair: seeds -> prior -> disparity -> points.

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        The parallel-axis pair (vergence zero, Section 6.2).
    seeds : SeedGrid
    zoom_m : float, m
        Focal length of both lenses.
    left_cam2home : (4, 4) ndarray
        Pose of the left camera.
    half_width : int, px
    backend : {"numpy", "opencv"}
        See :func:`vsrlib.observer.cues.matching.match_seeded`.
    matcher_options : dict, optional
        Further keyword options of :func:`vsrlib.observer.cues.matching.match_seeded`; its
        ``refine_window`` defaults to :data:`REFINE_WINDOW_PX` here.
    hypotheses : sequence of str
        Initial estimates tried per pixel (:data:`vsrlib.observer.estimate.seed_hypotheses.HYPOTHESES`);
        the default ``("cell",)`` is the paper's: each cell's own seed. With more, the
        matcher runs once per hypothesis and each pixel keeps the candidate of lowest
        local census cost (:func:`vsrlib.observer.estimate.seed_hypotheses.match_hypotheses`).

    Returns
    -------
    prior : (H, W) float ndarray, px
        The cells' own seeds (the first hypothesis, "cell").
    result : MatchResult
    P_left, P_home : (H, W, 3) float ndarray, m

    Raises
    ------
    ValueError
        From :func:`vsrlib.observer.cues.matching.match_seeded`: mismatched images, an empty
        mask, seeds whose disparities lie outside the image.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 5 step 3.2 ("Invoke stereo with initial
       depth estimates").
    """

    if not isinstance(seeds, SeedGrid):
        raise TypeError(f"seeds must be a SeedGrid, got {type(seeds).__name__}")
    left = np.asarray(left)
    right = np.asarray(right)
    if left.shape != right.shape or left.ndim != 2:
        raise ValueError(f"left and right must be 2-D images of the same shape; got {left.shape} and {right.shape}")
    hypotheses = _check_hypotheses(hypotheses)
    f_px = focal_length_px(zoom_m)
    prior, mask = prior_disparity(seeds, focal_px=f_px, baseline_m=BASELINE_M, image_shape=left.shape)
    options = {"refine_window": REFINE_WINDOW_PX, **dict(matcher_options or {})}
    if hypotheses == ("cell",):
        result = match_seeded(left, right, prior, half_width=half_width, mask=mask, backend=backend, **options)
    else:
        if not mask.any():
            raise ValueError("mask is empty: no seed cell has a finite depth, so there is nothing to match")
        with np.errstate(divide="ignore", invalid="ignore"):
            cell_disparity = np.where(seeds.mask, f_px * BASELINE_M / seeds.depth_m, np.nan)
        priors = hypothesis_priors(cell_disparity, seeds.mask, image_shape=left.shape, hypotheses=hypotheses)
        result, _ = match_hypotheses(left, right, priors, half_width=half_width, backend=backend, **options)
    P_left = disparity_to_points(result.disparity, focal_px=f_px, baseline_m=BASELINE_M,
                                 principal_point=PRINCIPAL_POINT)
    P_home = transform_points(left_cam2home, P_left)
    return prior, result, P_left, P_home


def reseed(local_surface: LocalSurface, seeds: SeedGrid, *, half_width: int | None = None,
           backend: str | None = None, matcher_options: dict | None = None, hypotheses=None) -> LocalSurface:
    """The same stereo pair matched again with other seeds (no frames grabbed).

    This is the comparison of Figure 11: the pair of Figure 7 given a frontal
    surface instead of the focus and fixation seeds (see :func:`frontal_seeds`).

    Parameters
    ----------
    local_surface : LocalSurface
        Supplies the pair, its head state and pose.
    seeds : SeedGrid
        The new seeds.
    half_width : int, px, optional
        Default: that of ``local_surface``.
    backend : {"opencv", "numpy"}, optional
        Default: the backend that matched ``local_surface``.
    matcher_options : dict, optional
        Further options of :func:`vsrlib.observer.cues.matching.match_seeded`.
    hypotheses : sequence of str, optional
        Initial estimates per pixel (see :func:`match_pair`); default as in
        :func:`estimate_local_surface` for the seeds' mode.

    Returns
    -------
    LocalSurface
        With the new seeds; ``frames`` is 0 (nothing was grabbed) and the focus
        grids are those of ``local_surface``.
    """
    if not isinstance(local_surface, LocalSurface):
        raise TypeError(f"local_surface must be a LocalSurface, got {type(local_surface).__name__}")
    half_width = local_surface.half_width if half_width is None else half_width
    if backend is None:
        backend = local_surface.match.backend if local_surface.match is not None else "opencv"
    if hypotheses is None:
        hypotheses = _default_hypotheses(seeds.mode)
    prior, result, P_left, P_home = match_pair(
        local_surface.left, local_surface.right, seeds, zoom_m=local_surface.state.zoom,
        left_cam2home=local_surface.left_cam2home, half_width=half_width, backend=backend,
        matcher_options=matcher_options, hypotheses=hypotheses)
    return LocalSurface(result.disparity, result.valid, P_left, P_home, prior, seeds, local_surface.grid_left,
                        local_surface.grid_right, local_surface.fixation_cell, local_surface.left,
                        local_surface.right, local_surface.left_cam2home, local_surface.state, 0,
                        local_surface.fixation_depth_m, result, half_width, local_surface.fixation_pixel)


def estimate_local_surface(device, calibration, *, fixation_point_home=None, mode: str = "paper",
                           frontal_depth_m: float = 2.9, uniform_disparity_px: float | None = None,
                           grid=(10, 10), half_width: int = 6, relative_width: float = 0.05,
                           min_confidence: float = 0.2, zoom_m: float = 0.0175, backend: str = "opencv",
                           matcher_options: dict | None = None, hypotheses=None,
                           right_grid: bool | None = None) -> LocalSurface:
    """Seeded stereo about the current fixation (paper Section 5 step 3, Section 6.3).

    The head must be fixated (see :func:`vsrlib.observer.fixate.fixation.fixate`). The vergence is
    reset to zero (the paper's stereo module needed parallel axes, Section 6.2),
    the lenses are at their shortest focal length, a focus depth grid is derived
    for both images, seeds are made from it by ``mode`` and the seeded matcher
    runs on the parallel pair, grabbed with both lenses focused at the fixation
    depth.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
        The observer's focus calibration (must cover ``zoom_m``).
    fixation_point_home : (3,) array_like, m, optional
        The fixation point; required for the "paper" mode (and it must then project
        into the left image of the parallel pair).
    mode : {"paper", "full_grid", "frontal", "uniform"}
        "paper": the largest same-depth rectangle round the fixation cell;
        "full_grid": every confident cell; "frontal": one frontal plane at
        ``frontal_depth_m`` over the whole image (Figure 11); "uniform": one
        disparity guess ``uniform_disparity_px`` everywhere (no focus grid).
    frontal_depth_m : float, m
        Depth of the frontal plane of the "frontal" mode.
    uniform_disparity_px : float, px
        The disparity of the "uniform" mode.
    grid : (int, int)
        Focus grid cells (the paper's 10 x 10).
    half_width : int, px
        Search half-width about each pixel's prior disparity.
    relative_width : float
        Depth-class width of the paper rule (see :func:`depth_classes`).
    min_confidence : float
        Focus-peak prominence a cell needs in the "full_grid" mode.
    zoom_m : float, m
        Focal length for stereo (the shortest, 17.5 mm, as in Section 6.3).
    backend : {"opencv", "numpy"}
        Matcher implementation (:func:`vsrlib.observer.cues.matching.match_seeded`): StereoSGBM per
        constant-prior rectangle (the default, about ten times faster) or the numpy
        census-SGM reference; both have the evidence test that makes a wrong prior give
        no disparity rather than a wrong one (Figure 11).
    matcher_options : dict, optional
        Further options of :func:`vsrlib.observer.cues.matching.match_seeded`.
    hypotheses : sequence of str, optional
        Initial estimates tried per pixel (see :func:`match_pair`). Default:
        :data:`vsrlib.observer.estimate.seed_hypotheses.DEFAULT_HYPOTHESES` in the "full_grid" mode (an extension:
        mixed cells at depth edges and steeply slanted surfaces get a window that holds
        the surface), the cell's own seed in the others (the paper's rule).
    right_grid : bool, optional
        Also derive the right image's focus grid. Default: True in the "paper" mode (the
        paper derives both grids, Section 6.3), False otherwise: no seed rule here reads
        it, and it costs a sweep of full frames (11 at 17.5 mm).

    Returns
    -------
    LocalSurface
        ``grid_right`` is None when the right grid was not derived.

    Raises
    ------
    ValueError
        Unknown mode; the paper mode without a fixation point in the left image;
        a fixation point behind the camera; a bad frontal depth or uniform disparity.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 5 step 3, Section 6.2 (parallel axes) and
       Section 6.3 (the grid rule, Figures 8 and 11).
    """

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if mode == "paper" and fixation_point_home is None:
        raise ValueError("the paper mode needs fixation_point_home (the fixation point in the home frame, m)")
    if mode == "frontal" and not (np.isfinite(frontal_depth_m) and frontal_depth_m > 0):
        raise ValueError(f"frontal_depth_m must be a positive distance in metres, got {frontal_depth_m!r}")
    if mode == "uniform" and (uniform_disparity_px is None or not np.isfinite(uniform_disparity_px)
                              or uniform_disparity_px <= 0):
        raise ValueError(f"the uniform mode needs uniform_disparity_px > 0, got {uniform_disparity_px!r}")
    hypotheses = _check_hypotheses(_default_hypotheses(mode) if hypotheses is None else hypotheses)
    if right_grid is None:
        right_grid = mode == "paper"
    frames0 = device.frames_grabbed
    device.move(vergence=0.0, zoom=zoom_m)
    state = device.state
    left_cam2home = camera2home(state, "left")
    f_px = focal_length_px(state.zoom)
    shape = (device.sensor_px, device.sensor_px)

    fixation_cell = fixation_depth = fixation_pixel = None
    if fixation_point_home is not None:
        fixation_depth, fixation_pixel, fixation_cell = _fixation_in_left(fixation_point_home, left_cam2home, f_px,
                                                                          shape, grid)
    if mode == "paper" and fixation_cell is None:
        raise ValueError(f"the paper mode needs fixation_point_home inside the left image; "
                         f"{np.asarray(fixation_point_home).tolist()} projects outside it")

    grid_left = grid_right = None
    if mode in ("paper", "full_grid"):
        grid_left = focus_grid(device, "left", calibration, grid=grid)
        if right_grid:
            grid_right = focus_grid(device, "right", calibration, grid=grid)
    if mode == "paper":
        seeds = paper_seeds(grid_left.depth_m, fixation_depth, fixation_cell, relative_width=relative_width)
    elif mode == "full_grid":
        seeds = full_grid_seeds(grid_left.depth_m, grid_left.confidence, min_confidence=min_confidence,
                                fixation_depth_m=fixation_depth, fixation_cell=fixation_cell)
    elif mode == "frontal":
        seeds = frontal_seeds(frontal_depth_m, grid)
    else:
        seeds = frontal_seeds(f_px * BASELINE_M / float(uniform_disparity_px), grid)
        seeds.mode = "uniform"

    # sharp images for stereo: both lenses focused at the fixation depth (or the seeds' median)
    focus_depth = fixation_depth if fixation_depth is not None else float(np.nanmedian(seeds.depth_m))
    step = int(np.clip(round(float(calibration.at(state.zoom).step_for(focus_depth))), 0, FOCUS_STEPS))
    device.move(focus=step)
    state = device.state
    left, right = device.grab_pair()
    prior, result, P_left, P_home = match_pair(left, right, seeds, zoom_m=state.zoom, left_cam2home=left_cam2home,
                                               half_width=half_width, backend=backend,
                                               matcher_options=matcher_options, hypotheses=hypotheses)
    return LocalSurface(result.disparity, result.valid, P_left, P_home, prior, seeds, grid_left, grid_right,
                        fixation_cell, left, right, left_cam2home, state, device.frames_grabbed - frames0,
                        fixation_depth, result, int(half_width), fixation_pixel)
