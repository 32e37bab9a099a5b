"""Monocular focus where stereo cannot see (issue 14, item 2): one aimed view at 105 mm.

Focus ranges with one camera, so it can measure what only one camera sees (the strips
beside occluding edges) and textured surfaces where stereo found no reliable match. The
long lens makes it precise: at 105 mm and f/2.8 the depth of field is a few focus steps,
and a 16 px window's criterion peak lies within a few tenths of a percent of its range.

One view (:func:`monocular_view`):

1. aim the left camera's axis at the target (pan, tilt, vergence), zoom to 105 mm;
2. sweep the left focus over the range span asked (the map's ranges round the hole), at
   most ``max_frames`` frames spaced by about the criterion peak's half-width, and find
   every window's in-focus distance (:func:`vsrlib.observer.cues.focus_grid.focus_grid`);
3. keep a window when the sweep brackets its criterion's peak (:func:`bracketed_peaks`: a
   largest sample at either end says only that the surface lies past that end) and enough
   of its neighbours agree with it within ``agreement`` (a window across a depth edge mixes
   two surfaces; its neighbours then disagree), and none lies across a depth edge from it
   (:func:`depth_edge_windows`: a straddling window agrees with the side it follows); give
   each pixel the depth interpolated between the four kept windows round it (first order
   on slanted surfaces), only where those four agree;
4. drop a pixel whose line of sight from home passes behind a nearer surface (the map is
   a range image about home: a point home cannot see would land on the occluder's
   direction with the wrong range). The long view's own depths block, and where it kept
   none (a surface out of the sweep's span, a mixed or blank window) a surface may stand
   nearer than the sweep: that blocks from the sweep's near end. But home's line of sight
   to a point near the view's edge leaves the 3.6 deg view (the left camera is 0.14 m
   beside home), so the same pose is also swept at 17.5 mm (one focus lattice, six times
   the view), and its depths block too, both along each line of sight and as a range image
   about home (:func:`hidden_behind`: a thin surface, which a line of sight crosses in a
   few centimetres of depth). A textured 17.5 mm window whose criterion rises to the
   closest focus (:func:`nearer_than_sweep`) holds a surface at that distance or nearer:
   it blocks from there.

Each point's range standard deviation is the peak's step quantisation (one sweep
spacing over sqrt 12) through the calibration's metres per step.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3 (depth from focus),
   6.1 (the calibration) and 7 (each cue fills what the others cannot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vsrlib.common.head import FOCUS_STEPS, ZOOM_MAX_M, ZOOM_MIN_M, HeadState, camera2home
from vsrlib.common.optics import SENSOR_PX, pixel_directions, project
from vsrlib.common.transforms import invert_transform, transform_points
from vsrlib.common.validate import check_grid_shape, check_number
from vsrlib.observer.cues.calibration import FocusCalibration, LensCalibration
from vsrlib.observer.cues.focus_grid import FocusGrid, focus_grid
from vsrlib.observer.cues.focus_peak import CORE_BLUR_PX, blur_px_per_step
from vsrlib.observer.cues.vergence import aim_at
from vsrlib.observer.map.field import angles_from_points

__all__ = ["FocusRangeError", "MonocularView", "monocular_view", "sweep_steps_for", "agreeing_windows", "pixel_depths",
           "inside_centres", "bracketed_peaks", "depth_edge_windows", "sweep_end_depths", "nearer_than_sweep",
           "hidden_from_home_by_view", "hidden_behind", "MONOCULAR_F_NUMBER", "MONOCULAR_GRID"]

MONOCULAR_F_NUMBER = 2.8
"""Aperture of the view (the fixation's): the shallowest depth of field, the sharpest peak."""
MONOCULAR_GRID = (32, 32)
"""Windows of the view: 16 px, 0.11 deg at 105 mm (a map cell is 0.1 deg)."""
CONTEXT_GRID = (63, 63)
"""Windows of the same pose's 17.5 mm view (16 px every 8 px,
:func:`~vsrlib.observer.cues.focus_grid.overlapping_windows`), which shows what could stand between
home and the long view; a pixel takes its windows' nearest depth."""
DEPTH_EDGE = 0.1
"""Neighbouring windows whose depths differ by more than this share lie across an edge (a
slanted wall at 80 deg incidence differs by 3 % over the 0.33 deg between windows at 35 mm)."""
OWN_MARGIN = 0.005
"""A line of sight blocked where it runs deeper than the long view's own depth by this share."""
CONTEXT_MARGIN = 0.04
"""The same for the 17.5 mm view's coarse depths (the deep depth of field)."""


class FocusRangeError(ValueError):
    """A range span the lens cannot sweep (nearer than its closest focus, or past infinity)."""


@dataclass
class MonocularView:
    """What one aimed view measured.

    Attributes
    ----------
    P_left : (H, W, 3) ndarray, m
        Points in the left camera frame, NaN where none is kept.
    sigma_m : (H, W) ndarray, m
        Each point's range standard deviation (NaN where none).
    confidence : (H, W) ndarray, 0..1
        The criterion peak's prominence of the windows round the pixel (0 where none).
    state : HeadState
        The head state of the sweep (left camera pose, zoom).
    grid : FocusGrid
        The windows' in-focus distances.
    frames : int
    windows_kept, windows_measured : int
    pixels_hidden : int
        Pixels dropped because home cannot see them.
    context : FocusGrid
        The same pose's 17.5 mm focus grid (for the line-of-sight test).
    """

    P_left: np.ndarray
    sigma_m: np.ndarray
    confidence: np.ndarray
    state: HeadState
    grid: FocusGrid
    frames: int
    windows_kept: int
    windows_measured: int
    pixels_hidden: int
    context: FocusGrid


def sweep_steps_for(calibration: FocusCalibration, range_m, f_number: float, *, max_frames: int = 32,
                    min_frames: int = 5) -> np.ndarray:
    """Focus steps covering a range span at about the criterion peak's half-width.

    Parameters
    ----------
    calibration : FocusCalibration
        At the zoom of the sweep.
    range_m : (float, float), m
        Nearest and farthest in-focus distance to cover (clipped to the motor's travel).
    f_number : float
    max_frames, min_frames : int
        Bounds on the number of steps.

    Returns
    -------
    (k,) int ndarray
        Distinct steps, increasing.

    Raises
    ------
    FocusRangeError
        Fewer than 3 distinct steps of the motor's travel cover the span.
    """
    lo, hi = (check_number("range_m", v, lo=0.0, lo_open=True) for v in range_m)
    if not lo < hi:
        raise ValueError(f"range_m must be (near, far) with near < far, got {tuple(range_m)}")
    s = sorted(float(np.clip(calibration.step_for(d), 0.0, FOCUS_STEPS)) for d in (lo, hi))
    half = CORE_BLUR_PX / blur_px_per_step(calibration, f_number)
    n = int(np.clip(math.ceil((s[1] - s[0]) / half) + 1, min_frames, max_frames))
    steps = np.unique(np.round(np.linspace(s[0], s[1], n)).astype(int))
    if steps.size < 3:
        raise FocusRangeError(f"range {lo:.3f}..{hi:.3f} m lies outside what the lens can focus at "
                              f"{calibration.zoom_m * 1e3:g} mm (focus steps {s[0]:.0f}..{s[1]:.0f} "
                              f"of 0..{FOCUS_STEPS})")
    return steps


def agreeing_windows(depth_m: np.ndarray, *, agreement: float = 0.03, min_neighbours: int = 3) -> np.ndarray:
    """(n, m) bool: windows with a depth and at least ``min_neighbours`` of their 8 neighbours
    within ``agreement`` (relative) of it."""
    d = np.asarray(depth_m, float)
    padded = np.pad(d, 1, constant_values=np.nan)
    agree = np.zeros(d.shape, int)
    n, m = d.shape
    with np.errstate(invalid="ignore"):
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr or dc:
                    other = padded[1 + dr:1 + dr + n, 1 + dc:1 + dc + m]
                    agree += np.abs(other - d) <= agreement * d
    return np.isfinite(d) & (agree >= min_neighbours)


def depth_edge_windows(depth_m: np.ndarray, *, step: float = DEPTH_EDGE) -> np.ndarray:
    """(n, m) bool: windows with a depth beside a measured neighbour (of 8) more than ``step`` off.

    A window that straddles an occluding edge holds both surfaces; its peak follows the one
    of more contrast and its neighbours on that side agree, so the agreement test keeps it.
    Dropping the windows on both sides of every depth edge loses a window's width of each
    surface there and keeps its straddlers out of the map (measured on near_objects at
    35 mm, where a window spans 0.33 deg, before: the cylinder's depth on the wall beside its
    silhouette, up to 0.4 % of a view's points, 58 % too near).
    """
    d = np.asarray(depth_m, float)
    padded = np.pad(d, 1, constant_values=np.nan)
    n, m = d.shape
    edge = np.zeros(d.shape, bool)
    with np.errstate(invalid="ignore"):
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr or dc:
                    other = padded[1 + dr:1 + dr + n, 1 + dc:1 + dc + m]
                    edge |= np.abs(other - d) > step * np.fmin(other, d)
    return np.isfinite(d) & edge


def bracketed_peaks(grid: FocusGrid) -> np.ndarray:
    """(n, m) bool: windows whose largest criterion sample lies strictly inside the sweep.

    A window whose criterion is largest at the first or the last step swept has no peak
    the sweep brackets: its surface may lie anywhere past that end (the fit's sub-step
    peak, clipped to half a spacing past the end, is not a measurement). Measured on the
    near_objects scene at 35 mm: a box at 0.81-0.88 m, nearer than the sweeps' near ends
    (1.1-1.2 m), got depths of 1.1 m, 23-38 % too far, on 3 of 16 views.
    """
    order = np.argsort(np.asarray(grid.sweep_steps))
    largest = np.argmax(np.asarray(grid.values)[order], axis=0)
    return (largest > 0) & (largest < len(order) - 1)


def sweep_end_depths(grid: FocusGrid, calibration: FocusCalibration, *, min_prominence: float = 0.2) -> np.ndarray:
    """(n, m) m: for a textured window whose criterion is largest at an end of the sweep, that end's distance.

    A bound, not a depth: the window's surface lies at that distance or past it (nearer
    than the near end, farther than the far one). NaN where the sweep brackets the peak
    or the window is blank (``min_prominence``, of
    :func:`vsrlib.observer.cues.focus_grid.focus_grid`, tells texture from a blank window).
    """
    steps = np.asarray(grid.sweep_steps)
    order = np.argsort(steps)
    values = np.asarray(grid.values)[order]
    ends = calibration.distance(steps[order][[0, -1]].astype(float))
    vmax = values.max(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        prominence = np.where(vmax > 0, 1.0 - values.min(axis=0) / vmax, 0.0)
    largest = np.argmax(values, axis=0)
    textured = prominence >= min_prominence
    out = np.full(largest.shape, np.nan)
    out[textured & (largest == 0)] = ends[0]
    out[textured & (largest == len(order) - 1)] = ends[1]
    return out


def nearer_than_sweep(grid: FocusGrid, calibration: FocusCalibration, *, min_prominence: float = 0.2) -> np.ndarray:
    """(n, m) bool: textured windows whose criterion is largest at the sweep's nearest step.

    Their surface stands at that step's in-focus distance or nearer, out of the lens's
    reach when the sweep ends at its closest focus (:func:`sweep_end_depths`).
    """
    bound = sweep_end_depths(grid, calibration, min_prominence=min_prominence)
    nearest = float(np.min(calibration.distance(np.asarray(grid.sweep_steps, float))))
    return np.isclose(bound, nearest, rtol=1e-9)


def pixel_depths(depth_m: np.ndarray, windows, *, agreement: float = 0.03, size: int = SENSOR_PX,
                 beyond_centres: bool = False) -> np.ndarray:
    """(size, size) depths interpolated bilinearly between window centres; NaN where one of the
    four windows round a pixel has no depth or they differ by more than ``agreement``, and,
    unless ``beyond_centres``, outside the lattice of centres (the half window at the image's
    edge takes its nearest centres' depths then: nothing beyond it tells whether an edge the
    window straddles lies there; measured on near_objects at 35 mm, a cylinder's depth 3 px
    past its silhouette along the image's edge)."""
    n, m = depth_m.shape
    r0, c0, h, w = (np.array(v, float).reshape(n, m) for v in zip(*windows))
    rc, cc = r0[:, 0] + h[:, 0] / 2.0 - 0.5, c0[0] + w[0] / 2.0 - 0.5
    px = np.arange(size, dtype=float)
    i = np.clip(np.searchsorted(rc, px) - 1, 0, n - 2)
    j = np.clip(np.searchsorted(cc, px) - 1, 0, m - 2)
    a = np.clip((px - rc[i]) / (rc[i + 1] - rc[i]), 0.0, 1.0)[:, None]
    b = np.clip((px - cc[j]) / (cc[j + 1] - cc[j]), 0.0, 1.0)[None, :]
    I, J = i[:, None], j[None, :]
    corners = np.stack([depth_m[I, J], depth_m[I, J + 1], depth_m[I + 1, J], depth_m[I + 1, J + 1]])
    with np.errstate(invalid="ignore"):
        out = ((1 - a) * (1 - b) * corners[0] + (1 - a) * b * corners[1] + a * (1 - b) * corners[2]
               + a * b * corners[3])
        spread = corners.max(axis=0) - corners.min(axis=0)     # NaN where one is missing (then not ok)
        ok = np.all(np.isfinite(corners), axis=0) & (spread <= agreement * corners.min(axis=0))
    out = np.where(ok, out, np.nan)
    return out if beyond_centres else np.where(inside_centres(windows, size=size), out, np.nan)


def inside_centres(windows, *, size: int = SENSOR_PX) -> np.ndarray:
    """(size, size) bool: pixels inside the lattice of the windows' centres (rows and cols as
    :func:`pixel_depths` takes them)."""
    r0, c0, h, w = (np.array(v, float) for v in zip(*windows))
    rc, cc = r0 + h / 2.0 - 0.5, c0 + w / 2.0 - 0.5
    px = np.arange(size, dtype=float)
    return (((px >= rc.min()) & (px <= rc.max()))[:, None]
            & ((px >= cc.min()) & (px <= cc.max()))[None, :])


def hidden_from_home_by_view(P_left: np.ndarray, blockers, left_cam2home: np.ndarray, *,
                             samples: int = 48) -> np.ndarray:
    """(N,) bool: points whose line of sight from home passes behind a surface the left camera saw.

    The line from home's origin to each point is sampled and projected into each blocker
    image (the left camera, in the same pose, at the blocker's zoom); where the line runs
    deeper than the surface seen there, by more than the blocker's margin, home cannot
    see the point. What no blocker image saw does not block.

    Parameters
    ----------
    P_left : (N, 3) ndarray, m
        Points in the left camera frame.
    blockers : sequence of (depth, zoom_m, margin)
        ``depth`` (H, W) ndarray (m, along the left axis; ``inf`` or NaN where nothing was
        seen) of an image at focal length ``zoom_m``; ``margin`` the relative depth excess
        that counts as behind (the precision of that depth).
    left_cam2home : (4, 4) ndarray
    samples : int
        Points sampled along each line of sight, from a fifth of the way to the point.
    """
    P = np.asarray(P_left, float).reshape(-1, 3)
    hidden = np.zeros(len(P), bool)
    if not len(P):
        return hidden
    O = transform_points(invert_transform(left_cam2home), np.zeros(3))    # home's origin, left frame
    for depth, zoom_m, margin in blockers:
        depth = np.asarray(depth, float)
        H, W = depth.shape
        limit = np.where(np.isfinite(depth), depth * (1.0 + margin), np.inf)
        own = np.round(project(P, zoom_m))
        for t in np.linspace(0.2, 0.995, samples):
            X = O + t * (P - O)
            with np.errstate(invalid="ignore"):
                rc = np.round(project(X, zoom_m))
            inside = np.all(np.isfinite(rc), axis=1) & (rc[:, 0] >= 0) & (rc[:, 0] < H) & (rc[:, 1] >= 0) \
                & (rc[:, 1] < W) & np.any(rc != own, axis=1)
            k = np.flatnonzero(inside & ~hidden)
            r, c = rc[k, 0].astype(np.int64), rc[k, 1].astype(np.int64)
            hidden[k[X[k, 2] > limit[r, c]]] = True
    return hidden


def hidden_behind(P_home: np.ndarray, S_home: np.ndarray, *, resolution_rad: float = math.radians(0.1),
                  margin: float = CONTEXT_MARGIN, dilate: int = 1) -> np.ndarray:
    """(N,) bool: points farther from home than a surface point seen in (about) the same direction.

    A range image about home, built from surface points seen by another camera: a
    point whose direction cell (or one within ``dilate`` cells) holds a surface point
    nearer by more than ``margin`` lies behind it on home's line of sight. Unlike sampling
    the line of sight, this holds for a thin surface, which a line of sight crosses in a
    few centimetres of depth.

    Parameters
    ----------
    P_home, S_home : (N, 3), (M, 3) ndarray, m
        The points to test and the surface points (home frame).
    resolution_rad : float, rad
        Cell size of the direction grid (the map's, 0.1 deg).
    margin : float
        Relative range excess that counts as behind.
    dilate : int
        Cells of neighbourhood.
    """
    P, S = np.asarray(P_home, float).reshape(-1, 3), np.asarray(S_home, float).reshape(-1, 3)
    hidden = np.zeros(len(P), bool)
    S = S[np.all(np.isfinite(S), axis=1)]
    if not len(P) or not len(S):
        return hidden
    (azp, elp, rp), (azs, els, rs) = angles_from_points(P), angles_from_points(S)
    cp = np.floor(np.column_stack([elp, azp]) / resolution_rad).astype(np.int64)
    cs = np.floor(np.column_stack([els, azs]) / resolution_rad).astype(np.int64)
    lo = np.minimum(cp.min(axis=0), cs.min(axis=0)) - dilate
    shape = tuple(np.maximum(cp.max(axis=0), cs.max(axis=0)) - lo + dilate + 1)
    nearest = np.full(shape, np.inf)
    np.minimum.at(nearest, (cs[:, 0] - lo[0], cs[:, 1] - lo[1]), rs)
    if dilate:
        kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * dilate + 1, 2 * dilate + 1))
        nearest = -cv2.dilate(-nearest.astype(np.float32), kernel).astype(float)   # a minimum filter
    return rp > nearest[cp[:, 0] - lo[0], cp[:, 1] - lo[1]] * (1.0 + margin)


