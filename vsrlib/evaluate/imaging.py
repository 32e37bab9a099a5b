"""Evaluation of the virtual imaging system itself against ground truth (notebook 01).

Two checks of the world that the rest of the study stands on:

* :func:`left_centre_visibility`: the starting situation of the paper's run
  (Section 6.3, Figure 5): the scene point at the centre of the left image, and
  whether the right camera can see it, proven by ray casting on the analytic scene.
* :func:`defocus_check`: the thin-lens blur of rendered images measured against the
  formula c = D |s - v| / v (Section 2.3), on a textured frontal plane. The blur is
  measured by fitting a disk operator implemented here (:func:`disk_blur_fft`, an
  exact jinc transfer function applied by FFT), independently of the renderer's own
  kernels.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3, 6.1 and 6.3.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import pandas as pd
from scipy.optimize import minimize_scalar
from scipy.special import j1

from vsrlib.common.head import HeadState, camera2home, command
from vsrlib.common.optics import PIXEL_PITCH_M, SENSOR_PX, project
from vsrlib.world.render import GroundTruth, VirtualHead, centre_window
from vsrlib.world.scene import Scene, scene_from_dict
from vsrlib.common.transforms import invert_transform, transform_points

__all__ = [
    "first_hit",
    "left_centre_visibility",
    "disk_blur_fft",
    "measure_blur_diameter",
    "frontal_plane_scene",
    "distances_for_blur",
    "defocus_check",
]

_SIGHT_TOLERANCE_M = 1e-6   # a hit this close to the target point is the target itself


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise ValueError(f"direction must be a finite non-zero 3-vector, got {v.tolist()}")
    return v / n


def first_hit(scene: Scene, origin_home, toward_home) -> dict:
    """The first scene point on the ray from ``origin_home`` through ``toward_home``.

    Parameters
    ----------
    scene : Scene
    origin_home, toward_home : (3,) array_like, m
        Ray origin and a second point fixing its direction, home frame.

    Returns
    -------
    dict
        ``P_home`` ((3,) float, m; NaN on a miss), ``object`` (name or None),
        ``range_m`` (distance from the origin, inf on a miss), ``normal_home``.
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a vsrlib.world.scene.Scene, got {type(scene).__name__}")
    origin = np.asarray(origin_home, float).reshape(3)
    direction = _unit(np.asarray(toward_home, float).reshape(3) - origin)
    hit = scene.raycast(origin, direction[None])
    t = float(hit.t[0])
    obj = int(hit.object_id[0])
    return {
        "P_home": origin + direction * t if obj >= 0 else np.full(3, np.nan),
        "object": scene.object_names[obj] if obj >= 0 else None,
        "range_m": t,
        "normal_home": hit.normal[0].copy(),
    }


