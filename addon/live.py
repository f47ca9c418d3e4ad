# SPDX-License-Identifier: GPL-3.0-or-later
"""Live follow: re-solve the current frame when a target moves or the frame changes.

Two non-persistent handlers (``depsgraph_update_post`` and ``frame_change_post``) exist only
while at least one armature has ``mocap_ik.use_live`` on. Blender drops non-persistent
handlers when another file is loaded, and :func:`unregister` removes them, so nothing is
left behind. A bake suspends them (see :class:`suspended`), and re-entrant calls (posing
the chain triggers another depsgraph update) are ignored.
"""

from __future__ import annotations

import bpy


class _State:
    """Per-session state of the handlers (created in register, dropped in unregister)."""

    def __init__(self) -> None:
        self.busy = False
        self.suspended = 0
        self.last: dict[str, tuple] = {}


_state: _State | None = None


class suspended:
    """Context manager: live follow does nothing inside (used by bake)."""

    def __enter__(self) -> None:
        if _state is not None:
            _state.suspended += 1

    def __exit__(self, *exc) -> None:
        if _state is not None:
            _state.suspended -= 1


def _live_armatures(scene: bpy.types.Scene) -> list[bpy.types.Object]:
    return [o for o in scene.objects if o.type == 'ARMATURE' and o.mocap_ik.use_live and o.mocap_ik.target]


def _on_update(scene: bpy.types.Scene, _depsgraph=None) -> None:
    state = _state
    if state is None or state.busy or state.suspended:
        return
    from .blender import solve
    from .core.errors import MocapIKError

    state.busy = True
    try:
        for obj in _live_armatures(scene):
            target = obj.mocap_ik.target
            key = (scene.frame_current, tuple(round(v, 7) for row in target.matrix_world for v in row),
                   tuple(round(v, 7) for row in obj.matrix_world for v in row))
            if state.last.get(obj.name) == key:
                continue
            state.last[obj.name] = key
            try:
                solve.solve_frame(scene, obj)
            except MocapIKError as err:  # a live drag must never raise; the panel shows the chain error
                print(f"Mocap IK live follow on {obj.name!r}: {err}")
    finally:
        state.busy = False


def _handler_lists() -> tuple[list, list]:
    return bpy.app.handlers.depsgraph_update_post, bpy.app.handlers.frame_change_post


def handlers_installed() -> bool:
    """True when the live-follow handlers are in Blender's handler lists."""
    return any(_on_update in h for h in _handler_lists())


def sync_handlers() -> None:
    """Install the handlers when any armature of any scene has live follow on; remove them otherwise."""
    want = _state is not None and any(_live_armatures(s) for s in bpy.data.scenes)
    for handlers in _handler_lists():
        while _on_update in handlers:
            handlers.remove(_on_update)
        if want:
            handlers.append(_on_update)
    if not want and _state is not None:
        _state.last.clear()


def register() -> None:
    global _state
    _state = _State()


def unregister() -> None:
    global _state
    for handlers in _handler_lists():
        while _on_update in handlers:
            handlers.remove(_on_update)
    _state = None
