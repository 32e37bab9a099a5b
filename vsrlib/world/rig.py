"""The focus-calibration rig of Section 6.1: a test object at known distances.

"To derive a mapping from focus settings to depth, a test object was placed at a
sequence of known distances from one camera." The rig builds, for each distance, a
world in which the target of ``scenes/calibration.toml`` (a textured frontal plane)
stands at that distance; the observer's calibration (:func:`vsrlib.observer.cues.focus_calibration.calibrate_focus`)
is handed only each world's ``.device`` and the nominal distance.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 6.1.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from vsrlib.common.head import HeadState
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import SceneError, load_scene, scene_from_dict

CALIBRATION_SCENE = Path(__file__).resolve().parents[2] / "scenes" / "calibration.toml"
"""The calibration target scene file (a frontal textured plane)."""


def check_target_distance(distance_m) -> float:
    """``distance_m`` as a float of metres within the rig's range 0.2..50 m, or a clear error."""
    if isinstance(distance_m, bool) or not isinstance(distance_m, (int, float, np.integer, np.floating)):
        raise TypeError(f"target distance must be a number of metres, got {type(distance_m).__name__} {distance_m!r}")
    d = float(distance_m)
    if not math.isfinite(d) or not 0.2 <= d <= 50.0:
        raise ValueError(f"target distance {distance_m!r} m is outside the calibration rig's range 0.2..50 m")
    return d


def calibration_rig(distance_m: float, *, seed: int = 0, noise_sigma: float = 1.0, texture_seed: int | None = None,
                    scene_path=None, state: HeadState | None = None, focus_motor=None) -> VirtualHead:
    """A virtual head in front of the calibration target placed at ``distance_m``.

    The target (``scenes/calibration.toml``) is moved to the frontal plane z = distance_m
    of the home frame, so with pan 0 and parallel axes each camera sees it at depth
    ``distance_m`` along its optical axis (the lenses are 0.14 m either side of the axis).

    Parameters
    ----------
    distance_m : float
        Target distance (m), 0.2..50.
    seed : int
        Image noise seed.
    noise_sigma : float
        Read noise (grey levels).
    texture_seed : int, optional
        Replaces the target's texture seed (a different surface pattern).
    scene_path : path, optional
        Scene file of the target (default :data:`CALIBRATION_SCENE`); its first object
        must be a plane facing the cameras.
    state : HeadState, optional
        Initial head state.
    focus_motor : FocusMotor or BowedFocusMotor, optional
        The true (hidden) focus motor; default the world's built-in one. A
        :class:`vsrlib.world.focus_motor.BowedFocusMotor` tests the calibration with a law
        that is not the fitted model's form.

    Returns
    -------
    VirtualHead
        The world; give the observer only its ``.device``.
    """
    d = check_target_distance(distance_m)
    path = Path(scene_path) if scene_path is not None else CALIBRATION_SCENE
    load_scene(path)  # validates the file with its own error messages
    data = tomllib.loads(path.read_text())
    target = data["objects"][0]
    if target.get("type") != "plane":
        raise SceneError(f"{path}: objects[0] must be the target plane, got type {target.get('type')!r}")
    target["corner"] = [float(target["corner"][0]), float(target["corner"][1]), d]
    if texture_seed is not None:
        target.setdefault("texture", {})["seed"] = int(texture_seed)
    scene = scene_from_dict(data, source=f"{path} (target at {d} m)")
    return VirtualHead(scene, seed=seed, noise_sigma=noise_sigma, state=state, focus_motor=focus_motor)


def calibration_target(*, seed: int = 0, noise_sigma: float = 1.0, texture_seed: int | None = None,
                       scene_path=None, focus_motor=None):
    """A ``place_target(distance_m) -> HeadDevice`` for :func:`vsrlib.observer.cues.focus_calibration.calibrate_focus`.

    Each placement is a new world with its own noise seed (derived from ``seed`` and the
    distance in millimetres), so no two placements share noise; ``focus_motor`` is the
    hidden motor of every placement (see :func:`calibration_rig`).
    """
    def place_target(distance_m: float):
        d = check_target_distance(distance_m)
        world = calibration_rig(d, seed=int(seed) * 100_003 + int(round(d * 1000)), noise_sigma=noise_sigma,
                                texture_seed=texture_seed, scene_path=scene_path, focus_motor=focus_motor)
        return world.device

    return place_target
