"""The coarse-to-fine focus search in one window, and criterion sweeps.

The paper's depth from focus at the image centre (fixation, Section 5 step 2): "a search
is made for the setting which causes a maximum in the criterion function for a small
(48 x 48) window in the image center. Several levels of search are used, beginning with a
very coarse search in which a few focus settings are equally spaced over the entire focus
range, and narrowing the search space until acceptable depth accuracy is reached"
(Section 6.3). The lens law, through the observer's own calibration (Section 6.1,
:mod:`vsrlib.observer.cues.calibration`), turns the best step into the distance along the
optical axis. :func:`sweep_criteria` grabs a window at given steps and evaluates criteria
on each frame (for comparing criteria and for the interactive head).

This module is observer code: it sees only the 8-bit windows a
:class:`~vsrlib.observer.device.HeadDevice` grabs and the motor positions it commands.

Search design
-------------
At 105 mm f/2.8 one focus step changes the blur by about 0.34 px, so the criterion peak
is only about 16 steps wide at half height, while the motor runs 0..1000: a coarse pass
of five equally spaced steps at the working aperture would land on the flat tails and
see no peak at all. The first (coarse) level is therefore taken at a smaller aperture
(up to f/16, which the head allows) where the depth of field is about six times deeper;
the observer picks it from the datasheet optics so that one coarse spacing spans about
:data:`BRACKET_BLUR_PX` of blur (at 17.5 mm the working aperture already does, and no
stop-down happens). Each later level grabs three steps centred on the current estimate,
one peak half-width apart, at the aperture whose peak half-width matches the remaining
uncertainty (the half-width grows in proportion to the f-number; it starts at
:data:`~vsrlib.observer.cues.focus_peak.CORE_BLUR_PX` of predicted blur and is then
measured from the fitted peaks), so the levels narrow from f/16 towards the working
aperture, where the last ones run. A level that does not bracket the peak (its vertex
outside its outer samples) moves towards it at the same scale. The search stops when two
successive working-aperture estimates agree to within the depth ``tolerance``, or when
the next level would exceed the frame budget; the answer is the latest level that
bracketed the peak. Every frame, at every aperture, counts.

No texture, no depth: a window whose grey-level variance never reaches
:data:`~vsrlib.observer.cues.focus_criteria.MIN_TEXTURE_SNR` times its noise variance, or
whose coarse criterion samples vary by less than ``min_prominence``, has no peak.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3, 5 and 6.3.
.. [2] E. Krotkov, "Focusing", IJCV 1 (1987) 223-237 (Fibonacci search).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from vsrlib.common.head import F_NUMBER_MAX, F_NUMBER_MIN, F_NUMBER_STEP, FOCUS_STEPS
from vsrlib.common.optics import centre_window, check_window
from vsrlib.common.validate import check_focus_steps, check_side
from vsrlib.observer.cues.calibration import FocusCalibration, LensCalibration
from vsrlib.observer.cues.focus_criteria import (CRITERIA, MIN_TEXTURE_SNR, MIN_WINDOW_PX, resolve_criterion,
                                                 texture_snr)
from vsrlib.observer.cues.focus_peak import CORE_BLUR_PX, PeakFit, blur_px_per_step, fit_peak_near, prominence

__all__ = ["FocusResult", "search_focus", "sweep_criteria", "move_focus", "BRACKET_BLUR_PX"]

BRACKET_BLUR_PX = 15.0
"""Blur change (px) one coarse spacing may span so that the coarse level still sees the peak."""
_FLOOR_FRACTION = 0.9
"""Fraction of the smallest coarse sample taken off as noise floor before the coarse fit."""
_COARSE_UNCERTAINTY = 1.0 / 8.0
"""Assumed error of the coarse peak, as a fraction of the coarse spacing."""
_SEEN_FRACTION = 0.1
"""A coarse neighbour below 10 % of the top sample (floor removed) does not see the peak."""
_LEVEL_SHRINK = 0.25
"""Assumed error after a level that brackets the peak, as a fraction of its spacing."""


def move_focus(device, side: str, step: int) -> None:
    """Drive the ``side`` camera's focus motor to ``step`` (an integer motor position)."""
    device.move(**{f"focus_{side}": int(step)})


def _check_focus_window(window) -> tuple:
    """A window on the sensor (None: the centre 48 x 48) large enough for the criteria."""
    r, c, h, w = check_window(centre_window(48) if window is None else window)
    if min(h, w) < MIN_WINDOW_PX:
        raise ValueError(f"focus window {(r, c, h, w)} is too small: height and width must be at least "
                         f"{MIN_WINDOW_PX} px")
    return (r, c, h, w)


