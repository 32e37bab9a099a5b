"""Exploratory fixation: Step 2 of the paper's algorithm (Section 5), as run in Section 6.3.

The algorithm box of Section 5, step by step, each a function here:

2.   Fixate (:func:`fixate`): both lenses to the longest focal length (6.3), the first
     target (given, or the left image centre located by focus:
     :func:`initial_target_from_left_centre`), then
2.1  aim both cameras at the target (:func:`vsrlib.observer.cues.vergence.aim_at`);
2.2  repeat until both image centres show the same scene area in focus (:func:`_explore`):
2.2.1  obtain range estimates using focus for both cameras and compare them with the
       ranges the vergence implies (:func:`measure_attempt`, :func:`ranges_agree`);
2.2.2  if they do not agree, aim the cameras at the scene point one focus estimate
       indicates (:func:`_next_target`): a camera whose focus range is shorter than its
       vergence range has its view obstructed (Section 2.2.3, Figure 2b); the occluded
       point is stored and the nearer point (the centre of the obstructed camera's image,
       Figure 2c) is aimed at next, else the farther one (Figure 2d);
2.3  vary the vergence to register the image centres
     (:func:`vsrlib.observer.cues.registration.register_vergence`, NCC, Section 2.2.2);
and finally the lenses return to the shortest focal length, focused through the
calibration at the fixation range (6.3, :func:`_finish`). Everything it did is a
:class:`vsrlib.observer.fixate.record.FixationRecord`.

The observer uses only ``device.move``, ``device.grab``, ``device.state`` and its own
focus calibration (:class:`vsrlib.observer.cues.calibration.LensCalibration`).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2 (Figures 1 and 2),
   3, 5 (step 2, the algorithm box) and 6.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsrlib.common.head import FOCUS_STEPS, SIDES, ZOOM_MAX_M, ZOOM_MIN_M, MotorLimitError
from vsrlib.common.validate import check_number
from vsrlib.observer.cues.focus_search import search_focus
from vsrlib.observer.cues.registration import NCC_WINDOW_PX, NCCCurve, ncc_window, register_vergence
from vsrlib.observer.cues.vergence import aim_at, axis_point, optic_point, vergence_point, vergence_ranges
from vsrlib.observer.fixate.near import NEAR_ZOOM_M, nearer_than_focus, range_left_centre
from vsrlib.observer.fixate.record import FixationAttempt, FixationRecord, Occlusion, RangeEstimate

__all__ = [
    "FIXATION_ZOOM_M", "FIXATION_F_NUMBER", "DEFAULT_AGREEMENT",
    "ranges_agree", "measure_attempt", "initial_target_from_left_centre", "fixate",
]

FIXATION_ZOOM_M = ZOOM_MAX_M
"""Focal length for fixation (m): the longest, for the narrowest depth of field (6.3)."""
FIXATION_F_NUMBER = 2.8
"""Aperture for fixation. At 105 mm f/2.8 a point 1 cm off the plane of focus at 2.6 m
blurs by 0.5 px and one 5 cm off by 2.3 px (docs/architecture.md): a depth of field narrow
enough for sub-centimetre focus ranging, while the criterion peak stays about 16 focus
steps wide, wide enough for the fine levels of
:func:`vsrlib.observer.cues.focus_search.search_focus` to sample it. At f/1.4 the peak
would be half as wide for no gain the agreement test needs."""
DEFAULT_AGREEMENT = 0.02
"""Relative tolerance between focus and vergence ranges (see :func:`ranges_agree`)."""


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
    """Range along the ``side`` optical axis by focus: (FocusResult, range m or NaN, frames grabbed)."""
    frames0 = device.frames_grabbed
    result = search_focus(device, side, calibration, **focus_options)
    depth = float(result.depth_m) if result.found else math.nan
    return result, depth, device.frames_grabbed - frames0


def _rms(calibration, zoom_m) -> float:
    """The calibration's rms residual (m) at a zoom; 0 where it has none."""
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
        Keyword options for :func:`vsrlib.observer.cues.focus_search.search_focus` (window, criterion, ...).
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
    device.move(**aim.command())  # 2.1: aim both cameras at the target
    state = device.state
    tol_rms = _rms(calibration, state.zoom)
    focus_ranges, records, near = _focus_ranges(device, state, calibration, index=index,
                                                focus_options=focus_options)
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
        tolerance=tol, frames=device.frames_grabbed - frames0, nearer_than_focus=near)