def _window_map(window_values: np.ndarray, windows, size: int = SENSOR_PX) -> np.ndarray:
    """(size, size): on each pixel the least value of the windows covering it, NaN where none has one."""
    out = np.full((size, size), np.nan)
    for (r, c, h, w), v in zip(windows, np.asarray(window_values, float).ravel()):
        if np.isfinite(v):
            np.fmin(out[r:r + h, c:c + w], v, out=out[r:r + h, c:c + w])
    return out


def _context_depths(wide: FocusGrid, calibration: FocusCalibration) -> np.ndarray:
    """(n, m) m: the 17.5 mm windows' depths, and where a textured window peaks at the sweep's
    nearest step (a surface at the closest focus or nearer), that step's distance, a bound
    that blocks (measured on near_objects: a box at 0.81-0.88 m, which the 17.5 mm view saw on
    38 630 pixels and ranged on 475, hid from home the card behind it on 4 of 16 views at 35 mm)."""
    bound = nearer_than_sweep(wide, calibration)
    nearest_m = float(np.min(calibration.distance(np.asarray(wide.sweep_steps, float))))
    return np.where(bound, np.fmin(wide.depth_m, nearest_m), wide.depth_m)


def _hidden_pixels(depth: np.ndarray, blocking: np.ndarray, near_m: float, context_depth: np.ndarray,
                   context_windows, state: HeadState) -> np.ndarray:
    """(H, W) bool: the long view's pixels with a depth whose line of sight from home is blocked
    (by the view's own ``blocking`` depths, the context's, or the sweep's near end)."""
    left2home = camera2home(state, "left")
    rows, cols = np.nonzero(np.isfinite(depth))
    points = pixel_directions(state.zoom, rows, cols) * depth[rows, cols][:, None]
    # where the long view kept no depth (out of the sweep's span, mixed, blank) a surface may stand
    # nearer than the sweep: conservative, it blocks from the sweep's near end
    own = np.where(np.isfinite(blocking), blocking, near_m)
    context = _window_map(context_depth, context_windows)
    seen = np.isfinite(context)
    context_home = transform_points(left2home, pixel_directions(ZOOM_MIN_M, *np.nonzero(seen))
                                    * context[seen][:, None])
    hidden = hidden_from_home_by_view(points, [(own, state.zoom, OWN_MARGIN), (context, ZOOM_MIN_M, CONTEXT_MARGIN)],
                                      left2home)
    hidden |= hidden_behind(transform_points(left2home, points), context_home)
    out = np.zeros(depth.shape, bool)
    out[rows[hidden], cols[hidden]] = True
    return out


