# SPDX-License-Identifier: GPL-3.0-or-later
"""Blender glue: moves data between bpy and numpy arrays; owns every side effect."""
