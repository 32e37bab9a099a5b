"""The integration ablation: the same scan with each cue alone and together (the abstract's claim).

The abstract claims "the superior performance of the integrated system over that of each
of its components", and Section 3 says why: focus gives depth whose accuracy falls with
distance and depth of field; vergence gives the depth of one point, the fixation point;
stereo is accurate "only if an accurate coarse estimate is available initially" (a
constant-depth estimate does not suffice over a large depth range, Figure 11). This
module builds, on the observer's side only (a :class:`~vsrlib.world.render.HeadDevice` and the
focus calibration, nothing else), one composite :class:`~vsrlib.observer.map.surface_map.SurfaceMap`
per method; :mod:`vsrlib.evaluate.ablation` scores them against the scene.

Design: the integrated run fixes the scan
----------------------------------------
A fair comparison looks at the same parts of the scene with every method. The
integrated system (:func:`vsrlib.observer.loop.reconstruct`) chooses where to look from
its own map; a single cue alone could not (focus alone gives no fixation, vergence alone
no map to select targets from, and stereo alone has nothing but its own output). So the
integrated run is made first and its *scan* is recorded (:class:`Scan`): for each
successful fixation the head state the stereo pair was grabbed at (vergence zero,
17.5 mm, Section 6.2), the registered fixated state (105 mm, verged) and the fixation
point. Every single-cue method then revisits those head states on a fresh world of the
same scene and seed -- its own device, so the frames it grabs and the seconds it takes
are its own -- and builds its own map from one cue only:

``focus_only``
    At each stereo head state, one focus depth grid of the left image
    (:func:`vsrlib.observer.cues.focus_grid.focus_grid`, the paper's 10 x 10, Section 6.3). Each cell's
    depth is given to every pixel of the cell (:func:`focus_grid_points`), not only to
    its centre ray. The focus criterion is computed over the whole cell window, so the
    estimate is a statement about the cell (the depth of the texture that dominates it),
    and coverage counts directions within 1 % of the truth: a centre-ray point would
    cover one 0.1 deg map cell of the ~480 a 2.2 deg grid cell spans, and focus alone
    would lose by construction. Giving the depth to the whole cell is the most generous
    reading; where a cell straddles a depth edge the wrong half is counted as error.
    Each pixel carries its cell's confidence (the criterion's prominence).
``focus_only_fine``
    The same with a finer grid (default 32 x 32, 16 px cells): a stronger focus-only
    baseline near depth edges, noisier inside surfaces.
``vergence_only``
    At each fixated state (105 mm, symmetric vergence), the vergence registration of
    Section 2.2.2 (:func:`vsrlib.observer.cues.registration.register_vergence`: NCC of the centre windows
    over vergence steps) and the point of vergence of the sub-step vergence
    (:func:`vsrlib.observer.cues.vergence.vergence_point`): one point per fixation. Its coverage is
    tiny by nature (a point per fixation), and that is the finding.
``stereo_frontal``
    At each stereo head state, the same seeded stereo module and the same merge filter
    as the integrated system (:func:`vsrlib.observer.estimate.stereo.estimate_local_surface` in the
    ``'frontal'`` mode, :func:`vsrlib.observer.estimate.merge_filter.patch_from_local_surface`), seeded with
    the frontal plane at 2.9 m of Figure 11 over the whole image; the lenses are focused
    at 2.9 m (nothing else is known).
``stereo_uniform``
    The same with one disparity guess for the whole image (``'uniform'`` mode). What
    the observer knows of the scene's depth without focus grids is its first fixation
    (the barrel at about 2.5 m on the lab scene), so the default guess is the parallel-axes
    disparity of the first fixation's depth, ``f B / Z1`` at 17.5 mm, the same for every
    pair of the scan (a number may be given instead, ``uniform_disparity_px``). Note that
    on parallel axes a uniform disparity *is* a frontal plane; the two seedings differ
    only in the depth chosen (2.9 m fixed, against the depth the head measured first).
``integrated``
    The map of :func:`vsrlib.observer.loop.reconstruct` itself (paper mode: the largest
    same-depth rectangle round the fixation cell); its frames and seconds are the whole
    run's, target selection and fixation included.
``integrated_full_grid``
    Optionally, the same loop with every confident focus cell seeding stereo (an
    extension). It makes its own scan; the single-cue methods follow the paper-mode scan.
``integrated_full``
    The integrated full mode: the full-grid loop with surface continuation
    (``stereo_options['continuation'] = CONTINUATION_PLANES``), the best loop of the
    extensions. With ``scan='full'`` it makes the scan and every single cue revisits
    *its* head states, so the map is compared with its components on the views it chose
    itself (on the paper-mode scan the single cues see the few, clustered views of paper
    mode, where several views of one surface average its noise, and the full-grid map
    would be scored against views it never took).

The single-cue methods are given the scan for free: their frames do not include the
target selection and fixation that chose the head states. That favours them, so the
comparison of coverage and error is conservative for the integrated system; frames are
reported for each method as it ran.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, the abstract, Sections 3 (the need
   for integration), 5, 6.3 (Figure 11) and 7.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from vsrlib.observer.cues.focus_grid import FocusGrid, focus_grid
from vsrlib.observer.cues.registration import NCC_WINDOW_PX, register_vergence
from vsrlib.observer.cues.vergence import vergence_point
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.common.head import BASELINE_M, HeadState, camera2home
from vsrlib.common.optics import focal_length_px, pixel_directions
from vsrlib.observer.loop import Reconstruction, reconstruct
from vsrlib.observer.estimate.continuation import CONTINUATION_PLANES
from vsrlib.observer.estimate.merge_filter import MergeFilterOptions, patch_from_local_surface
from vsrlib.observer.estimate.stereo import estimate_local_surface
from vsrlib.observer.map.patch import SurfacePatch, patch_from_camera_points
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = [
    "METHODS", "SINGLE_CUE_METHODS", "DEFAULT_METHODS", "METHOD_CUES", "METHOD_DESCRIPTIONS", "ScanStep", "Scan",
    "MethodRun", "Ablation", "focus_grid_points", "scan_focus_only", "scan_vergence_only", "scan_stereo_only",
    "SCANS", "SCAN_METHODS", "run_integrated", "run_integrated_full", "run_methods",
]

METHODS = ("focus_only", "focus_only_fine", "vergence_only", "stereo_frontal", "stereo_uniform", "integrated",
           "integrated_full_grid", "integrated_full")
"""Every method :func:`run_methods` knows, in table order."""

SINGLE_CUE_METHODS = ("focus_only", "focus_only_fine", "vergence_only", "stereo_frontal", "stereo_uniform")
"""The methods that use one cue only (the integrated system's components)."""

DEFAULT_METHODS = ("focus_only", "focus_only_fine", "vergence_only", "stereo_frontal", "stereo_uniform",
                   "integrated")
"""The methods run by default (the full-grid extension is opt-in: it doubles the run time)."""

SCANS = ("paper", "full")
"""Which integrated run fixes the scan the single cues revisit: paper mode (``'integrated'``)
or the integrated full mode (``'integrated_full'``: full grid with surface continuation)."""

SCAN_METHODS = {"paper": ("integrated", "integrated_full_grid"), "full": ("integrated_full",)}
"""The integrated methods each scan allows (the first makes the scan)."""

METHOD_CUES = {"focus_only": "focus", "focus_only_fine": "focus", "vergence_only": "vergence",
               "stereo_frontal": "stereo", "stereo_uniform": "stereo", "integrated": "integrated",
               "integrated_full_grid": "integrated", "integrated_full": "integrated"}
"""The cue each method uses."""

METHOD_DESCRIPTIONS = {
    "focus_only": "focus grid of the left image at each stereo head state (10 x 10), depth given to each cell's pixels",
    "focus_only_fine": "the same with a finer focus grid",
    "vergence_only": "the registered point of vergence of each fixation (one point per fixation)",
    "stereo_frontal": "seeded stereo at each stereo head state, a frontal plane at 2.9 m over the whole image (Figure 11)",
    "stereo_uniform": "seeded stereo at each stereo head state, one disparity guess over the whole image",
    "integrated": "the surface-reconstruction algorithm of Section 5 (paper mode)",
    "integrated_full_grid": "the same loop, every confident focus cell seeding stereo (extension)",
    "integrated_full": "the integrated full mode: full grid with surface continuation, on its own scan (extension)",
}
"""One line per method, for tables and figures."""


# ----------------------------------------------------------------------------- checks
def _check_calibration(calibration) -> LensCalibration:
    if not isinstance(calibration, LensCalibration):
        raise TypeError(f"calibration must be a vsrlib.observer.cues.calibration.LensCalibration, got {type(calibration).__name__}")
    return calibration


def _check_grid(name: str, grid) -> tuple[int, int]:
    try:
        n, m = grid
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (rows, cols) of the focus grid, got {grid!r}") from None
    if any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1 for v in (n, m)):
        raise ValueError(f"{name} must be two positive integers (rows, cols), got {grid!r}")
    return int(n), int(m)


