"""Evaluation of a whole reconstruction run (the loop of Section 5) against ground truth.

The figures of merit of :func:`vsrlib.observer.loop.reconstruct` for notebook 05 and for
``python -m vsrlib reconstruct`` (:mod:`vsrlib.study.cli_reconstruct`), so that the two write
the same ``metrics.json`` names: coverage and depth errors after every fixation, the
final map's errors *with the fraction of the field they were measured over*, which
object each fixation landed on, and the occlusions the map predicted checked by ray
casting (never the observer's own flags alone).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 and 6.3 (Figures 9, 10).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from vsrlib.evaluate.fixation import fixation_range_errors, line_of_sight_blocked
from vsrlib.evaluate.mapping import coverage, depth_errors, mapped_fraction, true_ranges
from vsrlib.observer.cues.vergence import optic_point
from vsrlib.observer.map.field import check_field, directions_from_angles
from vsrlib.observer.select.targets import angle_between

__all__ = ["EVALUATION_COLUMNS", "field_objects", "evaluate_reconstruction", "map_accuracy",
           "occlusion_truth", "reconstruction_metrics"]

EVALUATION_COLUMNS = ("fixation", "success", "object", "angle_from_first_deg", "coverage", "mapped_fraction",
                      "mean_abs_rel_error", "median_abs_rel_error", "gross_error_fraction", "map_cells")
"""Columns of :func:`evaluate_reconstruction`."""


def field_objects(surface_map, scene, field) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object id (-1: none) of the true surface along each field cell's centre direction.

    Returns
    -------
    rows, cols : (n,), (m,) int ndarray
        The map's grid rows and columns inside ``field``.
    ids : (n, m) int ndarray
        Index into ``scene.objects``; -1 where the ray from home meets nothing.
    """
    az0, az1, el0, el1 = check_field(field)
    cols = np.flatnonzero((surface_map.azimuths >= az0) & (surface_map.azimuths <= az1))
    rows = np.flatnonzero((surface_map.elevations >= el0) & (surface_map.elevations <= el1))
    d = directions_from_angles(surface_map.azimuths[cols][None, :], surface_map.elevations[rows][:, None])
    ranges, ids = true_ranges(scene, d.reshape(-1, 3))
    ids = np.where(np.isfinite(ranges), ids, -1).reshape(len(rows), len(cols))
    return rows, cols, ids


def _fixated_object(world, record) -> str:
    """The true surface at the image centres when fixated ('' for a failed fixation)."""
    if record is None or not record.success or record.fixated_state is None:
        return ""
    r = fixation_range_errors(world, record)
    names = [r["object_left"], r["object_right"]]
    return names[0] if names[0] == names[1] else "/".join(names)


def evaluate_reconstruction(world, reconstruction, *, field=None) -> pd.DataFrame:
    """Coverage and depth errors of the map after every fixation, against ground truth.

    Parameters
    ----------
    world : VirtualHead
        The world the reconstruction ran in (its truth is read here only).
    reconstruction : Reconstruction
    field : (az_min, az_max, el_min, el_max), rad, optional
        Field of interest for coverage (default: the run's).

    Returns
    -------
    pandas.DataFrame
        One row per fixation, columns :data:`EVALUATION_COLUMNS`: ``fixation``,
        ``success``, ``object`` (the true surface at the left image centre when fixated,
        '' for a failed fixation; both sides' names joined by '/' if they differ),
        ``angle_from_first_deg`` (of the fixation point from P0, about home),
        ``coverage`` (share of the field's directions with an estimate within 1 % of the
        true range), ``mapped_fraction`` (share of them with any estimate),
        ``mean_abs_rel_error``, ``median_abs_rel_error``, ``gross_error_fraction``
        (over 5 %, over the whole map) and ``map_cells``.
    """
    field = tuple(field if field is not None else reconstruction.parameters["field_rad"])
    truth = world.truth
    P0 = reconstruction.first_fixation_home
    points = reconstruction.fixation_points()
    rows = []
    for k, (m, record) in enumerate(zip(reconstruction.maps, reconstruction.records), start=1):
        F = points[k - 1]
        angle = (math.degrees(float(angle_between(F, P0))) if P0 is not None and np.all(np.isfinite(F))
                 else math.nan)
        e = depth_errors(m, truth) if m.n_mapped else {}
        rows.append({"fixation": k, "success": bool(record is not None and record.success),
                     "object": _fixated_object(world, record), "angle_from_first_deg": angle,
                     "coverage": coverage(m, truth, field=field) if m.n_mapped else 0.0,
                     "mapped_fraction": mapped_fraction(m, truth, field=field) if m.n_mapped else 0.0,
                     "mean_abs_rel_error": e.get("mean_abs_rel_error", math.nan),
                     "median_abs_rel_error": e.get("median_abs_rel_error", math.nan),
                     "gross_error_fraction": e.get("gross_error_fraction", math.nan), "map_cells": m.n_mapped})
    return pd.DataFrame(rows, columns=list(EVALUATION_COLUMNS))