def left_centre_visibility(truth: GroundTruth, state: HeadState) -> dict:
    """Is the scene point at the left image centre visible to the right camera?

    The left camera's optical axis (the ray through the principal point) is cast
    into the scene; its first hit ``P_home`` is the point imaged at the left centre.
    The right camera sees ``P_home`` only if (1) it projects inside the right
    image, (2) the surface at ``P_home`` faces the right optic point, and (3) the
    segment from the right optic point to ``P_home`` meets no other surface first.
    All three are decided on the analytic scene (ray casting), not on images.

    Parameters
    ----------
    truth : GroundTruth
        The world's ground truth (``VirtualHead.truth``).
    state : HeadState
        Head state (e.g. ``VirtualHead.device.state``).

    Returns
    -------
    dict
        ``P_home`` ((3,), m), ``object`` (name of the surface hit), ``range_m``
        (distance from the left optic point, m), ``left_pixel`` ((row, col), the
        principal point), ``right_pixel`` ((row, col) where ``P_home`` projects in
        the right image; may lie off the sensor), ``in_right_field_of_view``,
        ``right_pixel_object`` (the object the right image shows at the pixel
        nearest ``right_pixel``, from the renderer's truth maps; None if off the
        sensor), ``faces_right``, ``blocked`` (bool), ``blocking_object`` (name or None),
        ``blocking_distance_m`` (from the right optic point to the blocking
        surface, NaN if not blocked), ``blocking_point_home``,
        ``right_sight_distance_m`` (right optic point to ``P_home``) and
        ``hidden_from_right`` (not visible for any of the three reasons).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.3 and Figure 5: "the scene point
       which projects onto the center of the left image is occluded from the view
       of the right camera".
    """
    if not isinstance(truth, GroundTruth):
        raise TypeError(f"truth must be a vsrlib.world.render.GroundTruth (VirtualHead.truth), got {type(truth).__name__}")
    if not isinstance(state, HeadState):
        raise TypeError(f"state must be a HeadState, got {type(state).__name__}")
    scene = truth.scene
    left_cam2home = camera2home(state, "left")
    right_cam2home = camera2home(state, "right")
    O_left = left_cam2home[:3, 3]
    axis_home = left_cam2home[:3, 2]
    centre = first_hit(scene, O_left, O_left + axis_home)
    out = {
        "P_home": centre["P_home"], "object": centre["object"], "range_m": centre["range_m"],
        "left_pixel": ((SENSOR_PX - 1) / 2.0, (SENSOR_PX - 1) / 2.0),
    }
    if centre["object"] is None:
        raise ValueError("the left camera's optical axis meets no scene surface; nothing to check")
    P_home = centre["P_home"]
    O_right = right_cam2home[:3, 3]
    sight = P_home - O_right
    sight_distance = float(np.linalg.norm(sight))
    P_right = transform_points(invert_transform(right_cam2home), P_home)
    row, col = project(P_right, state.zoom)
    in_view = bool(np.isfinite(row) and -0.5 <= row <= SENSOR_PX - 0.5 and -0.5 <= col <= SENSOR_PX - 0.5)
    # the hit normal faces the left camera; the right one must be on the same side
    faces_right = bool(np.dot(centre["normal_home"], O_right - P_home) > 0)
    # what the right camera images at that pixel instead (the renderer's own ray casting)
    seen = None
    if in_view:
        r, c = (int(np.clip(np.floor(x + 0.5), 0, SENSOR_PX - 1)) for x in (row, col))
        obj_id = int(truth.maps("right", state, (r, c, 1, 1))["object_id"][0, 0])
        seen = scene.object_names[obj_id] if obj_id >= 0 else None
    block = first_hit(scene, O_right, P_home)
    blocked = bool(block["object"] is not None and block["range_m"] < sight_distance - _SIGHT_TOLERANCE_M)
    out.update({
        "right_pixel": (float(row), float(col)),
        "in_right_field_of_view": in_view,
        "right_pixel_object": seen,
        "faces_right": faces_right,
        "right_sight_distance_m": sight_distance,
        "blocked": blocked,
        "blocking_object": block["object"] if blocked else None,
        "blocking_distance_m": block["range_m"] if blocked else math.nan,
        "blocking_point_home": block["P_home"] if blocked else np.full(3, np.nan),
        "hidden_from_right": bool(blocked or not in_view or not faces_right),
    })
    return out


# --------------------------------------------------------------------- defocus check
def _disk_otf(shape: tuple, diameter_px: float) -> np.ndarray:
    """Transfer function of a uniform disk of diameter ``diameter_px`` on an rfft2 grid."""
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :]
    x = np.pi * float(diameter_px) * np.hypot(fy, fx)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(x > 1e-12, 2.0 * j1(x) / x, 1.0)


def _fft_shape(h: int, w: int, diameter_px: float) -> tuple:
    from scipy.fft import next_fast_len

    pad = int(math.ceil(diameter_px)) + 8
    return (next_fast_len(h + pad, real=True), next_fast_len(w + pad, real=True))


