"""Geometry of a parallel-axis pair: disparity to 3-D points, depth to disparity.

The paper's stereo module required parallel optical axes (Section 6.2), so a left pixel
``(row, col)`` with disparity ``d`` lies at depth ``Z = f B / d`` along the left optical
axis (Section 2.1).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
       focus, camera vergence, and stereo", ICCV 1988, Sections 2.1 and 6.2.
"""

from __future__ import annotations

import numpy as np

from vsrlib.common.validate import check_number

__all__ = ["disparity_to_points", "depth_to_disparity"]


def disparity_to_points(disparity, *, focal_px, baseline_m, principal_point):
    """Back-project a left-image disparity map to 3-D points.

    Parallel optical axes only (the paper's stereo module, Section 6.2).

    Parameters
    ----------
    disparity : (H, W) float ndarray, px
        Left-image disparity; NaN or <= 0 where there is no point.
    focal_px : float, px
        Focal length in pixels (both cameras).
    baseline_m : float, m
        Distance between the optic points.
    principal_point : (2,) sequence of float, px
        ``(cx, cy)``: principal point as (column, row) of the left image.

    Returns
    -------
    points : (H, W, 3) float64 ndarray, m
        ``(X, Y, Z)`` in the left camera frame (x right, y down, z forward):
        ``Z = focal_px * baseline_m / d``, ``X = (col - cx) * Z / focal_px``,
        ``Y = (row - cy) * Z / focal_px``; NaN where ``d`` is NaN or <= 0.

    Raises
    ------
    ValueError
        ``disparity`` is not 2-D, ``principal_point`` is not two finite numbers, or
        ``focal_px`` or ``baseline_m`` is not positive and finite.
    TypeError
        ``focal_px`` or ``baseline_m`` is not a number.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 2.1 and 6.2.
    """
    disparity = np.asarray(disparity, dtype=np.float64)
    if disparity.ndim != 2:
        raise ValueError(f"disparity must be a 2-D (H, W) array; got shape {disparity.shape}")
    focal_px, baseline_m = _check_camera(focal_px, baseline_m)
    principal_point = np.asarray(principal_point, dtype=np.float64)
    if principal_point.shape != (2,) or not np.all(np.isfinite(principal_point)):
        raise ValueError(
            f"principal_point must be (cx, cy) in px; got {principal_point.tolist()!r}"
        )
    cx, cy = principal_point
    height, width = disparity.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(disparity > 0, focal_px * baseline_m / disparity, np.nan)
    row, col = np.mgrid[0:height, 0:width].astype(np.float64)
    points = np.empty((height, width, 3), dtype=np.float64)
    points[..., 0] = (col - cx) * depth / focal_px
    points[..., 1] = (row - cy) * depth / focal_px
    points[..., 2] = depth
    return points


def depth_to_disparity(depth_m, *, focal_px, baseline_m):
    """Disparity of points at given depths for a parallel-axis pair.

    Parameters
    ----------
    depth_m : float or ndarray, m
        Depth Z along the optical axis.
    focal_px : float, px
        Focal length in pixels.
    baseline_m : float, m
        Distance between the optic points.

    Returns
    -------
    disparity : float or ndarray (shape of ``depth_m``), px
        ``focal_px * baseline_m / depth_m``; NaN where depth is not finite
        or <= 0.

    Raises
    ------
    ValueError, TypeError
        ``focal_px`` or ``baseline_m`` is not a positive finite number.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 2.1.
    """
    focal_px, baseline_m = _check_camera(focal_px, baseline_m)
    depth = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        disparity = np.where(np.isfinite(depth) & (depth > 0),
                             focal_px * baseline_m / depth, np.nan)
    return disparity if disparity.ndim else float(disparity)


def _check_camera(focal_px, baseline_m):
    """The focal length (px) and baseline (m) as positive floats."""
    return (check_number("focal_px", focal_px, lo=0, lo_open=True),
            check_number("baseline_m", baseline_m, lo=0, lo_open=True))
