# SPDX-License-Identifier: GPL-3.0-or-later
"""Mocap IK: BVH import and a damped-least-squares IK solver for the left hand.

This file only composes the modules that register classes; it holds no logic.
"""

bl_info = {
    "name": "Mocap IK",
    "author": "Mocap IK developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "File > Import/Export > Motion Capture for Mocap IK (.bvh); View3D > Sidebar > Mocap IK",
    "description": "Import BVH motion capture and make the left hand reach a target with a DLS IK solver",
    "category": "Animation",
}

from . import (  # noqa: E402  (bl_info 1st)
    cli,
    dependencies,
    live,
    ops_chain,
    ops_edits,
    ops_export,
    ops_import,
    panels,
    properties,
)

_modules = (dependencies, properties, live, ops_import, ops_export, ops_chain, ops_edits, panels, cli)


def register() -> None:
    """Register every module in order."""
    for module in _modules:
        module.register()


def unregister() -> None:
    """Unregister every module in reverse order."""
    for module in reversed(_modules):
        module.unregister()
