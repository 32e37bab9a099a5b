"""Off-screen pyvista pictures, drawn in a child process.

A missing or broken OpenGL stack can crash VTK or hang it rather than raise; drawn
inside a notebook's kernel, that takes the kernel down (JupyterLab then shows a dead
kernel and the cells after it never run). So every pyvista picture of the study is
drawn by a child Python process with a time limit: the caller gets PNG bytes, or
None and a note saying why, and draws its matplotlib view instead.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["render_png", "RENDER_TIMEOUT_S"]

# a first VTK start on a loaded two-core machine takes a few seconds; a hang is cut here
RENDER_TIMEOUT_S = 120.0

_SCRIPT = """
import json, sys
import numpy as np
import pyvista
try:
    from vtkmodules.vtkCommonCore import vtkLogger
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
except Exception:
    pass
pyvista.OFF_SCREEN = True
data = np.load(sys.argv[1])
spec = json.loads(sys.argv[2])
if "faces" in data.files:
    tri = data["faces"]
    shape = pyvista.PolyData(data["points"], np.column_stack([np.full(len(tri), 3), tri]).ravel())
else:
    shape = pyvista.PolyData(data["points"])
shape[spec["scalar_title"]] = data["scalars"]
plotter = pyvista.Plotter(off_screen=True, window_size=spec["window_size"])
plotter.add_mesh(shape, scalars=spec["scalar_title"], cmap=spec["cmap"], point_size=spec["point_size"],
                 render_points_as_spheres=False, scalar_bar_args={"title": spec["scalar_title"]})
if "marker" in data.files:
    plotter.add_points(data["marker"].reshape(1, 3), color="red", point_size=14.0, render_points_as_spheres=True)
if spec["axes"]:
    plotter.add_axes()
if spec["camera_position"] is not None:
    plotter.camera_position = [tuple(v) for v in spec["camera_position"]]
else:
    plotter.view_vector(spec["view_vector"], viewup=spec["view_up"])
plotter.screenshot(sys.argv[3])
plotter.close()
print(pyvista.__version__)
"""


def _check_inputs(points, scalars, faces, marker):
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3 or not len(points):
        raise ValueError(f"points must be a non-empty (N, 3) array, got shape {points.shape}")
    scalars = np.asarray(scalars, float).ravel()
    if scalars.shape != (len(points),):
        raise ValueError(f"scalars must have one value per point ({len(points)}), got {scalars.shape[0]}")
    arrays = {"points": points, "scalars": scalars}
    if faces is not None and len(faces):
        faces = np.asarray(faces, np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= len(points):
            raise ValueError(f"faces must be (M, 3) indices into the {len(points)} points")
        arrays["faces"] = faces
    if marker is not None:
        arrays["marker"] = np.asarray(marker, float).reshape(3)
    return arrays


def render_png(points, scalars, *, scalar_title: str, faces=None, marker=None, camera_position=None,
               view_vector=(-0.5, -1.0, 0.8), view_up=(0.0, 0.0, 1.0), cmap: str = "viridis",
               point_size: float = 2.0, window_size=(900, 700), axes: bool = False,
               timeout_s: float = RENDER_TIMEOUT_S) -> tuple[bytes | None, str]:
    """An off-screen pyvista picture of points (or a triangle mesh), drawn in a child process.

    Parameters
    ----------
    points : (N, 3) array_like, m
        In the frame the picture is drawn in (the callers pass x, depth, up).
    scalars : (N,) array_like
        Coloured with ``cmap``; the colour bar is titled ``scalar_title``.
    faces : (M, 3) array_like of int, optional
        Triangles (indices into ``points``); without them the points are drawn.
    marker : (3,) array_like, optional
        One point drawn as a red sphere (the fixation point).
    camera_position : sequence of three (3,) points, optional
        pyvista's (eye, focal point, view up); else the view looks along ``view_vector``.
    window_size : (2,) int, px
        Width and height of the picture.
    timeout_s : float, s
        The child is stopped after this long (a hung OpenGL stack).

    Returns
    -------
    png : bytes or None
        None when pyvista is missing or could not draw here.
    note : str
        ``"pyvista <version>"``, or ``"pyvista not available here (<why>)"``.
    """
    arrays = _check_inputs(points, scalars, faces, marker)
    if importlib.util.find_spec("pyvista") is None:
        return None, "pyvista not available here (the package is not installed)"
    spec = {"scalar_title": scalar_title, "cmap": cmap, "point_size": float(point_size),
            "window_size": [int(v) for v in window_size], "axes": bool(axes),
            "camera_position": None if camera_position is None else np.asarray(camera_position, float).tolist(),
            "view_vector": [float(v) for v in view_vector], "view_up": [float(v) for v in view_up]}
    with tempfile.TemporaryDirectory() as tmp:
        data, target = Path(tmp) / "shape.npz", Path(tmp) / "render.png"
        np.savez(data, **arrays)
        try:
            done = subprocess.run([sys.executable, "-c", _SCRIPT, str(data), json.dumps(spec), str(target)],
                                  capture_output=True, text=True, timeout=timeout_s,
                                  env={**os.environ, "PYVISTA_OFF_SCREEN": "true"})
        except subprocess.TimeoutExpired:
            return None, f"pyvista not available here (the off-screen render took over {timeout_s:g} s)"
        if done.returncode != 0 or not target.is_file():
            last = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
            return None, f"pyvista not available here ({last[:200]})"
        return target.read_bytes(), f"pyvista {done.stdout.strip()}"
