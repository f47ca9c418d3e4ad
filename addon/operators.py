# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators acting on an armature's chain: add target, solve a frame, bake."""

from __future__ import annotations

import bpy

classes: tuple[type, ...] = ()

register, unregister = bpy.utils.register_classes_factory(classes)
