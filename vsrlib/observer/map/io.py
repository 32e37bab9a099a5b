"""The composite map's files: ``.npz`` (save and load, versioned) and ASCII PLY (export).

An ``.npz`` holds the grid parameters, the merge history and the mapped cells only (a
``meta`` JSON entry with ``format_version``, then ``rows``, ``cols`` and the cells'
arrays, :data:`vsrlib.observer.map.surface_map.CELL_ARRAYS`); loading rebuilds the
exact grid. The PLY file is for viewers: points with weight and provenance, and the
triangles of :meth:`~vsrlib.observer.map.surface_map.SurfaceMap.to_mesh`. Both are
written atomically.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5, step 3.3 (the composite
   map).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from vsrlib.common.files import atomic_write_text, save_array
from vsrlib.observer.map.patch import CUES
from vsrlib.observer.map.surface_map import CELL_ARRAYS, MergeReport, SurfaceMap

__all__ = ["MAP_FORMAT_VERSION", "save_map", "load_map", "write_ply"]

MAP_FORMAT_VERSION = 1
"""Version of the ``.npz`` layout written by :func:`save_map`; :func:`load_map` reads only this one."""

_GRID_KEYS = ("azimuth_min", "elevation_max", "shape", "resolution", "relative_tolerance", "discontinuity")


def save_map(surface_map: SurfaceMap, path) -> Path:
    """Save a map to ``path`` (``.npz``, atomically): grid parameters and mapped cells only.

    Parameters
    ----------
    surface_map : SurfaceMap
    path : str or Path
        Must end in ``.npz``.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ValueError
        ``path`` does not end in ``.npz``.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"a surface map is saved as .npz, got {str(path)!r}")
    meta = {"format_version": MAP_FORMAT_VERSION, "azimuth_min": surface_map.azimuth_min,
            "elevation_max": surface_map.elevation_max, "shape": list(surface_map.shape),
            "resolution": surface_map.resolution, "relative_tolerance": surface_map.relative_tolerance,
            "discontinuity": surface_map.discontinuity, "fusion": surface_map.fusion,
            "history": [h.as_dict() for h in surface_map.history]}
    return save_array(path.parent, path.stem, meta=np.array(json.dumps(meta)), **surface_map.mapped_cells())


def load_map(path) -> SurfaceMap:
    """Load a map written by :func:`save_map`.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    SurfaceMap
        The same grid, cells and history.

    Raises
    ------
    ValueError
        The file cannot be read, is not a surface map, or has another format version.
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read a surface map: {e}") from None
    with data:
        if "meta" not in data:
            raise ValueError(f"{path}: not a surface map file (no 'meta' entry)")
        meta = json.loads(str(data["meta"]))
        if meta.get("format_version") != MAP_FORMAT_VERSION:
            raise ValueError(f"{path}: surface map format {meta.get('format_version')!r}, "
                             f"this code reads {MAP_FORMAT_VERSION}")
        cells = {name: data[name] for name in ("rows", "cols") + CELL_ARRAYS}
        # a map saved before fusion was an option fused by confidence
        return SurfaceMap.from_mapped_cells(cells, **{key: meta[key] for key in _GRID_KEYS},
                                            history=[MergeReport(**h) for h in meta["history"]],
                                            fusion=meta.get("fusion", "confidence"))


def _ply_header(n_vertices: int, n_faces: int | None) -> list[str]:
    """Header lines of the map's PLY file; ``n_faces`` None for points only."""
    header = [
        "ply", "format ascii 1.0",
        "comment vsr composite surface map, home frame (x right, y down, z forward), metres",
        "comment cue index: " + " ".join(f"{i}={name}" for i, name in enumerate(CUES)),
        f"element vertex {n_vertices}",
        "property double x", "property double y", "property double z",
        "property float weight", "property int fixation", "property uchar cue",
    ]
    if n_faces is not None:
        header += [f"element face {n_faces}", "property list uchar int vertex_indices"]
    header.append("end_header")
    return header


def write_ply(surface_map: SurfaceMap, path, *, faces: bool = True) -> Path:
    """Write a map as an ASCII PLY file (atomically).

    Vertices carry x, y, z (m, home frame), ``weight`` (summed confidence),
    ``fixation`` and ``cue`` (index into CUES, listed in a comment); with ``faces``, the
    triangles of :meth:`~vsrlib.observer.map.surface_map.SurfaceMap.to_mesh` follow.

    Parameters
    ----------
    surface_map : SurfaceMap
    path : str or Path
    faces : bool
        Write the triangles too (default) or the points only.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    vertices, tri = surface_map.to_mesh()
    if not faces:
        tri = np.zeros((0, 3), np.int64)
    mp = surface_map.points()
    buf = io.StringIO()
    buf.write("\n".join(_ply_header(len(vertices), len(tri) if faces else None)) + "\n")
    # str % tuple over tolist() columns: about twice as fast as np.savetxt
    columns = (vertices[:, 0].tolist(), vertices[:, 1].tolist(), vertices[:, 2].tolist(),
               mp.weight.tolist(), mp.fixation.tolist(), mp.cue.tolist())
    for line in map("%.10g %.10g %.10g %.6g %d %d\n".__mod__, zip(*columns)):
        buf.write(line)
    if faces:
        for line in map("3 %d %d %d\n".__mod__, zip(*(tri[:, k].tolist() for k in range(3)))):
            buf.write(line)
    atomic_write_text(path, buf.getvalue())
    return path
