"""The world/observer rule, enforced: import contracts and a device that hides the world."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vsrlib.observer.device import HeadDevice
from vsrlib.world.render import GroundTruth, VirtualHead
from vsrlib.world.scene import Scene

REPO = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint(root: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([str(LINT_IMPORTS), "--config", str(root / "pyproject.toml"), "--no-cache"],
                          cwd=root, env=env, capture_output=True, text=True, timeout=300)


def test_import_contracts_are_kept():
    result = _lint(REPO)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.mark.parametrize("module, forbidden", [
    ("observer/loop.py", "from vsrlib.world import render as _render"),
    ("observer/cues/focus_search.py", "import vsrlib.evaluate.focus"),
    ("world/scene.py", "from vsrlib.observer.map import surface_map as _map"),
    ("common/head.py", "from vsrlib.observer.cues import calibration as _cal"),
])
def test_a_forbidden_import_breaks_a_contract(tmp_path, module, forbidden):
    """A copy of the package with one forbidden import added fails lint-imports."""
    shutil.copytree(REPO / "vsrlib", tmp_path / "vsrlib", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    path = tmp_path / "vsrlib" / module
    path.write_text(path.read_text() + f"\n{forbidden}\n")
    result = _lint(tmp_path)
    assert result.returncode != 0, result.stdout
    assert "BROKEN" in result.stdout and "0 broken" not in result.stdout


def test_device_is_a_head_device_and_hides_the_world(lab_scene):
    world = VirtualHead(lab_scene, seed=0)
    device = world.device
    assert isinstance(device, HeadDevice)
    hidden = (VirtualHead, GroundTruth, Scene)
    for name, value in vars(device).items():
        assert not isinstance(value, hidden), name
        assert not isinstance(getattr(value, "__self__", None), hidden), f"device.{name} is a bound method of the world"
    image = device.grab("left", (0, 0, 8, 8))
    assert image.dtype == np.uint8 and image.shape == (8, 8) and device.frames_grabbed == 1


def _function_lengths(package: Path):
    """(lines of code after the docstring, 'path:name') of every function in ``package``."""
    import ast

    for path in sorted(package.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = node.body
                if isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
                        and isinstance(body[0].value.value, str):
                    if len(body) == 1:
                        continue
                    body = body[1:]
                yield node.end_lineno - body[0].lineno + 1, f"{path.relative_to(package.parent)}:{node.name}"


def test_functions_fit_on_a_screen():
    """No function of vsrlib is over 60 lines of code (docstring excluded): a reader can hold it."""
    long = sorted((n, name) for n, name in _function_lengths(REPO / "vsrlib") if n > 60)
    assert not long, long
