"""The vergence cue: the point where the two optical axes meet, and aiming the head at a point.

Section 2.2.1 (Figure 1): both optic points lie on the platform's x axis, ``BASELINE_M``
apart; each camera verges about its own vertical axis. With ``a`` and ``b`` the angles
between the baseline and the left and right optical axes, the axes meet at the *point of
vergence*; the vergence angle is ``v = pi - a - b`` and, by the law of sines, the ranges
along the two axes are ``B sin(b) / sin(a + b)`` (left) and ``B sin(a) / sin(a + b)``
(right). :func:`vergence_geometry` is that triangle, :func:`vergence_point` and
:func:`vergence_ranges` apply it to a head state. :func:`aim_at` inverts it: the pan,
tilt and symmetric vergence that put a home point on both optical axes (symmetric
vergence, as the paper did, Section 6.1, so the point lies straight ahead of the
platform); :func:`aim_camera_at` puts a point on one camera's axis. :func:`axis_point`
is how a range along an optical axis (from focus) locates the scene point at that
camera's image centre.

Accuracy of vergence ranging, and what the motors allow
-------------------------------------------------------
With symmetric vergence ``v`` per camera the fixation distance is
``d = (B / 2) / tan(v)``, so one vergence step (0.01 deg = 1.75e-4 rad per camera)
moves the point of vergence by ``d**2 / (B / 2) * 1.75e-4`` ~ 7.8 mm at 2.5 m (0.31 %;
the vergence angle between the axes then changes by 0.02 deg). Rounding to the nearest
step therefore costs at most half of that, 0.16 % at 2.5 m, and 0.5 % is reachable by
stepping the symmetric vergence alone out to about 4 m (beyond it one step exceeds
1 %). Pan (0.001 deg) does not limit this: it only places the point on the midline.

This module is observer code: it knows the head's kinematics (the datasheet) and
nothing of the scene.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2.1 (Figure 1) and 6.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsrlib.common import head as headmod
from vsrlib.common.head import (BASELINE_M, PAN_LIMIT_RAD, SIDES, TILT_LIMIT_RAD, VERGENCE_LIMIT_RAD, HeadState,
                                MotorLimitError, camera2home)
from vsrlib.common.transforms import transform_points
from vsrlib.common.validate import check_number, check_point3, check_side, check_state

__all__ = [
    "VergenceGeometry", "vergence_geometry", "vergence_point", "vergence_ranges",
    "optic_point", "optical_axis", "axis_point", "Aim", "aim_at", "aim_camera_at",
]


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
    baseline_m = check_number("baseline_m", baseline_m, lo=0.0, lo_open=True)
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
    state = check_state("state", state)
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
    state = check_state("state", state)
    vl, vr = _angles(state, vergence_left, vergence_right)
    if vl + vr <= 0.0:
        return math.inf, math.inf
    g = vergence_geometry(math.pi / 2 - vl, math.pi / 2 - vr)
    return g.range_left, g.range_right


def optic_point(state, side: str) -> np.ndarray:
    """The ``side`` camera's optic point in the home frame, (3,) m."""
    return camera2home(check_state("state", state), check_side(side))[:3, 3].copy()


def optical_axis(state, side: str) -> np.ndarray:
    """Unit direction (3,) of the ``side`` camera's optical axis in the home frame."""
    return camera2home(check_state("state", state), check_side(side))[:3, 2].copy()


def axis_point(state, side: str, range_m) -> np.ndarray:
    """The home point (3,) m at ``range_m`` along the ``side`` camera's optical axis.

    This is how a focus range locates the scene point at an image centre (the centre
    ray is the optical axis; Section 5, step 2).
    """
    range_m = check_number("range_m", range_m, lo=0.0, lo_open=True)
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
    P = check_point3("target_home", target_home)
    baseline_m = check_number("baseline_m", baseline_m, lo=0.0, lo_open=True)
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
    P = check_point3("target_home", target_home)
    check_side(side)
    baseline_m = check_number("baseline_m", baseline_m, lo=0.0, lo_open=True)
    vergence = check_number("vergence", vergence, lo=0.0, hi=VERGENCE_LIMIT_RAD)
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
