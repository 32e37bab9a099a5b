"""Local surface patches: one fixation's surface estimate in the home frame.

Each fixation yields a local surface patch (stereo, focus or vergence estimates in the
left camera's frame); Section 5, step 3.3 of the paper brings it to the home frame "by
simple rigid rotations and translations of 3D surface patches to a home coordinate
system" before it is merged into the composite map
(:meth:`vsrlib.observer.map.surface_map.SurfaceMap.add_patch`).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5, step 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsrlib.common.transforms import transform_points
from vsrlib.common.validate import check_number
from vsrlib.observer.map.checks import as_float_array, check_rigid_transform

__all__ = ["CUES", "SurfacePatch", "patch_from_camera_points"]

CUES = ("stereo", "focus", "vergence")
"""Depth cues a patch may come from; a map cell stores the index into this tuple."""


@dataclass(frozen=True, eq=False)
class SurfacePatch:
    """A local surface estimate from one fixation, already in the home frame.

    Parameters
    ----------
    points_home : (N, 3) float ndarray, m
        Surface points in the home frame; all finite (use
        :func:`patch_from_camera_points` to drop invalid pixels).
    confidence : (N,) float ndarray, 0..1
        Confidence of each point; it weights the merge. At least one must be > 0.
    fixation : int
        Fixation number (0 for the first), the point's provenance.
    cue : {'stereo', 'focus', 'vergence'}
        The depth cue the points come from.
    left_cam2home, right_cam2home : (4, 4) float ndarray
        Camera-to-home transforms of the head state the pair was grabbed at.
    zoom_m : float, m
        Focal length of the lenses when the pair was grabbed.
    rows, cols : (N,) float ndarray, px, optional
        Pixel (row, col) of each point in the left image; both or neither.
    sigma_m : (N,) float ndarray, m, optional
        The standard deviation of each point's range, the cue's own uncertainty (for
        stereo: :func:`vsrlib.observer.estimate.uncertainty.range_sigma`); a map that
        fuses by inverse variance needs it.

    Raises
    ------
    ValueError, TypeError
        Wrong shapes, non-finite points, confidences outside 0..1 or all zero, an
        unknown cue, a negative fixation number, a non-rigid transform, a sigma that is
        not finite and > 0.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5, step 3.
    """

    points_home: np.ndarray
    confidence: np.ndarray
    fixation: int
    cue: str
    left_cam2home: np.ndarray
    right_cam2home: np.ndarray
    zoom_m: float
    rows: np.ndarray | None = None
    cols: np.ndarray | None = None
    sigma_m: np.ndarray | None = None

    def __post_init__(self):
        P = as_float_array("points_home", self.points_home)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"points_home must have shape (N, 3), got {P.shape}")
        if len(P) == 0:
            raise ValueError("points_home is empty: a patch needs at least one point")
        if not np.all(np.isfinite(P)):
            raise ValueError("points_home must be finite; drop invalid points first "
                             "(patch_from_camera_points does)")
        c = as_float_array("confidence", self.confidence)
        if c.shape != (len(P),):
            raise ValueError(f"confidence must have shape ({len(P)},) to match points_home, got {c.shape}")
        if not np.all(np.isfinite(c)) or np.any(c < 0) or np.any(c > 1):
            raise ValueError("confidence must be finite and within 0..1")
        if not np.any(c > 0):
            raise ValueError("confidence is zero for every point: the patch carries no weight")
        if isinstance(self.fixation, bool) or not isinstance(self.fixation, (int, np.integer)) or self.fixation < 0:
            raise ValueError(f"fixation must be an integer >= 0, got {self.fixation!r}")
        if self.cue not in CUES:
            raise ValueError(f"cue must be one of {CUES}, got {self.cue!r}")
        left = check_rigid_transform("left_cam2home", self.left_cam2home)
        right = check_rigid_transform("right_cam2home", self.right_cam2home)
        zoom = check_number("zoom_m", self.zoom_m, lo=0, lo_open=True)
        if (self.rows is None) != (self.cols is None):
            raise ValueError("give both rows and cols (pixel indices in the left image) or neither")
        rows = cols = None
        if self.rows is not None:
            rows, cols = as_float_array("rows", self.rows), as_float_array("cols", self.cols)
            if rows.shape != (len(P),) or cols.shape != (len(P),):
                raise ValueError(f"rows and cols must have shape ({len(P)},), got {rows.shape} and {cols.shape}")
        sigma = None
        if self.sigma_m is not None:
            sigma = as_float_array("sigma_m", self.sigma_m)
            if sigma.shape != (len(P),):
                raise ValueError(f"sigma_m must have shape ({len(P)},) to match points_home, got {sigma.shape}")
            if not np.all(np.isfinite(sigma) & (sigma > 0)):
                raise ValueError("sigma_m must be finite and > 0 (m) for every point")
        for name, value in (("points_home", P), ("confidence", c), ("left_cam2home", left),
                            ("right_cam2home", right), ("zoom_m", zoom), ("rows", rows), ("cols", cols),
                            ("fixation", int(self.fixation)), ("sigma_m", sigma)):
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.points_home)


def patch_from_camera_points(P_left, confidence, left_cam2home, right_cam2home, *, zoom_m: float,
                             fixation: int, cue: str = "stereo", origin=(0, 0), sigma=None) -> SurfacePatch:
    """Turn a left-camera point image into a home-frame patch (rigid transform only).

    Parameters
    ----------
    P_left : (H, W, 3) float ndarray, m
        Points in the left camera frame, NaN where there is no estimate.
    confidence : (H, W) float ndarray, 0..1
        Confidence of each pixel's point; NaN or 0 marks a pixel without estimate.
    left_cam2home, right_cam2home : (4, 4) float ndarray
        Camera-to-home transforms of the head state the pair was grabbed at.
    zoom_m : float, m
        Focal length when the pair was grabbed.
    fixation : int
        Fixation number.
    cue : {'stereo', 'focus', 'vergence'}
    origin : (int, int), px
        (row, col) of the point image's first pixel in the full left image, for a
        point image of a window.
    sigma : (H, W) float ndarray, m, optional
        Standard deviation of each pixel's range; given, a pixel without a finite
        positive one is not valid, and the patch carries ``sigma_m``.

    Returns
    -------
    SurfacePatch
        Points of the valid pixels (finite, in front of the camera, confidence > 0),
        with their (row, col) in the left image.

    Raises
    ------
    ValueError
        Wrong shapes, or no valid pixel at all (an all-NaN point image).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5, step 3 ("simple rigid
       rotations and translations of 3D surface patches to a home coordinate system").
    """
    P = as_float_array("P_left", P_left)
    if P.ndim != 3 or P.shape[2] != 3:
        raise ValueError(f"P_left must have shape (H, W, 3), got {P.shape}")
    c = as_float_array("confidence", confidence)
    if c.shape != P.shape[:2]:
        raise ValueError(f"confidence must have shape {P.shape[:2]} to match P_left, got {c.shape}")
    left = check_rigid_transform("left_cam2home", left_cam2home)
    try:
        r0, c0 = (float(v) for v in origin)
    except (TypeError, ValueError):
        raise TypeError(f"origin must be (row, col) in px, got {origin!r}") from None
    with np.errstate(invalid="ignore"):
        valid = np.all(np.isfinite(P), axis=2) & np.isfinite(c) & (c > 0) & (P[..., 2] > 0)
        if sigma is not None:
            sigma = as_float_array("sigma", sigma)
            if sigma.shape != P.shape[:2]:
                raise ValueError(f"sigma must have shape {P.shape[:2]} to match P_left, got {sigma.shape}")
            valid &= np.isfinite(sigma) & (sigma > 0)
    if not np.any(valid):
        raise ValueError("P_left has no valid point (all NaN, behind the camera or of zero confidence): "
                         "nothing to merge")
    rows, cols = np.nonzero(valid)
    return SurfacePatch(points_home=transform_points(left, P[valid]), confidence=np.clip(c[valid], 0.0, 1.0),
                        fixation=fixation, cue=cue, left_cam2home=left, right_cam2home=right_cam2home,
                        zoom_m=zoom_m, rows=rows + r0, cols=cols + c0,
                        sigma_m=None if sigma is None else sigma[valid])
