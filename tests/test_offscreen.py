"""Off-screen pyvista pictures drawn in a child process: a picture, or None and a reason, never a crash."""

import sys

import cv2
import numpy as np
import pytest

from vsrlib.figures import offscreen
from vsrlib.figures.offscreen import render_png


def _plane(n=30):
    g = np.mgrid[0:n, 0:n].astype(float) / n
    points = np.column_stack([g[1].ravel(), np.full(n * n, 2.0), g[0].ravel()])   # x, depth, up
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, c, b]), np.column_stack([b, c, d])])
    return points, faces


def _decode(png):
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def _skip_without_pyvista(png, note):
    if png is None:
        assert note.startswith("pyvista not available here (")
        pytest.skip(note)   # a machine without pyvista or OpenGL: a visible skip, not a silent pass


def test_a_mesh_and_a_marker_are_drawn_at_the_size_asked():
    points, faces = _plane()
    png, note = render_png(points, points[:, 2], scalar_title="up (m)", faces=faces, marker=(0.5, 2.0, 0.5),
                           window_size=(200, 150))
    _skip_without_pyvista(png, note)
    assert note.startswith("pyvista ")
    image = _decode(png)
    assert image.shape[:2] == (150, 200)
    background = np.median(image.reshape(-1, 3), axis=0)
    drawn = np.any(np.abs(image.astype(int) - background) > 30, axis=-1)
    assert 0.02 < drawn.mean() < 0.95
    b, g, r = (image[..., k].astype(int) for k in range(3))
    assert np.any((r > 150) & (g < 80) & (b < 80)), "the red marker is missing"


def test_a_child_that_fails_or_hangs_gives_none_and_says_why(monkeypatch):
    points, _ = _plane(5)
    python = sys.executable
    monkeypatch.setattr(offscreen.sys, "executable", "/bin/false")     # a child that dies at once
    png, note = render_png(points, points[:, 0], scalar_title="x")
    assert png is None and note == "pyvista not available here (exit status 1)"
    monkeypatch.setattr(offscreen.sys, "executable", python)
    monkeypatch.setattr(offscreen, "_SCRIPT", "import time; time.sleep(30)")   # a hung OpenGL stack
    png, note = render_png(points, points[:, 0], scalar_title="x", timeout_s=0.5)
    assert png is None and note == "pyvista not available here (the off-screen render took over 0.5 s)"


def test_without_pyvista_installed_nothing_is_started(monkeypatch):
    points, _ = _plane(5)
    monkeypatch.setattr(offscreen.importlib.util, "find_spec", lambda name: None)
    monkeypatch.setattr(offscreen.subprocess, "run", lambda *a, **k: pytest.fail("a child was started"))
    assert render_png(points, points[:, 0], scalar_title="x") == (
        None, "pyvista not available here (the package is not installed)")


@pytest.mark.parametrize("points, scalars, faces, match", [
    (np.zeros((0, 3)), np.zeros(0), None, r"points must be a non-empty \(N, 3\) array, got shape \(0, 3\)"),
    (np.zeros((4, 2)), np.zeros(4), None, r"points must be a non-empty \(N, 3\) array, got shape \(4, 2\)"),
    (np.zeros((4, 3)), np.zeros(3), None, r"scalars must have one value per point \(4\), got 3"),
    (np.zeros((4, 3)), np.zeros(4), [[0, 1, 4]], r"faces must be \(M, 3\) indices into the 4 points"),
])
def test_bad_inputs_are_refused_before_any_child_starts(points, scalars, faces, match):
    with pytest.raises(ValueError, match=match):
        render_png(points, scalars, scalar_title="s", faces=faces)
