"""The composite surface map in the home frame: cells of directions, merging, border.

Each fixation yields a local surface patch (:mod:`vsrlib.observer.map.patch`). Section 5,
step 3.3 of the paper merges it into an evolving composite map "by simple rigid
rotations and translations of 3D surface patches to a home coordinate system"; step 1
examines that map for occlusions (Figure 3, :mod:`vsrlib.observer.map.occlusion`) and
for its border, from which the next target is chosen
(:mod:`vsrlib.observer.select.targets`, with ranges extrapolated past the border by
:mod:`vsrlib.observer.map.range_prediction`). The map's files are
:mod:`vsrlib.observer.map.io`.

Representation
--------------
The map is a regular grid of *directions about the home origin*
(:mod:`vsrlib.observer.map.field`): azimuth positive to the right (+x), elevation
positive up (-y). Row 0 of the grid is the highest elevation and column 0 the smallest
azimuth, so a grid displays like an image. A cell holds at most one surface estimate
(the nearest visible surface along that direction, as any range image does): the
confidence-weighted mean 3-D point of the contributions accepted into it, their summed
confidence (the cell's *weight*), the number of patches merged into it, and the
provenance of its dominant contribution. 0.1 deg cells over the default extent (azimuth
-45..45 deg, elevation -25..25 deg) are 450 000 cells;
:meth:`SurfaceMap.for_travel_range` spans the whole pan and tilt travel plus the widest
field of view (about 1.7 million cells). Storage is dense (49 bytes a cell) so every
operation is a vectorised array operation.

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

Fusion by uncertainty (``fusion="inverse_variance"``, an option)
----------------------------------------------------------------
Each point then carries the standard deviation of its range (``SurfacePatch.sigma_m``,
the cue's own: for stereo, from the disparity's precision). A point weighs
``confidence / sigma²``; a patch's estimate of a cell is the weighted mean of its
inliers and its precision (the cell's weight, 1/m²) the *mean* of their weights, not the
sum: neighbouring pixels of one patch share their matching windows, so their errors are
taken as fully correlated (the conservative choice; summing would claim a cell of 25
pixels is five times more precise than one pixel). Two estimates of a cell agree when
their ranges differ by at most :data:`AGREEMENT_SIGMAS` combined standard deviations;
they are then fused by inverse variance (the weights add). A gross disagreement is never
averaged: the more precise estimate keeps or takes the cell, and the count says which.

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

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from vsrlib.common import head as _head
from vsrlib.common.validate import check_number
from vsrlib.observer.map.field import angles_from_points, check_angle_range, check_field
from vsrlib.observer.map.patch import CUES, SurfacePatch

__all__ = ["DEFAULT_RESOLUTION_RAD", "CELL_ARRAYS", "FUSIONS", "AGREEMENT_SIGMAS", "MergeReport", "MapPoints",
           "MapBorder", "SurfaceMap"]

DEFAULT_RESOLUTION_RAD = math.radians(0.1)
"""Default cell size of the direction grid (rad), 0.1 deg."""

CELL_ARRAYS = ("point", "weight", "dominant_weight", "fixation", "cue", "count")
"""Names of the per-cell state arrays (:meth:`SurfaceMap.mapped_cells`)."""

FUSIONS = ("confidence", "inverse_variance")
"""How a cell's estimates are fused: by summed confidence (the default) or by inverse variance."""
AGREEMENT_SIGMAS = 3.0
"""Inverse-variance fusion: two estimates agree within this many combined standard deviations."""

_MIN_RANGE_M = 1e-6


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


