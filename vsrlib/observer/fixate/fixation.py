"""Vergence geometry, aiming, and exploratory fixation with NCC vergence registration.

This is Step 2 of the paper's algorithm (Section 5) and the run of Section 6.3:

1. **Vergence geometry** (Section 2.2.1, Figure 1). Both optic points lie on the
   platform's x axis, ``BASELINE_M`` apart; each camera verges about its own vertical
   axis. With ``a`` and ``b`` the angles between the baseline and the left and right
   optical axes, the axes meet at the *point of vergence*; the vergence angle is
   ``v = pi - a - b`` and, by the law of sines, the ranges along the two axes are
   ``B sin(b) / sin(a + b)`` (left) and ``B sin(a) / sin(a + b)`` (right).
   :func:`aim_at` inverts this: the pan, tilt and symmetric vergence that put a home
   point on both optical axes (symmetric vergence, as the paper did, so the point lies
   straight ahead of the platform); :func:`aim_camera_at` puts a point on one camera's
   axis.
2. **Exploratory fixation** (Section 5, the algorithm box, steps 2.1 to 2.3):
   :func:`fixate` zooms both lenses to 105 mm, aims at the target, lets each camera
   measure the range along its optical axis by focus, and compares the two focus
   ranges with the ranges implied by the vergence. Disagreement means that the two
   image centres do not show the same surface point: an occlusion (Section 2.2.3,
   Figure 2). The occluded point is stored, and the cameras re-aim at the nearer point
   (the centre of the obstructed camera's image, located in 3-D by that camera's
   focus range). When all three ranges agree, the vergence is varied in single motor
   steps around its value and the 48 x 48 image centres are compared by normalised
   cross-correlation (Section 2.2.2); the best vergence is kept. Finally the lenses
   return to the shortest focal length, focused at the fixation range.
3. **A fixation record** (:class:`FixationRecord`): every attempt, every range
   estimate with its source, each occlusion with its 3-D points, the NCC curve, the
   final head state and fixation point, frames used; a pandas row, a per-attempt
   table and a JSON file.

The observer uses only ``device.move``, ``device.grab``, ``device.state`` and its own
focus calibration (:class:`vsrlib.observer.cues.calibration.LensCalibration`).

Accuracy of vergence ranging, and what the motors allow
-------------------------------------------------------
With symmetric vergence ``v`` per camera the fixation distance is
``d = (B / 2) / tan(v)``, so one vergence step (0.01 deg = 1.75e-4 rad per camera)
moves the point of vergence by ``d**2 / (B / 2) * 1.75e-4`` ~ 7.8 mm at 2.5 m (0.31 %;
the vergence angle between the axes then changes by 0.02 deg). Rounding to the nearest
step therefore costs at most half of that, 0.16 % at 2.5 m, and 0.5 % is reachable by
stepping the symmetric vergence alone out to about 4 m (beyond it one step exceeds
1 %). Pan (0.001 deg) does not limit this: it only places the point on the midline.
The NCC curve over whole vergence steps is sampled 2.8 px of disparity apart at
105 mm (each image moves 1.42 px per step), so :func:`register_vergence` also reports
a sub-step vergence from a parabola through the curve's peak and its two neighbours;
the fixation point is the point of vergence of that refined angle (the motors stay at
the best whole step). Both are recorded, so the quantisation can be measured.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2 (Figures 1 and 2),
   3, 5 (step 2, the algorithm box) and 6.3.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vsrlib.common.validate import check_side
from vsrlib.common import head as headmod
from vsrlib.common.head import (BASELINE_M, FOCUS_STEPS, PAN_LIMIT_RAD, SIDES, TILT_LIMIT_RAD, VERGENCE_LIMIT_RAD,
                   VERGENCE_STEP_RAD, ZOOM_MAX_M, ZOOM_MIN_M, HeadState, MotorLimitError, camera2home)
from vsrlib.common.transforms import transform_points

__all__ = [
    "FIXATION_ZOOM_M", "FIXATION_F_NUMBER", "DEFAULT_AGREEMENT", "NCC_WINDOW_PX",
    "VergenceGeometry", "vergence_geometry", "vergence_point", "vergence_ranges",
    "optic_point", "optical_axis", "axis_point", "Aim", "aim_at", "aim_camera_at",
    "ncc_score", "NCCCurve", "register_vergence",
    "RangeEstimate", "FixationAttempt", "Occlusion", "FixationRecord",
    "ranges_agree", "measure_attempt", "initial_target_from_left_centre", "fixate",
]

FIXATION_ZOOM_M = ZOOM_MAX_M
"""Focal length for fixation (m): the longest, for the narrowest depth of field (6.3)."""
FIXATION_F_NUMBER = 2.8
"""Aperture for fixation. At 105 mm f/2.8 a point 1 cm off the plane of focus at 2.6 m
blurs by 0.5 px and one 5 cm off by 2.3 px (docs/architecture.md): a depth of field narrow enough for
sub-centimetre focus ranging, while the criterion peak stays about 16 focus steps wide,
wide enough for the fine levels of :func:`vsrlib.observer.cues.focus.search_focus` to sample it. At
f/1.4 the peak would be half as wide for no gain the agreement test needs."""
DEFAULT_AGREEMENT = 0.02
"""Relative tolerance between focus and vergence ranges (see :func:`ranges_agree`)."""
NCC_WINDOW_PX = 48
"""Side of the centre windows compared by NCC (px), as the focus window (6.3)."""


# ----------------------------------------------------------------------------- checks
def _point3(name: str, value) -> np.ndarray:
    try:
        P = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 3-D point (x, y, z) in metres, got {value!r}") from None
    if P.shape != (3,) or not np.all(np.isfinite(P)):
        raise ValueError(f"{name} must be a finite 3-D point (x, y, z) in metres, got {value!r}")
    return P


def _check_state(state) -> HeadState:
    if not isinstance(state, HeadState):
        raise TypeError(f"state must be a vsrlib.common.head.HeadState, got {type(state).__name__}")
    return state


def _positive(name: str, value, *, integer=False, lo=0.0, hi=math.inf, lo_open=True):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    if integer and int(value) != value:
        raise ValueError(f"{name} must be an integer, got {value!r}")
    ok = (value > lo if lo_open else value >= lo) and value <= hi
    if not (math.isfinite(float(value)) and ok):
        bound = f"> {lo}" if lo_open else f">= {lo}"
        raise ValueError(f"{name} must be {bound} and <= {hi}, got {value!r}")
    return int(value) if integer else float(value)


# ------------------------------------------------------------------ vergence geometry
@dataclass(frozen=True)
class VergenceGeometry:
    """The point of vergence of two coplanar optical axes (Figure 1).

    Attributes
    ----------
    a, b : float, rad
        Angles between the baseline and the left and right optical axes, measured
        inside the triangle (``pi / 2`` is a parallel, straight-ahead axis).
    vergence_angle : float, rad
        Angle ``v = pi - a - b`` between the axes at the point of vergence.
    range_left, range_right : float, m
        Distances from each optic point to the point of vergence, along its axis.
    point_head : (3,) ndarray, m
        The point of vergence in the head frame (origin at the platform centre, midway
        between the optic points; x right, y down, z forward); y is 0.
    """

    a: float
    b: float
    vergence_angle: float
    range_left: float
    range_right: float
    point_head: np.ndarray


def vergence_geometry(a, b, *, baseline_m: float = BASELINE_M) -> VergenceGeometry:
    """Point of vergence from the baseline and the two camera angles (Figure 1).

    Parameters
    ----------
    a, b : float, rad
        Angles between the baseline and the left and right optical axes, in (0, pi).
        For the head, ``a = pi/2 - vergence_left`` and ``b = pi/2 - vergence_right``.
    baseline_m : float, m
        Distance between the optic points.

    Returns
    -------
    geometry : VergenceGeometry
        Vergence angle ``pi - a - b``, the ranges ``B sin(b) / sin(a + b)`` and
        ``B sin(a) / sin(a + b)`` along the left and right axes, and the point.

    Raises
    ------
    ValueError
        If an angle is outside (0, pi) or ``a + b >= pi`` (the axes are parallel or
        diverge, so they do not meet in front of the cameras).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.2.1 and Figure 1.
    """
    baseline_m = _positive("baseline_m", baseline_m)
    for name, angle in (("a", a), ("b", b)):
        if isinstance(angle, bool) or not isinstance(angle, (int, float, np.integer, np.floating)) \
                or not 0.0 < float(angle) < math.pi:
            raise ValueError(f"camera angle {name} must be a number of radians in (0, pi), got {angle!r}")
    a, b = float(a), float(b)
    if a + b >= math.pi - 1e-15:
        raise ValueError(
            f"camera angles a = {math.degrees(a):.4f} deg and b = {math.degrees(b):.4f} deg sum to "
            f"{math.degrees(a + b):.4f} deg >= 180 deg: the optical axes are parallel or diverge and "
            f"have no point of vergence")
    s = math.sin(a + b)
    range_left = baseline_m * math.sin(b) / s
    range_right = baseline_m * math.sin(a) / s
    point = np.array([-baseline_m / 2.0 + range_left * math.cos(a), 0.0, range_left * math.sin(a)])
    return VergenceGeometry(a, b, math.pi - a - b, range_left, range_right, point)


def _angles(state: HeadState, vergence_left, vergence_right) -> tuple[float, float]:
    vl = state.vergence_left if vergence_left is None else float(vergence_left)
    vr = state.vergence_right if vergence_right is None else float(vergence_right)
    return vl, vr


def vergence_point(state, *, vergence_left=None, vergence_right=None) -> np.ndarray:
    """The point of vergence of a head state, in the home frame.

    Parameters
    ----------
    state : HeadState
        Motor positions (pan, tilt and both vergences are used).
    vergence_left, vergence_right : float, rad, optional
        Override the state's (quantised) inward vergences, e.g. with the sub-step
        vergence of :func:`register_vergence`.

    Returns
    -------
    P_home : (3,) ndarray, m

    Raises
    ------
    ValueError
        If the axes are parallel or diverge (no point of vergence).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.2.1.
    """
    state = _check_state(state)
    vl, vr = _angles(state, vergence_left, vergence_right)
    if vl + vr <= 0.0:
        raise ValueError(
            f"the optical axes are parallel or diverge (vergence left {math.degrees(vl):.4f} deg, "
            f"right {math.degrees(vr):.4f} deg): there is no point of vergence")
    geometry = vergence_geometry(math.pi / 2 - vl, math.pi / 2 - vr)
    return transform_points(headmod.head2home(state.pan, state.tilt), geometry.point_head)


def vergence_ranges(state, *, vergence_left=None, vergence_right=None) -> tuple[float, float]:
    """Ranges (m) implied by vergence along the left and right optical axes.

    ``(inf, inf)`` when the axes are parallel or diverge. Overrides as in
    :func:`vergence_point`.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.2.1 (the law of sines of Figure 1).
    """
    state = _check_state(state)
    vl, vr = _angles(state, vergence_left, vergence_right)
    if vl + vr <= 0.0:
        return math.inf, math.inf
    g = vergence_geometry(math.pi / 2 - vl, math.pi / 2 - vr)
    return g.range_left, g.range_right


def optic_point(state, side: str) -> np.ndarray:
    """The ``side`` camera's optic point in the home frame, (3,) m."""
    return camera2home(_check_state(state), check_side(side))[:3, 3].copy()


