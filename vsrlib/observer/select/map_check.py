"""Checking a target against the map before the right camera is focused (Sections 5 and 6.3).

Step 1 of the loop ends with this check. The head aims at the target chosen on the
map's border at 105 mm and the *left* camera ranges its centre by focus; before the right
camera is focused, the point found is compared with the composite map
(:func:`map_occlusion_check`, built on
:func:`vsrlib.observer.map.occlusion.line_of_sight_blocked`). If the map hides it from
the right camera (or hides its horizontal neighbourhood, half a focus-grid cell either
side, from either camera), the occlusion is *found by the map*, and the loop "rotates
again": Section 6.3, "the system compares this scene location with its internal surface
map, and detects the occlusion before focusing the right camera. The system rotates
again to the left".

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 (step 1) and 6.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsrlib.common.head import camera2home
from vsrlib.common.transforms import rotation_y
from vsrlib.common.validate import check_number
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.observer.cues.vergence import aim_at
from vsrlib.observer.fixate import fixation as fixmod
from vsrlib.observer.map.occlusion import line_of_sight_blocked
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["MapCheck", "map_occlusion_check"]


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
    angles = np.linspace(-clearance, clearance, samples) if samples > 1 and clearance > 0 else np.zeros(1)
    o, R = left_cam2home[:3, 3], left_cam2home[:3, :3]
    rays = np.stack([R @ rotation_y(a) @ np.array([0.0, 0.0, 1.0]) for a in angles])
    return o + range_m * rays, angles


def _first_hidden(surface_map: SurfaceMap, state, seen: np.ndarray, clearance: float, samples: int):
    """(side, occluded point, blocking point) of the first camera the map hides a sample from, or None.

    The right camera is asked about every sample (the seen point and its neighbours),
    the left one about the neighbours only (it saw the centre itself).
    """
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
            occluded = test[first].copy()
            blocker = _nearest_occluder(surface_map.to_point_cloud(), cams[name][:3, 3], occluded,
                                        surface_map.resolution, 0.05)
            return name, occluded, blocker
    return None


def map_occlusion_check(device, calibration: LensCalibration, surface_map: SurfaceMap, target_home, *,
                        clearance: float = math.radians(1.1), samples: int = 5,
                        zoom_m: float = fixmod.FIXATION_ZOOM_M, f_number: float = fixmod.FIXATION_F_NUMBER,
                        focus_options: dict | None = None) -> MapCheck:
    """Aim at a target, range the left image centre by focus, and ask the map (Section 6.3).

    The head is aimed at the target with symmetric vergence
    (:func:`vsrlib.observer.cues.vergence.aim_at`), both lenses zoomed to ``zoom_m`` at
    ``f_number``; the left camera finds the range along its optical axis by focus
    (:func:`vsrlib.observer.fixate.fixation.initial_target_from_left_centre`). The point found is
    compared with the composite map before the right camera is focused: if the map
    holds surface on the right camera's line of sight to it, nearer than the point
    (:func:`vsrlib.observer.map.occlusion.line_of_sight_blocked`), the right camera cannot see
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
        Half-width of the neighbourhood checked, 0..10 deg (0 checks the seen point only).
    samples : int
        Points across the neighbourhood, 1..101 (odd numbers include the centre).
    zoom_m, f_number : float
        Lens settings of the check (the fixation's, 105 mm f/2.8 by default).
    focus_options : dict, optional
        Passed to :func:`vsrlib.observer.cues.focus_search.search_focus`.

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
    clearance = check_number("clearance", clearance, lo=0.0, hi=math.radians(10.0))
    samples = check_number("samples", samples, lo=1, hi=101, integer=True)
    target = np.asarray(target_home, float)
    aim = aim_at(target)
    frames0 = device.frames_grabbed
    device.move(**aim.command())
    seen, estimate = fixmod.initial_target_from_left_centre(device, calibration, zoom_m=zoom_m, f_number=f_number,
                                                           focus_options=focus_options)
    state = device.state
    hidden = _first_hidden(surface_map, state, seen, clearance, samples) \
        if seen is not None and surface_map.n_mapped else None
    side, occluded, blocker = hidden if hidden is not None else ("", None, None)
    return MapCheck(target_home=target, seen_point_home=seen, left_range_m=float(estimate.range_m),
                    blocked=hidden is not None, blocked_side=side, occluded_point_home=occluded,
                    blocking_point_home=blocker, state=state, frames=device.frames_grabbed - frames0)