def sweep_criteria(device, side: str, steps, *, window=None, criteria=None) -> dict[str, np.ndarray]:
    """Grab ``window`` at every focus step of ``steps`` and compute criteria on each image.

    One frame per step serves every criterion. The focus motor is left where it was.

    Parameters
    ----------
    device : HeadDevice
    side : {'left', 'right'}
    steps : (n,) sequence of int
        Focus steps, 0..1000.
    window : (row, col, height, width), optional
        Default: the centre 48 x 48 window.
    criteria : sequence of str, optional
        Names from :data:`CRITERIA` (default: all).

    Returns
    -------
    dict
        criterion name -> (n,) float array of values.
    """
    check_side(side)
    steps = check_focus_steps("steps", steps)
    window = _check_focus_window(window)
    names = list(CRITERIA) if criteria is None else list(criteria)
    funcs = [resolve_criterion(n)[1] for n in names]
    start = device.state.focus(side)
    out = {n: np.empty(steps.size) for n in names}
    for i, s in enumerate(steps):
        move_focus(device, side, s)
        img = device.grab(side, window)
        for n, fn in zip(names, funcs):
            out[n][i] = fn(img)
    move_focus(device, side, start)
    return out


# -------------------------------------------------------------------------- search
@dataclass
class FocusResult:
    """Result of a focus search in one window.

    Attributes
    ----------
    found : bool
        A criterion peak was found inside the focus range.
    step : float
        Sub-step peak (NaN if not found).
    depth_m : float
        In-focus distance of the peak along the optical axis (m), from the calibration
        (NaN if not found).
    confidence : float
        0..1: the peak's prominence over the coarse level (1 - min / max of the criterion
        samples); 0 when no peak.
    frames : int
        Frames grabbed by this search.
    samples : list of (int, float)
        (step, criterion) in the order grabbed.
    levels : list of list of int
        Steps sampled at each level (level 0 is the coarse pass).
    f_numbers : list of float
        Aperture of each level.
    criterion : str
    window : tuple
        (row, col, height, width).
    """

    found: bool
    step: float
    depth_m: float
    confidence: float
    frames: int
    samples: list = field(default_factory=list)
    levels: list = field(default_factory=list)
    f_numbers: list = field(default_factory=list)
    criterion: str = "tenengrad"
    window: tuple = ()


def _f_steps(f_number) -> int:
    """An f-number as aperture motor steps (0.01 per step)."""
    return int(round(float(f_number) / F_NUMBER_STEP))


def _core_steps(cal: FocusCalibration, f_steps: int) -> float:
    """Half-width (steps) of the criterion peak's core at an aperture: CORE_BLUR_PX of blur."""
    return CORE_BLUR_PX / blur_px_per_step(cal, f_steps * F_NUMBER_STEP)


def _bracket_f_number(cal: FocusCalibration, working: int, spacing: float, limit: int | None) -> int:
    """Aperture (steps) of the coarse level: stopped down until one coarse spacing spans
    about BRACKET_BLUR_PX of blur, never wider than the working aperture nor past ``limit``."""
    if limit is None:
        return working
    want = working * blur_px_per_step(cal, working * F_NUMBER_STEP) * spacing / BRACKET_BLUR_PX
    return int(min(max(round(want), working), limit, _f_steps(F_NUMBER_MAX)))


def _aperture_for(f_number_wanted: float, working: int, limit: int | None) -> int:
    """Aperture (steps) for a level that wants f-number ``f_number_wanted`` (in steps).

    Within a factor two of the working aperture the working aperture itself is used
    (the fine passes run there); never wider than it, nor past ``limit``.
    """
    if limit is None or f_number_wanted < 2 * working:
        return working
    return int(min(round(f_number_wanted), limit, _f_steps(F_NUMBER_MAX)))


@dataclass
class _Search:
    """One focus search: what it may do, and every sample it has grabbed.

    ``working`` and ``limit`` are apertures in f-number steps (0.01): the device's
    f-number at the start, and the smallest aperture a level may stop down to (None:
    never stop down). ``spacing`` is the coarse level's spacing (focus steps).
    ``by_aperture`` holds the samples per aperture, ``snr`` the largest texture SNR seen.
    """

    device: object
    side: str
    window: tuple
    criterion_name: str
    criterion: Callable
    calibration: FocusCalibration
    working: int
    limit: int | None
    start_step: int
    spacing: float
    max_frames: int
    samples: list = field(default_factory=list)
    levels: list = field(default_factory=list)
    f_numbers: list = field(default_factory=list)
    by_aperture: dict = field(default_factory=dict)
    snr: float = 0.0