def optical_axis(state, side: str) -> np.ndarray:
    """Unit direction (3,) of the ``side`` camera's optical axis in the home frame."""
    return camera2home(_check_state(state), check_side(side))[:3, 2].copy()


def axis_point(state, side: str, range_m) -> np.ndarray:
    """The home point (3,) m at ``range_m`` along the ``side`` camera's optical axis.

    This is how a focus range locates the scene point at an image centre (the centre
    ray is the optical axis; Section 5, step 2).
    """
    range_m = _positive("range_m", range_m)
    return optic_point(state, side) + range_m * optical_axis(state, side)


@dataclass(frozen=True)
class Aim:
    """Motor angles that aim the head (rad), and the target they were computed for.

    Attributes
    ----------
    pan, tilt : float, rad
    vergence_left, vergence_right : float, rad
        Inward vergence of each camera.
    target_home : (3,) ndarray, m
    """

    pan: float
    tilt: float
    vergence_left: float
    vergence_right: float
    target_home: np.ndarray

    def command(self) -> dict:
        """Keyword arguments for ``device.move`` (radians)."""
        return {"pan": self.pan, "tilt": self.tilt, "vergence_left": self.vergence_left,
                "vergence_right": self.vergence_right}

    def quantised(self, state: HeadState | None = None) -> HeadState:
        """The head state the motors reach for this aim (steps rounded), from ``state``."""
        return headmod.command(state or HeadState(), **self.command())


def _limit_error(P: np.ndarray, what: str) -> MotorLimitError:
    return MotorLimitError(f"target {np.round(P, 4).tolist()} m (home frame) cannot be fixated: {what}")


def _check_limits(P, pan, tilt, vergences):
    deg = math.degrees
    if abs(pan) > PAN_LIMIT_RAD + 1e-12:
        raise _limit_error(P, f"it needs pan {deg(pan):.3f} deg, past the +-{deg(PAN_LIMIT_RAD):.0f} deg "
                              f"travel (a point beside or behind the platform)")
    if abs(tilt) > TILT_LIMIT_RAD + 1e-12:
        raise _limit_error(P, f"it needs tilt {deg(tilt):.3f} deg, past the +-{deg(TILT_LIMIT_RAD):.0f} deg travel")
    for side, v in zip(SIDES, vergences):
        if v > VERGENCE_LIMIT_RAD + 1e-12:
            near = (BASELINE_M / 2.0) / math.tan(VERGENCE_LIMIT_RAD)
            raise _limit_error(P, f"it needs {side} vergence {deg(v):.3f} deg, past the "
                                  f"{deg(VERGENCE_LIMIT_RAD):.0f} deg limit (too near: symmetric fixation "
                                  f"needs at least {near:.3f} m)")
        if v < -1e-12:
            raise _limit_error(P, f"it needs {side} vergence {deg(v):.3f} deg outward; the cameras verge "
                                  f"only inward (0..{deg(VERGENCE_LIMIT_RAD):.0f} deg)")