def disk_blur_fft(image, diameter_px: float) -> np.ndarray:
    """Blur an image by a uniform disk of the given diameter, by FFT.

    The disk's exact transfer function 2 J1(pi c rho) / (pi c rho) (rho in cycles per
    pixel) is applied to the image padded with its mean value; this is independent of
    the renderer's kernels and represents sub-pixel disks too.

    Parameters
    ----------
    image : (H, W) array_like
        Grey levels.
    diameter_px : float
        Disk diameter c (px), >= 0; 0 returns the image.

    Returns
    -------
    (H, W) float64 ndarray
    """
    image = np.asarray(image, float)
    if image.ndim != 2:
        raise ValueError(f"image must be 2-D (H, W), got shape {image.shape}")
    c = float(diameter_px)
    if not math.isfinite(c) or c < 0:
        raise ValueError(f"diameter_px must be a finite number >= 0, got {diameter_px!r}")
    if c == 0:
        return image.copy()
    shape = _fft_shape(*image.shape, c)
    mean = image.mean()
    spectrum = np.fft.rfft2(image - mean, s=shape)
    out = np.fft.irfft2(spectrum * _disk_otf(shape, c), s=shape)
    return out[:image.shape[0], :image.shape[1]] + mean


def measure_blur_diameter(blurred, sharp, *, margin: int, max_diameter_px: float = 64.0) -> tuple[float, float]:
    """Fit the disk diameter d minimising || blurred - disk_d * sharp ||.

    Parameters
    ----------
    blurred : (h, w) array_like
        The defocused image of a region.
    sharp : (h + 2 margin, w + 2 margin) array_like
        The all-in-focus image of the same region grown by ``margin`` px on every
        side (light from outside the window blurs into it).
    margin : int
        Margin (px); should be at least ``max_diameter_px / 2 + 4``.
    max_diameter_px : float
        Largest diameter searched (px).

    Returns
    -------
    diameter_px : float
        The fitted diameter (px).
    residual_rms : float
        Root-mean-square residual at the fit (grey levels).

    Notes
    -----
    A coarse scan over 0 and 32 log-spaced diameters from 0.05 px finds the basin;
    a bounded Brent search refines it between the scan's neighbours.
    """
    blurred = np.asarray(blurred, float)
    sharp = np.asarray(sharp, float)
    margin = int(margin)
    h, w = blurred.shape
    if sharp.shape != (h + 2 * margin, w + 2 * margin):
        raise ValueError(f"sharp must have shape {(h + 2 * margin, w + 2 * margin)} (blurred {blurred.shape} "
                         f"grown by margin {margin}), got {sharp.shape}")
    shape = _fft_shape(*sharp.shape, max_diameter_px)
    mean = sharp.mean()
    spectrum = np.fft.rfft2(sharp - mean, s=shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :]
    rho = np.hypot(fy, fx)

    def residual(d: float) -> float:
        x = np.pi * d * rho
        with np.errstate(invalid="ignore", divide="ignore"):
            otf = np.where(x > 1e-12, 2.0 * j1(x) / x, 1.0)
        model = np.fft.irfft2(spectrum * otf, s=shape)[margin:margin + h, margin:margin + w] + mean
        return float(np.mean((blurred - model) ** 2))

    grid = np.concatenate([[0.0], np.geomspace(0.05, max_diameter_px, 32)])
    values = np.array([residual(d) for d in grid])
    k = int(np.argmin(values))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    best = minimize_scalar(residual, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    d, r = (float(best.x), float(best.fun)) if best.fun <= values[k] else (float(grid[k]), float(values[k]))
    return d, math.sqrt(r)


def frontal_plane_scene(distance_m: float, *, texture_seed: int = 11, mean: float = 0.55,
                        contrast: float = 0.3, centre_x_m: float = -0.14) -> Scene:
    """A textured plane z = ``distance_m`` facing the platform, for blur measurements.

    The plane is a square of side 2 ``distance_m`` centred on (``centre_x_m``, 0),
    by default the left camera's optical axis at rest, so that it fills the view.
    The texture defaults to the lab wall's.
    """
    if isinstance(distance_m, bool) or not isinstance(distance_m, (int, float, np.floating)) \
            or not math.isfinite(distance_m) or distance_m <= 0.2:
        raise ValueError(f"distance_m must be a distance in metres greater than 0.2, got {distance_m!r}")
    d = float(distance_m)
    data = {
        "scene": {"name": f"frontal_plane_{d:.4f}m", "units": "m"},
        "objects": [{
            "name": "frontal_plane", "type": "plane",
            "corner": [centre_x_m - d, -d, d], "edge_u": [2 * d, 0.0, 0.0], "edge_v": [0.0, 2 * d, 0.0],
            "texture": {"seed": int(texture_seed), "mean": float(mean), "contrast": float(contrast)},
        }],
    }
    return scene_from_dict(data, source=f"frontal_plane_scene({d!r})")


def _default_world(distance_m: float) -> VirtualHead:
    return VirtualHead(frontal_plane_scene(distance_m), seed=0, noise_sigma=0.0)


def _lens_state(zoom_m: float, f_number: float, focus_step: int) -> HeadState:
    return command(HeadState(), zoom=zoom_m, f_number=f_number, focus=int(focus_step))


def _true_focus(world: VirtualHead, zoom_m: float, focus_distance_m: float):
    step = world.truth.best_focus_step(focus_distance_m, zoom_m)
    return step, float(world.truth.focus_motor.sensor_distance(step, zoom_m))


def _formula_px(u, s, f, N):
    """c = D |s - v| / v with v = 1 / (1/f - 1/u), D = f / N, in pixels (Section 2.3)."""
    u = np.asarray(u, float)
    v = 1.0 / (1.0 / f - 1.0 / u)
    return (f / N) * np.abs(s - v) / v / PIXEL_PITCH_M


def distances_for_blur(blur_px, *, zoom_m: float, f_number: float, focus_distance_m: float,
                       side: str = "both") -> np.ndarray:
    """Plane distances (m) whose true blur is ``blur_px`` at a lens setting.

    The focus motor is set, as in :func:`defocus_check`, to the true step nearest
    ``focus_distance_m``; the lens law is inverted for each blur diameter.

    Parameters
    ----------
    blur_px : (n,) array_like
        Wanted blur diameters (px), > 0.
    zoom_m, f_number, focus_distance_m : float
        Lens setting (focal length in m, f-number, focused distance in m).
    side : {'near', 'far', 'both'}
        Distances nearer than the focused distance, farther, or both.

    Returns
    -------
    (m,) float64 ndarray
        Sorted distances (m); far distances that would need a blur beyond the blur
        at infinity are left out.
    """
    if side not in ("near", "far", "both"):
        raise ValueError(f"side must be one of 'near', 'far', 'both', got {side!r}")
    c = np.asarray(blur_px, float).ravel()
    if c.size == 0 or np.any(~np.isfinite(c)) or np.any(c <= 0):
        raise ValueError(f"blur_px must be positive blur diameters in pixels, got {blur_px!r}")
    state = _lens_state(zoom_m, f_number, 0)
    f, N = state.zoom, state.f_number
    world = _default_world(focus_distance_m)
    _, s = _true_focus(world, f, focus_distance_m)
    D = f / N
    c_m = c * PIXEL_PITCH_M
    out = []
    if side in ("near", "both"):
        v = D * s / (D - c_m[c_m < D])
        out.append(1.0 / (1.0 / f - 1.0 / v))
    if side in ("far", "both"):
        v = D * s / (D + c_m)
        ok = v > f
        out.append(1.0 / (1.0 / f - 1.0 / v[ok]))
    return np.sort(np.concatenate(out))


def defocus_check(distances_m, *, zoom_m: float = 0.105, f_number: float = 2.8,
                  focus_distance_m: float = 2.6, window_size: int = 64, side: str = "left",
                  max_diameter_px: float = 64.0,
                  world_factory: Callable[[float], VirtualHead] | None = None) -> pd.DataFrame:
    """Measure the rendered blur of a textured frontal plane against c = D |s - v| / v.

    For each distance u the plane ``world_factory(u)`` is rendered without noise
    (:meth:`GroundTruth.render`, 8-bit) in a centre window, with the lens at
    ``zoom_m`` and ``f_number`` and the focus motor at the true step nearest
    ``focus_distance_m``; the sensor distance s comes from the true focus motor.
    The measured diameter is the disk (:func:`disk_blur_fft`) that best maps the
    all-in-focus image (:meth:`GroundTruth.sharp_image`) onto the render.

    Parameters
    ----------
    distances_m : (n,) array_like
        Plane distances along the optical axis (m).
    zoom_m, f_number : float
        Focal length (m) and f-number (quantised to motor steps).
    focus_distance_m : float
        Distance (m) the lens is focused at.
    window_size : int
        Side of the centre window measured (px).
    side : {'left', 'right'}
        Camera used.
    max_diameter_px : float
        Largest diameter the fit searches (px).
    world_factory : callable, optional
        ``world_factory(distance_m) -> VirtualHead`` with the plane at that
        distance on the camera's optical axis; default: :func:`frontal_plane_scene`
        without noise.

    Returns
    -------
    pandas.DataFrame
        One row per distance: ``distance_m``, ``focus_step``, ``zoom_m``,
        ``f_number``, ``sensor_distance_m`` (the true s), ``formula_px`` (the
        formula's diameter), ``measured_px`` (the fitted one), ``rel_error``
        (|measured - formula| / formula), ``residual_rms`` (grey levels).

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.3 (lens law and blur).
    """
    distances = np.asarray(distances_m, float).ravel()
    if distances.size == 0 or np.any(~np.isfinite(distances)) or np.any(distances <= 0.2):
        raise ValueError(f"distances_m must be finite distances in metres greater than 0.2, got {distances_m!r}")
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    factory = world_factory or _default_world
    margin = int(math.ceil(max_diameter_px / 2.0)) + 6
    window = centre_window(window_size)
    r0, c0, h, w = window
    padded = (r0 - margin, c0 - margin, h + 2 * margin, w + 2 * margin)
    if padded[0] < 0:
        raise ValueError(f"window_size {window_size} plus a margin of {margin} px for max_diameter_px "
                         f"{max_diameter_px} does not fit on the {SENSOR_PX}-px sensor")
    rows = []
    for u in distances:
        world = factory(float(u))
        if not isinstance(world, VirtualHead):
            raise TypeError(f"world_factory must return a VirtualHead, got {type(world).__name__}")
        probe = _lens_state(zoom_m, f_number, 0)
        step, s = _true_focus(world, probe.zoom, focus_distance_m)
        state = _lens_state(zoom_m, f_number, step)
        depth = world.truth.depth_map(side, state, window)
        rendered = world.truth.render(state, side, window, noise_sigma=0.0).astype(float)
        sharp = world.truth.sharp_image(side, state, padded)
        measured, rms = measure_blur_diameter(rendered, sharp, margin=margin, max_diameter_px=max_diameter_px)
        formula = float(_formula_px(float(np.median(depth)), s, state.zoom, state.f_number))
        rows.append({"distance_m": float(u), "focus_step": int(step), "zoom_m": state.zoom,
                     "f_number": state.f_number, "sensor_distance_m": s, "formula_px": formula,
                     "measured_px": measured, "rel_error": abs(measured - formula) / formula,
                     "residual_rms": rms})
    return pd.DataFrame(rows)
