# SPDX-License-Identifier: GPL-3.0-or-later
"""Timeline markers that show the edit windows of an armature: ``[ name`` on the first frame, ``name ]`` on the last.

The markers made are recorded in ``obj.mocap_ik.markers_made`` (scene, name, frame), so a sync removes exactly
those (never a marker the user made) and adds the current ones, in every scene the armature is in.
"""

from __future__ import annotations

import bpy

__all__ = ["sync_edit_markers", "marker_names"]


def marker_names(name: str) -> tuple[str, str]:
    """Names of the markers at the start and at the end of the window of the edit ``name``."""
    return f"[ {name}", f"{name} ]"


def _recorded(obj: bpy.types.Object) -> list[tuple[str, str, int]]:
    return [(m.scene, m.name, m.frame) for m in obj.mocap_ik.markers_made]


def sync_edit_markers(obj: bpy.types.Object) -> None:
    """Put the timeline markers of ``obj``'s edits where their windows are now (and drop stale ones)."""
    for scene_name, name, frame in _recorded(obj):
        scene = bpy.data.scenes.get(scene_name)
        if scene is None:
            continue
        for m in list(scene.timeline_markers):
            if m.name == name and m.frame == frame:
                scene.timeline_markers.remove(m)
                break
    made = []
    for scene in bpy.data.scenes:
        if obj.name not in scene.objects or scene.objects[obj.name] != obj:
            continue
        for edit in obj.mocap_ik.edits:
            for name, frame in zip(marker_names(edit.name), (edit.frame_start, edit.frame_end)):
                scene.timeline_markers.new(name, frame=frame)
                made.append([scene.name, name, frame])
    if _recorded(obj) != [tuple(row) for row in made]:
        recorded = obj.mocap_ik.markers_made
        recorded.clear()
        for scene_name, name, frame in made:
            item = recorded.add()
            item.scene, item.name, item.frame = scene_name, name, frame