def aim_at(target_home, *, baseline_m: float = BASELINE_M) -> Aim:
    """Pan, tilt and symmetric vergence that put a home point on both optical axes.

    The platform pans and tilts until the target lies straight ahead, on its midline
    (pan about the home y axis, then tilt about the panned x axis, both through the
    platform centre), and each camera verges inward by ``atan((B / 2) / d)``, ``d``
    being the target's distance from the platform centre. The motors round the
    angles to their steps (pan and tilt 0.001 deg, vergence 0.01 deg), so the point
    of vergence reached lies within about ``d**2 / B * 1.75e-4`` m of the target
    along the midline (see the module notes).

    Parameters
    ----------
    target_home : (3,) array_like, m
        The point to fixate, home frame.
    baseline_m : float, m

    Returns
    -------
    aim : Aim
        Unquantised angles; ``device.move(**aim.command())`` drives the motors.

    Raises
    ------
    ValueError
        If the target is not a finite 3-D point or is at the platform centre.
    MotorLimitError
        If the target needs pan past +-90 deg (beside or behind the platform), tilt
        past +-30 deg, or vergence past 15 deg (nearer than about 0.52 m).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 2.2.1 and 6.1 (symmetric vergence).
    """
    P = _point3("target_home", target_home)
    baseline_m = _positive("baseline_m", baseline_m)
    x, y, z = P
    rho = math.hypot(x, z)
    distance = float(np.linalg.norm(P))
    if distance < 1e-9:
        raise ValueError("target_home is at the platform centre; there is no direction to aim in")
    pan = math.atan2(x, z) if rho > 1e-12 else 0.0
    tilt = math.atan2(-y, rho)
    vergence = math.atan2(baseline_m / 2.0, distance)
    _check_limits(P, pan, tilt, (vergence, vergence))
    return Aim(pan, tilt, vergence, vergence, P)


def aim_camera_at(target_home, side: str, *, vergence: float = 0.0,
                  baseline_m: float = BASELINE_M) -> Aim:
    """Pan and tilt that put a home point on one camera's optical axis.

    Both cameras keep the inward vergence ``vergence`` (default 0: parallel axes, the
    paper's starting configuration). The tilt makes the platform's horizontal plane
    contain the target; the pan then turns the ``side`` camera's axis onto it. With
    ``q`` the target's coordinate along the platform's x axis and ``R`` its distance
    from the platform centre, the axis condition is ``q = s0 + k sqrt(R**2 - q**2)``
    with ``s0 = -B/2, k = tan(v)`` for the left camera and ``s0 = B/2, k = -tan(v)``
    for the right, a quadratic in ``q``.

    Returns
    -------
    aim : Aim

    Raises
    ------
    ValueError
        If the target is not a finite 3-D point, or lies within half a baseline of
        the platform centre (no pan can bring it onto the axis).
    MotorLimitError
        If the angles needed are past the travel limits.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.2.1.
    """
    P = _point3("target_home", target_home)
    check_side(side)
    baseline_m = _positive("baseline_m", baseline_m)
    vergence = _positive("vergence", vergence, lo=0.0, lo_open=False, hi=VERGENCE_LIMIT_RAD)
    x, y, z = P
    R = float(np.linalg.norm(P))
    rho = math.hypot(x, z)
    s0 = -baseline_m / 2.0 if side == "left" else baseline_m / 2.0
    k = math.tan(vergence) * (1.0 if side == "left" else -1.0)
    if R <= baseline_m / 2.0 + 1e-9:
        raise ValueError(f"target_home {P.tolist()} m is within half a baseline of the platform centre; "
                         f"no pan puts it on the {side} camera's axis")
    # (1 + k^2) q^2 - 2 s0 q + s0^2 - k^2 R^2 = 0; keep the root in front (q - s0 has k's sign)
    A, Bq, C = 1.0 + k * k, -2.0 * s0, s0 * s0 - k * k * R * R
    disc = max(Bq * Bq - 4 * A * C, 0.0)
    roots = [(-Bq + sgn * math.sqrt(disc)) / (2 * A) for sgn in (1.0, -1.0)]
    q = min(roots, key=lambda r: abs((r - s0) - k * math.sqrt(max(R * R - r * r, 0.0))))
    if abs(q) > rho + 1e-12:
        raise _limit_error(P, f"it lies too close to the vertical through the platform centre for the "
                              f"{side} camera's axis")
    pan = math.atan2(x, z) - math.asin(max(-1.0, min(1.0, q / rho)))
    # forward component in the panned frame, then the tilt that levels the target
    qz = x * math.sin(pan) + z * math.cos(pan)
    tilt = math.atan2(-y, qz)
    pan = (pan + math.pi) % (2 * math.pi) - math.pi
    _check_limits(P, pan, tilt, (vergence, vergence))
    if qz <= 0:
        raise _limit_error(P, "it lies behind the platform")
    return Aim(pan, tilt, vergence, vergence, P)


# --------------------------------------------------------------------- registration
def ncc_score(left, right, *, method: str = "ccoeff") -> float:
    """Normalised cross-correlation of two equal-size windows (Section 2.2.2).

    Parameters
    ----------
    left, right : (h, w) ndarray, grey levels
    method : {'ccoeff', 'ccorr'}
        ``'ccoeff'``: zero-mean NCC (OpenCV ``TM_CCOEFF_NORMED``), in [-1, 1],
        insensitive to a brightness offset; ``'ccorr'``: the paper's criterion
        ``d^2`` without mean removal (``TM_CCORR_NORMED``, squared as printed is the
        same maximiser), in [0, 1].

    Returns
    -------
    score : float
    """
    left = np.asarray(left, dtype=np.float32)
    right = np.asarray(right, dtype=np.float32)
    if left.ndim != 2 or left.shape != right.shape:
        raise ValueError(f"NCC needs two 2-D windows of the same shape, got {left.shape} and {right.shape}")
    if method not in ("ccoeff", "ccorr"):
        raise ValueError(f"method must be 'ccoeff' or 'ccorr', got {method!r}")
    flag = cv2.TM_CCOEFF_NORMED if method == "ccoeff" else cv2.TM_CCORR_NORMED
    return float(cv2.matchTemplate(right, left, flag)[0, 0])


@dataclass
class NCCCurve:
    """NCC of the image centres against the (symmetric) vergence (Section 2.2.2).

    Attributes
    ----------
    vergence_rad : (n,) ndarray, rad
        Per-camera inward vergence of each sample (whole motor steps).
    score : (n,) ndarray
        NCC of the centre windows at that vergence.
    best_index : int
    best_vergence_rad : float, rad
        Vergence of the best sample; the motors are left here.
    refined_vergence_rad : float, rad
        Sub-step vergence at the vertex of the parabola through the best sample and
        its neighbours (equal to ``best_vergence_rad`` at an end of the curve).
    method : str
    window : tuple
        (row, col, height, width) of the compared windows.
    frames : int
        Frames grabbed for the curve.
    """

    vergence_rad: np.ndarray
    score: np.ndarray
    best_index: int
    best_vergence_rad: float
    refined_vergence_rad: float
    method: str = "ccoeff"
    window: tuple = ()
    frames: int = 0

    @property
    def best_score(self) -> float:
        return float(self.score[self.best_index])

    @property
    def peak_interior(self) -> bool:
        """True when the maximum is not at an end of the sampled range."""
        return 0 < self.best_index < len(self.score) - 1

    def to_dict(self) -> dict:
        return {"vergence_rad": [float(v) for v in self.vergence_rad], "score": [float(s) for s in self.score],
                "best_index": int(self.best_index), "best_vergence_rad": float(self.best_vergence_rad),
                "refined_vergence_rad": float(self.refined_vergence_rad), "method": self.method,
                "window": [int(w) for w in self.window], "frames": int(self.frames)}

    @classmethod
    def from_dict(cls, data: dict) -> "NCCCurve":
        return cls(np.asarray(data["vergence_rad"], float), np.asarray(data["score"], float),
                   int(data["best_index"]), float(data["best_vergence_rad"]),
                   float(data["refined_vergence_rad"]), data.get("method", "ccoeff"),
                   tuple(data.get("window", ())), int(data.get("frames", 0)))


