"""Targets in the unknown field where the map's border offers none (criterion 8 of Section 4.1.2).

The paper chooses every target on the edge of the composite map (Section 5, step 1), so
its loop has nothing to choose from before the first patch exists or after every border
direction has been mapped, occluded or tried. The loop then stopped, although much of the
field was unknown and in reach: a first fixation that found no focus peak (a blank board
at the image centre, objects nearer than the focus calibration) ended the run with an
empty map, and a map whose border was used up ("no target left") ended it with most of
the field unmapped.

Here the loop looks instead at the field itself. The candidate viewing directions are a
lattice over the field of interest at the spacing of half the wide view (so neighbouring
views overlap by half), including directions on the field's edge, whose view reaches into
the field although half of it lies outside. Each is scored by criterion 8 ("choose the next
fixation point so as to uncover as much as possible of the currently unknown part of the
visual field"): U, the share of its view at 17.5 mm that is unknown (neither mapped, nor
predicted hidden, nor searched in vain) and inside the field, as
:func:`vsrlib.observer.select.targets.unmapped_view_fraction` counts it ('view'); and by
criterion 1, the angle from the current fixation point. The range is unknown there, so
the target lies on the direction at a nominal range (the map's median range, or the middle
of the focus calibration's span while the map is empty); the loop then ranges the left
image centre by focus before fixating, as the paper does for its first target.

A direction is *reachable* while its view would uncover at least ``min_new_cells`` unknown
cells and it has not been tried; when none is left, the reachable field is mapped and the
loop says so.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4.1.2 (criteria 1 and 8),
   5 (step 1) and 6.3 (the first target, located by focus).
"""

from __future__ import annotations

import math

import numpy as np

from vsrlib.common import head as _head
from vsrlib.common.validate import check_number
from vsrlib.observer.map.field import check_field, directions_from_angles
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.observer.select.targets import (DEFAULT_K2_PER_RAD, DEFAULT_K4, WIDE_VIEW_HALF_WIDTH_RAD, TargetChoice,
                                            _exclusions, symmetric_fixation, unmapped_view_fraction)

__all__ = ["EXPLORATION_METHOD", "exploration_directions", "working_distances", "nominal_range",
           "select_exploration_target"]

EXPLORATION_METHOD = "exploration"
"""``prediction_method`` of a target chosen in the unknown field (its range is nominal)."""


def exploration_directions(field, *, spacing: float = WIDE_VIEW_HALF_WIDTH_RAD) -> tuple[np.ndarray, np.ndarray]:
    """A lattice of viewing directions over ``field``, its edges included (rad).

    Parameters
    ----------
    field : (az_min, az_max, el_min, el_max), rad
    spacing : float, rad
        Largest step between neighbours (0.5 to 45 deg); the lattice divides each side of
        the field into equal steps no longer than this.

    Returns
    -------
    azimuth, elevation : (N,) float ndarray, rad
        Row-major (elevation from the top down, azimuth left to right).
    """
    az0, az1, el0, el1 = check_field(field)
    spacing = check_number("spacing", spacing, lo=math.radians(0.5), hi=math.radians(45.0))
    az = np.linspace(az0, az1, max(int(math.ceil((az1 - az0) / spacing - 1e-9)), 1) + 1)
    el = np.linspace(el1, el0, max(int(math.ceil((el1 - el0) / spacing - 1e-9)), 1) + 1)
    grid_el, grid_az = np.meshgrid(el, az, indexing="ij")
    return grid_az.ravel(), grid_el.ravel()


def working_distances(focus_calibration) -> np.ndarray:
    """Distances (m) a focus calibration covers: those it was measured at.

    A datasheet model (no measured distances) gives the distances in focus at a quarter
    and three quarters of the focus motor's travel.

    Parameters
    ----------
    focus_calibration : vsrlib.observer.cues.calibration.FocusCalibration

    Returns
    -------
    (K,) float ndarray, m
        Finite and positive.
    """
    d = np.asarray(focus_calibration.distances_m, float)
    if d.size == 0:
        d = np.asarray([focus_calibration.distance(_head.FOCUS_STEPS * q) for q in (0.25, 0.75)], float)
    return d[np.isfinite(d) & (d > 0)]


def nominal_range(surface_map: SurfaceMap, calibration_distances_m) -> float:
    """Range (m) to place a target whose range nothing predicts.

    The median range of the mapped cells; while the map is empty, the geometric middle of
    the distances the focus calibration was measured over (the working range the observer
    was set up for).

    Parameters
    ----------
    surface_map : SurfaceMap
    calibration_distances_m : (K,) array_like of float, m
        Positive distances (e.g. ``FocusCalibration.distances_m`` at the fixation zoom).
    """
    ranges = surface_map.range_grid()[surface_map.mapped]
    if ranges.size:
        return float(np.median(ranges))
    d = np.asarray(calibration_distances_m, float)
    if d.size == 0 or not np.all(np.isfinite(d) & (d > 0)):
        raise ValueError(f"calibration_distances_m must be positive finite distances (m), got {d.tolist()!r}")
    return float(math.sqrt(d.min() * d.max()))


