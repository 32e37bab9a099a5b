"""Each stereo point's uncertainty: the standard deviation of its range, from the images.

A disparity d with standard deviation sigma_d (px,
:func:`vsrlib.observer.cues.matching.precision.disparity_precision`: the gradient energy
and the matching cost of its window) gives a depth Z = f B / d with relative standard
deviation sigma_d / d; the range along the pixel's ray has the same relative deviation.
:func:`range_sigma` is that, per pixel, for a local surface of either pair (the paper's
parallel pair or the rectified verged pair: the disparity is the rectified one).

On the lab scene the deviation tracks the true error (measured on two full-grid patches:
median |error| / sigma 0.79 and 0.85 where 0.67 would be exact, and the median error grows
with sigma, from 0.03 px in its lowest quarter to 0.25 px in its top 5 %); the heavy tail is
the gross matches that no precision model predicts.

References
----------
.. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 4.2.2 (each cue's depth estimate and
   their agreement) and Section 5 step 3.
"""

from __future__ import annotations

import numpy as np

from vsrlib.observer.cues.matching.precision import disparity_precision
from vsrlib.observer.estimate.stereo import REFINE_WINDOW_PX, LocalSurface

__all__ = ["range_sigma"]


def range_sigma(local_surface: LocalSurface, *, window: int = REFINE_WINDOW_PX) -> np.ndarray:
    """Standard deviation (m) of each valid pixel's range, from its disparity's precision.

    Parameters
    ----------
    local_surface : LocalSurface
    window : int, px
        The precision window (that of the sub-pixel refinement).

    Returns
    -------
    (H, W) float ndarray, m
        ``|P_left| * sigma_d / d``; NaN where the surface has no point, inf where the
        window has no gradient.
    """
    if not isinstance(local_surface, LocalSurface):
        raise TypeError(f"local_surface must be a LocalSurface, got {type(local_surface).__name__}")
    d = np.where(local_surface.valid, local_surface.disparity, np.nan)
    sigma_d = disparity_precision(local_surface.left, local_surface.right, d, window=window)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.linalg.norm(local_surface.P_left, axis=2) * sigma_d / np.abs(d)