def _centre_window(size: int) -> tuple:
    size = _positive("window size", size, integer=True, lo=8, lo_open=False, hi=512)
    r = (512 - size) // 2
    return (r, r, size, size)


def register_vergence(device, *, half_range_steps: int = 8, window_px: int = NCC_WINDOW_PX,
                      method: str = "ccoeff", max_extensions: int = 2) -> NCCCurve:
    """Vary the symmetric vergence in motor steps and keep the best NCC of the centres.

    Starting from the device's current vergence (the mean of the two cameras', rounded
    to a step), both cameras are verged to each whole step in
    ``v0 - half_range_steps .. v0 + half_range_steps``; at each the ``window_px``
    square centre windows of both images are grabbed and compared by
    :func:`ncc_score`. If the maximum lies at an end of the range, the range is
    extended by ``half_range_steps`` on that side (at most ``max_extensions`` times).
    The motors are left at the best step.

    Parameters
    ----------
    device : HeadDevice
        The observer's head (``move``, ``grab``, ``state``).
    half_range_steps : int
        Steps searched on each side (default 8: +-6 cm at 2.5 m, about three times
        the spread of a focus range at 105 mm, which set the starting vergence).
    window_px : int
        Side of the centre windows (px).
    method : {'ccoeff', 'ccorr'}
        See :func:`ncc_score`.
    max_extensions : int

    Returns
    -------
    curve : NCCCurve
        Sorted by vergence; ``refined_vergence_rad`` is the parabola vertex through the
        best sample and its neighbours (sub-step), clipped to +-half a step.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 2.2.2 and 5 (step 2.3), 6.3.
    """
    half_range_steps = _positive("half_range_steps", half_range_steps, integer=True, lo=1, lo_open=False, hi=200)
    max_extensions = _positive("max_extensions", max_extensions, integer=True, lo=0, lo_open=False, hi=20)
    window = _centre_window(window_px)
    if method not in ("ccoeff", "ccorr"):
        raise ValueError(f"method must be 'ccoeff' or 'ccorr', got {method!r}")
    state = device.state
    v0 = int(round((state.vergence_left_steps + state.vergence_right_steps) / 2.0))
    max_step = int(round(VERGENCE_LIMIT_RAD / VERGENCE_STEP_RAD))
    frames0 = device.frames_grabbed
    scores: dict[int, float] = {}

    def sample(steps):
        for s in steps:
            if s in scores or not 0 <= s <= max_step:
                continue
            device.move(vergence=s * VERGENCE_STEP_RAD)
            left, right = device.grab("left", window), device.grab("right", window)
            scores[s] = ncc_score(left, right, method=method)

    lo, hi = v0 - half_range_steps, v0 + half_range_steps
    sample(range(lo, hi + 1))
    for _ in range(max_extensions):
        best = max(scores, key=scores.get)
        if best == min(scores) and best > 0:
            lo -= half_range_steps
            sample(range(lo, best))
        elif best == max(scores) and best < max_step:
            hi += half_range_steps
            sample(range(best + 1, hi + 1))
        else:
            break
    steps = np.array(sorted(scores))
    score = np.array([scores[s] for s in steps])
    i = int(np.argmax(score))
    refined = float(steps[i])
    if 0 < i < len(steps) - 1 and steps[i + 1] - steps[i - 1] == 2:
        y0, y1, y2 = score[i - 1], score[i], score[i + 1]
        curvature = y0 - 2 * y1 + y2
        if curvature < 0:
            refined += float(np.clip(0.5 * (y0 - y2) / curvature, -0.5, 0.5))
    device.move(vergence=float(steps[i]) * VERGENCE_STEP_RAD)
    return NCCCurve(vergence_rad=steps * VERGENCE_STEP_RAD, score=score, best_index=i,
                    best_vergence_rad=float(steps[i]) * VERGENCE_STEP_RAD,
                    refined_vergence_rad=refined * VERGENCE_STEP_RAD, method=method, window=window,
                    frames=device.frames_grabbed - frames0)


# -------------------------------------------------------------------------- records
def _state_to_dict(state: HeadState | None):
    return None if state is None else asdict(state)


def _state_from_dict(data):
    return None if data is None else HeadState(**{k: int(v) for k, v in data.items()})


def _vec(v):
    return None if v is None else [float(x) for x in np.asarray(v, float)]


def _arr(v):
    return None if v is None else np.asarray(v, float)


def _num(x):
    """JSON has no NaN or inf: store them as strings."""
    x = float(x)
    return x if math.isfinite(x) else str(x)


def _unnum(x):
    return float(x)


@dataclass
class RangeEstimate:
    """One range estimate along an optical axis, with where it came from.

    Attributes
    ----------
    attempt : int
        0 for the initial estimate that made the target, then 1, 2, ... per attempt;
        the registered vergence is tagged with the last attempt.
    stage : {'initial', 'attempt', 'registered'}
    source : {'focus_left', 'focus_right', 'vergence'}
    side : {'left', 'right'}
        The camera along whose optical axis the range is measured.
    range_m : float, m
        NaN when focus found no peak; inf for parallel axes.
    point_home : (3,) ndarray or None, m
        The scene point the range locates on that axis.
    found : bool
    confidence : float
        The focus search's confidence (1 for vergence).
    frames : int
        Frames grabbed for this estimate.
    """

    attempt: int
    stage: str
    source: str
    side: str
    range_m: float
    point_home: np.ndarray | None
    found: bool = True
    confidence: float = 1.0
    frames: int = 0

    def to_dict(self) -> dict:
        return {"attempt": self.attempt, "stage": self.stage, "source": self.source, "side": self.side,
                "range_m": _num(self.range_m), "point_home": _vec(self.point_home), "found": bool(self.found),
                "confidence": _num(self.confidence), "frames": int(self.frames)}

    @classmethod
    def from_dict(cls, d: dict) -> "RangeEstimate":
        return cls(int(d["attempt"]), d["stage"], d["source"], d["side"], _unnum(d["range_m"]),
                   _arr(d["point_home"]), bool(d["found"]), _unnum(d["confidence"]), int(d["frames"]))


