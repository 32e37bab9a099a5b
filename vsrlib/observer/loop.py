"""The active surface-reconstruction loop (Sections 4 and 5): select, fixate, estimate, merge.

This is the paper's algorithm box (Section 5) run end to end on the head:

    Repeat until entire scene has been mapped
      1. Select target based on current global scene description
      2. Fixate
      3. Perform local surface estimation (focus grid, seeded stereo, merge)

and the run of Section 6.3 in that order. :func:`reconstruct` is that loop; each step is
a function of its own, and what the loop carries from one fixation to the next (the map,
Pi and P0, the directions tried, the last stereo pair) is one :class:`ScanState`:

* **Fixation 1** (:func:`first_target`) is the paper's start: from the initial pose (pan
  0, parallel axes) the left camera ranges its centre point by focus, the head aims at
  it, the right camera's focus disagrees with the vergence (the barrel blocks its view:
  an occlusion *found by focus*), and the nearer point is fixated
  (:func:`vsrlib.observer.fixate.fixation.fixate` with ``'left_centre'``). The lenses
  return to 17.5 mm, the vergence is reset to zero and the seeded stereo of
  :func:`vsrlib.observer.estimate.stereo.estimate_local_surface` gives the first patch,
  which is merged into the composite map (:class:`vsrlib.observer.map.surface_map.SurfaceMap`).
* **Step 1, every later fixation** (:func:`select_step`) starts from the map. The
  occlusion regions of Figure 3 are predicted by projecting the map onto both image
  planes of the last stereo pair (:func:`vsrlib.observer.map.occlusion.predict_occlusion`,
  :func:`directions_to_avoid`), and the target is the minimum of
  f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0) on the map's border, stepped about
  1 deg past it with an extrapolated range (:func:`vsrlib.observer.select.targets.select_target`,
  weights :class:`~vsrlib.observer.select.targets.TargetWeights`). The head aims at the
  target at 105 mm and the *left* camera ranges its centre by focus; before the right
  camera is focused the point found is compared with the map
  (:func:`vsrlib.observer.select.map_check.map_occlusion_check`): if the map hides it from
  the right camera (or hides its horizontal neighbourhood, half a focus-grid cell either
  side, from either camera), an occlusion *found by the map* is recorded, and the system
  "rotates again" -- the target is chosen again with that direction excluded and a
  larger step past the border (:func:`choose_visible_target`; Section 6.3: "the system
  compares this scene location with its internal surface map, and detects the occlusion
  before focusing the right camera. The system rotates again to the left").
* **The unknown field** (:func:`select_step`, an extension): where the border offers no
  target (every border direction mapped, occluded, excluded or tried), or before any
  fixation has succeeded (no border yet: the paper's start found no focus peak, e.g. a
  blank board at the image centre), the target is the view of the field that uncovers
  most of its unknown part (criterion 8; a lattice of views over the field, its edges
  included: :func:`vsrlib.observer.select.exploration.select_exploration_target`), at a
  nominal range; the left camera ranges it by focus before anything else, and a view
  where focus finds no peak is left for the next one. The paper's loop stopped there
  with most of the field unknown and in reach.
* **Step 2** (:func:`fixate_step`): the point the left camera found is fixated.
* **Step 3** (:func:`estimate_and_merge`): the local surface is estimated, filtered and
  merged.
* **Stop rules**: the loop ends after ``fixations`` fixations, the budget (a failed
  fixation is logged with its reason and counts as one), when the field of interest is
  mapped (``complete_fraction``), or when the *reachable* field is mapped: no border
  target and no untried view of the field that would uncover ``min_new_cells`` unknown
  cells (not mapped, not predicted hidden, not searched in vain). ``stop_reason`` says
  which. A failed first fixation no longer ends the run: it is replaced like any other.

The options are frozen dataclasses, checked when made: the weights of f
(:class:`~vsrlib.observer.select.targets.TargetWeights`), the rules of step 1
(:class:`SelectionOptions`) and the merge filter of step 3
(:class:`~vsrlib.observer.estimate.merge_filter.MergeFilterOptions`).

Filtering the stereo output before merging
------------------------------------------
The seeded matcher is accurate inside surfaces, but at depth edges a few pixels take
the disparity of the neighbouring surface (foreground fattening) and the map would
place barrel depths on wall directions. Before merging, a pixel is dropped when it
lies within ``edge_margin_px`` (6) of a region without disparity (holes of up to
``max_hole_px``, 64 pixels, whose rim fits one plane do not count) or of a disparity jump: a
step between 4-neighbours that departs by more than ``disparity_jump_px`` (3 px) from
the median step along its line
(:func:`vsrlib.observer.estimate.merge_filter.reliable_stereo_points`). A slanted surface is
kept however steep (the table top changes by 0.9 px of disparity per row at 17.5 mm,
and its foreshortened texture leaves scattered holes and +-1 px noise), a step onto
another surface is not. The rule uses the disparity map alone. Each kept point's
confidence is the share of kept pixels in its 5 x 5 neighbourhood, so the interior of
a patch outweighs its fringes in the merge.

Keeping the scan productive
---------------------------
Four rules make the map grow outward as Section 6.3 describes ("The algorithm proceeds
in this fashion, incrementally building up the global surface map"), none tied to a
scene (:func:`leave_tried_directions` and the options of :class:`SelectionOptions`):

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
(:func:`vsrlib.observer.estimate.merge_filter.searched_without_estimate`): the table top,
seen at grazing incidence, and the mixed focus-grid cells round the barrel stay unmatched
from any nearby viewpoint, and re-fixating them would waste fixations. Nor is a direction
chosen twice (targets and fixation points are excluded within ``exclude_radius``).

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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from vsrlib.common.head import ZOOM_MIN_M, MotorLimitError, camera2home
from vsrlib.common.validate import check_number
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.observer.estimate.merge_filter import (MergeFilterOptions, reliable_stereo_points,
                                                   searched_without_estimate, surface_patch)
from vsrlib.observer.estimate.joint import JointWeights, estimate_jointly
from vsrlib.observer.estimate.stereo import estimate_local_surface
from vsrlib.observer.fixate import fixation as fixmod
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, angles_from_points, check_field, directions_from_angles
from vsrlib.observer.map.io import save_map, write_ply
from vsrlib.observer.map.occlusion import predict_occlusion
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.observer.select.exploration import (EXPLORATION_METHOD, nominal_range, select_exploration_target,
                                                working_distances)
from vsrlib.observer.select.map_check import map_occlusion_check
from vsrlib.observer.select.targets import (DEFAULT_STEP_RAD, WIDE_VIEW_HALF_WIDTH_RAD, TargetChoice, TargetWeights,
                                            select_target)

__all__ = [
    "MODES", "ESTIMATIONS", "DEFAULT_STEPS_RAD", "DEFAULT_UNMAPPED_PER", "DEFAULT_MIN_NEW_CELLS",
    "DEFAULT_UNPRODUCTIVE_RADIUS_RAD", "FAILED_CAUSES", "MAX_STEP_RAD", "LOG_COLUMNS", "OCCLUSION_COLUMNS", "SelectionOptions", "Reconstruction", "RunSettings",
    "ScanState", "FixationStep", "field_mapped_fraction",
    "first_target", "directions_to_avoid", "choose_visible_target", "select_step", "fixate_step",
    "estimate_and_merge", "leave_tried_directions", "reconstruct",
]

MODES = ("paper", "full_grid")
"""Seeding modes of the local surface estimation
(see :func:`vsrlib.observer.estimate.stereo.estimate_local_surface`)."""
ESTIMATIONS = ("two_step", "joint")
"""Fixation and surface estimation: two steps (the paper's, Section 5) or one criterion (Section 4.2.2)."""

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

DEFAULT_MIN_NEW_CELLS = 1000
"""A fixation that adds fewer new map cells than this is *unproductive* (cells of 0.1 deg:
1000 cells are 10 square degrees, about 2 % of the view at 17.5 mm; the paper mode's first
patch on the lab scene adds about 4700)."""
FAILED_CAUSES = ("any", "registration")
"""Values of ``SelectionOptions.failed_causes``: the failures after which only the tried
directions are left (every failure, or only a failed vergence registration)."""
DEFAULT_UNPRODUCTIVE_RADIUS_RAD = WIDE_VIEW_HALF_WIDTH_RAD
"""Candidates whose new viewing direction lies within this angle of the border point,
target or fixation point of an unproductive fixation are not chosen again: half the view
at 17.5 mm (10.7 deg), the region the stereo pair of that fixation imaged about its
centre, so the next target is one that fixation could not have looked at."""

LOG_COLUMNS = (
    "fixation", "success", "reason", "target_source",
    "target_x_m", "target_y_m", "target_z_m", "target_azimuth_deg", "target_elevation_deg", "target_range_m",
    "prediction_method", "border_azimuth_deg", "border_elevation_deg", "step_deg",
    "f", "term_range", "term_current", "term_first", "unmapped_fraction", "term_unmapped",
    "image_structure", "term_image", "boundary", "term_boundary", "score",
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
    "joint_candidates", "joint_matches", "joint_vergence_offset_steps", "joint_relative_width", "joint_criterion",
    "joint_two_step_criterion", "joint_coarseness", "joint_moved_mm",
)
"""Columns of :attr:`Reconstruction.log`, one row per fixation (see :func:`reconstruct`)."""

OCCLUSION_COLUMNS = (
    "fixation", "how", "blocked_side", "occluded_x_m", "occluded_y_m", "occluded_z_m", "occluded_range_m",
    "blocking_x_m", "blocking_y_m", "blocking_z_m", "blocking_range_m", "target_azimuth_deg",
    "target_elevation_deg",
)
"""Columns of :attr:`Reconstruction.occlusions`: one row per occlusion detected."""

_NAN3 = (math.nan, math.nan, math.nan)


MAX_STEP_RAD = math.radians(20.0)
"""Largest step past the border (rad, 20 deg), the most :func:`select_target` accepts."""


@dataclass(frozen=True)
class SelectionOptions:
    """The rules of step 1 (choosing, checking and replacing targets) and the loop's stop rule.

    Checked on creation. ``step`` and ``unmapped_per`` default to None, the mode's value
    (:meth:`for_mode`: :data:`DEFAULT_STEPS_RAD`, :data:`DEFAULT_UNMAPPED_PER`).

    Attributes
    ----------
    step : float or None, rad
        How far past the border the new viewing direction lies, 0 < step <= 20 deg.
    exclude_radius : float, rad
        Targets within this angle (0..20 deg) of a direction tried before (a target or a
        fixation point, or a target the map showed hidden) are not chosen again.
    clearance : float, rad
        Half-width (0..10 deg) of the neighbourhood of the left camera's point that must
        be visible to both cameras according to the map
        (:func:`vsrlib.observer.select.map_check.map_occlusion_check`); default 1.1 deg,
        half a focus-grid cell at 17.5 mm.
    max_map_retries : int
        How many times (0..50) a target the map shows hidden is replaced (each retry
        excludes the hidden direction and steps one ``step`` further past the border)
        before the fixation is given up.
    max_fixation_retries : int
        How many times (0..20) a fixation that fails (Step 2: no focus range agreement,
        a target past the travel limits) is replaced by the next target f(P) ranks,
        within the same fixation, before it is logged as failed. The first fixation's
        replacements are views of the unknown field (there is no border yet).
    min_new_cells : int
        A fixation adding fewer new map cells than this (0..1e7; or failing) is
        unproductive: candidates within ``unproductive_radius`` of its border point,
        target and fixation point are not chosen again. 0 turns this off.
    unproductive_radius : float, rad
        0..45 deg; default :data:`DEFAULT_UNPRODUCTIVE_RADIUS_RAD` (half the view at 17.5 mm).
    failed_radius : float or None, rad
        The radius (0..45 deg) left round a fixation that *failed* (no map cell could come
        of it: registration or focus gave up), where an unproductive one leaves
        ``unproductive_radius``; None (the default, the loop the sweep's rows ran) treats a
        failed fixation as unproductive. A failure says nothing of the map's border there,
        and a wide radius round it can leave a reachable part of the field untried
        (measured on the corridor, notebook 08).
    failed_causes : {'any', 'registration'}
        Which failures leave only ``failed_radius``: every one ('any'), or only those of
        the vergence registration ('registration'): focus and vergence ranges agreed,
        so an in-focus surface is there and only the centre windows did not register (a
        nearby point may). A failure of focus itself (no focus peak in either camera, no
        range agreement, every point the focus ranges indicate tried: a blank surface,
        or one nearer than the lens focuses) then leaves ``unproductive_radius``, since
        its neighbourhood shows the same surface. Without ``failed_radius`` it has no
        effect.
    unmapped_per : {'field', 'view'} or None
        Normalisation of criterion 8's unmapped share U (see
        :func:`vsrlib.observer.select.targets.unmapped_view_fraction`).
    complete_fraction : float
        The field counts as mapped, and the loop stops, when this share (0 < share <= 1)
        of its cells holds an estimate.

    Raises
    ------
    TypeError, ValueError
        An option of the wrong type or out of range (named in the message).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4.1.2, 5 (step 1) and 6.3.
    """

    step: float | None = None
    exclude_radius: float = math.radians(0.75)
    clearance: float = math.radians(1.1)
    max_map_retries: int = 4
    max_fixation_retries: int = 2
    min_new_cells: int = DEFAULT_MIN_NEW_CELLS
    unproductive_radius: float = DEFAULT_UNPRODUCTIVE_RADIUS_RAD
    failed_radius: float | None = None
    failed_causes: str = "any"
    unmapped_per: str | None = None
    complete_fraction: float = 0.98

    def __post_init__(self):
        checked = {
            "step": (None if self.step is None else
                     check_number("step", self.step, lo=0.0, lo_open=True, hi=MAX_STEP_RAD)),
            "exclude_radius": check_number("exclude_radius", self.exclude_radius, lo=0.0, hi=math.radians(20.0)),
            "clearance": check_number("clearance", self.clearance, lo=0.0, hi=math.radians(10.0)),
            "max_map_retries": check_number("max_map_retries", self.max_map_retries, lo=0, hi=50, integer=True),
            "max_fixation_retries": check_number("max_fixation_retries", self.max_fixation_retries, lo=0, hi=20,
                                                 integer=True),
            "min_new_cells": check_number("min_new_cells", self.min_new_cells, lo=0, hi=10_000_000, integer=True),
            "unproductive_radius": check_number("unproductive_radius", self.unproductive_radius, lo=0.0,
                                                hi=math.radians(45.0)),
            "failed_radius": (None if self.failed_radius is None else
                              check_number("failed_radius", self.failed_radius, lo=0.0, hi=math.radians(45.0))),
            "complete_fraction": check_number("complete_fraction", self.complete_fraction, lo=0.0, lo_open=True,
                                              hi=1.0),
        }
        if self.failed_causes not in FAILED_CAUSES:
            raise ValueError(f"failed_causes must be one of {FAILED_CAUSES}, got {self.failed_causes!r}")
        if self.unmapped_per not in (None, "field", "view"):
            raise ValueError(f"unmapped_per must be 'field' or 'view' (or None: the mode's), "
                             f"got {self.unmapped_per!r}")
        for name, value in checked.items():
            object.__setattr__(self, name, value)      # canonical int / float

    def for_mode(self, mode: str) -> "SelectionOptions":
        """These options with ``step`` and ``unmapped_per`` resolved for ``mode`` where None."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        return replace(self, step=DEFAULT_STEPS_RAD[mode] if self.step is None else self.step,
                       unmapped_per=DEFAULT_UNMAPPED_PER[mode] if self.unmapped_per is None else self.unmapped_per)

    def retrying_after_failure(self, causes: str = "any") -> "SelectionOptions":
        """These options with a failed fixation leaving only the directions it tried
        (``failed_radius = exclude_radius``): after any failure (the sweep's ``after_failure =
        "retry"``) or only after a failed registration (``causes='registration'``, the sweep's
        ``"retry_registration"``)."""
        return replace(self, failed_radius=self.exclude_radius, failed_causes=causes)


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
    joints : list of JointEstimate or None
        With ``estimation='joint'``: what the Section 4.2.2 criterion evaluated and chose
        at each row (None for a failed fixation, and for every row of the two-step loop).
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
    joints: list = field(default_factory=list)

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
            written["surface_map.npz"] = save_map(self.map, out / "surface_map.npz")
            if ply:
                written["surface_map.ply"] = write_ply(self.map, out / "surface_map.ply")
            if per_fixation_maps:
                for k, m in enumerate(self.maps, start=1):
                    name = f"map_after_fixation_{k}.npz"
                    written[name] = save_map(m, out / name)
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
    explored = choice.prediction_method == EXPLORATION_METHOD
    row.update(target_source="exploration" if explored else "border", prediction_method=choice.prediction_method,
               border_azimuth_deg=math.degrees(choice.border_azimuth),
               border_elevation_deg=math.degrees(choice.border_elevation), step_deg=math.degrees(step),
               f=choice.f, term_range=choice.terms[0], term_current=choice.terms[1], term_first=choice.terms[2],
               unmapped_fraction=choice.unmapped_fraction, term_unmapped=choice.term_unmapped,
               image_structure=choice.image_structure, term_image=choice.term_image, boundary=choice.boundary,
               term_boundary=choice.term_boundary, score=choice.score,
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




# ------------------------------------------------------------------- the loop's state
@dataclass(frozen=True)
class RunSettings:
    """Every option of one :func:`reconstruct` run, checked and resolved for its mode.

    Attributes
    ----------
    fixations : int
    mode : str
    bounds : (4,) tuple of float, rad
        The field of interest.
    start : 'left_centre' or (3,) float ndarray, m
    weights : TargetWeights
    selection : SelectionOptions
        With ``step`` and ``unmapped_per`` resolved for the mode.
    merge_filter : MergeFilterOptions
    fixation_options, stereo_options : dict
        Keyword options of the fixation and of the local surface estimation
        (``right_grid`` False unless given).
    estimation : {'two_step', 'joint'}
    joint_weights : JointWeights
    """

    fixations: int
    mode: str
    bounds: tuple
    start: object
    weights: TargetWeights
    selection: SelectionOptions
    merge_filter: MergeFilterOptions
    fixation_options: dict
    stereo_options: dict
    estimation: str = "two_step"
    joint_weights: JointWeights = field(default_factory=JointWeights)

    @property
    def focus_options(self) -> dict | None:
        """The focus search's options of the fixation, used by the map check too."""
        return self.fixation_options.get("focus_options")

    @property
    def half_width(self) -> int:
        """The matcher's search half-width (px)."""
        return self.stereo_options.get("half_width", 6)


@dataclass
class ScanState:
    """What the loop carries from one fixation to the next.

    Attributes
    ----------
    surface_map : SurfaceMap
        The composite map (grown in place; the run keeps a copy per fixation).
    searched : (n_el, n_az) bool ndarray
        Directions stereo searched without a reliable result.
    stereo_f_number : float
        The aperture the head started with: every stereo pair and its focus grids use
        it (fixation and the map check stop down to f/2.8 at 105 mm and leave it there).
    current : (3,) float ndarray or None, m
        Pi, the current fixation point.
    first_fixation_home : (3,) float ndarray or None, m
        P0.
    excluded, excluded_radii : list
        Directions tried once (targets and fixation points, home frame, m) and their
        exclusion radii (rad; wider round unproductive fixations).
    last_pair : tuple or None
        (log row, left_cam2home, right_cam2home, zoom) of the last stereo pair.
    last_wide_view : tuple or None
        (left image, left_cam2home, zoom, valid mask or None) of the last stereo pair: the
        image criterion 2 of the target selection reads (weight ``k5``).
    rows, occlusion_rows : list of dict
        The log rows so far.
    """

    surface_map: SurfaceMap
    searched: np.ndarray
    stereo_f_number: float
    current: np.ndarray | None = None
    first_fixation_home: np.ndarray | None = None
    excluded: list = field(default_factory=list)
    excluded_radii: list = field(default_factory=list)
    last_pair: tuple | None = None
    last_wide_view: tuple | None = None
    rows: list = field(default_factory=list)
    occlusion_rows: list = field(default_factory=list)

    def exclude(self, point, radius: float) -> None:
        """Leave the direction of ``point`` (3,), m, within ``radius`` (rad) from now on."""
        self.excluded.append(np.asarray(point, float))
        self.excluded_radii.append(radius)

    def exclude_known(self, points, radius: float) -> None:
        """:meth:`exclude` each of ``points`` that is not None and finite."""
        for P in points:
            if P is not None and np.all(np.isfinite(P)):
                self.exclude(P, radius)

    def exclusions(self, default_radius: float) -> tuple:
        """``exclude_home`` and ``exclude_radius`` for :func:`select_target`."""
        if not self.excluded:
            return None, default_radius
        return np.array(self.excluded), np.array(self.excluded_radii)


@dataclass
class FixationStep:
    """One fixation in progress: its log row and what each step produced.

    Attributes
    ----------
    k : int
        The fixation number (1-based).
    row : dict
        Its log row (:data:`LOG_COLUMNS`).
    t0 : float, s
    frames0 : int
        Clock and frame count at its start.
    checks : list of MapCheck
        The map checks made (over every selection and retry).
    prediction : OcclusionPrediction or None
    choice : TargetChoice or None
        Of the last selection.
    target : (3,) float ndarray, 'left_centre' or None
        What step 2 aims at.
    record : FixationRecord or None
    surface : LocalSurface or None
    """

    k: int
    row: dict
    t0: float
    frames0: int
    checks: list = field(default_factory=list)
    prediction: object = None
    choice: TargetChoice | None = None
    target: object = None
    record: object = None
    surface: object = None
    joint: object = None


# ------------------------------------------------------------------------- the steps
def first_target(start, row: dict):
    """The first fixation's target: the paper's start (the left image centre) or a given point.

    Parameters
    ----------
    start : 'left_centre' or (3,) float ndarray, m
    row : dict
        The log row (its ``target_source`` is set).

    Returns
    -------
    'left_centre' or (3,) float ndarray, m
        What :func:`vsrlib.observer.fixate.fixation.fixate` aims at.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 6.3 (the first fixation: the left
       image centre, located by focus).
    """
    row["target_source"] = "left_centre" if isinstance(start, str) else "given"
    return start


def directions_to_avoid(state: ScanState, step: FixationStep) -> np.ndarray:
    """Directions step 1 must not choose, (n_el, n_az) bool (Figure 3, Section 5 step 1).

    The occlusion regions seen from the last stereo pair (the map projected onto both of
    its image planes; kept in ``step.prediction``) and the directions stereo searched in
    vain that are still unmapped.

    Parameters
    ----------
    state : ScanState
    step : FixationStep

    Returns
    -------
    (n_el, n_az) bool ndarray

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4 (Figure 3) and 5 (step 1).
    """
    if state.last_pair is not None:
        step.prediction = predict_occlusion(state.surface_map, *state.last_pair[1:])
    avoid = state.searched & ~state.surface_map.mapped
    step.row["cells_searched"] = int(np.count_nonzero(avoid))
    if step.prediction is not None:
        step.row["cells_occluded"] = int(np.count_nonzero(step.prediction.occluded))
        avoid |= step.prediction.occluded
    return avoid


def _choose(calibration: LensCalibration, settings: RunSettings, state: ScanState, avoid: np.ndarray,
            this_step: float, *, explore: bool) -> TargetChoice:
    """One selection: the minimum of f on the map's border, or (``explore``) a view of the unknown field."""
    options, weights = settings.selection, settings.weights
    exclude_home, exclude_radius = state.exclusions(options.exclude_radius)
    if explore:
        distances = working_distances(calibration.at(fixmod.FIXATION_ZOOM_M))
        return select_exploration_target(state.surface_map, state.current, field=settings.bounds,
                                         range_m=nominal_range(state.surface_map, distances), avoid=avoid,
                                         exclude_home=exclude_home, exclude_radius=exclude_radius, k2=weights.k2,
                                         k4=weights.k4, min_new_cells=options.min_new_cells)
    image, cam2home, zoom, valid = state.last_wide_view or (None, None, ZOOM_MIN_M, None)
    return select_target(state.surface_map, state.current, state.first_fixation_home, k1=weights.k1,
                         k2=weights.k2, k3=weights.k3, step=this_step, field=settings.bounds, occlusion=avoid,
                         exclude_home=exclude_home, exclude_radius=exclude_radius, k4=weights.k4,
                         unmapped_per=options.unmapped_per, k5=weights.k5, k6=weights.k6, image=image,
                         image_cam2home=cam2home, image_zoom_m=zoom, image_valid=valid)


def choose_visible_target(device, calibration: LensCalibration, settings: RunSettings, state: ScanState,
                          step: FixationStep, avoid: np.ndarray, *, explore: bool = False):
    """The minimum of f that the map shows visible to both cameras, or None (Sections 5 step 1, 6.3).

    Each selection is checked against the map before the right camera is focused
    (:func:`map_occlusion_check`). A hidden target is an occlusion found by the map: it
    is excluded and the system "rotates again", one ``step`` further past the border,
    up to ``max_map_retries`` times; a target past the travel limits is excluded too.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
    settings : RunSettings
    state : ScanState
        Updated in place.
    step : FixationStep
        The fixation in progress (its row is filled in).
    avoid : (n_el, n_az) bool ndarray
        Directions not to choose (:func:`directions_to_avoid`).
    explore : bool
        Choose in the unknown field (:func:`vsrlib.observer.select.exploration.select_exploration_target`)
        instead of on the map's border.

    Returns
    -------
    (3,) float ndarray or None, m
        The point the left camera found there (its focus range), else the target.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4.1.2, 5 (step 1) and 6.3 ("The
       system rotates again to the left").
    """
    options = settings.selection
    this_step = options.step
    for selection in range(1, options.max_map_retries + 2):
        step.choice = _choose(calibration, settings, state, avoid, this_step, explore=explore)
        if not step.choice:
            return None
        _fill_choice(step.row, step.choice, this_step, selection)
        _fill_target(step.row, step.choice.target_home)
        try:
            check = map_occlusion_check(device, calibration, state.surface_map, step.choice.target_home,
                                        clearance=options.clearance, focus_options=settings.focus_options)
        except MotorLimitError:
            state.exclude(step.choice.target_home, options.exclude_radius)
            continue
        step.checks.append(check)
        step.row["frames_map_check"] += check.frames
        if not check.blocked:
            if check.seen_point_home is not None or not explore:
                return check.seen_point_home if check.seen_point_home is not None else step.choice.target_home
            # a view of the unknown field where focus finds nothing (no texture, or out of the
            # calibrated range): its range stays unknown, so another view is chosen
            state.exclude(step.choice.target_home, options.exclude_radius)
            continue
        step.row["occlusions_map"] += 1
        state.occlusion_rows.append(_occlusion_row(step.k, "map", check.blocked_side, check.occluded_point_home,
                                                   check.blocking_point_home, step.choice.target_home))
        state.exclude(step.choice.target_home, options.exclude_radius)
        this_step = min(this_step + options.step, MAX_STEP_RAD)
    return None


def select_step(device, calibration: LensCalibration, settings: RunSettings, state: ScanState,
                step: FixationStep) -> str | None:
    """Step 1 of Section 5 for a later fixation: sets ``step.target``; returns a stop reason or None.

    The target is the minimum of f on the map's border; where the border offers none (or
    nothing has been fixated yet), a view of the unknown field
    (:func:`vsrlib.observer.select.exploration.select_exploration_target`). The loop stops
    when the field of interest is mapped (``complete_fraction``) or when neither is left
    (the reachable field is mapped); a fixation whose targets the map all hid, or where
    focus found no peak, is logged as failed.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
    settings : RunSettings
    state : ScanState
        Updated in place.
    step : FixationStep
        The fixation in progress (its row is filled in).

    Returns
    -------
    str or None
        Why the loop stops here, or None to go on.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 ("Repeat until entire scene has
       been mapped", step 1).
    """
    complete = settings.selection.complete_fraction
    if field_mapped_fraction(state.surface_map, settings.bounds) >= complete:
        return f"the field of interest is mapped ({complete:.0%} of its cells)"
    avoid = directions_to_avoid(state, step)
    # the map's border first (the paper's step 1); the unknown field when the border offers
    # nothing, or before any fixation has succeeded (no border yet)
    for explore in (False, True) if state.current is not None else (True,):
        checks0, hidden0 = len(step.checks), step.row["occlusions_map"]
        step.target = choose_visible_target(device, calibration, settings, state, step, avoid, explore=explore)
        if step.target is not None:
            return None
        if len(step.checks) > checks0 or step.row["occlusions_map"] > hidden0:
            no_peak = sum(c.seen_point_home is None for c in step.checks[checks0:])
            step.row["reason"] = (f"no target visible to both cameras: the map hid "
                                  f"{step.row['occlusions_map'] - hidden0} target(s) and focus found no peak at "
                                  f"{no_peak} in {settings.selection.max_map_retries + 1} selection(s)")
            return None
    return step.choice.reason if step.choice is not None else "no target left"


def fixate_step(device, calibration: LensCalibration, settings: RunSettings, step: FixationStep):
    """Step 2 of Section 5: exploratory fixation of ``step.target``.

    Focus against vergence, occlusions found by focus, NCC registration
    (:func:`vsrlib.observer.fixate.fixation.fixate` with ``settings.fixation_options``).

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
    settings : RunSettings
    step : FixationStep

    Returns
    -------
    FixationRecord or None
        None, with the reason logged, when the target lies past the travel limits.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 2.2, 5 (step 2) and 6.3.
    """
    try:
        return fixmod.fixate(device, step.target, calibration, **settings.fixation_options)
    except MotorLimitError as e:
        step.row["reason"] = f"fixation target past the travel limits: {e}"
        return None


def _select_and_fixate(device, calibration: LensCalibration, settings: RunSettings, state: ScanState,
                       step: FixationStep) -> str | None:
    """Steps 1 and 2, a failed fixation replaced by the next target (``max_fixation_retries``).

    Returns a stop reason, or None when the fixation is done (fixated or failed).
    """
    for fixation_try in range(1 + settings.selection.max_fixation_retries):
        step.prediction = step.choice = step.target = None
        if step.k == 1 and fixation_try == 0:
            step.target = first_target(settings.start, step.row)
        else:
            stop_reason = select_step(device, calibration, settings, state, step)
            if stop_reason:
                return stop_reason
        step.record = None
        if step.target is not None:
            step.record = fixate_step(device, calibration, settings, step)
        if step.record is not None and step.record.success or step.target is None:
            return None
        # the fixation failed: the target and the point reached are not chosen again, and
        # another target is selected for this fixation (its frames count here)
        step.row["fixation_retries"] = fixation_try + 1
        if step.k == 1 and fixation_try == 0 and step.record is not None:
            # the paper's start failed: its direction (the head's at the start) is not tried again
            start = step.record.initial_state
            state.exclude(directions_from_angles(start.pan, start.tilt), settings.selection.exclude_radius)
        state.exclude_known((step.choice.target_home if step.choice else None,
                             step.record.fixation_point_home if step.record is not None else None),
                            settings.selection.exclude_radius)
    return None


def _log_fixation(state: ScanState, step: FixationStep) -> None:
    """The fixation record's part of the log row, and the occlusions found by focus."""
    record = step.record
    if record is None:
        return
    _fill_record(step.row, record)
    if step.k == 1 and record.initial_target_home is not None:
        _fill_target(step.row, record.initial_target_home)
    for occ in record.occlusions:
        state.occlusion_rows.append(_occlusion_row(step.k, "focus", occ.blocked_side, occ.occluded_point_home,
                                                   occ.blocking_point_home, occ.occluded_point_home))


def estimate_and_merge(device, calibration: LensCalibration, settings: RunSettings, state: ScanState,
                       step: FixationStep) -> None:
    """Step 3 of Section 5 after a successful fixation: local surface, filter, merge.

    The fixation point becomes Pi (and P0 the first time); the focus grid and seeded
    stereo give the local surface (:func:`estimate_local_surface`, at the aperture the
    head started with), the merge filter keeps its reliable points
    (:func:`reliable_stereo_points`), which are merged into the map; the directions
    searched in vain and the pair's pose are kept for step 1.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
    settings : RunSettings
    state : ScanState
        Updated in place.
    step : FixationStep
        The fixation in progress (its row is filled in).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 5 (step 3), 6.2 and 6.3.
    """
    state.current = np.asarray(step.record.fixation_point_home, float)
    first = state.first_fixation_home is None
    if first:
        state.first_fixation_home = state.current.copy()
    frames0 = device.frames_grabbed
    device.move(f_number=state.stereo_f_number)
    surface = estimate_local_surface(device, calibration, fixation_point_home=state.current, mode=settings.mode,
                                     **settings.stereo_options)
    step.row["frames_stereo"] = device.frames_grabbed - frames0
    step.row["stereo_valid_fraction"] = surface.valid_fraction
    step.row["patch_points_matched"] = int(np.count_nonzero(surface.valid))
    if settings.estimation == "joint":
        surface = _estimate_jointly(settings, state, step, surface, first=first)
    keep, confidence = reliable_stereo_points(surface, options=settings.merge_filter, surface_map=state.surface_map)
    step.row["patch_points"] = int(np.count_nonzero(keep))
    if keep.any():
        with_sigma = state.surface_map.fusion == "inverse_variance"
        report = state.surface_map.add_patch(surface_patch(surface, confidence, fixation=step.k - 1,
                                                           with_sigma=with_sigma))
        step.row.update(cells_new=report.n_new, cells_merged=report.n_merged, cells_replaced=report.n_replaced,
                        cells_rejected=report.n_rejected)
    state.searched |= searched_without_estimate(surface, keep, state.surface_map, half_width=settings.half_width)
    # the physical cameras' poses: the map is projected onto the images the head grabbed (for
    # verged stereo ``surface.left_cam2home`` is the rectified camera's, rotated)
    state.last_pair = (step.k - 1, camera2home(surface.state, "left"), camera2home(surface.state, "right"),
                       surface.state.zoom)
    state.last_wide_view = _wide_view(surface)
    step.surface = surface


def _wide_view(surface) -> tuple:
    """(left image, its camera's pose, zoom, valid pixels or None): the view the image-structure criteria read.

    They project with the datasheet's camera matrix, so a verged pair's wider rectified left
    image is cut to the sensor's columns about its principal point (the rectified camera's
    own view, :mod:`vsrlib.observer.estimate.verged`).
    """
    rect = surface.rectification
    if rect is None:
        return surface.left, surface.left_cam2home, surface.state.zoom, None
    columns = slice(rect.column_shift, rect.column_shift + rect.source_shape[1])
    return surface.left[:, columns], surface.left_cam2home, surface.state.zoom, rect.valid_left[:, columns]


def _estimate_jointly(settings: RunSettings, state: ScanState, step: FixationStep, surface, *, first: bool):
    """The fixation point and surface chosen together (Section 4.2.2); the chosen surface.

    The two-step surface's pair serves every candidate; the chosen fixation point becomes
    Pi (and P0 at the ``first`` successful fixation).
    """
    options = settings.stereo_options
    matcher = {k: options[k] for k in ("half_width", "backend", "matcher_options", "hypotheses", "continuation")
               if k in options}
    step.joint = estimate_jointly(step.record, surface, weights=settings.joint_weights,
                                  relative_width=options.get("relative_width", 0.05),
                                  min_confidence=options.get("min_confidence", 0.2), matcher=matcher)
    step.row.update(step.joint.log_row())
    state.current = np.asarray(step.joint.fixation_point_home, float)
    if first:
        state.first_fixation_home = state.current.copy()
    return step.joint.surface


def leave_tried_directions(settings: RunSettings, state: ScanState, step: FixationStep) -> None:
    """Exclude the directions this fixation tried; wider round an unproductive one (Section 6.3).

    A direction tried once is not chosen again: neither the target nor the point
    fixated. An unproductive fixation (fewer than ``min_new_cells`` new cells, or none)
    shows that the map's border does not extend there, so the neighbourhood of its
    border point and target is left for good and the scan moves on outward ("incrementally
    building up the global surface map"). A failed fixation counts as unproductive; with
    ``SelectionOptions.failed_radius`` it leaves that radius instead (a failure says nothing
    of the border), after every failure or only after a failed registration
    (``SelectionOptions.failed_causes``).

    Parameters
    ----------
    settings : RunSettings
    state : ScanState
        Its exclusions grow.
    step : FixationStep

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4.1.2 and 6.3.
    """
    options = settings.selection
    fixated = step.record.fixation_point_home if step.record is not None else None
    state.exclude_known((step.choice.target_home if step.choice else None, fixated), options.exclude_radius)
    if step.k > 1 and step.choice and step.row["cells_new"] < options.min_new_cells:
        step.row["unproductive"] = True
        failed = step.record is None or not step.record.success
        # a registration that ran means focus and vergence agreed: the surface is there, in focus
        cause_retried = options.failed_causes == "any" or (step.record is not None and step.record.ncc is not None)
        retried = failed and options.failed_radius is not None and cause_retried
        radius = options.failed_radius if retried else options.unproductive_radius
        state.exclude_known((step.choice.border_point_home, step.choice.target_home, fixated), radius)


def _close_row(device, settings: RunSettings, state: ScanState, step: FixationStep, run: Reconstruction) -> None:
    """Finish the fixation's log row and keep its products (a copy of the map) in the run."""
    row = step.row
    row["occlusion_detected_by"] = "+".join(
        how for how, n in (("focus", row["occlusions_focus"]), ("map", row["occlusions_map"])) if n)
    row["map_cells"] = state.surface_map.n_mapped
    row["field_mapped_fraction"] = field_mapped_fraction(state.surface_map, settings.bounds)
    row["frames"] = device.frames_grabbed - step.frames0
    row["seconds"] = time.perf_counter() - step.t0
    state.rows.append(row)
    run.maps.append(state.surface_map.copy())
    run.records.append(step.record)
    run.surfaces.append(step.surface)
    run.predictions.append(step.prediction)
    run.prediction_rows.append(state.last_pair[0] if step.prediction is not None else None)
    run.choices.append(step.choice)
    run.joints.append(step.joint)
    run.map_checks.append(step.checks)
    run.first_fixation_home = state.first_fixation_home


# ----------------------------------------------------------------------- the options
def _option_dict(name: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise TypeError(f"{name} must be a dict of keyword options, got {type(value).__name__}")
    return dict(value)


def _option_object(name: str, value, kind: type):
    if value is None:
        return kind()
    if not isinstance(value, kind):
        raise TypeError(f"{name} must be a {kind.__module__}.{kind.__name__} or None, got {type(value).__name__}")
    return value


def _check_start(start):
    if isinstance(start, str):
        if start != "left_centre":
            raise ValueError(f"start must be 'left_centre' or a 3-D point (m), got {start!r}")
        return start
    try:
        point = np.asarray(start, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"start must be 'left_centre' or a 3-D point (m), got {start!r}") from None
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"start must be 'left_centre' or a finite 3-D point (x, y, z) in m, got {start!r}")
    return point


def _check_stereo_options(stereo_options) -> dict:
    stereo_options = _option_dict("stereo_options", stereo_options)
    for key in ("fixation_point_home", "mode"):
        if key in stereo_options:
            raise ValueError(f"stereo_options must not set {key!r}: reconstruct sets it")
    reset = stereo_options.get("vergence_reset", True)
    if not isinstance(reset, (bool, np.bool_)):
        raise ValueError(f"stereo_options['vergence_reset'] must be True (the paper's reset) or False (verged "
                         f"stereo), got {reset!r}")
    # no step of the loop reads the right image's focus grid (the paper derives it, Section
    # 6.3, but its rules use the left one), and it costs a sweep of full frames per fixation
    return {"right_grid": False, **stereo_options}


def _settings(calibration, *, fixations, mode, field, start, weights, selection, merge_filter, fixation_options,
              stereo_options, estimation="two_step", joint_weights=None) -> RunSettings:
    """Every option of :func:`reconstruct` checked, before anything moves."""
    fixations = check_number("fixations", fixations, lo=1, hi=1000, integer=True)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    bounds = check_field(field)
    weights = _option_object("weights", weights, TargetWeights)
    selection = _option_object("selection", selection, SelectionOptions).for_mode(mode)
    merge_filter = _option_object("merge_filter", merge_filter, MergeFilterOptions)
    fixation_options = _option_dict("fixation_options", fixation_options)
    stereo_options = _check_stereo_options(stereo_options)
    if estimation not in ESTIMATIONS:
        raise ValueError(f"estimation must be one of {ESTIMATIONS}, got {estimation!r}")
    joint_weights = _option_object("joint_weights", joint_weights, JointWeights)
    if not isinstance(calibration, LensCalibration):
        raise TypeError(f"calibration must be a vsrlib.observer.cues.calibration.LensCalibration, "
                        f"got {type(calibration).__name__}")
    return RunSettings(fixations=fixations, mode=mode, bounds=bounds, start=_check_start(start), weights=weights,
                       selection=selection, merge_filter=merge_filter, fixation_options=fixation_options,
                       stereo_options=stereo_options, estimation=estimation, joint_weights=joint_weights)


def _parameters(settings: RunSettings) -> dict:
    """The run's options as plain values, for :attr:`Reconstruction.parameters`."""
    w, s, start = settings.weights, settings.selection, settings.start
    return {"fixations": settings.fixations, "mode": settings.mode, "field_rad": list(settings.bounds),
            "k1_per_m": w.k1, "k2_per_rad": w.k2, "k3_per_rad": w.k3, "step_rad": s.step,
            "start": start if isinstance(start, str) else np.asarray(start).tolist(),
            "max_map_retries": s.max_map_retries, "max_fixation_retries": s.max_fixation_retries,
            "exclude_radius_rad": s.exclude_radius, "clearance_rad": s.clearance,
            "complete_fraction": s.complete_fraction, "k4": w.k4, "k5": w.k5, "k6": w.k6,
            "min_new_cells": s.min_new_cells,
            "unproductive_radius_rad": s.unproductive_radius,
            **{k: v for k, v in asdict(settings.merge_filter).items() if k != "home_visibility" or v},
            # recorded when set: the rows and files of the loop before this option stay as they were
            **({"failed_radius_rad": s.failed_radius} if s.failed_radius is not None else {}),
            **({"failed_causes": s.failed_causes} if s.failed_causes != "any" else {}),
            "fixation_options": settings.fixation_options, "stereo_options": settings.stereo_options,
            "unmapped_per": s.unmapped_per, "estimation": settings.estimation,
            "joint_weights": asdict(settings.joint_weights)}


def _starting_map(surface_map, fusion: str = "confidence") -> SurfaceMap:
    if surface_map is None:
        return SurfaceMap(fusion=fusion)
    if isinstance(surface_map, SurfaceMap):
        if surface_map.fusion != fusion:
            raise ValueError(f"fusion={fusion!r} but the surface_map given fuses by {surface_map.fusion!r}")
        return surface_map.copy()
    raise TypeError(f"surface_map must be a SurfaceMap or None, got {type(surface_map).__name__}")


# -------------------------------------------------------------------------- the loop
def reconstruct(device, calibration: LensCalibration, *, fixations: int = 6, mode: str = "paper",
                field=FIELD_OF_INTEREST_RAD, start="left_centre", surface_map: SurfaceMap | None = None,
                weights: TargetWeights | None = None, selection: SelectionOptions | None = None,
                merge_filter: MergeFilterOptions | None = None, fixation_options: dict | None = None,
                stereo_options: dict | None = None, estimation: str = "two_step",
                joint_weights: JointWeights | None = None, fusion: str = "confidence",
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
        Number of fixations to perform (1..1000); a failed one counts and is logged.
    mode : {'paper', 'full_grid'}
        Seeds for stereo: the paper's largest same-depth rectangle round the fixation
        cell, or every confident focus-grid cell (an extension).
    field : (az_min, az_max, el_min, el_max), rad
        Field of interest: targets are chosen inside it and the loop ends when it is
        mapped (default :data:`vsrlib.observer.map.field.FIELD_OF_INTEREST_RAD`,
        -30..30 deg by -10..10 deg).
    start : 'left_centre' or (3,) array_like (m)
        The first target: the paper's start (the left image centre, located by
        focus) or a point.
    surface_map : SurfaceMap, optional
        A map to extend (it is copied); default an empty
        :class:`~vsrlib.observer.map.surface_map.SurfaceMap` (azimuth +-45 deg, elevation +-25 deg,
        0.1 deg cells).
    weights : TargetWeights, optional
        k1 (1/m), k2, k3 (1/rad) of f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0) and k4
        of criterion 8 (default ``TargetWeights()``: 1, 0.5, 1 and :data:`DEFAULT_K4`).
    selection : SelectionOptions, optional
        The rules of step 1 and the stop rule (default ``SelectionOptions()``: the
        mode's step and criterion-8 normalisation, :data:`DEFAULT_STEPS_RAD` and
        :data:`DEFAULT_UNMAPPED_PER`).
    merge_filter : MergeFilterOptions, optional
        Filtering of the stereo output before merging (default ``MergeFilterOptions()``),
        see :func:`vsrlib.observer.estimate.merge_filter.reliable_stereo_points`.
    fixation_options : dict, optional
        Passed to :func:`vsrlib.observer.fixate.fixation.fixate` (e.g. ``focus_options``).
    stereo_options : dict, optional
        Passed to :func:`vsrlib.observer.estimate.stereo.estimate_local_surface` (e.g. ``half_width``;
        ``{"vergence_reset": False}`` for verged stereo, the paper's future work of Section 6.2);
        ``right_grid`` defaults to False here: no step of the loop reads the right
        image's focus grid, and it costs 11 full frames per fixation.
    estimation : {'two_step', 'joint'}
        'two_step' (the paper, Section 5): fixation, then the local surface at the
        fixation point. 'joint' (the paper's future work, Section 4.2.2): after the
        fixation, the fixation point and the local surface are chosen together by the
        criterion of Section 4.2.2 over candidate vergences and seed widths, on the same
        stereo pair (:func:`vsrlib.observer.estimate.joint.estimate_jointly`; no frame is
        added, the matcher runs once more per distinct seeding).
    joint_weights : JointWeights, optional
        The criterion's weights (default ``JointWeights()``: 1 each).
    fusion : {'confidence', 'inverse_variance'}
        How the map fuses estimates of a cell (:class:`~vsrlib.observer.map.surface_map.SurfaceMap`):
        by the merge filter's confidence (the default), or by inverse variance, each
        stereo point carrying its range's standard deviation from its disparity's
        precision (:func:`vsrlib.observer.estimate.uncertainty.range_sigma`).
    progress : bool
        Show a tqdm progress bar (on stderr).

    Returns
    -------
    Reconstruction
        Maps after every fixation, the per-fixation log, the occlusions.

    Raises
    ------
    ValueError, TypeError
        Bad options (named in the message), before the head moves.

    Notes
    -----
    The run is deterministic: the same device seed and parameters give the same maps
    and log (the ``seconds`` column aside). A first fixation that fails is replaced by
    views of the unknown field (there is no map border to choose from yet).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Sections 4, 5 (the algorithm box) and
       6.3.
    """
    from tqdm import tqdm

    settings = _settings(calibration, fixations=fixations, mode=mode, field=field, start=start, weights=weights,
                         selection=selection, merge_filter=merge_filter, fixation_options=fixation_options,
                         stereo_options=stereo_options, estimation=estimation, joint_weights=joint_weights)
    current_map = _starting_map(surface_map, fusion)
    state = ScanState(surface_map=current_map, searched=np.zeros(current_map.shape, bool),
                      stereo_f_number=device.state.f_number)
    run = Reconstruction(maps=[], log=pd.DataFrame(columns=list(LOG_COLUMNS)),
                         occlusions=pd.DataFrame(columns=list(OCCLUSION_COLUMNS)), records=[], surfaces=[],
                         predictions=[], choices=[], map_checks=[], first_fixation_home=None,
                         stop_reason=f"{settings.fixations} fixation(s) done",
                         parameters={**_parameters(settings), "fusion": current_map.fusion})
    bar = tqdm(total=settings.fixations, desc=f"reconstruct ({mode})", unit="fixation", disable=not progress,
               file=sys.stderr, leave=True)
    try:
        for k in range(1, settings.fixations + 1):
            step = FixationStep(k=k, row=_empty_row(k), t0=time.perf_counter(), frames0=device.frames_grabbed)
            stop_reason = _select_and_fixate(device, calibration, settings, state, step)     # steps 1 and 2
            if stop_reason:
                run.stop_reason = stop_reason
                break
            _log_fixation(state, step)
            if step.record is not None and step.record.success:
                estimate_and_merge(device, calibration, settings, state, step)               # step 3
            leave_tried_directions(settings, state, step)
            _close_row(device, settings, state, step, run)
            bar.update(1)
            bar.set_postfix_str(f"mapped {step.row['field_mapped_fraction']:.0%} of the field")
    finally:
        bar.close()
    run.log = pd.DataFrame(state.rows, columns=list(LOG_COLUMNS))
    run.occlusions = pd.DataFrame(state.occlusion_rows, columns=list(OCCLUSION_COLUMNS))
    return run
