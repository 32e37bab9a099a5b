"""Lens-law calibration of the focus motor: the observer's map from focus step to distance.

The paper had no datasheet it trusted: "a test object was placed at a sequence of known
distances from one camera. The maximum of the focus criterion function was found for each
distance, and least squares methods were used to fit a model based on the lens equation to
these data" (Section 6.1). This module is that fit and its bookkeeping; the measurement
itself (finding the best step at each distance) is
:func:`vsrlib.observer.cues.focus_calibration.calibrate_focus`.

Model (the datasheet's form, :class:`vsrlib.common.optics.FocusMotor`): at focal length f the
lens-to-sensor distance at motor step n is

    s(n) = f + (f / f_ref)**2 * (offset + gain * n),      f_ref = 105 mm,

and the thin-lens law 1/u + 1/s = 1/f (Section 2.3) gives the in-focus distance u(n).
The observer knows the form and the datasheet values of offset and gain
(:data:`vsrlib.common.optics.NOMINAL_FOCUS_MOTOR`); the true values differ a little and are
learnt here, separately at each zoom used.

Least squares. For a known distance u_i the lens law gives the extension
x_i = (v(u_i) - f) / (f / f_ref)**2 exactly, and the model step is n = (x_i - offset) / gain:
a straight line n = alpha + beta x_i in the reparametrisation beta = 1/gain,
alpha = -offset/gain. The measured best step carries the measurement error (a fraction of
a step), so the fit minimises the squared step residuals, which for this line is an
ordinary linear least-squares problem with a unique closed-form solution.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3 and 6.1.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vsrlib.common.head import FOCUS_STEPS, SIDES, ZOOM_MAX_M, ZOOM_MIN_M, ZOOM_STEP_M
from vsrlib.common.optics import NOMINAL_FOCUS_MOTOR, REFERENCE_FOCAL_LENGTH_M, FocusMotor, image_distance
from vsrlib.common.files import atomic_write_text

__all__ = ["FocusCalibration", "LensCalibration", "CalibrationError", "fit_focus_model", "zoom_key",
           "CALIBRATION_FORMAT", "CALIBRATION_VERSION"]

CALIBRATION_FORMAT = "vsr-focus-calibration"
CALIBRATION_VERSION = 1
_MAX_GAIN_DEVIATION = 0.5
"""A fitted gain more than 50 % off the datasheet means the measurement failed, not the lens."""


class CalibrationError(ValueError):
    """A calibration that cannot be fitted, used or read; the message says why."""


def zoom_key(zoom_m) -> int:
    """The key of a zoom setting: the zoom motor position in steps of 0.01 mm (HeadState.zoom_steps)."""
    if isinstance(zoom_m, bool) or not isinstance(zoom_m, (int, float, np.integer, np.floating)):
        raise TypeError(f"zoom must be a focal length in metres, got {type(zoom_m).__name__} {zoom_m!r}")
    z = float(zoom_m)
    if not math.isfinite(z) or not ZOOM_MIN_M - 1e-9 <= z <= ZOOM_MAX_M + 1e-9:
        raise ValueError(f"zoom {zoom_m!r} m is outside the lens range {ZOOM_MIN_M}..{ZOOM_MAX_M} m")
    return int(round(z / ZOOM_STEP_M))


def _extension_at_reference(distance_m: np.ndarray, zoom_m: float, f_ref: float) -> np.ndarray:
    """(v(u) - f) / (f / f_ref)**2 (m): the lens extension a distance needs, scaled to f_ref."""
    return (image_distance(distance_m, zoom_m) - zoom_m) / (zoom_m / f_ref) ** 2


@dataclass
class FocusCalibration:
    """The observer's fitted lens-law model of one focus motor at one zoom.

    Attributes
    ----------
    zoom_m : float
        Focal length (m) the model was fitted at.
    offset_m, gain_m_per_step : float
        Fitted motor parameters, referred to ``reference_focal_length_m`` (see module doc).
    rms_residual_m : float
        RMS of (model distance at the measured step - known distance) over the calibration
        pairs (m); NaN for a model not fitted to data (the datasheet).
    reference_focal_length_m : float
        f_ref of the model (105 mm).
    distances_m, steps : tuple of float
        The calibration pairs: known target distances (m) and measured best sub-steps.
    f_number : float
        Aperture the steps were measured at (NaN if not measured).
    criterion : str
        Focus criterion used for the measurement ("" if not measured).
    window : int
        Side (px) of the criterion windows used.
    frames : int
        Frames grabbed to measure the pairs.
    """

    zoom_m: float
    offset_m: float
    gain_m_per_step: float
    rms_residual_m: float = float("nan")
    reference_focal_length_m: float = REFERENCE_FOCAL_LENGTH_M
    distances_m: tuple = ()
    steps: tuple = ()
    f_number: float = float("nan")
    criterion: str = ""
    window: int = 0
    frames: int = 0

    def __post_init__(self):
        zoom_key(self.zoom_m)
        for name in ("offset_m", "gain_m_per_step", "reference_focal_length_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise CalibrationError(f"FocusCalibration.{name} must be a finite number, got {v!r}")
        if not self.gain_m_per_step > 0:
            raise CalibrationError(f"FocusCalibration.gain_m_per_step must be positive, got {self.gain_m_per_step!r}")
        self.zoom_m = float(self.zoom_m)
        self.offset_m = float(self.offset_m)
        self.gain_m_per_step = float(self.gain_m_per_step)
        self.distances_m = tuple(float(d) for d in self.distances_m)
        self.steps = tuple(float(s) for s in self.steps)
        if len(self.distances_m) != len(self.steps):
            raise CalibrationError(f"FocusCalibration has {len(self.distances_m)} distances but "
                                   f"{len(self.steps)} steps; they must pair up")

    # ---------------------------------------------------------------- the model
    @property
    def motor(self) -> FocusMotor:
        """The fitted model as a :class:`vsrlib.common.optics.FocusMotor`."""
        return FocusMotor(self.offset_m, self.gain_m_per_step, self.reference_focal_length_m)

    @property
    def zoom_steps(self) -> int:
        """The zoom key (HeadState.zoom_steps) of this calibration."""
        return zoom_key(self.zoom_m)

    def distance(self, step):
        """In-focus distance (m) at a real-valued focus ``step``; ``inf`` past infinity.

        Parameters
        ----------
        step : float or array_like
            Focus motor step(s), may be fractional (sub-step peaks).

        Returns
        -------
        float or ndarray
            Distance along the optical axis (m), same shape as ``step``.
        """
        u = self.motor.in_focus_distance(np.asarray(step, float), self.zoom_m)
        return float(u) if np.ndim(u) == 0 else u

    def step_for(self, distance_m) -> float:
        """Real-valued focus step that brings ``distance_m`` (m, beyond the focal length) into focus."""
        d = np.asarray(distance_m, float)
        if np.any(~(d > self.zoom_m)):
            raise ValueError(f"distance {distance_m!r} m must exceed the focal length {self.zoom_m} m")
        n = self.motor.step_for_distance(d, self.zoom_m)
        return float(n) if np.ndim(n) == 0 else n

    def metres_per_step(self, step):
        """|du/dstep| (m per step) at ``step`` (float or array_like): depth resolution of one focus step."""
        s = np.asarray(step, float)
        d = np.abs(np.asarray(self.distance(s + 0.5)) - np.asarray(self.distance(s - 0.5)))
        return float(d) if d.ndim == 0 else d

    # ------------------------------------------------------------ the residuals
    @property
    def residual_steps(self) -> np.ndarray:
        """Measured step - model step for each calibration pair (steps)."""
        if not self.steps:
            return np.zeros(0)
        return np.asarray(self.steps) - np.asarray(self.step_for(np.asarray(self.distances_m)))

    @property
    def residual_m(self) -> np.ndarray:
        """Model distance at the measured step - known distance, for each pair (m)."""
        if not self.steps:
            return np.zeros(0)
        return np.asarray(self.distance(np.asarray(self.steps))) - np.asarray(self.distances_m)

    @property
    def relative_residual(self) -> np.ndarray:
        """``residual_m`` / known distance for each pair (fraction)."""
        if not self.steps:
            return np.zeros(0)
        return self.residual_m / np.asarray(self.distances_m)

    @property
    def max_abs_relative_residual(self) -> float:
        """max |relative_residual| (fraction); NaN with no pairs."""
        r = self.relative_residual
        return float(np.max(np.abs(r))) if r.size else float("nan")

    @classmethod
    def from_motor(cls, motor: FocusMotor, zoom_m: float) -> "FocusCalibration":
        """A model straight from a motor description (the datasheet): not fitted to any data."""
        return cls(zoom_m=float(zoom_m), offset_m=motor.offset_m, gain_m_per_step=motor.gain_m_per_step,
                   reference_focal_length_m=motor.reference_focal_length_m)

    def as_dict(self) -> dict:
        """JSON-able description (exact floats; see :meth:`LensCalibration.save`)."""
        return {
            "zoom_steps": self.zoom_steps, "zoom_m": self.zoom_m, "offset_m": self.offset_m,
            "gain_m_per_step": self.gain_m_per_step,
            "reference_focal_length_m": self.reference_focal_length_m,
            "rms_residual_m": None if not math.isfinite(self.rms_residual_m) else self.rms_residual_m,
            "distances_m": list(self.distances_m), "steps": list(self.steps),
            "f_number": None if not math.isfinite(self.f_number) else self.f_number,
            "criterion": self.criterion, "window": int(self.window), "frames": int(self.frames),
        }


def fit_focus_model(steps, distances_m, zoom_m: float, *, nominal: FocusMotor = NOMINAL_FOCUS_MOTOR,
                    **measurement) -> FocusCalibration:
    """Least-squares fit of the lens-law focus model to (best step, known distance) pairs.

    Parameters
    ----------
    steps : (n,) array_like
        Measured best (sub-)steps, one per target placement.
    distances_m : (n,) array_like
        Known target distances along the optical axis (m), n >= 3.
    zoom_m : float
        Focal length (m) of the measurements.
    nominal : FocusMotor
        The datasheet model: supplies f_ref and a sanity check (a fitted gain more than
        50 % off the datasheet is refused as a failed measurement).
    **measurement
        Stored with the result: ``f_number``, ``criterion``, ``window``, ``frames``.

    Returns
    -------
    FocusCalibration
        With ``rms_residual_m`` and the pairs filled in.

    Raises
    ------
    CalibrationError
        Fewer than 3 finite pairs, repeated distances only, or an implausible fit.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.1 (least-squares fit of a lens-equation
       model to the criterion maxima at known distances).
    """
    n = np.asarray(steps, float).ravel()
    u = np.asarray(distances_m, float).ravel()
    if n.shape != u.shape:
        raise CalibrationError(f"steps ({n.size}) and distances_m ({u.size}) must have the same length")
    zoom_m = zoom_key(zoom_m) / round(1.0 / ZOOM_STEP_M)   # the zoom motor's position, exactly
    ok = np.isfinite(n) & np.isfinite(u)
    if np.any(u[ok] <= zoom_m):
        raise CalibrationError(f"every calibration distance must exceed the focal length {zoom_m} m, got {u.tolist()}")
    if ok.sum() < 3:
        raise CalibrationError(f"a focus calibration needs at least 3 measured (step, distance) pairs, "
                               f"got {int(ok.sum())} finite of {n.size}")
    if np.ptp(u[ok]) <= 0:
        raise CalibrationError("calibration distances must not all be equal")
    f_ref = nominal.reference_focal_length_m
    x = _extension_at_reference(u[ok], zoom_m, f_ref)
    A = np.column_stack([np.ones_like(x), x])
    (alpha, beta), *_ = np.linalg.lstsq(A, n[ok], rcond=None)
    if not beta > 0:
        raise CalibrationError(f"the fitted focus model has the steps running the wrong way (1/gain = {beta:.4g}); "
                               "the measured best steps do not grow as the target comes nearer")
    gain = 1.0 / beta
    offset = -alpha * gain
    if abs(gain / nominal.gain_m_per_step - 1.0) > _MAX_GAIN_DEVIATION:
        raise CalibrationError(
            f"fitted focus gain {gain:.4g} m/step at zoom {zoom_m * 1e3:.2f} mm is more than "
            f"{_MAX_GAIN_DEVIATION:.0%} off the datasheet {nominal.gain_m_per_step:.4g} m/step; "
            "the best-step measurements are not trustworthy")
    cal = FocusCalibration(zoom_m=zoom_m, offset_m=float(offset), gain_m_per_step=float(gain),
                           reference_focal_length_m=f_ref, distances_m=tuple(u[ok]), steps=tuple(n[ok]),
                           **measurement)
    cal.rms_residual_m = float(np.sqrt(np.mean(cal.residual_m ** 2)))
    return cal


# --------------------------------------------------------------------------- storage
@dataclass
class LensCalibration:
    """Focus calibrations of one lens (or both identical lenses) at several zooms.

    Attributes
    ----------
    by_zoom : dict[int, FocusCalibration]
        Keyed by the zoom motor position (HeadState.zoom_steps, 0.01 mm units).
    side : str
        The camera the target was measured with ("left" or "right").
    """

    by_zoom: dict = field(default_factory=dict)
    side: str = "left"

    def __post_init__(self):
        if self.side not in SIDES:
            raise CalibrationError(f"LensCalibration.side must be one of {SIDES}, got {self.side!r}")
        for k, cal in self.by_zoom.items():
            if not isinstance(cal, FocusCalibration):
                raise CalibrationError(f"LensCalibration.by_zoom[{k!r}] must be a FocusCalibration, "
                                       f"got {type(cal).__name__}")
            if k != cal.zoom_steps:
                raise CalibrationError(f"LensCalibration.by_zoom key {k!r} does not match the calibration's "
                                       f"zoom {cal.zoom_m} m (key {cal.zoom_steps})")

    @classmethod
    def from_calibrations(cls, calibrations, *, side: str = "left") -> "LensCalibration":
        """Collect FocusCalibrations (one per zoom) into a LensCalibration."""
        return cls({c.zoom_steps: c for c in calibrations}, side=side)

    @classmethod
    def nominal(cls, zooms_m=(ZOOM_MAX_M, ZOOM_MIN_M), *, motor: FocusMotor = NOMINAL_FOCUS_MOTOR,
                side: str = "left") -> "LensCalibration":
        """The datasheet model at the given zooms: a starting point, not a calibration."""
        return cls.from_calibrations([FocusCalibration.from_motor(motor, z) for z in zooms_m], side=side)

    @property
    def zooms_m(self) -> list[float]:
        """Calibrated focal lengths (m), longest first."""
        return sorted((c.zoom_m for c in self.by_zoom.values()), reverse=True)

    def at(self, zoom_m) -> FocusCalibration:
        """The calibration at focal length ``zoom_m`` (m).

        Raises
        ------
        CalibrationError
            If that zoom was never calibrated (the observer has no model there).
        """
        key = zoom_key(zoom_m)
        if key not in self.by_zoom:
            have = ", ".join(f"{z * 1e3:.2f} mm" for z in self.zooms_m) or "none"
            raise CalibrationError(f"no focus calibration at zoom {key * ZOOM_STEP_M * 1e3:.2f} mm "
                                   f"(calibrated zooms: {have}); calibrate that zoom first")
        return self.by_zoom[key]

    def with_zoom(self, zoom_m, *, max_gain_difference: float = 0.01) -> "LensCalibration":
        """This calibration, also holding a model at ``zoom_m`` interpolated between calibrated zooms.

        The model's form refers offset and gain to f_ref (module doc), so the fits at
        two zooms estimate the same two motor parameters; at a zoom between them the
        observer takes them interpolated linearly in focal length. It does so only when
        the bracketing fits agree on the gain within ``max_gain_difference`` (relative),
        the evidence that the form holds on this lens; the result carries no calibration
        pairs and the larger of the two rms residuals.

        Parameters
        ----------
        zoom_m : float, m
            Focal length wanted; returned unchanged if it is calibrated.
        max_gain_difference : float
            Largest relative gain difference of the bracketing fits (default 1 %).

        Returns
        -------
        LensCalibration
            A new object (this one is not changed).

        Raises
        ------
        CalibrationError
            ``zoom_m`` outside the calibrated zooms, or their gains disagree.
        """
        key = zoom_key(zoom_m)
        if key in self.by_zoom:
            return self
        below = [c for c in self.by_zoom.values() if c.zoom_steps < key]
        above = [c for c in self.by_zoom.values() if c.zoom_steps > key]
        have = ", ".join(f"{z * 1e3:.2f} mm" for z in self.zooms_m) or "none"
        if not below or not above:
            raise CalibrationError(f"zoom {key * ZOOM_STEP_M * 1e3:.2f} mm is not between two calibrated zooms "
                                   f"(calibrated: {have}); calibrate that zoom first")
        a, b = max(below, key=lambda c: c.zoom_m), min(above, key=lambda c: c.zoom_m)
        difference = abs(a.gain_m_per_step - b.gain_m_per_step) / max(a.gain_m_per_step, b.gain_m_per_step)
        if difference > max_gain_difference:
            raise CalibrationError(f"the fits at {a.zoom_m * 1e3:.2f} and {b.zoom_m * 1e3:.2f} mm disagree on the "
                                   f"focus gain by {100 * difference:.2f} % (> {100 * max_gain_difference:g} %): "
                                   f"the model does not carry over; calibrate {zoom_m * 1e3:.2f} mm")
        t = (key * ZOOM_STEP_M - a.zoom_m) / (b.zoom_m - a.zoom_m)
        cal = FocusCalibration(zoom_m=key * ZOOM_STEP_M, offset_m=(1 - t) * a.offset_m + t * b.offset_m,
                               gain_m_per_step=(1 - t) * a.gain_m_per_step + t * b.gain_m_per_step,
                               rms_residual_m=max(a.rms_residual_m, b.rms_residual_m),
                               reference_focal_length_m=a.reference_focal_length_m, f_number=a.f_number,
                               criterion=a.criterion, window=a.window)
        return LensCalibration({**self.by_zoom, key: cal}, side=self.side)

    def as_dict(self) -> dict:
        return {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, "side": self.side,
                "calibrations": [self.by_zoom[k].as_dict() for k in sorted(self.by_zoom)]}

    def save(self, path) -> Path:
        """Write the calibration as JSON, atomically (temporary file then rename). Returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.as_dict(), indent=2, sort_keys=True) + "\n"
        atomic_write_text(path, text)
        return path

    @classmethod
    def load(cls, path) -> "LensCalibration":
        """Read a calibration written by :meth:`save`, validating every field.

        Raises
        ------
        FileNotFoundError
            No such file (the message says which notebook makes it).
        CalibrationError
            Not JSON, wrong format or version, or a missing, mistyped or implausible field;
            the message names the file and the field.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"focus calibration file {str(path)!r} does not exist; run notebook "
                                    "02_focus_search (or vsrlib.observer.cues.focus_calibration.calibrate_focus) "
                                    "to make it")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"{path}: not a JSON focus calibration ({exc})") from None
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data, *, source: str = "<dict>") -> "LensCalibration":
        """Build from the structure :meth:`as_dict` makes, validating it.

        Raises
        ------
        CalibrationError
            A wrong format or version, or a missing, mistyped or implausible field; the
            message names ``source`` and the field.
        """
        def fail(where, msg):
            raise CalibrationError(f"{source}: {where}: {msg}")

        side, items = _check_header(data, fail)
        cals = []
        for i, item in enumerate(items):
            cal = _calibration_from_item(item, f"calibrations[{i}]", fail)
            if cal.zoom_steps in {c.zoom_steps for c in cals}:
                fail(f"calibrations[{i}].zoom_steps", f"zoom {cal.zoom_steps} appears twice")
            cals.append(cal)
        return cls.from_calibrations(cals, side=side)


# ------------------------------------------------------------- reading a calibration
_REQUIRED_FIELDS = {"zoom_steps": int, "zoom_m": float, "offset_m": float, "gain_m_per_step": float,
                    "reference_focal_length_m": float, "distances_m": list, "steps": list}
"""Keys every stored FocusCalibration has, and their JSON types."""
_OPTIONAL_FIELDS = {"rms_residual_m": float, "f_number": float, "criterion": str, "window": int, "frames": int}
"""Keys a stored FocusCalibration may have (a float may be null: NaN)."""


def _check_header(data, fail) -> tuple[str, list]:
    """The side and the list of calibrations of a stored LensCalibration, format and version checked."""
    if not isinstance(data, dict):
        fail("top level", f"expected a JSON object, got {type(data).__name__}")
    if data.get("format") != CALIBRATION_FORMAT:
        fail("format", f"expected {CALIBRATION_FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != CALIBRATION_VERSION:
        fail("version", f"expected {CALIBRATION_VERSION}, got {data.get('version')!r}")
    side = data.get("side")
    if side not in SIDES:
        fail("side", f"expected one of {SIDES}, got {side!r}")
    items = data.get("calibrations")
    if not isinstance(items, list) or not items:
        fail("calibrations", f"expected a non-empty list, got {items!r}")
    return side, items


def _field_value(key: str, typ: type, v, where: str, fail):
    """One stored field, type-checked (a float as ``float``); ``fail`` names ``where.key``."""
    if typ is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            fail(f"{where}.{key}", f"expected a finite number, got {v!r}")
        return float(v)
    if typ is int:
        if isinstance(v, bool) or not isinstance(v, int):
            fail(f"{where}.{key}", f"expected an integer, got {v!r}")
    elif typ is list:
        if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, (int, float))
                                          or not math.isfinite(x) for x in v):
            fail(f"{where}.{key}", f"expected a list of finite numbers, got {v!r}")
    elif not isinstance(v, typ):
        fail(f"{where}.{key}", f"expected a {typ.__name__}, got {v!r}")
    return v


def _item_values(item, where: str, fail) -> dict:
    """The fields of one stored FocusCalibration, every key known and every value type-checked."""
    if not isinstance(item, dict):
        fail(where, f"expected an object, got {type(item).__name__}")
    allowed = set(_REQUIRED_FIELDS) | set(_OPTIONAL_FIELDS)
    unknown = set(item) - allowed
    if unknown:
        fail(where, f"unknown keys {sorted(unknown)} (allowed: {sorted(allowed)})")
    values = {}
    for key, typ in list(_REQUIRED_FIELDS.items()) + list(_OPTIONAL_FIELDS.items()):
        if key not in item:
            if key in _REQUIRED_FIELDS:
                fail(where, f"missing required key {key!r}")
            continue
        if typ is float and item[key] is None and key in _OPTIONAL_FIELDS:
            continue
        values[key] = _field_value(key, typ, item[key], where, fail)
    return values


def _calibration_from_item(item, where: str, fail) -> FocusCalibration:
    """One stored FocusCalibration, validated: fields, zoom key, steps and distances in range."""
    values = _item_values(item, where, fail)
    zoom_steps = values.pop("zoom_steps")
    try:
        cal = FocusCalibration(
            zoom_m=values["zoom_m"], offset_m=values["offset_m"], gain_m_per_step=values["gain_m_per_step"],
            rms_residual_m=values.get("rms_residual_m", float("nan")),
            reference_focal_length_m=values["reference_focal_length_m"],
            distances_m=tuple(values["distances_m"]), steps=tuple(values["steps"]),
            f_number=values.get("f_number", float("nan")), criterion=values.get("criterion", ""),
            window=values.get("window", 0), frames=values.get("frames", 0))
    except (ValueError, TypeError) as exc:
        fail(where, str(exc))
    if cal.zoom_steps != zoom_steps:
        fail(f"{where}.zoom_steps", f"{zoom_steps} does not match zoom_m {cal.zoom_m} (key {cal.zoom_steps})")
    if any(not 0 <= s <= FOCUS_STEPS for s in cal.steps):
        fail(f"{where}.steps", f"focus steps must lie in 0..{FOCUS_STEPS}, got {list(cal.steps)}")
    if any(d <= cal.zoom_m for d in cal.distances_m):
        fail(f"{where}.distances_m", f"distances must exceed the focal length, got {list(cal.distances_m)}")
    return cal