@dataclass
class FixationAttempt:
    """One pass of steps 2.2.1 and 2.2.2: aim, focus both cameras, compare with vergence.

    Attributes
    ----------
    index : int
        1, 2, ...
    state : HeadState
        Motor positions while the ranges were measured.
    target_home : (3,) ndarray, m
        The point aimed at.
    focus_range_left, focus_range_right : float, m
        Range along each optical axis by focus (NaN if no focus peak was found).
    vergence_range_left, vergence_range_right : float, m
        Ranges implied by the vergence along each axis.
    agree_left, agree_right : bool
        Whether each focus range agrees with the vergence range.
    tolerance : float
        Relative tolerance used (see :func:`ranges_agree`).
    action : str
        What the system did next.
    frames : int
        Frames grabbed in this attempt.
    """

    index: int
    state: HeadState
    target_home: np.ndarray
    focus_range_left: float
    focus_range_right: float
    vergence_range_left: float
    vergence_range_right: float
    agree_left: bool
    agree_right: bool
    tolerance: float
    action: str = ""
    frames: int = 0

    @property
    def agreement(self) -> bool:
        """All three ranges agree: both image centres show the same point in focus."""
        return bool(self.agree_left and self.agree_right)

    @property
    def blocked_side(self) -> str | None:
        """The obstructed camera, if exactly one disagrees and sees nearer than the target.

        That camera's image centre shows a surface in front of the point of vergence:
        its view of the target is blocked (Figure 2b). None otherwise (agreement, both
        disagreeing, or a camera that sees farther than the target).
        """
        disagreeing = [s for s in SIDES if not getattr(self, f"agree_{s}")]
        if len(disagreeing) != 1:
            return None
        side = disagreeing[0]
        focus = getattr(self, f"focus_range_{side}")
        return side if math.isfinite(focus) and focus < getattr(self, f"vergence_range_{side}") else None

    def focus_point(self, side: str) -> np.ndarray | None:
        """Home point located by ``side``'s focus range (None if focus failed)."""
        r = self.focus_range_left if side == "left" else self.focus_range_right
        return axis_point(self.state, side, r) if np.isfinite(r) and r > 0 else None

    def row(self) -> dict:
        s = self.state
        return {"attempt": self.index, "pan_deg": math.degrees(s.pan), "tilt_deg": math.degrees(s.tilt),
                "vergence_left_deg": math.degrees(s.vergence_left),
                "vergence_right_deg": math.degrees(s.vergence_right),
                "target_x_m": float(self.target_home[0]), "target_y_m": float(self.target_home[1]),
                "target_z_m": float(self.target_home[2]),
                "focus_range_left_m": self.focus_range_left, "focus_range_right_m": self.focus_range_right,
                "vergence_range_left_m": self.vergence_range_left,
                "vergence_range_right_m": self.vergence_range_right,
                "agree_left": self.agree_left, "agree_right": self.agree_right, "agreement": self.agreement,
                "tolerance": self.tolerance, "action": self.action, "frames": self.frames}

    def to_dict(self) -> dict:
        return {"index": self.index, "state": _state_to_dict(self.state), "target_home": _vec(self.target_home),
                "focus_range_left": _num(self.focus_range_left), "focus_range_right": _num(self.focus_range_right),
                "vergence_range_left": _num(self.vergence_range_left),
                "vergence_range_right": _num(self.vergence_range_right),
                "agree_left": bool(self.agree_left), "agree_right": bool(self.agree_right),
                "tolerance": float(self.tolerance), "action": self.action, "frames": int(self.frames)}

    @classmethod
    def from_dict(cls, d: dict) -> "FixationAttempt":
        return cls(int(d["index"]), _state_from_dict(d["state"]), _arr(d["target_home"]),
                   _unnum(d["focus_range_left"]), _unnum(d["focus_range_right"]),
                   _unnum(d["vergence_range_left"]), _unnum(d["vergence_range_right"]),
                   bool(d["agree_left"]), bool(d["agree_right"]), float(d["tolerance"]), d.get("action", ""),
                   int(d.get("frames", 0)))


@dataclass
class Occlusion:
    """An occlusion detected during fixation (Section 2.2.3, Figure 2b).

    Attributes
    ----------
    attempt : int
        Attempt in which it was detected.
    blocked_side : {'left', 'right'}
        The camera whose view of the target is obstructed.
    occluded_point_home : (3,) ndarray, m
        The target's 3-D estimate from the camera whose focus agrees with it (``P``).
    blocking_point_home : (3,) ndarray, m
        The nearer point at the obstructed camera's image centre, located by its focus
        range (``Q``).
    occluded_range_m, blocking_range_m : float, m
        The two focus ranges (along the seeing and the obstructed camera's axes).
    """

    attempt: int
    blocked_side: str
    occluded_point_home: np.ndarray
    blocking_point_home: np.ndarray
    occluded_range_m: float
    blocking_range_m: float

    def to_dict(self) -> dict:
        return {"attempt": self.attempt, "blocked_side": self.blocked_side,
                "occluded_point_home": _vec(self.occluded_point_home),
                "blocking_point_home": _vec(self.blocking_point_home),
                "occluded_range_m": float(self.occluded_range_m), "blocking_range_m": float(self.blocking_range_m)}

    @classmethod
    def from_dict(cls, d: dict) -> "Occlusion":
        return cls(int(d["attempt"]), d["blocked_side"], _arr(d["occluded_point_home"]),
                   _arr(d["blocking_point_home"]), float(d["occluded_range_m"]), float(d["blocking_range_m"]))