def _check_methods(methods) -> tuple[str, ...]:
    if isinstance(methods, str):
        methods = (methods,)
    try:
        methods = tuple(methods)
    except TypeError:
        raise TypeError(f"methods must be a sequence of method names from {METHODS}, got {methods!r}") from None
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; allowed: {METHODS}")
    if not methods:
        raise ValueError(f"methods is empty; give at least one of {METHODS}")
    if len(set(methods)) != len(methods):
        raise ValueError(f"methods lists a method twice: {list(methods)}")
    return tuple(m for m in METHODS if m in methods)


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def _new_map(template: SurfaceMap | None) -> SurfaceMap:
    if template is None:
        return SurfaceMap()
    if not isinstance(template, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap or None, got {type(template).__name__}")
    return SurfaceMap(azimuth_range=(template.azimuth_min, template.azimuth_max),
                      elevation_range=(template.elevation_min, template.elevation_max),
                      resolution=template.resolution, relative_tolerance=template.relative_tolerance,
                      discontinuity=template.discontinuity)


# ------------------------------------------------------------------------------- scan
@dataclass(frozen=True)
class ScanStep:
    """One successful fixation of the integrated run, as the single-cue methods revisit it.

    Attributes
    ----------
    fixation : int
        Fixation number in the integrated run (0 for the first), the patches' provenance.
    stereo_state : HeadState
        Where the stereo pair and the focus grids were grabbed (vergence zero, 17.5 mm,
        focused at the fixation depth).
    fixated_state : HeadState or None
        The registered fixation (105 mm, symmetric vergence), where the vergence cue is
        measured.
    fixation_point_home : (3,) float ndarray, m
        The integrated run's fixation point.
    fixation_depth_m : float, m
        Its depth along the left optical axis of the parallel pair.
    """

    fixation: int
    stereo_state: HeadState
    fixated_state: HeadState | None
    fixation_point_home: np.ndarray
    fixation_depth_m: float


@dataclass
class Scan:
    """The sequence of head states the integrated run visited (see the module docstring).

    Attributes
    ----------
    steps : list of ScanStep
        One per successful fixation with a stereo pair, in order.
    """

    steps: list

    def __len__(self) -> int:
        return len(self.steps)

    @classmethod
    def from_reconstruction(cls, reconstruction: Reconstruction) -> "Scan":
        """The scan of a :class:`~vsrlib.observer.loop.Reconstruction`: every row with a stereo pair.

        Raises
        ------
        ValueError
            The run has no successful fixation (nothing to revisit).
        """
        if not isinstance(reconstruction, Reconstruction):
            raise TypeError(f"reconstruction must be a vsrlib.observer.loop.Reconstruction, "
                            f"got {type(reconstruction).__name__}")
        steps = []
        for k, (record, surface) in enumerate(zip(reconstruction.records, reconstruction.surfaces)):
            if surface is None or record is None or record.fixation_point_home is None:
                continue
            depth = surface.fixation_depth_m if surface.fixation_depth_m is not None else math.nan
            steps.append(ScanStep(fixation=k, stereo_state=surface.state, fixated_state=record.fixated_state,
                                  fixation_point_home=np.asarray(record.fixation_point_home, float).copy(),
                                  fixation_depth_m=float(depth)))
        if not steps:
            raise ValueError(f"the reconstruction has no successful fixation to revisit "
                             f"(stop reason: {reconstruction.stop_reason})")
        return cls(steps)

    @property
    def first_fixation_depth_m(self) -> float:
        """Depth (m) of the first fixation along the left optical axis of its parallel pair."""
        return self.steps[0].fixation_depth_m

    def fixation_points(self) -> np.ndarray:
        """(n, 3) fixation points (home, m)."""
        return np.array([s.fixation_point_home for s in self.steps])

    def to_frame(self):
        """pandas DataFrame, one row per step: fixation (1-based), the stereo head state in
        degrees, millimetres and steps, and the fixation point and depth."""
        import pandas as pd

        rows = []
        for s in self.steps:
            st = s.stereo_state
            rows.append({"fixation": s.fixation + 1, "pan_deg": math.degrees(st.pan), "tilt_deg": math.degrees(st.tilt),
                         "zoom_mm": st.zoom * 1e3, "f_number": st.f_number, "focus_step": st.focus_left,
                         "fixated_vergence_deg": math.degrees(s.fixated_state.vergence_left)
                         if s.fixated_state is not None else math.nan,
                         "fixation_x_m": s.fixation_point_home[0], "fixation_y_m": s.fixation_point_home[1],
                         "fixation_z_m": s.fixation_point_home[2], "fixation_depth_m": s.fixation_depth_m})
        return pd.DataFrame(rows)


def _check_scan(scan) -> Scan:
    if not isinstance(scan, Scan):
        raise TypeError(f"scan must be a vsrlib.observer.ablation.Scan (see Scan.from_reconstruction), got {type(scan).__name__}")
    if not len(scan):
        raise ValueError("scan has no step to revisit")
    return scan


# ------------------------------------------------------------------------------ runs
@dataclass
class MethodRun:
    """The map one method built, and what it cost.

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    cue : str
        'focus', 'vergence', 'stereo' or 'integrated'.
    surface_map : SurfaceMap
        The composite map of this method alone.
    frames : int
        Frames grabbed by this method's device (full frames and windows alike).
    seconds : float
        Wall time of the method (rendering included); not deterministic.
    points : int
        3-D points the method produced (merged into the map).
    patches : int
        Patches merged (one per head state that gave any point).
    parameters : dict
        The options that define the method (e.g. the grid, the seed depth or disparity).
    products : list
        Per step, what the method made (FocusGrid, NCCCurve or LocalSurface), for figures.
    fixation_points_home : (n, 3) float ndarray, m
        The fixation points of the scan the method followed (for figures).
    """

    method: str
    cue: str
    surface_map: SurfaceMap
    frames: int
    seconds: float
    points: int
    patches: int
    parameters: dict = field(default_factory=dict)
    products: list = field(default_factory=list, repr=False)
    fixation_points_home: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)

    @property
    def description(self) -> str:
        return METHOD_DESCRIPTIONS[self.method]


