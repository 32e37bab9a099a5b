"""The composite surface map in the home frame, and occlusion prediction from it.

Each fixation yields a local surface patch (stereo, focus or vergence estimates in the
left camera's frame). Section 5, step 3.3 of the paper merges it into an evolving
composite map "by simple rigid rotations and translations of 3D surface patches to a
home coordinate system"; step 1 examines that map for occlusions (Figure 3) and for
its border, from which the next target is chosen (:mod:`vsrlib.observer.select.targets`).

Representation
--------------
The map is a regular grid of *directions about the home origin* (the platform centre,
which pan and tilt do not move): azimuth positive to the right (+x), elevation positive
up (-y), direction vector ``(sin az cos el, -sin el, cos az cos el)``. Row 0 of the grid
is the highest elevation and column 0 the smallest azimuth, so a grid displays like an
image. A cell holds at most one surface estimate (the nearest visible surface along
that direction, as any range image does): the confidence-weighted mean 3-D point of the
contributions accepted into it, their summed confidence (the cell's *weight*), the
number of patches merged into it, and the provenance of its dominant contribution.
0.1 deg cells over the default extent (azimuth -45..45 deg, elevation -25..25 deg) are
450 000 cells; :meth:`SurfaceMap.for_travel_range` spans the whole pan and tilt travel
plus the widest field of view (about 1.7 million cells). Storage is dense (49 bytes a
cell) so every operation is a vectorised array operation.

Merging (Section 5, step 3.3)
-----------------------------
A patch's points are binned into cells. Within a cell, the contributions of one patch
are first made consistent: their confidence-weighted median range is found and only
points within ``relative_tolerance`` of it are kept (a cell that straddles a depth edge
keeps the dominant surface instead of a point in mid-air). The patch's cell estimate
is then merged with the map's:

* an empty cell takes it;
* if the ranges agree within ``relative_tolerance`` (relative to the map's range), the
  points are averaged with the weights (summed confidences) and the weights add;
* otherwise the more confident one wins: the patch's estimate replaces the cell if its
  weight exceeds the cell's accumulated weight, else it is rejected. Either way the
  disagreement is counted in the patch's :class:`MergeReport`.

A weight is a sum of confidences, so it grows with the number of points a patch puts
into a cell: at equal confidence a patch grabbed at a longer focal length (more pixels
per cell) outweighs one at 17.5 mm, and a cell confirmed by several patches resists a
single contrary one.

Provenance: every cell keeps the fixation number and cue of its dominant contribution
(the one with the largest single weight) and the number of patches merged into it.
Keeping every contribution of every cell would need a variable-length list per cell
(a sparse table of up to cells x fixations entries) for little use; what each
fixation added, merged, replaced and rejected is kept per patch in
:attr:`SurfaceMap.history` instead.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4, 4.1.2 and 5 (step 1,
   Figure 3; step 3.3).
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from vsrlib.common.validate import check_side
from vsrlib.common import head as _head
from vsrlib.common.optics import SENSOR_PX, focal_length_px, pixel_directions, project
from vsrlib.common.files import atomic_write_text
from vsrlib.common.transforms import invert_transform, transform_points

__all__ = [
    "CUES", "DEFAULT_RESOLUTION_RAD", "FIELD_OF_INTEREST_RAD", "SurfacePatch", "MergeReport",
    "MapPoints", "MapBorder", "RangePrediction", "SurfaceMap", "OcclusionPrediction",
    "patch_from_camera_points", "check_field", "directions_from_angles", "angles_from_points",
    "predict_occlusion", "line_of_sight_blocked",
]

CUES = ("stereo", "focus", "vergence")
"""Depth cues a patch may come from; a cell stores the index into this tuple."""

DEFAULT_RESOLUTION_RAD = math.radians(0.1)
"""Default cell size of the direction grid (rad), 0.1 deg."""

FIELD_OF_INTEREST_RAD = (math.radians(-30.0), math.radians(30.0), math.radians(-10.0), math.radians(10.0))
"""The field of interest (docs/architecture.md): (az_min, az_max, el_min, el_max) in rad about home."""

_FORMAT_VERSION = 1
_MIN_RANGE_M = 1e-6


# ----------------------------------------------------------------------------- helpers
def directions_from_angles(azimuth, elevation) -> np.ndarray:
    """Unit direction vectors (..., 3) in the home frame for azimuth and elevation (rad).

    Azimuth is positive to the right (+x), elevation positive up (-y):
    ``(sin az cos el, -sin el, cos az cos el)``. The inputs broadcast.
    """
    az, el = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
    ce = np.cos(el)
    return np.stack([np.sin(az) * ce, -np.sin(el), np.cos(az) * ce], axis=-1)


def angles_from_points(P_home) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Azimuth (rad), elevation (rad) and range (m) of home-frame points (..., 3).

    The inverse of :func:`directions_from_angles` times the range.
    """
    P = np.asarray(P_home, float)
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    horizontal = np.hypot(x, z)
    return np.arctan2(x, z), np.arctan2(-y, horizontal), np.sqrt(horizontal ** 2 + y ** 2)


