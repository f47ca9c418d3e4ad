# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH import operator (File > Import and the sidebar button)."""

from __future__ import annotations

import bpy

classes: tuple[type, ...] = ()

register, unregister = bpy.utils.register_classes_factory(classes)
