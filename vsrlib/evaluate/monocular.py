"""What monocular focus added to a map, against ground truth (issue 14, item 2).

:func:`fill_metrics` scores the cells :func:`vsrlib.observer.fill.fill_by_monocular_focus`
added (their share within 1 % of the true range, and beyond 5 %), and the map before and
after: coverage, the field's mean and gross errors, frames. :func:`filled_reconstruction_metrics`
is a reconstruction's row (:func:`vsrlib.evaluate.reconstruction.reconstruction_metrics`) whose
final-map figures are those of the filled map, the loop's own kept under ``monocular.before``.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3 and 7.
"""

from __future__ import annotations

import math

import numpy as np

from vsrlib.evaluate.mapping import coverage, map_errors
from vsrlib.evaluate.reconstruction import map_accuracy, reconstruction_metrics
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["added_cell_errors", "fill_metrics", "filled_reconstruction_metrics"]

_FINAL_KEYS = ("mean_abs_rel_error", "median_abs_rel_error", "gross_error_fraction",
               "field_mean_abs_rel_error", "field_gross_error_fraction", "mapped_fraction", "coverage_by_object")


def added_cell_errors(before: SurfaceMap, after: SurfaceMap, truth, *, field) -> dict:
    """The cells of ``after`` that ``before`` did not hold, inside ``field``, against truth.

    Returns
    -------
    dict
        ``cells`` (int), ``within_1pct`` and ``gross_fraction`` (shares of them within 1 %
        and beyond 5 % of the true range; NaN without cells), ``no_surface`` (share whose
        direction meets no surface).
    """
    errors = map_errors(after, truth, field=field)
    added = ~before.mapped[errors["rows"], errors["cols"]]
    rel = errors["relative_error"][added]
    n = int(added.sum())
    if n == 0:
        return {"cells": 0, "within_1pct": math.nan, "gross_fraction": math.nan, "no_surface": math.nan}
    a = np.abs(rel)
    return {"cells": n, "within_1pct": float(np.mean(a <= 0.01)), "gross_fraction": float(np.mean(a > 0.05)),
            "no_surface": float(np.mean(~np.isfinite(rel)))}


def fill_metrics(world, before: SurfaceMap, fill, *, field) -> dict:
    """Figures of a fill: what it cost, what it added, and the map before beside after.

    Parameters
    ----------
    world : VirtualHead
    before : SurfaceMap
        The map the fill started from.
    fill : MonocularFill
    field : (az_min, az_max, el_min, el_max), rad

    Returns
    -------
    dict
        ``views``, ``views_merged``, ``frames``, ``cells_new``, ``stop_reason``, ``added``
        (:func:`added_cell_errors`), ``coverage_before``, ``coverage_after``,
        ``coverage_gain``, ``frames_per_coverage_point`` (frames per percentage point of
        coverage gained; NaN without a gain).
    """
    truth = world.truth
    cov0 = coverage(before, truth, field=field) if before.n_mapped else 0.0
    cov1 = coverage(fill.map, truth, field=field) if fill.map.n_mapped else 0.0
    gain = cov1 - cov0
    log = fill.log
    return {"views": int(len(log)), "views_merged": int((log["reason"] == "merged").sum()) if len(log) else 0,
            "frames": fill.frames, "cells_new": fill.cells_new, "stop_reason": fill.stop_reason,
            "added": added_cell_errors(before, fill.map, truth, field=field),
            "coverage_before": float(cov0), "coverage_after": float(cov1), "coverage_gain": float(gain),
            "frames_per_coverage_point": float(fill.frames / (100 * gain)) if gain > 0 else math.nan}


def filled_reconstruction_metrics(world, reconstruction, fill) -> dict:
    """:func:`reconstruction_metrics` of the loop with the final map's figures from the filled map.

    ``coverage``, ``map_cells``, ``frames`` and the keys of :func:`map_accuracy` describe the
    map after the fill (frames: the loop's and the fill's); the loop's own are kept in
    ``monocular.before``; the fill's figures are in ``monocular`` (:func:`fill_metrics`).
    The per-fixation lists stay the loop's.
    """
    field = tuple(reconstruction.parameters["field_rad"])
    metrics = reconstruction_metrics(world, reconstruction)
    before = {k: metrics[k] for k in ("coverage", "map_cells", "frames") + _FINAL_KEYS}
    metrics.update(map_accuracy(fill.map, world.truth, field=field))
    metrics["monocular"] = {**fill_metrics(world, reconstruction.map, fill, field=field), "before": before}
    metrics.update({"coverage": metrics["monocular"]["coverage_after"], "map_cells": int(fill.map.n_mapped),
                    "frames": int(metrics["frames"] + fill.frames)})
    return metrics
