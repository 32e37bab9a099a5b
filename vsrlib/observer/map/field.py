"""Directions about the home origin: angles, unit vectors and fields of directions.

The composite map is indexed by direction about the home origin (the platform centre,
which pan and tilt do not move): azimuth positive to the right (+x), elevation positive
up (-y), direction vector ``(sin az cos el, -sin el, cos az cos el)``. A *field* is a
rectangle of directions ``(az_min, az_max, el_min, el_max)`` in rad; the field of
interest is the one coverage is measured over.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5, step 3.3 (the home
   coordinate system).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FIELD_OF_INTEREST_RAD", "directions_from_angles", "angles_from_points", "check_angle_range",
           "check_field"]

FIELD_OF_INTEREST_RAD = (math.radians(-30.0), math.radians(30.0), math.radians(-10.0), math.radians(10.0))
"""The field of interest (docs/architecture.md): (az_min, az_max, el_min, el_max) in rad about home."""


def directions_from_angles(azimuth, elevation) -> np.ndarray:
    """Unit direction vectors in the home frame for azimuth and elevation.

    Parameters
    ----------
    azimuth, elevation : float or ndarray, rad
        Azimuth positive to the right (+x), elevation positive up (-y); they broadcast.

    Returns
    -------
    (..., 3) float ndarray
        ``(sin az cos el, -sin el, cos az cos el)``.
    """
    az, el = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
    ce = np.cos(el)
    return np.stack([np.sin(az) * ce, -np.sin(el), np.cos(az) * ce], axis=-1)


def angles_from_points(P_home) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Azimuth, elevation and range of home-frame points.

    The inverse of :func:`directions_from_angles` times the range.

    Parameters
    ----------
    P_home : (..., 3) float ndarray, m

    Returns
    -------
    azimuth, elevation : (...) float ndarray, rad
    range : (...) float ndarray, m
    """
    P = np.asarray(P_home, float)
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    horizontal = np.hypot(x, z)
    return np.arctan2(x, z), np.arctan2(-y, horizontal), np.sqrt(horizontal ** 2 + y ** 2)


def check_angle_range(name: str, value, limit: float) -> tuple[float, float]:
    """An angle interval ``(min, max)`` in rad with ``-limit <= min < max <= limit``.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : (float, float), rad
    limit : float, rad
        Largest magnitude allowed (pi for azimuth, pi / 2 for elevation).

    Raises
    ------
    TypeError
        ``value`` is not a pair of numbers.
    ValueError
        Not finite, empty or reversed, or beyond ``limit`` (the message suggests degrees
        given by mistake).
    """
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair (min, max) of angles in rad, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi or lo < -limit - 1e-12 or hi > limit + 1e-12:
        raise ValueError(f"{name} must be (min, max) in rad with -{limit:.4f} <= min < max <= {limit:.4f}, "
                         f"got {value!r} (angles are in radians, not degrees)")
    return lo, hi


def check_field(field, *, name: str = "field") -> tuple[float, float, float, float]:
    """A field of directions ``(az_min, az_max, el_min, el_max)`` in rad, as floats.

    Azimuths must lie within +-pi and elevations within +-pi / 2
    (:func:`check_angle_range`).

    Raises
    ------
    TypeError
        ``field`` is not a sequence of numbers.
    ValueError
        Not four values, or an interval out of range.
    """
    try:
        values = tuple(float(v) for v in field)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be (az_min, az_max, el_min, el_max) in rad, got {field!r}") from None
    if len(values) != 4:
        raise ValueError(f"{name} must have 4 values (az_min, az_max, el_min, el_max) in rad, got {field!r}")
    az = check_angle_range(f"{name} azimuth", values[:2], math.pi)
    el = check_angle_range(f"{name} elevation", values[2:], math.pi / 2)
    return az + el
