"""Visual target selection on the border of the composite surface map (Section 4.1.2).

The next target P minimises

    f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0)

over points on the edge of the surface map (Section 5, step 1: "the system calculates
the value of the function for points on the edge of the surface map since depth
information is available only for points on the surface map"). R is the distance of
P from the camera platform (m), A(Q1, Q2) the angle between two 3-D points as seen
from the platform (rad), Pi the current fixation point and P0 the first. The first
term scans near objects before far ones (criterion 6, fewer unpredicted occlusions),
the second keeps camera movements short (criterion 1), the third grows the map
outward from the point of departure (criterion 7).

After the minimum is found the system "selects a view orientation past the edge of
the surface map, estimates depth for this scene area, and aims the cameras at that
point": here a step of about 1 deg (Section 6.3) outward from the border point, with
the range the map extrapolates there (:func:`vsrlib.observer.map.range_prediction.predict_range`),
so that the new patch overlaps the map.

Criterion 8 of Section 4.1.2 ("choose the next fixation point so as to uncover as much as
possible of the currently unknown part of the visual field") can be added to the ranking
with ``k4``: candidates are then ranked by f + k4 (1 - U), U the unmapped share of the
field in the wide view about the new viewing direction (:func:`unmapped_view_fraction`);
the paper's f and its three terms are still reported as such.

Criteria 2 ("2D image characteristics") and 5 ("object boundaries"), which the paper left
for "a later version", can be added the same way with ``k5`` and ``k6``
(:mod:`vsrlib.observer.select.image_structure`): k5 (1 - S2), S2 the texture the last wide
left image shows about the candidate, and k6 (1 - S5), S5 1 when the candidate's border
cell lies on the nearer side of an object boundary in the map and 0 on the farther side
(0.5 off any boundary). Both weights default to 0, the paper's and the loop's ranking.
Criterion 3 (temporal change) needs a moving scene and is not built.

The platform centre is the home origin (pan and tilt rotate about it), so ranges and
angles are taken about the home origin. To fixate a target symmetrically, as the
paper did, the platform pans to its azimuth and tilts to its elevation, and each
camera verges inward by atan(baseline / 2 / distance).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4.1.2, 5 (step 1) and 6.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vsrlib.common import head as _head
from vsrlib.common.head import ZOOM_MIN_M
from vsrlib.common.validate import check_number, check_point3
from vsrlib.observer.map.field import check_field, directions_from_angles
from vsrlib.observer.map.checks import check_rigid_transform
from vsrlib.observer.map.occlusion import OcclusionPrediction, count_occluders
from vsrlib.observer.map.range_prediction import RangePrediction, predict_range
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.observer.select.image_structure import (DEFAULT_BOUNDARY_RADIUS_RAD, boundary_score, check_image,
                                                    image_structure_score)

__all__ = ["DEFAULT_K1_PER_M", "DEFAULT_K2_PER_RAD", "DEFAULT_K3_PER_RAD", "DEFAULT_K4", "DEFAULT_STEP_RAD",
           "WIDE_VIEW_HALF_WIDTH_RAD", "TargetWeights", "TargetChoice", "select_target", "angle_between",
           "symmetric_fixation", "unmapped_view_fraction"]

DEFAULT_K1_PER_M = 1.0
"""Default weight of the range term (1/m)."""
DEFAULT_K2_PER_RAD = 0.5
"""Default weight of the angle from the current fixation point (1/rad)."""
DEFAULT_K3_PER_RAD = 1.0
"""Default weight of the angle from the first fixation point (1/rad).

