"""Evaluation of the focus stage against ground truth (world side).

Builds the calibration target of Section 6.1 (a textured frontal plane placed at known
distances), runs the observer's focus search and calibration on it, and compares the
results with the true distances and the hidden focus motor. The observer code in
:mod:`vsrlib.observer.cues.focus_search` never sees any of this: it is handed only ``world.device``.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3, 6.1 and 6.3.
"""

from __future__ import annotations

import math

import numpy as np

from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.common.head import BASELINE_M, FOCUS_STEPS, HeadState, command
from vsrlib.world.render import VirtualHead, centre_window, check_window
from vsrlib.world.rig import calibration_rig, check_target_distance

__all__ = [
    "true_focus_step", "window_depth",
    "calibration_errors", "held_out_distances", "focus_search_errors", "exhaustive_peak", "lab_focus_states",
    "summarise_depth_errors", "focus_grid_truth", "criterion_curves", "lab_search_errors",
]

def window_depth(world: VirtualHead, side: str, window=None, state: HeadState | None = None) -> float:
    """Median true depth (m, along the optical axis) of the surfaces seen in a window."""
    window = check_window(centre_window(48) if window is None else window)
    depth = world.truth.depth_map(side, state, window)
    finite = depth[np.isfinite(depth)]
    return float(np.median(finite)) if finite.size else float("inf")


def true_focus_step(world: VirtualHead, side: str, window=None, state: HeadState | None = None) -> float:
    """Real-valued focus step whose true in-focus distance is the window's median depth."""
    state = world.device.state if state is None else state
    return float(world.truth.focus_motor.step_for_distance(window_depth(world, side, window, state), state.zoom))


def calibration_errors(calibration: LensCalibration, world: VirtualHead, distances_m=None) -> dict:
    """Compare a focus calibration with the hidden focus motor of ``world``.

    For each calibrated zoom: the relative depth error of the model at each distance
    (model distance at the *true* best step for that distance, against the distance),
    the step error of the calibration's own measurements, and the parameter errors.

    Parameters
    ----------
    calibration : LensCalibration
    world : VirtualHead
    distances_m : sequence of float, optional
        Where to compare; default each zoom's own calibration distances.

    Returns
    -------
    dict
        zoom_mm -> {"distances_m", "rel_depth_error" (model), "measured_step_error",
        "max_abs_rel_error", "offset_error_m", "gain_rel_error"}.
    """
    truth = world.truth.focus_motor
    out = {}
    for zoom in calibration.zooms_m:
        cal = calibration.at(zoom)
        d = np.asarray(cal.distances_m if distances_m is None else distances_m, float)
        if d.size == 0:
            raise ValueError(f"the calibration at {zoom * 1e3:.2f} mm has no distances of its own; give distances_m")
        true_steps = truth.step_for_distance(d, zoom)
        rel = (np.asarray(cal.distance(true_steps)) - d) / d
        measured = (np.asarray(cal.steps) - truth.step_for_distance(np.asarray(cal.distances_m), zoom)
                    if cal.steps else np.zeros(0))
        out[round(zoom * 1e3, 2)] = {
            "distances_m": d.tolist(), "rel_depth_error": rel.tolist(),
            "measured_step_error": measured.tolist(),
            "max_abs_rel_error": float(np.max(np.abs(rel))),
            "offset_error_m": cal.offset_m - truth.offset_m,
            "gain_rel_error": cal.gain_m_per_step / truth.gain_m_per_step - 1.0,
        }
    return out


def held_out_distances(fitted_distances_m) -> list[float]:
    """Distances a calibration was not fitted on: the midpoints of its sorted distances (m).

    Scoring a lens-law fit at its own distances shows only how well it fits them; the
    midpoints test it where the observer uses it, between the known placements
    (Section 6.1), without extrapolating past them.

    Parameters
    ----------
    fitted_distances_m : sequence of float, m
        The calibration's distances (at least two different ones).

    Returns
    -------
    list of float, m
        One distance between each pair of neighbouring fitted distances.

    Raises
    ------
    ValueError
        Fewer than two different finite positive distances.
    """
    d = np.unique(np.asarray(fitted_distances_m, float).ravel())
    if d.size < 2 or not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise ValueError(f"fitted_distances_m must hold at least two different positive distances (m), "
                         f"got {fitted_distances_m!r}")
    return [float(x) for x in np.round(0.5 * (d[1:] + d[:-1]), 4)]