def _focus_ranges(device, state, calibration, *, index: int, focus_options) -> tuple[dict, list, tuple]:
    """Step 2.2.1: each camera's range along its optical axis by focus, their estimates, and the
    cameras whose criterion rose to the nearest focus step (:func:`nearer_than_focus`)."""
    focus_ranges, records, near = {}, [], []
    for side in SIDES:
        result, depth, frames = _focus(device, side, calibration, dict(focus_options or {}))
        focus_ranges[side] = depth
        if nearer_than_focus(result):
            near.append(side)
        P = axis_point(state, side, depth) if math.isfinite(depth) and depth > 0 else None
        records.append(RangeEstimate(index, "attempt", f"focus_{side}", side, depth, P, bool(result.found),
                                     float(result.confidence), frames))
    return focus_ranges, records, tuple(near)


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
    P, estimate, _ = _initial_target(device, calibration, zoom_m=zoom_m, f_number=f_number,
                                     focus_options=focus_options)
    return P, estimate


def _initial_target(device, calibration, *, zoom_m, f_number, focus_options):
    """:func:`initial_target_from_left_centre`, and its FocusResult."""
    device.move(zoom=zoom_m, f_number=f_number)
    result, depth, frames = _focus(device, "left", calibration, dict(focus_options or {}))
    state = device.state
    P = axis_point(state, "left", depth) if math.isfinite(depth) and depth > 0 else None
    return P, RangeEstimate(0, "initial", "focus_left", "left", depth, P, bool(result.found),
                            float(result.confidence), frames), result


def _near(P, others, tol_rel):
    """Whether point ``P`` lies within ``tol_rel`` (relative to their range) of any of ``others``."""
    return any(np.linalg.norm(P - Q) <= tol_rel * max(np.linalg.norm(Q), 1e-9) for Q in others)


