"""After the fixations: monocular focus on the holes the map still has (issue 14, item 2).

Stereo cannot measure what only one camera sees (the strips beside every occluding
edge), nor a textured surface where no match was reliable; focus needs one camera. So,
with the loop's fixations done, the head aims its left camera at the largest hole of
the map beside known surfaces (:func:`vsrlib.observer.select.gaps.gap_targets`, tiles of
the view's size), zooms in (105 mm by default, ``MonocularOptions.zoom_m``), sweeps focus
over the ranges round the hole, and merges the kept points
(:func:`vsrlib.observer.estimate.monocular.monocular_view`) into the cells the map does
not hold yet, as cue 'focus'. It repeats for at most ``aims`` views, and says what each
cost (frames) and gained (cells).

The zoom trades depth precision for area: the blur a focus step makes grows as f**2 (the
motor's steps are scaled so that one step is about the same change of in-focus distance at
every zoom), so at 35 mm a window's criterion peak is nine times as wide in depth as at
105 mm, while the view is three times as wide. Measured on the calibration card, a focus
search at 35 mm ranges 2.2 m within 0.004 % and 3.5 m within 0.07 % (``tests/test_calibration.py``):
far inside the 1 % the map's coverage counts, and each view sees nine times the area in
fewer frames (the sweep's steps are as far apart as the wider peak allows).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3, 4.1.2 (criterion 8) and
   7 (the integrated system fills what each cue alone cannot).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass
from dataclasses import field as dataclass_field

import numpy as np
import pandas as pd

from vsrlib.common.head import F_NUMBER_MAX, F_NUMBER_MIN, ZOOM_MAX_M, ZOOM_MIN_M, MotorLimitError, camera2home
from vsrlib.common.transforms import transform_points
from vsrlib.common.validate import check_grid_shape, check_number
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.observer.estimate.monocular import (MONOCULAR_F_NUMBER, MONOCULAR_GRID, FocusRangeError, MonocularView,
                                                 monocular_view)
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, angles_from_points, check_field
from vsrlib.observer.map.patch import patch_from_camera_points
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.observer.select.gaps import gap_targets, view_width_rad

__all__ = ["MonocularOptions", "MonocularFill", "fill_by_monocular_focus", "FILL_COLUMNS"]

FILL_COLUMNS = ("aim", "reason", "target_azimuth_deg", "target_elevation_deg", "range_near_m", "range_far_m",
                "gap_cells", "frames", "windows_measured", "windows_kept", "pixels_hidden", "points", "cells_new",
                "seconds")


@dataclass(frozen=True)
class MonocularOptions:
    """Settings of :func:`fill_by_monocular_focus`.

    Attributes
    ----------
    aims : int
        Most views (each one sweep of the left focus).
    zoom_m : float, m
        Focal length of the views (default 105 mm, the longest: the finest depth). A
        shorter one sees more per view (the view's width scales as 1 / f) at a coarser
        depth (the blur per focus step scales as f**2): at 35 mm a view is three times
        as wide, nine times the area, for a criterion peak nine times as wide in depth;
        an uncalibrated zoom is modelled from the two calibrated ones
        (:meth:`vsrlib.observer.cues.calibration.LensCalibration.with_zoom`).
    f_number : float
        Aperture of the views' sweeps.
    grid : (int, int)
        Focus windows tiling each view.
    max_frames : int
        Most frames per view's sweep.
    agreement : float
        Relative depth agreement of neighbouring windows (and of the four round a pixel), at
        every zoom. (Tightened to 1.5 % at 35 mm, where a window spans three times the angle,
        the lab's added cells were 99.4 % within 1 % instead of 98.4 %, but the corridor's
        slanted walls, whose neighbouring windows differ by more, gave nothing: measured
        after six and twelve fixations, seed 0.)
    min_gap_cells, ring_cells, range_margin :
        Of :func:`vsrlib.observer.select.gaps.gap_targets`.
    """

    aims: int = 8
    zoom_m: float = ZOOM_MAX_M
    f_number: float = MONOCULAR_F_NUMBER
    grid: tuple = MONOCULAR_GRID
    max_frames: int = 32
    agreement: float = 0.03
    min_gap_cells: int = 150
    ring_cells: int = 20
    range_margin: float = 0.15

    def __post_init__(self):
        check_number("aims", self.aims, lo=0, hi=1000, integer=True)
        check_number("zoom_m", self.zoom_m, lo=ZOOM_MIN_M, hi=ZOOM_MAX_M)
        check_number("f_number", self.f_number, lo=F_NUMBER_MIN, hi=F_NUMBER_MAX)
        object.__setattr__(self, "grid", check_grid_shape("grid", self.grid))
        check_number("max_frames", self.max_frames, lo=3, hi=1000, integer=True)
        check_number("agreement", self.agreement, lo=0.0, hi=0.5, lo_open=True)
        check_number("min_gap_cells", self.min_gap_cells, lo=1, integer=True)
        check_number("ring_cells", self.ring_cells, lo=1, hi=500, integer=True)
        check_number("range_margin", self.range_margin, lo=0.0, hi=0.9)


@dataclass
class MonocularFill:
    """What the monocular views added.

    Attributes
    ----------
    map : SurfaceMap
        The map given (a copy) with the views' points merged.
    log : pandas.DataFrame
        One row per view, columns :data:`FILL_COLUMNS`.
    stop_reason : str
    parameters : dict
    views : list of MonocularView
        Each aim's view (with ``keep_views``; else empty: a view holds a few MB).
    """

    map: SurfaceMap
    log: pd.DataFrame
    stop_reason: str
    parameters: dict
    views: list = dataclass_field(default_factory=list)

    @property
    def frames(self) -> int:
        return int(self.log["frames"].sum()) if len(self.log) else 0

    @property
    def cells_new(self) -> int:
        return int(self.log["cells_new"].sum()) if len(self.log) else 0


def _patch_of_unmapped(view: MonocularView, surface_map: SurfaceMap, fixation: int):
    """The view's points on cells the map does not hold yet, as a patch (None when there are none)."""
    left2home = camera2home(view.state, "left")
    valid = np.isfinite(view.P_left).all(axis=2) & (view.confidence > 0)
    rows, cols = np.nonzero(valid)
    az, el, _ = angles_from_points(transform_points(left2home, view.P_left[rows, cols]))
    r, c, inside = surface_map.cell_index(az, el)
    new = inside & ~surface_map.mapped[r, c]
    confidence = np.zeros_like(view.confidence)
    confidence[rows[new], cols[new]] = view.confidence[rows[new], cols[new]]
    if not np.any(confidence > 0):
        return None
    return patch_from_camera_points(view.P_left, confidence, left2home, camera2home(view.state, "right"),
                                    zoom_m=view.state.zoom, fixation=fixation, cue="focus", sigma=view.sigma_m)


def _row(k: int, target, reason: str, t0: float, view=None, points: int = 0, cells_new: int = 0, frames: int = 0):
    return {"aim": k, "reason": reason, "target_azimuth_deg": math.degrees(target.azimuth),
            "target_elevation_deg": math.degrees(target.elevation), "range_near_m": target.range_m[0],
            "range_far_m": target.range_m[1], "gap_cells": target.unmapped_cells,
            "frames": view.frames if view is not None else frames,
            "windows_measured": view.windows_measured if view is not None else 0,
            "windows_kept": view.windows_kept if view is not None else 0,
            "pixels_hidden": view.pixels_hidden if view is not None else 0,
            "points": points, "cells_new": cells_new, "seconds": time.perf_counter() - t0}


def _checked(options, surface_map, field):
    options = options if options is not None else MonocularOptions()
    if not isinstance(options, MonocularOptions):
        raise TypeError(f"options must be a MonocularOptions, got {type(options).__name__}")
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    return options, check_field(field)


def fill_by_monocular_focus(device, calibration: LensCalibration, surface_map: SurfaceMap, *,
                            options: MonocularOptions | None = None, field=FIELD_OF_INTEREST_RAD,
                            keep_views: bool = False, progress: bool = False) -> MonocularFill:
    """Range the map's holes by monocular focus, at most ``options.aims`` views.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration
        Covering ``options.zoom_m``, or two zooms either side of it
        (:meth:`~vsrlib.observer.cues.calibration.LensCalibration.with_zoom`).
    surface_map : SurfaceMap
        The loop's final map (copied, not changed).
    options : MonocularOptions, optional
    field : (az_min, az_max, el_min, el_max), rad
        Holes are looked for inside it.
    keep_views : bool
        Keep every view in the result (for figures).
    progress : bool
        Show a tqdm progress bar (on stderr), one step a view.

    Returns
    -------
    MonocularFill
        The head is back at 17.5 mm. (References: the module's.)
    """
    options, field = _checked(options, surface_map, field)
    calibration = calibration.with_zoom(options.zoom_m)
    tile_rad = 0.8 * view_width_rad(options.zoom_m)  # a tile's cells inside the view round its target
    out = surface_map.copy()
    first_fixation = int(max(out.fixation_grid().max(), 0)) + 1
    from tqdm import tqdm

    rows, tried, views = [], [], []
    stop = f"{options.aims} view(s) done"
    for k in tqdm(range(1, options.aims + 1), desc=f"monocular views ({options.zoom_m * 1e3:g} mm)", unit="view",
                  disable=not progress, file=sys.stderr):
        targets = gap_targets(out, field=field, min_cells=options.min_gap_cells, ring_cells=options.ring_cells,
                              range_margin=options.range_margin, tried=tried, tile_rad=tile_rad)
        if not targets:
            stop = "no hole of the map left beside known surfaces"
            break
        target, t0, frames0 = targets[0], time.perf_counter(), device.frames_grabbed
        tried.append((target.azimuth, target.elevation))
        try:
            view = monocular_view(device, calibration, target.point_home, range_m=target.range_m, grid=options.grid,
                                  max_frames=options.max_frames, agreement=options.agreement, zoom_m=options.zoom_m,
                                  f_number=options.f_number)
        except (MotorLimitError, FocusRangeError) as e:   # out of the head's reach: the next hole
            rows.append(_row(k, target, f"not measured: {e}", t0, frames=device.frames_grabbed - frames0))
            continue
        if keep_views:
            views.append(view)
        patch = _patch_of_unmapped(view, out, first_fixation + k - 1)
        if patch is None:
            rows.append(_row(k, target, "nothing kept on unmapped cells", t0, view))
            continue
        report = out.add_patch(patch)
        rows.append(_row(k, target, "merged", t0, view, points=len(patch), cells_new=report.n_new))
    device.move(zoom=ZOOM_MIN_M)
    return MonocularFill(map=out, log=pd.DataFrame(rows, columns=list(FILL_COLUMNS)), stop_reason=stop,
                         parameters={"field_rad": list(field), **asdict(options), "grid": list(options.grid)},
                         views=views)