def focus_grid_points(grid, zoom_m: float, *, image_shape=(512, 512)) -> tuple[np.ndarray, np.ndarray]:
    """A focus depth grid as a left-camera point image: each cell's depth on each of its pixels.

    A pixel (row, col) of a cell with focus depth Z (the in-focus distance, measured
    along the optical axis) becomes the point ``Z * ((col - cx) / f, (row - cy) / f, 1)``;
    pixels of cells without an estimate are NaN.

    Parameters
    ----------
    grid : FocusGrid
        From :func:`vsrlib.observer.cues.focus_grid.focus_grid`.
    zoom_m : float, m
        Focal length the grid was measured at.
    image_shape : (int, int)
        Sensor size (rows, cols).

    Returns
    -------
    P_left : (H, W, 3) float ndarray, m
    confidence : (H, W) float ndarray, 0..1
        The cell's confidence (the prominence of its criterion peak); 0 without estimate.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 2.3 (depth from focus) and
       5 step 3 (the coarse grid of depth estimates).
    """
    if not isinstance(grid, FocusGrid):
        raise TypeError(f"grid must be a vsrlib.observer.cues.focus_grid.FocusGrid, got {type(grid).__name__}")
    zoom_m = _positive("zoom_m", zoom_m)
    H, W = (int(v) for v in image_shape)
    depth = np.full((H, W), np.nan)
    confidence = np.zeros((H, W))
    n, m = grid.grid
    for idx, (r, c, h, w) in enumerate(grid.cell_windows):
        z, conf = float(grid.depth_m[idx // m, idx % m]), float(grid.confidence[idx // m, idx % m])
        if math.isfinite(z) and z > 0 and conf > 0:
            depth[r:r + h, c:c + w] = z
            confidence[r:r + h, c:c + w] = conf
    rows, cols = np.mgrid[0:H, 0:W]
    P_left = pixel_directions(zoom_m, rows, cols) * depth[..., None]
    return P_left, np.clip(confidence, 0.0, 1.0)


def _finish(method, surface_map, device, frames0, t0, points, patches, parameters, products, scan):
    return MethodRun(method=method, cue=METHOD_CUES[method], surface_map=surface_map,
                     frames=int(device.frames_grabbed - frames0), seconds=time.perf_counter() - t0,
                     points=int(points), patches=int(patches), parameters=parameters, products=products,
                     fixation_points_home=scan.fixation_points())


def scan_focus_only(device, calibration: LensCalibration, scan: Scan, *, grid=(10, 10), f_number: float | None = None,
                    surface_map: SurfaceMap | None = None, method: str = "focus_only") -> MethodRun:
    """Depth from focus alone over a scan: one focus grid of the left image per head state.

    At each step's stereo head state (vergence zero, 17.5 mm) the left lens sweeps its
    focus and every cell of an n x m grid finds its in-focus distance
    (:func:`vsrlib.observer.cues.focus_grid.focus_grid`); :func:`focus_grid_points` gives each cell's depth
    to its pixels, and the points are merged into a map as cue 'focus'. No stereo, no
    vergence.

    Parameters
    ----------
    device : HeadDevice
        A fresh device on the scene (its frames are counted from the call).
    calibration : LensCalibration
        Must cover 17.5 mm.
    scan : Scan
    grid : (int, int)
        Focus grid cells (the paper's 10 x 10 by default).
    f_number : float, optional
        Aperture for the sweeps; default the head state's (that of the integrated
        run's grids).
    surface_map : SurfaceMap, optional
        A map whose grid to copy (empty); default :class:`~vsrlib.observer.map.surface_map.SurfaceMap`.
    method : str
        Name of the run ('focus_only' or 'focus_only_fine').

    Returns
    -------
    MethodRun
        ``products`` holds the FocusGrid of every step.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 2.3, 3 and 6.3 (10 x 10 grid).
    """
    calibration = _check_calibration(calibration)
    scan = _check_scan(scan)
    grid = _check_grid("grid", grid)
    if method not in ("focus_only", "focus_only_fine"):
        raise ValueError(f"method must be 'focus_only' or 'focus_only_fine', got {method!r}")
    if f_number is not None:
        f_number = _positive("f_number", f_number)
    out = _new_map(surface_map)
    t0, frames0 = time.perf_counter(), device.frames_grabbed
    points = patches = 0
    grids = []
    for step in scan.steps:
        device.set_state(step.stereo_state)
        if f_number is not None:
            device.move(f_number=f_number)
        state = device.state
        g = focus_grid(device, "left", calibration, grid=grid)
        grids.append(g)
        P_left, confidence = focus_grid_points(g, state.zoom, image_shape=(device.sensor_px, device.sensor_px))
        if not np.any(confidence > 0):
            continue
        patch = patch_from_camera_points(P_left, confidence, camera2home(state, "left"), camera2home(state, "right"),
                                         zoom_m=state.zoom, fixation=step.fixation, cue="focus")
        out.add_patch(patch)
        points += len(patch)
        patches += 1
    parameters = {"grid": list(grid), "f_number": f_number}
    return _finish(method, out, device, frames0, t0, points, patches, parameters, grids, scan)


def scan_vergence_only(device, scan: Scan, *, half_range_steps: int = 8, window_px: int = NCC_WINDOW_PX,
                       surface_map: SurfaceMap | None = None) -> MethodRun:
    """Depth from vergence alone over a scan: the point of vergence of each fixation.

    At each step's fixated state (full zoom, symmetric vergence) the vergence is
    registered by NCC of the centre windows (:func:`vsrlib.observer.cues.registration.register_vergence`)
    and the point of vergence at the sub-step vergence
    (:func:`vsrlib.observer.cues.vergence.vergence_point`) is one map point, cue 'vergence'.

    Parameters
    ----------
    device : HeadDevice
        A fresh device on the scene.
    scan : Scan
    half_range_steps, window_px : int
        Options of :func:`vsrlib.observer.cues.registration.register_vergence`.
    surface_map : SurfaceMap, optional
        A map whose grid to copy.

    Returns
    -------
    MethodRun
        ``products`` holds the NCCCurve of every step (None where the step has no
        fixated state).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 2.2 and 3 ("Vergence provides
       a depth estimate of the point of intersection of the optical axes").
    """
    scan = _check_scan(scan)
    out = _new_map(surface_map)
    t0, frames0 = time.perf_counter(), device.frames_grabbed
    points = patches = 0
    curves = []
    for step in scan.steps:
        if step.fixated_state is None:
            curves.append(None)
            continue
        device.set_state(step.fixated_state)
        curve = register_vergence(device, half_range_steps=half_range_steps, window_px=window_px)
        curves.append(curve)
        state = device.state
        try:
            P = vergence_point(state, vergence_left=curve.refined_vergence_rad,
                                      vergence_right=curve.refined_vergence_rad)
        except ValueError:          # the axes ended parallel: no point of vergence
            continue
        patch = SurfacePatch(points_home=P[None, :], confidence=np.ones(1), fixation=step.fixation, cue="vergence",
                             left_cam2home=camera2home(state, "left"), right_cam2home=camera2home(state, "right"),
                             zoom_m=state.zoom)
        out.add_patch(patch)
        points += 1
        patches += 1
    parameters = {"half_range_steps": int(half_range_steps), "window_px": int(window_px)}
    return _finish("vergence_only", out, device, frames0, t0, points, patches, parameters, curves, scan)


def scan_stereo_only(device, calibration: LensCalibration, scan: Scan, *, seeding: str = "frontal",
                     frontal_depth_m: float = 2.9, uniform_disparity_px: float | None = None, half_width: int = 6,
                     merge_filter: MergeFilterOptions | None = None,
                     surface_map: SurfaceMap | None = None) -> MethodRun:
    """Stereo alone over a scan: one constant seed over the whole image at each head state.

    At each step's stereo head state the same seeded stereo module as the integrated
    system runs (:func:`vsrlib.observer.estimate.stereo.estimate_local_surface`), seeded with a frontal
    plane at ``frontal_depth_m`` (``seeding='frontal'``, Figure 11) or with one
    disparity ``uniform_disparity_px`` (``seeding='uniform'``) everywhere; no focus grid
    and no fixation point are given, so the lenses are focused at the seed depth. The
    output is filtered and merged as the integrated system's is
    (:func:`vsrlib.observer.estimate.merge_filter.patch_from_local_surface`).

    Parameters
    ----------
    device : HeadDevice
        A fresh device on the scene.
    calibration : LensCalibration
        Used to set the lenses' focus to the seed depth (must cover 17.5 mm).
    scan : Scan
    seeding : {'frontal', 'uniform'}
    frontal_depth_m : float, m
        Depth of the frontal plane (the paper's 2.9 m).
    uniform_disparity_px : float, px, optional
        The disparity guess; default the disparity of the scan's first fixation depth,
        ``f B / Z1`` at the pair's focal length (the one depth the observer measured
        first; see the module docstring).
    half_width : int, px
        Search half-width about the seed (the integrated system's, 6 px).
    merge_filter : MergeFilterOptions, optional
        Options of the merge filter (:func:`vsrlib.observer.estimate.merge_filter.reliable_stereo_points`);
        default ``MergeFilterOptions()``, the integrated system's.
    surface_map : SurfaceMap, optional
        A map whose grid to copy.

    Returns
    -------
    MethodRun
        ``products`` holds the LocalSurface of every step.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 3 ("it may not suffice to give,
       for example, a constant-depth surface as a coarse surface estimate") and 6.3
       (Figure 11).
    """
    calibration = _check_calibration(calibration)
    scan = _check_scan(scan)
    if seeding not in ("frontal", "uniform"):
        raise ValueError(f"seeding must be 'frontal' or 'uniform', got {seeding!r}")
    frontal_depth_m = _positive("frontal_depth_m", frontal_depth_m)
    if merge_filter is None:
        merge_filter = MergeFilterOptions()
    elif not isinstance(merge_filter, MergeFilterOptions):
        raise TypeError(f"merge_filter must be a vsrlib.observer.estimate.merge_filter.MergeFilterOptions or None, "
                        f"got {type(merge_filter).__name__}")
    if seeding == "uniform":
        if uniform_disparity_px is None:
            z1 = scan.first_fixation_depth_m
            if not (math.isfinite(z1) and z1 > 0):
                raise ValueError("the scan's first fixation has no depth; give uniform_disparity_px")
            uniform_disparity_px = focal_length_px(scan.steps[0].stereo_state.zoom) * BASELINE_M / z1
        uniform_disparity_px = _positive("uniform_disparity_px", uniform_disparity_px)
    method = f"stereo_{seeding}"
    out = _new_map(surface_map)
    t0, frames0 = time.perf_counter(), device.frames_grabbed
    points = patches = 0
    surfaces = []
    for step in scan.steps:
        device.set_state(step.stereo_state)
        surface = estimate_local_surface(device, calibration, mode=seeding, frontal_depth_m=frontal_depth_m,
                                         uniform_disparity_px=uniform_disparity_px, half_width=half_width,
                                         zoom_m=step.stereo_state.zoom)
        surfaces.append(surface)
        patch, n = patch_from_local_surface(surface, fixation=step.fixation, options=merge_filter)
        if patch is None:
            continue
        out.add_patch(patch)
        points += n
        patches += 1
    parameters = {"seeding": seeding, "half_width_px": int(half_width), **asdict(merge_filter)}
    if seeding == "frontal":
        parameters["frontal_depth_m"] = frontal_depth_m
    else:
        parameters["uniform_disparity_px"] = uniform_disparity_px
        parameters["uniform_depth_m"] = focal_length_px(scan.steps[0].stereo_state.zoom) * BASELINE_M \
            / uniform_disparity_px
    return _finish(method, out, device, frames0, t0, points, patches, parameters, surfaces, scan)


def run_integrated(device, calibration: LensCalibration, *, fixations: int = 6, mode: str = "paper",
                   method: str | None = None, **options) -> tuple[MethodRun, Reconstruction]:
    """The integrated system on a fresh device: :func:`vsrlib.observer.loop.reconstruct`.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
    fixations : int
    mode : {'paper', 'full_grid'}
    method : str, optional
        The run's name; default 'integrated' (paper mode) or 'integrated_full_grid'.
    **options
        Further options of :func:`~vsrlib.observer.loop.reconstruct` (``progress`` defaults
        to False).

    Returns
    -------
    run : MethodRun
    reconstruction : Reconstruction
    """
    calibration = _check_calibration(calibration)
    options.setdefault("progress", False)
    t0, frames0 = time.perf_counter(), device.frames_grabbed
    rec = reconstruct(device, calibration, fixations=fixations, mode=mode, **options)
    if method is None:
        method = "integrated" if mode == "paper" else "integrated_full_grid"
    surface_map = rec.map if rec.map is not None else SurfaceMap()
    points = int(rec.log["patch_points"].sum()) if len(rec.log) else 0
    patches = int((rec.log["patch_points"] > 0).sum()) if len(rec.log) else 0
    P = rec.fixation_points()
    run = MethodRun(method=method, cue="integrated", surface_map=surface_map,
                    frames=int(device.frames_grabbed - frames0), seconds=time.perf_counter() - t0, points=points,
                    patches=patches, parameters={"fixations": int(fixations), "mode": mode},
                    products=list(rec.surfaces), fixation_points_home=P[np.all(np.isfinite(P), axis=1)])
    return run, rec


def run_integrated_full(device, calibration: LensCalibration, *, fixations: int = 6,
                        **options) -> tuple[MethodRun, Reconstruction]:
    """The integrated full mode: the full-grid loop with surface continuation ('integrated_full').

    ``options`` as :func:`run_integrated`; ``stereo_options['continuation']`` is set to
    :data:`~vsrlib.observer.estimate.continuation.CONTINUATION_PLANES`.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4.1.2 (criterion 4, surface
       smoothness) and 5.
    """
    options = dict(options)
    options["stereo_options"] = {**(options.get("stereo_options") or {}), "continuation": CONTINUATION_PLANES}
    return run_integrated(device, calibration, fixations=fixations, mode="full_grid", method="integrated_full",
                          **options)


# ------------------------------------------------------------------------------ all
@dataclass
class Ablation:
    """Every method's run over one scan.

    Attributes
    ----------
    runs : dict of str -> MethodRun
        In the order of :data:`METHODS`.
    scan : Scan
        The head states the single-cue methods revisited (from the run that made the scan).
    reconstruction : Reconstruction
        The integrated run that made the scan: paper mode, or the integrated full mode
        (``parameters['scan']``).
    reconstruction_full_grid : Reconstruction or None
        The full-grid run of the paper scan (method 'integrated_full_grid'), when it ran.
    parameters : dict
    """

    runs: dict
    scan: Scan
    reconstruction: Reconstruction
    reconstruction_full_grid: Reconstruction | None = None
    parameters: dict = field(default_factory=dict)

    @property
    def maps(self) -> dict:
        """Method -> SurfaceMap."""
        return {name: run.surface_map for name, run in self.runs.items()}


def _check_scan_methods(scan: str, methods: tuple) -> None:
    if scan not in SCANS:
        raise ValueError(f"scan must be one of {SCANS}, got {scan!r}")
    other = [m for m in methods if m not in SINGLE_CUE_METHODS and m not in SCAN_METHODS[scan]]
    if other:
        raise ValueError(f"method(s) {other} do not run on the {scan!r} scan (it allows the single cues and "
                         f"{list(SCAN_METHODS[scan])})")


def _scan_run(new_device, calibration, scan: str, fixations: int, options: dict):
    """The integrated run that fixes the scan: paper mode, or the integrated full mode."""
    if scan == "paper":
        return run_integrated(new_device("integrated"), calibration, fixations=fixations, mode="paper", **options)
    return run_integrated_full(new_device("integrated_full"), calibration, fixations=fixations, **options)


def _single_cue(name: str, device, calibration, scan: Scan, template, settings: dict) -> MethodRun:
    """One single-cue method over the scan (``settings``: the options of :func:`run_methods`)."""
    if name in ("focus_only", "focus_only_fine"):
        grid = (10, 10) if name == "focus_only" else settings["fine_grid"]
        return scan_focus_only(device, calibration, scan, grid=grid, f_number=settings["focus_f_number"],
                               surface_map=template, method=name)
    if name == "vergence_only":
        return scan_vergence_only(device, scan, surface_map=template)
    return scan_stereo_only(device, calibration, scan, seeding=name.split("_", 1)[1],
                            frontal_depth_m=settings["frontal_depth_m"],
                            uniform_disparity_px=settings["uniform_disparity_px"], half_width=settings["half_width"],
                            merge_filter=settings["merge_filter"], surface_map=template)


def run_methods(new_device: Callable, calibration: LensCalibration, *, fixations: int = 6,
                methods=DEFAULT_METHODS, fine_grid=(32, 32), focus_f_number: float | None = None,
                frontal_depth_m: float = 2.9, uniform_disparity_px: float | None = None,
                reconstruct_options: dict | None = None, scan: str = "paper", progress: bool = False) -> Ablation:
    """Run the integrated system, then every requested single cue over its scan.

    Parameters
    ----------
    new_device : callable
        ``new_device(method) -> HeadDevice``: a fresh device on the same scene and seed
        for each method (so frames and seconds are the method's own).
    calibration : LensCalibration
        Covers 105 mm and 17.5 mm.
    fixations : int
        Fixations of the integrated run (the paper's six).
    methods : sequence of str
        From :data:`METHODS`: the single cues and the integrated methods the scan allows
        (:data:`SCAN_METHODS`). The run that fixes the scan is always made and reported
        only if listed.
    fine_grid : (int, int)
        The grid of 'focus_only_fine'.
    focus_f_number : float, optional
        Aperture of the focus-only sweeps (default the head state's).
    frontal_depth_m : float, m
        The frontal plane of 'stereo_frontal' (2.9 m, Figure 11).
    uniform_disparity_px : float, px, optional
        The guess of 'stereo_uniform' (default: the disparity of the first fixation's
        depth, see :func:`scan_stereo_only`).
    reconstruct_options : dict, optional
        Further options of :func:`vsrlib.observer.loop.reconstruct` for the integrated runs
        (e.g. ``weights``, ``selection``, ``merge_filter``; the single-cue stereo runs use
        the same ``merge_filter``).
    scan : {'paper', 'full'}
        The run whose head states the single cues revisit: paper mode ('integrated') or
        the integrated full mode ('integrated_full', :func:`run_integrated_full`).
    progress : bool
        Print one line per method (on stderr).

    Returns
    -------
    Ablation
    """
    if not callable(new_device):
        raise TypeError(f"new_device must be a callable new_device(method) -> HeadDevice, "
                        f"got {type(new_device).__name__}")
    calibration = _check_calibration(calibration)
    methods = _check_methods(methods)
    _check_scan_methods(scan, methods)
    options = dict(reconstruct_options or {})
    for key in ("fixations", "mode"):
        if key in options:
            raise ValueError(f"reconstruct_options must not set {key!r}: run_methods sets it")
    settings = {"fine_grid": _check_grid("fine_grid", fine_grid), "focus_f_number": focus_f_number,
                "frontal_depth_m": frontal_depth_m, "uniform_disparity_px": uniform_disparity_px,
                # the single-cue stereo runs search and filter as the integrated ones do
                "half_width": int((options.get("stereo_options") or {}).get("half_width", 6)),
                "merge_filter": options.get("merge_filter")}

    def say(name, run):
        if progress:
            print(f"ablation: {name:22s} {run.frames:5d} frames {run.seconds:6.1f} s {run.points:8d} points",
                  file=sys.stderr, flush=True)

    first, rec = _scan_run(new_device, calibration, scan, fixations, options)
    say(first.method, first)
    steps, runs, rec_full = Scan.from_reconstruction(rec), {}, None
    for name in methods:
        if name == first.method:
            run = first
        elif name == "integrated_full_grid":
            run, rec_full = run_integrated(new_device(name), calibration, fixations=fixations, mode="full_grid",
                                           **options)
        else:
            run = _single_cue(name, new_device(name), calibration, steps, rec.map, settings)
        runs[name] = run
        if run is not first:
            say(name, run)
    parameters = {"fixations": int(fixations), "methods": list(methods), "fine_grid": list(settings["fine_grid"]),
                  "focus_f_number": focus_f_number, "frontal_depth_m": float(frontal_depth_m),
                  "uniform_disparity_px": runs["stereo_uniform"].parameters["uniform_disparity_px"]
                  if "stereo_uniform" in runs else uniform_disparity_px,
                  "scan": scan, "scan_steps": len(steps), "reconstruct_options": options}
    return Ablation(runs=runs, scan=steps, reconstruction=rec, reconstruction_full_grid=rec_full,
                    parameters=parameters)