def _next_target(attempt: FixationAttempt, tried: list, tol: float):
    """Step 2.2.2: what to aim at after a disagreement; returns (target or None, occlusion or None, action)."""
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
           grab_pairs: bool = False, pair_window=None, near_fixation: bool = False) -> FixationRecord:
    """Exploratory fixation (Section 5, step 2): aim, check by focus, avoid occlusions, register.

    1. Zoom both lenses to ``zoom_m`` at ``f_number``; the first target is the given
       point or the left image centre located by focus (:func:`_first_target`).
    2. Aim both cameras at the target
       (:func:`vsrlib.observer.cues.vergence.aim_at`); each camera ranges along its
       optical axis by focus; compare both with the ranges implied by the vergence
       (:func:`measure_attempt`, :func:`ranges_agree`). If exactly one camera's focus
       range is shorter than its vergence range, its view is obstructed: an
       :class:`~vsrlib.observer.fixate.record.Occlusion` is stored with the occluded
       point (from the agreeing camera's focus) and the blocking point. The next target
       is the nearer point that the focus ranges indicate (the centre of the obstructed
       camera's image, Figure 2c); if it was tried already, the farther one (Figure 2d).
       Repeat until the three ranges agree, at most ``max_attempts`` (:func:`_explore`).
    3. Register the image centres:
       :func:`vsrlib.observer.cues.registration.register_vergence` (NCC over vergence
       steps; :func:`_register`).
    4. Return the lenses to ``final_zoom_m`` with each focus motor set, through the
       calibration, to that camera's range to the fixation point, and the aperture to
       ``final_f_number`` (default: the aperture at entry; :func:`_finish`).
    5. With ``near_fixation`` (an extension): when focus found no peak in either camera
       and the left camera's criterion rose to the nearest focus step (the surface is
       nearer than the lens focuses, :func:`vsrlib.observer.fixate.near.nearer_than_focus`),
       the left image centre is ranged by stereo on one pair at 17.5 mm instead, both
       cameras are aimed at that point and the centres registered by NCC over vergence
       steps at 17.5 mm (:func:`_fixate_near`).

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
        Bound on aim-and-check passes (1..100).
    agreement : float
        Relative range tolerance (default 2 %, see :func:`ranges_agree`).
    zoom_m, f_number : float
        Lens settings for fixation (default 105 mm, f/2.8).
    focus_options : dict, optional
        Passed to :func:`vsrlib.observer.cues.focus_search.search_focus`.
    ncc_half_range_steps, ncc_window_px, ncc_method :
        See :func:`vsrlib.observer.cues.registration.register_vergence`.
    min_ncc : float
        Registration fails below this best NCC score.
    final_zoom_m, final_f_number : float
    grab_pairs : bool
        Also grab the fixated pair at full zoom and at the final zoom (Figures 6 and 7)
        into ``record.images``; ``pair_window`` limits them to a window.
    near_fixation : bool
        Fixate a surface nearer than the lens focuses by stereo and vergence (step 5);
        False, the default, is the paper's fixation.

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
    parameters = _check_fixation_options(
        target_home, max_attempts=max_attempts, agreement=agreement, zoom_m=zoom_m, f_number=f_number,
        focus_options=focus_options, ncc_half_range_steps=ncc_half_range_steps, ncc_window_px=ncc_window_px,
        ncc_method=ncc_method, min_ncc=min_ncc, final_zoom_m=final_zoom_m, near_fixation=near_fixation)
    initial_state = device.state
    record = FixationRecord(success=False, reason="", initial_state=initial_state, initial_target_home=None,
                            estimates=[], parameters=parameters)
    run = _Run(device, calibration, record, frames0=device.frames_grabbed, final_zoom_m=final_zoom_m,
               final_f_number=final_f_number or initial_state.f_number, grab_pairs=grab_pairs,
               pair_window=pair_window)
    device.move(zoom=zoom_m, f_number=f_number)
    target = _first_target(run, target_home, zoom_m=zoom_m, f_number=f_number, focus_options=focus_options)
    ncc = {"half_range_steps": ncc_half_range_steps, "window_px": ncc_window_px, "method": ncc_method,
           "min_ncc": parameters["min_ncc"]}
    if target is None:
        if near_fixation and run.start_nearer_than_focus:
            # aim at the left axis's point at the nearest focus: the near surface is then in both views
            nearest = run.calibration.at(zoom_m).distance(FOCUS_STEPS)
            return _fixate_near(run, 0, axis_point(device.state, "left", nearest), **ncc)
        return _finish(run, "the left camera found no focus peak at its centre")
    settled, reason = _explore(run, target, max_attempts=parameters["max_attempts"],
                               agreement=parameters["agreement"], focus_options=focus_options)
    if settled is None:
        last = record.attempts[-1] if record.attempts else None
        if near_fixation and last is not None and _too_near_to_focus(last):
            return _fixate_near(run, last.index, None, **ncc)
        return _finish(run, reason)
    curve = _register(run, settled.index, half_range_steps=ncc_half_range_steps, window_px=ncc_window_px,
                      method=ncc_method)
    record.success, reason = _registration_verdict(record, curve, min_ncc=parameters["min_ncc"])
    return _finish(run, reason, keep_success=True)


@dataclass
class _Run:
    """One fixation under way: the head, the calibration, the record being filled, and how
    it ends (the lens settings to return to, whether to grab the pairs)."""

    device: object
    calibration: object
    record: FixationRecord
    frames0: int
    final_zoom_m: float
    final_f_number: float
    grab_pairs: bool
    pair_window: object
    start_nearer_than_focus: bool = False


def _check_fixation_options(target_home, *, max_attempts, agreement, zoom_m, f_number, focus_options,
                            ncc_half_range_steps, ncc_window_px, ncc_method, min_ncc, final_zoom_m,
                            near_fixation=False) -> dict:
    """Refuse bad :func:`fixate` arguments before anything moves; returns the parameters to record."""
    max_attempts = check_number("max_attempts", max_attempts, integer=True, lo=1, hi=100)
    agreement = check_number("agreement", agreement, lo=0.0, lo_open=True, hi=1.0)
    min_ncc = check_number("min_ncc", min_ncc, lo=-1.0, hi=1.0)
    for name, z in (("zoom_m", zoom_m), ("final_zoom_m", final_zoom_m)):
        if not isinstance(z, (int, float)) or not ZOOM_MIN_M - 1e-12 <= z <= ZOOM_MAX_M + 1e-12:
            raise ValueError(f"{name} must be a focal length in {ZOOM_MIN_M}..{ZOOM_MAX_M} m, got {z!r}")
    check_number("ncc_half_range_steps", ncc_half_range_steps, integer=True, lo=1, hi=200)
    ncc_window("ncc_window_px", ncc_window_px)
    if ncc_method not in ("ccoeff", "ccorr"):
        raise ValueError(f"ncc_method must be 'ccoeff' or 'ccorr', got {ncc_method!r}")
    if not isinstance(near_fixation, (bool, np.bool_)):
        raise TypeError(f"near_fixation must be True or False, got {near_fixation!r}")
    if focus_options is not None and not isinstance(focus_options, dict):
        raise TypeError(f"focus_options must be a dict of search_focus options, got {type(focus_options).__name__}")
    if isinstance(target_home, str):
        if target_home != "left_centre":
            raise ValueError(f"target_home must be a 3-D point (m) or 'left_centre', got {target_home!r}")
        start_mode = "left_centre"
    else:
        start_mode = "point"
        aim_at(target_home)  # a clear MotorLimitError now, before anything moves
    return {"max_attempts": max_attempts, "agreement": agreement, "zoom_m": zoom_m, "f_number": f_number,
            "focus_options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in (focus_options or {}).items()},
            "ncc_half_range_steps": ncc_half_range_steps, "ncc_window_px": ncc_window_px,
            "ncc_method": ncc_method, "min_ncc": min_ncc, "final_zoom_m": final_zoom_m, "start": start_mode,
            "near_fixation": bool(near_fixation)}


def _first_target(run: _Run, target_home, *, zoom_m: float, f_number: float, focus_options) -> np.ndarray | None:
    """The first target: the given point, or the left image centre located by focus (None: no peak)."""
    if isinstance(target_home, str):  # 'left_centre', the paper's start (6.3)
        target, initial, result = _initial_target(run.device, run.calibration, zoom_m=zoom_m, f_number=f_number,
                                                  focus_options=focus_options)
        run.record.estimates.append(initial)
        if target is None:
            run.start_nearer_than_focus = nearer_than_focus(result)
            return None
    else:
        target = np.asarray(target_home, float)
    run.record.initial_target_home = np.asarray(target, float)
    return target


def _explore(run: _Run, target, *, max_attempts: int, agreement: float,
             focus_options) -> tuple[FixationAttempt | None, str]:
    """Step 2.2: aim and compare until both image centres show the same area in focus.

    Returns the attempt whose three ranges agree (and ``''``), or None and why not.
    """
    record = run.record
    tried: list = []
    for index in range(1, max_attempts + 1):
        tried.append(np.asarray(target, float))
        try:
            attempt = measure_attempt(run.device, target, run.calibration, index=index, agreement=agreement,
                                      focus_options=focus_options, estimates=record.estimates)
        except MotorLimitError as e:
            return None, f"attempt {index}: {e}"
        record.attempts.append(attempt)
        if attempt.agreement:
            attempt.action = "ranges agree: register vergence"
            return attempt, ""
        target, occlusion, action = _next_target(attempt, tried, agreement)
        attempt.action = action
        if occlusion is not None:
            record.occlusions.append(occlusion)
        if target is None:
            return None, f"attempt {index}: {action}"
    return None, f"focus and vergence ranges did not agree in {max_attempts} attempt(s)"


def _register(run: _Run, index: int, *, half_range_steps: int, window_px: int, method: str) -> NCCCurve:
    """Step 2.3: vary the vergence to register the image centres; the fixation point and ranges.

    The fixation point is the point of vergence at the registered sub-step vergence; its
    ranges from both optic points are recorded as vergence estimates.
    """
    device, record = run.device, run.record
    curve = register_vergence(device, half_range_steps=half_range_steps, window_px=window_px, method=method)
    record.ncc = curve
    state = device.state
    record.fixated_state = state
    v = curve.refined_vergence_rad
    record.fixation_point_home = vergence_point(state, vergence_left=v, vergence_right=v)
    F = record.fixation_point_home
    record.fixation_range_left = float(np.linalg.norm(F - optic_point(state, "left")))
    record.fixation_range_right = float(np.linalg.norm(F - optic_point(state, "right")))
    for side, r in (("left", record.fixation_range_left), ("right", record.fixation_range_right)):
        record.estimates.append(RangeEstimate(index, "registered", "vergence", side, r, F, True,
                                              curve.best_score, curve.frames if side == "left" else 0))
    if run.grab_pairs:
        record.images["full_zoom"] = device.grab_pair(run.pair_window)
    return curve


def _too_near_to_focus(attempt: FixationAttempt) -> bool:
    """Neither camera found a focus peak and the left one's criterion rose to the nearest step."""
    no_peak = not (math.isfinite(attempt.focus_range_left) or math.isfinite(attempt.focus_range_right))
    return no_peak and "left" in attempt.nearer_than_focus