def _range_sigma(cal: FocusCalibration, depth: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """(H, W) m: the peak's step quantisation (one sweep spacing over sqrt 12) through the metres per step."""
    spacing = float(np.median(np.diff(steps))) if steps.size > 1 else 1.0
    known = np.isfinite(depth)
    step = cal.step_for(np.where(known, depth, float(cal.distance(steps[-1]))))
    return np.where(known, cal.metres_per_step(step) * spacing / math.sqrt(12.0), np.nan)


def monocular_view(device, calibration: LensCalibration, target_home, *, range_m, grid=MONOCULAR_GRID,
                   zoom_m: float = ZOOM_MAX_M, f_number: float = MONOCULAR_F_NUMBER, max_frames: int = 32,
                   agreement: float = 0.03) -> MonocularView:
    """Aim the left camera at a point and range every window of its 105 mm view by focus.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
        Must cover ``zoom_m``.
    target_home : (3,) array_like, m
        The point the left camera's axis passes through (home frame).
    range_m : (float, float), m
        Span of in-focus distances to sweep.
    grid : (int, int)
        Windows tiling the left image (default :data:`MONOCULAR_GRID`).
    zoom_m, f_number, max_frames : float, float, int
        Lens settings of the sweep, and its most frames.
    agreement : float
        Relative depth agreement of neighbouring windows.

    Returns
    -------
    MonocularView
        The head stays aimed, back at 17.5 mm; the focus motor is back where it was.

    Raises
    ------
    MotorLimitError
        The target cannot be aimed at (nothing moved).
    FocusRangeError
        The lens cannot sweep ``range_m`` (nothing moved).
    """
    grid = check_grid_shape("grid", grid)
    max_frames = check_number("max_frames", max_frames, lo=3, hi=FOCUS_STEPS, integer=True)
    aim = aim_at(np.asarray(target_home, float))
    cal = calibration.at(zoom_m)
    steps = sweep_steps_for(cal, range_m, f_number, max_frames=max_frames)
    frames0 = device.frames_grabbed
    device.move(**aim.command(), zoom=zoom_m, f_number=f_number)
    state = device.state
    g = focus_grid(device, "left", calibration, grid=grid, steps=steps)
    measured = np.where(bracketed_peaks(g), g.depth_m, np.nan)
    # a neighbour past an end of the sweep lies across an edge as surely as a measured one
    beside = np.where(np.isfinite(measured), measured, sweep_end_depths(g, cal))
    kept = agreeing_windows(measured, agreement=agreement) & ~depth_edge_windows(beside)
    # the half window beyond the outermost centres blocks lines of sight but gives no point
    blocking = pixel_depths(np.where(kept, measured, np.nan), g.cell_windows, agreement=agreement,
                            beyond_centres=True)
    depth = np.where(inside_centres(g.cell_windows), blocking, np.nan)
    near_m = float(cal.distance(steps[-1]))
    # the same pose at 17.5 mm: six times the view, so the surfaces that could stand between
    # home and the long view's points are seen too (coarse depths, hence the wide margin)
    device.move(zoom=ZOOM_MIN_M)
    wide = focus_grid(device, "left", calibration, grid=(1, 1), fine_grid=CONTEXT_GRID).fine
    hidden = _hidden_pixels(depth, blocking, near_m, _context_depths(wide, calibration.at(ZOOM_MIN_M)),
                            wide.cell_windows, state)
    depth[hidden] = np.nan
    rows, cols = np.mgrid[0:SENSOR_PX, 0:SENSOR_PX]
    P_left = pixel_directions(state.zoom, rows, cols) * depth[..., None]
    conf = _window_map(np.where(kept, g.confidence, np.nan), g.cell_windows)
    confidence = np.where(np.isfinite(depth), np.nan_to_num(conf, nan=0.0), 0.0)
    return MonocularView(P_left=P_left, sigma_m=_range_sigma(cal, depth, steps), confidence=confidence, state=state,
                         grid=g,
                         frames=int(device.frames_grabbed - frames0), windows_kept=int(kept.sum()),
                         windows_measured=int(np.isfinite(measured).sum()), pixels_hidden=int(hidden.sum()),
                         context=wide)
