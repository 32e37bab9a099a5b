"""Precision against coverage: the error of what the observer kept, as its filter is relaxed.

An error averaged over the pixels or cells an observer keeps can be made smaller for
free by keeping less: the merge filter of Section 5 step 3.3
(:func:`vsrlib.observer.estimate.merge_filter.reliable_stereo_points`) drops pixels near depth edges and
failed matches, and a stricter one would drop more. Each accuracy figure of the report is
therefore given with the fraction it was measured over, and here the whole trade-off is
drawn: the same local surfaces are filtered at a range of strictness, from no filter to
three times the default margins, and each setting is scored against the truth.

``strictness`` s scales the filter's options about its defaults
(:class:`vsrlib.observer.estimate.merge_filter.MergeFilterOptions`): margins times s, the local-cost
ratio divided by sqrt(s); s = 0 keeps every valid pixel and s = 1 is the default.

For a map the patches of a finished run are merged again in the same order; the scan
itself (which targets were chosen) is the run's, so the curve shows what the filter
keeps of the same views, not what another run would have looked at.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5 step 3.3 (merging only
   what the local surface estimate supports) and Section 6.3 (Figures 8, 10).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from vsrlib.common.validate import check_number
from vsrlib.evaluate.mapping import coverage, depth_errors, mapped_fraction
from vsrlib.evaluate.stereo import patch_errors, surface_truth
from vsrlib.observer.estimate.merge_filter import MergeFilterOptions, patch_from_local_surface, reliable_stereo_points
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["STRICTNESS_SWEEP", "MAX_STRICTNESS", "PRECISION_COLUMNS", "filter_options_at", "patch_precision_coverage",
           "map_precision_coverage", "precision_metrics"]

STRICTNESS_SWEEP = (0.0, 0.35, 0.7, 1.0, 1.5, 2.2, 3.0)
"""Strictness of the merge filter swept by default (1 = the loop's default filter)."""

MAX_STRICTNESS = 7.0
"""The strictest setting: margins 42 and 98 px with the default filter."""

MAX_MARGIN_PX = 100
"""The largest margin :class:`vsrlib.observer.estimate.merge_filter.MergeFilterOptions` accepts."""

PRECISION_COLUMNS = ("strictness", "kept_fraction", "mean_abs_rel_error", "gross_error_fraction", "coverage")
"""Columns of :func:`patch_precision_coverage` and :func:`map_precision_coverage`."""


def filter_options_at(strictness: float) -> MergeFilterOptions:
    """Options of :func:`vsrlib.observer.estimate.merge_filter.reliable_stereo_points` at a strictness.

    Parameters
    ----------
    strictness : float
        0 (no filter: every valid pixel kept) .. :data:`MAX_STRICTNESS`; 1 gives the defaults.

    Returns
    -------
    MergeFilterOptions
        ``edge_margin_px`` and ``failed_margin_px`` times ``strictness`` (rounded, at most
        :data:`MAX_MARGIN_PX`),
        ``max_local_cost_ratio`` divided by sqrt(``strictness``) (None at 0), the others
        at their defaults.
    """
    s = check_number("strictness", strictness, lo=0.0, hi=MAX_STRICTNESS)
    if s == 0:
        return MergeFilterOptions(edge_margin_px=0, failed_margin_px=0, max_local_cost_ratio=None)
    d = MergeFilterOptions()
    # the filter takes margins of at most MAX_MARGIN_PX
    return MergeFilterOptions(edge_margin_px=min(MAX_MARGIN_PX, int(round(d.edge_margin_px * s))),
                              failed_margin_px=min(MAX_MARGIN_PX, int(round(d.failed_margin_px * s))),
                              max_local_cost_ratio=d.max_local_cost_ratio / math.sqrt(s))


def _sweep(strictness) -> tuple:
    values = tuple(check_number("strictness", s, lo=0.0, hi=MAX_STRICTNESS) for s in strictness)
    if not values:
        raise ValueError("strictness must hold at least one value")
    return values


def patch_precision_coverage(local_surface, truth, *, strictness=STRICTNESS_SWEEP,
                             truth_maps: dict | None = None) -> pd.DataFrame:
    """Depth error of one local surface against the share of the image kept, per filter strictness.

    Parameters
    ----------
    local_surface : LocalSurface
    truth : VirtualHead or GroundTruth
    strictness : sequence of float
        Filter settings (:func:`filter_options_at`).
    truth_maps : dict, optional
        :func:`vsrlib.evaluate.stereo.surface_truth` of the surface.

    Returns
    -------
    pandas.DataFrame
        One row per strictness, columns :data:`PRECISION_COLUMNS`: ``kept_fraction`` of
        the image, ``mean_abs_rel_error`` and ``gross_error_fraction`` over the kept
        pixels, ``coverage`` (share of the image's pixels kept within 1 % of the truth).
    """
    tm = truth_maps if truth_maps is not None else surface_truth(local_surface, truth)
    rows = []
    for s in _sweep(strictness):
        keep, _ = reliable_stereo_points(local_surface, options=filter_options_at(s))
        e = patch_errors(dataclasses.replace(local_surface, valid=keep), truth, truth_maps=tm)
        with np.errstate(invalid="ignore", divide="ignore"):
            good = keep & (np.abs(local_surface.P_left[..., 2] - tm["depth"]) <= 0.01 * tm["depth"])
        rows.append({"strictness": s, "kept_fraction": e["valid_fraction"],
                     "mean_abs_rel_error": e["mean_abs_rel_error"],
                     "gross_error_fraction": e["gross_error_fraction"], "coverage": float(good.mean())})
    return pd.DataFrame(rows, columns=list(PRECISION_COLUMNS))


def _empty_like(template: SurfaceMap) -> SurfaceMap:
    return SurfaceMap(azimuth_range=(template.azimuth_min, template.azimuth_max),
                      elevation_range=(template.elevation_min, template.elevation_max),
                      resolution=template.resolution, relative_tolerance=template.relative_tolerance,
                      discontinuity=template.discontinuity)


def map_precision_coverage(reconstruction, truth, *, strictness=STRICTNESS_SWEEP,
                           field=FIELD_OF_INTEREST_RAD) -> pd.DataFrame:
    """A run's map merged again at each filter strictness: error against the field's share mapped.

    Parameters
    ----------
    reconstruction : Reconstruction
        A finished run (:func:`vsrlib.observer.loop.reconstruct`); its local surfaces
        are filtered and merged again in their order, into an empty map of the same grid.
    truth : VirtualHead, GroundTruth or Scene
    strictness : sequence of float
        Filter settings (:func:`filter_options_at`).
    field : (az_min, az_max, el_min, el_max), rad

    Returns
    -------
    pandas.DataFrame
        One row per strictness, columns :data:`PRECISION_COLUMNS`: ``kept_fraction`` (the
        share of the field's directions mapped, :func:`vsrlib.evaluate.mapping.mapped_fraction`),
        ``mean_abs_rel_error`` and ``gross_error_fraction`` over the map's cells in the
        field, ``coverage`` (within 1 %, :func:`vsrlib.evaluate.mapping.coverage`).
    """
    if not reconstruction.maps:
        raise ValueError("the reconstruction has no map: nothing to merge again")
    gt = getattr(truth, "truth", truth)
    rows = []
    for s in _sweep(strictness):
        m = _empty_like(reconstruction.maps[0])
        options = filter_options_at(s)
        for k, surface in enumerate(reconstruction.surfaces):
            if surface is not None:
                patch, _ = patch_from_local_surface(surface, fixation=k, options=options)
                if patch is not None:
                    m.add_patch(patch)
        e = depth_errors(m, gt, field=field) if m.n_mapped else {}
        rows.append({"strictness": s, "kept_fraction": mapped_fraction(m, gt, field=field) if m.n_mapped else 0.0,
                     "mean_abs_rel_error": e.get("mean_abs_rel_error", math.nan),
                     "gross_error_fraction": e.get("gross_error_fraction", math.nan),
                     "coverage": coverage(m, gt, field=field) if m.n_mapped else 0.0})
    return pd.DataFrame(rows, columns=list(PRECISION_COLUMNS))


def precision_metrics(table: pd.DataFrame) -> dict:
    """A precision-coverage table as ``metrics.json`` entries: ``{column: [values by strictness]}``."""
    missing = set(PRECISION_COLUMNS) - set(table.columns)
    if missing:
        raise ValueError(f"table lacks the column(s) {sorted(missing)} of a precision-coverage table")
    return {column: [float(v) for v in table[column]] for column in PRECISION_COLUMNS}