def focus_search_errors(distances_m, calibration: LensCalibration, *, zoom_m: float = 0.105, f_number: float = 2.8,
                        noise_sigma: float = 1.0, criteria=("tenengrad",), seed: int = 0, texture_seed: int = 41,
                        side: str = "left", focus_motor=None, **search_options) -> list[dict]:
    """Run :func:`vsrlib.observer.cues.focus_search.search_focus` on the target at each true distance; compare.

    The target uses a texture (``texture_seed``) different from the calibration's, so the
    errors include the effect of a new surface pattern. ``focus_motor`` replaces the
    rig's hidden motor (e.g. a :class:`vsrlib.world.focus_motor.BowedFocusMotor`).

    Returns
    -------
    list of dict
        One row per (distance, criterion): distance_m, criterion, zoom_mm, f_number,
        noise_sigma, found, step, true_step, depth_m, rel_error (signed fraction, NaN if
        not found), confidence, frames.
    """
    from vsrlib.observer.cues.focus_search import search_focus  # observer code, run here on the world's device

    rows = []
    for i, d in enumerate(distances_m):
        d = check_target_distance(d)
        world = calibration_rig(d, seed=int(seed) * 100_003 + 7919 * i + 1, noise_sigma=noise_sigma,
                                texture_seed=texture_seed, focus_motor=focus_motor,
                                state=command(HeadState(), zoom=zoom_m, f_number=f_number, focus=FOCUS_STEPS // 2))
        true_step = float(world.truth.focus_motor.step_for_distance(d, zoom_m))
        for crit in criteria:
            res = search_focus(world.device, side, calibration, criterion=crit, **search_options)
            rows.append({
                "distance_m": d, "criterion": crit, "zoom_mm": round(zoom_m * 1e3, 2), "f_number": f_number,
                "noise_sigma": noise_sigma, "found": res.found, "step": res.step, "true_step": true_step,
                "depth_m": res.depth_m, "rel_error": (res.depth_m - d) / d if res.found else float("nan"),
                "confidence": res.confidence, "frames": res.frames,
            })
    return rows


def summarise_depth_errors(rows) -> list[dict]:
    """Median and max |relative depth error|, found fraction and frames per (zoom, f-number, noise, criterion)."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["zoom_mm"], r["f_number"], r["noise_sigma"], r["criterion"]), []).append(r)
    out = []
    for (zoom, fn, noise, crit), rs in sorted(groups.items(), key=lambda kv: (-kv[0][0], kv[0][1], kv[0][2], kv[0][3])):
        err = np.array([abs(r["rel_error"]) for r in rs if r["found"]])
        out.append({"zoom_mm": zoom, "f_number": fn, "noise_sigma": noise, "criterion": crit, "n": len(rs),
                    "found_fraction": float(np.mean([r["found"] for r in rs])),
                    "median_abs_rel_error": float(np.median(err)) if err.size else float("nan"),
                    "max_abs_rel_error": float(np.max(err)) if err.size else float("nan"),
                    "max_frames": int(max(r["frames"] for r in rs)),
                    "mean_frames": float(np.mean([r["frames"] for r in rs]))})
    return out


def exhaustive_peak(values_by_step: dict) -> int:
    """The integer step of the largest criterion value in an exhaustive sweep {step: value}."""
    steps = np.array(sorted(values_by_step))
    return int(steps[np.argmax([values_by_step[s] for s in steps])])


def lab_focus_states(world: VirtualHead, *, zoom_m: float = 0.105, f_number: float = 2.8) -> dict:
    """Head states whose left-camera centre window sees a point of the lab scene.

    ``"wall"``: the paper's start (pan 0, parallel axes), whose left centre ray passes left
    of the barrel and meets the rear wall (Section 6.3). ``"barrel"``: the left camera
    verged inward onto the barrel's front at the cameras' height.

    Returns
    -------
    dict
        name -> (HeadState, true median depth of the centre window (m)).
    """
    base = command(HeadState(), zoom=zoom_m, f_number=f_number, focus=FOCUS_STEPS // 2)
    out = {"wall": (base, window_depth(world, "left", None, base))}
    scene = world.truth.scene
    if "barrel" in scene.object_names:
        barrel = scene.objects[scene.object_index("barrel")]
        x_left = -BASELINE_M / 2.0  # left optic point at pan 0
        vergence = math.atan2(barrel.center_x - x_left, barrel.center_z - barrel.radius)
        state = command(base, vergence_left=vergence)
        out["barrel"] = (state, window_depth(world, "left", None, state))
    return out


def focus_grid_truth(grid, world: VirtualHead, side: str, state: HeadState | None = None) -> dict:
    """True depths of a :class:`vsrlib.observer.cues.focus_grid.FocusGrid`'s cells, and the grid's errors.

    Returns
    -------
    dict
        "true_depth_m" (n, m) median depth per cell; "depth_spread" (n, m) relative spread
        (90th - 10th percentile over median) marking cells that straddle depth edges;
        "rel_error" (n, m) signed relative error (NaN where no peak); "found" (n, m) bool.
    """
    n, m = grid.grid
    true = np.full((n, m), np.nan)
    spread = np.full((n, m), np.nan)
    full = world.truth.depth_map(side, state)
    for idx, (r, c, h, w) in enumerate(grid.cell_windows):
        d = full[r:r + h, c:c + w]
        d = d[np.isfinite(d)]
        if d.size:
            med = float(np.median(d))
            true[idx // m, idx % m] = med
            spread[idx // m, idx % m] = float(np.percentile(d, 90) - np.percentile(d, 10)) / med
    found = np.isfinite(grid.depth_m)
    return {"true_depth_m": true, "depth_spread": spread, "rel_error": (grid.depth_m - true) / true,
            "found": found}


def criterion_curves(world: VirtualHead, state: HeadState, *, side: str = "left", window=None, criteria=None,
                     near: int = 40, coarse_spacing: int = 20) -> dict:
    """Every criterion against focus step at one head state, with the true best step.

    Steps: every step within ``near`` of the true best step, every ``coarse_spacing``
    elsewhere. One frame per step serves all criteria (:func:`vsrlib.observer.cues.focus_search.sweep_criteria`).

    Returns
    -------
    dict
        {"steps", "values" {criterion: (n,)}, "true_step", "depth_m"}.
    """
    from vsrlib.observer.cues.focus_criteria import CRITERIA
    from vsrlib.observer.cues.focus_search import sweep_criteria

    world.device.set_state(state)
    depth = window_depth(world, side, window, state)
    true_step = float(world.truth.focus_motor.step_for_distance(depth, state.zoom))
    steps = np.unique(np.concatenate([
        np.arange(0, FOCUS_STEPS + 1, coarse_spacing),
        np.clip(np.arange(int(true_step) - near, int(true_step) + near + 2), 0, FOCUS_STEPS)]))
    values = sweep_criteria(world.device, side, steps, window=window,
                            criteria=list(CRITERIA) if criteria is None else list(criteria))
    return {"steps": steps, "values": values, "true_step": true_step, "depth_m": depth}


def lab_search_errors(world: VirtualHead, calibration: LensCalibration, *, zoom_m: float = 0.105,
                      f_number: float = 2.8, criterion: str = "tenengrad", **search_options) -> dict:
    """Focus searches at the lab points of :func:`lab_focus_states`, against their true depths.

    Returns
    -------
    dict
        name -> {"result" (FocusResult), "true_step", "true_depth_m", "rel_error"}.
    """
    from vsrlib.observer.cues.focus_search import search_focus

    out = {}
    for name, (state, depth) in lab_focus_states(world, zoom_m=zoom_m, f_number=f_number).items():
        world.device.set_state(state)
        res = search_focus(world.device, "left", calibration, criterion=criterion, **search_options)
        out[name] = {"result": res, "true_depth_m": depth,
                     "true_step": float(world.truth.focus_motor.step_for_distance(depth, zoom_m)),
                     "rel_error": (res.depth_m - depth) / depth if res.found else float("nan")}
    return out
