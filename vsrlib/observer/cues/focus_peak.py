"""The focus criterion's peak: its sub-step vertex, and its width from the lens law.

Peak model. For a texture whose power falls as 1/frequency**2 (equal energy per octave,
as our textures and many natural surfaces have), the gradient energy after a blur of
diameter c falls as about 1 / (1 + (c / c0)**2), and c is proportional to the step's
distance from the peak (Section 2.3: c = D |s - v| / v with s linear in the step). The
criterion against step is then a Lorentzian, whose reciprocal is a parabola: the sub-step
peak is the vertex of a weighted least-squares parabola through 1 / criterion
(``model="lorentzian"``). The log-parabola (Gaussian) vertex is available as
``model="gaussian"``; on our images it is biased towards the nearer sample because the
peak is cusp-like rather than Gaussian.

Peak width. The criterion falls to about half its peak when the blur reaches
:data:`CORE_BLUR_PX`; :func:`blur_px_per_step` predicts, from the observer's calibration
and the aperture, how many focus steps that is.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 2.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsrlib.common.optics import PIXEL_PITCH_M
from vsrlib.observer.cues.calibration import FocusCalibration

__all__ = ["PeakFit", "NO_PEAK", "fit_peak", "fit_peak_near", "prominence", "blur_px_per_step", "CORE_BLUR_PX"]

CORE_BLUR_PX = 2.0
"""Blur diameter (px) at about half the peak criterion: the half-width of the peak core."""


@dataclass(frozen=True)
class PeakFit:
    """A sub-step criterion peak: vertex ``step``, ``height`` there, ``half_width`` at half
    height (steps), the ``model`` that fitted it, and ``ok`` (the fit has a maximum)."""

    step: float
    height: float
    half_width: float
    ok: bool
    model: str


NO_PEAK = PeakFit(float("nan"), float("nan"), float("nan"), False, "")
"""The answer when samples show no maximum (``ok`` False, numbers NaN)."""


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
        return NO_PEAK
    x0 = x[np.argmax(y)]
    scale = max(float(np.ptp(x)), 1.0)
    t = (x - x0) / scale
    A = np.column_stack([t * t, t, np.ones_like(t)])
    if model == "lorentzian":
        # minimise sum (y * q(t) - 1)**2 with q ~ 1 / y: relative residuals of the reciprocal
        (a, b, c), *_ = np.linalg.lstsq(A * y[:, None], np.ones_like(y), rcond=None)
        if not a > 0:
            return NO_PEAK
        qv = c - b * b / (4 * a)
        if not qv > 0:
            return NO_PEAK
        return PeakFit(float(x0 - b / (2 * a) * scale), float(1.0 / qv), float(math.sqrt(qv / a) * scale),
                       True, model)
    w = y / y.max()
    (a, b, c), *_ = np.linalg.lstsq(A * w[:, None], np.log(y) * w, rcond=None)
    if not a < 0:
        return NO_PEAK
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


def fit_peak_near(steps: np.ndarray, values: np.ndarray, *, model: str, core: float) -> PeakFit:
    """Sub-step peak from the samples around the largest one.

    Uses the largest sample, its neighbours in step order, and any other sample within
    ``core`` steps of it that is at least a quarter of the largest value. When ``model``
    finds no maximum (the peak is sharper or flatter than it assumes) the other model is
    tried on the same samples.

    Parameters
    ----------
    steps : (n,) array_like
        Focus steps of the samples, in any order.
    values : (n,) array_like
        Criterion values at those steps.
    model : {'lorentzian', 'gaussian'}
        Tried first (see :func:`fit_peak`).
    core : float
        Half-width (steps) round the largest sample within which further samples are used.

    Returns
    -------
    PeakFit
        :data:`NO_PEAK` with fewer than 3 samples or when neither model has a maximum.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.3.
    """
    order = np.argsort(steps)
    s, v = np.asarray(steps, float)[order], np.asarray(values, float)[order]
    if s.size < 3:
        return NO_PEAK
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


def prominence(values) -> float:
    """How much criterion samples vary: 1 - min / max (0..1; 0 when the largest is not positive).

    Parameters
    ----------
    values : (n,) array_like
        Criterion values over a sweep or a coarse level.

    Returns
    -------
    float
        Near 1 for a clear peak over defocused tails, near 0 for a flat criterion.
    """
    v = np.asarray(values)
    vmax = float(v.max())
    return 1.0 - float(v.min()) / vmax if vmax > 0 else 0.0
