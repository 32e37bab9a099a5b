"""Camera optics: sensor, pinhole projection at a zoom setting, thin-lens law and blur.

Everything here is the *datasheet* view of the cameras (docs/architecture.md, "The virtual
head"), which the observer may use. The focus motor's true offset and gain differ
from :data:`NOMINAL_FOCUS_MOTOR`; they live on the world side (:mod:`vsrlib.world.render`)
and the observer learns them only by calibration (Section 6.1).

Pinhole model: pixel ``(row, col)`` has its centre at image coordinates
``(x, y) = (col, row)``; the principal point is the sensor centre
``(cx, cy) = (255.5, 255.5)``. The image scale is set by the zoom (focal length)
alone: we model an internally focusing lens with no focus breathing, so that the
pinhole image depends on pose and zoom but not on focus or aperture (docs/architecture.md).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 2.3 (lens law, blur).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SENSOR_PX = 512
"""Sensor size in pixels (square)."""
SENSOR_SIZE_M = 6.6e-3
PIXEL_PITCH_M = SENSOR_SIZE_M / SENSOR_PX
"""Pixel pitch (m), 12.9 um."""
PRINCIPAL_POINT = ((SENSOR_PX - 1) / 2.0, (SENSOR_PX - 1) / 2.0)
"""(cx, cy) in pixels: the sensor centre."""
REFERENCE_FOCAL_LENGTH_M = 0.105


def focal_length_px(zoom_m: float) -> float:
    """Focal length in pixels for a focal length ``zoom_m`` (m)."""
    return float(zoom_m) / PIXEL_PITCH_M


def intrinsics(zoom_m: float) -> np.ndarray:
    """3 x 3 camera matrix K at focal length ``zoom_m`` (m)."""
    f = focal_length_px(zoom_m)
    cx, cy = PRINCIPAL_POINT
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def pixel_directions(zoom_m: float, rows, cols) -> np.ndarray:
    """Unnormalised ray directions (..., 3) in the camera frame, z component 1.

    ``rows`` and ``cols`` broadcast against each other (pixel indices, may be
    fractional or lie outside the sensor).
    """
    f = focal_length_px(zoom_m)
    cx, cy = PRINCIPAL_POINT
    rows, cols = np.broadcast_arrays(np.asarray(rows, float), np.asarray(cols, float))
    out = np.empty(rows.shape + (3,))
    np.subtract(cols, cx, out=out[..., 0])
    out[..., 0] /= f
    np.subtract(rows, cy, out=out[..., 1])
    out[..., 1] /= f
    out[..., 2] = 1.0
    return out


def project(P_cam, zoom_m: float) -> np.ndarray:
    """Project camera-frame points (..., 3) to pixel coordinates (..., 2) as (row, col).

    Points at or behind the optic point give NaN.
    """
    P_cam = np.asarray(P_cam, float)
    f = focal_length_px(zoom_m)
    cx, cy = PRINCIPAL_POINT
    z = P_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(z > 1e-9, z, np.nan)
        return np.stack([P_cam[..., 1] / z * f + cy, P_cam[..., 0] / z * f + cx], axis=-1)


def image_distance(u, focal_length_m):
    """Lens-law image distance v = 1 / (1/f - 1/u) (m) for object distance ``u`` (m).

    ``u = inf`` gives ``v = f``; objects at or inside the focal length give NaN.
    """
    u = np.asarray(u, float)
    f = float(focal_length_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = 1.0 / (1.0 / f - 1.0 / u)
    return np.where(u > f, v, np.nan)


def in_focus_distance(s, focal_length_m):
    """Object distance u (m) imaged sharply with the sensor at ``s`` (m) behind the lens.

    ``s <= f`` (focused past infinity) gives ``inf``.
    """
    s = np.asarray(s, float)
    f = float(focal_length_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = 1.0 / (1.0 / f - 1.0 / s)
    return np.where(s > f, u, np.inf)


def blur_diameter_m(u, s, focal_length_m, f_number):
    """Blur circle diameter on the sensor (m): c = D |s - v| / v with D = f / N.

    Parameters
    ----------
    u : array_like
        Object distance along the optical axis (m); ``inf`` allowed.
    s : float or array_like
        Lens-to-sensor distance (m); broadcasts against ``u``.
    focal_length_m, f_number : float
        Focal length (m) and aperture f-number.
    """
    v = image_distance(u, focal_length_m)
    D = float(focal_length_m) / float(f_number)
    return D * np.abs(np.asarray(s, float) - v) / v


def blur_diameter_px(u, s, focal_length_m, f_number):
    """Blur circle diameter in pixels (see :func:`blur_diameter_m`)."""
    return blur_diameter_m(u, s, focal_length_m, f_number) / PIXEL_PITCH_M


@dataclass(frozen=True)
class FocusMotor:
    """Focus motor model: lens extension linear in the motor step.

    The lens-to-sensor distance at focal length f is
    ``s = f + (f / f_ref)**2 * (offset_m + gain_m_per_step * step)``:
    at a fixed zoom each step moves the lens-to-sensor distance by a fixed amount
    (docs/architecture.md); the ``(f / f_ref)**2`` factor makes the step scale parfocal-like, so
    one step means about the same change of in-focus distance at every zoom, as on a
    zoom lens whose focus ring is calibrated in distance. ``offset_m`` and
    ``gain_m_per_step`` are given at ``f_ref`` = 105 mm.
    """

    offset_m: float
    gain_m_per_step: float
    reference_focal_length_m: float = REFERENCE_FOCAL_LENGTH_M

    def extension(self, step, focal_length_m):
        """Lens extension s - f (m) at motor ``step`` and focal length (m)."""
        k = (float(focal_length_m) / self.reference_focal_length_m) ** 2
        return k * (self.offset_m + self.gain_m_per_step * np.asarray(step, float))

    def sensor_distance(self, step, focal_length_m):
        """Lens-to-sensor distance s (m) at motor ``step``."""
        return float(focal_length_m) + self.extension(step, focal_length_m)

    def in_focus_distance(self, step, focal_length_m):
        """Object distance (m) in focus at ``step``; inf when focused past infinity."""
        return in_focus_distance(self.sensor_distance(step, focal_length_m), focal_length_m)

    def step_for_distance(self, u, focal_length_m):
        """Real-valued motor step that brings distance ``u`` (m) into focus."""
        f = float(focal_length_m)
        k = (f / self.reference_focal_length_m) ** 2
        ext = image_distance(u, f) - f
        return (ext / k - self.offset_m) / self.gain_m_per_step


NOMINAL_FOCUS_MOTOR = FocusMotor(offset_m=-0.20e-3, gain_m_per_step=12.5e-6)
"""The datasheet focus motor: step 0 focuses past infinity, step 1000 at about 1 m."""


# ------------------------------------------------------------------------ windows
Window = tuple  # (row, col, height, width), pixels: a part of the sensor read out alone


def full_frame() -> tuple:
    """The window of the whole sensor, (0, 0, 512, 512)."""
    return (0, 0, SENSOR_PX, SENSOR_PX)


def centre_window(size: int = 48) -> tuple:
    """A ``size`` x ``size`` window centred on the sensor, as (row, col, height, width)."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 1 <= size <= SENSOR_PX:
        raise ValueError(f"window size must be an integer 1..{SENSOR_PX}, got {size!r}")
    r = (SENSOR_PX - int(size)) // 2
    return (r, r, int(size), int(size))