def _candidate_mask(azimuth, elevation, *, exclude_home, exclude_radius) -> tuple[np.ndarray, dict]:
    """Directions within the travel limits and away from the excluded ones, and the counts dropped."""
    limits = (np.abs(azimuth) > _head.PAN_LIMIT_RAD) | (np.abs(elevation) > _head.TILT_LIMIT_RAD)
    exclude_dirs, radii = _exclusions(exclude_home, exclude_radius)     # checked as select_target checks them
    excluded = np.zeros(azimuth.shape, bool)
    if exclude_dirs is not None and len(exclude_dirs):
        excluded = np.any(directions_from_angles(azimuth, elevation) @ exclude_dirs.T >= np.cos(radii), axis=1)
    skipped = {"limits": int(np.count_nonzero(limits)), "excluded": int(np.count_nonzero(excluded & ~limits))}
    return ~limits & ~excluded, skipped


def select_exploration_target(surface_map: SurfaceMap, current_fixation_home, *, field, range_m: float,
                              avoid=None, exclude_home=None, exclude_radius=math.radians(0.75),
                              k2: float = DEFAULT_K2_PER_RAD, k4: float = DEFAULT_K4, min_new_cells: int = 1000,
                              spacing: float = WIDE_VIEW_HALF_WIDTH_RAD,
                              view_half_width: float = WIDE_VIEW_HALF_WIDTH_RAD) -> TargetChoice:
    """The lattice direction whose view uncovers most of the unknown field (criteria 8 and 1).

    Parameters
    ----------
    surface_map : SurfaceMap
    current_fixation_home : (3,) float ndarray or None, m
        Pi; None before the first fixation (the angle is then taken from straight ahead).
    field : (az_min, az_max, el_min, el_max), rad
    range_m : float, m
        The target's nominal range (:func:`nominal_range`), 0.1 to 1000 m.
    avoid : (n_el, n_az) bool ndarray, optional
        Directions known hidden or searched in vain: they do not count as unknown.
    exclude_home : (M, 3) float ndarray, m, optional
        Directions tried before; lattice directions within ``exclude_radius`` are dropped.
    exclude_radius : float or (M,) float ndarray, rad
    k2 : float, 1/rad
        Weight of the angle from Pi (criterion 1).
    k4 : float
        Weight of 1 - U (criterion 8); the candidates are ranked by k4 (1 - U) + k2 A(T, Pi).
    min_new_cells : int
        A direction counts only if its view would uncover at least this many unknown cells.
    spacing, view_half_width : float, rad
        The lattice step (:func:`exploration_directions`) and the view's half-width.

    Returns
    -------
    TargetChoice
        ``prediction_method`` :data:`EXPLORATION_METHOD`; ``found`` False when no reachable
        direction is left (``reason`` says so: the reachable field is mapped).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 4.1.2 (criteria 1 and 8).
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    bounds = check_field(field)
    range_m = check_number("range_m", range_m, lo=0.1, hi=1000.0)
    min_new_cells = check_number("min_new_cells", min_new_cells, lo=0, integer=True)
    k2, k4 = check_number("k2", k2, lo=0.0), check_number("k4", k4, lo=0.0)
    az, el = exploration_directions(bounds, spacing=spacing)
    ok, skipped = _candidate_mask(az, el, exclude_home=exclude_home, exclude_radius=exclude_radius)
    U = unmapped_view_fraction(surface_map, az, el, half_width=view_half_width, field=bounds, per="view",
                               exclude=avoid)
    n_view = max(math.floor(2 * view_half_width / surface_map.resolution), 1) ** 2
    enough = U * n_view >= max(min_new_cells, 1)
    skipped["mapped"] = int(np.count_nonzero(ok & ~enough))
    valid = np.flatnonzero(ok & enough)
    common = dict(weights=(0.0, k2, 0.0), k4=k4, candidates_considered=int(az.size), candidates_valid=int(valid.size),
                  candidates_tried=int(min(valid.size, 1)), skipped=skipped, prediction_method=EXPLORATION_METHOD)
    if valid.size == 0:
        return TargetChoice(found=False, reason=f"the reachable field is mapped: no untried view of the field "
                                                f"would uncover {min_new_cells} unknown cells", **common)
    directions = directions_from_angles(az[valid], el[valid])
    Pi = np.array([0.0, 0.0, 1.0]) if current_fixation_home is None else np.asarray(current_fixation_home, float)
    A_i = np.arccos(np.clip(directions @ (Pi / np.linalg.norm(Pi)), -1.0, 1.0))
    score = k4 * (1.0 - U[valid]) + k2 * A_i
    best = int(np.argmin(score))          # ties: the first in lattice order
    target = range_m * directions[best]
    pan, tilt, vergence = symmetric_fixation(target)
    return TargetChoice(
        found=True, reason=f"the unknown field: the view uncovering most ({U[valid][best]:.0%} of a view) "
                           f"at a nominal range of {range_m:.2f} m",
        target_home=target, target_azimuth=pan, target_elevation=tilt, target_range=range_m, vergence=vergence,
        angle_current_rad=float(A_i[best]), terms=(0.0, float(k2 * A_i[best]), 0.0),
        f=float(k2 * A_i[best]), unmapped_fraction=float(U[valid][best]),
        term_unmapped=float(k4 * (1.0 - U[valid][best])), score=float(score[best]), **common)
