"""What a seeded match returns (:class:`MatchResult`), and the check of the image pair.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
       focus, camera vergence, and stereo", ICCV 1988, Section 5 step 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MatchResult", "check_pair"]


@dataclass
class MatchResult:
    """Output of :func:`vsrlib.observer.cues.matching.seeded.match_seeded`.

    Attributes
    ----------
    disparity : (H, W) float32 ndarray, px
        Left-image disparity; NaN where invalid.
    valid : (H, W) bool ndarray
        True where ``disparity`` is finite.
    cost : (H, W) float32 ndarray
        Aggregated (summed over paths) matching cost at the chosen integer
        disparity; NaN where invalid, and everywhere for the ``"opencv"``
        backend (StereoSGBM does not expose its costs).
    searched_min : (H, W) int32 ndarray, px
        Lowest integer disparity searched at each pixel; -1 where the pixel
        was not matched (masked out, no prior, or an empty window).
    searched_max : (H, W) int32 ndarray, px
        Highest integer disparity searched at each pixel; -1 likewise.
    evaluations : int
        Number of (pixel, disparity) matching-cost evaluations made.  For the
        ``"opencv"`` backend this counts every pixel of every StereoSGBM call
        (margins included) times its disparity count.
    backend : str
        ``"numpy"`` or ``"opencv"``.
    computed_min, computed_max : (H, W) int32 ndarray, px
        Lowest and highest disparity whose cost was computed at each pixel
        (-1 where not matched).  Equal to ``searched_min`` / ``searched_max``
        for the numpy backend; for the opencv backend StereoSGBM's disparity
        count is a multiple of 16, so up to 15 disparities above the window
        are computed too (never accepted).
    """

    disparity: np.ndarray
    valid: np.ndarray
    cost: np.ndarray
    searched_min: np.ndarray
    searched_max: np.ndarray
    evaluations: int
    backend: str = "numpy"
    computed_min: np.ndarray | None = None
    computed_max: np.ndarray | None = None


def check_pair(left, right) -> tuple[np.ndarray, np.ndarray]:
    """The two images of a stereo pair as arrays, checked.

    Parameters
    ----------
    left, right : (H, W) array_like, grey levels
        Rectified pair (8-bit grey expected; any integer or float dtype is accepted).

    Returns
    -------
    left, right : (H, W) ndarray
        ``np.asarray`` of each, dtype unchanged.

    Raises
    ------
    ValueError
        An image is not 2-D (e.g. colour), the shapes differ, or a dtype is not numeric.
    """
    left = np.asarray(left)
    right = np.asarray(right)
    if left.ndim != 2 or right.ndim != 2:
        raise ValueError(
            "left and right must be 2-D grey images (H, W); got left with "
            f"shape {left.shape} and right with shape {right.shape}; convert "
            "colour images with cv2.cvtColor first"
        )
    if left.shape != right.shape:
        raise ValueError(
            f"left and right images must have the same shape; got left "
            f"{left.shape} and right {right.shape}"
        )
    for name, image in (("left", left), ("right", right)):
        if not (np.issubdtype(image.dtype, np.integer)
                or np.issubdtype(image.dtype, np.floating)):
            raise ValueError(
                f"{name} image must be numeric (8-bit grey expected); got "
                f"dtype {image.dtype}"
            )
    return left, right