def _fixate_near(run: _Run, index: int, aim_point, *, half_range_steps: int, window_px: int, method: str,
                 min_ncc: float) -> FixationRecord:
    """Step 5 of :func:`fixate`: a surface nearer than the lens focuses, by stereo and vergence.

    The lenses go to 17.5 mm focused at their nearest (``aim_point``, if given, is aimed at
    first); :func:`vsrlib.observer.fixate.near.range_left_centre` ranges the left image
    centre by stereo; both cameras are aimed at that point and registered by NCC over
    vergence steps at 17.5 mm, where the surface is sharp (at 105 mm, focused at 1 m, a
    surface at 0.8 m blurs by some 85 px).
    """
    device, record = run.device, run.record
    commands = {"zoom": NEAR_ZOOM_M, "focus": FOCUS_STEPS}
    try:
        if aim_point is not None:
            commands.update(aim_at(aim_point).command())
        device.move(**commands)
        match = range_left_centre(device, window_px=window_px, min_score=min_ncc)
        record.estimates.append(RangeEstimate(index, "near", "stereo_left", "left", match.range_m, match.point_home,
                                              match.point_home is not None, match.score, match.frames))
        if match.point_home is None:
            return _finish(run, f"nearer than the lens focuses; {match.reason}")
        device.move(**aim_at(match.point_home).command())
    except MotorLimitError as e:
        return _finish(run, f"nearer than the lens focuses; past the travel limits: {e}")
    curve = _register(run, index, half_range_steps=half_range_steps, window_px=window_px, method=method)
    record.success, reason = _registration_verdict(record, curve, min_ncc=min_ncc)
    how = "ranged by stereo at 17.5 mm, registered by vergence"
    return _finish(run, f"nearer than the lens focuses, {how}: {reason}", keep_success=True)


