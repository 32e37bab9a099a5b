"""What the field of interest is made of, and where a map's coverage is lost (ground truth).

Coverage (:func:`vsrlib.evaluate.mapping.coverage`) is a share of the field's directions
from home that meet a surface. Part of a field can be out of reach of every passive cue:
a surface without texture (contrast 0) gives focus no criterion peak and stereo nothing
to match, whatever the head does. So a coverage bound asked of every scene is read
beside the scene's composition:

* :func:`field_composition`: per object, its share of the field's surface directions (the
  same cells and centre rays as the coverage's denominator) and its texture contrast;
* :func:`textured_bound`: one minus the share on untextured surfaces, the most any
  passive observer could cover;
* :func:`coverage_loss`: with a map's per-object coverage (the sweep's
  ``coverage_by_object.<name>``), the share of the field each object holds, covers and
  loses, largest loss first -- where the next improvement has to come from.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3 (focus needs image
   detail) and 6.3 (the field mapped).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from vsrlib.evaluate.reconstruction import field_objects
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.world.scene import Scene

__all__ = ["COMPOSITION_COLUMNS", "field_composition", "textured_bound", "coverage_loss"]

COMPOSITION_COLUMNS = ("object", "type", "texture_contrast", "field_share")


def field_composition(scene: Scene, *, field=FIELD_OF_INTEREST_RAD, surface_map: SurfaceMap | None = None
                      ) -> pd.DataFrame:
    """Per object, the share of the field's surface directions it holds (the true first surface).

    Parameters
    ----------
    scene : Scene
    field : (az_min, az_max, el_min, el_max), rad
        Default the field of interest, azimuth -30..30 deg, elevation -10..10 deg.
    surface_map : SurfaceMap, optional
        The grid whose cell centres are the field's directions (default the loop's map:
        0.1 deg cells).

    Returns
    -------
    pandas.DataFrame
        :data:`COMPOSITION_COLUMNS`, one row per object of the scene in its order:
        ``field_share`` (0..1; the shares sum to 1 over the objects) and the object's
        ``texture_contrast`` (relative, 0..1) and primitive ``type``.

    Raises
    ------
    TypeError
        ``scene`` is not a Scene.
    ValueError
        No direction of the field meets a surface.
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a vsrlib.world.scene.Scene, got {type(scene).__name__}")
    grid = surface_map if surface_map is not None else SurfaceMap()
    _, _, ids = field_objects(grid, scene, field)
    hit = ids[ids >= 0]
    if not hit.size:
        raise ValueError("no direction of the field meets a surface of the scene: its composition is undefined")
    counts = np.bincount(hit, minlength=len(scene.objects))
    return pd.DataFrame({"object": scene.object_names, "type": [o.type_name for o in scene.objects],
                         "texture_contrast": [float(o.texture.contrast) for o in scene.objects],
                         "field_share": counts / hit.size}, columns=list(COMPOSITION_COLUMNS))


def textured_bound(composition: pd.DataFrame, *, max_contrast: float = 0.0) -> float:
    """The share of the field on surfaces with texture contrast above ``max_contrast``.

    No passive cue measures a surface without texture: this is the highest coverage any
    observer of these cues could reach (a bound, not an estimate of what one will).

    Parameters
    ----------
    composition : pandas.DataFrame
        From :func:`field_composition`.
    max_contrast : float
        Surfaces with contrast at most this count as untextured (default 0: only blank
        ones; a faint texture is hard, not impossible).
    """
    if isinstance(max_contrast, bool) or not isinstance(max_contrast, (int, float)) or not 0 <= max_contrast < 1:
        raise ValueError(f"max_contrast must be a relative contrast 0 <= c < 1, got {max_contrast!r}")
    textured = composition["texture_contrast"].to_numpy(float) > max_contrast
    return float(composition["field_share"].to_numpy(float)[textured].sum())


def coverage_loss(composition: pd.DataFrame, coverage_by_object: dict) -> pd.DataFrame:
    """Per object of the field: its share, the share covered and the share lost, largest loss first.

    Parameters
    ----------
    composition : pandas.DataFrame
        From :func:`field_composition`.
    coverage_by_object : dict
        ``{object name: covered fraction of its own field directions (0..1)}``, e.g. the
        medians over seeds of the sweep's ``coverage_by_object.<name>``; an object left out
        (or NaN) with a share of the field is an error.

    Returns
    -------
    pandas.DataFrame
        The composition's columns and ``covered`` (its fraction covered), ``covered_share``
        (= field_share x covered) and ``lost_share`` (= field_share - covered_share), for
        the objects holding part of the field; ``covered_share`` sums to the coverage.

    Raises
    ------
    ValueError
        An object holding part of the field has no coverage.
    """
    frame = composition[composition["field_share"] > 0].copy()
    covered = [coverage_by_object.get(name, math.nan) for name in frame["object"]]
    missing = [n for n, c in zip(frame["object"], covered) if c is None or not math.isfinite(float(c))]
    if missing:
        raise ValueError(f"coverage_by_object has no coverage for {missing}, which hold part of the field")
    frame["covered"] = np.asarray(covered, float)
    frame["covered_share"] = frame["field_share"] * frame["covered"]
    frame["lost_share"] = frame["field_share"] - frame["covered_share"]
    return frame.sort_values("lost_share", ascending=False, kind="stable").reset_index(drop=True)
