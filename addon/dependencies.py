# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's one dependency beyond Blender: numpy.

Blender's own builds bundle numpy, but some distribution builds do not (Debian's ``blender``
package neither bundles nor depends on it). The add-on still registers there, so it can say
what is missing: once when it is enabled (console, a popup and its Preferences entry), from
every operator and in the sidebar panel. Nothing that needs numpy is imported before
:func:`missing` has said it is there.
"""

from __future__ import annotations

import sys

import bpy

NUMPY_MISSING = ("Mocap IK needs numpy, which this Blender's Python does not have: install it "
                 "(apt-get install python3-numpy on Debian/Ubuntu builds) and restart Blender")
#: The same, cut into lines that fit a 230 px sidebar.
NUMPY_MISSING_LINES = ("numpy is missing: Mocap IK", "cannot work without it.", "Install it and restart:",
                       "apt-get install", "python3-numpy", "(Debian/Ubuntu builds)")


def missing() -> str:
    """The error message when numpy cannot be imported, else ""."""
    if "numpy" in sys.modules:  # the usual case: already imported, nothing to look up
        return ""
    try:
        import numpy  # noqa: F401
    except ImportError:
        return NUMPY_MISSING
    return ""


class MOCAP_IK_AP_preferences(bpy.types.AddonPreferences):
    """The add-on's entry in Preferences > Add-ons: says whether numpy was found."""

    bl_idname = __name__.rpartition(".")[0]  # the add-on's package (mocap_ik, bl_ext.<repo>.mocap_ik, ...)

    def draw(self, _context: bpy.types.Context) -> None:
        problem = missing()
        if not problem:
            self.layout.label(text="numpy found: ready", icon='CHECKMARK')
            return
        col = self.layout.column(align=True)
        col.alert = True
        col.label(text=problem, icon='ERROR')


def _popup_missing() -> None:
    """One popup right after the add-on is enabled in a window (a timer: register() has no window)."""
    wm = bpy.context.window_manager
    if wm is None or not wm.windows:
        return None

    def draw(menu: bpy.types.UIPopupMenu, _context: bpy.types.Context) -> None:
        for line in NUMPY_MISSING_LINES:
            menu.layout.label(text=line)

    with bpy.context.temp_override(window=wm.windows[0]):
        wm.popup_menu(draw, title="Mocap IK", icon='ERROR')
    return None


def register() -> None:
    """Register the preferences entry; with numpy missing, say so once (console, and a popup in a window)."""
    bpy.utils.register_class(MOCAP_IK_AP_preferences)
    problem = missing()
    if problem:
        print(f"Error: {problem}", file=sys.stderr, flush=True)
        if not bpy.app.background:
            bpy.app.timers.register(_popup_missing, first_interval=0.2)


def unregister() -> None:
    """Remove the preferences entry and a pending popup."""
    if bpy.app.timers.is_registered(_popup_missing):
        bpy.app.timers.unregister(_popup_missing)
    bpy.utils.unregister_class(MOCAP_IK_AP_preferences)