# ---------------------------------------------------------------------- merging steps
def _patch_points_in_grid(surface_map: "SurfaceMap", patch: SurfacePatch):
    """The patch's usable points as (cell, range, weight, point), sorted by cell then range.

    The weight is the point's confidence, over its range variance for a map that fuses by
    inverse variance.

    Returns those arrays (flat cell index ``row * n_az + col``) and the number of
    points that fell outside the grid.
    """
    az, el, r = angles_from_points(patch.points_home)
    rows, cols, inside = surface_map.cell_index(az, el)
    w = patch.confidence
    if surface_map.fusion == "inverse_variance":   # confidence over variance (1/m²)
        w = w / patch.sigma_m ** 2
    keep = inside & (w > 0) & (r > _MIN_RANGE_M)
    n_outside = int(np.count_nonzero(~inside))
    cell = rows[keep] * surface_map.shape[1] + cols[keep]
    r, w, P = r[keep], w[keep], patch.points_home[keep]
    order = np.lexsort((r, cell))
    return cell[order], r[order], w[order], P[order], n_outside


def _consistent_cell_estimates(cell, r, w, P, tolerance: float):
    """One estimate per cell from a patch's points grouped by cell (sorted by range).

    The points within ``tolerance`` (relative) of the cell's confidence-weighted median
    range are averaged with their confidences; the others are inconsistent.

    Returns
    -------
    cells : (G,) int ndarray
        Flat index of each cell.
    weights : (G,) float ndarray
        Summed confidence of its inliers.
    points : (G, 3) float ndarray, m
        Their weighted mean.
    n_inconsistent : int
    inliers : (G,) int ndarray
        The number of inliers of each cell.
    """
    first = np.r_[True, cell[1:] != cell[:-1]]
    starts = np.flatnonzero(first)
    ends = np.r_[starts[1:], cell.size] - 1
    group = np.cumsum(first) - 1
    # weighted median range per cell: first point whose cumulative weight reaches half
    cw = np.cumsum(w)
    total = cw[ends] - cw[starts] + w[starts]
    median_at = np.searchsorted(cw, cw[starts] - w[starts] + 0.5 * total, side="left")
    r_median = r[np.clip(median_at, starts, ends)]
    inlier = np.abs(r - r_median[group]) <= tolerance * r_median[group]
    wi = np.where(inlier, w, 0.0)
    n_groups = starts.size
    w_new = np.bincount(group, weights=wi, minlength=n_groups)
    P_new = np.stack([np.bincount(group, weights=wi * P[:, k], minlength=n_groups) for k in range(3)],
                     axis=1) / w_new[:, None]
    n_inliers = np.bincount(group, weights=inlier.astype(float), minlength=n_groups).astype(int)
    return cell[starts], w_new, P_new, int(np.count_nonzero(~inlier)), n_inliers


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
    fusion : {'confidence', 'inverse_variance'}
        How estimates of a cell are weighed and fused (see the module docstring):
        by confidence (the default), or by inverse variance, each patch then carrying
        ``sigma_m``; the cells' weights are then precisions (1/m²).

    See Also
    --------
    vsrlib.observer.map.range_prediction.predict_range : ranges along directions, past the border.
    vsrlib.observer.map.occlusion.predict_occlusion : occlusion regions by projection (Figure 3).
    vsrlib.observer.map.io.save_map, vsrlib.observer.map.io.load_map : the map's ``.npz`` file.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4 and 5 (step 3.3).
    """

    def __init__(self, *, azimuth_range=(math.radians(-45.0), math.radians(45.0)),
                 elevation_range=(math.radians(-25.0), math.radians(25.0)),
                 resolution: float = DEFAULT_RESOLUTION_RAD, relative_tolerance: float = 0.02,
                 discontinuity: float = 0.05, fusion: str = "confidence"):
        self.resolution = check_number("resolution", resolution, lo=0, lo_open=True)
        if self.resolution > math.radians(5.0):
            raise ValueError(f"resolution must be at most 5 deg (0.0873 rad), got {resolution!r} "
                             "(angles are in radians)")
        az0, az1 = check_angle_range("azimuth_range", azimuth_range, math.pi)
        el0, el1 = check_angle_range("elevation_range", elevation_range, math.pi / 2)
        self.relative_tolerance = check_number("relative_tolerance", relative_tolerance, lo=0, lo_open=True)
        self.discontinuity = check_number("discontinuity", discontinuity, lo=0, lo_open=True)
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
        self.fusion = fusion
        n_az = int(math.ceil((az1 - az0) / self.resolution - 1e-6))
        n_el = int(math.ceil((el1 - el0) / self.resolution - 1e-6))
        if n_az * n_el > 20_000_000:
            raise ValueError(f"direction grid of {n_el} x {n_az} cells is too large (max 2e7); "
                             "use a coarser resolution or a smaller extent")
        self.azimuth_min = az0
        self.elevation_max = el1
        self.shape = (n_el, n_az)
        self._allocate_cells()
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

        References
        ----------
        .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5, step 3.3.
        """
        if not isinstance(patch, SurfacePatch):
            raise TypeError(f"add_patch needs a SurfacePatch, got {type(patch).__name__}")
        inverse_variance = self.fusion == "inverse_variance"
        if inverse_variance and patch.sigma_m is None:
            raise ValueError("this map fuses by inverse variance: the patch needs sigma_m (each point's range "
                             "standard deviation, m)")
        cell, r, w, P, n_outside = _patch_points_in_grid(self, patch)
        if cell.size == 0:
            report = MergeReport(patch.fixation, patch.cue, len(patch), n_outside, 0, 0, 0, 0, 0, 0)
            self.history.append(report)
            return report
        cells, w_new, P_new, n_inconsistent, n_inliers = _consistent_cell_estimates(cell, r, w, P,
                                                                                    self.relative_tolerance)
        if inverse_variance:    # the points' errors taken as fully correlated: the mean precision
            w_new = w_new / np.maximum(n_inliers, 1)
        rr, cc = np.divmod(cells, self.shape[1])
        empty, agree, replace, reject = self._merge_cell_estimates(rr, cc, w_new, P_new, patch.fixation,
                                                                   CUES.index(patch.cue))
        self._version += 1
        report = MergeReport(
            fixation=patch.fixation, cue=patch.cue, n_points=len(patch), n_outside=n_outside,
            n_inconsistent=n_inconsistent, n_cells=int(cells.size), n_new=int(np.count_nonzero(empty)),
            n_merged=int(np.count_nonzero(agree)), n_replaced=int(np.count_nonzero(replace)),
            n_rejected=int(np.count_nonzero(reject)))
        self.history.append(report)
        return report

    def _merge_cell_estimates(self, rr, cc, w_new, P_new, fixation: int, cue_code: int):
        """Merge one patch's cell estimates into cells (rr, cc); masks (empty, agree, replace, reject)."""
        tol = self.relative_tolerance
        W_old = self._weight[rr, cc]
        P_old = self._point[rr, cc]
        r_old = np.linalg.norm(P_old, axis=1)
        r_new = np.linalg.norm(P_new, axis=1)
        empty = W_old <= 0
        if self.fusion == "inverse_variance":
            with np.errstate(divide="ignore"):
                bound = AGREEMENT_SIGMAS * np.sqrt(1.0 / np.where(empty, 1.0, W_old) + 1.0 / w_new)
        else:
            bound = tol * r_old
        agree = ~empty & (np.abs(r_new - r_old) <= bound)
        replace = ~empty & ~agree & (w_new > W_old)
        reject = ~empty & ~agree & ~replace
        take = empty | replace
        tr, tc = rr[take], cc[take]
        self._point[tr, tc] = P_new[take]
        self._weight[tr, tc] = w_new[take]
        self._dominant_weight[tr, tc] = w_new[take]
        self._fixation[tr, tc] = fixation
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
        self._fixation[dr, dc] = fixation
        self._cue[dr, dc] = cue_code
        return empty, agree, replace, reject

    # ---- queries
    def field_mask(self, field) -> np.ndarray:
        """(n_el, n_az) bool: the cells whose centres lie inside ``field`` (az_min, az_max, el_min, el_max), rad."""
        az0, az1, el0, el1 = check_field(field)
        el, az = self.elevations, self.azimuths
        return ((el >= el0) & (el <= el1))[:, None] & ((az >= az0) & (az <= az1))[None, :]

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
        min_hole_cells = check_number("min_hole_cells", min_hole_cells, lo=1, integer=True)
        min_region_cells = check_number("min_region_cells", min_region_cells, lo=1, integer=True)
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

    # ---- copy
    def copy(self) -> "SurfaceMap":
        """An independent copy (arrays and history)."""
        new = SurfaceMap.__new__(SurfaceMap)
        new.__dict__.update(self.__dict__)
        for name in CELL_ARRAYS:
            setattr(new, "_" + name, getattr(self, "_" + name).copy())
        new.history = list(self.history)
        new._segment_cache = None
        return new

    # ---- the cells' state, for the map's other modules
    @property
    def cell_points(self) -> np.ndarray:
        """(n_el, n_az, 3) float, read-only view: each cell's point (m, home), zeros where unmapped.

        For queries that gather many cells (:mod:`vsrlib.observer.map.range_prediction`)
        without the copy :meth:`point_grid` makes.
        """
        view = self._point.view()
        view.flags.writeable = False
        return view

    def mapped_cells(self) -> dict[str, np.ndarray]:
        """The state of every mapped cell, in row-major grid order.

        Returns
        -------
        dict
            ``rows``, ``cols`` (int ndarray, grid indices) and one array per name of
            :data:`CELL_ARRAYS` in its storage dtype: ``point`` (N, 3) float (m, home),
            ``weight`` and ``dominant_weight`` (N,) float, ``fixation`` (N,) int32,
            ``cue`` (N,) int8, ``count`` (N,) int32. Copies.
        """
        rows, cols = np.nonzero(self._weight > 0)
        return {"rows": rows, "cols": cols, **{name: getattr(self, "_" + name)[rows, cols] for name in CELL_ARRAYS}}

    @classmethod
    def from_mapped_cells(cls, cells: dict, *, azimuth_min: float, elevation_max: float, shape,
                          resolution: float, relative_tolerance: float, discontinuity: float,
                          history=(), fusion: str = "confidence") -> "SurfaceMap":
        """A map rebuilt from its grid parameters and :meth:`mapped_cells` (e.g. read from a file).

        Parameters
        ----------
        cells : dict
            ``rows``, ``cols`` and the arrays of :data:`CELL_ARRAYS`, as
            :meth:`mapped_cells` returns them.
        azimuth_min, elevation_max : float, rad
            The grid's left and top edges.
        shape : (int, int)
            (n_el, n_az) cells.
        resolution : float, rad
        relative_tolerance, discontinuity : float
            The merge and segmentation parameters (see the class).
        history : sequence of MergeReport
        fusion : {'confidence', 'inverse_variance'}

        Notes
        -----
        The parameters are taken as given (they come from a map that was valid), so the
        grid is exactly the saved one, not re-derived from an extent.
        """
        new = cls.__new__(cls)
        new.resolution = float(resolution)
        new.azimuth_min = float(azimuth_min)
        new.elevation_max = float(elevation_max)
        new.shape = tuple(int(v) for v in shape)
        new.relative_tolerance = float(relative_tolerance)
        new.discontinuity = float(discontinuity)
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
        new.fusion = fusion
        new._allocate_cells()
        rows, cols = cells["rows"], cells["cols"]
        for name in CELL_ARRAYS:
            getattr(new, "_" + name)[rows, cols] = cells[name]
        new.history = list(history)
        new._version = 0
        new._segment_cache = None
        return new

    def _allocate_cells(self):
        """Empty per-cell arrays for :attr:`shape` (the names of CELL_ARRAYS, underscored)."""
        n_el, n_az = self.shape
        self._point = np.zeros((n_el, n_az, 3))
        self._weight = np.zeros((n_el, n_az))
        self._dominant_weight = np.zeros((n_el, n_az))
        self._fixation = np.full((n_el, n_az), -1, np.int32)
        self._cue = np.full((n_el, n_az), -1, np.int8)
        self._count = np.zeros((n_el, n_az), np.int32)
