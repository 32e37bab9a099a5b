"""The precision of a disparity: its standard deviation from the image gradient and the matching cost.

The sub-pixel refinement (:mod:`vsrlib.observer.cues.matching.refine`) finds the shift
that best aligns a left window with the right image by least squares along the rows. The
same least squares says how well the shift is determined (the Cramér-Rao bound of a
1-D registration): with ``R_x`` the right image's gradient along the rows and ``s²`` the
variance of the residual left between the aligned windows (the matching cost),

    var(d) = s² / sum over the window of R_x²

A window with strong texture across the epipolar line and a small residual fixes the
disparity to a small fraction of a pixel; a bland window, or one whose residual is large
(two surfaces in one window, a half-occluded strip, noise), does not. The residual's
pixels are not independent after the pre-smoothing, so the window holds fewer
independent samples than pixels: :data:`SMOOTHING_CORRELATION` counts them.

This is a cue's own uncertainty, computed from the images and the disparity only.

References
----------
.. [1] B. D. Lucas and T. Kanade, "An iterative image registration technique with an
       application to stereo vision", IJCAI 1981.
.. [2] A. L. Abbott and N. Ahuja, ICCV 1988, Section 4.2.2 (each cue's depth estimate
       and their agreement) and Section 5 step 3.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vsrlib.common.validate import check_number
from vsrlib.observer.cues.matching.result import check_pair

__all__ = ["SMOOTHING_CORRELATION", "disparity_precision"]

SMOOTHING_CORRELATION = 4.0 * math.pi * 0.7 ** 2
"""Pixels per independent residual sample after a Gaussian pre-smoothing of sigma 0.7 px
(the area 4 pi sigma² of its autocorrelation; 6.2 px)."""


def disparity_precision(left, right, disparity, *, window: int = 9, presmooth_sigma: float = 0.7) -> np.ndarray:
    """Standard deviation (px) of each disparity, from the gradient energy and the residual.

    Parameters
    ----------
    left, right : (H, W) ndarray, grey levels
        The rectified pair the disparities were matched on.
    disparity : (H, W) float ndarray, px
        Left ``(r, c)`` matches right ``(r, c - d)``; NaN where there is none.
    window : int, px
        Side of the window (odd, 3..31), that of the refinement.
    presmooth_sigma : float, px
        Gaussian smoothing of both images first, as in the refinement (0: none).

    Returns
    -------
    (H, W) float32 ndarray, px
        ``sqrt(s² / (n R_x²))`` with ``s²`` the window's mean squared residual, ``R_x²``
        its mean squared gradient and ``n`` its independent samples (window² over
        :data:`SMOOTHING_CORRELATION` after smoothing); NaN where ``disparity`` is NaN;
        inf where the window has no gradient.

    Raises
    ------
    ValueError
        Images of different shapes, a disparity map of another shape, a bad window.

    References
    ----------
    .. [1] Lucas & Kanade, IJCAI 1981; Abbott & Ahuja, ICCV 1988, Section 4.2.2.
    """
    left, right = check_pair(left, right)
    if isinstance(window, bool) or int(window) != window or not 3 <= window <= 31 or window % 2 == 0:
        raise ValueError(f"window must be an odd integer 3..31 px; got {window!r}")
    presmooth_sigma = check_number("presmooth_sigma", presmooth_sigma, lo=0)
    disparity = np.asarray(disparity, np.float32)
    if disparity.shape != left.shape:
        raise ValueError(f"disparity must have the images' shape {left.shape}; got {disparity.shape}")
    L, R = left.astype(np.float32), right.astype(np.float32)
    if presmooth_sigma > 0:
        L = cv2.GaussianBlur(L, (0, 0), presmooth_sigma)
        R = cv2.GaussianBlur(R, (0, 0), presmooth_sigma)

    def box(a):
        return cv2.boxFilter(a, -1, (window, window), normalize=True, borderType=cv2.BORDER_REFLECT)

    known = np.isfinite(disparity)
    height, width = L.shape
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    map_x = cols - np.where(known, disparity, 0.0).astype(np.float32)
    R_d = cv2.remap(R, map_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    R_xd = cv2.remap(cv2.Sobel(R, cv2.CV_32F, 1, 0, ksize=3) / np.float32(8.0), map_x, rows, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    residual = (L - box(L)) - (R_d - box(R_d))
    samples = window * window / (SMOOTHING_CORRELATION if presmooth_sigma > 0 else 1.0)
    energy = box(R_xd * R_xd)
    with np.errstate(divide="ignore", invalid="ignore"):
        variance = np.where(energy > 0, box(residual * residual) / (samples * energy), np.inf)
    return np.where(known, np.sqrt(variance), np.nan).astype(np.float32)
