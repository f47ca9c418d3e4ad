# SPDX-License-Identifier: GPL-3.0-or-later
"""Live follow: re-solve the current frame when a target moves or the frame changes.

Two non-persistent handlers (``depsgraph_update_post`` and ``frame_change_post``) exist only
while at least one armature has ``mocap_ik.use_live`` on. A frame change solves at once (enough
for ``scene.frame_set``) and, in a window, once more from a zero-delay timer: when the timeline is
scrubbed, played or stepped (``screen.frame_offset``, ``anim.change_frame``, playback), Blender
evaluates the animation again after ``frame_change_post`` and the keys overwrite a pose written
there; the timer runs after that evaluation, so the solved pose is what is drawn and what stays
when playback stops. Where the keys are evaluated again after that timer too (a frame change made from a
script's own timer), the next update of the scene finds the hand farther from the target than the solve
left it (:data:`DRIFT`) and solves again, once for that frame and target. Blender drops non-persistent
handlers when another file is loaded, and :func:`unregister` removes them, so nothing is
left behind. A bake suspends them (see :class:`suspended`), and re-entrant calls (posing
the chain triggers another depsgraph update) are ignored.
"""

from __future__ import annotations

import bpy

from .dependencies import missing


class _State:
    """Per-session state of the handlers (created in register, dropped in unregister)."""

    def __init__(self) -> None:
        self.busy = False
        self.suspended = 0
        #: armature name -> (frame, target and armature matrices), the hand's distance the solve left, solved again
        self.last: dict[str, tuple] = {}
        self.changed_scenes: set[str] = set()  # frame changes the timer still has to re-solve


_state: _State | None = None
#: Blender units: a hand this much farther from its target than the last solve of the same frame and target left it
#: was moved by something else (the keys evaluated again, a script), and is solved again
DRIFT = 1e-4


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
    if state is None or state.busy or state.suspended or missing():
        return
    from .blender import solve
    from .core.errors import MocapIKError

    state.busy = True
    try:
        for obj in _live_armatures(scene):
            target = obj.mocap_ik.target
            key = (scene.frame_current, tuple(round(v, 7) for row in target.matrix_world for v in row),
                   tuple(round(v, 7) for row in obj.matrix_world for v in row))
            last = state.last.get(obj.name)
            again = False
            if last is not None and last[0] == key:
                # the same frame and target: solve again only if something else put the hand elsewhere since (the
                # keys evaluated again after a frame change made from a script's timer), once for this key
                if last[2] or _hand_off(obj, target) <= last[1] + DRIFT:
                    continue
                again = True
            try:
                result = solve.solve_frame(scene, obj)
                metres = scene.unit_settings.scale_length or 1.0
                state.last[obj.name] = (key, result.position_error_mm / 1000.0 / metres, again)
            except MocapIKError as err:  # a live drag must never raise; the panel shows the chain error
                state.last[obj.name] = (key, float("inf"), True)
                print(f"Mocap IK live follow on {obj.name!r}: {err}")
    finally:
        state.busy = False


def _hand_off(obj: bpy.types.Object, target: bpy.types.Object) -> float:
    """How far the chain's hand is from its target now (Blender units; inf when the chain does not resolve)."""
    from .blender.rig import resolve_chain
    from .core.errors import MocapIKError

    try:
        hand = obj.pose.bones[resolve_chain(obj).hand]
    except (MocapIKError, KeyError):
        return float("inf")
    tail = obj.matrix_world @ hand.tail
    return (tail - target.matrix_world.translation).length


def _after_frame_change() -> None:
    """Timer callback: solve the live armatures again once Blender has finished the frame change."""
    state = _state
    if state is None:
        return None
    state.last.clear()  # the keys may have replaced the pose since the handler solved it
    names, state.changed_scenes = state.changed_scenes, set()
    for name in sorted(names):
        scene = bpy.data.scenes.get(name)
        if scene is not None:
            _on_update(scene)
    return None


def _on_frame_change(scene: bpy.types.Scene, _depsgraph=None) -> None:
    _on_update(scene)
    state = _state
    if state is None or state.suspended or state.busy or bpy.app.background:
        return  # busy: a frame change made by the solve itself (sampling), not by the user
    state.changed_scenes.add(scene.name)
    if not bpy.app.timers.is_registered(_after_frame_change):
        bpy.app.timers.register(_after_frame_change, first_interval=0.0)


def _handler_lists() -> tuple[list, list]:
    return bpy.app.handlers.depsgraph_update_post, bpy.app.handlers.frame_change_post


def _installed() -> tuple[tuple[list, object], ...]:
    updates, frames = _handler_lists()
    return (updates, _on_update), (frames, _on_frame_change)


def handlers_installed() -> bool:
    """True when the live-follow handlers are in Blender's handler lists."""
    return any(func in handlers for handlers, func in _installed())


def _remove_all() -> None:
    for handlers, func in _installed():
        while func in handlers:
            handlers.remove(func)
    if bpy.app.timers.is_registered(_after_frame_change):
        bpy.app.timers.unregister(_after_frame_change)


def sync_handlers() -> None:
    """Install the handlers when any armature of any scene has live follow on; remove them otherwise."""
    want = _state is not None and any(_live_armatures(s) for s in bpy.data.scenes)
    _remove_all()
    if want:
        for handlers, func in _installed():
            handlers.append(func)
    if not want and _state is not None:
        _state.last.clear()


def register() -> None:
    global _state
    _state = _State()


def unregister() -> None:
    global _state
    _remove_all()
    _state = None
