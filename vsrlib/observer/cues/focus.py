"""Depth from focus: criterion functions, coarse-to-fine focus search, the focus grid.

The paper's focus cue (Sections 2.3, 5 and 6.3): vary the focus motor until a sharpness
criterion over an image window is largest; the lens law, through the observer's own
calibration (Section 6.1, :mod:`vsrlib.observer.cues.calibration`), turns the best step into the
distance along the optical axis. Three uses, three functions:

* :func:`search_focus`: the depth of the scene point at the image centre (fixation,
  Section 5 step 2): "a search is made for the setting which causes a maximum in the
  criterion function for a small (48 x 48) window in the image center. Several levels of
  search are used, beginning with a very coarse search in which a few focus settings are
  equally spaced over the entire focus range, and narrowing the search space until
  acceptable depth accuracy is reached" (Section 6.3).
* :func:`focus_grid`: "a 10 x 10 grid of coarse depth estimates is derived from focus"
  (Section 6.3, step 3): one sweep of full frames serves every cell.
* :func:`calibrate_focus`: the best step at known target distances, and the least-squares
  lens-law fit (Section 6.1).

This module is observer code: it sees only the 8-bit windows a
:class:`~vsrlib.world.render.HeadDevice` grabs and the motor positions it commands.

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
:data:`CORE_BLUR_PX` of predicted blur and is then measured from the fitted peaks), so
the levels narrow from f/16 towards the working aperture, where the last ones run. A
level that does not bracket the peak (its vertex outside its outer samples) moves
towards it at the same scale. The search stops when two successive working-aperture
estimates agree to within the depth ``tolerance``, or when the next level would exceed
the frame budget; the answer is the latest level that bracketed the peak. Every frame,
at every aperture, counts.

No texture, no depth: a window whose grey-level variance never reaches
:data:`MIN_TEXTURE_SNR` times its noise variance (estimated from the image itself), or
whose coarse criterion samples vary by less than ``min_prominence``, has no peak.

Peak model. For a texture whose power falls as 1/frequency**2 (equal energy per octave,
as our textures and many natural surfaces have), the gradient energy after a blur of
diameter c falls as about 1 / (1 + (c / c0)**2), and c is proportional to the step's
distance from the peak (Section 2.3: c = D |s - v| / v with s linear in the step). The
criterion against step is then a Lorentzian, whose reciprocal is a parabola: the sub-step
peak is the vertex of a weighted least-squares parabola through 1 / criterion
(``peak_model="lorentzian"``). The log-parabola (Gaussian) vertex is available as
``peak_model="gaussian"``; on our images it is biased towards the nearer sample
because the peak is cusp-like rather than Gaussian.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3, 4.2.2, 5 and 6.3.
.. [2] B. K. P. Horn, "Focusing", MIT AI Memo 160, 1968 (normalised high-frequency
   energy of a Fourier transform).
.. [3] G. Ligthart and F. C. A. Groen, "A comparison of different autofocus algorithms",
   Proc. 6th Int. Conf. Pattern Recognition, 1982 (variance, signal power, threshold
   pixel count, squared gradient, Laplacian families).
.. [4] E. Krotkov, "Focusing", IJCV 1 (1987) 223-237 (Tenengrad, Fibonacci search).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

from vsrlib.observer.cues.calibration import (CalibrationError, FocusCalibration, LensCalibration, fit_focus_model,  # noqa: F401
                          zoom_key)
from vsrlib.common.validate import check_side
from vsrlib.common.head import F_NUMBER_MAX, F_NUMBER_MIN, F_NUMBER_STEP, FOCUS_STEPS, SIDES
from vsrlib.common.optics import PIXEL_PITCH_M, SENSOR_PX, centre_window, check_window

__all__ = [
    "CRITERIA", "tenengrad", "fft_high_frequency", "variance", "signal_power", "threshold_count",
    "squared_gradient_1d", "laplacian_energy", "FocusResult", "search_focus", "FocusGrid", "focus_grid",
    "sweep_criteria", "fit_peak", "PeakFit", "blur_px_per_step", "calibrate_focus", "FocusCalibration",
    "LensCalibration", "CalibrationError", "fit_focus_model", "grid_windows", "default_grid_steps",
    "CORE_BLUR_PX", "BRACKET_BLUR_PX", "MIN_WINDOW_PX", "MIN_TEXTURE_SNR", "noise_sigma_estimate",
    "texture_snr",
]

MIN_WINDOW_PX = 8
"""Smallest window side (px) a criterion accepts: the filters need an interior."""
CORE_BLUR_PX = 2.0
"""Blur diameter (px) at about half the peak criterion: the half-width of the peak core."""
BRACKET_BLUR_PX = 15.0
"""Blur change (px) one coarse spacing may span so that the coarse level still sees the peak."""
MIN_TEXTURE_SNR = 4.0
"""A window counts as textured when its grey-level variance reaches 4 x its noise variance
in at least one frame of the coarse level (signal standard deviation >= sqrt(3) x noise)."""
_THRESHOLD_CONTRAST = 0.1
"""threshold_count counts pixels deviating from the window mean by more than 10 % of it."""
_HORN_CUTOFF = 0.25
"""fft_high_frequency: energy above 0.25 cycles/px (the upper half of the band)."""
_FLOOR_FRACTION = 0.9
"""Fraction of the smallest coarse sample taken off as noise floor before the coarse fit."""
_COARSE_UNCERTAINTY = 1.0 / 8.0
"""Assumed error of the coarse peak, as a fraction of the coarse spacing."""
_SEEN_FRACTION = 0.1
"""A coarse neighbour below 10 % of the top sample (floor removed) does not see the peak."""
_LEVEL_SHRINK = 0.25
"""Assumed error after a level that brackets the peak, as a fraction of its spacing."""


# ----------------------------------------------------------------------- criteria
def _as_window(window) -> np.ndarray:
    a = np.asarray(window)
    if a.ndim != 2:
        raise ValueError(f"a focus criterion needs a 2-D grey window (height, width), got shape {a.shape}")
    if min(a.shape) < MIN_WINDOW_PX:
        raise ValueError(f"a focus criterion needs a window of at least {MIN_WINDOW_PX} x {MIN_WINDOW_PX} px, "
                         f"got {a.shape[0]} x {a.shape[1]}")
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise TypeError(f"a focus criterion needs a numeric window, got dtype {a.dtype}")
    return a.astype(np.float64)


def tenengrad(window) -> float:
    """Gradient norm (Tenengrad): mean squared Sobel gradient magnitude over the window interior.

    The paper's own criterion: "we use the gradient norm instead of the Laplacian to
    measure image sharpness" (Section 4.2.2); Tenenbaum's form as used by Krotkov (1987),
    without a threshold.

    Parameters
    ----------
    window : (h, w) array_like, uint8 or float
        Grey levels.

    Returns
    -------
    float
        mean(gx**2 + gy**2) (grey levels squared); larger is sharper.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 4.2.2. .. [2] Krotkov, IJCV 1987.
    """
    g = _as_window(window)
    gx = cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=3)[1:-1, 1:-1]
    gy = cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=3)[1:-1, 1:-1]
    return float(np.mean(gx * gx + gy * gy))


def fft_high_frequency(window) -> float:
    """Horn's criterion: high-frequency energy of 1-D Fourier transforms, normalised by the total.

    Each row, less its mean, is Hann-windowed (so the window's edges add no spurious high
    frequencies) and transformed; the energy above 0.25 cycles/px, summed over rows, is
    divided by the total energy including the mean (DC) term, which makes it independent
    of brightness.

    Parameters
    ----------
    window : (h, w) array_like

    Returns
    -------
    float
        Fraction of energy above the cutoff; larger is sharper.

    References
    ----------
    .. [1] Horn, "Focusing", MIT AI Memo 160, 1968, cited in Abbott & Ahuja, Section 2.3.
    """
    g = _as_window(window)
    w = g.shape[1]
    hann = np.hanning(w)[None, :]
    ac = np.abs(np.fft.rfft((g - g.mean(axis=1, keepdims=True)) * hann, axis=1)) ** 2
    total = float((np.abs(np.fft.rfft(g * hann, axis=1)) ** 2).sum())
    high = float(ac[:, np.fft.rfftfreq(w) >= _HORN_CUTOFF].sum())
    return high / total if total > 0 else 0.0


def variance(window) -> float:
    """Grey-level variance (Ligthart & Groen's statistics family), grey levels squared.

    References
    ----------
    .. [1] Ligthart & Groen 1982, cited in Abbott & Ahuja, Section 2.3.
    """
    return float(np.var(_as_window(window)))


def signal_power(window) -> float:
    """Signal power above a threshold: mean of (g - t)**2 over pixels brighter than t.

    Ligthart & Groen's "signal power" sums squared grey levels above a threshold that
    removes the background; here the threshold t is the window mean, so a uniform
    window has zero power and the criterion does not depend on brightness offsets.

    References
    ----------
    .. [1] Ligthart & Groen 1982, cited in Abbott & Ahuja, Section 2.3.
    """
    g = _as_window(window)
    d = np.maximum(g - g.mean(), 0.0)
    return float(np.mean(d * d))


def threshold_count(window) -> float:
    """Thresholded pixel count: the fraction of pixels deviating from the window mean by
    more than 10 % of it. Defocus pulls grey levels towards the mean, so the count falls.

    References
    ----------
    .. [1] Ligthart & Groen 1982, cited in Abbott & Ahuja, Section 2.3.
    """
    g = _as_window(window)
    m = g.mean()
    return float(np.mean(np.abs(g - m) > _THRESHOLD_CONTRAST * m))


def squared_gradient_1d(window) -> float:
    """Sum of squared 1-D gradient: mean of squared differences of horizontal neighbours.

    References
    ----------
    .. [1] Ligthart & Groen 1982, cited in Abbott & Ahuja, Section 2.3.
    """
    g = _as_window(window)
    d = np.diff(g, axis=1)
    return float(np.mean(d * d))


def laplacian_energy(window) -> float:
    """Energy of the Laplacian: mean squared 4-neighbour Laplacian over the window interior.

    The accommodation term of Sperling's model that the paper replaced by the gradient
    norm (Section 4.2.2).

    References
    ----------
    .. [1] Ligthart & Groen 1982; Abbott & Ahuja, Section 4.2.2.
    """
    g = _as_window(window)
    lap = cv2.Laplacian(g, cv2.CV_64F, ksize=1)[1:-1, 1:-1]
    return float(np.mean(lap * lap))


CRITERIA: dict[str, Callable[[np.ndarray], float]] = {
    "tenengrad": tenengrad,
    "fft_high_frequency": fft_high_frequency,
    "variance": variance,
    "signal_power": signal_power,
    "threshold_count": threshold_count,
    "squared_gradient_1d": squared_gradient_1d,
    "laplacian_energy": laplacian_energy,
}
"""Focus criteria by name: criterion(window (h, w)) -> float, larger is sharper."""


def _criterion(criterion) -> tuple[str, Callable]:
    if callable(criterion):
        return getattr(criterion, "__name__", "custom"), criterion
    if not isinstance(criterion, str) or criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {sorted(CRITERIA)} or a callable, got {criterion!r}")
    return criterion, CRITERIA[criterion]


_IMMERKAER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])


def noise_sigma_estimate(window) -> float:
    """Immerkaer's estimate of the image noise standard deviation (grey levels).

    The 3 x 3 mask is the difference of two Laplacians, blind to locally planar grey
    levels, so a smooth (e.g. defocused) image gives the sensor noise alone.

    References
    ----------
    .. [1] J. Immerkaer, "Fast noise variance estimation", CVIU 64 (1996) 300-302.
    """
    g = _as_window(window)
    r = cv2.filter2D(g, cv2.CV_64F, _IMMERKAER)[1:-1, 1:-1]
    return float(math.sqrt(math.pi / 2.0) * np.mean(np.abs(r)) / 6.0)


def texture_snr(window) -> float:
    """Grey-level variance of a window over its estimated noise variance (>= 0).

    About 1 for a window showing no surface detail (sensor noise only), large for
    texture. Used to refuse a focus depth where there is nothing to focus on.
    """
    g = _as_window(window)
    noise = max(noise_sigma_estimate(g), 0.5)  # 8-bit rounding alone is ~0.3 grey levels
    return float(np.var(g) / noise ** 2)


# ---------------------------------------------------------------------- peak fits
@dataclass(frozen=True)
class PeakFit:
    """A sub-step criterion peak: vertex ``step``, ``height`` there, ``half_width`` at half
    height (steps), the ``model`` that fitted it, and ``ok`` (the fit has a maximum)."""

    step: float
    height: float
    half_width: float
    ok: bool
    model: str


_NO_PEAK = PeakFit(float("nan"), float("nan"), float("nan"), False, "")


def fit_peak(steps, values, *, model: str = "lorentzian") -> PeakFit:
    """Sub-step peak of criterion samples by a weighted least-squares parabola.

    Parameters
    ----------
    steps : (n,) array_like
        Focus steps of the samples (at least 3 distinct).
    values : (n,) array_like
        Criterion values; only positive ones are used.
    model : {'lorentzian', 'gaussian'}
        'lorentzian' fits a parabola to 1 / value, i.e. value = H / (1 + ((n - n0) / w)**2);
        'gaussian' fits a parabola to log(value). Both weight the samples by value, so each
        residual is relative and the samples near the top count most.

    Returns
    -------
    PeakFit
        ``ok`` is False (and the numbers NaN) when the fitted curve has no maximum.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.3 (blur grows linearly with the lens's
       distance from the in-focus position, so the criterion is symmetric about it).
    """
    if model not in ("lorentzian", "gaussian"):
        raise ValueError(f"peak model must be 'lorentzian' or 'gaussian', got {model!r}")
    x = np.asarray(steps, float).ravel()
    y = np.asarray(values, float).ravel()
    keep = np.isfinite(x) & np.isfinite(y) & (y > 0)
    x, y = x[keep], y[keep]
    if np.unique(x).size < 3:
        return _NO_PEAK
    x0 = x[np.argmax(y)]
    scale = max(float(np.ptp(x)), 1.0)
    t = (x - x0) / scale
    A = np.column_stack([t * t, t, np.ones_like(t)])
    if model == "lorentzian":
        # minimise sum (y * q(t) - 1)**2 with q ~ 1 / y: relative residuals of the reciprocal
        (a, b, c), *_ = np.linalg.lstsq(A * y[:, None], np.ones_like(y), rcond=None)
        if not a > 0:
            return _NO_PEAK
        qv = c - b * b / (4 * a)
        if not qv > 0:
            return _NO_PEAK
        return PeakFit(float(x0 - b / (2 * a) * scale), float(1.0 / qv), float(math.sqrt(qv / a) * scale),
                       True, model)
    w = y / y.max()
    (a, b, c), *_ = np.linalg.lstsq(A * w[:, None], np.log(y) * w, rcond=None)
    if not a < 0:
        return _NO_PEAK
    return PeakFit(float(x0 - b / (2 * a) * scale), float(np.exp(c - b * b / (4 * a))),
                   float(math.sqrt(math.log(2.0) / -a) * scale), True, model)


def blur_px_per_step(calibration: FocusCalibration, f_number: float) -> float:
    """Predicted blur-diameter change (px) per focus step at the calibration's zoom and an aperture.

    From the lens law (Section 2.3): c = D |s - v| / v with D = f / N, and one step moves s
    by (f / f_ref)**2 * gain, so dc/dstep = (f / N) (f / f_ref)**2 gain / v / pitch, v ~ f.
    """
    f = calibration.zoom_m
    k = (f / calibration.reference_focal_length_m) ** 2
    return (f / float(f_number)) * k * calibration.gain_m_per_step / f / PIXEL_PITCH_M


# ----------------------------------------------------------------------- sweeping
def _check_steps(steps, name="steps") -> np.ndarray:
    try:
        arr = np.asarray(steps)
    except Exception:  # pragma: no cover - exotic input
        raise TypeError(f"{name} must be a sequence of integer focus steps, got {steps!r}") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence of focus steps, got {steps!r}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.issubdtype(arr.dtype, np.floating) or np.any(arr != np.round(arr)):
            raise TypeError(f"{name} must be integer focus steps, got {steps!r}")
    arr = arr.astype(np.int64)
    if arr.min() < 0 or arr.max() > FOCUS_STEPS:
        raise ValueError(f"{name} must lie in 0..{FOCUS_STEPS}, got {arr.min()}..{arr.max()}")
    return arr


def _check_window(window) -> tuple:
    r, c, h, w = check_window(window)
    if min(h, w) < MIN_WINDOW_PX:
        raise ValueError(f"focus window {(r, c, h, w)} is too small: height and width must be at least "
                         f"{MIN_WINDOW_PX} px")
    return (r, c, h, w)


def _move_focus(device, side: str, step: int) -> None:
    device.move(**{f"focus_{side}": int(step)})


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
    steps = _check_steps(steps)
    window = _check_window(centre_window(48) if window is None else window)
    names = list(CRITERIA) if criteria is None else list(criteria)
    funcs = [(_criterion(n)[1]) for n in names]
    start = device.state.focus(side)
    out = {n: np.empty(steps.size) for n in names}
    for i, s in enumerate(steps):
        _move_focus(device, side, s)
        img = device.grab(side, window)
        for n, fn in zip(names, funcs):
            out[n][i] = fn(img)
    _move_focus(device, side, start)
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


def _peak_near(steps: np.ndarray, values: np.ndarray, *, model: str, core: float) -> PeakFit:
    """Sub-step peak from the samples around the largest one.

    Uses the largest sample, its neighbours in step order, and any other sample within
    ``core`` steps of it that is at least a quarter of the largest value. When ``model``
    finds no maximum (the peak is sharper or flatter than it assumes) the other model is
    tried on the same samples.
    """
    order = np.argsort(steps)
    s, v = np.asarray(steps, float)[order], np.asarray(values, float)[order]
    if s.size < 3:
        return _NO_PEAK
    i = int(np.argmax(v))
    lo, hi = max(i - 1, 0), min(i + 1, s.size - 1)
    if hi - lo < 2:  # the largest sample is at an end: take the two next to it
        lo, hi = (0, 2) if i == 0 else (s.size - 3, s.size - 1)
    use = np.zeros(s.size, bool)
    use[lo:hi + 1] = True
    use |= (np.abs(s - s[i]) <= core) & (v >= 0.25 * v[i])
    fit = fit_peak(s[use], v[use], model=model)
    if not fit.ok:
        fit = fit_peak(s[use], v[use], model="gaussian" if model == "lorentzian" else "lorentzian")
    return fit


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
        A name from :data:`CRITERIA` (default the paper's gradient norm) or a function.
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
        See :func:`fit_peak`.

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
    window = _check_window(centre_window(48) if window is None else window)
    name, crit = _criterion(criterion)
    if not isinstance(calibration, LensCalibration):
        raise TypeError(f"calibration must be a LensCalibration, got {type(calibration).__name__}")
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

    state0 = device.state
    cal = calibration.at(state0.zoom)
    working = _f_steps(state0.f_number)
    start_step = state0.focus(side)
    coarse = np.unique(np.round(np.linspace(0, FOCUS_STEPS, coarse_samples)).astype(int))
    spacing = FOCUS_STEPS / (coarse_samples - 1)
    limit = None if bracket_f_number is None else _f_steps(bracket_f_number)
    bracket = _bracket_f_number(cal, working, spacing, limit)

    samples: list[tuple[int, float]] = []
    levels: list[list[int]] = []
    f_numbers: list[float] = []
    by_aperture: dict[int, dict[int, float]] = {}
    snr = [0.0]

    def grab(step: int, f_steps: int) -> float:
        if _f_steps(device.state.f_number) != f_steps:
            device.move(f_number=f_steps * F_NUMBER_STEP)
        _move_focus(device, side, step)
        image = device.grab(side, window)
        value = float(crit(image))
        snr[0] = max(snr[0], texture_snr(image))
        samples.append((int(step), value))
        by_aperture.setdefault(f_steps, {})[int(step)] = value
        return value

    def finish(found, step=float("nan"), confidence=0.0) -> FocusResult:
        if _f_steps(device.state.f_number) != working:
            device.move(f_number=working * F_NUMBER_STEP)
        _move_focus(device, side, int(round(step)) if found else start_step)
        depth = cal.distance(step) if found else float("nan")
        return FocusResult(found=bool(found), step=float(step) if found else float("nan"),
                           depth_m=float(depth), confidence=float(confidence) if found else 0.0,
                           frames=len(samples), samples=samples, levels=levels, f_numbers=f_numbers,
                           criterion=name, window=window)

    def samples_at(f_steps):
        seen = by_aperture.get(f_steps, {})
        st = np.array(sorted(seen), dtype=float)
        return st, np.array([seen[s] for s in sorted(seen)], dtype=float)

    # level 0: coarse, over the whole range, stopped down so that the peak is seen
    values0 = np.array([grab(int(s), bracket) for s in coarse])
    levels.append([int(s) for s in coarse])
    f_numbers.append(bracket * F_NUMBER_STEP)
    vmax = float(values0.max())
    prominence = 1.0 - float(values0.min()) / vmax if vmax > 0 else 0.0
    if snr[0] < MIN_TEXTURE_SNR or not prominence >= min_prominence:
        return finish(False)  # nothing to focus on: no texture, or a flat criterion
    # the peak's half-width grows in proportion to the f-number; start from the datasheet
    # prediction and replace it by what each bracketing level measures
    prior = _core_steps(cal, working) / working
    width_per_f = prior
    # far from focus the criterion is mostly sensor noise: take most of that floor off
    # before fitting, so that the few coarse samples see the peak's own shape
    lifted = values0 - _FLOOR_FRACTION * values0.min()
    i_max = int(np.argmax(values0))
    lo, hi = coarse[max(i_max - 1, 0)], coarse[min(i_max + 1, coarse.size - 1)]
    neighbours = [lifted[j] for j in (i_max - 1, i_max + 1) if 0 <= j < coarse.size]
    if max(neighbours) < _SEEN_FRACTION * lifted[i_max]:
        # only one coarse sample sees the peak: it lies within half a spacing of it
        estimate, uncertainty = float(coarse[i_max]), spacing / 2.0
    else:
        fit0 = _peak_near(coarse, lifted, model=peak_model, core=width_per_f * bracket)
        estimate = float(np.clip(fit0.step, lo, hi)) if fit0.ok else float(coarse[i_max])
        uncertainty = spacing * _COARSE_UNCERTAINTY

    # finer levels: each at the aperture whose peak core matches the current uncertainty,
    # three steps one core half-width apart centred on the current estimate
    best = None  # (aperture, PeakFit) of the latest level that bracketed the peak
    previous = None
    while True:
        f_steps = _aperture_for(uncertainty / width_per_f, working, limit)
        half_width = float(np.clip(width_per_f * f_steps, 1.0, spacing / 2.0))
        h = int(round(half_width))
        centre = int(np.clip(round(estimate), h, FOCUS_STEPS - h))  # keep all three inside the range
        wanted = {centre - h, centre, centre + h}
        new = sorted(wanted - set(by_aperture.get(f_steps, {})))
        if not new or len(samples) + len(new) > max_frames:
            break
        for s in new:
            grab(s, f_steps)
        levels.append(new)
        f_numbers.append(f_steps * F_NUMBER_STEP)
        steps_a, vals_a = samples_at(f_steps)
        fit = _peak_near(steps_a, vals_a, model=peak_model, core=2.0 * half_width)
        # bracketed: the vertex lies between this level's outer samples (not extrapolated)
        if not (fit.ok and min(wanted) <= fit.step <= max(wanted)):
            # this level does not bracket the peak: move towards it at the same scale
            top = float(steps_a[np.argmax(vals_a)])
            estimate = float(np.clip(fit.step, min(wanted) - 2 * half_width, max(wanted) + 2 * half_width)) \
                if fit.ok else top
            uncertainty = max(uncertainty, half_width)
            previous = None
            continue
        best = (f_steps, fit)
        estimate = float(np.clip(fit.step, 0.0, FOCUS_STEPS))
        if math.isfinite(fit.half_width):
            width_per_f = float(np.clip(fit.half_width / f_steps, prior / 4, prior * 4))
        uncertainty = max(half_width * _LEVEL_SHRINK, 0.5)
        if f_steps == working:
            if previous is not None:
                d_now, d_prev = cal.distance(estimate), cal.distance(previous)
                if math.isfinite(d_now) and abs(d_now - d_prev) <= tolerance * d_now:
                    break
            previous = estimate

    if best is None:
        return finish(False)  # no level bracketed the peak within the frame budget
    f_steps, fit = best
    if not 0.0 <= fit.step <= FOCUS_STEPS:
        return finish(False)  # the peak lies past an end of the focus range
    return finish(True, fit.step, prominence)


# ---------------------------------------------------------------------- focus grid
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


def grid_windows(grid=(10, 10), size: int = SENSOR_PX) -> list[tuple]:
    """Cells (row, col, height, width) of an n x m grid tiling a ``size`` x ``size`` frame, row-major."""
    try:
        n, m = grid
    except (TypeError, ValueError):
        raise ValueError(f"grid must be (rows, cols), got {grid!r}") from None
    if any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) for v in (n, m)):
        raise ValueError(f"grid (rows, cols) must be integers, got {grid!r}")
    if not (1 <= n <= size // MIN_WINDOW_PX and 1 <= m <= size // MIN_WINDOW_PX):
        raise ValueError(f"grid {grid!r} must have 1..{size // MIN_WINDOW_PX} rows and columns "
                         f"(cells of at least {MIN_WINDOW_PX} px)")
    re = np.round(np.linspace(0, size, n + 1)).astype(int)
    ce = np.round(np.linspace(0, size, m + 1)).astype(int)
    return [(int(re[i]), int(ce[j]), int(re[i + 1] - re[i]), int(ce[j + 1] - ce[j]))
            for i in range(n) for j in range(m)]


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


def _cell_values(frame, cells, grid, criterion) -> tuple[np.ndarray, np.ndarray]:
    """Criterion and texture SNR of every cell of one frame, each (n, m).

    The same numbers as :func:`tenengrad` and :func:`texture_snr` on each cell's crop
    (their 3 x 3 filters' interior values depend on the crop's pixels alone, so they are
    computed once on the frame and summed per cell by integral images); any other
    criterion is called on each crop.
    """
    g = frame.astype(np.float64)
    n, m = grid
    area = np.array([h * w for _, _, h, w in cells], float)
    interior = np.array([(h - 2) * (w - 2) for _, _, h, w in cells], float)
    mean = _cell_sums(g, cells, 0) / area
    var = np.maximum(_cell_sums(g * g, cells, 0) / area - mean * mean, 0.0)
    noise = math.sqrt(math.pi / 2.0) * _cell_sums(np.abs(cv2.filter2D(g, cv2.CV_64F, _IMMERKAER)), cells, 1) \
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
               criterion="tenengrad", min_prominence: float = 0.2, peak_model: str = "lorentzian") -> FocusGrid:
    """Focus depth for every cell of an n x m grid, from one sweep of full frames.

    At each focus step of the sweep one full frame is grabbed; every cell's criterion is
    computed on its crop, and each cell's sub-step peak is fitted around its largest
    sample (:func:`fit_peak`). Works at any head state; at 17.5 mm the depth of field is
    deep and the grid is coarse, as the paper says ("These estimates need only to be
    accurate enough for stereo to receive appropriate search windows", Section 5 step 3).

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

    Returns
    -------
    FocusGrid
        The focus motor is returned to where it was.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 5 step 3 and Section 6.3 (10 x 10 grid).
    """
    check_side(side)
    name, crit = _criterion(criterion)
    if not isinstance(calibration, LensCalibration):
        raise TypeError(f"calibration must be a LensCalibration, got {type(calibration).__name__}")
    cells = grid_windows(grid)
    n, m = grid
    state0 = device.state
    cal = calibration.at(state0.zoom)
    if steps is None:
        steps = default_grid_steps(cal, state0.f_number)
    steps = np.unique(_check_steps(steps))
    if steps.size < 3:
        raise ValueError(f"a focus grid sweep needs at least 3 distinct steps, got {steps.tolist()}")
    start = state0.focus(side)
    values = np.empty((steps.size, n, m))
    snr = np.zeros((n, m))
    for k, s in enumerate(steps):
        _move_focus(device, side, s)
        frame = device.grab(side)
        values[k], frame_snr = _cell_values(frame, cells, (n, m), crit)
        np.maximum(snr, frame_snr, out=snr)
    _move_focus(device, side, start)

    spacing = float(np.median(np.diff(steps)))
    core = max(CORE_BLUR_PX / blur_px_per_step(cal, state0.f_number), spacing)
    peak = np.full((n, m), np.nan)
    conf = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            v = values[:, i, j]
            vmax = v.max()
            prom = 1.0 - v.min() / vmax if vmax > 0 else 0.0
            if snr[i, j] < MIN_TEXTURE_SNR or not prom >= min_prominence:
                continue  # nothing to focus on in this cell
            fit = _peak_near(steps, v, model=peak_model, core=core)
            if not fit.ok:
                continue
            step = float(np.clip(fit.step, steps[0] - spacing / 2, steps[-1] + spacing / 2))
            if not 0.0 <= step <= FOCUS_STEPS:
                continue
            peak[i, j] = step
            conf[i, j] = prom
    depth = np.where(np.isfinite(peak), cal.distance(np.nan_to_num(peak, nan=0.0)), np.nan)
    return FocusGrid(depth_m=depth, confidence=conf, steps=peak, cell_windows=cells, frames=int(steps.size),
                     grid=(n, m), sweep_steps=steps, values=values, criterion=name)


# --------------------------------------------------------------------- calibration
def calibrate_focus(place_target, distances_m, *, zooms_m=(0.105, 0.0175), side: str = "left",
                    f_number: float = F_NUMBER_MIN, window: int = 48, criterion="tenengrad",
                    cells: int = 3, sweep_samples: int = 13, search_frames: int = 11,
                    progress: Callable | None = None) -> LensCalibration:
    """Calibrate the focus motor: best step at known target distances, least-squares lens law.

    For every zoom and distance, ``place_target(distance_m)`` gives a head looking at a
    textured target at that known distance along the optical axis. The observer knows
    only the datasheet (``device.nominal_focus_motor``): it uses it to run a
    :func:`search_focus` (``search_frames`` frames) that locates the peak, then sweeps
    ``sweep_samples`` steps over +-2 peak half-widths around it, grabbing a window of
    ``cells`` x ``cells`` criterion cells of ``window`` px; the best sub-step is the median
    of the cells' peak fits. :func:`vsrlib.observer.cues.calibration.fit_focus_model` fits the model.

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
    name, crit = _criterion(criterion)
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
    zooms = [float(z) for z in zooms_m]
    if not zooms:
        raise ValueError("zooms_m must name at least one focal length")
    calibrations = []
    for zoom in zooms:
        steps_found, frames = [], 0
        for dist in d:
            device = place_target(float(dist))
            nominal = LensCalibration.nominal((zoom,), motor=device.nominal_focus_motor, side=side)
            device.move(zoom=zoom, f_number=f_number)
            f0 = device.frames_grabbed
            located = search_focus(device, side, nominal, window=centre_window(window), criterion=crit,
                                   max_frames=search_frames)
            cal0 = nominal.at(zoom)
            half = CORE_BLUR_PX / blur_px_per_step(cal0, device.state.f_number)
            centre = located.step if located.found else nominal.at(zoom).step_for(float(dist))
            offsets = np.linspace(-2.0 * half, 2.0 * half, sweep_samples)
            sweep = np.unique(np.clip(np.round(centre + offsets), 0, FOCUS_STEPS).astype(int))
            big = centre_window(window * cells)
            vals = np.empty((sweep.size, cells * cells))
            for k, s in enumerate(sweep):
                _move_focus(device, side, s)
                img = device.grab(side, big)
                for c in range(cells * cells):
                    r0, c0 = (c // cells) * window, (c % cells) * window
                    vals[k, c] = crit(img[r0:r0 + window, c0:c0 + window])
            peaks = []
            for c in range(cells * cells):
                fit = _peak_near(sweep, vals[:, c], model="lorentzian", core=float(np.ptp(sweep)))
                if fit.ok and sweep[0] <= fit.step <= sweep[-1]:
                    peaks.append(fit.step)
            step = float(np.median(peaks)) if peaks else float("nan")
            steps_found.append(step)
            frames += device.frames_grabbed - f0
            if progress is not None:
                progress(zoom, float(dist), step)
        calibrations.append(fit_focus_model(steps_found, d, zoom, nominal=device.nominal_focus_motor,
                                            f_number=round(float(device.state.f_number), 2), criterion=name,
                                            window=int(window), frames=int(frames)))
    return LensCalibration.from_calibrations(calibrations, side=side)
