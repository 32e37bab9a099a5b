"""The focus grid: a coarse focus depth for every cell of an n x m grid, from one sweep.

Step 3 of the paper's algorithm starts here: "a 10 x 10 grid of coarse depth estimates is
derived from focus" (Section 6.3); "the system then varies focus again to obtain a coarse
grid of depth estimates to be used by the stereo process. These estimates need only to
be accurate enough for stereo to receive appropriate search windows along the epipolar
lines of the images" (Section 5, step 3). One sweep of full frames serves every cell:
each cell's criterion is computed on its crop at each step, and its sub-step peak fitted
(:func:`vsrlib.observer.cues.focus_peak.fit_peak_near`).

This module is observer code: it sees only the frames a head device grabs.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 (step 3) and 6.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from vsrlib.common.head import FOCUS_STEPS
from vsrlib.common.optics import SENSOR_PX
from vsrlib.common.validate import check_focus_steps, check_grid_shape, check_side
from vsrlib.observer.cues.calibration import FocusCalibration, LensCalibration
from vsrlib.observer.cues.focus_criteria import (IMMERKAER_MASK, MIN_TEXTURE_SNR, MIN_WINDOW_PX, resolve_criterion,
                                                 tenengrad)
from vsrlib.observer.cues.focus_peak import CORE_BLUR_PX, blur_px_per_step, fit_peak_near, prominence
from vsrlib.observer.cues.focus_search import move_focus

__all__ = ["FocusGrid", "focus_grid", "grid_windows", "overlapping_windows", "default_grid_steps", "cell_values"]


@dataclass
class FocusGrid:
    """Coarse focus depths over an n x m grid of cells covering a frame.

    Attributes
    ----------
    depth_m : (n, m) ndarray
        In-focus distance of each cell's criterion peak (m); NaN where no peak.
    confidence : (n, m) ndarray
        0..1 (1 - min / max of the cell's criterion over the sweep), 0 where no peak.
    steps : (n, m) ndarray
        Sub-step peaks (NaN where no peak).
    cell_windows : list of (row, col, height, width)
        The cells, row-major.
    frames : int
        Full frames grabbed (one per swept step).
    grid : (int, int)
        (n, m).
    sweep_steps : (k,) ndarray of int
        The focus steps swept.
    values : (k, n, m) ndarray
        Criterion of every cell at every swept step.
    criterion : str
    fine : FocusGrid or None
        A finer grid measured on the same sweep's frames (``focus_grid(fine_grid=...)``:
        no frame of its own, so its ``frames`` is 0); None unless asked for.
    """

    depth_m: np.ndarray
    confidence: np.ndarray
    steps: np.ndarray
    cell_windows: list
    frames: int
    grid: tuple
    sweep_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    values: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    criterion: str = "tenengrad"
    fine: "FocusGrid | None" = None


def grid_windows(grid=(10, 10), size: int = SENSOR_PX) -> list[tuple]:
    """Cells (row, col, height, width) of an n x m grid tiling a ``size`` x ``size`` frame, row-major.

    Parameters
    ----------
    grid : (int, int)
        Rows and columns, each 1..``size`` // 8 (cells of at least 8 px).
    size : int
        Side of the frame (px).

    Returns
    -------
    list of (int, int, int, int)
        n * m windows (row, col, height, width), px; edges rounded so that they tile the frame.
    """
    n, m = check_grid_shape("grid", grid)
    if not (1 <= n <= size // MIN_WINDOW_PX and 1 <= m <= size // MIN_WINDOW_PX):
        raise ValueError(f"grid {grid!r} must have 1..{size // MIN_WINDOW_PX} rows and columns "
                         f"(cells of at least {MIN_WINDOW_PX} px)")
    re = np.round(np.linspace(0, size, n + 1)).astype(int)
    ce = np.round(np.linspace(0, size, m + 1)).astype(int)
    return [(int(re[i]), int(ce[j]), int(re[i + 1] - re[i]), int(ce[j + 1] - ce[j]))
            for i in range(n) for j in range(m)]


def overlapping_windows(grid=(63, 63), size: int = SENSOR_PX) -> list[tuple]:
    """Windows (row, col, height, width) of an n x m lattice overlapping by half, row-major.

    Each window is twice the lattice's spacing ``size / (n + 1)`` high (and likewise
    wide), so every thin vertical or horizontal band at least one window wide lies
    wholly inside some window: (63, 63) gives 16 px windows every 8 px, and a pole 18
    px wide fills one whatever its position (a 16 px tiling may cut it in two halves,
    each mixed with the wall behind).

    Parameters
    ----------
    grid : (int, int)
        Rows and columns of the lattice; windows of at least 8 px.
    size : int
        Side of the frame (px).

    Returns
    -------
    list of (int, int, int, int)
        n * m windows, px.
    """
    n, m = check_grid_shape("grid", grid)
    limit = 2 * size // MIN_WINDOW_PX - 1
    if not (1 <= n <= limit and 1 <= m <= limit):
        raise ValueError(f"overlapping grid {grid!r} must have 1..{limit} rows and columns "
                         f"(windows of at least {MIN_WINDOW_PX} px)")
    h, w = (int(round(2 * size / (k + 1))) for k in (n, m))
    r0 = np.round(np.linspace(0, size - h, n)).astype(int)
    c0 = np.round(np.linspace(0, size - w, m)).astype(int)
    return [(int(r), int(c), h, w) for r in r0 for c in c0]


def default_grid_steps(calibration: FocusCalibration, f_number: float, *, min_frames: int = 11,
                       max_frames: int = 21) -> np.ndarray:
    """Equally spaced sweep over 0..1000, spaced by about the peak half-width at this zoom
    and aperture, with between ``min_frames`` and ``max_frames`` steps."""
    half = CORE_BLUR_PX / blur_px_per_step(calibration, f_number)
    n = int(np.clip(math.ceil(FOCUS_STEPS / half) + 1, min_frames, max_frames))
    return np.round(np.linspace(0, FOCUS_STEPS, n)).astype(int)


def _cell_sums(image: np.ndarray, cells, inset: int) -> np.ndarray:
    """Sum of ``image`` over each cell less ``inset`` px on every side, (len(cells),)."""
    integral = cv2.integral(image, sdepth=cv2.CV_64F)
    r0, c0, h, w = (np.array(v) for v in zip(*cells))
    top, left = r0 + inset, c0 + inset
    bottom, right = r0 + h - inset, c0 + w - inset
    return integral[bottom, right] - integral[top, right] - integral[bottom, left] + integral[top, left]


def cell_values(frame, cells, grid, criterion) -> tuple[np.ndarray, np.ndarray]:
    """Criterion and texture SNR of every cell of one frame, each (n, m).

    The same numbers as :func:`~vsrlib.observer.cues.focus_criteria.tenengrad` and
    :func:`~vsrlib.observer.cues.focus_criteria.texture_snr` on each cell's crop (their
    3 x 3 filters' interior values depend on the crop's pixels alone, so they are computed
    once on the frame and summed per cell by integral images); any other criterion is
    called on each crop.

    Parameters
    ----------
    frame : (H, W) ndarray, uint8
        One grabbed frame.
    cells : list of (row, col, height, width)
        The grid's cells, row-major (:func:`grid_windows`).
    grid : (int, int)
        (n, m), with n * m == len(cells).
    criterion : callable
        window (h, w) -> float.

    Returns
    -------
    values, snr : (n, m) ndarray
        The criterion, and the grey-level variance over the noise variance, of each cell.
    """
    g = frame.astype(np.float64)
    n, m = grid
    area = np.array([h * w for _, _, h, w in cells], float)
    interior = np.array([(h - 2) * (w - 2) for _, _, h, w in cells], float)
    mean = _cell_sums(g, cells, 0) / area
    var = np.maximum(_cell_sums(g * g, cells, 0) / area - mean * mean, 0.0)
    noise = math.sqrt(math.pi / 2.0) * _cell_sums(np.abs(cv2.filter2D(g, cv2.CV_64F, IMMERKAER_MASK)), cells, 1) \
        / interior / 6.0
    snr = var / np.maximum(noise, 0.5) ** 2  # 8-bit rounding alone is ~0.3 grey levels
    if criterion is tenengrad:
        gx = cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=3)
        gy = cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=3)
        values = _cell_sums(gx * gx + gy * gy, cells, 1) / interior
    else:
        values = np.array([criterion(frame[r:r + h, c:c + w]) for r, c, h, w in cells])
    return values.reshape(n, m), snr.reshape(n, m)


def focus_grid(device, side: str, calibration: LensCalibration, *, grid=(10, 10), steps=None,
               criterion="tenengrad", min_prominence: float = 0.2, peak_model: str = "lorentzian",
               fine_grid=None) -> FocusGrid:
    """Focus depth for every cell of an n x m grid, from one sweep of full frames.

    At each focus step of the sweep one full frame is grabbed; every cell's criterion is
    computed on its crop, and each cell's sub-step peak is fitted around its largest
    sample (:func:`~vsrlib.observer.cues.focus_peak.fit_peak_near`). Works at any head
    state; at 17.5 mm the depth of field is deep and the grid is coarse, as the paper says
    ("These estimates need only to be accurate enough for stereo to receive appropriate
    search windows", Section 5 step 3).

    Parameters
    ----------
    device : HeadDevice
    side : {'left', 'right'}
    calibration : LensCalibration
        Must cover the current zoom.
    grid : (int, int)
        Rows and columns of cells (default the paper's 10 x 10).
    steps : sequence of int, optional
        Focus steps to sweep (>= 3 distinct); default :func:`default_grid_steps`.
    criterion : str or callable
    min_prominence : float
        A cell whose criterion varies by less than this (1 - min/max) has no peak; so has a
        cell without texture (variance below MIN_TEXTURE_SNR x its noise variance).
    peak_model : {'lorentzian', 'gaussian'}
    fine_grid : (int, int), optional
        Also a fine lattice of windows overlapping by half (:func:`overlapping_windows`),
        measured on the same frames: narrow windows see a surface too thin for a coarse
        cell (a pole 18 px wide in a 51 px cell), at no frame's cost. Returned as the
        grid's ``fine``.

    Returns
    -------
    FocusGrid
        The focus motor is returned to where it was.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 5 step 3 and Section 6.3 (10 x 10 grid).
    """
    check_side(side)
    name, crit = resolve_criterion(criterion)
    if not isinstance(calibration, LensCalibration):
        raise TypeError(f"calibration must be a LensCalibration, got {type(calibration).__name__}")
    cells = grid_windows(grid)
    n, m = grid
    layouts = [(cells, (n, m))]
    if fine_grid is not None:
        fine_grid = check_grid_shape("fine_grid", fine_grid)
        layouts.append((overlapping_windows(fine_grid), fine_grid))
    state0 = device.state
    cal = calibration.at(state0.zoom)
    if steps is None:
        steps = default_grid_steps(cal, state0.f_number)
    steps = np.unique(check_focus_steps("steps", steps))
    if steps.size < 3:
        raise ValueError(f"a focus grid sweep needs at least 3 distinct steps, got {steps.tolist()}")
    swept = _sweep_cells(device, side, steps, layouts, crit)
    half_width = CORE_BLUR_PX / blur_px_per_step(cal, state0.f_number)
    grids = []
    for (layout_cells, shape), (values, snr) in zip(layouts, swept):
        peak, conf = _cell_peaks(values, snr, steps, half_width=half_width, min_prominence=min_prominence,
                                 peak_model=peak_model)
        depth = np.where(np.isfinite(peak), cal.distance(np.nan_to_num(peak, nan=0.0)), np.nan)
        grids.append(FocusGrid(depth_m=depth, confidence=conf, steps=peak, cell_windows=layout_cells,
                               frames=int(steps.size) if not grids else 0, grid=tuple(shape), sweep_steps=steps,
                               values=values, criterion=name))
    if len(grids) > 1:
        grids[0].fine = grids[1]
    return grids[0]


def _sweep_cells(device, side: str, steps: np.ndarray, layouts, criterion) -> list:
    """One full frame per focus step: for each layout ``(cells, (n, m))``, every cell's criterion
    (k, n, m) and its largest texture SNR (n, m), as a list of pairs.

    The focus motor is returned to where it was.
    """
    start = device.state.focus(side)
    out = [(np.empty((steps.size, *shape)), np.zeros(shape)) for _, shape in layouts]
    for k, s in enumerate(steps):
        move_focus(device, side, s)
        frame = device.grab(side)
        for (cells, shape), (values, snr) in zip(layouts, out):
            values[k], frame_snr = cell_values(frame, cells, shape, criterion)
            np.maximum(snr, frame_snr, out=snr)
    move_focus(device, side, start)
    return out


def _cell_peaks(values: np.ndarray, snr: np.ndarray, steps: np.ndarray, *, half_width: float,
                min_prominence: float, peak_model: str) -> tuple[np.ndarray, np.ndarray]:
    """Sub-step peak (n, m) of each cell's criterion over the sweep, and its prominence (n, m).

    Each fit uses the samples within the predicted peak ``half_width`` (steps), or one
    sweep spacing if that is wider, of the cell's largest sample. NaN and 0 where the cell
    has no texture, a flat criterion, or no peak inside the sweep (half a spacing past its
    ends at most) and the focus range.
    """
    _, n, m = values.shape
    spacing = float(np.median(np.diff(steps)))
    core = max(half_width, spacing)
    peak = np.full((n, m), np.nan)
    conf = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            v = values[:, i, j]
            prom = prominence(v)
            if snr[i, j] < MIN_TEXTURE_SNR or not prom >= min_prominence:
                continue  # nothing to focus on in this cell
            fit = fit_peak_near(steps, v, model=peak_model, core=core)
            if not fit.ok:
                continue
            step = float(np.clip(fit.step, steps[0] - spacing / 2, steps[-1] + spacing / 2))
            if not 0.0 <= step <= FOCUS_STEPS:
                continue
            peak[i, j] = step
            conf[i, j] = prom
    return peak, conf
