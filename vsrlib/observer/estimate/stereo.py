"""Step 3 on the head: seeded stereo on the parallel pair about the fixation (Section 5, 6.2, 6.3).

:func:`estimate_local_surface` is the whole of step 3: vergence to zero and the lenses
to 17.5 mm (Section 6.2), the focus grids of both images
(:func:`vsrlib.observer.cues.focus_grid.focus_grid`), the seeds
(:mod:`vsrlib.observer.estimate.seeds`), one parallel pair focused at the fixation
depth, and :func:`match_pair` (prior, seeded matcher, points in the left camera and
home frames). :func:`reseed` matches the same pair again with other seeds, grabbing
nothing (the frontal plane of Figure 11 on the pair of Figure 8).

``vergence_reset=False`` (an extension: the paper's future work, Section 6.2) keeps the
vergence the fixation left, measures the focus grid there and matches the verged pair
after rectifying it from the head's own geometry (:mod:`vsrlib.observer.estimate.verged`,
:func:`match_rectified`); the paper's reset stays the default.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 (step 3), 6.2, 6.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsrlib.common.head import BASELINE_M, FOCUS_STEPS, camera2home, command
from vsrlib.common.optics import PRINCIPAL_POINT, SENSOR_PX, focal_length_px, project
from vsrlib.common.transforms import invert_transform, transform_points
from vsrlib.common.validate import SIDES, check_grid_shape, check_number, check_point3
from vsrlib.observer.cues.focus_grid import focus_grid
from vsrlib.observer.cues.matching.result import check_pair
from vsrlib.observer.cues.matching.seeded import BACKENDS, match_seeded
from vsrlib.observer.cues.matching.triangulate import disparity_to_points
from vsrlib.observer.estimate.continuation import CONTINUATION_PLANES, grow_matches
from vsrlib.observer.estimate.seed_hypotheses import (DEFAULT_HYPOTHESES, check_hypotheses, fine_prior,
                                                       hypothesis_priors, match_hypotheses)
from vsrlib.observer.estimate.seeds import (SeedGrid, frontal_seeds, full_grid_seeds, grid_cell_of, paper_seeds,
                                            prior_disparity)
from vsrlib.observer.estimate.verged import (Rectification, drop_unseen_matches, fixation_cell_by_focus, matchable,
                                             rectified_cell_disparity, rectified_points, rectify_from_head,
                                             rectify_pair, to_rectified)

__all__ = ["CONTINUATION_PLANES", "LocalSurface", "MODES", "check_continuation", "REFINE_WINDOW_PX", "match_pair",
           "match_rectified", "reseed",
           "estimate_local_surface", "reset_overlap", "NEAR_OVERLAP"]


@dataclass
class LocalSurface:
    """A local surface patch from one fixation (Section 5 step 3).

    The "parallel pair" below is the pair grabbed at vergence zero (the paper's reset,
    ``rectification`` None) or, for verged stereo, the rectified verged pair
    (``rectification`` set): its images, disparity, prior, ``P_left``,
    ``left_cam2home`` and fixation pixel and depth are then those of the rectified left
    camera (:mod:`vsrlib.observer.estimate.verged`), while ``seeds``, the focus grids and
    ``fixation_cell`` stay in the left camera's own image.

    Attributes
    ----------
    disparity : (H, W) float32 ndarray, px
        Left-image disparity of the parallel pair; NaN where invalid. For verged stereo
        every image here is the rectified one, wider than the sensor
        (:attr:`Rectification.shape`, (H, W_rect)).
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
        Head state of the pair (vergence zero after the paper's reset).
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
    rectification : Rectification or None
        For verged stereo: the rectification of the pair (its maps, valid masks and
        poses); None for the paper's parallel pair.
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
    rectification: Rectification | None = None

    @property
    def valid_fraction(self) -> float:
        """Share of the image with a disparity."""
        return float(self.valid.mean())

    @property
    def mode(self) -> str:
        """The seeding mode ("paper", "full_grid", "frontal" or "uniform")."""
        return self.seeds.mode

    def project_left(self, P_left) -> np.ndarray:
        """Pixels (..., 2), (row, col) px, of points (..., 3), m, of the pair's left camera frame.

        The datasheet's camera matrix, or the rectified one for verged stereo (its
        principal point lies further right in the wider image); NaN at or behind the camera.
        """
        if self.rectification is None:
            return project(P_left, self.state.zoom)
        return self.rectification.project(P_left)


MODES = ("paper", "full_grid", "frontal", "uniform")

NEAR_OVERLAP = 0.5
"""``verge_below_overlap`` of the loop's "verged when near" option (the sweep's ``stereo =
"verged_near"``, ``reconstruct --verged-near``): the verged pair is matched when the reset pair
would share less than half its columns at the fixation depth (at 17.5 mm, a fixation nearer
than 1.48 m). Below half, more of the reset pair's left image lies where the right camera cannot
see the fixated surface than where it can."""

def check_continuation(continuation) -> int:
    """The number of continuation planes, checked: an integer 0 .. 16."""
    if (isinstance(continuation, bool) or not isinstance(continuation, (int, np.integer))
            or not 0 <= continuation <= 16):
        raise ValueError(f"continuation must be a number of planes 0..16 (0: none, the paper's), "
                         f"got {continuation!r}")
    return int(continuation)


REFINE_WINDOW_PX = 9
"""Window (px) of the sub-pixel refinement (:func:`vsrlib.observer.cues.matching.refine.refine_disparity`) that
step 3 applies to the matcher's output. On the lab scene (a full-grid view at 17.5 mm, the
cell hypothesis alone) it takes the mean relative depth error of the merged pixels from
0.11 % to 0.04 % with the OpenCV backend: a parabola through whole-pixel costs is biased
towards whole pixels."""


def _default_hypotheses(mode: str) -> tuple:
    """Initial estimates per pixel by seeding mode: several in the full-grid mode, the cell's own else."""
    return DEFAULT_HYPOTHESES if mode == "full_grid" else ("cell",)


def _fixation_in_left(fixation_point_home, left_cam2home, f_px, shape, grid, rect=None):
    """Depth (m) of the fixation point in the left camera, its pixel (row, col) and grid cell.

    The cell is None when the pixel lies off the image. With ``rect`` the left camera is the
    rectified one, whose pixels are projected through its own camera matrix.
    """
    P = check_point3("fixation_point_home", fixation_point_home)
    P_left = transform_points(invert_transform(left_cam2home), P)
    depth = float(P_left[2])
    if depth <= 0:
        raise ValueError(f"fixation_point_home {P.tolist()} lies behind the left camera (depth {depth:.3f} m)")
    if rect is None:
        pix = (P_left[1] / depth * f_px + PRINCIPAL_POINT[1], P_left[0] / depth * f_px + PRINCIPAL_POINT[0])
    else:
        pix = rect.project(P_left)
    pix = (float(pix[0]), float(pix[1]))
    cell = grid_cell_of(pix, grid, shape) if 0 <= pix[0] < shape[0] and 0 <= pix[1] < shape[1] else None
    return depth, pix, cell


def _fixation_and_grids(device, calibration, fixation_point_home, left_cam2home, f_px: float, *, mode: str, grid,
                        right_grid: bool, fine_grid=None) -> tuple:
    """Where the fixation point lies in the left image, and the mode's focus grids (step 3's start).

    Shared by the parallel and the verged pair. Returns ``(depth_m, pixel, cell, grid_left,
    grid_right)``: the first three None without a fixation point, the grids None in the
    frontal and uniform modes (``grid_right`` also without ``right_grid``).

    Raises
    ------
    ValueError
        The paper mode without a fixation point inside the left image.
    """
    shape = (device.sensor_px, device.sensor_px)
    depth = pixel = cell = None
    if fixation_point_home is not None:
        depth, pixel, cell = _fixation_in_left(fixation_point_home, left_cam2home, f_px, shape, grid)
    if mode == "paper" and cell is None:
        raise ValueError(f"the paper mode needs fixation_point_home inside the left image; "
                         f"{np.asarray(fixation_point_home).tolist()} projects outside it")
    grid_left = grid_right = None
    if mode in ("paper", "full_grid"):
        grid_left = focus_grid(device, "left", calibration, grid=grid, fine_grid=fine_grid)
        if right_grid:
            grid_right = focus_grid(device, "right", calibration, grid=grid)
    return depth, pixel, cell, grid_left, grid_right


def match_pair(left, right, seeds: SeedGrid, *, zoom_m: float, left_cam2home, half_width: int = 6,
               backend: str = "numpy", matcher_options: dict | None = None, hypotheses=("cell",),
               continuation: int = 0, fine=None):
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
        See :func:`vsrlib.observer.cues.matching.seeded.match_seeded`.
    matcher_options : dict, optional
        Further keyword options of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`; its
        ``refine_window`` defaults to :data:`REFINE_WINDOW_PX` here.
    hypotheses : sequence of str
        Initial estimates tried per pixel (:data:`vsrlib.observer.estimate.seed_hypotheses.HYPOTHESES`);
        the default ``("cell",)`` is the paper's: each cell's own seed. With more, the
        matcher runs once per hypothesis and each pixel keeps the candidate of lowest
        local census cost (:func:`vsrlib.observer.estimate.seed_hypotheses.match_hypotheses`).
    continuation : int
        Planes of the matched disparity whose continuation is matched along the plane
        after the seeded matching (an extension, the surface-smoothness criterion:
        :func:`vsrlib.observer.estimate.continuation.grow_matches`); 0, the default, is
        the paper's matching alone.
    fine : FocusGrid, optional
        A fine focus grid of the left image (``FocusGrid.fine``): one more hypothesis,
        each fine cell's depth over its pixels
        (:func:`vsrlib.observer.estimate.seed_hypotheses.fine_prior`), matched inside the
        seeds' mask like the others (an extension: narrow focus windows see thin surfaces).

    Returns
    -------
    prior : (H, W) float ndarray, px
        The cells' own seeds (the first hypothesis, "cell").
    result : MatchResult
    P_left, P_home : (H, W, 3) float ndarray, m

    Raises
    ------
    ValueError
        Images that are not 2-D or differ in shape
        (:func:`vsrlib.observer.cues.matching.result.check_pair`); from
        :func:`vsrlib.observer.cues.matching.seeded.match_seeded`: an empty mask, seeds
        whose disparities lie outside the image.
    TypeError
        ``seeds`` is not a SeedGrid.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 5 step 3.2 ("Invoke stereo with initial
       depth estimates").
    """

    if not isinstance(seeds, SeedGrid):
        raise TypeError(f"seeds must be a SeedGrid, got {type(seeds).__name__}")
    left, right = check_pair(left, right)
    hypotheses = check_hypotheses(hypotheses)
    continuation = check_continuation(continuation)
    f_px = focal_length_px(zoom_m)
    prior, mask = prior_disparity(seeds, focal_px=f_px, baseline_m=BASELINE_M, image_shape=left.shape)
    options = {"refine_window": REFINE_WINDOW_PX, **dict(matcher_options or {})}
    if hypotheses == ("cell",) and fine is None:
        result = match_seeded(left, right, prior, half_width=half_width, mask=mask, backend=backend, **options)
    else:
        if not mask.any():
            raise ValueError("mask is empty: no seed cell has a finite depth, so there is nothing to match")
        with np.errstate(divide="ignore", invalid="ignore"):
            cell_disparity = np.where(seeds.mask, f_px * BASELINE_M / seeds.depth_m, np.nan)
        priors = hypothesis_priors(cell_disparity, seeds.mask, image_shape=left.shape, hypotheses=hypotheses)
        if fine is not None:
            priors["fine"] = np.where(mask, fine_prior(fine.depth_m, fine.confidence, fine.cell_windows,
                                                       focal_px=f_px, baseline_m=BASELINE_M,
                                                       image_shape=left.shape), np.nan)
        result, _ = match_hypotheses(left, right, priors, half_width=half_width, backend=backend, **options)
    if continuation:
        result, _, _ = grow_matches(left, right, result, max_planes=continuation, half_width=half_width,
                                    backend=backend, **options)
    P_left = disparity_to_points(result.disparity, focal_px=f_px, baseline_m=BASELINE_M,
                                 principal_point=PRINCIPAL_POINT)
    P_home = transform_points(left_cam2home, P_left)
    return prior, result, P_left, P_home


def match_rectified(left, right, seeds: SeedGrid, rect: Rectification, *, half_width: int = 6,
                    backend: str = "numpy", matcher_options: dict | None = None, hypotheses=("cell",),
                    continuation: int = 0):
    """Seeded matching of a rectified verged pair: seeds -> rectified prior -> disparity -> points.

    The counterpart of :func:`match_pair` for verged stereo. The seeds are cells of the
    left camera's own image (the focus grid at the verged pose): each cell's depth
    becomes a rectified disparity at its centre ray
    (:func:`vsrlib.observer.estimate.verged.rectified_cell_disparity`), the hypotheses'
    per-pixel priors are made in the left image as in the parallel case
    (:func:`vsrlib.observer.estimate.seed_hypotheses.hypothesis_priors`) and carried into
    the rectified image pixel by pixel (:func:`vsrlib.observer.estimate.verged.to_rectified`).
    Only pixels away from invalid (invented) pixels in both images are seeded
    (:func:`vsrlib.observer.estimate.verged.matchable`), the same matcher runs, and a match
    whose right pixel is not a real one is dropped
    (:func:`vsrlib.observer.estimate.verged.drop_unseen_matches`).

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        The rectified pair (:func:`vsrlib.observer.estimate.verged.rectify_pair`).
    seeds : SeedGrid
        Cells of the left camera's own image; depths along its own optical axis.
    rect : Rectification
    half_width, backend, matcher_options, hypotheses, continuation
        As in :func:`match_pair` (the continuation stays inside the pixels both
        rectified images see).

    Returns
    -------
    prior : (H, W) float ndarray, px
        The cells' own seeds in the rectified left image (NaN where not matchable).
    result : MatchResult
    P_left, P_home : (H, W, 3) float ndarray, m
        Points in the rectified left camera frame and in home.

    Raises
    ------
    ValueError
        As :func:`match_pair`; no matchable seeded pixel.
    TypeError
        ``seeds`` is not a SeedGrid, ``rect`` not a Rectification.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 5 step 3.2 and Section 6.2.
    """
    if not isinstance(seeds, SeedGrid):
        raise TypeError(f"seeds must be a SeedGrid, got {type(seeds).__name__}")
    if not isinstance(rect, Rectification):
        raise TypeError(f"rect must be a vsrlib.observer.estimate.verged.Rectification, got {type(rect).__name__}")
    left, right = check_pair(left, right)
    if left.shape != tuple(rect.shape):
        raise ValueError(f"the rectified pair must be of the rectification's shape {tuple(rect.shape)} "
                         f"(rectify_pair's output), got {left.shape}")
    hypotheses = check_hypotheses(hypotheses)
    cell_disparity = rectified_cell_disparity(np.where(seeds.mask, seeds.depth_m, np.nan), rect)
    seeded = seeds.mask & np.isfinite(cell_disparity)
    names = hypotheses if "cell" in hypotheses else ("cell", *hypotheses)
    priors = hypothesis_priors(cell_disparity, seeded, image_shape=rect.source_shape, hypotheses=names)
    priors = {name: to_rectified(prior, rect) for name, prior in priors.items()}
    priors = {name: np.where(matchable(prior, rect), prior, np.nan) for name, prior in priors.items()}
    options = {"refine_window": REFINE_WINDOW_PX, **dict(matcher_options or {})}
    if hypotheses == ("cell",):
        prior = priors["cell"]
        result = match_seeded(left, right, prior, half_width=half_width, mask=np.isfinite(prior), backend=backend,
                              **options)
    else:
        used = {name: priors[name] for name in hypotheses}
        allowed = np.any([np.isfinite(p) for p in used.values()], axis=0)
        if not allowed.any():
            raise ValueError("mask is empty: no seeded pixel of the rectified pair lies inside both images, "
                             "so there is nothing to match")
        result, _ = match_hypotheses(left, right, used, half_width=half_width, mask=allowed, backend=backend,
                                     **options)
    if continuation:
        result, _, _ = grow_matches(left, right, result, max_planes=continuation, half_width=half_width,
                                    mask=rect.valid_left, backend=backend, **options)
    keep = drop_unseen_matches(result.disparity, rect)
    result.disparity = np.where(keep, result.disparity, np.nan).astype(np.float32)
    result.valid = result.valid & keep
    P_left, P_home = rectified_points(result.disparity, rect)
    return priors["cell"], result, P_left, P_home


def reseed(local_surface: LocalSurface, seeds: SeedGrid, *, half_width: int | None = None,
           backend: str | None = None, matcher_options: dict | None = None, hypotheses=None,
           continuation: int = 0) -> LocalSurface:
    """The same stereo pair matched again with other seeds (no frames grabbed).

    This is the comparison of Figure 11: the pair of Figure 7 given a frontal
    surface instead of the focus and fixation seeds (see :func:`vsrlib.observer.estimate.seeds.frontal_seeds`).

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
        Further options of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`.
    hypotheses : sequence of str, optional
        Initial estimates per pixel (see :func:`match_pair`); default as in
        :func:`estimate_local_surface` for the seeds' mode.
    continuation : int
        Planes continued after the matching (see :func:`match_pair`); 0 none.

    Returns
    -------
    LocalSurface
        With the new seeds; ``frames`` is 0 (nothing was grabbed) and the focus
        grids are those of ``local_surface``. A verged surface is matched again in its
        rectified frame (:func:`match_rectified`; the seeds are cells of the left
        camera's own image).
    """
    if not isinstance(local_surface, LocalSurface):
        raise TypeError(f"local_surface must be a LocalSurface, got {type(local_surface).__name__}")
    half_width = local_surface.half_width if half_width is None else half_width
    if backend is None:
        backend = local_surface.match.backend if local_surface.match is not None else "opencv"
    if hypotheses is None:
        hypotheses = _default_hypotheses(seeds.mode)
    rect = local_surface.rectification
    if rect is None:
        prior, result, P_left, P_home = match_pair(
            local_surface.left, local_surface.right, seeds, zoom_m=local_surface.state.zoom,
            left_cam2home=local_surface.left_cam2home, half_width=half_width, backend=backend,
            matcher_options=matcher_options, hypotheses=hypotheses, continuation=continuation)
    else:
        prior, result, P_left, P_home = match_rectified(
            local_surface.left, local_surface.right, seeds, rect, half_width=half_width, backend=backend,
            matcher_options=matcher_options, hypotheses=hypotheses, continuation=continuation)
    return LocalSurface(result.disparity, result.valid, P_left, P_home, prior, seeds, local_surface.grid_left,
                        local_surface.grid_right, local_surface.fixation_cell, local_surface.left,
                        local_surface.right, local_surface.left_cam2home, local_surface.state, 0,
                        local_surface.fixation_depth_m, result, half_width, local_surface.fixation_pixel, rect)


def estimate_local_surface(device, calibration, *, fixation_point_home=None, mode: str = "paper",
                           frontal_depth_m: float = 2.9, uniform_disparity_px: float | None = None,
                           grid=(10, 10), half_width: int = 6, relative_width: float = 0.05,
                           min_confidence: float = 0.2, zoom_m: float = 0.0175, backend: str = "opencv",
                           matcher_options: dict | None = None, hypotheses=None,
                           right_grid: bool | None = None, vergence_reset: bool = True,
                           continuation: int = 0, fine_grid=None, verge_below_overlap: float = 0.0) -> LocalSurface:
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
        Depth-class width of the paper rule (see :func:`vsrlib.observer.estimate.seeds.depth_classes`).
    min_confidence : float
        Focus-peak prominence a cell needs in the "full_grid" mode.
    zoom_m : float, m
        Focal length for stereo (the shortest, 17.5 mm, as in Section 6.3).
    backend : {"opencv", "numpy"}
        Matcher implementation (:func:`vsrlib.observer.cues.matching.seeded.match_seeded`): StereoSGBM per
        constant-prior rectangle (the default, about ten times faster) or the numpy
        census-SGM reference; both have the evidence test that makes a wrong prior give
        no disparity rather than a wrong one (Figure 11).
    matcher_options : dict, optional
        Further options of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`.
    hypotheses : sequence of str, optional
        Initial estimates tried per pixel (see :func:`match_pair`). Default:
        :data:`vsrlib.observer.estimate.seed_hypotheses.DEFAULT_HYPOTHESES` in the "full_grid" mode (an extension:
        mixed cells at depth edges and steeply slanted surfaces get a window that holds
        the surface), the cell's own seed in the others (the paper's rule).
    continuation : int
        Planes of the matched disparity whose continuation is matched along the plane
        (:func:`match_pair`, an extension: the surface-smoothness criterion); 0, the
        default, is the paper's matching alone; 8 is what the sweep's continuation
        rows use
        (:data:`vsrlib.observer.estimate.continuation.CONTINUATION_PLANES`).
    fine_grid : (int, int), optional
        Also a fine focus grid of the left image on the same sweep (no frame more) and
        its cells' depths as one more hypothesis per pixel (:func:`match_pair`, an
        extension: narrow focus windows range surfaces too thin for a coarse cell, the
        poles of the thin-occluders scene); None, the default, is the paper's grid
        alone; :data:`vsrlib.observer.estimate.seed_hypotheses.FINE_GRID` (32 x 32) is
        what the sweep's ``fine_focus`` rows use. Only with a focus grid ('paper',
        'full_grid') and the parallel pair.
    right_grid : bool, optional
        Also derive the right image's focus grid. Default: True in the "paper" mode (the
        paper derives both grids, Section 6.3), False otherwise: no seed rule here reads
        it, and it costs a sweep of full frames (11 at 17.5 mm).
    vergence_reset : bool
        True (the paper, Section 6.2): the vergence goes to zero and stereo runs on the
        parallel pair grabbed there. False (verged stereo, the paper's future work): the
        vergence stays where the fixation left it; the focus grids are measured at that
        verged pose, so their cells lie in each camera's own image and their depths
        along its own axis; each lens is focused at the fixation point's depth along
        its own axis (the fixation's own setting, so after a fixation no focus step
        changes but for the grid's sweep); the pair grabbed there is rectified from the
        head's geometry (:func:`vsrlib.observer.estimate.verged.rectify_from_head`), the
        grid's cells are carried into it and the same matcher runs
        (:func:`match_rectified`). It saves the vergence motor move of the reset and
        the pair re-grabbed at zero vergence is the verged pair itself; it does *not*
        save frames on this head: fixation grabs no 17.5 mm pair, so one pair is grabbed
        in either mode (frames: the grids' sweeps + 2 in both). The rectified images are
        wider than the sensor and keep every pixel of both cameras (670 columns at the
        lab's first fixation, 3.2 deg per camera; :mod:`vsrlib.observer.estimate.verged`):
        the surface round the fixation point, which both verged cameras see, can be
        matched however near it is.
    verge_below_overlap : float
        0, the default: ``vergence_reset`` alone picks the pair. Above 0 (an extension),
        with ``vergence_reset=True`` and a fixation point: the verged pair is matched
        instead when the reset pair would share less than this share of its columns at
        the fixation depth, ``1 - f B / (Z W)`` (a near fixation: at 17.5 mm a surface
        1.48 m away has half the 512 columns of disparity, one 0.8 m away 475 of them).
        Matching the verged pair costs a resampling of both images, which blurs them a
        little, so it is kept for where the reset pair loses the fixated surface. A
        verged pair takes no fine focus grid (``fine_grid`` is then not measured).
        :data:`NEAR_OVERLAP` (0.5) is what the sweep's ``stereo = "verged_near"`` rows use.

    Returns
    -------
    LocalSurface
        ``grid_right`` is None when the right grid was not derived; ``rectification``
        is set for verged stereo (see :class:`LocalSurface` for its frames).

    Raises
    ------
    ValueError
        Unknown mode; the paper mode without a fixation point in the left image;
        a fixation point behind the camera; a bad frontal depth or uniform disparity;
        ``vergence_reset`` not a bool.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 5 step 3, Section 6.2 (parallel axes, and
       the stereo module "being modified to accept nonzero vergence angles") and
       Section 6.3 (the grid rule, Figures 8 and 11).
    """

    _check_mode(mode, backend, fixation_point_home=fixation_point_home, frontal_depth_m=frontal_depth_m,
                uniform_disparity_px=uniform_disparity_px)
    hypotheses = check_hypotheses(_default_hypotheses(mode) if hypotheses is None else hypotheses)
    if right_grid is None:
        right_grid = mode == "paper"
    continuation = check_continuation(continuation)
    if not isinstance(vergence_reset, (bool, np.bool_)):
        raise ValueError(f"vergence_reset must be True (the paper's reset) or False (verged stereo), "
                         f"got {vergence_reset!r}")
    verge_below_overlap = check_number("verge_below_overlap", verge_below_overlap, lo=0.0, hi=1.0)
    if vergence_reset and verge_below_overlap > 0 and fixation_point_home is not None:
        overlap = reset_overlap(device.state, fixation_point_home, zoom_m=zoom_m)
        if overlap < verge_below_overlap:
            vergence_reset, fine_grid = False, None
    fine_grid = _check_fine_grid(fine_grid, mode=mode, vergence_reset=vergence_reset)
    if not vergence_reset:
        seed_options = {"relative_width": relative_width, "min_confidence": min_confidence,
                        "frontal_depth_m": frontal_depth_m, "uniform_disparity_px": uniform_disparity_px}
        match_options = {"half_width": half_width, "backend": backend, "matcher_options": matcher_options,
                         "hypotheses": hypotheses, "continuation": continuation}
        return _estimate_verged(device, calibration, fixation_point_home=fixation_point_home, mode=mode, grid=grid,
                                zoom_m=zoom_m, right_grid=right_grid, seed_options=seed_options,
                                match_options=match_options)
    frames0 = device.frames_grabbed
    device.move(vergence=0.0, zoom=zoom_m)
    state = device.state
    left_cam2home = camera2home(state, "left")
    f_px = focal_length_px(state.zoom)
    fixation_depth, fixation_pixel, fixation_cell, grid_left, grid_right = _fixation_and_grids(
        device, calibration, fixation_point_home, left_cam2home, f_px, mode=mode, grid=grid, right_grid=right_grid,
        fine_grid=fine_grid)
    uniform_depth_m = f_px * BASELINE_M / float(uniform_disparity_px) if mode == "uniform" else None
    seeds = _seeds_for_mode(mode, grid_left, grid=grid, fixation_depth=fixation_depth, fixation_cell=fixation_cell,
                            relative_width=relative_width, min_confidence=min_confidence,
                            frontal_depth_m=frontal_depth_m, uniform_depth_m=uniform_depth_m)
    # sharp images for stereo: both lenses focused at the fixation depth (or the seeds' median)
    left, right, state = _grab_focused_pair(device, calibration,
                                            fixation_depth if fixation_depth is not None
                                            else float(np.nanmedian(seeds.depth_m)))
    prior, result, P_left, P_home = match_pair(left, right, seeds, zoom_m=state.zoom, left_cam2home=left_cam2home,
                                               half_width=half_width, backend=backend,
                                               matcher_options=matcher_options, hypotheses=hypotheses,
                                               continuation=continuation,
                                               fine=None if grid_left is None else grid_left.fine)
    return LocalSurface(result.disparity, result.valid, P_left, P_home, prior, seeds, grid_left, grid_right,
                        fixation_cell, left, right, left_cam2home, state, device.frames_grabbed - frames0,
                        fixation_depth, result, int(half_width), fixation_pixel)


def reset_overlap(state, fixation_point_home, *, zoom_m: float = 0.0175) -> float:
    """Share of its columns the reset (parallel) pair shares at the fixation depth: ``1 - f B / (Z W)``.

    Parameters
    ----------
    state : HeadState
        The head's pose (its pan and tilt; the vergence is taken as reset to zero).
    fixation_point_home : (3,) array_like, m
    zoom_m : float, m
        Focal length of the stereo pair.

    Returns
    -------
    float
        1 for a point at infinity, 0 when its disparity spans the whole image, below 0
        nearer still (and -inf for a point at or behind the camera).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.2 (the vergence reset to zero before stereo).
    """
    reset = command(state, vergence=0.0, zoom=zoom_m)
    P_left = transform_points(invert_transform(camera2home(reset, "left")),
                              check_point3("fixation_point_home", fixation_point_home))
    if P_left[2] <= 0:
        return -np.inf
    return float(1.0 - focal_length_px(zoom_m) * BASELINE_M / (P_left[2] * SENSOR_PX))


def _check_fine_grid(fine_grid, *, mode: str, vergence_reset: bool):
    """The fine focus grid's shape, or None; only for the parallel pair of a mode with a focus grid."""
    if fine_grid is None:
        return None
    if mode not in ("paper", "full_grid"):
        raise ValueError(f"fine_grid needs a focus grid: the 'paper' or 'full_grid' mode, got mode {mode!r}")
    if not vergence_reset:
        raise ValueError("fine_grid is matched on the parallel pair only (vergence_reset=True)")
    return check_grid_shape("fine_grid", fine_grid)


def _check_mode(mode, backend, *, fixation_point_home, frontal_depth_m, uniform_disparity_px):
    """The seeding mode, the backend and what the mode needs, checked before any frame is grabbed."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if mode == "paper" and fixation_point_home is None:
        raise ValueError("the paper mode needs fixation_point_home (the fixation point in the home frame, m)")
    if mode == "frontal":
        check_number("frontal_depth_m", frontal_depth_m, lo=0, lo_open=True)
    if mode == "uniform":
        if uniform_disparity_px is None:
            raise ValueError("the uniform mode needs uniform_disparity_px > 0 (px), got None")
        check_number("uniform_disparity_px", uniform_disparity_px, lo=0, lo_open=True)


def _seeds_for_mode(mode, grid_left, *, grid, fixation_depth, fixation_cell, relative_width, min_confidence,
                    frontal_depth_m, uniform_depth_m) -> SeedGrid:
    """The seeds of one mode: the paper's rectangle, every confident cell, or one frontal plane."""
    if mode == "paper":
        return paper_seeds(grid_left.depth_m, fixation_depth, fixation_cell, relative_width=relative_width)
    if mode == "full_grid":
        return full_grid_seeds(grid_left.depth_m, grid_left.confidence, min_confidence=min_confidence,
                               fixation_depth_m=fixation_depth, fixation_cell=fixation_cell)
    if mode == "frontal":
        return frontal_seeds(frontal_depth_m, grid)
    seeds = frontal_seeds(uniform_depth_m, grid)
    seeds.mode = "uniform"
    return seeds


def _grab_focused_pair(device, calibration, focus_depth_m):
    """Both lenses focused at ``focus_depth_m`` (m) by the calibration, then one pair grabbed.

    Returns the left and right images and the head state they were grabbed in.
    """
    state = device.state
    step = int(np.clip(round(float(calibration.at(state.zoom).step_for(focus_depth_m))), 0, FOCUS_STEPS))
    device.move(focus=step)
    state = device.state
    left, right = device.grab_pair()
    return left, right, state


def _estimate_verged(device, calibration, *, fixation_point_home, mode, grid, zoom_m, right_grid, seed_options,
                     match_options) -> LocalSurface:
    """Step 3 on the verged pair (``vergence_reset=False`` of :func:`estimate_local_surface`)."""
    frames0 = device.frames_grabbed
    device.move(zoom=zoom_m)                       # no vergence move: the pose the fixation left
    state = device.state
    rect = rectify_from_head(state)
    f_px = focal_length_px(state.zoom)
    shape = (device.sensor_px, device.sensor_px)
    fixation_depth, pixel, fixation_cell, grid_left, grid_right = _fixation_and_grids(
        device, calibration, fixation_point_home, rect.left_cam2home, f_px, mode=mode, grid=grid,
        right_grid=right_grid)
    if grid_left is not None and fixation_cell is not None:
        fixation_cell = fixation_cell_by_focus(pixel, grid_left.depth_m, fixation_depth, image_shape=shape)
    uniform = seed_options["uniform_disparity_px"]
    uniform_depth_m = f_px * BASELINE_M / float(uniform) if mode == "uniform" else None
    seeds = _seeds_for_mode(mode, grid_left, grid=grid, fixation_depth=fixation_depth, fixation_cell=fixation_cell,
                            relative_width=seed_options["relative_width"],
                            min_confidence=seed_options["min_confidence"],
                            frontal_depth_m=seed_options["frontal_depth_m"], uniform_depth_m=uniform_depth_m)
    left, right, state = _grab_verged_pair(device, calibration, fixation_point_home, seeds)
    left, right = rectify_pair(left, right, rect)
    prior, result, P_left, P_home = match_rectified(left, right, seeds, rect, **match_options)
    depth_rect = pixel_rect = None
    if fixation_point_home is not None:
        depth_rect, pixel_rect, _ = _fixation_in_left(fixation_point_home, rect.rect_left2home, f_px, rect.shape, grid,
                                                      rect)
    return LocalSurface(result.disparity, result.valid, P_left, P_home, prior, seeds, grid_left, grid_right,
                        fixation_cell, left, right, rect.rect_left2home, state, device.frames_grabbed - frames0,
                        depth_rect, result, int(match_options["half_width"]), pixel_rect, rect)


def _grab_verged_pair(device, calibration, fixation_point_home, seeds):
    """Each lens focused at the fixation point's depth along its own axis, then one pair grabbed.

    Without a fixation point both lenses focus at the seeds' median depth. Returns the
    left and right images (the cameras' own, unrectified) and the head state they were
    grabbed in.
    """
    state = device.state
    lens = calibration.at(state.zoom)
    if fixation_point_home is None:
        depths = {side: float(np.nanmedian(seeds.depth_m)) for side in SIDES}
    else:
        P = check_point3("fixation_point_home", fixation_point_home)
        depths = {side: float(transform_points(invert_transform(camera2home(state, side)), P)[2]) for side in SIDES}
    steps = {f"focus_{side}": int(np.clip(round(float(lens.step_for(depths[side]))), 0, FOCUS_STEPS))
             for side in SIDES}
    device.move(**steps)
    state = device.state
    left, right = device.grab_pair()
    return left, right, state
