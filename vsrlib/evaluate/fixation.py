"""Evaluation of the fixation stage against ground truth.

The fixation module (:mod:`vsrlib.observer.fixate.fixation`) sees only images and motor positions;
here its record is compared with the scene: the true range of each image centre's
surface point, whether a camera's line of sight to a target is really blocked, and
the true distance of the surface along the platform's line of sight, against the
ranges the system believes.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2.3, 5 (step 2), 6.3.
"""

from __future__ import annotations

import math

import numpy as np

from vsrlib.observer.cues.vergence import optic_point, optical_axis, vergence_point
from vsrlib.observer.fixate.record import FixationAttempt, FixationRecord
from vsrlib.common.head import SIDES, HeadState, head2home

__all__ = [
    "true_centre_hit", "true_centre_range", "line_of_sight_blocked", "blocked_sides",
    "attempt_truth", "fixation_range_errors", "vergence_depth_errors", "fixation_metrics",
    "calibrate_for_fixation",
]


def _raycast(world, origin, direction):
    hits = world.truth.raycast(np.asarray(origin, float), np.asarray(direction, float)[None])
    oid = int(hits.object_id[0])
    name = world.truth.scene.object_names[oid] if oid >= 0 else ""
    return float(hits.t[0]), name


def true_centre_hit(world, state: HeadState, side: str) -> dict:
    """The surface point on the ``side`` camera's optical axis (its centre pixel's ray).

    Returns
    -------
    hit : dict
        ``range_m`` (inf for a miss), ``object`` (name, '' for a miss) and
        ``point_home`` (3,) m (NaN for a miss).
    """
    o, d = optic_point(state, side), optical_axis(state, side)
    t, name = _raycast(world, o, d)
    return {"range_m": t, "object": name, "point_home": o + t * d if math.isfinite(t) else np.full(3, np.nan)}


def true_centre_range(world, state: HeadState, side: str) -> float:
    """True range (m) of the ``side`` camera's centre point along its optical axis."""
    return true_centre_hit(world, state, side)["range_m"]


def line_of_sight_blocked(world, origin_home, point_home, *, rel_tol: float = 0.01) -> bool:
    """True if the scene hides ``point_home`` from ``origin_home``.

    The ray from the origin towards the point meets a surface nearer than
    ``(1 - rel_tol)`` of the point's distance.
    """
    origin = np.asarray(origin_home, float)
    P = np.asarray(point_home, float)
    dist = float(np.linalg.norm(P - origin))
    if not dist > 0:
        raise ValueError("point_home coincides with origin_home")
    t, _ = _raycast(world, origin, (P - origin) / dist)
    return bool(t < (1.0 - rel_tol) * dist)


def blocked_sides(world, state: HeadState, point_home, *, rel_tol: float = 0.01) -> dict:
    """For each camera, whether its line of sight to ``point_home`` is blocked."""
    return {side: line_of_sight_blocked(world, optic_point(state, side), point_home, rel_tol=rel_tol)
            for side in SIDES}


def attempt_truth(world, attempt: FixationAttempt) -> dict:
    """Truth for one attempt: true centre ranges, focus range errors, real blocking.

    The target's true surface point is taken as the true centre point of the camera
    whose line of sight is unobstructed and whose focus agreed; ``blocked_*`` says
    whether the other camera's view of the aimed-at target is hidden.
    """
    out = {"attempt": attempt.index}
    for side in SIDES:
        hit = true_centre_hit(world, attempt.state, side)
        focus = attempt.focus_range_left if side == "left" else attempt.focus_range_right
        out[f"true_range_{side}_m"] = hit["range_m"]
        out[f"true_object_{side}"] = hit["object"]
        out[f"focus_rel_error_{side}"] = (focus - hit["range_m"]) / hit["range_m"]
    # the target is a surface point if some camera sees it there; blocked = another surface in front
    blocked = blocked_sides(world, attempt.state, attempt.target_home, rel_tol=0.01)
    for side in SIDES:
        out[f"blocked_{side}"] = blocked[side]
    return out


def fixation_range_errors(world, record: FixationRecord) -> dict:
    """Range the system believes at each image centre against the true range.

    In the fixated state (after registration, full zoom), the believed range along each
    optical axis is the distance to the reported fixation point; the true range is that
    of the surface point on the axis (the centre pixel's ray).

    Returns
    -------
    errors : dict
        ``true_range_{side}_m``, ``believed_range_{side}_m``, ``rel_error_{side}``
        (signed), ``object_{side}`` and ``fixation_range_rel_error`` (the larger
        absolute value of the two); NaN entries when the record has no fixation.
    """
    out = {}
    state = record.fixated_state
    worst = math.nan
    for side in SIDES:
        believed = record.fixation_range_left if side == "left" else record.fixation_range_right
        if state is None or not math.isfinite(believed):
            out.update({f"true_range_{side}_m": math.nan, f"believed_range_{side}_m": math.nan,
                        f"rel_error_{side}": math.nan, f"object_{side}": ""})
            continue
        hit = true_centre_hit(world, state, side)
        rel = (believed - hit["range_m"]) / hit["range_m"]
        out.update({f"true_range_{side}_m": hit["range_m"], f"believed_range_{side}_m": believed,
                    f"rel_error_{side}": rel, f"object_{side}": hit["object"]})
        worst = abs(rel) if math.isnan(worst) else max(worst, abs(rel))
    out["fixation_range_rel_error"] = worst
    return out