@dataclass
class FixationRecord:
    """Everything one exploratory fixation did (Section 5, step 2).

    Attributes
    ----------
    success : bool
        True when the three ranges agreed and the NCC registration found an interior
        peak above ``min_ncc``.
    reason : str
        Why it ended.
    initial_state : HeadState
        Motor positions when fixation started.
    initial_target_home : (3,) ndarray, m
        The first target.
    attempts : list of FixationAttempt
    estimates : list of RangeEstimate
        Every range estimate, with its source.
    occlusions : list of Occlusion
    ncc : NCCCurve or None
    fixated_state : HeadState or None
        Motor positions after registration, still at full zoom.
    final_state : HeadState
        Motor positions at the end (shortest focal length, focused at the fixation).
    fixation_point_home : (3,) ndarray or None, m
        Point of vergence at the registered (sub-step) vergence.
    fixation_range_left, fixation_range_right : float, m
        Ranges from each optic point to the fixation point (in ``fixated_state``).
    frames : int
        Frames grabbed from start to end.
    parameters : dict
        The options used.
    images : dict
        Optional pairs (``'full_zoom'``, ``'min_zoom'``) of (left, right) 8-bit images;
        not saved to JSON.
    """

    success: bool
    reason: str
    initial_state: HeadState
    initial_target_home: np.ndarray | None
    attempts: list = field(default_factory=list)
    estimates: list = field(default_factory=list)
    occlusions: list = field(default_factory=list)
    ncc: NCCCurve | None = None
    fixated_state: HeadState | None = None
    final_state: HeadState | None = None
    fixation_point_home: np.ndarray | None = None
    fixation_range_left: float = math.nan
    fixation_range_right: float = math.nan
    frames: int = 0
    parameters: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict, repr=False)

    # summaries
    @property
    def occlusion_detected_first_attempt(self) -> bool:
        return any(o.attempt == 1 for o in self.occlusions)

    @property
    def fixation_distance(self) -> float:
        """Distance (m) from the platform centre (home origin) to the fixation point."""
        return math.nan if self.fixation_point_home is None else float(np.linalg.norm(self.fixation_point_home))

    def to_row(self) -> dict:
        """One flat dict (a pandas row) summarising the fixation."""
        F = self.fixation_point_home if self.fixation_point_home is not None else np.full(3, np.nan)
        s = self.fixated_state
        first = self.occlusions[0] if self.occlusions else None
        return {
            "success": self.success, "reason": self.reason, "attempts": len(self.attempts),
            "occlusions": len(self.occlusions),
            "occlusion_detected_first_attempt": self.occlusion_detected_first_attempt,
            "first_blocked_side": first.blocked_side if first else "",
            "fixation_x_m": float(F[0]), "fixation_y_m": float(F[1]), "fixation_z_m": float(F[2]),
            "fixation_distance_m": self.fixation_distance,
            "fixation_range_left_m": self.fixation_range_left, "fixation_range_right_m": self.fixation_range_right,
            "pan_deg": math.degrees(s.pan) if s else math.nan, "tilt_deg": math.degrees(s.tilt) if s else math.nan,
            "vergence_deg": math.degrees(s.vergence_left) if s else math.nan,
            "registered_vergence_deg": math.degrees(self.ncc.refined_vergence_rad) if self.ncc else math.nan,
            "ncc_best": self.ncc.best_score if self.ncc else math.nan,
            "frames": self.frames,
        }

    def attempts_frame(self):
        """pandas DataFrame, one row per attempt (the focus/vergence agreement table)."""
        import pandas as pd

        return pd.DataFrame([a.row() for a in self.attempts])

    def estimates_frame(self):
        """pandas DataFrame, one row per range estimate."""
        import pandas as pd

        rows = []
        for e in self.estimates:
            P = e.point_home if e.point_home is not None else np.full(3, np.nan)
            rows.append({"attempt": e.attempt, "stage": e.stage, "source": e.source, "side": e.side,
                         "range_m": e.range_m, "x_m": P[0], "y_m": P[1], "z_m": P[2], "found": e.found,
                         "confidence": e.confidence, "frames": e.frames})
        return pd.DataFrame(rows)

    # persistence
    def to_dict(self) -> dict:
        return {
            "success": bool(self.success), "reason": self.reason,
            "initial_state": _state_to_dict(self.initial_state),
            "initial_target_home": _vec(self.initial_target_home),
            "attempts": [a.to_dict() for a in self.attempts],
            "estimates": [e.to_dict() for e in self.estimates],
            "occlusions": [o.to_dict() for o in self.occlusions],
            "ncc": self.ncc.to_dict() if self.ncc else None,
            "fixated_state": _state_to_dict(self.fixated_state), "final_state": _state_to_dict(self.final_state),
            "fixation_point_home": _vec(self.fixation_point_home),
            "fixation_range_left": _num(self.fixation_range_left),
            "fixation_range_right": _num(self.fixation_range_right),
            "frames": int(self.frames), "parameters": self.parameters,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "FixationRecord":
        return cls(
            success=bool(d["success"]), reason=d["reason"], initial_state=_state_from_dict(d["initial_state"]),
            initial_target_home=_arr(d["initial_target_home"]),
            attempts=[FixationAttempt.from_dict(a) for a in d["attempts"]],
            estimates=[RangeEstimate.from_dict(e) for e in d["estimates"]],
            occlusions=[Occlusion.from_dict(o) for o in d["occlusions"]],
            ncc=NCCCurve.from_dict(d["ncc"]) if d.get("ncc") else None,
            fixated_state=_state_from_dict(d.get("fixated_state")), final_state=_state_from_dict(d["final_state"]),
            fixation_point_home=_arr(d.get("fixation_point_home")),
            fixation_range_left=_unnum(d["fixation_range_left"]),
            fixation_range_right=_unnum(d["fixation_range_right"]),
            frames=int(d["frames"]), parameters=dict(d.get("parameters", {})))

    def save(self, path) -> Path:
        """Write the record as JSON (atomically); images are not saved."""
        from vsrlib.common.files import atomic_write_bytes

        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n"
        atomic_write_bytes(path, text.encode())
        return path

    @classmethod
    def load(cls, path) -> "FixationRecord":
        """Read a record written by :meth:`save`."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as e:
            raise ValueError(f"cannot read fixation record {path}: {e.strerror}") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"fixation record {path} is not valid JSON: {e}") from None
        try:
            return cls.from_dict(data)
        except (KeyError, TypeError) as e:
            raise ValueError(f"fixation record {path} lacks or misformats a field: {e}") from None


# ------------------------------------------------------------------------ fixation
def ranges_agree(focus_range_m, vergence_range_m, *, agreement: float = DEFAULT_AGREEMENT,
                 rms_residual_m: float = 0.0) -> bool:
    """Do a focus range and a vergence range agree?

    They agree when ``|focus - vergence| <= tol * vergence`` with
    ``tol = max(agreement, 3 * rms_residual_m / vergence)``: the relative threshold,
    widened to three times the focus calibration's rms residual where that is larger.

    The default 2 % is argued from what makes two honest ranges of the same point
    differ: (i) the focus range error, at 105 mm f/2.8 in a 48 x 48 window a 1 cm
    depth change alters the blur by 0.5 px, so the search resolves a fraction of a
    centimetre at 2.5 m (measured on the lab scene: 0.01 to 0.03 %); (ii) vergence
    quantisation, half a 0.01 deg step, 0.16 % at 2.5 m, 0.33 % at 3.6 m, growing as
    the square of the distance (about 1 % at 6 m); (iii) the spread of depth inside the
    focus window on a slanted surface (the barrel, seen 40 deg off its normal, spans
    1.2 cm, 0.5 %). 2 % covers their sum with margin out to about 6 m, and is still
    far below the depth gaps that break fixation (the barrel stands 1 m, 30 %, in
    front of the wall). A focus search that found no peak (NaN) never agrees.
    """
    f, v = float(focus_range_m), float(vergence_range_m)
    if not (math.isfinite(f) and math.isfinite(v) and v > 0):
        return False
    tol = max(float(agreement), 3.0 * float(rms_residual_m) / v)
    return abs(f - v) <= tol * v


def _focus(device, side, calibration, focus_options):
    from vsrlib.observer.cues.focus import search_focus  # imported here so geometry works without the focus stage

    frames0 = device.frames_grabbed
    result = search_focus(device, side, calibration, **focus_options)
    depth = float(result.depth_m) if result.found else math.nan
    return result, depth, device.frames_grabbed - frames0


def _rms(calibration, zoom_m) -> float:
    try:
        return float(calibration.at(zoom_m).rms_residual_m)
    except Exception:  # a calibration without this zoom: the relative threshold alone
        return 0.0


def measure_attempt(device, target_home, calibration, *, index: int = 1, agreement: float = DEFAULT_AGREEMENT,
                    focus_options: dict | None = None, estimates: list | None = None) -> FixationAttempt:
    """Steps 2.1 to 2.2.1: aim at a target, range by focus in both cameras, compare.

    Parameters
    ----------
    device : HeadDevice
    target_home : (3,) array_like, m
    calibration : LensCalibration
        The observer's focus calibration (must cover the current zoom).
    index : int
        Attempt number stored in the result.
    agreement : float
        Relative tolerance (see :func:`ranges_agree`).
    focus_options : dict, optional
        Keyword options for :func:`vsrlib.observer.cues.focus.search_focus` (window, criterion, ...).
    estimates : list, optional
        If given, the attempt's RangeEstimates are appended to it.

    Returns
    -------
    attempt : FixationAttempt

    Raises
    ------
    MotorLimitError
        If the target is outside the travel limits (nothing moves).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 5 (step 2.2) and 6.3.
    """
    aim = aim_at(target_home)
    frames0 = device.frames_grabbed
    device.move(**aim.command())
    state = device.state
    tol_rms = _rms(calibration, state.zoom)
    focus_ranges, records = {}, []
    for side in SIDES:
        result, depth, frames = _focus(device, side, calibration, dict(focus_options or {}))
        focus_ranges[side] = depth
        P = axis_point(state, side, depth) if math.isfinite(depth) and depth > 0 else None
        records.append(RangeEstimate(index, "attempt", f"focus_{side}", side, depth, P, bool(result.found),
                                     float(result.confidence), frames))
    v_left, v_right = vergence_ranges(state)
    V = vergence_point(state)
    records += [RangeEstimate(index, "attempt", "vergence", "left", v_left, V),
                RangeEstimate(index, "attempt", "vergence", "right", v_right, V)]
    if estimates is not None:
        estimates.extend(records)
    tol = max(float(agreement), 3.0 * tol_rms / max(min(v_left, v_right), 1e-9))
    return FixationAttempt(
        index=index, state=state, target_home=np.asarray(aim.target_home, float),
        focus_range_left=focus_ranges["left"], focus_range_right=focus_ranges["right"],
        vergence_range_left=v_left, vergence_range_right=v_right,
        agree_left=ranges_agree(focus_ranges["left"], v_left, agreement=agreement, rms_residual_m=tol_rms),
        agree_right=ranges_agree(focus_ranges["right"], v_right, agreement=agreement, rms_residual_m=tol_rms),
        tolerance=tol, frames=device.frames_grabbed - frames0)


def initial_target_from_left_centre(device, calibration, *, zoom_m: float = FIXATION_ZOOM_M,
                                    f_number: float = FIXATION_F_NUMBER,
                                    focus_options: dict | None = None) -> tuple[np.ndarray | None, RangeEstimate]:
    """The paper's first target: the left camera's centre point, located by focus.

    Zooms both lenses to ``zoom_m`` at ``f_number`` (the head keeps its pan, tilt and
    vergence, in the paper parallel axes at pan 0), searches focus in the left
    camera's centre window and places the point on the left optical axis at that
    range (Section 6.3).

    Returns
    -------
    target_home : (3,) ndarray or None, m
        None if focus found no peak.
    estimate : RangeEstimate
        Source ``'focus_left'``, stage ``'initial'``.
    """
    device.move(zoom=zoom_m, f_number=f_number)
    result, depth, frames = _focus(device, "left", calibration, dict(focus_options or {}))
    state = device.state
    P = axis_point(state, "left", depth) if math.isfinite(depth) and depth > 0 else None
    return P, RangeEstimate(0, "initial", "focus_left", "left", depth, P, bool(result.found),
                            float(result.confidence), frames)


def _near(P, others, tol_rel):
    return any(np.linalg.norm(P - Q) <= tol_rel * max(np.linalg.norm(Q), 1e-9) for Q in others)


def _next_target(attempt: FixationAttempt, tried: list, tol: float):
    """Decide what to aim at after a disagreement; returns (target or None, occlusion or None, action)."""
    points = {side: attempt.focus_point(side) for side in SIDES}
    ranges = {"left": attempt.focus_range_left, "right": attempt.focus_range_right}
    found = [s for s in SIDES if points[s] is not None]
    if not found:
        return None, None, "stop: neither camera found a focus peak"
    occlusion = None
    blocked = attempt.blocked_side
    if blocked is not None and points["left" if blocked == "right" else "right"] is not None:
        # One camera sees a nearer surface than the target: it is obstructed (Figure 2b).
        seeing = "left" if blocked == "right" else "right"
        occlusion = Occlusion(attempt.index, blocked, points[seeing], points[blocked], ranges[seeing],
                              ranges[blocked])
    # Candidates: the nearer point first (Figure 2c), then the farther one (Figure 2d).
    order = sorted(found, key=lambda s: float(np.linalg.norm(points[s])))
    for side in order:
        if not _near(points[side], tried, tol):
            what = "nearer" if side == order[0] else "farther"
            action = f"re-aim at the {what} point: the {side} image centre, by its focus range"
            if occlusion is not None:
                action = f"occlusion ({occlusion.blocked_side} camera blocked); " + action
            return points[side], occlusion, action
    return None, occlusion, "stop: every point the focus ranges indicate has been tried"


def fixate(device, target_home, calibration, *, max_attempts: int = 4, agreement: float = DEFAULT_AGREEMENT,
           zoom_m: float = FIXATION_ZOOM_M, f_number: float = FIXATION_F_NUMBER,
           focus_options: dict | None = None, ncc_half_range_steps: int = 8,
           ncc_window_px: int = NCC_WINDOW_PX, ncc_method: str = "ccoeff", min_ncc: float = 0.5,
           final_zoom_m: float = ZOOM_MIN_M, final_f_number: float | None = None,
           grab_pairs: bool = False, pair_window=None) -> FixationRecord:
    """Exploratory fixation (Section 5, step 2): aim, check by focus, avoid occlusions, register.

    1. Zoom both lenses to ``zoom_m`` at ``f_number``.
    2. Aim both cameras at the target (:func:`aim_at`); each camera ranges along its
       optical axis by focus; compare both with the ranges implied by the vergence
       (:func:`ranges_agree`). If exactly one camera's focus range is shorter than its
       vergence range, its view is obstructed: an :class:`Occlusion` is stored with the
       occluded point (from the agreeing camera's focus) and the blocking point. The
       next target is the nearer point that the focus ranges indicate (the centre of
       the obstructed camera's image, Figure 2c); if it was tried already, the farther
       one (Figure 2d). Repeat until the three ranges agree, at most ``max_attempts``.
    3. Register the image centres: :func:`register_vergence` (NCC over vergence steps).
    4. Return the lenses to ``final_zoom_m`` with each focus motor set, through the
       calibration, to that camera's range to the fixation point, and the aperture to
       ``final_f_number`` (default: the aperture at entry).

    Parameters
    ----------
    device : HeadDevice
        The observer's head; only ``move``, ``grab``, ``state`` and ``frames_grabbed``
        are used.
    target_home : (3,) array_like (m) or 'left_centre'
        The first target, or ``'left_centre'`` for the paper's start: the left
        camera's centre point located by focus from the current pose
        (:func:`initial_target_from_left_centre`).
    calibration : LensCalibration
        Focus calibration covering ``zoom_m`` and ``final_zoom_m``.
    max_attempts : int
        Bound on aim-and-check passes.
    agreement : float
        Relative range tolerance (default 2 %, see :func:`ranges_agree`).
    zoom_m, f_number : float
        Lens settings for fixation (default 105 mm, f/2.8).
    focus_options : dict, optional
        Passed to :func:`vsrlib.observer.cues.focus.search_focus`.
    ncc_half_range_steps, ncc_window_px, ncc_method :
        See :func:`register_vergence`.
    min_ncc : float
        Registration fails below this best NCC score.
    final_zoom_m, final_f_number : float
    grab_pairs : bool
        Also grab the fixated pair at full zoom and at the final zoom (Figures 6 and 7)
        into ``record.images``; ``pair_window`` limits them to a window.

    Returns
    -------
    record : FixationRecord
        ``success`` False with a ``reason`` when the ranges never agree, focus finds
        nothing, a derived target is outside the travel limits, or the registration has
        no clear peak; fixate does not raise for these.

    Raises
    ------
    ValueError, TypeError
        Bad options or a malformed target.
    MotorLimitError
        If the *given* first target is outside the travel limits (nothing moves).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 2.2.2, 2.2.3, 5 (step 2) and 6.3.
    """
    max_attempts = _positive("max_attempts", max_attempts, integer=True, lo=1, lo_open=False, hi=100)
    agreement = _positive("agreement", agreement, hi=1.0)
    min_ncc = _positive("min_ncc", min_ncc, lo=-1.0, lo_open=False, hi=1.0)
    for name, z in (("zoom_m", zoom_m), ("final_zoom_m", final_zoom_m)):
        if not isinstance(z, (int, float)) or not ZOOM_MIN_M - 1e-12 <= z <= ZOOM_MAX_M + 1e-12:
            raise ValueError(f"{name} must be a focal length in {ZOOM_MIN_M}..{ZOOM_MAX_M} m, got {z!r}")
    _positive("ncc_half_range_steps", ncc_half_range_steps, integer=True, lo=1, lo_open=False, hi=200)
    _centre_window(ncc_window_px)
    if ncc_method not in ("ccoeff", "ccorr"):
        raise ValueError(f"ncc_method must be 'ccoeff' or 'ccorr', got {ncc_method!r}")
    if focus_options is not None and not isinstance(focus_options, dict):
        raise TypeError(f"focus_options must be a dict of search_focus options, got {type(focus_options).__name__}")
    if isinstance(target_home, str):
        if target_home != "left_centre":
            raise ValueError(f"target_home must be a 3-D point (m) or 'left_centre', got {target_home!r}")
        start_mode = "left_centre"
    else:
        start_mode = "point"
        aim_at(target_home)  # a clear MotorLimitError now, before anything moves
    parameters = {"max_attempts": max_attempts, "agreement": agreement, "zoom_m": zoom_m, "f_number": f_number,
                  "focus_options": {k: (list(v) if isinstance(v, tuple) else v)
                                    for k, v in (focus_options or {}).items()},
                  "ncc_half_range_steps": ncc_half_range_steps, "ncc_window_px": ncc_window_px,
                  "ncc_method": ncc_method, "min_ncc": min_ncc, "final_zoom_m": final_zoom_m,
                  "start": start_mode}
    frames0 = device.frames_grabbed
    initial_state = device.state
    entry_f_number = initial_state.f_number
    estimates: list = []
    record = FixationRecord(success=False, reason="", initial_state=initial_state, initial_target_home=None,
                            estimates=estimates, parameters=parameters)

    device.move(zoom=zoom_m, f_number=f_number)
    if start_mode == "left_centre":
        target, initial = initial_target_from_left_centre(device, calibration, zoom_m=zoom_m, f_number=f_number,
                                                          focus_options=focus_options)
        estimates.append(initial)
        if target is None:
            return _finish(device, record, calibration, "the left camera found no focus peak at its centre",
                           final_zoom_m, final_f_number or entry_f_number, frames0, grab_pairs, pair_window)
    else:
        target = np.asarray(target_home, float)
    record.initial_target_home = np.asarray(target, float)

    tried: list = []
    settled = None
    reason = ""
    for index in range(1, max_attempts + 1):
        tried.append(np.asarray(target, float))
        try:
            attempt = measure_attempt(device, target, calibration, index=index, agreement=agreement,
                                      focus_options=focus_options, estimates=estimates)
        except MotorLimitError as e:
            reason = f"attempt {index}: {e}"
            break
        record.attempts.append(attempt)
        if attempt.agreement:
            attempt.action = "ranges agree: register vergence"
            settled = attempt
            break
        target, occlusion, action = _next_target(attempt, tried, agreement)
        attempt.action = action
        if occlusion is not None:
            record.occlusions.append(occlusion)
        if target is None:
            reason = f"attempt {index}: {action}"
            break
    else:
        reason = f"focus and vergence ranges did not agree in {max_attempts} attempt(s)"
    if settled is None:
        return _finish(device, record, calibration, reason or "no agreement", final_zoom_m,
                       final_f_number or entry_f_number, frames0, grab_pairs, pair_window)

    curve = register_vergence(device, half_range_steps=ncc_half_range_steps, window_px=ncc_window_px,
                              method=ncc_method)
    record.ncc = curve
    state = device.state
    record.fixated_state = state
    v = curve.refined_vergence_rad
    record.fixation_point_home = vergence_point(state, vergence_left=v, vergence_right=v)
    F = record.fixation_point_home
    record.fixation_range_left = float(np.linalg.norm(F - optic_point(state, "left")))
    record.fixation_range_right = float(np.linalg.norm(F - optic_point(state, "right")))
    for side, r in (("left", record.fixation_range_left), ("right", record.fixation_range_right)):
        estimates.append(RangeEstimate(settled.index, "registered", "vergence", side, r, F, True,
                                       curve.best_score, curve.frames if side == "left" else 0))
    if grab_pairs:
        record.images["full_zoom"] = device.grab_pair(pair_window)
    if curve.best_score < min_ncc:
        reason = f"registration failed: best NCC {curve.best_score:.3f} < {min_ncc}"
        ok = False
    elif not curve.peak_interior:
        reason = "registration failed: the NCC maximum lies at the end of the searched vergence range"
        ok = False
    else:
        reason = (f"fixated after {len(record.attempts)} attempt(s), "
                  f"{len(record.occlusions)} occlusion(s) avoided; NCC {curve.best_score:.3f}")
        ok = True
    record.success = ok
    return _finish(device, record, calibration, reason, final_zoom_m, final_f_number or entry_f_number, frames0,
                   grab_pairs and "full_zoom" in record.images, pair_window, keep_success=True)


def _finish(device, record, calibration, reason, final_zoom_m, final_f_number, frames0, grab_pairs,
            pair_window, keep_success=False):
    """Lenses back to the shortest focal length, focused at the fixation range (6.3)."""
    if not keep_success:
        record.success = False
    record.reason = reason
    commands = {"zoom": final_zoom_m, "f_number": final_f_number}
    if record.fixation_point_home is not None:
        try:
            cal = calibration.at(final_zoom_m)
            for side, r in (("left", record.fixation_range_left), ("right", record.fixation_range_right)):
                step = float(cal.step_for(r))
                commands[f"focus_{side}"] = int(min(max(round(step), 0), FOCUS_STEPS))
        except (KeyError, ValueError) as e:
            record.reason += f" (focus not set at {final_zoom_m * 1e3:.1f} mm: {e})"
    device.move(**commands)
    record.final_state = device.state
    if grab_pairs:
        record.images["min_zoom"] = device.grab_pair(pair_window)
    record.frames = device.frames_grabbed - frames0
    return record
