"""Shared fixtures: the lab scene of Figure 4 and a virtual head looking at it.

Keep this small and generic; it is shared by every engineer's tests.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene

REPO = Path(__file__).resolve().parents[1]
LAB_SCENE_PATH = REPO / "scenes" / "lab.toml"
LAB_SEED = 7


@pytest.fixture(scope="session")
def lab_scene():
    """The lab scene (``scenes/lab.toml``), loaded once per session (treat as read-only)."""
    return load_scene(LAB_SCENE_PATH)


@pytest.fixture
def lab_world(lab_scene):
    """A fresh :class:`VirtualHead` on the lab scene: seed 7, default noise (1 grey
    level), default state (pan, tilt, vergence 0; 17.5 mm; f/1.4; focus 500)."""
    return VirtualHead(lab_scene, seed=LAB_SEED)