def vergence_depth_errors(world, record: FixationRecord) -> dict:
    """Distance implied by the registered vergence against the true surface distance.

    The point of vergence lies on the platform's midline (symmetric vergence); its
    distance from the platform centre is compared with the true distance of the first
    surface along that midline, for the commanded vergence (whole motor steps) and
    for the sub-step vergence from the NCC curve.
    """
    state = record.fixated_state
    if state is None or record.ncc is None:
        return {"true_distance_m": math.nan, "vergence_distance_m": math.nan,
                "vergence_distance_commanded_m": math.nan, "vergence_depth_rel_error": math.nan,
                "vergence_depth_rel_error_commanded": math.nan}
    direction = head2home(state.pan, state.tilt)[:3, 2]
    true_d, _ = _raycast(world, np.zeros(3), direction)
    v = record.ncc.refined_vergence_rad
    refined = float(np.linalg.norm(vergence_point(state, vergence_left=v, vergence_right=v)))
    commanded = float(np.linalg.norm(vergence_point(state)))
    return {"true_distance_m": true_d, "vergence_distance_m": refined,
            "vergence_distance_commanded_m": commanded,
            "vergence_depth_rel_error": abs(refined - true_d) / true_d,
            "vergence_depth_rel_error_commanded": abs(commanded - true_d) / true_d}


def fixation_metrics(world, record: FixationRecord) -> dict:
    """The fixation figures of merit for ``metrics.json`` (fractions, no timings).

    Keys: ``success``, ``occlusion_detected_first_attempt``,
    ``first_attempt_blocked_truth`` (the side truly blocked at attempt 1, '' if none),
    ``occlusion_side_correct``, ``fixation_range_rel_error``,
    ``vergence_depth_rel_error`` (sub-step), ``vergence_depth_rel_error_commanded``,
    ``attempts``, ``frames``, ``ncc_best``, and the first occlusion's blocking object.
    """
    ranges = fixation_range_errors(world, record)
    depth = vergence_depth_errors(world, record)
    truly_blocked = ""
    if record.attempts:
        t = attempt_truth(world, record.attempts[0])
        truly_blocked = ",".join(s for s in SIDES if t[f"blocked_{s}"])
    first = next((o for o in record.occlusions if o.attempt == 1), None)
    blocking_object = ""
    if first is not None:
        blocking_object = true_centre_hit(world, record.attempts[0].state, first.blocked_side)["object"]
    return {
        "success": bool(record.success),
        "occlusion_detected_first_attempt": bool(record.occlusion_detected_first_attempt),
        "first_attempt_blocked_truth": truly_blocked,
        "occlusion_side_correct": bool(first is not None and first.blocked_side == truly_blocked),
        "first_blocking_object": blocking_object,
        "fixation_object_left": ranges.get("object_left", ""),
        "fixation_object_right": ranges.get("object_right", ""),
        "fixation_range_rel_error": ranges["fixation_range_rel_error"],
        "fixation_range_rel_error_left": abs(ranges["rel_error_left"]),
        "fixation_range_rel_error_right": abs(ranges["rel_error_right"]),
        "vergence_depth_rel_error": depth["vergence_depth_rel_error"],
        "vergence_depth_rel_error_commanded": depth["vergence_depth_rel_error_commanded"],
        "true_fixation_distance_m": depth["true_distance_m"],
        "attempts": len(record.attempts),
        "occlusions": len(record.occlusions),
        "frames": int(record.frames),
        "ncc_best": record.ncc.best_score if record.ncc else math.nan,
    }



def calibrate_for_fixation(*, seed: int = 0, quick: bool = False, distances_m=None):
    """Calibrate the focus motors at 105 and 17.5 mm on the card of Section 6.1.

    For a notebook or test that runs without notebook 02's calibration file: the
    target rig is :func:`vsrlib.world.rig.calibration_target`, the measurement and
    fit :func:`vsrlib.observer.cues.focus_calibration.calibrate_focus`. The distances bracket the lab scene
    (1.5 to 4.5 m; three in quick mode).

    Returns
    -------
    calibration : vsrlib.observer.cues.calibration.LensCalibration
    """
    from vsrlib.observer.cues.focus_calibration import calibrate_focus
    from vsrlib.world.rig import calibration_target

    if distances_m is None:
        distances_m = (1.5, 2.6, 4.5) if quick else (1.5, 2.0, 2.6, 3.3, 4.5)
    return calibrate_focus(calibration_target(seed=seed), list(distances_m), zooms_m=(0.105, 0.0175),
                           side="left")
