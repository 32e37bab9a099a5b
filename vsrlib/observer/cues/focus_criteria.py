"""Focus criteria: how sharp a window is, and whether it shows anything to focus on.

A scene point is in focus when the lens law holds; away from it the image is blurred, a
low-pass filter, so "measures of high-frequency content can therefore be used to develop
a criterion function which assumes its optimum value when the image blur is minimized"
(Section 2.3). Every criterion here maps a grey window (h, w) to a float, larger is
sharper: the paper's own gradient norm (Section 4.2.2), Horn's normalised high-frequency
energy, and the families of Ligthart and Groen that the paper lists. :data:`CRITERIA`
names them; :func:`resolve_criterion` turns a name (or a callable) into the function.

No texture, no depth: :func:`texture_snr` compares a window's grey-level variance with its
noise variance (Immerkaer's estimate, from the image itself), so a search can refuse a
window with nothing on it (:data:`MIN_TEXTURE_SNR`).

This module is observer code: it sees only the 8-bit windows a head device grabs.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3 and 4.2.2.
.. [2] B. K. P. Horn, "Focusing", MIT AI Memo 160, 1968 (normalised high-frequency
   energy of a Fourier transform).
.. [3] G. Ligthart and F. C. A. Groen, "A comparison of different autofocus algorithms",
   Proc. 6th Int. Conf. Pattern Recognition, 1982 (variance, signal power, threshold
   pixel count, squared gradient, Laplacian families).
.. [4] E. Krotkov, "Focusing", IJCV 1 (1987) 223-237 (Tenengrad).
.. [5] J. Immerkaer, "Fast noise variance estimation", CVIU 64 (1996) 300-302.
"""

from __future__ import annotations

import math
from typing import Callable

import cv2
import numpy as np

__all__ = [
    "CRITERIA", "tenengrad", "fft_high_frequency", "variance", "signal_power", "threshold_count",
    "squared_gradient_1d", "laplacian_energy", "resolve_criterion", "MIN_WINDOW_PX", "MIN_TEXTURE_SNR",
    "IMMERKAER_MASK", "noise_sigma_estimate", "texture_snr",
]

MIN_WINDOW_PX = 8
"""Smallest window side (px) a criterion accepts: the filters need an interior."""
MIN_TEXTURE_SNR = 4.0
"""A window counts as textured when its grey-level variance reaches 4 x its noise variance
in at least one frame of the coarse level (signal standard deviation >= sqrt(3) x noise)."""
_THRESHOLD_CONTRAST = 0.1
"""threshold_count counts pixels deviating from the window mean by more than 10 % of it."""
_HORN_CUTOFF = 0.25
"""fft_high_frequency: energy above 0.25 cycles/px (the upper half of the band)."""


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


def resolve_criterion(criterion) -> tuple[str, Callable]:
    """The name and function of a focus criterion.

    Parameters
    ----------
    criterion : str or callable
        A name from :data:`CRITERIA`, or a function window (h, w) -> float (its
        ``__name__`` names it, ``'custom'`` without one).

    Returns
    -------
    (str, callable)

    Raises
    ------
    ValueError
        ``criterion`` is neither a known name nor callable.
    """
    if callable(criterion):
        return getattr(criterion, "__name__", "custom"), criterion
    if not isinstance(criterion, str) or criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {sorted(CRITERIA)} or a callable, got {criterion!r}")
    return criterion, CRITERIA[criterion]


IMMERKAER_MASK = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])
"""Immerkaer's 3 x 3 noise mask: the difference of two Laplacians (:func:`noise_sigma_estimate`)."""


def noise_sigma_estimate(window) -> float:
    """Immerkaer's estimate of the image noise standard deviation (grey levels).

    The 3 x 3 mask is the difference of two Laplacians, blind to locally planar grey
    levels, so a smooth (e.g. defocused) image gives the sensor noise alone.

    References
    ----------
    .. [1] J. Immerkaer, "Fast noise variance estimation", CVIU 64 (1996) 300-302.
    """
    g = _as_window(window)
    r = cv2.filter2D(g, cv2.CV_64F, IMMERKAER_MASK)[1:-1, 1:-1]
    return float(math.sqrt(math.pi / 2.0) * np.mean(np.abs(r)) / 6.0)


def texture_snr(window) -> float:
    """Grey-level variance of a window over its estimated noise variance (>= 0).

    About 1 for a window showing no surface detail (sensor noise only), large for
    texture. Used to refuse a focus depth where there is nothing to focus on.
    """
    g = _as_window(window)
    noise = max(noise_sigma_estimate(g), 0.5)  # 8-bit rounding alone is ~0.3 grey levels
    return float(np.var(g) / noise ** 2)