@dataclass
class _Narrowing:
    """Where the search believes the peak is (``estimate``, steps) and how sure it is
    (``uncertainty``, steps); the peak half-width per f-number step, measured
    (``width_per_f``) and predicted from the datasheet (``prior``)."""

    estimate: float
    uncertainty: float
    width_per_f: float
    prior: float


def _grab(search: _Search, step: int, f_steps: int) -> float:
    """Grab the window at a focus step and aperture; record and return its criterion."""
    device = search.device
    if _f_steps(device.state.f_number) != f_steps:
        device.move(f_number=f_steps * F_NUMBER_STEP)
    move_focus(device, search.side, step)
    image = device.grab(search.side, search.window)
    value = float(search.criterion(image))
    search.snr = max(search.snr, texture_snr(image))
    search.samples.append((int(step), value))
    search.by_aperture.setdefault(f_steps, {})[int(step)] = value
    return value


def _grab_level(search: _Search, steps, f_steps: int) -> np.ndarray:
    """Grab one level (its steps at one aperture); returns the criterion values."""
    values = np.array([_grab(search, int(s), f_steps) for s in steps])
    search.levels.append([int(s) for s in steps])
    search.f_numbers.append(f_steps * F_NUMBER_STEP)
    return values


def _samples_at(search: _Search, f_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Every sample grabbed at one aperture, in step order: (steps, values)."""
    seen = search.by_aperture.get(f_steps, {})
    st = np.array(sorted(seen), dtype=float)
    return st, np.array([seen[s] for s in sorted(seen)], dtype=float)


def _finish(search: _Search, found: bool, step: float = float("nan"), confidence: float = 0.0) -> FocusResult:
    """Restore the aperture, leave the focus at the peak (or where it was), and report."""
    device = search.device
    if _f_steps(device.state.f_number) != search.working:
        device.move(f_number=search.working * F_NUMBER_STEP)
    move_focus(device, search.side, int(round(step)) if found else search.start_step)
    depth = search.calibration.distance(step) if found else float("nan")
    return FocusResult(found=bool(found), step=float(step) if found else float("nan"),
                       depth_m=float(depth), confidence=float(confidence) if found else 0.0,
                       frames=len(search.samples), samples=search.samples, levels=search.levels,
                       f_numbers=search.f_numbers, criterion=search.criterion_name, window=search.window)


def _coarse_estimate(search: _Search, coarse: np.ndarray, values: np.ndarray, bracket: int,
                     peak_model: str) -> _Narrowing:
    """The peak's first estimate from the coarse level (taken at aperture ``bracket``)."""
    # the peak's half-width grows in proportion to the f-number; start from the datasheet
    # prediction and replace it by what each bracketing level measures
    prior = _core_steps(search.calibration, search.working) / search.working
    # far from focus the criterion is mostly sensor noise: take most of that floor off
    # before fitting, so that the few coarse samples see the peak's own shape
    lifted = values - _FLOOR_FRACTION * values.min()
    i_max = int(np.argmax(values))
    lo, hi = coarse[max(i_max - 1, 0)], coarse[min(i_max + 1, coarse.size - 1)]
    neighbours = [lifted[j] for j in (i_max - 1, i_max + 1) if 0 <= j < coarse.size]
    if max(neighbours) < _SEEN_FRACTION * lifted[i_max]:
        # only one coarse sample sees the peak: it lies within half a spacing of it
        return _Narrowing(float(coarse[i_max]), search.spacing / 2.0, prior, prior)
    fit = fit_peak_near(coarse, lifted, model=peak_model, core=prior * bracket)
    estimate = float(np.clip(fit.step, lo, hi)) if fit.ok else float(coarse[i_max])
    return _Narrowing(estimate, search.spacing * _COARSE_UNCERTAINTY, prior, prior)


def _level_plan(search: _Search, narrowing: _Narrowing) -> tuple[int, float, set]:
    """The next level: its aperture (steps), the peak half-width there, and its three steps.

    The aperture is the one whose peak core matches the current uncertainty; the steps are
    one core half-width apart, centred on the current estimate.
    """
    f_steps = _aperture_for(narrowing.uncertainty / narrowing.width_per_f, search.working, search.limit)
    half_width = float(np.clip(narrowing.width_per_f * f_steps, 1.0, search.spacing / 2.0))
    h = int(round(half_width))
    centre = int(np.clip(round(narrowing.estimate), h, FOCUS_STEPS - h))  # keep all three inside the range
    return f_steps, half_width, {centre - h, centre, centre + h}


def _move_towards(narrowing: _Narrowing, fit: PeakFit, steps: np.ndarray, values: np.ndarray, wanted: set,
                  half_width: float) -> None:
    """After a level that does not bracket the peak: move towards it at the same scale."""
    top = float(steps[np.argmax(values)])
    narrowing.estimate = float(np.clip(fit.step, min(wanted) - 2 * half_width, max(wanted) + 2 * half_width)) \
        if fit.ok else top
    narrowing.uncertainty = max(narrowing.uncertainty, half_width)


def _narrow(narrowing: _Narrowing, fit: PeakFit, f_steps: int, half_width: float) -> None:
    """After a level that brackets the peak: take its vertex, its width, a smaller uncertainty."""
    narrowing.estimate = float(np.clip(fit.step, 0.0, FOCUS_STEPS))
    if math.isfinite(fit.half_width):
        narrowing.width_per_f = float(np.clip(fit.half_width / f_steps, narrowing.prior / 4, narrowing.prior * 4))
    narrowing.uncertainty = max(half_width * _LEVEL_SHRINK, 0.5)


def _refine(search: _Search, narrowing: _Narrowing, *, peak_model: str, tolerance: float) -> PeakFit | None:
    """The finer levels; returns the fit of the latest level that bracketed the peak (or None).

    Stops when two successive working-aperture estimates agree to within ``tolerance``
    (relative depth), when a level would grab nothing new, or at the frame budget.
    """
    best = None
    previous = None  # the last working-aperture estimate of an unbroken run of bracketing levels
    while True:
        f_steps, half_width, wanted = _level_plan(search, narrowing)
        new = sorted(wanted - set(search.by_aperture.get(f_steps, {})))
        if not new or len(search.samples) + len(new) > search.max_frames:
            return best
        _grab_level(search, new, f_steps)
        steps, values = _samples_at(search, f_steps)
        fit = fit_peak_near(steps, values, model=peak_model, core=2.0 * half_width)
        # bracketed: the vertex lies between this level's outer samples (not extrapolated)
        if not (fit.ok and min(wanted) <= fit.step <= max(wanted)):
            _move_towards(narrowing, fit, steps, values, wanted, half_width)
            previous = None
            continue
        best = fit
        _narrow(narrowing, fit, f_steps, half_width)
        if f_steps == search.working:
            if previous is not None:
                d_now, d_prev = search.calibration.distance(narrowing.estimate), search.calibration.distance(previous)
                if math.isfinite(d_now) and abs(d_now - d_prev) <= tolerance * d_now:
                    return best
            previous = narrowing.estimate


def _check_search_options(*, max_frames, coarse_samples, tolerance, min_prominence, bracket_f_number,
                          peak_model) -> None:
    """Refuse bad :func:`search_focus` options before anything moves."""
    if isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer)):
        raise TypeError(f"max_frames must be an integer, got {max_frames!r}")
    if isinstance(coarse_samples, bool) or not isinstance(coarse_samples, (int, np.integer)) or coarse_samples < 3:
        raise ValueError(f"coarse_samples must be an integer >= 3, got {coarse_samples!r}")
    if max_frames < coarse_samples:
        raise ValueError(f"max_frames ({max_frames}) must be at least coarse_samples ({coarse_samples})")
    if not isinstance(tolerance, (int, float)) or isinstance(tolerance, bool) or not 0 < tolerance < 1:
        raise ValueError(f"tolerance must be a relative depth accuracy in (0, 1), got {tolerance!r}")
    if not isinstance(min_prominence, (int, float)) or not 0 <= min_prominence < 1:
        raise ValueError(f"min_prominence must be in [0, 1), got {min_prominence!r}")
    if bracket_f_number is not None and not F_NUMBER_MIN <= float(bracket_f_number) <= F_NUMBER_MAX:
        raise ValueError(f"bracket_f_number must be None or an f-number {F_NUMBER_MIN}..{F_NUMBER_MAX}, "
                         f"got {bracket_f_number!r}")
    if peak_model not in ("lorentzian", "gaussian"):
        raise ValueError(f"peak_model must be 'lorentzian' or 'gaussian', got {peak_model!r}")


