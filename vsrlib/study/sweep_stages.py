"""The stages a sweep runs: one task in, one flat row of figures out (the ``metrics.json`` names).

Each stage is what a notebook does, without its figures, on the task's scene, seed and
sensor noise, scored against ground truth by the same :mod:`vsrlib.evaluate` functions,
so a row's names are the notebook's ``metrics.json`` names:

* ``focus`` (notebook 02): the lenses are calibrated on the calibration target with the
  task's seed (at the lab's 1 grey level of noise: the calibration is a careful set-up),
  and the 105 mm, f/2.8 focus search is scored at the distances the calibration was not
  fitted on, with the task's noise; also the 17.5 mm search and the bowed-lens
  calibration of the notebook.
* ``fixation`` (notebook 03): the paper's first fixation (the left image centre).
* ``reconstruct`` (notebook 05): the whole loop of Section 5 in the task's mode; the row
  also carries the first fixation's figures (``first_fixation.*``, notebook 03's names)
  and the first local surface's (``first_patch.*``, notebook 04's patch names). Its
  ``stereo`` parameter picks the stereo pair: ``reset`` (the paper's, vergence reset to
  zero), ``verged`` (the pair the fixation registered, ``vergence_reset=False``) or
  ``verged_near`` (the verged pair at a near fixation only, ``verge_below_overlap``); its
  ``targets`` parameter the target criteria: ``geometry`` (the paper's) or ``image`` (also
  the image-structure criteria 2 and 5, weights :data:`vsrlib.study.sweep_config.TARGET_CRITERIA`);
  its ``estimation`` parameter ``two_step`` (the paper's) or ``joint`` (Section 4.2.2); its
  ``fusion`` parameter how the map fuses a cell's estimates: ``confidence`` or ``inverse_variance``;
  its ``continuation`` parameter ``none`` (the paper's matching) or ``planes`` (also the
  continuation of the matched planes, :mod:`vsrlib.observer.estimate.continuation`); its
  ``after_failure`` parameter ``leave`` (a failed fixation leaves its neighbourhood like an
  unproductive one), ``retry`` (only the directions it tried) or ``retry_registration`` (only
  those when its registration failed, its neighbourhood when focus failed); its ``visibility``
  parameter ``none`` (every point the merge filter keeps) or ``home`` (only those the home
  origin sees, with the fine focus lattice as one more hypothesis:
  :func:`vsrlib.observer.estimate.home_visibility.hidden_from_home`); its ``monocular`` parameter
  the views of the map's holes by focus after the fixations (0: none;
  :func:`vsrlib.observer.fill.fill_by_monocular_focus`, 2 at most in a quick task), at the focal
  length ``monocular_zoom`` (mm; 105, the longest, unless the row says otherwise), the row's
  map figures then those of the filled map and ``monocular.*`` what the views cost and added
  (:func:`vsrlib.evaluate.monocular.filled_reconstruction_metrics`); its ``near`` parameter
  ``none`` (a target nearer than the lenses focus fails, the paper's fixation) or ``stereo``
  (ranged by stereo at 17.5 mm and fixated by vergence: :mod:`vsrlib.observer.fixate.near`).
* ``ablation`` (notebook 07): every single cue beside the integrated maps, and the abstract's
  claim for each (:func:`vsrlib.evaluate.ablation.ablation_claim`); its ``scan`` parameter
  ``paper`` (the cues revisit the paper-mode run's head states; paper and full-grid maps) or
  ``full`` (they revisit those of the integrated full mode, full grid with continuation).

:func:`run_task` never raises: a failing task returns its traceback, so that one bad task
does not stop a sweep. No timings are in a row (they go to the sweep's timings file), so
the same task gives the same row on any worker.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import time
import tomllib
import traceback

import numpy as np

__all__ = ["FOCUS_DISTANCES", "code_version", "flatten", "run_task", "run_stage"]

FOCUS_DISTANCES = {
    False: {"calibration_m": [1.5, 1.8, 2.1, 2.5, 3.0, 3.6, 4.5], "cells": 3,
            "search_m": [round(2.0 + 0.1 * i, 2) for i in range(17)]},
    True: {"calibration_m": [1.5, 2.2, 3.1, 4.5], "cells": 1, "search_m": [2.0, 2.4, 2.8, 3.2, 3.6]},
}
"""The focus stage's distances (notebook 02's full and quick sets), keyed by ``quick``."""
_SEARCH = dict(f_number=2.8, texture_seed=41, max_frames=11, criteria=["tenengrad"])


def flatten(metrics: dict, prefix: str = "") -> dict:
    """Nested ``metrics.json`` dicts as one flat row: ``{"a": {"b": 1}}`` -> ``{"a.b": 1}``.

    Lists become JSON text (one table cell); numpy scalars become Python numbers.
    """
    row = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            row.update(flatten(value, prefix=name + "."))
        elif isinstance(value, (list, tuple, np.ndarray)):
            row[name] = json.dumps(np.asarray(value).tolist() if isinstance(value, np.ndarray) else list(value),
                                   default=_plain)
        else:
            row[name] = _plain(value)
    return row


def _plain(value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value)
    return value


def _search_summary(rows, prefix: str) -> dict:
    err = np.array([abs(r["rel_error"]) for r in rows if r["found"]])
    return {f"median_abs_rel_depth_error_{prefix}": float(np.median(err)) if err.size else math.nan,
            f"max_abs_rel_depth_error_{prefix}": float(np.max(err)) if err.size else math.nan,
            f"found_fraction_{prefix}": float(np.mean([r["found"] for r in rows])),
            f"mean_frames_{prefix}": float(np.mean([r["frames"] for r in rows]))}


def _focus(task: dict, payload: dict) -> dict:
    from vsrlib.evaluate import focus as evaluate_focus
    from vsrlib.observer.cues.focus_calibration import calibrate_focus
    from vsrlib.world import rig
    from vsrlib.world.focus_motor import bowed

    d = FOCUS_DISTANCES[task["quick"]]
    seed, noise = task["seed"], task["noise_sigma"]
    options = dict(cells=d["cells"], sweep_samples=9)
    calibration = calibrate_focus(rig.calibration_target(seed=seed), d["calibration_m"], zooms_m=(0.105, 0.0175),
                                  side="left", **options)
    reference = rig.calibration_rig(2.5)
    held_out = evaluate_focus.held_out_distances(d["calibration_m"])
    fitted = evaluate_focus.calibration_errors(calibration, reference)
    out_of_sample = evaluate_focus.calibration_errors(calibration, reference, held_out)
    search_m = [x for x in d["search_m"] if x not in d["calibration_m"]]
    rows = {zoom: evaluate_focus.focus_search_errors(search_m, calibration, zoom_m=zoom, noise_sigma=noise, seed=seed,
                                                     **_SEARCH) for zoom in (0.105, 0.0175)}
    motor = bowed(reference.truth.focus_motor, 3.0)
    bowed_cal = calibrate_focus(rig.calibration_target(seed=seed, focus_motor=motor), d["calibration_m"],
                                zooms_m=(0.105,), side="left", **options)
    bowed_world = rig.calibration_rig(2.5, focus_motor=motor)
    return {
        **_search_summary(rows[0.105], "105mm_held_out"), **_search_summary(rows[0.0175], "17mm_held_out"),
        "searches_105mm_held_out": len(rows[0.105]),
        "calibration_max_rel_error": float(max(v["max_abs_rel_error"] for v in fitted.values())),
        "calibration_held_out_max_rel_error": float(max(v["max_abs_rel_error"] for v in out_of_sample.values())),
        "bowed_lens": {"held_out_max_rel_error": evaluate_focus.calibration_errors(
            bowed_cal, bowed_world, held_out)[105.0]["max_abs_rel_error"]},
    }


def _world(task: dict, payload: dict):
    from vsrlib.observer.cues.calibration import LensCalibration
    from vsrlib.world.render import VirtualHead
    from vsrlib.world.scene import scene_from_dict

    scene = scene_from_dict(tomllib.loads(payload["scene_text"]), source=task["scene"])
    calibration = LensCalibration.from_dict(json.loads(payload["calibration_text"]), source="the sweep's calibration")
    return scene, VirtualHead(scene, seed=task["seed"], noise_sigma=task["noise_sigma"]), calibration


def _fixation(task: dict, payload: dict) -> dict:
    from vsrlib.evaluate.fixation import fixation_metrics
    from vsrlib.observer.fixate.fixation import fixate

    _, world, calibration = _world(task, payload)
    return fixation_metrics(world, fixate(world.device, "left_centre", calibration))


def _reconstruct(task: dict, payload: dict) -> dict:
    from vsrlib.evaluate.fixation import fixation_metrics
    from vsrlib.evaluate.reconstruction import reconstruction_metrics
    from vsrlib.evaluate.stereo import stereo_metrics
    from vsrlib.observer.loop import SelectionOptions, reconstruct
    from vsrlib.observer.select.targets import TargetWeights
    from vsrlib.evaluate.monocular import filled_reconstruction_metrics
    from vsrlib.observer.fill import MonocularOptions, fill_by_monocular_focus
    from vsrlib.study.sweep_config import MONOCULAR_MAX, MONOCULAR_ZOOM_DEFAULT_MM, TARGET_CRITERIA

    _, world, calibration = _world(task, payload)
    fixations = 2 if task["quick"] else task["fixations"]
    from vsrlib.observer.estimate.continuation import CONTINUATION_PLANES
    from vsrlib.observer.estimate.merge_filter import MergeFilterOptions
    from vsrlib.observer.estimate.seed_hypotheses import FINE_GRID

    from vsrlib.observer.estimate.stereo import NEAR_OVERLAP

    pair = task.get("stereo") or "reset"
    stereo_options = {"vergence_reset": pair != "verged",
                      "continuation": CONTINUATION_PLANES if task.get("continuation") == "planes" else 0}
    if pair == "verged_near":
        stereo_options["verge_below_overlap"] = NEAR_OVERLAP
    k5, k6 = TARGET_CRITERIA[task.get("targets") or "geometry"]
    selection = SelectionOptions()
    if task.get("after_failure") in ("retry", "retry_registration"):
        selection = selection.retrying_after_failure("any" if task["after_failure"] == "retry" else "registration")
    home = task.get("visibility") == "home"
    if home and pair != "verged":           # the fine focus lattice is measured on the parallel pair only
        stereo_options["fine_grid"] = FINE_GRID
    # recorded in the run's parameters only when set: the rows before the option stay as they were
    fixation_options = {"near_fixation": True} if task.get("near") == "stereo" else None
    run = reconstruct(world.device, calibration, fixations=fixations, mode=task["mode"],
                      weights=TargetWeights(k5=k5, k6=k6), stereo_options=stereo_options, selection=selection,
                      fixation_options=fixation_options,
                      merge_filter=MergeFilterOptions(home_visibility=home),
                      estimation=task.get("estimation") or "two_step", fusion=task.get("fusion") or "confidence",
                      progress=False)
    views = min(task.get("monocular") or 0, 2 if task["quick"] else MONOCULAR_MAX)
    if views and run.map is not None:
        zoom_mm = task.get("monocular_zoom") or MONOCULAR_ZOOM_DEFAULT_MM
        fill = fill_by_monocular_focus(world.device, calibration, run.map,
                                       options=MonocularOptions(aims=views, zoom_m=float(zoom_mm) / 1e3))
        metrics = filled_reconstruction_metrics(world, run, fill)
    else:
        metrics = reconstruction_metrics(world, run)
    if run.records and run.records[0] is not None:
        metrics["first_fixation"] = fixation_metrics(world, run.records[0])
    if run.surfaces and run.surfaces[0] is not None:
        metrics["first_patch"] = stereo_metrics(run.surfaces[0], world)
    return metrics


def _ablation(task: dict, payload: dict) -> dict:
    from vsrlib.evaluate.ablation import ablation_claim, ablation_metrics, paired_errors, run_ablation
    from vsrlib.observer.ablation import SCAN_METHODS, SINGLE_CUE_METHODS

    scene, _, calibration = _world(task, payload)
    fixations = 2 if task["quick"] else task["fixations"]
    scan = task.get("scan") or "paper"
    # every method the scan allows (on the paper scan the full-grid map too: the claim is
    # checked for every integrated map)
    maps = SCAN_METHODS[scan]
    table, abl = run_ablation(scene, calibration, seed=task["seed"], noise_sigma=task["noise_sigma"],
                              fixations=fixations, methods=SINGLE_CUE_METHODS + maps, scan=scan,
                              return_ablation=True)
    row = {"ablation": ablation_metrics(table), "fixations_run": abl.reconstruction.n_fixations,
           "scan_steps": len(abl.scan)}
    if abl.reconstruction_full_grid is not None:
        row["fixations_run_full_grid"] = abl.reconstruction_full_grid.n_fixations
    for integrated in maps:
        row[integrated] = ablation_claim(table, paired_errors(abl, scene, reference=integrated),
                                         integrated=integrated)
    return row


_STAGES = {"focus": _focus, "fixation": _fixation, "reconstruct": _reconstruct, "ablation": _ablation}


def run_stage(task: dict, payload: dict) -> dict:
    """The flat row of figures of one task (raises what the stage raises)."""
    if task.get("stage") not in _STAGES:
        raise ValueError(f"stage must be one of {sorted(_STAGES)}, got {task.get('stage')!r}")
    return flatten(_STAGES[task["stage"]](task, payload))


def code_version() -> str:
    """A 12-hex-digit hash of the vsrlib modules this process has imported (path and source text).

    Stored with each record as provenance: which code computed a row. Called after the
    stage ran, it covers every module the row depended on.
    """
    import sys

    digest = hashlib.sha256()
    for name in sorted(n for n in sys.modules if n == "vsrlib" or n.startswith("vsrlib.")):
        path = getattr(sys.modules[name], "__file__", None)
        if path and path.endswith(".py") and os.path.isfile(path):
            with open(path, "rb") as fh:
                digest.update(name.encode() + b"\0" + fh.read() + b"\0")
    return digest.hexdigest()[:12]


def run_task(task_id: str, task: dict, payload: dict) -> dict:
    """Run one task anywhere (a dask worker or this process); never raises.

    Returns
    -------
    dict
        ``task_id``, ``task``, ``status`` ('ok' or 'failed'), ``row`` (figures; empty when
        failed), ``error`` (the traceback text; '' when ok), ``seconds`` (wall time) and
        ``worker`` (host:pid) and ``code`` (:func:`code_version`).
    """
    t0 = time.perf_counter()
    try:
        row, status, error = run_stage(task, payload), "ok", ""
    except Exception:   # a task's failure is data for the report, not the sweep's end
        row, status, error = {}, "failed", traceback.format_exc()
    return {"task_id": task_id, "task": task, "status": status, "row": row, "error": error,
            "seconds": round(time.perf_counter() - t0, 3), "worker": f"{socket.gethostname()}:{os.getpid()}",
            "code": code_version()}
