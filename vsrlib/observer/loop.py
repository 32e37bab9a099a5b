"""The active surface-reconstruction loop (Sections 4 and 5): select, fixate, estimate, merge.

This is the paper's algorithm box (Section 5) run end to end on the head:

    Repeat until entire scene has been mapped
      1. Select target based on current global scene description
      2. Fixate
      3. Perform local surface estimation (focus grid, seeded stereo, merge)

and the run of Section 6.3 in that order:

* **Fixation 1** is the paper's start: from the initial pose (pan 0, parallel axes) the
  left camera ranges its centre point by focus, the head aims at it, the right
  camera's focus disagrees with the vergence (the barrel blocks its view: an
  occlusion *found by focus*), and the nearer point is fixated
  (:func:`vsrlib.observer.fixate.fixation.fixate` with ``'left_centre'``). The lenses return to
  17.5 mm, the vergence is reset to zero and the seeded stereo of
  :func:`vsrlib.observer.estimate.stereo.estimate_local_surface` gives the first patch, which is merged
  into the composite map (:class:`vsrlib.observer.map.surface_map.SurfaceMap`).
* **Every later fixation** starts from the map. The occlusion regions of Figure 3 are
  predicted by projecting the map onto both image planes of the last stereo pair
  (:func:`vsrlib.observer.map.surface_map.predict_occlusion`), and the target is the minimum of
  f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0) on the map's border, stepped about
  1 deg past it with an extrapolated range (:func:`vsrlib.observer.select.targets.select_target`).
  The head aims at the target at 105 mm and the *left* camera ranges its centre by
  focus; before the right camera is focused the point found is compared with the
  map (:func:`map_occlusion_check`, built on
  :func:`vsrlib.observer.map.surface_map.line_of_sight_blocked`): if the map hides it from the
  right camera (or hides its horizontal neighbourhood, half a focus-grid cell either
  side, from either camera), an occlusion *found by the map* is recorded, and the system
  "rotates again" -- the target is chosen again with that direction excluded and a
  larger step past the border (Section 6.3: "the system compares this scene location
  with its internal surface map, and detects the occlusion before focusing the right
  camera. The system rotates again to the left"). Otherwise the point the left
  camera found is fixated, the local surface estimated and merged.
* The loop ends after ``fixations`` fixations (a failed fixation is logged with its
  reason and counts as one), when the field of interest is mapped, or when no target
  remains.

Filtering the stereo output before merging
------------------------------------------
The seeded matcher is accurate inside surfaces, but at depth edges a few pixels take
the disparity of the neighbouring surface (foreground fattening) and the map would
place barrel depths on wall directions. Before merging, a pixel is dropped when it
lies within ``edge_margin_px`` (6) of a region without disparity (holes of up to
``max_hole_px``, 64 pixels, whose rim fits one plane do not count) or of a disparity jump: a
step between 4-neighbours that departs by more than ``disparity_jump_px`` (3 px) from
the median step along its line (:func:`reliable_stereo_points`). A slanted surface is
kept however steep (the table top changes by 0.9 px of disparity per row at 17.5 mm,
and its foreshortened texture leaves scattered holes and +-1 px noise), a step onto
another surface is not. The rule uses the disparity map alone. Each kept point's
confidence is the share of kept pixels in its 5 x 5 neighbourhood, so the interior of
a patch outweighs its fringes in the merge.

Keeping the scan productive
---------------------------
Four rules make the map grow outward as Section 6.3 describes ("The algorithm proceeds
in this fashion, incrementally building up the global surface map"), none tied to a
scene:

* **Unproductive fixations.** A fixation that adds fewer than ``min_new_cells`` new
  cells (or fails) shows that the border there does not extend from this viewpoint
  (e.g. the silhouette of a near object, where the range term of f would otherwise
  bring the head back again and again). Candidates within ``unproductive_radius``
  (half the view at 17.5 mm) of its border point, target and fixation point are not
  chosen again.
* **Criterion 8 of Section 4.1.2** ("choose the next fixation point so as to uncover as
  much as possible of the currently unknown part of the visual field"): candidates are
  ranked by f + k4 (1 - U), U the unmapped share of the in-field directions in the
  view at 17.5 mm about the new viewing direction
  (:func:`vsrlib.observer.select.targets.unmapped_view_fraction`; in the full-grid mode U counts the
  unknown, not hidden and not searched, directions as a share of the whole view,
  :data:`DEFAULT_UNMAPPED_PER`). The paper's three terms are logged
  unchanged (``f``, ``term_range``, ``term_current``, ``term_first``), beside
  ``unmapped_fraction``, ``term_unmapped`` and the ``score`` ranked by.
* **The step past the edge scales with the patch**: the paper's 1 deg for its narrow
  rectangle patches, half the view at 17.5 mm in the full-grid mode, whose patches span
  most of the view (:data:`DEFAULT_STEPS_RAD`).
* **A failed fixation is replaced** (``max_fixation_retries``): when Step 2 finds no
  agreement of the focus ranges at a target, the next target f ranks is fixated within
  the same fixation, as the paper's system would move on to another point.

Directions already searched
---------------------------
A target is never chosen where stereo has already searched without a reliable result
(:func:`searched_without_estimate`): the table top, seen at grazing incidence, and the
mixed focus-grid cells round the barrel stay unmatched from any nearby viewpoint, and
re-fixating them would waste fixations. Nor is a direction chosen twice (targets and
fixation points are excluded within ``exclude_radius``).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4, 4.1.2, 5 (the
   algorithm box and steps 1 to 3) and 6.3.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage

from vsrlib.observer.fixate import fixation as fixmod
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.common.head import MotorLimitError, camera2home
from vsrlib.observer.estimate.stereo import LocalSurface, estimate_local_surface
from vsrlib.observer.estimate.seed_hypotheses import local_census_costs
from vsrlib.observer.map.surface_map import (FIELD_OF_INTEREST_RAD, SurfaceMap, angles_from_points, check_field,
                          line_of_sight_blocked, patch_from_camera_points, predict_occlusion)
from vsrlib.observer.select.targets import (DEFAULT_K1_PER_M, DEFAULT_K2_PER_RAD, DEFAULT_K3_PER_RAD, DEFAULT_STEP_RAD,
                      WIDE_VIEW_HALF_WIDTH_RAD, TargetChoice, select_target)

__all__ = [
    "MODES", "DEFAULT_STEPS_RAD", "DEFAULT_UNMAPPED_PER", "DEFAULT_K4", "DEFAULT_MIN_NEW_CELLS", "DEFAULT_UNPRODUCTIVE_RADIUS_RAD",
    "LOG_COLUMNS", "OCCLUSION_COLUMNS", "MapCheck", "Reconstruction", "MERGE_FILTER_DEFAULTS",
    "merge_filter_options", "reliable_stereo_points",
    "patch_from_local_surface", "searched_without_estimate", "map_occlusion_check", "field_mapped_fraction",
    "reconstruct",
]

MODES = ("paper", "full_grid")
"""Seeding modes of the local surface estimation (see :func:`vsrlib.observer.estimate.stereo.estimate_local_surface`)."""

DEFAULT_STEPS_RAD = {"paper": DEFAULT_STEP_RAD, "full_grid": WIDE_VIEW_HALF_WIDTH_RAD}
"""Default step past the border by mode (rad): the paper's 1 deg (Section 6.3) for its
narrow rectangle patches; half the field of view at 17.5 mm (10.7 deg) in the full-grid
mode, whose patches span most of the view, so that the new view is centred on the
border and half of it is new."""

DEFAULT_UNMAPPED_PER = {"paper": "field", "full_grid": "view"}
"""Criterion 8's normalisation by mode (see :func:`vsrlib.observer.select.targets.unmapped_view_fraction`).
The full-grid mode's wide patches cover most of a view, so it counts how much of the
unknown field a view would uncover ('view'): a view hanging half below the field counts
for half, and the views tile the field's height. The paper mode keeps 'field' (its
narrow patches grow from the border whatever the view holds)."""

DEFAULT_K4 = 2.0
"""Default weight (dimensionless) of the criterion-8 term k4 (1 - U) added to f for
ranking (:func:`vsrlib.observer.select.targets.select_target`): a view with 10 % more unknown in-field
directions is worth 0.2 m of range (or 11 deg of angle from the first fixation point),
so the range term still orders near surfaces first among views of similar promise."""
DEFAULT_MIN_NEW_CELLS = 1000
"""A fixation that adds fewer new map cells than this is *unproductive* (cells of 0.1 deg:
1000 cells are 10 square degrees, about 2 % of the view at 17.5 mm; the paper mode's first
patch on the lab scene adds about 4700)."""
DEFAULT_UNPRODUCTIVE_RADIUS_RAD = WIDE_VIEW_HALF_WIDTH_RAD
"""Candidates whose new viewing direction lies within this angle of the border point,
target or fixation point of an unproductive fixation are not chosen again: half the view
at 17.5 mm (10.7 deg), the region the stereo pair of that fixation imaged about its
centre, so the next target is one that fixation could not have looked at."""

LOG_COLUMNS = (
    "fixation", "success", "reason", "target_source",
    "target_x_m", "target_y_m", "target_z_m", "target_azimuth_deg", "target_elevation_deg", "target_range_m",
    "prediction_method", "border_azimuth_deg", "border_elevation_deg", "step_deg",
    "f", "term_range", "term_current", "term_first", "unmapped_fraction", "term_unmapped", "score",
    "selections", "fixation_retries",
    "fixation_x_m", "fixation_y_m", "fixation_z_m", "fixation_azimuth_deg", "fixation_elevation_deg",
    "fixation_range_m", "pan_deg", "tilt_deg", "vergence_deg",
    "focus_range_left_m", "focus_range_right_m", "vergence_range_left_m", "vergence_range_right_m",
    "attempts", "occlusions_focus", "occlusions_map", "occlusion_detected_by",
    "cells_occluded", "cells_searched", "candidates_avoided", "candidates_line_of_sight",
    "stereo_valid_fraction", "patch_points_matched", "patch_points",
    "cells_new", "cells_merged", "cells_replaced", "cells_rejected", "unproductive", "map_cells",
    "field_mapped_fraction",
    "frames_map_check", "frames_fixation", "frames_stereo", "frames", "seconds",
)
"""Columns of :attr:`Reconstruction.log`, one row per fixation (see :func:`reconstruct`)."""

OCCLUSION_COLUMNS = (
    "fixation", "how", "blocked_side", "occluded_x_m", "occluded_y_m", "occluded_z_m", "occluded_range_m",
    "blocking_x_m", "blocking_y_m", "blocking_z_m", "blocking_range_m", "target_azimuth_deg",
    "target_elevation_deg",
)
"""Columns of :attr:`Reconstruction.occlusions`: one row per occlusion detected."""

_NAN3 = (math.nan, math.nan, math.nan)


# ----------------------------------------------------------------------------- checks
def _int_option(name: str, value, *, minimum: int, maximum: int = 10_000) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if not minimum <= int(value) <= maximum:
        raise ValueError(f"{name} must be an integer in {minimum}..{maximum}, got {value!r}")
    return int(value)


def _float_option(name: str, value, *, lo: float = 0.0, hi: float = math.inf, lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    value = float(value)
    ok = (value > lo if lo_open else value >= lo) and value <= hi and math.isfinite(value)
    if not ok:
        raise ValueError(f"{name} must be a number {'>' if lo_open else '>='} {lo} and <= {hi}, got {value!r}")
    return value


def _options(name: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise TypeError(f"{name} must be a dict of keyword options, got {type(value).__name__}")
    return dict(value)


# ------------------------------------------------------------------- stereo -> patch
def _jumps(step: np.ndarray, *, axis: int, threshold: float, span: int = 7) -> np.ndarray:
    """Disparity steps between neighbours that depart from the surface's own slope.

    ``step`` holds the differences between neighbours along ``axis``; the local slope is
    their median over ``span`` neighbours along the same axis, so a steeply slanted but
    smooth surface (the table top: about 0.9 px per row) is not an edge, while a step
    onto another surface is. NaN steps (next to a pixel without disparity) are not
    jumps: the caller treats pixels without disparity as edges anyway.
    """
    finite = np.isfinite(step)
    size = [1, 1]
    size[axis] = span
    slope = ndimage.median_filter(np.where(finite, step, 0.0), size=tuple(size), mode="nearest")
    return finite & (np.abs(np.where(finite, step, 0.0) - slope) > threshold)


FAILED_REGION_MIN_PX = 500
"""Size (pixels) from which a region searched in vain gets the wide ``failed_margin_px``."""

MERGE_FILTER_DEFAULTS = {"edge_margin_px": 6, "disparity_jump_px": 3.0, "max_hole_px": 64,
                         "failed_margin_px": 14, "max_local_cost_ratio": 0.5}
"""Default options of :func:`reliable_stereo_points`, the filter before merging."""


def merge_filter_options(**options) -> dict:
    """The options of :func:`reliable_stereo_points`, checked, defaults filled in.

    Raises
    ------
    ValueError, TypeError
        An unknown option, or a value out of range (named in the message).
    """
    unknown = sorted(set(options) - set(MERGE_FILTER_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown merge filter option(s) {unknown}; allowed: {sorted(MERGE_FILTER_DEFAULTS)}")
    out = {**MERGE_FILTER_DEFAULTS, **options}
    out["edge_margin_px"] = _int_option("edge_margin_px", out["edge_margin_px"], minimum=0, maximum=100)
    out["disparity_jump_px"] = _float_option("disparity_jump_px", out["disparity_jump_px"], lo=0.0, lo_open=True)
    out["max_hole_px"] = _int_option("max_hole_px", out["max_hole_px"], minimum=0, maximum=1_000_000)
    out["failed_margin_px"] = _int_option("failed_margin_px", out["failed_margin_px"], minimum=0, maximum=100)
    if out["max_local_cost_ratio"] is not None:
        out["max_local_cost_ratio"] = _float_option("max_local_cost_ratio", out["max_local_cost_ratio"],
                                                    lo=0.0, lo_open=True)
    return out


def _pinholes(missing: np.ndarray, disparity: np.ndarray, *, max_hole_px: int, tolerance: float) -> np.ndarray:
    """Pixels of small holes that lie inside one smooth surface, (H, W) bool.

    A hole (a 4-connected component of ``missing`` of at most ``max_hole_px`` pixels,
    off the image border) is a pinhole when the disparities round it (its 8-neighbours
    with a disparity) fit one plane ``d = a + b row + c col`` to within ``tolerance``
    px: a slanted surface with a foreshortened texture leaves many such holes. A hole
    between two surfaces (at a depth edge, say a barrel's rim over the wall behind) has
    both round it and fits no plane, so it stays an edge.
    """
    labels, n = ndimage.label(missing)
    out = np.zeros(missing.shape, bool)
    if n == 0:
        return out
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    small = sizes <= max_hole_px
    small[0] = False
    small[np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))] = False
    if not small.any():
        return out
    # each disparity pixel next to a small hole belongs to the ring of (one of) its holes
    ring_label = ndimage.grey_dilation(np.where(small[labels], labels, 0), size=(3, 3))
    ring = np.isfinite(disparity) & (ring_label > 0)
    lab = ring_label[ring]
    rows, cols = np.nonzero(ring)
    d = disparity[ring]
    count = np.bincount(lab, minlength=n + 1).astype(float)
    safe = np.maximum(count, 1.0)
    # centred coordinates per hole keep the 3 x 3 normal equations well conditioned
    r = rows - (np.bincount(lab, rows, n + 1) / safe)[lab]
    c = cols - (np.bincount(lab, cols, n + 1) / safe)[lab]

    def total(values):
        return np.bincount(lab, values, n + 1)

    A = np.stack([np.stack([count, total(r), total(c)], -1),
                  np.stack([total(r), total(r * r), total(r * c)], -1),
                  np.stack([total(c), total(r * c), total(c * c)], -1)], -2)
    b = np.stack([total(d), total(r * d), total(c * d)], -1)
    fit = (count >= 6) & small & (np.abs(np.linalg.det(A)) > 1e-6)
    coef = np.zeros((n + 1, 3))
    coef[fit] = np.linalg.solve(A[fit], b[fit][..., None])[..., 0]
    residual = np.abs(d - (coef[lab, 0] + coef[lab, 1] * r + coef[lab, 2] * c))
    worst = np.zeros(n + 1)
    np.maximum.at(worst, lab, residual)
    pinhole = fit & (worst <= tolerance)
    return pinhole[labels]


def reliable_stereo_points(local_surface: LocalSurface, *,
                           edge_margin_px: int = MERGE_FILTER_DEFAULTS["edge_margin_px"],
                           disparity_jump_px: float = MERGE_FILTER_DEFAULTS["disparity_jump_px"],
                           max_hole_px: int = MERGE_FILTER_DEFAULTS["max_hole_px"],
                           failed_margin_px: int = MERGE_FILTER_DEFAULTS["failed_margin_px"],
                           max_local_cost_ratio: float | None = MERGE_FILTER_DEFAULTS["max_local_cost_ratio"],
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Stereo pixels safe to merge, and their confidence.

    A pixel is dropped when it lies within ``edge_margin_px`` (city-block distance)
    of a region without disparity or of a disparity jump between two 4-neighbours:
    at depth edges the matcher gives a few pixels the disparity of the neighbouring
    surface. A jump is a step that departs by more than ``disparity_jump_px`` from the
    median step of the 7 neighbours along the same line, so that a smooth surface
    however slanted is kept (the table top changes by about 0.9 px per row at 17.5 mm).
    Holes of at most ``max_hole_px`` pixels whose surrounding disparities fit one plane
    (within ``disparity_jump_px``) are not regions without disparity: a foreshortened
    texture (the table top again) leaves many such pinholes, and dilating each would
    erase the surface; a hole between two surfaces fits no plane and stays an edge.
    Next to pixels the matcher searched and left without disparity the margin is the
    wider ``failed_margin_px``: that is where a surface whose true disparity lay outside
    the window meets the one matched, and the matcher's smoothness carries the matched
    surface's disparity up to a dozen pixels across the boundary (measured at the
    barrel's rim over the wall in a paper-mode patch). Last, a pixel is dropped when the
    census cost of its match, averaged over 9 x 9 pixels, exceeds
    ``max_local_cost_ratio`` times that of the disparities 9 px either side (a wrong
    surface carried over matches no better than chance). The confidence of a kept pixel
    is the share of kept pixels in its 5 x 5 neighbourhood (0..1).

    Parameters
    ----------
    local_surface : LocalSurface
        From :func:`vsrlib.observer.estimate.stereo.estimate_local_surface`.
    edge_margin_px : int, px
        0 keeps every valid pixel.
    disparity_jump_px : float, px
        Largest departure of a step between 4-neighbours from the local median step
        inside one surface.
    max_hole_px : int, px
        Largest hole (pixels, 4-connected) that may count as a pinhole inside one
        surface rather than an edge; 0 treats every pixel without disparity as an edge.
    failed_margin_px : int, px
        Margin, along the rows, round regions of at least
        :data:`FAILED_REGION_MIN_PX` pixels searched in vain.
    max_local_cost_ratio : float or None
        The local matching-cost test; None skips it.

    Returns
    -------
    keep : (H, W) bool ndarray
    confidence : (H, W) float ndarray
        0 where not kept.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3.3 (merging only what
       the local surface estimate supports).
    """
    if not isinstance(local_surface, LocalSurface):
        raise TypeError(f"local_surface must be a vsrlib.observer.estimate.stereo.LocalSurface, got {type(local_surface).__name__}")
    options = merge_filter_options(edge_margin_px=edge_margin_px, disparity_jump_px=disparity_jump_px,
                                   max_hole_px=max_hole_px, failed_margin_px=failed_margin_px,
                                   max_local_cost_ratio=max_local_cost_ratio)
    edge_margin_px, disparity_jump_px = options["edge_margin_px"], options["disparity_jump_px"]
    max_hole_px, failed_margin_px = options["max_hole_px"], options["failed_margin_px"]
    max_local_cost_ratio = options["max_local_cost_ratio"]
    valid = np.asarray(local_surface.valid, bool) & np.all(np.isfinite(local_surface.P_left), axis=2)
    if edge_margin_px == 0:
        keep = valid.copy()
    else:
        disparity = np.where(valid, np.asarray(local_surface.disparity, float), np.nan)
        edge = ~valid
        if max_hole_px > 0:
            edge &= ~_pinholes(edge, disparity, max_hole_px=max_hole_px, tolerance=disparity_jump_px)
        match = local_surface.match
        searched = (np.asarray(match.searched_min) >= 0 if match is not None
                    else np.isfinite(np.asarray(local_surface.prior, float)))
        failed = edge & searched
        if failed.any():
            # only wide failures: a surface whose disparity lay outside the window, not a
            # textureless patch or a cluster of pinholes
            labels, n = ndimage.label(failed)
            failed &= (np.bincount(labels.ravel(), minlength=n + 1) >= FAILED_REGION_MIN_PX)[labels] & (labels > 0)
        jump_rows = _jumps(np.diff(disparity, axis=0), axis=0, threshold=disparity_jump_px)
        jump_cols = _jumps(np.diff(disparity, axis=1), axis=1, threshold=disparity_jump_px)
        edge[:-1] |= jump_rows
        edge[1:] |= jump_rows
        edge[:, :-1] |= jump_cols
        edge[:, 1:] |= jump_cols
        near_edge = ndimage.binary_dilation(edge, iterations=edge_margin_px)
        if failed_margin_px > edge_margin_px and failed.any():
            # along the epipolar lines only: the matcher's disparities spread along them
            near_edge |= ndimage.binary_dilation(failed, structure=np.ones((1, 3), bool),
                                                 iterations=failed_margin_px)
        keep = valid & ~near_edge
    if max_local_cost_ratio is not None and keep.any():
        disparity = np.where(keep, np.asarray(local_surface.disparity, float), np.nan)
        cost, above, below = local_census_costs(local_surface.left, local_surface.right,
                                                (disparity, disparity + 9.0, disparity - 9.0), box=9)
        chance = 0.5 * (above + below)
        with np.errstate(invalid="ignore"):
            # where a shifted match falls off the image (inf) the test has no chance level: keep
            keep &= ~(np.isfinite(chance) & (cost > max_local_cost_ratio * chance))
    confidence = ndimage.uniform_filter(keep.astype(float), size=5, mode="constant")
    confidence = np.where(keep, np.clip(confidence, 0.0, 1.0), 0.0)
    return keep, confidence


def patch_from_local_surface(local_surface: LocalSurface, *, fixation: int, **filter_options):
    """A home-frame :class:`~vsrlib.observer.map.surface_map.SurfacePatch` from a local surface.

    The reliable pixels (:func:`reliable_stereo_points`) of the left-camera point
    image are moved to the home frame by the pose the pair was grabbed at (rigid
    transform only, Section 5 step 3).

    Parameters
    ----------
    local_surface : LocalSurface
    fixation : int
        The fixation number recorded as the points' provenance.
    **filter_options
        Options of :func:`reliable_stereo_points` (default :data:`MERGE_FILTER_DEFAULTS`).

    Returns
    -------
    patch : SurfacePatch or None
        None when no pixel is left.
    n_kept : int
        Points in the patch.
    """
    keep, confidence = reliable_stereo_points(local_surface, **filter_options)
    if not keep.any():
        return None, 0
    patch = _patch(local_surface, confidence, fixation=fixation)
    return patch, len(patch)


def _patch(local_surface: LocalSurface, confidence: np.ndarray, *, fixation: int):
    state = local_surface.state
    return patch_from_camera_points(local_surface.P_left, confidence, local_surface.left_cam2home,
                                    camera2home(state, "right"), zoom_m=state.zoom, fixation=fixation,
                                    cue="stereo")


def searched_without_estimate(local_surface: LocalSurface, keep: np.ndarray, surface_map: SurfaceMap, *,
                              half_width: int = 6, subsample: int = 2) -> np.ndarray:
    """Map cells that stereo searched in this pair and left without a reliable point.

    A left-image pixel was *searched* when it had an initial disparity (a seed) and
    its whole search window lies inside the right image. Where such a pixel is not
    kept (:func:`reliable_stereo_points`), its direction, cast at the seed depth from
    the left camera into the home frame, is marked. Looking there again from nearly
    the same place would search the same windows, so :func:`reconstruct` does not
    choose targets there while they stay unmapped (in the paper's rectangle mode only
    the rectangle was searched; in the full-grid mode every confident cell).

    Parameters
    ----------
    local_surface : LocalSurface
    keep : (H, W) bool ndarray
        The pixels merged into the map.
    surface_map : SurfaceMap
        Gives the direction grid.
    half_width : int, px
        The matcher's search half-width.
    subsample : int
        Every ``subsample``-th pixel in each direction is cast (cells are 2.4 px at
        17.5 mm, so 2 leaves no holes).

    Returns
    -------
    searched : (n_el, n_az) bool ndarray
    """
    from vsrlib.common.optics import focal_length_px, pixel_directions
    from vsrlib.common.transforms import transform_points

    prior = np.asarray(local_surface.prior, float)[::subsample, ::subsample]
    keep = np.asarray(keep, bool)[::subsample, ::subsample]
    rows = np.arange(0, local_surface.prior.shape[0], subsample)[:, None]
    cols = np.arange(0, local_surface.prior.shape[1], subsample)[None, :]
    with np.errstate(invalid="ignore"):
        searched = np.isfinite(prior) & (prior > 0) & (cols - prior - half_width >= 0) & ~keep
    out = np.zeros(surface_map.shape, bool)
    if not searched.any():
        return out
    r, c = np.nonzero(searched)
    zoom = local_surface.state.zoom
    depth = focal_length_px(zoom) * fixmod.BASELINE_M / prior[r, c]
    P_left = pixel_directions(zoom, rows[r, 0], cols[0, c]) * depth[:, None]
    az, el, _ = angles_from_points(transform_points(local_surface.left_cam2home, P_left))
    rr, cc, inside = surface_map.cell_index(az, el)
    out[rr[inside], cc[inside]] = True
    return out


# ------------------------------------------------------------ the map check of 6.3
@dataclass
class MapCheck:
    """Outcome of :func:`map_occlusion_check` for one target.

    Attributes
    ----------
    target_home : (3,) float ndarray, m
        The target aimed at.
    seen_point_home : (3,) float ndarray or None, m
        The point on the left camera's optical axis at its focus range; None when
        focus found no peak.
    left_range_m : float, m
        The left camera's focus range (NaN without a peak).
    blocked : bool
        Whether the map hides the seen point, or the region about it, from a camera.
    blocked_side : str
        'right' or 'left' (the first camera found blocked), '' when not blocked.
    occluded_point_home : (3,) float ndarray or None, m
        The (sample) point found hidden.
    blocking_point_home : (3,) float ndarray or None, m
        The nearest map point on the blocked camera's line of sight to it.
    state : HeadState
        Head state of the check (aimed at the target, full zoom).
    frames : int
        Frames grabbed (the left camera's focus search).
    """

    target_home: np.ndarray
    seen_point_home: np.ndarray | None
    left_range_m: float
    blocked: bool
    blocked_side: str
    occluded_point_home: np.ndarray | None
    blocking_point_home: np.ndarray | None
    state: object
    frames: int


def _nearest_occluder(cloud: np.ndarray, viewpoint: np.ndarray, point: np.ndarray, radius: float,
                      depth_margin: float) -> np.ndarray | None:
    """Nearest map point within ``radius`` of the sight line viewpoint -> point, nearer than it."""
    M = cloud - viewpoint
    dist = np.linalg.norm(M, axis=1)
    w = point - viewpoint
    d_point = float(np.linalg.norm(w))
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = (M @ (w / d_point)) / dist
    near = (cos >= math.cos(radius)) & (dist < d_point * (1.0 - depth_margin))
    if not near.any():
        return None
    idx = np.flatnonzero(near)
    return cloud[idx[np.argmin(dist[idx])]].copy()


def _region_samples(left_cam2home: np.ndarray, range_m: float, clearance: float, samples: int) -> np.ndarray:
    """Points at ``range_m`` from the left optic point, on rays turned about the camera's
    vertical axis by -clearance..clearance (the horizontal neighbourhood of the centre)."""
    from vsrlib.common.transforms import rotation_y

    angles = np.linspace(-clearance, clearance, samples) if samples > 1 and clearance > 0 else np.zeros(1)
    o, R = left_cam2home[:3, 3], left_cam2home[:3, :3]
    rays = np.stack([R @ rotation_y(a) @ np.array([0.0, 0.0, 1.0]) for a in angles])
    return o + range_m * rays, angles


def map_occlusion_check(device, calibration: LensCalibration, surface_map: SurfaceMap, target_home, *,
                        clearance: float = math.radians(1.1), samples: int = 5,
                        zoom_m: float = fixmod.FIXATION_ZOOM_M, f_number: float = fixmod.FIXATION_F_NUMBER,
                        focus_options: dict | None = None) -> MapCheck:
    """Aim at a target, range the left image centre by focus, and ask the map (Section 6.3).

    The head is aimed at the target with symmetric vergence
    (:func:`vsrlib.observer.fixate.fixation.aim_at`), both lenses zoomed to ``zoom_m`` at
    ``f_number``; the left camera finds the range along its optical axis by focus
    (:func:`vsrlib.observer.fixate.fixation.initial_target_from_left_centre`). The point found is
    compared with the composite map before the right camera is focused: if the map
    holds surface on the right camera's line of sight to it, nearer than the point
    (:func:`vsrlib.observer.map.surface_map.line_of_sight_blocked`), the right camera cannot see
    it. The same test is made for ``samples`` points at the same range on rays turned
    horizontally by up to ``clearance`` either side of the left optical axis (for both
    cameras): the local surface is estimated about the fixation point (a focus-grid
    cell at 17.5 mm is 2.2 deg wide), so a fixation point just beside an occluding
    edge would give a patch mostly in the occluded region.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
        Covers ``zoom_m``.
    surface_map : SurfaceMap
    target_home : (3,) array_like, m
    clearance : float, rad
        Half-width of the neighbourhood checked (0 checks the seen point only).
    samples : int
        Points across the neighbourhood (odd numbers include the centre).
    zoom_m, f_number : float
        Lens settings of the check (the fixation's, 105 mm f/2.8 by default).
    focus_options : dict, optional
        Passed to :func:`vsrlib.observer.cues.focus.search_focus`.

    Returns
    -------
    MapCheck

    Raises
    ------
    MotorLimitError
        The target is outside the travel limits (nothing moves).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 5 (step 1) and 6.3 ("the
       system compares this scene location with its internal surface map, and detects
       the occlusion before focusing the right camera").
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    clearance = _float_option("clearance", clearance, hi=math.radians(10.0))
    samples = _int_option("samples", samples, minimum=1, maximum=101)
    target = np.asarray(target_home, float)
    aim = fixmod.aim_at(target)
    frames0 = device.frames_grabbed
    device.move(**aim.command())
    seen, estimate = fixmod.initial_target_from_left_centre(device, calibration, zoom_m=zoom_m, f_number=f_number,
                                                           focus_options=focus_options)
    state = device.state
    blocked, side, occluded, blocker = False, "", None, None
    if seen is not None and surface_map.n_mapped:
        cams = {"right": camera2home(state, "right"), "left": camera2home(state, "left")}
        range_m = float(np.linalg.norm(seen - cams["left"][:3, 3]))
        points, angles = _region_samples(cams["left"], range_m, clearance, samples)
        points[np.argmin(np.abs(angles))] = seen
        for name in ("right", "left"):
            test = points if name == "right" else points[np.abs(angles) > 0]
            if not len(test):
                continue
            hidden = np.atleast_1d(line_of_sight_blocked(surface_map, test, cams[name]))
            if hidden.any():
                # report the hidden sample nearest the centre
                order = np.argsort(np.abs(angles if name == "right" else angles[np.abs(angles) > 0]))
                first = next(i for i in order if hidden[i])
                blocked, side, occluded = True, name, test[first].copy()
                blocker = _nearest_occluder(surface_map.to_point_cloud(), cams[name][:3, 3], occluded,
                                            surface_map.resolution, 0.05)
                break
    return MapCheck(target_home=target, seen_point_home=seen, left_range_m=float(estimate.range_m),
                    blocked=blocked, blocked_side=side, occluded_point_home=occluded, blocking_point_home=blocker,
                    state=state, frames=device.frames_grabbed - frames0)


def field_mapped_fraction(surface_map: SurfaceMap, field=FIELD_OF_INTEREST_RAD) -> float:
    """Share of the map's cells inside ``field`` that hold an estimate (the observer's view).

    Cells are counted by their centres; holes smaller than the border's
    ``min_hole_cells`` count as unmapped here.
    """
    az0, az1, el0, el1 = check_field(field)
    az = surface_map.azimuths
    el = surface_map.elevations
    cols = (az >= az0) & (az <= az1)
    rows = (el >= el0) & (el <= el1)
    if not cols.any() or not rows.any():
        return 0.0
    return float(surface_map.mapped[np.ix_(rows, cols)].mean())


# ----------------------------------------------------------------------------- result
@dataclass
class Reconstruction:
    """The outcome of :func:`reconstruct`.

    Attributes
    ----------
    maps : list of SurfaceMap
        The composite map after every fixation (independent copies, one per log row).
    log : pandas.DataFrame
        One row per fixation, columns :data:`LOG_COLUMNS`: the target and the three
        terms of f (``term_range`` = k1 R(P), ``term_current`` = k2 A(P, Pi),
        ``term_first`` = k3 A(P, P0)); the fixation point and head state; the focus
        and vergence ranges of the settled attempt; occlusions detected by focus
        (inside :func:`vsrlib.observer.fixate.fixation.fixate`) and by the map (before the right
        camera was focused), ``occlusion_detected_by`` summarising how; the
        candidates :func:`vsrlib.observer.select.targets.select_target` dropped as occluded
        (Figure 3) or hidden (line of sight); the stereo patch's size (pixels matched,
        points kept) and merge counts; frames and seconds.
    occlusions : pandas.DataFrame
        Every occlusion detected, columns :data:`OCCLUSION_COLUMNS` (``how`` is
        'focus' or 'map').
    records : list of FixationRecord
        The fixation record of each log row.
    surfaces : list of LocalSurface or None
        The local surface of each row (None for a failed fixation).
    predictions : list of OcclusionPrediction or None
        The Figure 3 prediction used to select each row's target (None for the first).
    prediction_rows : list of int or None
        For each prediction, the log row (0-based) whose stereo pair's pose it used;
        the map projected is that of the row before.
    choices : list of TargetChoice or None
        The selection that produced each row's target (None for the first).
    map_checks : list of list of MapCheck
        The map checks made before each row's fixation.
    first_fixation_home : (3,) float ndarray or None, m
        P0.
    stop_reason : str
    parameters : dict
    """

    maps: list
    log: pd.DataFrame
    occlusions: pd.DataFrame
    records: list
    surfaces: list
    predictions: list
    choices: list
    map_checks: list
    first_fixation_home: np.ndarray | None
    stop_reason: str
    parameters: dict = field(default_factory=dict)
    prediction_rows: list = field(default_factory=list)

    @property
    def map(self) -> SurfaceMap | None:
        """The final composite map (None when nothing was fixated)."""
        return self.maps[-1] if self.maps else None

    @property
    def n_fixations(self) -> int:
        return len(self.log)

    @property
    def occlusion_predicted_from_map(self) -> bool:
        """Whether an occlusion was detected from the map before a camera was focused."""
        return bool(len(self.occlusions) and (self.occlusions["how"] == "map").any())

    def occlusion_view(self, row: int = 0, *, map_index: int = -1) -> dict:
        """Project a map onto the image planes of one row's stereo pair (Figure 3).

        Parameters
        ----------
        row : int
            Log row (0-based) whose stereo pair gives the two camera poses and images;
            default the first fixation (pan near 0, the view of the paper's Figure 5).
        map_index : int
            Which map to project (default the final one).

        Returns
        -------
        dict
            ``prediction`` (OcclusionPrediction), ``surface_map``, ``left_cam2home``,
            ``right_cam2home``, ``left_image``, ``right_image``.
        """
        if not self.maps:
            raise ValueError("the reconstruction has no map")
        surface = self.surfaces[row] if -len(self.surfaces) <= row < len(self.surfaces) else None
        if surface is None:
            raise ValueError(f"log row {row} has no stereo pair (a failed fixation or out of range)")
        m = self.maps[map_index]
        right = camera2home(surface.state, "right")
        prediction = predict_occlusion(m, surface.left_cam2home, right, surface.state.zoom)
        return {"prediction": prediction, "surface_map": m, "left_cam2home": surface.left_cam2home,
                "right_cam2home": right, "left_image": surface.left, "right_image": surface.right}

    def fixation_points(self) -> np.ndarray:
        """(n, 3) fixation points (home, m), NaN rows for failed fixations."""
        return self.log[["fixation_x_m", "fixation_y_m", "fixation_z_m"]].to_numpy(float)

    def save(self, out_dir, *, per_fixation_maps: bool = True, ply: bool = True) -> dict:
        """Write the map (``surface_map.npz`` and, with ``ply``, ``surface_map.ply``),
        the logs (``fixation_log.csv`` without the ``seconds`` column, so that the same
        run gives the same bytes; ``occlusion_log.csv``), the seconds per fixation
        (``timings.csv``) and, with ``per_fixation_maps``, ``map_after_fixation_<k>.npz``
        into ``out_dir``.

        Returns
        -------
        dict
            Name -> path of every file written.
        """
        from vsrlib.common.files import atomic_write_text

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        written = {}
        if self.map is not None:
            written["surface_map.npz"] = self.map.save(out / "surface_map.npz")
            if ply:
                written["surface_map.ply"] = self.map.write_ply(out / "surface_map.ply")
            if per_fixation_maps:
                for k, m in enumerate(self.maps, start=1):
                    name = f"map_after_fixation_{k}.npz"
                    written[name] = m.save(out / name)
        tables = (("fixation_log.csv", self.log.drop(columns="seconds")), ("occlusion_log.csv", self.occlusions),
                  ("timings.csv", self.log[["fixation", "seconds"]]))
        for name, frame in tables:
            atomic_write_text(out / name, frame.to_csv(index=False, float_format="%.6g"))
            written[name] = out / name
        return written


# ------------------------------------------------------------------------------ loop
def _empty_row(k: int) -> dict:
    row = dict.fromkeys(LOG_COLUMNS, math.nan)
    row.update(fixation=k, success=False, reason="", target_source="", prediction_method="",
               occlusion_detected_by="", attempts=0, occlusions_focus=0, occlusions_map=0, selections=0,
               fixation_retries=0,
               cells_occluded=0, cells_searched=0, candidates_avoided=0, candidates_line_of_sight=0,
               patch_points_matched=0, patch_points=0,
               cells_new=0, cells_merged=0, cells_replaced=0, cells_rejected=0, unproductive=False, map_cells=0,
               frames_map_check=0, frames_fixation=0, frames_stereo=0, frames=0)
    return row


def _direction_deg(P) -> tuple[float, float, float]:
    az, el, r = angles_from_points(np.asarray(P, float))
    return math.degrees(float(az)), math.degrees(float(el)), float(r)


def _occlusion_row(k: int, how: str, side: str, occluded, blocking, target) -> dict:
    occ = np.asarray(occluded, float) if occluded is not None else np.array(_NAN3)
    blk = np.asarray(blocking, float) if blocking is not None else np.array(_NAN3)
    t_az, t_el, _ = _direction_deg(target) if target is not None else (math.nan, math.nan, math.nan)
    return {"fixation": k, "how": how, "blocked_side": side, "occluded_x_m": occ[0], "occluded_y_m": occ[1],
            "occluded_z_m": occ[2], "occluded_range_m": float(np.linalg.norm(occ)),
            "blocking_x_m": blk[0], "blocking_y_m": blk[1], "blocking_z_m": blk[2],
            "blocking_range_m": float(np.linalg.norm(blk)), "target_azimuth_deg": t_az,
            "target_elevation_deg": t_el}


def _fill_choice(row: dict, choice: TargetChoice, step: float, selections: int) -> None:
    row.update(target_source="border", prediction_method=choice.prediction_method,
               border_azimuth_deg=math.degrees(choice.border_azimuth),
               border_elevation_deg=math.degrees(choice.border_elevation), step_deg=math.degrees(step),
               f=choice.f, term_range=choice.terms[0], term_current=choice.terms[1], term_first=choice.terms[2],
               unmapped_fraction=choice.unmapped_fraction, term_unmapped=choice.term_unmapped, score=choice.score,
               selections=selections, candidates_avoided=int(choice.skipped.get("occluded", 0)),
               candidates_line_of_sight=int(choice.skipped.get("line_of_sight", 0)))


def _fill_target(row: dict, target) -> None:
    if target is None:
        return
    P = np.asarray(target, float)
    az, el, r = _direction_deg(P)
    row.update(target_x_m=P[0], target_y_m=P[1], target_z_m=P[2], target_azimuth_deg=az,
               target_elevation_deg=el, target_range_m=r)


def _fill_record(row: dict, record) -> None:
    row.update(success=bool(record.success), reason=record.reason, attempts=len(record.attempts),
               occlusions_focus=len(record.occlusions), frames_fixation=int(record.frames))
    if record.attempts:
        a = record.attempts[-1]
        row.update(focus_range_left_m=a.focus_range_left, focus_range_right_m=a.focus_range_right,
                   vergence_range_left_m=a.vergence_range_left, vergence_range_right_m=a.vergence_range_right)
    if record.fixation_point_home is not None:
        F = np.asarray(record.fixation_point_home, float)
        az, el, r = _direction_deg(F)
        row.update(fixation_x_m=F[0], fixation_y_m=F[1], fixation_z_m=F[2], fixation_azimuth_deg=az,
                   fixation_elevation_deg=el, fixation_range_m=r)
    state = record.fixated_state
    if state is not None:
        row.update(pan_deg=math.degrees(state.pan), tilt_deg=math.degrees(state.tilt),
                   vergence_deg=math.degrees(state.vergence_left))


def reconstruct(device, calibration: LensCalibration, *, fixations: int = 6, mode: str = "paper",
                field=FIELD_OF_INTEREST_RAD, k1: float = DEFAULT_K1_PER_M, k2: float = DEFAULT_K2_PER_RAD,
                k3: float = DEFAULT_K3_PER_RAD, step: float | None = None, start="left_centre",
                surface_map: SurfaceMap | None = None, max_map_retries: int = 4, max_fixation_retries: int = 2,
                exclude_radius: float = math.radians(0.75), clearance: float = math.radians(1.1),
                complete_fraction: float = 0.98, k4: float = DEFAULT_K4,
                min_new_cells: int = DEFAULT_MIN_NEW_CELLS,
                unproductive_radius: float = DEFAULT_UNPRODUCTIVE_RADIUS_RAD,
                edge_margin_px: int = MERGE_FILTER_DEFAULTS["edge_margin_px"],
                disparity_jump_px: float = MERGE_FILTER_DEFAULTS["disparity_jump_px"],
                max_hole_px: int = MERGE_FILTER_DEFAULTS["max_hole_px"],
                failed_margin_px: int = MERGE_FILTER_DEFAULTS["failed_margin_px"],
                max_local_cost_ratio: float | None = MERGE_FILTER_DEFAULTS["max_local_cost_ratio"],
                fixation_options: dict | None = None,
                stereo_options: dict | None = None, unmapped_per: str | None = None,
                progress: bool = True) -> Reconstruction:
    """Run the surface-reconstruction algorithm of Section 5 on a head.

    Parameters
    ----------
    device : HeadDevice
        The observer's head (``move``, ``grab``, ``grab_pair``, ``state``,
        ``frames_grabbed``, ``sensor_px``).
    calibration : LensCalibration
        Focus calibration covering 105 mm and 17.5 mm (Section 6.1).
    fixations : int
        Number of fixations to perform (>= 1); a failed one counts and is logged.
    mode : {'paper', 'full_grid'}
        Seeds for stereo: the paper's largest same-depth rectangle round the fixation
        cell, or every confident focus-grid cell (an extension).
    field : (az_min, az_max, el_min, el_max), rad
        Field of interest: targets are chosen inside it and the loop ends when it is
        mapped (default :data:`vsrlib.observer.map.surface_map.FIELD_OF_INTEREST_RAD`,
        -30..30 deg by -10..10 deg).
    k1 : float, 1/m
        Weight of the range R(P) of a border point in f (Section 4.1.2).
    k2, k3 : float, 1/rad
        Weights of the angles A(P, Pi) from the current and A(P, P0) from the first
        fixation point.
    step : float or None, rad
        How far past the border the new viewing direction lies; None takes the
        mode's default (:data:`DEFAULT_STEPS_RAD`: the paper's 1 deg, Section 6.3, or
        half the view at 17.5 mm in the full-grid mode).
    start : 'left_centre' or (3,) array_like (m)
        The first target: the paper's start (the left image centre, located by
        focus) or a point.
    surface_map : SurfaceMap, optional
        A map to extend (it is copied); default an empty
        :class:`~vsrlib.observer.map.surface_map.SurfaceMap` (azimuth +-45 deg, elevation +-25 deg,
        0.1 deg cells).
    max_map_retries : int
        How many times a target the map shows hidden from the right camera is
        replaced (each retry excludes the hidden direction and steps one ``step``
        further past the border) before the fixation is given up.
    max_fixation_retries : int
        How many times a fixation that fails (Step 2: no focus range agreement, a target
        past the travel limits) is replaced by the next target f(P) ranks, within the
        same fixation, before it is logged as failed. The first fixation is not retried.
    exclude_radius : float, rad
        Targets within this angle of a direction tried before (a target or a fixation
        point, or a target the map showed hidden) are not chosen again.
    clearance : float, rad
        Half-width of the neighbourhood of the left camera's point that must be
        visible to both cameras according to the map (:func:`map_occlusion_check`);
        default 1.1 deg, half a focus-grid cell at 17.5 mm.
    complete_fraction : float
        The field counts as mapped when this share of its cells holds an estimate.
    k4 : float, dimensionless
        Weight of criterion 8 of Section 4.1.2 ("uncover as much as possible of the
        currently unknown part of the visual field"): candidates are ranked by
        f + k4 (1 - U), U the unmapped share of the in-field directions in the view at
        17.5 mm about the new viewing direction. 0 ranks by f alone.
    min_new_cells : int
        A fixation adding fewer new map cells than this (or failing) is unproductive:
        the border there does not extend, and candidates within ``unproductive_radius``
        of its border point and target are not chosen again, so the scan moves on.
        0 turns this off.
    unproductive_radius : float, rad
        Default :data:`DEFAULT_UNPRODUCTIVE_RADIUS_RAD` (half the view at 17.5 mm).
    edge_margin_px, disparity_jump_px, max_hole_px, failed_margin_px, max_local_cost_ratio :
        Filtering of the stereo output before merging, see
        :func:`reliable_stereo_points`.
    fixation_options : dict, optional
        Passed to :func:`vsrlib.observer.fixate.fixation.fixate` (e.g. ``focus_options``).
    stereo_options : dict, optional
        Passed to :func:`vsrlib.observer.estimate.stereo.estimate_local_surface` (e.g. ``half_width``);
        ``right_grid`` defaults to False here: no step of the loop reads the right
        image's focus grid, and it costs 11 full frames per fixation.
    unmapped_per : {'field', 'view'}, optional
        Normalisation of criterion 8's unmapped share U (see
        :func:`vsrlib.observer.select.targets.unmapped_view_fraction`); default :data:`DEFAULT_UNMAPPED_PER`
        for the mode ('field').
    progress : bool
        Show a tqdm progress bar (on stderr).

    Returns
    -------
    Reconstruction
        Maps after every fixation, the per-fixation log, the occlusions.

    Raises
    ------
    ValueError, TypeError
        Bad options (named in the message).

    Notes
    -----
    The run is deterministic: the same device seed and parameters give the same maps
    and log (the ``seconds`` column aside). The first fixation failing ends the run
    (there is no map to choose a target from).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4, 5 (the algorithm box) and
       6.3.
    """
    from tqdm import tqdm

    fixations = _int_option("fixations", fixations, minimum=1, maximum=1000)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    bounds = check_field(field)
    for name, value in (("k1", k1), ("k2", k2), ("k3", k3)):
        _float_option(name, value)
    if k1 == k2 == k3 == 0:
        raise ValueError("k1, k2 and k3 are all zero: f(P) would not rank the candidates")
    if step is None:
        step = DEFAULT_STEPS_RAD[mode]
    step = _float_option("step", step, lo=0.0, lo_open=True, hi=math.radians(20.0))
    k4 = _float_option("k4", k4)
    if unmapped_per is None:
        unmapped_per = DEFAULT_UNMAPPED_PER[mode]
    if unmapped_per not in ("field", "view"):
        raise ValueError(f"unmapped_per must be 'field' or 'view', got {unmapped_per!r}")
    min_new_cells = _int_option("min_new_cells", min_new_cells, minimum=0, maximum=10_000_000)
    unproductive_radius = _float_option("unproductive_radius", unproductive_radius, hi=math.radians(45.0))
    max_map_retries = _int_option("max_map_retries", max_map_retries, minimum=0, maximum=50)
    max_fixation_retries = _int_option("max_fixation_retries", max_fixation_retries, minimum=0, maximum=20)
    exclude_radius = _float_option("exclude_radius", exclude_radius, hi=math.radians(20.0))
    clearance = _float_option("clearance", clearance, hi=math.radians(10.0))
    complete_fraction = _float_option("complete_fraction", complete_fraction, lo=0.0, lo_open=True, hi=1.0)
    merge_filter = merge_filter_options(edge_margin_px=edge_margin_px, disparity_jump_px=disparity_jump_px,
                                        max_hole_px=max_hole_px, failed_margin_px=failed_margin_px,
                                        max_local_cost_ratio=max_local_cost_ratio)
    fixation_options = _options("fixation_options", fixation_options)
    stereo_options = _options("stereo_options", stereo_options)
    for key in ("fixation_point_home", "mode"):
        if key in stereo_options:
            raise ValueError(f"stereo_options must not set {key!r}: reconstruct sets it")
    # no step of the loop reads the right image's focus grid (the paper derives it, Section
    # 6.3, but its rules use the left one), and it costs a sweep of full frames per fixation
    stereo_options = {"right_grid": False, **stereo_options}
    if not isinstance(calibration, LensCalibration):
        raise TypeError(f"calibration must be a vsrlib.observer.cues.calibration.LensCalibration, got {type(calibration).__name__}")
    if isinstance(start, str):
        if start != "left_centre":
            raise ValueError(f"start must be 'left_centre' or a 3-D point (m), got {start!r}")
    else:
        try:
            start = np.asarray(start, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"start must be 'left_centre' or a 3-D point (m), got {start!r}") from None
        if start.shape != (3,) or not np.all(np.isfinite(start)):
            raise ValueError(f"start must be 'left_centre' or a finite 3-D point (x, y, z) in m, got {start!r}")
    if surface_map is None:
        current_map = SurfaceMap()
    elif isinstance(surface_map, SurfaceMap):
        current_map = surface_map.copy()
    else:
        raise TypeError(f"surface_map must be a SurfaceMap or None, got {type(surface_map).__name__}")
    focus_options = fixation_options.get("focus_options")

    parameters = {"fixations": fixations, "mode": mode, "field_rad": list(bounds), "k1_per_m": float(k1),
                  "k2_per_rad": float(k2), "k3_per_rad": float(k3), "step_rad": step,
                  "start": start if isinstance(start, str) else np.asarray(start).tolist(),
                  "max_map_retries": max_map_retries, "max_fixation_retries": max_fixation_retries,
                  "exclude_radius_rad": exclude_radius,
                  "clearance_rad": clearance, "complete_fraction": complete_fraction, "k4": float(k4),
                  "min_new_cells": min_new_cells, "unproductive_radius_rad": unproductive_radius,
                  **merge_filter,
                  "fixation_options": fixation_options, "stereo_options": stereo_options,
                  "unmapped_per": unmapped_per}
    half_width = stereo_options.get("half_width", 6)
    run = Reconstruction(maps=[], log=pd.DataFrame(columns=list(LOG_COLUMNS)),
                         occlusions=pd.DataFrame(columns=list(OCCLUSION_COLUMNS)), records=[], surfaces=[],
                         predictions=[], choices=[], map_checks=[], first_fixation_home=None,
                         stop_reason=f"{fixations} fixation(s) done", parameters=parameters)
    rows, occlusion_rows = [], []
    # every stereo pair and its focus grids use the aperture the head started with (fixation
    # and the map check stop down to f/2.8 at 105 mm and leave the aperture there)
    stereo_f_number = device.state.f_number
    current = None                        # Pi, the current fixation point
    excluded: list = []                   # directions tried once (targets and fixation points)
    excluded_radii: list = []             # their exclusion radii (wider round unproductive fixations)
    searched = np.zeros(current_map.shape, bool)
    last_pair = None                      # (row, left_cam2home, right_cam2home, zoom) of the last stereo pair

    bar = tqdm(total=fixations, desc=f"reconstruct ({mode})", unit="fixation", disable=not progress,
               file=sys.stderr, leave=True)
    try:
        for k in range(1, fixations + 1):
            t0 = time.perf_counter()
            frames0 = device.frames_grabbed
            row = _empty_row(k)
            stop = False
            row_checks: list = []
            for fixation_try in range(1 + (max_fixation_retries if k > 1 else 0)):
                prediction = choice = None
                target = None
                if k == 1:
                    target = start
                    row["target_source"] = "left_centre" if isinstance(start, str) else "given"
                else:
                    if field_mapped_fraction(current_map, bounds) >= complete_fraction:
                        run.stop_reason = f"the field of interest is mapped ({complete_fraction:.0%} of its cells)"
                        stop = True
                        break
                    # Step 1: the occlusion regions of Figure 3, seen from the last stereo pair, and the
                    # directions stereo searched in vain are not chosen; then the minimum of f(P)
                    if last_pair is not None:
                        prediction = predict_occlusion(current_map, *last_pair[1:])
                    avoid = searched & ~current_map.mapped
                    row["cells_searched"] = int(np.count_nonzero(avoid))
                    if prediction is not None:
                        row["cells_occluded"] = int(np.count_nonzero(prediction.occluded))
                        avoid |= prediction.occluded
                    this_step = step
                    for selection in range(1, max_map_retries + 2):
                        choice = select_target(current_map, current, run.first_fixation_home, k1=k1, k2=k2, k3=k3,
                                               step=this_step, field=bounds, occlusion=avoid,
                                               exclude_home=np.array(excluded) if excluded else None,
                                               exclude_radius=np.array(excluded_radii) if excluded else exclude_radius,
                                               k4=k4, unmapped_per=unmapped_per)
                        if not choice:
                            break
                        _fill_choice(row, choice, this_step, selection)
                        _fill_target(row, choice.target_home)
                        try:
                            check = map_occlusion_check(device, calibration, current_map, choice.target_home,
                                                        clearance=clearance, focus_options=focus_options)
                        except MotorLimitError:
                            excluded.append(np.asarray(choice.target_home, float))
                            excluded_radii.append(exclude_radius)
                            continue
                        row_checks.append(check)
                        row["frames_map_check"] += check.frames
                        if not check.blocked:
                            # fixate the surface the left camera found there (its focus range)
                            target = check.seen_point_home if check.seen_point_home is not None else choice.target_home
                            break
                        # Section 6.3: the map shows the point hidden before the right camera is
                        # focused; exclude it and rotate further past the edge
                        row["occlusions_map"] += 1
                        occlusion_rows.append(_occlusion_row(k, "map", check.blocked_side, check.occluded_point_home,
                                                             check.blocking_point_home, choice.target_home))
                        excluded.append(np.asarray(choice.target_home, float))
                        excluded_radii.append(exclude_radius)
                        # (select_target accepts steps up to 20 deg; the hidden target is excluded anyway)
                        this_step = min(this_step + step, math.radians(20.0))
                    if target is None:
                        if row_checks or row["occlusions_map"]:
                            row["reason"] = (f"no target visible to both cameras: the map hid {row['occlusions_map']} "
                                             f"target(s) in {max_map_retries + 1} selection(s)")
                        else:
                            run.stop_reason = f"no target left: {choice.reason if choice is not None else 'none'}"
                            stop = True
                            break
                record = None
                if target is not None:
                    # Step 2: exploratory fixation (focus, vergence, occlusion by focus, registration)
                    try:
                        record = fixmod.fixate(device, target, calibration, **fixation_options)
                    except MotorLimitError as e:
                        row["reason"] = f"fixation target past the travel limits: {e}"
                if record is not None and record.success or target is None:
                    break
                # the fixation failed: the target and the point reached are not chosen again, and
                # another target is selected for this fixation (its frames count here)
                row["fixation_retries"] = fixation_try + 1
                for P in (choice.target_home if choice else None,
                          record.fixation_point_home if record is not None else None):
                    if P is not None and np.all(np.isfinite(P)):
                        excluded.append(np.asarray(P, float))
                        excluded_radii.append(exclude_radius)
            if stop:
                break
            surface = None
            if record is not None:
                _fill_record(row, record)
                if k == 1 and record.initial_target_home is not None:
                    _fill_target(row, record.initial_target_home)
                for occ in record.occlusions:
                    occlusion_rows.append(_occlusion_row(k, "focus", occ.blocked_side, occ.occluded_point_home,
                                                         occ.blocking_point_home, occ.occluded_point_home))
            if record is not None and record.success:
                current = np.asarray(record.fixation_point_home, float)
                if run.first_fixation_home is None:
                    run.first_fixation_home = current.copy()
                # Step 3: local surface estimation (focus grid, seeded stereo), then merge
                frames_s = device.frames_grabbed
                device.move(f_number=stereo_f_number)
                surface = estimate_local_surface(device, calibration, fixation_point_home=current, mode=mode,
                                                 **stereo_options)
                row["frames_stereo"] = device.frames_grabbed - frames_s
                row["stereo_valid_fraction"] = surface.valid_fraction
                row["patch_points_matched"] = int(np.count_nonzero(surface.valid))
                keep, confidence = reliable_stereo_points(surface, **merge_filter)
                row["patch_points"] = int(np.count_nonzero(keep))
                if keep.any():
                    report = current_map.add_patch(_patch(surface, confidence, fixation=k - 1))
                    row.update(cells_new=report.n_new, cells_merged=report.n_merged,
                               cells_replaced=report.n_replaced, cells_rejected=report.n_rejected)
                searched |= searched_without_estimate(surface, keep, current_map, half_width=half_width)
                last_pair = (k - 1, surface.left_cam2home, camera2home(surface.state, "right"), surface.state.zoom)
            # a direction tried once is not chosen again: neither the target nor the point fixated
            for P in (choice.target_home if choice else None,
                      record.fixation_point_home if record is not None else None):
                if P is not None and np.all(np.isfinite(P)):
                    excluded.append(np.asarray(P, float))
                    excluded_radii.append(exclude_radius)
            # an unproductive fixation (few new cells, or none): the map's border does not extend
            # there, so the neighbourhood of its border point and target is left for good and the
            # scan moves on outward (Section 6.3: "incrementally building up the global surface map")
            if k > 1 and choice and row["cells_new"] < min_new_cells:
                row["unproductive"] = True
                for P in (choice.border_point_home, choice.target_home,
                          record.fixation_point_home if record is not None else None):
                    if P is None or not np.all(np.isfinite(P)):
                        continue
                    excluded.append(np.asarray(P, float))
                    excluded_radii.append(unproductive_radius)
            row["occlusion_detected_by"] = "+".join(
                how for how, n in (("focus", row["occlusions_focus"]), ("map", row["occlusions_map"])) if n)
            row["map_cells"] = current_map.n_mapped
            row["field_mapped_fraction"] = field_mapped_fraction(current_map, bounds)
            row["frames"] = device.frames_grabbed - frames0
            row["seconds"] = time.perf_counter() - t0
            rows.append(row)
            run.maps.append(current_map.copy())
            run.records.append(record)
            run.surfaces.append(surface)
            run.predictions.append(prediction)
            run.prediction_rows.append(last_pair[0] if prediction is not None else None)
            run.choices.append(choice)
            run.map_checks.append(row_checks)
            bar.update(1)
            bar.set_postfix_str(f"mapped {row['field_mapped_fraction']:.0%} of the field")
            if run.first_fixation_home is None:
                run.stop_reason = f"the first fixation failed: {row['reason']}"
                break
    finally:
        bar.close()
    run.log = pd.DataFrame(rows, columns=list(LOG_COLUMNS))
    run.occlusions = pd.DataFrame(occlusion_rows, columns=list(OCCLUSION_COLUMNS))
    return run