def map_accuracy(surface_map, truth, *, field) -> dict:
    """The final map's errors over the whole map and over the field, with their coverage.

    Returns
    -------
    dict
        ``mean_abs_rel_error``, ``median_abs_rel_error``, ``gross_error_fraction``,
        ``per_object`` (over the whole map, :func:`vsrlib.evaluate.mapping.depth_errors`);
        ``field_mean_abs_rel_error``, ``field_gross_error_fraction`` (over the map's
        cells in ``field``) and ``mapped_fraction`` (the share of the field's directions
        those cells are); ``coverage_by_object`` (share of the field's directions on
        each object mapped within 1 %). Empty figures (NaN, 0) for an empty map.
    """
    if surface_map is None or not surface_map.n_mapped:
        return {"mean_abs_rel_error": math.nan, "median_abs_rel_error": math.nan, "gross_error_fraction": math.nan,
                "per_object": {}, "field_mean_abs_rel_error": math.nan, "field_gross_error_fraction": math.nan,
                "mapped_fraction": 0.0, "coverage_by_object": {}}
    errors = depth_errors(surface_map, truth)
    in_field = depth_errors(surface_map, truth, field=field)
    _, grid = coverage(surface_map, truth, field=field, return_grid=True)
    rows, cols, ids = field_objects(surface_map, truth.scene, field)
    covered = grid[np.ix_(rows, cols)]
    by_object = {name: float(covered[ids == i].mean()) if (ids == i).any() else math.nan
                 for i, name in enumerate(truth.scene.object_names)}
    return {"mean_abs_rel_error": errors["mean_abs_rel_error"], "median_abs_rel_error": errors["median_abs_rel_error"],
            "gross_error_fraction": errors["gross_error_fraction"], "per_object": errors["per_object"],
            "field_mean_abs_rel_error": in_field["mean_abs_rel_error"],
            "field_gross_error_fraction": in_field["gross_error_fraction"],
            "mapped_fraction": mapped_fraction(surface_map, truth, field=field), "coverage_by_object": by_object}


def occlusion_truth(world, reconstruction) -> dict:
    """The occlusions the map predicted, checked against the truth's line of sight.

    Each map check that found the left camera's point hidden from the other camera is
    checked by ray casting: is the point really hidden from that camera's optic point?

    Returns
    -------
    dict
        ``map_occlusions_checked`` (predictions with a point to check),
        ``map_occlusions_confirmed`` (share of them the truth confirms; NaN if none),
        ``map_occlusions_true`` (how many the truth confirms).
    """
    confirmed = []
    for checks in reconstruction.map_checks:
        for c in checks:
            if c.blocked and c.occluded_point_home is not None:
                origin = optic_point(c.state, c.blocked_side)
                confirmed.append(line_of_sight_blocked(world, origin, c.occluded_point_home))
    return {"map_occlusions_checked": len(confirmed),
            "map_occlusions_confirmed": float(np.mean(confirmed)) if confirmed else math.nan,
            "map_occlusions_true": int(np.sum(confirmed))}


