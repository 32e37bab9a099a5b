"""The focus calibration procedure of Section 6.1: best steps at known distances, then the fit.

"To derive a mapping from focus settings to depth, a test object was placed at a sequence
of known distances from one camera. The maximum of the focus criterion function was found
for each distance, and least squares methods were used to fit a model based on the lens
equation to these data" (Section 6.1). :func:`calibrate_focus` is that procedure: for each
zoom and each known distance it measures the best focus step through the device, then
:func:`vsrlib.observer.cues.calibration.fit_focus_model` fits the lens-law model. The
observer knows only the datasheet focus motor when it starts.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3 and 6.1.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from vsrlib.common.head import F_NUMBER_MIN, FOCUS_STEPS
from vsrlib.common.optics import SENSOR_PX, centre_window
from vsrlib.common.validate import check_side
from vsrlib.observer.cues.calibration import FocusCalibration, LensCalibration, fit_focus_model
from vsrlib.observer.cues.focus_criteria import MIN_WINDOW_PX, resolve_criterion
from vsrlib.observer.cues.focus_peak import CORE_BLUR_PX, blur_px_per_step, fit_peak_near
from vsrlib.observer.cues.focus_search import move_focus, search_focus

__all__ = ["calibrate_focus"]


def calibrate_focus(place_target, distances_m, *, zooms_m=(0.105, 0.0175), side: str = "left",
                    f_number: float = F_NUMBER_MIN, window: int = 48, criterion="tenengrad",
                    cells: int = 3, sweep_samples: int = 13, search_frames: int = 11,
                    progress: Callable | None = None) -> LensCalibration:
    """Calibrate the focus motor: best step at known target distances, least-squares lens law.

    For every zoom and distance, ``place_target(distance_m)`` gives a head looking at a
    textured target at that known distance along the optical axis. The observer knows
    only the datasheet (``device.nominal_focus_motor``): it uses it to run a
    :func:`~vsrlib.observer.cues.focus_search.search_focus` (``search_frames`` frames)
    that locates the peak, then sweeps
    ``sweep_samples`` steps over +-2 peak half-widths around it, grabbing a window of
    ``cells`` x ``cells`` criterion cells of ``window`` px; the best sub-step is the median
    of the cells' peak fits. :func:`vsrlib.observer.cues.calibration.fit_focus_model` fits
    the model.

    Parameters
    ----------
    place_target : callable
        distance_m -> HeadDevice looking at the target at that distance (Section 6.1:
        "a test object was placed at a sequence of known distances from one camera").
    distances_m : sequence of float
        Known target distances (m), at least 3.
    zooms_m : sequence of float
        Focal lengths (m) to calibrate.
    side : {'left', 'right'}
    f_number : float
        Aperture of the measurement (default the widest, f/1.4: the narrowest depth of
        field locates the peak best, Section 2.3).
    window : int
        Criterion cell size (px).
    criterion : str or callable
    cells : int
        Cells per side of the measurement window (odd, >= 1).
    sweep_samples : int
        Steps of the local sweep (>= 5).
    search_frames : int
        Frame budget of the locating search.
    progress : callable, optional
        Called as progress(zoom_m, distance_m, step) after each measurement.

    Returns
    -------
    LensCalibration

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.1.
    """
    check_side(side)
    name, crit = resolve_criterion(criterion)
    d = _check_calibration_options(place_target, distances_m, window=window, cells=cells, sweep_samples=sweep_samples)
    zooms = [float(z) for z in zooms_m]
    if not zooms:
        raise ValueError("zooms_m must name at least one focal length")
    calibrations = [_calibrate_zoom(place_target, d, zoom, side=side, f_number=f_number, window=window,
                                    criterion=(name, crit), cells=cells, sweep_samples=sweep_samples,
                                    search_frames=search_frames, progress=progress) for zoom in zooms]
    return LensCalibration.from_calibrations(calibrations, side=side)


def _check_calibration_options(place_target, distances_m, *, window, cells, sweep_samples) -> np.ndarray:
    """Refuse bad :func:`calibrate_focus` arguments; returns the distances (n,), m."""
    d = np.asarray(distances_m, float).ravel()
    if d.size < 3 or not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise ValueError(f"distances_m must be at least 3 positive finite distances (m), got {distances_m!r}")
    if not callable(place_target):
        raise TypeError(f"place_target must be a callable distance_m -> HeadDevice, got {type(place_target).__name__}")
    if isinstance(cells, bool) or not isinstance(cells, (int, np.integer)) or cells < 1 or cells % 2 == 0:
        raise ValueError(f"cells must be an odd positive integer, got {cells!r}")
    if (isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < MIN_WINDOW_PX
            or window * cells > SENSOR_PX):
        raise ValueError(f"window must be an integer of at least {MIN_WINDOW_PX} px with window * cells <= "
                         f"{SENSOR_PX}, got window={window!r}, cells={cells!r}")
    if isinstance(sweep_samples, bool) or not isinstance(sweep_samples, (int, np.integer)) or sweep_samples < 5:
        raise ValueError(f"sweep_samples must be an integer >= 5, got {sweep_samples!r}")
    return d


def _calibrate_zoom(place_target, distances: np.ndarray, zoom: float, *, side: str, f_number: float, window: int,
                    criterion: tuple[str, Callable], cells: int, sweep_samples: int, search_frames: int,
                    progress: Callable | None) -> FocusCalibration:
    """The best step at every known distance at one zoom, and the lens-law fit to them."""
    name, crit = criterion
    steps_found, frames = [], 0
    for dist in distances:
        device = place_target(float(dist))
        device.move(zoom=zoom, f_number=f_number)
        f0 = device.frames_grabbed
        step = _best_step(device, float(dist), zoom, side=side, window=window, criterion=crit, cells=cells,
                          sweep_samples=sweep_samples, search_frames=search_frames)
        steps_found.append(step)
        frames += device.frames_grabbed - f0
        if progress is not None:
            progress(zoom, float(dist), step)
    return fit_focus_model(steps_found, distances, zoom, nominal=device.nominal_focus_motor,
                           f_number=round(float(device.state.f_number), 2), criterion=name,
                           window=int(window), frames=int(frames))


def _best_step(device, distance_m: float, zoom: float, *, side: str, window: int, criterion: Callable, cells: int,
               sweep_samples: int, search_frames: int) -> float:
    """The best sub-step for a target at a known distance, with the lens at ``zoom`` (m).

    A :func:`search_focus` through the datasheet model locates the peak (or, if it finds
    none, the datasheet's step for the distance stands in); a sweep of ``sweep_samples``
    steps over +-2 predicted peak half-widths round it grabs ``cells`` x ``cells`` criterion
    cells of ``window`` px; the answer is the median of the cells' peak fits (NaN if none).
    """
    nominal = LensCalibration.nominal((zoom,), motor=device.nominal_focus_motor, side=side)
    located = search_focus(device, side, nominal, window=centre_window(window), criterion=criterion,
                           max_frames=search_frames)
    half = CORE_BLUR_PX / blur_px_per_step(nominal.at(zoom), device.state.f_number)
    centre = located.step if located.found else nominal.at(zoom).step_for(distance_m)
    offsets = np.linspace(-2.0 * half, 2.0 * half, sweep_samples)
    sweep = np.unique(np.clip(np.round(centre + offsets), 0, FOCUS_STEPS).astype(int))
    values = _cell_sweep(device, side, sweep, window=window, cells=cells, criterion=criterion)
    peaks = []
    for c in range(cells * cells):
        fit = fit_peak_near(sweep, values[:, c], model="lorentzian", core=float(np.ptp(sweep)))
        if fit.ok and sweep[0] <= fit.step <= sweep[-1]:
            peaks.append(fit.step)
    return float(np.median(peaks)) if peaks else float("nan")


def _cell_sweep(device, side: str, sweep: np.ndarray, *, window: int, cells: int, criterion: Callable) -> np.ndarray:
    """The criterion of each of ``cells`` x ``cells`` cells of the centre at each step: (k, cells**2)."""
    big = centre_window(window * cells)
    values = np.empty((sweep.size, cells * cells))
    for k, s in enumerate(sweep):
        move_focus(device, side, s)
        img = device.grab(side, big)
        for c in range(cells * cells):
            r0, c0 = (c // cells) * window, (c % cells) * window
            values[k, c] = criterion(img[r0:r0 + window, c0:c0 + window])
    return values