def check_window(window) -> tuple:
    """Validate a window (row, col, height, width) on the 512 x 512 sensor; None means full frame."""
    if window is None:
        return full_frame()
    try:
        r, c, h, w = window
    except (TypeError, ValueError):
        raise ValueError(f"window must be (row, col, height, width), got {window!r}") from None
    vals = (r, c, h, w)
    if any(isinstance(x, bool) or not isinstance(x, (int, np.integer)) for x in vals):
        raise ValueError(f"window (row, col, height, width) must be integers, got {window!r}")
    r, c, h, w = (int(x) for x in vals)
    if h < 1 or w < 1:
        raise ValueError(f"window {window!r} must have positive height and width")
    if r < 0 or c < 0 or r + h > SENSOR_PX or c + w > SENSOR_PX:
        raise ValueError(
            f"window (row, col, height, width) = {(r, c, h, w)} lies off the {SENSOR_PX} x {SENSOR_PX} image: "
            f"need 0 <= row, 0 <= col, row + height <= {SENSOR_PX}, col + width <= {SENSOR_PX}")
    return (r, c, h, w)


# ------------------------------------------------------------------------ previews
PREVIEW_DECIMATIONS = (2, 4, 8, 16)
"""Decimations a preview may use: a preview pixel is a ``d`` x ``d`` block of the sensor, so
``d`` divides the 512 px side; 16 (a 32 x 32 picture) is the coarsest worth drawing."""


def check_decimation(decimation) -> int:
    """Validate a preview's decimation (one of :data:`PREVIEW_DECIMATIONS`); returns it as an int."""
    if isinstance(decimation, bool) or not isinstance(decimation, (int, np.integer)) \
            or int(decimation) not in PREVIEW_DECIMATIONS:
        raise ValueError(f"preview decimation must be one of {PREVIEW_DECIMATIONS} (sensor pixels per "
                         f"preview pixel, along each axis), got {decimation!r}")
    return int(decimation)