def _log_metrics(reconstruction) -> dict:
    """Figures read from the run's own log (counts, frames, parameters), not from the truth."""
    log = reconstruction.log
    by_map = log.index[log["occlusions_map"] > 0]
    p = reconstruction.parameters
    return {
        "fixations": int(len(log)), "successful_fixations": int(log["success"].sum()), "mode": p["mode"],
        "occlusion_predicted_from_map": reconstruction.occlusion_predicted_from_map,
        "occlusions_by_map": int(log["occlusions_map"].sum()),
        "occlusions_by_focus": int(log["occlusions_focus"].sum()),
        "first_map_occlusion_fixation": int(log.loc[by_map[0], "fixation"]) if len(by_map) else None,
        "frames": int(log["frames"].sum()), "stop_reason": reconstruction.stop_reason,
        "step_deg": math.degrees(p["step_rad"]), "k1_per_m": p["k1_per_m"], "k2_per_rad": p["k2_per_rad"],
        "k3_per_rad": p["k3_per_rad"], "k4": p.get("k4", 0.0),
        "unproductive_fixations": int(log["unproductive"].sum()) if "unproductive" in log else 0,
    }


def reconstruction_metrics(world, reconstruction, *, table: pd.DataFrame | None = None, field=None) -> dict:
    """The figures of merit of a reconstruction for ``metrics.json`` (fractions, no timings).

    Keys: from the run's log, ``fixations`` (log rows), ``successful_fixations``, ``mode``,
    ``occlusion_predicted_from_map`` (the observer's flag), ``occlusions_by_map``,
    ``occlusions_by_focus``, ``first_map_occlusion_fixation``, ``frames``,
    ``stop_reason``, ``step_deg`` and the weights; against truth, the final map's
    errors (:func:`map_accuracy`: ``mean_abs_rel_error``, ``median_abs_rel_error``,
    ``gross_error_fraction``, ``per_object``, ``field_mean_abs_rel_error``,
    ``field_gross_error_fraction``, ``mapped_fraction``, ``coverage_by_object``),
    ``map_cells``, ``coverage`` and, per fixation, ``coverage_by_fixation``,
    ``mapped_fraction_by_fixation``, ``mean_abs_rel_error_by_fixation``,
    ``gross_error_fraction_by_fixation``; ``fixation_order`` (the object each fixation
    landed on, from truth), ``first_fixation_object``, ``fixation_angles_from_first_deg``;
    the map's occlusions checked by ray casting (:func:`occlusion_truth`); and
    ``full_grid_coverage_by_fixation`` when the run's mode is 'full_grid'.
    """
    field = tuple(field if field is not None else reconstruction.parameters["field_rad"])
    if table is None:
        table = evaluate_reconstruction(world, reconstruction, field=field)
    final = reconstruction.map
    metrics = _log_metrics(reconstruction)
    metrics.update(map_accuracy(final, world.truth, field=field))
    metrics.update(occlusion_truth(world, reconstruction))
    metrics.update({
        "map_cells": int(final.n_mapped) if final is not None else 0,
        "coverage": float(table["coverage"].iloc[-1]) if len(table) else 0.0,
        "coverage_by_fixation": table["coverage"].tolist(),
        "mapped_fraction_by_fixation": table["mapped_fraction"].tolist(),
        "mean_abs_rel_error_by_fixation": table["mean_abs_rel_error"].tolist(),
        "gross_error_fraction_by_fixation": table["gross_error_fraction"].tolist(),
        "fixation_order": table["object"].tolist(),
        "first_fixation_object": table["object"].iloc[0] if len(table) else "",
        "fixation_angles_from_first_deg": table["angle_from_first_deg"].tolist(),
    })
    if metrics["mode"] == "full_grid":
        metrics["full_grid_coverage_by_fixation"] = list(metrics["coverage_by_fixation"])
    return metrics