def search_focus(device, side: str, calibration: LensCalibration, *, window=None, criterion="tenengrad",
                 tolerance: float = 1e-3, max_frames: int = 11, coarse_samples: int = 5,
                 bracket_f_number: float | None = F_NUMBER_MAX, min_prominence: float = 0.2,
                 peak_model: str = "lorentzian") -> FocusResult:
    """Coarse-to-fine search for the focus step that maximises a criterion in one window.

    Level 0 samples ``coarse_samples`` equally spaced steps over the whole range 0..1000
    at a stopped-down aperture and fits the peak; each later level grabs three steps
    centred on the current estimate, one peak half-width apart, at the aperture matching
    the remaining uncertainty, narrowing to the working aperture (the device's current
    f-number); see the module notes. The search stops when two successive
    working-aperture estimates agree to within ``tolerance`` (relative depth) or the next
    level would exceed ``max_frames``. Only the window is grabbed.

    Parameters
    ----------
    device : HeadDevice
        The head; its zoom and f-number are the working settings.
    side : {'left', 'right'}
    calibration : LensCalibration
        The observer's focus calibration; it must cover the current zoom.
    window : (row, col, height, width), optional
        Default: the centre 48 x 48 window (Section 6.3).
    criterion : str or callable
        A name from :data:`vsrlib.observer.cues.focus_criteria.CRITERIA` (default the paper's
        gradient norm) or a function.
    tolerance : float
        Relative depth accuracy at which to stop narrowing (fraction, default 0.1 %).
    max_frames : int
        Frame budget (default 11).
    coarse_samples : int
        Steps in the coarse level (>= 3).
    bracket_f_number : float or None
        Largest f-number the coarse level may stop down to; None keeps the working aperture.
    min_prominence : float
        Smallest 1 - min/max of the coarse criterion samples that counts as a peak (0..1).
    peak_model : {'lorentzian', 'gaussian'}
        See :func:`vsrlib.observer.cues.focus_peak.fit_peak`.

    Returns
    -------
    FocusResult
        On success the focus motor is left at the best integer step; with no peak it is
        returned to where it was. The aperture is restored in every case.

    Raises
    ------
    ValueError
        Bad side, a window off the image or smaller than 8 px, bad options, or a zoom the
        calibration does not cover (:class:`~vsrlib.observer.cues.calibration.CalibrationError`).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.3 (coarse-to-fine search in a 48 x 48 centre
       window) and Section 2.3 (the lens law).
    """
    check_side(side)
    window = _check_focus_window(window)
    name, crit = resolve_criterion(criterion)
    if not isinstance(calibration, LensCalibration):
        raise TypeError(f"calibration must be a LensCalibration, got {type(calibration).__name__}")
    _check_search_options(max_frames=max_frames, coarse_samples=coarse_samples, tolerance=tolerance,
                          min_prominence=min_prominence, bracket_f_number=bracket_f_number, peak_model=peak_model)
    state = device.state
    search = _Search(device, side, window, name, crit, calibration.at(state.zoom), working=_f_steps(state.f_number),
                     limit=None if bracket_f_number is None else _f_steps(bracket_f_number),
                     start_step=state.focus(side), spacing=FOCUS_STEPS / (coarse_samples - 1), max_frames=max_frames)

    # level 0: coarse, over the whole range, stopped down so that the peak is seen
    bracket = _bracket_f_number(search.calibration, search.working, search.spacing, search.limit)
    coarse = np.unique(np.round(np.linspace(0, FOCUS_STEPS, coarse_samples)).astype(int))
    values = _grab_level(search, coarse, bracket)
    confidence = prominence(values)
    if search.snr < MIN_TEXTURE_SNR or not confidence >= min_prominence:
        return _finish(search, False)  # nothing to focus on: no texture, or a flat criterion
    # finer levels, narrowing towards the working aperture
    best = _refine(search, _coarse_estimate(search, coarse, values, bracket, peak_model), peak_model=peak_model,
                   tolerance=tolerance)
    if best is None:
        return _finish(search, False)  # no level bracketed the peak within the frame budget
    if not 0.0 <= best.step <= FOCUS_STEPS:
        return _finish(search, False)  # the peak lies past an end of the focus range
    return _finish(search, True, best.step, confidence)