def _float_array(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric array, got {type(value).__name__}") from None
    return arr


def _check_transform(name: str, A2B) -> np.ndarray:
    """A finite rigid 4 x 4 transform, or a ValueError naming it."""
    T = _float_array(name, A2B)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a 4 x 4 rigid transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite")
    R = T[:3, :3]
    if (not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9)
            or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0):
        raise ValueError(f"{name} must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
    return T


def _positive_float(name: str, value, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return value


def _positive_int(name: str, value, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if int(value) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_range_pair(name: str, value, limit: float) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair (min, max) of angles in rad, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi or lo < -limit - 1e-12 or hi > limit + 1e-12:
        raise ValueError(f"{name} must be (min, max) in rad with -{limit:.4f} <= min < max <= {limit:.4f}, "
                         f"got {value!r} (angles are in radians, not degrees)")
    return lo, hi


def check_field(field, *, name: str = "field") -> tuple[float, float, float, float]:
    """Validate a field of directions ``(az_min, az_max, el_min, el_max)`` in rad."""
    try:
        values = tuple(float(v) for v in field)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be (az_min, az_max, el_min, el_max) in rad, got {field!r}") from None
    if len(values) != 4:
        raise ValueError(f"{name} must have 4 values (az_min, az_max, el_min, el_max) in rad, got {field!r}")
    az = _check_range_pair(f"{name} azimuth", values[:2], math.pi)
    el = _check_range_pair(f"{name} elevation", values[2:], math.pi / 2)
    return az + el


# ------------------------------------------------------------------------------ patches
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

    Raises
    ------
    ValueError, TypeError
        Wrong shapes, non-finite points, confidences outside 0..1 or all zero, an
        unknown cue, a negative fixation number, a non-rigid transform.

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

    def __post_init__(self):
        P = _float_array("points_home", self.points_home)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"points_home must have shape (N, 3), got {P.shape}")
        if len(P) == 0:
            raise ValueError("points_home is empty: a patch needs at least one point")
        if not np.all(np.isfinite(P)):
            raise ValueError("points_home must be finite; drop invalid points first "
                             "(patch_from_camera_points does)")
        c = _float_array("confidence", self.confidence)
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
        left = _check_transform("left_cam2home", self.left_cam2home)
        right = _check_transform("right_cam2home", self.right_cam2home)
        zoom = _positive_float("zoom_m", self.zoom_m)
        if (self.rows is None) != (self.cols is None):
            raise ValueError("give both rows and cols (pixel indices in the left image) or neither")
        rows = cols = None
        if self.rows is not None:
            rows, cols = _float_array("rows", self.rows), _float_array("cols", self.cols)
            if rows.shape != (len(P),) or cols.shape != (len(P),):
                raise ValueError(f"rows and cols must have shape ({len(P)},), got {rows.shape} and {cols.shape}")
        for name, value in (("points_home", P), ("confidence", c), ("left_cam2home", left),
                            ("right_cam2home", right), ("zoom_m", zoom), ("rows", rows), ("cols", cols),
                            ("fixation", int(self.fixation))):
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.points_home)


def patch_from_camera_points(P_left, confidence, left_cam2home, right_cam2home, *, zoom_m: float,
                             fixation: int, cue: str = "stereo", origin=(0, 0)) -> SurfacePatch:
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
    P = _float_array("P_left", P_left)
    if P.ndim != 3 or P.shape[2] != 3:
        raise ValueError(f"P_left must have shape (H, W, 3), got {P.shape}")
    c = _float_array("confidence", confidence)
    if c.shape != P.shape[:2]:
        raise ValueError(f"confidence must have shape {P.shape[:2]} to match P_left, got {c.shape}")
    left = _check_transform("left_cam2home", left_cam2home)
    try:
        r0, c0 = (float(v) for v in origin)
    except (TypeError, ValueError):
        raise TypeError(f"origin must be (row, col) in px, got {origin!r}") from None
    with np.errstate(invalid="ignore"):
        valid = np.all(np.isfinite(P), axis=2) & np.isfinite(c) & (c > 0) & (P[..., 2] > 0)
    if not np.any(valid):
        raise ValueError("P_left has no valid point (all NaN, behind the camera or of zero confidence): "
                         "nothing to merge")
    rows, cols = np.nonzero(valid)
    return SurfacePatch(points_home=transform_points(left, P[valid]), confidence=np.clip(c[valid], 0.0, 1.0),
                        fixation=fixation, cue=cue, left_cam2home=left, right_cam2home=right_cam2home,
                        zoom_m=zoom_m, rows=rows + r0, cols=cols + c0)


# ------------------------------------------------------------------------------ results
@dataclass(frozen=True)
class MergeReport:
    """What merging one patch did (counts of points and of cells).

    ``n_points`` points came in; ``n_outside`` fell outside the map's grid;
    ``n_inconsistent`` disagreed with the other points of the same patch in their
    cell; the rest formed ``n_cells`` cell estimates, of which ``n_new`` filled empty
    cells, ``n_merged`` agreed and were averaged in, ``n_replaced`` disagreed and won
    (more confident) and ``n_rejected`` disagreed and lost.
    """

    fixation: int
    cue: str
    n_points: int
    n_outside: int
    n_inconsistent: int
    n_cells: int
    n_new: int
    n_merged: int
    n_replaced: int
    n_rejected: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class MapPoints:
    """The mapped cells as points, with provenance (one entry per mapped cell).

    Attributes
    ----------
    points_home : (N, 3) float ndarray, m
    azimuth, elevation : (N,) float ndarray, rad
        Direction of each point about the home origin.
    range : (N,) float ndarray, m
        Distance from the home origin.
    weight : (N,) float ndarray
        Summed confidence of the contributions merged into the cell.
    fixation : (N,) int ndarray
        Fixation number of the cell's dominant contribution.
    cue : (N,) int ndarray
        Index into :data:`CUES` of that contribution.
    count : (N,) int ndarray
        Number of patches merged into the cell.
    rows, cols : (N,) int ndarray
        Cell indices in the map's grid.
    """

    points_home: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    range: np.ndarray
    weight: np.ndarray
    fixation: np.ndarray
    cue: np.ndarray
    count: np.ndarray
    rows: np.ndarray
    cols: np.ndarray

    def __len__(self) -> int:
        return len(self.points_home)

    @property
    def cue_names(self) -> np.ndarray:
        """(N,) array of cue names."""
        return np.asarray(CUES, dtype=object)[self.cue]


@dataclass(frozen=True)
class MapBorder:
    """Cells of the mapped region adjacent to a large unmapped region.

    Attributes
    ----------
    rows, cols : (N,) int ndarray
        Grid indices of the border cells.
    azimuth, elevation : (N,) float ndarray, rad
        Their directions about the home origin.
    outward : (N, 2) float ndarray
        Unit vector ``(d_az, d_el)`` on the direction grid pointing from the map into
        the unmapped region.
    range : (N,) float ndarray, m
    points_home : (N, 3) float ndarray, m
    filled : (n_el, n_az) bool ndarray
        The map with its specks removed and its small holes filled: the cells that
        count as mapped for target selection.
    """

    rows: np.ndarray
    cols: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    outward: np.ndarray
    range: np.ndarray
    points_home: np.ndarray
    filled: np.ndarray

    def __len__(self) -> int:
        return len(self.rows)


@dataclass(frozen=True)
class RangePrediction:
    """Ranges predicted by :meth:`SurfaceMap.predict_range` with how each was made.

    Attributes
    ----------
    range : float ndarray (query shape), m
        NaN where no mapped cell lies within the search radius.
    points_home : float ndarray (query shape + (3,)), m
    method : int ndarray (query shape)
        0 no prediction, 1 local plane (3-D), 2 constant range (the plane was
        degenerate, grazing or implausible).
    n_used : int ndarray (query shape)
        Number of mapped cells the prediction used.
    """

    range: np.ndarray
    points_home: np.ndarray
    method: np.ndarray
    n_used: np.ndarray

    METHODS = ("none", "plane", "constant")


# ---------------------------------------------------------------------------- the map
class SurfaceMap:
    """The composite surface map: one surface estimate per direction about home.

    Parameters
    ----------
    azimuth_range : (float, float), rad
        Extent of the direction grid in azimuth; default -45..45 deg.
    elevation_range : (float, float), rad
        Extent in elevation; default -25..25 deg.
    resolution : float, rad
        Cell size (default 0.1 deg). The extent is rounded up to whole cells.
    relative_tolerance : float
        Two estimates of one cell agree when their ranges differ by at most this
        fraction (default 0.02); see the module docstring for the merge rule.
    discontinuity : float
        Neighbouring cells whose ranges differ by more than this fraction belong to
        different surface patches (segments), default 0.05.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4 and 5 (step 3.3).
    """

    def __init__(self, *, azimuth_range=(math.radians(-45.0), math.radians(45.0)),
                 elevation_range=(math.radians(-25.0), math.radians(25.0)),
                 resolution: float = DEFAULT_RESOLUTION_RAD, relative_tolerance: float = 0.02,
                 discontinuity: float = 0.05):
        self.resolution = _positive_float("resolution", resolution)
        if self.resolution > math.radians(5.0):
            raise ValueError(f"resolution must be at most 5 deg (0.0873 rad), got {resolution!r} "
                             "(angles are in radians)")
        az0, az1 = _check_range_pair("azimuth_range", azimuth_range, math.pi)
        el0, el1 = _check_range_pair("elevation_range", elevation_range, math.pi / 2)
        self.relative_tolerance = _positive_float("relative_tolerance", relative_tolerance)
        self.discontinuity = _positive_float("discontinuity", discontinuity)
        n_az = int(math.ceil((az1 - az0) / self.resolution - 1e-6))
        n_el = int(math.ceil((el1 - el0) / self.resolution - 1e-6))
        if n_az * n_el > 20_000_000:
            raise ValueError(f"direction grid of {n_el} x {n_az} cells is too large (max 2e7); "
                             "use a coarser resolution or a smaller extent")
        self.azimuth_min = az0
        self.elevation_max = el1
        self.shape = (n_el, n_az)
        self._point = np.zeros((n_el, n_az, 3))
        self._weight = np.zeros((n_el, n_az))
        self._dominant_weight = np.zeros((n_el, n_az))
        self._fixation = np.full((n_el, n_az), -1, np.int32)
        self._cue = np.full((n_el, n_az), -1, np.int8)
        self._count = np.zeros((n_el, n_az), np.int32)
        self.history: list[MergeReport] = []
        self._version = 0
        self._segment_cache: tuple[int, np.ndarray] | None = None

    @classmethod
    def for_travel_range(cls, *, resolution: float = DEFAULT_RESOLUTION_RAD, **options) -> "SurfaceMap":
        """A map spanning every direction the cameras can see over the head's travel.

        Pan +-90 deg and tilt +-30 deg plus the half field of view at the shortest
        focal length (10.7 deg), rounded up to 11 deg.
        """
        margin = math.radians(11.0)
        return cls(azimuth_range=(-_head.PAN_LIMIT_RAD - margin, _head.PAN_LIMIT_RAD + margin),
                   elevation_range=(-_head.TILT_LIMIT_RAD - margin, _head.TILT_LIMIT_RAD + margin),
                   resolution=resolution, **options)

    # ---- geometry of the grid
    @property
    def azimuth_max(self) -> float:
        return self.azimuth_min + self.shape[1] * self.resolution

    @property
    def elevation_min(self) -> float:
        return self.elevation_max - self.shape[0] * self.resolution

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(az_min, az_max, el_min, el_max) of the grid, rad."""
        return (self.azimuth_min, self.azimuth_max, self.elevation_min, self.elevation_max)

    @property
    def azimuths(self) -> np.ndarray:
        """(n_az,) azimuths of the cell centres (rad), increasing."""
        return self.azimuth_min + (np.arange(self.shape[1]) + 0.5) * self.resolution

    @property
    def elevations(self) -> np.ndarray:
        """(n_el,) elevations of the cell centres (rad), decreasing (row 0 is the top)."""
        return self.elevation_max - (np.arange(self.shape[0]) + 0.5) * self.resolution

    def cell_index(self, azimuth, elevation):
        """Grid (row, col) of directions, and whether they lie inside the grid.

        Returns
        -------
        rows, cols : int ndarray (broadcast shape)
            Clipped into the grid; use ``inside`` to tell.
        inside : bool ndarray
        """
        az, el = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
        with np.errstate(invalid="ignore"):
            fc = np.floor((az - self.azimuth_min) / self.resolution)
            fr = np.floor((self.elevation_max - el) / self.resolution)
            inside = (fc >= 0) & (fc < self.shape[1]) & (fr >= 0) & (fr < self.shape[0])
        cols = np.where(inside, fc, 0).astype(np.int64)
        rows = np.where(inside, fr, 0).astype(np.int64)
        return rows, cols, inside

    # ---- state
    @property
    def mapped(self) -> np.ndarray:
        """(n_el, n_az) bool: cells holding an estimate."""
        return self._weight > 0

    @property
    def n_mapped(self) -> int:
        return int(np.count_nonzero(self._weight > 0))

    @property
    def n_cells(self) -> int:
        return self.shape[0] * self.shape[1]

    def range_grid(self) -> np.ndarray:
        """(n_el, n_az) float: range of each cell's estimate (m), NaN where unmapped."""
        r = np.linalg.norm(self._point, axis=2)
        r[self._weight <= 0] = np.nan
        return r

    def point_grid(self) -> np.ndarray:
        """(n_el, n_az, 3) float: each cell's point (m, home), NaN where unmapped."""
        P = self._point.copy()
        P[self._weight <= 0] = np.nan
        return P

    def weight_grid(self) -> np.ndarray:
        """(n_el, n_az) float: summed confidence per cell (0 where unmapped)."""
        return self._weight.copy()

    def fixation_grid(self) -> np.ndarray:
        """(n_el, n_az) int: dominant contribution's fixation number, -1 where unmapped."""
        return self._fixation.copy()

    def cue_grid(self) -> np.ndarray:
        """(n_el, n_az) int: dominant contribution's cue index into CUES, -1 where unmapped."""
        return self._cue.copy()

    def count_grid(self) -> np.ndarray:
        """(n_el, n_az) int: number of patches merged into each cell."""
        return self._count.copy()

    def __repr__(self) -> str:
        az0, az1, el0, el1 = (math.degrees(v) for v in self.extent)
        return (f"SurfaceMap({self.shape[0]} x {self.shape[1]} cells of {math.degrees(self.resolution):.3g} deg, "
                f"az {az0:.1f}..{az1:.1f} deg, el {el0:.1f}..{el1:.1f} deg, {self.n_mapped} mapped, "
                f"{len(self.history)} patches)")

    # ---- merging
    def add_patch(self, patch: SurfacePatch) -> MergeReport:
        """Merge a patch into the map with confidence weighting (Section 5, step 3.3).

        Parameters
        ----------
        patch : SurfacePatch
            Points in the home frame.

        Returns
        -------
        MergeReport
            Counts of what the merge did; also appended to :attr:`history`.

        Notes
        -----
        See the module docstring: per cell, the patch's points are reduced to their
        weighted mean after dropping those farther than ``relative_tolerance`` from
        the weighted median range; an agreeing estimate is averaged in, a
        disagreeing one replaces the cell only if its summed confidence is larger.
        """
        if not isinstance(patch, SurfacePatch):
            raise TypeError(f"add_patch needs a SurfacePatch, got {type(patch).__name__}")
        tol = self.relative_tolerance
        n_el, n_az = self.shape
        az, el, r = angles_from_points(patch.points_home)
        rows, cols, inside = self.cell_index(az, el)
        w = patch.confidence
        keep = inside & (w > 0) & (r > _MIN_RANGE_M)
        n_outside = int(np.count_nonzero(~inside))
        cell = rows[keep] * n_az + cols[keep]
        r, w, P = r[keep], w[keep], patch.points_home[keep]
        cue_code = CUES.index(patch.cue)
        if cell.size == 0:
            report = MergeReport(patch.fixation, patch.cue, len(patch), n_outside, 0, 0, 0, 0, 0, 0)
            self.history.append(report)
            return report
        # group the patch's points by cell, sorted by range inside each cell
        order = np.lexsort((r, cell))
        cell, r, w, P = cell[order], r[order], w[order], P[order]
        first = np.r_[True, cell[1:] != cell[:-1]]
        starts = np.flatnonzero(first)
        ends = np.r_[starts[1:], cell.size] - 1
        group = np.cumsum(first) - 1
        # weighted median range per cell: first point whose cumulative weight reaches half
        cw = np.cumsum(w)
        total = cw[ends] - cw[starts] + w[starts]
        median_at = np.searchsorted(cw, cw[starts] - w[starts] + 0.5 * total, side="left")
        r_median = r[np.clip(median_at, starts, ends)]
        inlier = np.abs(r - r_median[group]) <= tol * r_median[group]
        wi = np.where(inlier, w, 0.0)
        n_groups = starts.size
        w_new = np.bincount(group, weights=wi, minlength=n_groups)
        P_new = np.stack([np.bincount(group, weights=wi * P[:, k], minlength=n_groups) for k in range(3)],
                         axis=1) / w_new[:, None]
        rr, cc = np.divmod(cell[starts], n_az)
        # merge the patch's cell estimates with the map's
        W_old = self._weight[rr, cc]
        P_old = self._point[rr, cc]
        r_old = np.linalg.norm(P_old, axis=1)
        r_new = np.linalg.norm(P_new, axis=1)
        empty = W_old <= 0
        agree = ~empty & (np.abs(r_new - r_old) <= tol * r_old)
        replace = ~empty & ~agree & (w_new > W_old)
        reject = ~empty & ~agree & ~replace
        take = empty | replace
        tr, tc = rr[take], cc[take]
        self._point[tr, tc] = P_new[take]
        self._weight[tr, tc] = w_new[take]
        self._dominant_weight[tr, tc] = w_new[take]
        self._fixation[tr, tc] = patch.fixation
        self._cue[tr, tc] = cue_code
        self._count[tr, tc] = 1
        ar, ac = rr[agree], cc[agree]
        W_sum = W_old[agree] + w_new[agree]
        self._point[ar, ac] = (P_old[agree] * W_old[agree, None] + P_new[agree] * w_new[agree, None]) / W_sum[:, None]
        self._weight[ar, ac] = W_sum
        self._count[ar, ac] += 1
        dominant = w_new[agree] > self._dominant_weight[ar, ac]
        dr, dc = ar[dominant], ac[dominant]
        self._dominant_weight[dr, dc] = w_new[agree][dominant]
        self._fixation[dr, dc] = patch.fixation
        self._cue[dr, dc] = cue_code
        self._version += 1
        report = MergeReport(
            fixation=patch.fixation, cue=patch.cue, n_points=len(patch), n_outside=n_outside,
            n_inconsistent=int(np.count_nonzero(~inlier)), n_cells=int(n_groups), n_new=int(np.count_nonzero(empty)),
            n_merged=int(np.count_nonzero(agree)), n_replaced=int(np.count_nonzero(replace)),
            n_rejected=int(np.count_nonzero(reject)))
        self.history.append(report)
        return report

    # ---- queries
    def is_mapped(self, azimuth, elevation) -> np.ndarray:
        """Whether directions (rad, broadcast) hold an estimate; False outside the grid."""
        rows, cols, inside = self.cell_index(azimuth, elevation)
        return inside & (self._weight[rows, cols] > 0)

    def segments(self) -> np.ndarray:
        """Label the map's surface patches: components without depth discontinuities.

        Two 4-neighbouring mapped cells belong to the same segment when their ranges
        differ by at most ``discontinuity`` times the smaller one.

        Returns
        -------
        labels : (n_el, n_az) int32 ndarray
            Segment number per cell, -1 where unmapped.
        """
        if self._segment_cache is not None and self._segment_cache[0] == self._version:
            return self._segment_cache[1].copy()
        mapped = self._weight > 0
        labels = np.full(self.shape, -1, np.int32)
        n = int(np.count_nonzero(mapped))
        if n:
            r = np.linalg.norm(self._point, axis=2)
            index = np.full(self.shape, -1, np.int64)
            index[mapped] = np.arange(n)
            heads, tails = [], []
            for a, b in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                         ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
                ok = mapped[a] & mapped[b] & (np.abs(r[a] - r[b]) <= self.discontinuity * np.minimum(r[a], r[b]))
                heads.append(index[a][ok])
                tails.append(index[b][ok])
            i, j = np.concatenate(heads), np.concatenate(tails)
            graph = coo_matrix((np.ones(i.size, np.int8), (i, j)), shape=(n, n))
            _, comp = connected_components(graph, directed=False)
            labels[mapped] = comp
        self._segment_cache = (self._version, labels)
        return labels.copy()

    def border(self, *, min_hole_cells: int = 25, min_region_cells: int = 10) -> MapBorder:
        """The border of the map: mapped cells next to a large unmapped region.

        Parameters
        ----------
        min_hole_cells : int
            Unmapped 4-connected regions smaller than this (e.g. stereo dropouts inside
            a patch) count as interior holes, not as places to extend the map.
        min_region_cells : int
            Mapped 8-connected regions smaller than this (isolated specks) are ignored.

        Returns
        -------
        MapBorder
            Border cells with their outward direction: the normalised negative gradient
            of the filled map smoothed over 5 x 5 cells, in (d_az, d_el). The edge of
            the grid is not a border (nothing past it can be represented).

        References
        ----------
        .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5, step 1 ("points on the
           edge of the surface map").
        """
        min_hole_cells = _positive_int("min_hole_cells", min_hole_cells)
        min_region_cells = _positive_int("min_region_cells", min_region_cells)
        mapped = self._weight > 0
        lab, n = ndimage.label(mapped, structure=np.ones((3, 3), bool))
        if n:
            size = np.bincount(lab.ravel())
            size[0] = 0
            mapped = size[lab] >= min_region_cells
        lab, n = ndimage.label(~mapped)
        size = np.bincount(lab.ravel())
        size[0] = np.iinfo(np.int64).max
        filled = mapped | (size[lab] < min_hole_cells)
        open_ = ~filled
        near_open = np.zeros(self.shape, bool)
        near_open[:, :-1] |= open_[:, 1:]
        near_open[:, 1:] |= open_[:, :-1]
        near_open[:-1, :] |= open_[1:, :]
        near_open[1:, :] |= open_[:-1, :]
        rows, cols = np.nonzero(mapped & near_open)
        smooth = ndimage.uniform_filter(filled.astype(float), size=5, mode="nearest")
        g_row, g_col = np.gradient(smooth)
        # filled increases into the map; outward is down its gradient; el grows upwards (-row)
        out = np.stack([-g_col[rows, cols], g_row[rows, cols]], axis=1)
        # fallback for a vanishing gradient: the sum of offsets to open 4-neighbours
        fb = np.zeros_like(out)
        pad = np.pad(open_, 1, constant_values=False)
        fb[:, 0] = pad[rows + 1, cols + 2].astype(float) - pad[rows + 1, cols]
        fb[:, 1] = pad[rows, cols + 1].astype(float) - pad[rows + 2, cols + 1]
        norm = np.linalg.norm(out, axis=1)
        weak = norm < 1e-9
        out[weak] = fb[weak]
        norm = np.linalg.norm(out, axis=1)
        out = out / np.where(norm > 0, norm, 1.0)[:, None]
        P = self._point[rows, cols]
        return MapBorder(rows=rows, cols=cols, azimuth=self.azimuths[cols], elevation=self.elevations[rows],
                         outward=out, range=np.linalg.norm(P, axis=1), points_home=P, filled=filled)

    def predict_range(self, azimuth, elevation, *, neighbours: int = 100,
                      search_radius: float = math.radians(3.0), max_incidence: float = math.radians(80.0),
                      max_relative_change: float = 0.25, seed_cells=None, full_output: bool = False):
        """Range the map predicts along directions, also past its border.

        For each query direction the nearest mapped cell within ``search_radius``
        picks the surface patch (segment, see :meth:`segments`) to extend; the
        ``neighbours`` cells of that segment nearest to that cell (a disc about the
        border point) get a least-squares plane in 3-D
        (principal axes of their points), and the query ray from the home origin is
        intersected with it: the "depth and gradient" of nearby points (Section
        4.1.2). A planar surface is extrapolated exactly. When the fit is degenerate
        (the cells lie on a line), the ray meets the plane at more than
        ``max_incidence`` from its normal, behind the origin, or at a range that
        differs from the cells' mean range by more than ``max_relative_change``, the
        mean range of those cells is used instead (a frontal continuation).

        Parameters
        ----------
        azimuth, elevation : float or ndarray, rad
            Query directions (broadcast).
        neighbours : int
            Number of cells of the segment in the fit (default 100, a disc of about
            0.8 deg radius at 0.1 deg cells).
        search_radius : float, rad
            How far from the query the nearest mapped cell may be (not used with
            ``seed_cells``).
        max_incidence : float, rad
        max_relative_change : float
        seed_cells : (rows, cols) of int ndarray, optional
            One mapped cell per query whose surface patch is to be extended (e.g.
            the border point a target steps out from) instead of the query's nearest
            mapped cell; the nearest cell may belong to another surface across an
            unmapped gap.
        full_output : bool
            Return a :class:`RangePrediction` instead of the ranges.

        Returns
        -------
        range : float ndarray (broadcast shape), m
            NaN where no mapped cell lies within ``search_radius``.

        References
        ----------
        .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4.1.2 and 6.3
           ("extrapolates a depth value for that viewing direction based on nearby
           points in the depth map").
        """
        neighbours = _positive_int("neighbours", neighbours, minimum=3)
        search_radius = _positive_float("search_radius", search_radius)
        max_incidence = _positive_float("max_incidence", max_incidence)
        max_relative_change = _positive_float("max_relative_change", max_relative_change)
        az, el = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
        shape = az.shape
        az, el = az.ravel(), el.ravel()
        n_q = az.size
        out_r = np.full(n_q, np.nan)
        method = np.zeros(n_q, np.int8)
        n_used = np.zeros(n_q, np.int64)
        if seed_cells is not None:
            try:
                seed_rows, seed_cols = (np.asarray(v).ravel() for v in seed_cells)
            except (TypeError, ValueError):
                raise TypeError("seed_cells must be a pair (rows, cols) of grid indices") from None
            integer = np.issubdtype(seed_rows.dtype, np.integer) and np.issubdtype(seed_cols.dtype, np.integer)
            if seed_rows.shape != (n_q,) or seed_cols.shape != (n_q,) or not integer:
                raise ValueError(f"seed_cells must be two integer arrays of {n_q} grid indices (one per query)")
            if np.any((seed_rows < 0) | (seed_rows >= self.shape[0]) | (seed_cols < 0) | (seed_cols >= self.shape[1])):
                raise ValueError(f"seed_cells must lie inside the grid {self.shape}")
        if n_q and self.n_mapped:
            labels = self.segments()
            w = int(math.ceil(search_radius / self.resolution))
            dr, dc = np.mgrid[-w:w + 1, -w:w + 1]
            dr, dc = dr.ravel(), dc.ravel()
            h = int(math.ceil(math.sqrt(2.0 * neighbours / math.pi))) + 2
            hr, hc = np.mgrid[-h:h + 1, -h:h + 1]
            hr, hc = hr.ravel()[None, :], hc.ravel()[None, :]
            qc = (az - self.azimuth_min) / self.resolution - 0.5
            qr = (self.elevation_max - el) / self.resolution - 0.5
            finite = np.isfinite(qc) & np.isfinite(qr)
            chunk = max(1, 400_000 // dr.size)
            cos_incidence = math.cos(max_incidence)
            for s in range(0, n_q, chunk):
                sl = slice(s, min(n_q, s + chunk))
                fq = finite[sl]
                qr_s, qc_s = np.where(fq, qr[sl], -1e9), np.where(fq, qc[sl], -1e9)
                rr = np.round(qr_s).astype(np.int64)[:, None] + dr
                cc = np.round(qc_s).astype(np.int64)[:, None] + dc
                ingrid = (rr >= 0) & (rr < self.shape[0]) & (cc >= 0) & (cc < self.shape[1])
                rr_c, cc_c = np.clip(rr, 0, self.shape[0] - 1), np.clip(cc, 0, self.shape[1] - 1)
                lab = np.where(ingrid, labels[rr_c, cc_c], -1)
                cos_el = np.cos(el[sl])[:, None]
                dist2 = (rr - qr_s[:, None]) ** 2 + ((cc - qc_s[:, None]) * cos_el) ** 2
                dist2 = np.where((lab >= 0) & (dist2 <= w * w), dist2, np.inf)
                q_idx = np.arange(dist2.shape[0])
                if seed_cells is None:
                    nearest = np.argmin(dist2, axis=1)
                    has = np.isfinite(dist2[q_idx, nearest])
                    seed = lab[q_idx, nearest]
                    seed_r, seed_c = rr[q_idx, nearest], cc[q_idx, nearest]
                else:
                    seed_r, seed_c = seed_rows[sl].astype(np.int64), seed_cols[sl].astype(np.int64)
                    seed = labels[seed_r, seed_c]
                    has = fq & (seed >= 0)
                # the fit uses the segment's cells nearest to that cell (a disc about the
                # border, not a sliver facing the query)
                sr = seed_r[:, None] + hr
                sc = seed_c[:, None] + hc
                s_in = (sr >= 0) & (sr < self.shape[0]) & (sc >= 0) & (sc < self.shape[1])
                sr_c, sc_c = np.clip(sr, 0, self.shape[0] - 1), np.clip(sc, 0, self.shape[1] - 1)
                same = s_in & (labels[sr_c, sc_c] == seed[:, None]) & has[:, None]
                d_seed = np.where(same, hr ** 2 + (hc * cos_el) ** 2, np.inf)
                k = min(neighbours, d_seed.shape[1])
                pick = np.argpartition(d_seed, k - 1, axis=1)[:, :k]
                used = np.isfinite(np.take_along_axis(d_seed, pick, axis=1))
                pr = np.take_along_axis(sr_c, pick, axis=1)
                pc = np.take_along_axis(sc_c, pick, axis=1)
                P = self._point[pr, pc]                              # (q, k, 3)
                wts = used.astype(float)
                n = wts.sum(axis=1)
                safe_n = np.where(n > 0, n, 1.0)
                centroid = (P * wts[..., None]).sum(axis=1) / safe_n[:, None]
                D = (P - centroid[:, None, :]) * wts[..., None]
                cov = np.einsum("qki,qkj->qij", D, D) / safe_n[:, None, None]
                evals, evecs = np.linalg.eigh(cov)
                normal = evecs[:, :, 0]
                ranges_used = np.linalg.norm(P, axis=2)
                mean_range = (ranges_used * wts).sum(axis=1) / safe_n
                d = directions_from_angles(az[sl], el[sl])
                nd = np.einsum("qi,qi->q", normal, d)
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = np.einsum("qi,qi->q", normal, centroid) / nd
                spread_ok = np.sqrt(np.maximum(evals[:, 1], 0.0)) > 1.5 * mean_range * self.resolution
                plane_ok = (has & (n >= 3) & spread_ok & (np.abs(nd) >= cos_incidence) & (t > 0)
                            & (np.abs(t - mean_range) <= max_relative_change * mean_range))
                const_ok = has & (n >= 1) & ~plane_ok
                res_r = np.where(plane_ok, t, np.where(const_ok, mean_range, np.nan))
                out_r[sl] = res_r
                method[sl] = np.where(plane_ok, 1, np.where(const_ok, 2, 0))
                n_used[sl] = np.where(has, n, 0).astype(np.int64)
        if not full_output:
            return out_r.reshape(shape)
        P_out = directions_from_angles(az, el) * out_r[:, None]
        return RangePrediction(range=out_r.reshape(shape), points_home=P_out.reshape(shape + (3,)),
                               method=method.reshape(shape), n_used=n_used.reshape(shape))

    def points(self) -> MapPoints:
        """Every mapped cell as a point with provenance (row-major grid order)."""
        rows, cols = np.nonzero(self._weight > 0)
        P = self._point[rows, cols]
        az, el, r = angles_from_points(P)
        return MapPoints(points_home=P, azimuth=az, elevation=el, range=r, weight=self._weight[rows, cols],
                         fixation=self._fixation[rows, cols].astype(np.int64),
                         cue=self._cue[rows, cols].astype(np.int64),
                         count=self._count[rows, cols].astype(np.int64), rows=rows, cols=cols)

    # ---- export
    def to_point_cloud(self) -> np.ndarray:
        """(N, 3) float: the mapped points (m, home frame), in the order of :meth:`points`."""
        return self.points().points_home

    def to_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """A triangle mesh over the direction grid.

        Every 2 x 2 block of mapped cells gives two triangles, except across a depth
        discontinuity (a triangle is made only when its three cells belong to one
        segment, see :meth:`segments`).

        Returns
        -------
        vertices : (N, 3) float ndarray, m
            The points of :meth:`points`, in the same order.
        faces : (M, 3) int64 ndarray
            Vertex indices of each triangle, counter-clockwise as seen from home.
        """
        labels = self.segments()
        mapped = labels >= 0
        index = np.full(self.shape, -1, np.int64)
        index[mapped] = np.arange(int(np.count_nonzero(mapped)))
        a, b = index[:-1, :-1], index[:-1, 1:]
        c, d = index[1:, :-1], index[1:, 1:]
        la, lb, lc, ld = labels[:-1, :-1], labels[:-1, 1:], labels[1:, :-1], labels[1:, 1:]
        faces = []
        # (a b / c d), a top-left; seen from home (x right, el up) a-c-b is counter-clockwise
        for (p, q, s), (lp, lq, ls) in (((a, c, b), (la, lc, lb)), ((b, c, d), (lb, lc, ld))):
            ok = (lp >= 0) & (lp == lq) & (lp == ls)
            faces.append(np.stack([p[ok], q[ok], s[ok]], axis=1))
        faces = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        return self._point[mapped], faces

    def write_ply(self, path, *, faces: bool = True) -> Path:
        """Write the map as an ASCII PLY file (atomically).

        Vertices carry x, y, z (m, home frame), ``weight`` (summed confidence),
        ``fixation`` and ``cue`` (index into CUES, listed in a comment); with
        ``faces``, the triangles of :meth:`to_mesh` follow.

        Returns
        -------
        Path
            The file written.
        """
        path = Path(path)
        vertices, tri = self.to_mesh()
        if not faces:
            tri = np.zeros((0, 3), np.int64)
        mp = self.points()
        header = [
            "ply", "format ascii 1.0",
            "comment vsr composite surface map, home frame (x right, y down, z forward), metres",
            "comment cue index: " + " ".join(f"{i}={name}" for i, name in enumerate(CUES)),
            f"element vertex {len(vertices)}",
            "property double x", "property double y", "property double z",
            "property float weight", "property int fixation", "property uchar cue",
        ]
        if faces:
            header += [f"element face {len(tri)}", "property list uchar int vertex_indices"]
        header.append("end_header")
        buf = io.StringIO()
        buf.write("\n".join(header) + "\n")
        # str % tuple over tolist() columns: about twice as fast as np.savetxt
        columns = (vertices[:, 0].tolist(), vertices[:, 1].tolist(), vertices[:, 2].tolist(),
                   mp.weight.tolist(), mp.fixation.tolist(), mp.cue.tolist())
        for line in map("%.10g %.10g %.10g %.6g %d %d\n".__mod__, zip(*columns)):
            buf.write(line)
        if faces:
            for line in map("3 %d %d %d\n".__mod__, zip(*(tri[:, k].tolist() for k in range(3)))):
                buf.write(line)
        atomic_write_text(path, buf.getvalue())
        return path

    def to_pyvista(self, *, faces: bool = True):
        """The map as a ``pyvista.PolyData`` (points, optional triangles, point data).

        pyvista is imported here only, so the rest of the module never needs a 3-D
        stack. Point data: ``range`` (m), ``weight``, ``fixation``, ``cue``.
        """
        import pyvista as pv  # lazy: only notebooks' 3-D views need it

        vertices, tri = self.to_mesh()
        mp = self.points()
        if faces and len(tri):
            poly = pv.PolyData(vertices, np.column_stack([np.full(len(tri), 3), tri]).ravel())
        else:
            poly = pv.PolyData(vertices)
        poly.point_data["range"] = mp.range
        poly.point_data["weight"] = mp.weight
        poly.point_data["fixation"] = mp.fixation
        poly.point_data["cue"] = mp.cue
        return poly

    # ---- copy, save, load
    def copy(self) -> "SurfaceMap":
        """An independent copy (arrays and history)."""
        new = SurfaceMap.__new__(SurfaceMap)
        new.__dict__.update(self.__dict__)
        for name in ("_point", "_weight", "_dominant_weight", "_fixation", "_cue", "_count"):
            setattr(new, name, getattr(self, name).copy())
        new.history = list(self.history)
        new._segment_cache = None
        return new

    def save(self, path) -> Path:
        """Save to ``path`` (``.npz``, atomically): grid parameters and mapped cells only."""
        from vsrlib.common.files import save_array

        path = Path(path)
        if path.suffix != ".npz":
            raise ValueError(f"a surface map is saved as .npz, got {str(path)!r}")
        rows, cols = np.nonzero(self._weight > 0)
        meta = {"format_version": _FORMAT_VERSION, "azimuth_min": self.azimuth_min,
                "elevation_max": self.elevation_max, "shape": list(self.shape), "resolution": self.resolution,
                "relative_tolerance": self.relative_tolerance, "discontinuity": self.discontinuity,
                "history": [h.as_dict() for h in self.history]}
        return save_array(path.parent, path.stem, meta=np.array(json.dumps(meta)), rows=rows, cols=cols,
                          point=self._point[rows, cols], weight=self._weight[rows, cols],
                          dominant_weight=self._dominant_weight[rows, cols], fixation=self._fixation[rows, cols],
                          cue=self._cue[rows, cols], count=self._count[rows, cols])

    @classmethod
    def load(cls, path) -> "SurfaceMap":
        """Load a map written by :meth:`save`."""
        path = Path(path)
        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: cannot read a surface map: {e}") from None
        with data:
            if "meta" not in data:
                raise ValueError(f"{path}: not a surface map file (no 'meta' entry)")
            meta = json.loads(str(data["meta"]))
            if meta.get("format_version") != _FORMAT_VERSION:
                raise ValueError(f"{path}: surface map format {meta.get('format_version')!r}, "
                                 f"this code reads {_FORMAT_VERSION}")
            new = cls.__new__(cls)
            new.resolution = float(meta["resolution"])
            new.azimuth_min = float(meta["azimuth_min"])
            new.elevation_max = float(meta["elevation_max"])
            new.shape = tuple(int(v) for v in meta["shape"])
            new.relative_tolerance = float(meta["relative_tolerance"])
            new.discontinuity = float(meta["discontinuity"])
            new._point = np.zeros(new.shape + (3,))
            new._weight = np.zeros(new.shape)
            new._dominant_weight = np.zeros(new.shape)
            new._fixation = np.full(new.shape, -1, np.int32)
            new._cue = np.full(new.shape, -1, np.int8)
            new._count = np.zeros(new.shape, np.int32)
            rows, cols = data["rows"], data["cols"]
            new._point[rows, cols] = data["point"]
            new._weight[rows, cols] = data["weight"]
            new._dominant_weight[rows, cols] = data["dominant_weight"]
            new._fixation[rows, cols] = data["fixation"]
            new._cue[rows, cols] = data["cue"]
            new._count[rows, cols] = data["count"]
            new.history = [MergeReport(**h) for h in meta["history"]]
            new._version = 0
            new._segment_cache = None
        return new


# ------------------------------------------------------------------ occlusion (Figure 3)
@dataclass(frozen=True)
class OcclusionPrediction:
    """Occlusion regions predicted from the map for one head state (Figure 3).

    Attributes
    ----------
    bin_px : int
        Side of the square image bins the map was projected into (px).
    image_shape : (int, int)
        (height, width) of the camera images (px).
    left_labels, right_labels : (Hb, Wb) int ndarray
        Segment of the nearest map point projected into each bin, -1 for none.
    left_depth, right_depth : (Hb, Wb) float ndarray, m
        Its depth along the camera's optical axis, NaN for none.
    hidden_from_right : (Hb, Wb) bool ndarray
        Bins of the *left* image between two segments that are contiguous in the
        right image: scene the left camera may see and the right camera cannot.
    hidden_from_left : (Hb, Wb) bool ndarray
        The same for the right image.
    occluded : (n_el, n_az) bool ndarray
        Unmapped cells of the map's direction grid inside those regions.
    transitions : (K, 5) int ndarray
        The occlusions found: (image 0 left / 1 right, bin row, segment a,
        segment b, gap in bins), a left of b.
    """

    bin_px: int
    image_shape: tuple
    left_labels: np.ndarray
    right_labels: np.ndarray
    left_depth: np.ndarray
    right_depth: np.ndarray
    hidden_from_right: np.ndarray
    hidden_from_left: np.ndarray
    occluded: np.ndarray
    transitions: np.ndarray
    grid: tuple = field(repr=False)

    @property
    def any(self) -> bool:
        """Whether any occlusion region was found."""
        return bool(self.hidden_from_right.any() or self.hidden_from_left.any())

    @property
    def directions(self) -> np.ndarray:
        """(M, 2) float: (azimuth, elevation) in rad of the occluded map cells."""
        az0, el_top, res = self.grid
        rows, cols = np.nonzero(self.occluded)
        return np.stack([az0 + (cols + 0.5) * res, el_top - (rows + 0.5) * res], axis=1)

    def is_occluded(self, azimuth, elevation) -> np.ndarray:
        """Whether directions (rad, broadcast) fall in an occluded cell."""
        az0, el_top, res = self.grid
        az, el = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
        with np.errstate(invalid="ignore"):
            c = np.floor((az - az0) / res)
            r = np.floor((el_top - el) / res)
            inside = (c >= 0) & (c < self.occluded.shape[1]) & (r >= 0) & (r < self.occluded.shape[0])
        rr = np.where(inside, r, 0).astype(np.int64)
        cc = np.where(inside, c, 0).astype(np.int64)
        return inside & self.occluded[rr, cc]

    def pixel_mask(self, side: str) -> np.ndarray:
        """(H, W) bool over the full ``side`` image: pixels hidden from the other camera."""
        mask = self.hidden_from_right if check_side(side) == "left" else self.hidden_from_left
        full = np.repeat(np.repeat(mask, self.bin_px, axis=0), self.bin_px, axis=1)
        return full[: self.image_shape[0], : self.image_shape[1]]


def _zbuffer(P_home, labels, cam2home, zoom_m, image_shape, bin_px):
    """Nearest segment label and depth per image bin of the map's points."""
    P_cam = transform_points(invert_transform(cam2home), P_home)
    rc = project(P_cam, zoom_m)
    h, w = image_shape
    hb, wb = -(-h // bin_px), -(-w // bin_px)
    with np.errstate(invalid="ignore"):
        ok = (np.all(np.isfinite(rc), axis=1) & (rc[:, 0] >= -0.5) & (rc[:, 0] < h - 0.5)
              & (rc[:, 1] >= -0.5) & (rc[:, 1] < w - 0.5))
    br = np.floor((rc[ok, 0] + 0.5) / bin_px).astype(np.int64)
    bc = np.floor((rc[ok, 1] + 0.5) / bin_px).astype(np.int64)
    z = P_cam[ok, 2]
    key = br * wb + bc
    order = np.lexsort((z, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]] if order.size else np.zeros(0, bool)
    nearest = order[first]
    lab_img = np.full((hb, wb), -1, np.int64)
    dep_img = np.full((hb, wb), np.nan)
    lab_img.flat[key[nearest]] = labels[ok][nearest]
    dep_img.flat[key[nearest]] = z[nearest]
    return lab_img, dep_img


def _transitions(lab_img):
    """Consecutive labelled bins along each row whose labels differ: (row, col_a, col_b, la, lb)."""
    idx = np.flatnonzero(lab_img.ravel() >= 0)
    wb = lab_img.shape[1]
    rows, cols = np.divmod(idx, wb)
    same = rows[1:] == rows[:-1]
    la, lb = lab_img.flat[idx[:-1]], lab_img.flat[idx[1:]]
    sel = same & (la != lb)
    return rows[:-1][sel], cols[:-1][sel], cols[1:][sel], la[sel], lb[sel]


def predict_occlusion(surface_map: SurfaceMap, left_cam2home, right_cam2home, zoom_m: float, *,
                      image_shape=(SENSOR_PX, SENSOR_PX), bin_px: int | None = None, contiguity_bins: int = 1,
                      row_tolerance: int = 1, depth_samples: int = 5) -> OcclusionPrediction:
    """Predict occlusion regions by projecting the map onto both image planes (Figure 3).

    The map's points are projected (pinhole, :func:`vsrlib.common.optics.project`) into
    both cameras of a head state and z-buffered into square bins of ``bin_px``
    pixels, each keeping the segment (:meth:`SurfaceMap.segments`) of its nearest
    point. Along each bin row, consecutive labelled bins of two different segments
    a, b are a *transition*. When a and b are contiguous in one image (at most
    ``contiguity_bins`` empty bins between them, on the same bin row within
    ``row_tolerance``) and separated by a wider gap in the other, the gap in the
    other image is occluded: that camera sees scene there which the first cannot
    (Section 5, step 1: "the intervening region ... is assumed to be occluded").

    The occluded bins are turned into directions about home by casting their
    pixels' rays to depths sampled between the depths of the two bounding
    segments (the hidden scene lies between the occluder and the surface behind),
    and the unmapped map cells they fall in are marked; targets there are not
    chosen (:func:`vsrlib.observer.select.targets.select_target`).

    Parameters
    ----------
    surface_map : SurfaceMap
    left_cam2home, right_cam2home : (4, 4) float ndarray
        Camera-to-home transforms of the (candidate) head state.
    zoom_m : float, m
        Focal length of the lenses.
    image_shape : (int, int), px
        Image (height, width), default the 512 x 512 sensor.
    bin_px : int, px, optional
        Bin size; default 1.5 map cells as seen at this zoom, so that the projected
        cells leave no holes inside a segment.
    contiguity_bins : int
        Gap (in bins) up to which two segments count as contiguous.
    row_tolerance : int
        Bin rows of slack between the images (vertical disparity under vergence).
    depth_samples : int
        Depths sampled across an occluded gap.

    Returns
    -------
    OcclusionPrediction

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5, step 1 and Figure 3.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    cams = {"left": _check_transform("left_cam2home", left_cam2home),
            "right": _check_transform("right_cam2home", right_cam2home)}
    zoom_m = _positive_float("zoom_m", zoom_m)
    try:
        h, w = (int(v) for v in image_shape)
    except (TypeError, ValueError):
        raise TypeError(f"image_shape must be (height, width) in px, got {image_shape!r}") from None
    if h < 1 or w < 1:
        raise ValueError(f"image_shape must be positive, got {image_shape!r}")
    f_px = focal_length_px(zoom_m)
    if bin_px is None:
        bin_px = max(1, int(math.ceil(1.5 * f_px * surface_map.resolution)))
    bin_px = _positive_int("bin_px", bin_px)
    contiguity_bins = _positive_int("contiguity_bins", contiguity_bins, minimum=0)
    row_tolerance = _positive_int("row_tolerance", row_tolerance, minimum=0)
    depth_samples = _positive_int("depth_samples", depth_samples)
    mp = surface_map.points()
    seg = surface_map.segments()[mp.rows, mp.cols]
    views = {side: _zbuffer(mp.points_home, seg, cams[side], zoom_m, (h, w), bin_px) for side in cams}
    hb, wb = views["left"][0].shape
    occluded = np.zeros(surface_map.shape, bool)
    mapped = surface_map.mapped
    hidden = {}
    found = []
    n_seg = int(seg.max()) + 2 if seg.size else 2
    n_sub = max(1, int(math.ceil(2.0 * bin_px / (f_px * surface_map.resolution))))
    for image_code, (x_side, y_side) in enumerate((("left", "right"), ("right", "left"))):
        lab_x, dep_x = views[x_side]
        row_x, ca, cb, la, lb = _transitions(lab_x)
        row_y, ya, yb, ma, mb = _transitions(views[y_side][0])
        contiguous = (yb - ya - 1) <= contiguity_bins
        keys_y = [((row_y[contiguous] + k) * n_seg + ma[contiguous]) * n_seg + mb[contiguous]
                  for k in range(-row_tolerance, row_tolerance + 1)]
        keys_y = np.unique(np.concatenate(keys_y)) if keys_y else np.zeros(0, np.int64)
        gap = cb - ca - 1
        keys_x = (row_x * n_seg + la) * n_seg + lb
        sel = (gap > contiguity_bins) & np.isin(keys_x, keys_y)
        mask = np.zeros((hb, wb), bool)
        if np.any(sel):
            g_row, g_a, g_b, g_gap = row_x[sel], ca[sel], cb[sel], gap[sel]
            found.append(np.stack([np.full(g_row.size, image_code), g_row, la[sel], lb[sel], g_gap], axis=1))
            rep = np.repeat(np.arange(g_row.size), g_gap)
            offs = np.arange(rep.size) - np.repeat(np.cumsum(g_gap) - g_gap, g_gap)
            bins_r, bins_c = g_row[rep], g_a[rep] + 1 + offs
            mask[bins_r, bins_c] = True
            # rays through the occluded bins, at depths between the bounding segments
            z_a, z_b = dep_x[g_row, g_a][rep], dep_x[g_row, g_b][rep]
            sub = (np.arange(n_sub) + 0.5) / n_sub * bin_px - 0.5
            pr = bins_r[:, None, None] * bin_px + sub[None, :, None]
            pc = bins_c[:, None, None] * bin_px + sub[None, None, :]
            rays = pixel_directions(zoom_m, pr, pc)                    # (n, s, s, 3)
            frac = np.linspace(0.0, 1.0, depth_samples)
            z = z_a[:, None] + (z_b - z_a)[:, None] * frac[None, :]    # (n, d)
            P_cam = rays[:, :, :, None, :] * z[:, None, None, :, None]
            P_home = transform_points(cams[x_side], P_cam.reshape(-1, 3))
            az, el, _ = angles_from_points(P_home)
            rr, cc, inside = surface_map.cell_index(az, el)
            rr, cc = rr[inside], cc[inside]
            free = ~mapped[rr, cc]
            occluded[rr[free], cc[free]] = True
        hidden[x_side] = mask
    transitions = np.concatenate(found) if found else np.zeros((0, 5), np.int64)
    return OcclusionPrediction(
        bin_px=bin_px, image_shape=(h, w), left_labels=views["left"][0], right_labels=views["right"][0],
        left_depth=views["left"][1], right_depth=views["right"][1], hidden_from_right=hidden["left"],
        hidden_from_left=hidden["right"], occluded=occluded, transitions=transitions.astype(np.int64),
        grid=(surface_map.azimuth_min, surface_map.elevation_max, surface_map.resolution))


def line_of_sight_blocked(surface_map: SurfaceMap, P_home, viewpoint, *, angular_radius: float | None = None,
                          depth_margin: float = 0.05, min_points: int = 2) -> np.ndarray:
    """Whether the map hides points from a viewpoint (an optic point).

    A point is hidden when at least ``min_points`` map points lie within
    ``angular_radius`` of the line of sight from the viewpoint to it and nearer
    than its distance by more than ``depth_margin`` (relative). This is the check of
    Section 6.3: "the system compares this scene location with its internal surface
    map, and detects the occlusion before focusing the right camera".

    Parameters
    ----------
    surface_map : SurfaceMap
    P_home : (3,) or (M, 3) float ndarray, m
        Points to test, home frame.
    viewpoint : (3,) or (4, 4) float ndarray
        The optic point in the home frame (m), or a camera-to-home transform whose
        origin is used (orientation does not matter: the test is not limited to the
        camera's field of view).
    angular_radius : float, rad, optional
        Default: the map's resolution (points of a mapped surface are at most
        about 0.7 of a cell apart as seen along a line of sight).
    depth_margin : float
        Relative distance margin (default 5%).
    min_points : int
        Occluding points needed (so that one outlier does not hide a target).

    Returns
    -------
    blocked : bool ndarray, shape (M,) (or a bool for a single point)

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 5 (step 1) and 6.3.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    Q = _float_array("P_home", P_home)
    single = Q.shape == (3,)
    Q = Q.reshape(1, 3) if single else Q
    if Q.ndim != 2 or Q.shape[1] != 3 or not np.all(np.isfinite(Q)):
        raise ValueError(f"P_home must be finite with shape (3,) or (M, 3), got {np.shape(P_home)}")
    V = _float_array("viewpoint", viewpoint)
    if V.shape == (4, 4):
        V = _check_transform("viewpoint", V)[:3, 3]
    elif V.shape != (3,) or not np.all(np.isfinite(V)):
        raise ValueError(f"viewpoint must be a point (3,) or a 4 x 4 cam2home transform, got shape {V.shape}")
    radius = surface_map.resolution if angular_radius is None else _positive_float("angular_radius", angular_radius)
    depth_margin = _positive_float("depth_margin", depth_margin, allow_zero=True)
    min_points = _positive_int("min_points", min_points)
    blocked = count_occluders(surface_map.to_point_cloud(), Q, V, radius, depth_margin) >= min_points
    return bool(blocked[0]) if single else blocked


def count_occluders(cloud: np.ndarray, Q: np.ndarray, V: np.ndarray, radius: float, depth_margin: float):
    """Per point of Q (M, 3), m: map points (cloud) within ``radius`` (rad) of its line of sight from V, nearer."""
    M = cloud - V
    dist_m = np.linalg.norm(M, axis=1)
    U = M / np.where(dist_m > 0, dist_m, 1.0)[:, None]
    Qv = Q - V
    dist_q = np.linalg.norm(Qv, axis=1)
    W = Qv / np.where(dist_q > 0, dist_q, 1.0)[:, None]
    cos_r = math.cos(radius)
    counts = np.zeros(len(Q), np.int64)
    chunk = max(1, 4_000_000 // max(1, len(Q)))
    for s in range(0, len(M), chunk):
        Us, ds = U[s:s + chunk], dist_m[s:s + chunk]
        near_line = (Us @ W.T) >= cos_r
        nearer = ds[:, None] < dist_q[None, :] * (1.0 - depth_margin)
        counts += np.count_nonzero(near_line & nearer, axis=0)
    return counts
