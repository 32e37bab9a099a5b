"""Sub-pixel refinement of a disparity map: one local least-squares step along the rows.

Winner-take-all on a cost curve sampled at whole pixels is biased towards whole pixels
("pixel locking"); :func:`refine_disparity` is not. The seeded matcher applies it with
``refine_window`` (:func:`vsrlib.observer.cues.matching.seeded.match_seeded`).

References
----------
.. [1] B. D. Lucas and T. Kanade, "An iterative image registration technique with an
       application to stereo vision", IJCAI 1981.
.. [2] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3 (the stereo module's
       surface patch).
"""

from __future__ import annotations

import cv2
import numpy as np

from vsrlib.observer.cues.matching.result import check_pair

__all__ = ["refine_disparity"]


def refine_disparity(left, right, disparity, *, window=9, iterations=1, presmooth_sigma=0.7,
                     max_step=0.5) -> np.ndarray:
    """Sub-pixel refinement of a disparity map by local least squares (Lucas-Kanade, 1-D).

    At each pixel with a disparity ``d`` the right image is resampled at
    ``(r, c - d)`` and ``d`` is corrected by the least-squares shift that best
    aligns the two ``window`` x ``window`` neighbourhoods along the epipolar
    line, after removing each neighbourhood's mean (so a brightness offset
    between the cameras costs nothing):
    ``delta = -sum((L - R_d) R_x) / sum(R_x**2)``.  Winner-take-all on a
    cost curve sampled at whole pixels (a parabola through three costs) is
    biased towards whole pixels ("pixel locking"); this is not.  The window
    is taken to hold one disparity: on a frontal plane between whole pixels
    the mean error drops from about 0.2 px to 0.05 px, but on a surface
    slanted along the rows by 0.1 px of disparity per pixel it is about a
    third worse than the matcher's own estimate (``tests/test_matching.py``
    and :mod:`vsrlib.observer.cues.matching.seeded`).

    Parameters
    ----------
    left, right : (H, W) ndarray, grey levels
        Rectified pair; left ``(r, c)`` matches right ``(r, c - d)``.
    disparity : (H, W) float ndarray, px
        Disparities to refine; NaN where there is none (left NaN).
    window : int, px
        Side of the least-squares window (odd).
    iterations : int
        Gauss-Newton steps (>= 1).  One is best on the lab scene and on
        Motorcycle; a second moves pixels near depth edges and in weak
        texture further off (Motorcycle bad-2.0 0.181 to 0.198).
    presmooth_sigma : float, px
        Gaussian smoothing of both images first (0: none).
    max_step : float, px
        Largest correction per step: the matcher is within a pixel already,
        and near depth edges the window mixes two surfaces.

    Returns
    -------
    (H, W) float32 ndarray, px
        Refined disparities; NaN where ``disparity`` is NaN.

    References
    ----------
    .. [1] B. D. Lucas and T. Kanade, "An iterative image registration
           technique with an application to stereo vision", IJCAI 1981.
    """
    left, right = check_pair(left, right)
    if isinstance(window, bool) or int(window) != window or not 3 <= window <= 31 or window % 2 == 0:
        raise ValueError(f"window must be an odd integer 3..31 px; got {window!r}")
    if isinstance(iterations, bool) or int(iterations) != iterations or not 1 <= iterations <= 10:
        raise ValueError(f"iterations must be an integer 1..10; got {iterations!r}")
    disparity = np.asarray(disparity, np.float32)
    if disparity.shape != left.shape:
        raise ValueError(f"disparity must have the images' shape {left.shape}; got {disparity.shape}")
    L = left.astype(np.float32)
    R = right.astype(np.float32)
    if presmooth_sigma > 0:
        L = cv2.GaussianBlur(L, (0, 0), presmooth_sigma)
        R = cv2.GaussianBlur(R, (0, 0), presmooth_sigma)
    height, width = L.shape

    def box(a):
        return cv2.boxFilter(a, -1, (window, window), normalize=True, borderType=cv2.BORDER_REFLECT)

    L0 = L - box(L)
    R_x = cv2.Sobel(R, cv2.CV_32F, 1, 0, ksize=3) / np.float32(8.0)
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    known = np.isfinite(disparity)
    d = np.where(known, disparity, 0.0).astype(np.float32)
    for _ in range(int(iterations)):
        map_x = cols - d
        R_d = cv2.remap(R, map_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        R_xd = cv2.remap(R_x, map_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        residual = L0 - (R_d - box(R_d))
        delta = -box(residual * R_xd) / np.maximum(box(R_xd * R_xd), np.float32(1e-3))
        d += np.clip(delta, -max_step, max_step)
    return np.where(known, d, np.nan).astype(np.float32)