The paper gives no values. With these, 0.1 m of range is worth about 6 deg of angle
from the first fixation point or 11 deg from the current one: nearer surfaces come
first, and among surfaces at similar range the map grows outward from its start.
"""
DEFAULT_K4 = 2.0
"""Default weight (dimensionless) of the criterion-8 term k4 (1 - U) that the loop adds to f
for ranking (:class:`TargetWeights`; :func:`select_target` alone defaults to 0, the
paper's f): a view with 10 % more unknown in-field directions is worth 0.2 m of range (or
11 deg of angle from the first fixation point), so the range term still orders near
surfaces first among views of similar promise."""
DEFAULT_STEP_RAD = math.radians(1.0)
"""Default step past the border for the new viewing direction (rad), Section 6.3."""

WIDE_VIEW_HALF_WIDTH_RAD = math.atan(256.0 / 1358.0)
"""Half the field of view of a camera at 17.5 mm (rad, about 10.7 deg): 256 px of the
512 px sensor at a focal length of 1358 px. The local surface is estimated at 17.5 mm,
so this is the half-width of the region a fixation can map (criterion 8 of Section 4.1.2).
"""



@dataclass(frozen=True)
class TargetWeights:
    """The weights of f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0) and of criteria 8, 2 and 5 (Section 4.1.2).

    Checked on creation: every weight a finite number >= 0, and k1, k2, k3 not all zero.

    Attributes
    ----------
    k1 : float, 1/m
        Weight of the range R(P) of a border point.
    k2 : float, 1/rad
        Weight of the angle A(P, Pi) from the current fixation point.
    k3 : float, 1/rad
        Weight of the angle A(P, P0) from the first fixation point.
    k4 : float, dimensionless
        Weight of criterion 8 ("uncover as much as possible of the currently unknown part
        of the visual field"): candidates are ranked by f + k4 (1 - U), U the unmapped
        share of the in-field directions in the view at 17.5 mm about the new viewing
        direction (:func:`unmapped_view_fraction`); 0 ranks by f alone.
    k5 : float, dimensionless
        Weight of criterion 2 ("2D image characteristics"): k5 (1 - S2) is added, S2 in
        0..1 the texture the last wide left image shows about the candidate
        (:func:`vsrlib.observer.select.image_structure.image_structure_score`). Default 0
        (not computed): the paper's model, which used geometry only.
    k6 : float, dimensionless
        Weight of criterion 5 ("object boundaries"): k6 (1 - S5) is added, S5 in 0..1 the
        share of the cells across a depth jump next to the candidate's border cell that lie
        behind it (:func:`vsrlib.observer.select.image_structure.boundary_score`; 0.5 off a
        boundary). Default 0 (not computed).

    Raises
    ------
    TypeError, ValueError
        A weight that is not a number, is negative or not finite; k1 = k2 = k3 = 0.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4.1.2 (criteria 1, 2, 5, 6, 7, 8)
       and 5 (step 1).
    """

    k1: float = DEFAULT_K1_PER_M
    k2: float = DEFAULT_K2_PER_RAD
    k3: float = DEFAULT_K3_PER_RAD
    k4: float = DEFAULT_K4
    k5: float = 0.0
    k6: float = 0.0

    def __post_init__(self):
        for name in ("k1", "k2", "k3", "k4", "k5", "k6"):
            object.__setattr__(self, name, check_number(name, getattr(self, name), lo=0.0))
        if self.k1 == self.k2 == self.k3 == 0:
            raise ValueError("k1, k2 and k3 are all zero: f(P) would not rank the candidates")

    @property
    def f_weights(self) -> tuple[float, float, float]:
        """(k1, k2, k3), the weights of the paper's f."""
        return (self.k1, self.k2, self.k3)


SKIP_REASONS = ("limits", "field", "extent", "mapped", "occluded", "excluded", "extrapolation", "line_of_sight")


@dataclass(frozen=True)
class TargetChoice:
    """The outcome of :func:`select_target`.

    ``bool(choice)`` is False when no target is left (``reason`` says why); the
    target fields are then NaN or None.

    Attributes
    ----------
    found : bool
    reason : str
    target_home : (3,) float ndarray or None, m
        The new target point (home frame) to fixate.
    target_azimuth, target_elevation : float, rad
        Its direction about the home origin (the platform's pan and tilt to fixate it).
    target_range : float, m
        Its extrapolated range.
    vergence : float, rad
        Symmetric inward vergence of each camera to fixate it.
    prediction_method : str
        How the range was extrapolated ('plane' or 'constant').
    border_point_home : (3,) float ndarray or None, m
        The border point P that minimised f.
    border_azimuth, border_elevation : float, rad
    outward : (2,) float ndarray or None
        Unit (d_az, d_el) from the border point into the unmapped region.
    range_m : float, m
        R(P).
    angle_current_rad, angle_first_rad : float, rad
        A(P, Pi) and A(P, P0).
    terms : (float, float, float)
        k1 R(P), k2 A(P, Pi), k3 A(P, P0) (dimensionless).
    f : float
        Their sum, the paper's f(P).
    weights : (float, float, float)
        k1 (1/m), k2 (1/rad), k3 (1/rad).
    unmapped_fraction : float
        U(T): the share of the in-field directions inside the wide view about the
        target direction T that the map does not hold (criterion 8 of 4.1.2); NaN
        when it was not computed (``k4`` 0).
    term_unmapped : float
        k4 (1 - U(T)) (dimensionless; 0 when ``k4`` is 0).
    k4 : float
        The weight of that term (dimensionless).
    image_structure : float
        S2 of criterion 2, 0..1: the texture the last wide image shows about the
        candidate (:func:`~vsrlib.observer.select.image_structure.image_structure_score`);
        NaN when it was not computed (``k5`` 0 or no image).
    term_image : float
        k5 (1 - S2) (dimensionless; 0 when not computed).
    k5 : float
        The weight of that term (dimensionless).
    boundary : float
        S5 of criterion 5, 0..1: 1 on the nearer side of an object boundary, 0 on the
        farther, 0.5 off a boundary
        (:func:`~vsrlib.observer.select.image_structure.boundary_score`); NaN when it was
        not computed (``k6`` 0).
    term_boundary : float
        k6 (1 - S5) (dimensionless; 0 when not computed).
    k6 : float
        The weight of that term (dimensionless).
    score : float
        f + k4 (1 - U(T)) + k5 (1 - S2) + k6 (1 - S5), what the candidates were ranked by
        (equal to ``f`` when ``k4``, ``k5`` and ``k6`` are 0).
    candidates_considered : int
        Border cells examined.
    candidates_valid : int
        Those whose step-out direction passed the direction filters.
    candidates_tried : int
        Valid candidates, in order of f, for which a target was extrapolated and
        checked (the first that passes is chosen).
    skipped : dict
        Candidates dropped, by reason (see :data:`SKIP_REASONS`).
    """

    found: bool
    reason: str
    target_home: np.ndarray | None = None
    target_azimuth: float = math.nan
    target_elevation: float = math.nan
    target_range: float = math.nan
    vergence: float = math.nan
    prediction_method: str = "none"
    border_point_home: np.ndarray | None = None
    border_azimuth: float = math.nan
    border_elevation: float = math.nan
    outward: np.ndarray | None = None
    range_m: float = math.nan
    angle_current_rad: float = math.nan
    angle_first_rad: float = math.nan
    terms: tuple = (math.nan, math.nan, math.nan)
    f: float = math.nan
    weights: tuple = (math.nan, math.nan, math.nan)
    unmapped_fraction: float = math.nan
    term_unmapped: float = 0.0
    k4: float = 0.0
    image_structure: float = math.nan
    term_image: float = 0.0
    k5: float = 0.0
    boundary: float = math.nan
    term_boundary: float = 0.0
    k6: float = 0.0
    score: float = math.nan
    candidates_considered: int = 0
    candidates_valid: int = 0
    candidates_tried: int = 0
    skipped: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.found

    def as_dict(self) -> dict:
        """Plain values for a log row (degrees added for people)."""
        d = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        d["target_azimuth_deg"] = math.degrees(self.target_azimuth)
        d["target_elevation_deg"] = math.degrees(self.target_elevation)
        d["terms"] = list(self.terms)
        d["weights"] = list(self.weights)
        d["skipped"] = dict(self.skipped)
        return d


def angle_between(P, Q, *, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Angle (rad) between points ``P`` and ``Q`` (..., 3) as seen from ``origin`` (m)."""
    o = np.asarray(origin, float)
    a = np.asarray(P, float) - o
    b = np.asarray(Q, float) - o
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.arctan2(cross, np.sum(a * b, axis=-1))


def unmapped_view_fraction(surface_map: SurfaceMap, azimuth, elevation, *, half_width: float = WIDE_VIEW_HALF_WIDTH_RAD,
                           field=None, per: str = "field", exclude=None) -> np.ndarray:
    """Share of the unmapped directions in a square view about each direction (criterion 8, 4.1.2).

    For each direction (``azimuth``, ``elevation``), the map's cells within
    ``half_width`` in azimuth and in elevation (the wide view a fixation there would
    estimate, on the map's direction grid) that lie inside ``field`` (or inside the
    map's grid) are counted, and the share of them without an estimate is returned.

    Parameters
    ----------
    surface_map : SurfaceMap
    azimuth, elevation : (N,) float ndarray, rad
    half_width : float, rad
        Half-width of the view (default half the field of view at 17.5 mm).
    field : (az_min, az_max, el_min, el_max), rad, optional
    per : {'field', 'view'}
        'field': the unmapped share of the view's in-field cells; 'view': the unmapped
        in-field cells as a share of all the view's cells on the grid, i.e. how much
        of the unknown field the view would uncover, so that a view lying half outside
        the field counts for half (criterion 8 asks for "as much as possible").

    Returns
    -------
    (N,) float ndarray
        0..1; 0 where the view holds no in-field cell.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 4.1.2, criterion 8 ("choose the
       next fixation point so as to uncover as much as possible of the currently unknown
       part of the visual field").
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    if isinstance(half_width, bool) or not isinstance(half_width, (int, float, np.integer, np.floating)) \
            or not math.isfinite(half_width) or not 0 < half_width <= math.pi / 2:
        raise ValueError(f"half_width must be an angle in rad, 0 < half_width <= pi/2, got {half_width!r}")
    if per not in ("field", "view"):
        raise ValueError(f"per must be 'field' or 'view', got {per!r}")
    az = np.atleast_1d(np.asarray(azimuth, float))
    el = np.atleast_1d(np.asarray(elevation, float))
    grid_az, grid_el = surface_map.azimuths, surface_map.elevations
    in_field = np.ones(surface_map.shape, bool) if field is None else surface_map.field_mask(field)
    unmapped = in_field & ~surface_map.mapped
    if exclude is not None:
        exclude = np.asarray(exclude, bool)
        if exclude.shape != surface_map.shape:
            raise ValueError(f"exclude must have the map's shape {surface_map.shape}, got {exclude.shape}")
        unmapped &= ~exclude

    def integral(a):
        out = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
        out[1:, 1:] = np.cumsum(np.cumsum(a, axis=0), axis=1)
        return out

    I_field, I_unmapped = integral(in_field.astype(float)), integral(unmapped.astype(float))
    # grid axes are sorted (ascending azimuth; elevation either way): index ranges by searchsorted
    c0 = np.searchsorted(grid_az, az - half_width, side="left")
    c1 = np.searchsorted(grid_az, az + half_width, side="right")
    if grid_el[0] <= grid_el[-1]:
        r0 = np.searchsorted(grid_el, el - half_width, side="left")
        r1 = np.searchsorted(grid_el, el + half_width, side="right")
    else:
        rev = grid_el[::-1]
        n = grid_el.size
        r0 = n - np.searchsorted(rev, el + half_width, side="right")
        r1 = n - np.searchsorted(rev, el - half_width, side="left")

    def box(I):
        return I[r1, c1] - I[r0, c1] - I[r1, c0] + I[r0, c0]

    n_field = box(I_field)
    if per == "view":
        # the view's full size on the grid (cells past the grid's edge are not counted)
        n_view = np.maximum(np.floor(2 * half_width / surface_map.resolution), 1.0) ** 2
        return np.where(n_field > 0, np.minimum(box(I_unmapped) / n_view, 1.0), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n_field > 0, box(I_unmapped) / np.maximum(n_field, 1), 0.0)


def symmetric_fixation(target_home) -> tuple[float, float, float]:
    """Pan, tilt and inward vergence (rad) that fixate a point with symmetric vergence.

    The point lies on the platform's z axis, so pan is its azimuth, tilt its
    elevation about the home origin, and each camera turns inward by
    atan(baseline / 2 / distance).
    """
    P = np.asarray(target_home, float)
    if P.shape != (3,) or not np.all(np.isfinite(P)):
        raise ValueError(f"target_home must be a finite point of shape (3,), got {np.shape(target_home)}")
    x, y, z = P
    horizontal = math.hypot(x, z)
    distance = math.hypot(horizontal, y)
    if distance <= 0:
        raise ValueError("target_home is at the platform centre: no direction to fixate")
    return math.atan2(x, z), math.atan2(-y, horizontal), math.atan2(_head.BASELINE_M / 2.0, distance)


def _optic_points(pan: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """Home-frame optic points of the left and right cameras at a pan and tilt."""
    R = _head.head2home(pan, tilt)[:3, :3]
    half = _head.BASELINE_M / 2.0
    return R @ np.array([-half, 0.0, 0.0]), R @ np.array([half, 0.0, 0.0])


def _direction_point(name: str, value) -> np.ndarray:
    """A finite home-frame point (3,), m, away from the platform centre (it needs a direction)."""
    P = check_point3(name, value)
    if np.linalg.norm(P) == 0:
        raise ValueError(f"{name} is at the platform centre: it has no direction")
    return P


def _check_step(step) -> float:
    if isinstance(step, bool) or not isinstance(step, (int, float, np.integer, np.floating)) \
            or not math.isfinite(step) or not 0 < step <= math.radians(20.0):
        raise ValueError(f"step must be an angle in rad, 0 < step <= 20 deg (0.349 rad), got {step!r}")
    return step


def _occlusion_mask(occlusion, surface_map: SurfaceMap) -> np.ndarray | None:
    """The occluded cells (n_el, n_az) bool of an OcclusionPrediction or a mask, or None."""
    if occlusion is None:
        return None
    occluded = occlusion.occluded if isinstance(occlusion, OcclusionPrediction) else np.asarray(occlusion)
    if occluded.shape != surface_map.shape or occluded.dtype != bool:
        raise ValueError(f"occlusion must be an OcclusionPrediction or a bool array of the map's shape "
                         f"{surface_map.shape}, got {occluded.dtype} {occluded.shape}")
    return occluded


def _exclusions(exclude_home, exclude_radius) -> tuple[np.ndarray | None, np.ndarray]:
    """Unit directions (M, 3) of the excluded points (or None) and their radii (rad), checked."""
    exclude_dirs = None
    if exclude_home is not None:
        E = np.asarray(exclude_home, float).reshape(-1, 3) if np.size(exclude_home) else np.zeros((0, 3))
        if not np.all(np.isfinite(E)):
            raise ValueError("exclude_home must hold finite points (M, 3)")
        exclude_dirs = E / np.maximum(np.linalg.norm(E, axis=1), 1e-12)[:, None]
    radii = np.asarray(exclude_radius, float)
    if radii.ndim > 1 or not np.all(np.isfinite(radii)) or np.any(radii < 0) or np.any(radii > math.pi) or (
            radii.ndim == 1 and (exclude_dirs is None or radii.size != len(exclude_dirs))):
        raise ValueError(f"exclude_radius must be an angle in rad (0..pi), or one per exclude_home point, "
                         f"got {exclude_radius!r}")
    return exclude_dirs, radii


def _skip_rules(surface_map: SurfaceMap, border, az_t: np.ndarray, el_t: np.ndarray, *, bounds, occluded,
                exclude_dirs, radii) -> tuple[dict, np.ndarray]:
    """The direction filters on the step-out directions, applied in the order of :data:`SKIP_REASONS`.

    Returns the count of candidates each rule dropped (a candidate counts for the first
    rule it fails; the rules of the later checks start at 0) and the indices of those left.
    """
    n_border = len(border)
    rows, cols, inside = surface_map.cell_index(az_t, el_t)
    fails = {
        "limits": (np.abs(az_t) > _head.PAN_LIMIT_RAD) | (np.abs(el_t) > _head.TILT_LIMIT_RAD),
        "field": (np.zeros(n_border, bool) if bounds is None else
                  (az_t < bounds[0]) | (az_t > bounds[1]) | (el_t < bounds[2]) | (el_t > bounds[3])),
        "extent": ~inside,
        "mapped": inside & (border.filled[rows, cols] | surface_map.mapped[rows, cols]),
        "occluded": inside & (occluded[rows, cols] if occluded is not None else False),
        "excluded": np.zeros(n_border, bool),
    }
    if exclude_dirs is not None and len(exclude_dirs):
        d = directions_from_angles(az_t, el_t)
        fails["excluded"] = np.any(d @ exclude_dirs.T >= np.cos(radii), axis=1)
    skipped = dict.fromkeys(SKIP_REASONS, 0)
    alive = np.ones(n_border, bool)
    for reason, bad in fails.items():
        hit = alive & bad
        skipped[reason] = int(np.count_nonzero(hit))
        alive &= ~hit
    return skipped, np.flatnonzero(alive)


def _criterion(P: np.ndarray, Pi: np.ndarray, P0: np.ndarray, weights: TargetWeights):
    """R(P), A(P, Pi), A(P, P0) and f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0) for border points P (N, 3)."""
    R = np.linalg.norm(P, axis=1)
    A_i = angle_between(P, Pi)
    A_0 = angle_between(P, P0)
    return R, A_i, A_0, weights.k1 * R + weights.k2 * A_i + weights.k3 * A_0


def _unmapped_term(surface_map: SurfaceMap, az_t, el_t, valid, weights: TargetWeights, *, bounds, occluded,
                   view_half_width: float, unmapped_per: str) -> tuple[np.ndarray, np.ndarray]:
    """Criterion 8: U(T) of the valid candidates' views (NaN elsewhere) and k4 (1 - U(T))."""
    U = np.full(len(az_t), math.nan)
    term_u = np.zeros(len(az_t))
    if weights.k4 > 0 and valid.size:
        U[valid] = unmapped_view_fraction(surface_map, az_t[valid], el_t[valid], half_width=view_half_width,
                                          field=bounds, per=unmapped_per,
                                          exclude=occluded if unmapped_per == "view" else None)
        term_u[valid] = weights.k4 * (1.0 - U[valid])
    return U, term_u


def _image_view(image, cam2home, zoom_m, valid) -> dict | None:
    """The wide image of criterion 2 with its pose, zoom and mask, checked (select_target's names), or None."""
    if image is None:
        if cam2home is not None or valid is not None:
            raise ValueError("image_cam2home and image_valid go with an image: image is None")
        return None
    if cam2home is None:
        raise ValueError("image_cam2home must be given with image: the 4 x 4 pose of the camera that grabbed it")
    image, valid = check_image(image, valid, name="image", valid_name="image_valid")
    return {"image": image, "cam2home": check_rigid_transform("image_cam2home", cam2home),
            "zoom_m": check_number("image_zoom_m", zoom_m, lo=0.0, hi=1.0, lo_open=True),
            "valid": valid}


def _structure_terms(surface_map: SurfaceMap, border, az_t, el_t, valid, weights: TargetWeights, *,
                     view: dict | None, boundary_radius: float) -> tuple:
    """Criteria 2 and 5 of the valid candidates: (S2, k5 (1 - S2), S5, k6 (1 - S5)), each (N,).

    A pair is (None, None) when its term is not computed (weight 0, or no image for
    criterion 2); otherwise S is NaN and the term 0 for the candidates the skip rules dropped.
    Criterion 2 looks at each step-out direction at its border point's range.
    """
    s2 = t2 = s5 = t5 = None
    n = len(az_t)
    if weights.k5 > 0 and view is not None:
        s2, t2 = np.full(n, math.nan), np.zeros(n)
        if valid.size:
            P = directions_from_angles(az_t[valid], el_t[valid]) * border.range[valid, None]
            s2[valid] = image_structure_score(view["image"], view["cam2home"], P, zoom_m=view["zoom_m"],
                                              valid=view["valid"])
            t2[valid] = weights.k5 * (1.0 - s2[valid])
    if weights.k6 > 0:
        s5, t5 = np.full(n, math.nan), np.zeros(n)
        if valid.size:
            s5[valid] = boundary_score(surface_map, border.rows[valid], border.cols[valid], radius=boundary_radius)
            t5[valid] = weights.k6 * (1.0 - s5[valid])
    return s2, t2, s5, t5


def _hidden_from_a_camera(cloud: np.ndarray, target: np.ndarray, pan: float, tilt: float, resolution: float) -> bool:
    """Whether the map hides ``target`` from either camera at the pan and tilt that fixate it."""
    left_o, right_o = _optic_points(pan, tilt)
    counts = [count_occluders(cloud, target[None], o, resolution, 0.05)[0] for o in (left_o, right_o)]
    return max(counts) >= 2      # the defaults of line_of_sight_blocked


def _first_passing(surface_map: SurfaceMap, border, order: np.ndarray, az_t, el_t, skipped: dict, *,
                   max_tries: int, check_line_of_sight: bool):
    """The first candidate, in ``order``, whose extrapolated target passes the head and map checks.

    The range past the border extends the border point's own surface (Section 6.3: "this
    surface extends smoothly"); a target is refused where the map extrapolates no range,
    past the vergence limit, or (with ``check_line_of_sight``) where the map hides it from
    a camera. ``skipped`` is counted up in place.

    Returns
    -------
    chosen : tuple or None
        (index, target (3,), pan, tilt, vergence, extrapolation method).
    tried : int
    """
    tried = 0
    cloud = surface_map.to_point_cloud() if check_line_of_sight else None
    for s in range(0, min(order.size, max_tries), 32):
        batch = order[s:min(s + 32, max_tries)]
        pred = predict_range(surface_map, az_t[batch], el_t[batch],
                             seed_cells=(border.rows[batch], border.cols[batch]),
                             full_output=True)
        for j, idx in enumerate(batch):
            tried += 1
            r = pred.range[j]
            if not np.isfinite(r) or r <= 0:
                skipped["extrapolation"] += 1
                continue
            target = pred.points_home[j]
            pan, tilt, vergence = symmetric_fixation(target)
            if vergence > _head.VERGENCE_LIMIT_RAD:
                skipped["limits"] += 1
                continue
            if check_line_of_sight and _hidden_from_a_camera(cloud, target, pan, tilt, surface_map.resolution):
                skipped["line_of_sight"] += 1
                continue
            return (idx, target, pan, tilt, vergence, RangePrediction.METHODS[int(pred.method[j])]), tried
    return None, tried


def _no_choice_reason(n_valid: int, tried: int, max_tries: int) -> str:
    if n_valid == 0:
        return "no candidate left: every border direction is mapped, occluded, excluded or past the limits"
    if tried >= max_tries and tried < n_valid:
        return f"no candidate passed among the {max_tries} best (max_tries)"
    return "no candidate left: extrapolation failed or the map hides every target"


def _chosen_target(chosen: tuple, border, criterion: tuple, U: np.ndarray, term_u: np.ndarray, structure: tuple,
                   weights: TargetWeights, common: dict) -> TargetChoice:
    """The TargetChoice of the chosen candidate, with the terms of f and of criteria 8, 2 and 5."""
    idx, target, pan, tilt, vergence, method = chosen
    R, A_i, A_0, _ = criterion
    terms = (weights.k1 * R[idx], weights.k2 * A_i[idx], weights.k3 * A_0[idx])
    score = sum(terms) + term_u[idx]
    s2, t2, s5, t5 = structure
    extra = {}
    if t2 is not None:
        extra.update(image_structure=float(s2[idx]), term_image=float(t2[idx]))
        score = score + t2[idx]
    if t5 is not None:
        extra.update(boundary=float(s5[idx]), term_boundary=float(t5[idx]))
        score = score + t5[idx]
    return TargetChoice(
        found=True, reason=f"minimum of f on the border ({method} extrapolation)", target_home=target,
        target_azimuth=pan, target_elevation=tilt, target_range=float(np.linalg.norm(target)), vergence=vergence,
        prediction_method=method, border_point_home=border.points_home[idx].copy(),
        border_azimuth=float(border.azimuth[idx]), border_elevation=float(border.elevation[idx]),
        outward=border.outward[idx].copy(), range_m=float(R[idx]), angle_current_rad=float(A_i[idx]),
        angle_first_rad=float(A_0[idx]), terms=tuple(float(t) for t in terms), f=float(sum(terms)),
        unmapped_fraction=float(U[idx]), term_unmapped=float(term_u[idx]), score=float(score), **extra, **common)


def select_target(surface_map: SurfaceMap, current_fixation_home, first_fixation_home, *,
                  k1: float = DEFAULT_K1_PER_M, k2: float = DEFAULT_K2_PER_RAD, k3: float = DEFAULT_K3_PER_RAD,
                  step: float = DEFAULT_STEP_RAD, field=None, occlusion=None, check_line_of_sight: bool = True,
                  exclude_home=None, exclude_radius=math.radians(0.5), min_hole_cells: int = 25,
                  min_region_cells: int = 10, max_tries: int = 200, k4: float = 0.0,
                  view_half_width: float = WIDE_VIEW_HALF_WIDTH_RAD, unmapped_per: str = "field", k5: float = 0.0,
                  image=None, image_cam2home=None, image_zoom_m: float = ZOOM_MIN_M, image_valid=None,
                  k6: float = 0.0, boundary_radius: float = DEFAULT_BOUNDARY_RADIUS_RAD) -> TargetChoice:
    """Choose the next target on the border of the map (Sections 4.1.2 and 5, step 1).

    The steps: the candidates are the map's border cells, each stepped ``step`` past the
    border (:meth:`SurfaceMap.border`); the skip rules drop step-out directions past the
    limits, outside the field or the grid, mapped, occluded or excluded; the criterion
    f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0) (+ k4 (1 - U(T)), criterion 8; + k5 (1 - S2),
    criterion 2; + k6 (1 - S5), criterion 5) ranks the rest; and the first in that order
    whose range the map extrapolates, within the vergence limit and not hidden by the map
    from a camera, is the choice.

    Parameters
    ----------
    surface_map : SurfaceMap
        The composite map.
    current_fixation_home : (3,) float ndarray, m
        Pi, the current fixation point.
    first_fixation_home : (3,) float ndarray, m
        P0, the first fixation point.
    k1 : float, 1/m
        Weight of R(P), the range of the border point from the platform.
    k2 : float, 1/rad
        Weight of A(P, Pi).
    k3 : float, 1/rad
        Weight of A(P, P0). All weights >= 0, not all zero (checked by :class:`TargetWeights`).
    step : float, rad
        How far past the border point (along its outward direction on the
        direction grid) the new viewing direction lies; about 1 deg in the paper.
    field : (az_min, az_max, el_min, el_max), rad, optional
        Only targets inside this field of directions (e.g.
        :data:`vsrlib.observer.map.field.FIELD_OF_INTEREST_RAD`).
    occlusion : OcclusionPrediction or (n_el, n_az) bool ndarray, optional
        Occluded directions (Figure 3, :func:`vsrlib.observer.map.occlusion.predict_occlusion`);
        targets there are not chosen.
    check_line_of_sight : bool
        Also drop a target that the map itself hides from either camera at the head
        state that would fixate it (:func:`vsrlib.observer.map.occlusion.line_of_sight_blocked`).
    exclude_home : (M, 3) float ndarray, m, optional
        Targets tried before (e.g. fixations that failed); candidates within
        ``exclude_radius`` of their directions are dropped.
    exclude_radius : float or (M,) float ndarray, rad
        One radius for all of ``exclude_home`` or one per point (e.g. wider about
        the border where a fixation added little to the map).
    min_hole_cells, min_region_cells : int
        See :meth:`SurfaceMap.border`.
    max_tries : int
        At most this many candidates (in order of f) are extrapolated and checked.
    k4 : float, dimensionless
        Weight of the criterion-8 term k4 (1 - U(T)) added to f for ranking, where
        U(T) is the unmapped share of the in-``field`` directions in the wide view
        about the step-out direction T (:func:`unmapped_view_fraction`). 0 (the
        default) ranks by the paper's f alone. With k4 = 1, a view with 10 % more
        unknown directions is worth 0.1 m of range.
    view_half_width : float, rad
        Half-width of that view (default :data:`WIDE_VIEW_HALF_WIDTH_RAD`).
    unmapped_per : {'field', 'view'}
        How U is normalised (see :func:`unmapped_view_fraction`): the unmapped share
        of the view's in-field cells, or of all its cells (then a view half outside the
        field uncovers half as much, and the ``occlusion`` cells, known hidden or
        searched in vain, do not count as uncoverable).
    k5 : float, dimensionless
        Weight of the criterion-2 term k5 (1 - S2) (2D image characteristics), S2 in 0..1
        the texture ``image`` shows in a window about each candidate's step-out direction
        at its border point's range
        (:func:`vsrlib.observer.select.image_structure.image_structure_score`). 0 (the
        default) or no ``image``: not computed, the term is 0.
    image : (H, W) uint8 ndarray, optional
        The last wide (17.5 mm) left image the observer grabbed (``LocalSurface.left``).
    image_cam2home : (4, 4) float ndarray, optional
        Its camera's pose (``LocalSurface.left_cam2home``); required with ``image``.
    image_zoom_m : float, m
        Its focal length (default 17.5 mm; ``LocalSurface.state.zoom``).
    image_valid : (H, W) bool ndarray, optional
        Its pixels that hold image (a rectified image's ``Rectification.valid_left``);
        None: all.
    k6 : float, dimensionless
        Weight of the criterion-5 term k6 (1 - S5) (object boundaries), S5 in 0..1 the
        share of the map's cells across a depth jump near the candidate's border cell that
        lie behind it, 0.5 off a boundary
        (:func:`vsrlib.observer.select.image_structure.boundary_score`). 0 (the default):
        not computed.
    boundary_radius : float, rad
        The radius of that neighbourhood (default 2 deg).

    Returns
    -------
    TargetChoice
        The target and the terms of f; ``found`` False with a reason when the map has
        no border left to extend (complete or empty) or every candidate was dropped.

    Notes
    -----
    A candidate is dropped, in this order, when its step-out direction lies past the
    travel limits (pan +-90 deg, tilt +-30 deg; vergence 0..15 deg), outside
    ``field``, outside the map's grid, on a mapped cell (or a small hole of the map),
    on an occluded cell, near an excluded direction, where the map cannot
    extrapolate a range, or where the map hides the target from a camera. R(P) is the
    range of the border point itself (the paper computes f on the edge, where depth
    is known); the chosen target takes the extrapolated range.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4.1.2, 5 (step 1), 6.3.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    Pi = _direction_point("current_fixation_home", current_fixation_home)
    P0 = _direction_point("first_fixation_home", first_fixation_home)
    weights = TargetWeights(k1=k1, k2=k2, k3=k3, k4=k4, k5=k5, k6=k6)
    step = _check_step(step)
    bounds = check_field(field) if field is not None else None
    occluded = _occlusion_mask(occlusion, surface_map)
    exclude_dirs, radii = _exclusions(exclude_home, exclude_radius)
    max_tries = check_number("max_tries", max_tries, lo=1, integer=True)
    view = _image_view(image, image_cam2home, image_zoom_m, image_valid)
    boundary_radius = check_number("boundary_radius", boundary_radius, lo=surface_map.resolution,
                                   hi=math.radians(20.0))

    border = surface_map.border(min_hole_cells=min_hole_cells, min_region_cells=min_region_cells)
    if len(border) == 0:
        reason = ("map is empty: no border to extend" if surface_map.n_mapped == 0
                  else "map complete: no border cell next to an unmapped region")
        return TargetChoice(found=False, reason=reason, weights=weights.f_weights)
    # the candidates: each border cell stepped past the border along its outward direction
    az_t = border.azimuth + step * border.outward[:, 0]
    el_t = border.elevation + step * border.outward[:, 1]
    skipped, valid = _skip_rules(surface_map, border, az_t, el_t, bounds=bounds, occluded=occluded,
                                 exclude_dirs=exclude_dirs, radii=radii)
    criterion = _criterion(border.points_home, Pi, P0, weights)
    U, term_u = _unmapped_term(surface_map, az_t, el_t, valid, weights, bounds=bounds, occluded=occluded,
                               view_half_width=view_half_width, unmapped_per=unmapped_per)
    structure = _structure_terms(surface_map, border, az_t, el_t, valid, weights, view=view,
                                 boundary_radius=boundary_radius)
    score = criterion[3] + term_u
    for term in (structure[1], structure[3]):
        if term is not None:
            score = score + term
    # ties broken by grid order so the choice is deterministic
    order = valid[np.lexsort((border.rows[valid] * surface_map.shape[1] + border.cols[valid], score[valid]))]
    chosen, tried = _first_passing(surface_map, border, order, az_t, el_t, skipped, max_tries=max_tries,
                                   check_line_of_sight=check_line_of_sight)
    common = dict(weights=weights.f_weights, k4=weights.k4, k5=weights.k5, k6=weights.k6,
                  candidates_considered=len(border), candidates_valid=int(valid.size), candidates_tried=tried,
                  skipped=skipped)
    if chosen is None:
        return TargetChoice(found=False, reason=_no_choice_reason(valid.size, tried, max_tries), **common)
    return _chosen_target(chosen, border, criterion, U, term_u, structure, weights, common)