def _registration_verdict(record: FixationRecord, curve: NCCCurve, *, min_ncc: float) -> tuple[bool, str]:
    """Whether the registration fixated (a clear interior NCC peak above ``min_ncc``), and why."""
    if curve.best_score < min_ncc:
        return False, f"registration failed: best NCC {curve.best_score:.3f} < {min_ncc}"
    if not curve.peak_interior:
        return False, "registration failed: the NCC maximum lies at the end of the searched vergence range"
    return True, (f"fixated after {len(record.attempts)} attempt(s), "
                  f"{len(record.occlusions)} occlusion(s) avoided; NCC {curve.best_score:.3f}")


def _finish(run: _Run, reason: str, *, keep_success: bool = False) -> FixationRecord:
    """Lenses back to the shortest focal length, focused at the fixation range (6.3)."""
    device, record = run.device, run.record
    if not keep_success:
        record.success = False
    record.reason = reason
    commands = {"zoom": run.final_zoom_m, "f_number": run.final_f_number}
    if record.fixation_point_home is not None:
        try:
            cal = run.calibration.at(run.final_zoom_m)
            for side, r in (("left", record.fixation_range_left), ("right", record.fixation_range_right)):
                step = float(cal.step_for(r))
                commands[f"focus_{side}"] = int(min(max(round(step), 0), FOCUS_STEPS))
        except (KeyError, ValueError) as e:
            record.reason += f" (focus not set at {run.final_zoom_m * 1e3:.1f} mm: {e})"
    device.move(**commands)
    record.final_state = device.state
    if run.grab_pairs:
        record.images["min_zoom"] = device.grab_pair(run.pair_window)
    record.frames = device.frames_grabbed - run.frames0
    return record
