# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared fixtures: register the add-on once, give every test an empty scene.

Works under the pip ``bpy`` module and inside ``blender --background`` (see run.py). Core
tests (``test_core_*``) need no ``bpy``; when it is missing, the Blender fixtures are inert.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_BVH = ROOT.parent / "shared" / "bvh"
HAS_BPY = importlib.util.find_spec("bpy") is not None


def pytest_report_header(config: pytest.Config) -> str:
    if not HAS_BPY:
        return "bpy: not available (core tests only)"
    import bpy

    return f"Blender {bpy.app.version_string} (bpy from {Path(bpy.__file__).parent})"


@pytest.fixture(scope="session", autouse=True)
def addon_registered():
    """Import the add-on package and register it for the whole session."""
    if not HAS_BPY:
        yield None
        return
    import addon

    addon.register()
    yield addon
    addon.unregister()


@pytest.fixture(autouse=True)
def empty_scene(addon_registered):
    """Reset Blender to an empty factory scene before each test (the add-on stays registered)."""
    if HAS_BPY:
        import bpy

        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    yield


@pytest.fixture
def sample_bvh() -> Path:
    """Folder of the clips this project generates itself (never the cwd)."""
    return ROOT / "sample_bvh"


@pytest.fixture
def shared_bvh() -> Path:
    """Folder of real third-party BVH files; skips the test where it is absent."""
    if not SHARED_BVH.is_dir():
        pytest.skip(f"{SHARED_BVH} not present")
    return SHARED_BVH


def shared_bvh_files() -> list[Path]:
    """The real BVH files, for parametrize (empty when the folder is absent)."""
    return sorted(SHARED_BVH.glob("*.bvh")) if SHARED_BVH.is_dir() else []


requires_bpy = pytest.mark.skipif(not HAS_BPY, reason="needs bpy")
