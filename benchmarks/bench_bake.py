# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: our ``mocap_ik.bake`` against Blender's IK constraint baked with ``nla.bake``, same clip and target.

    python3 build.py bench bake [--repeat 3] [--solve-calls 200] [--profile] [--bvh PATH] [--doc]
    blender --background --factory-startup --python benchmarks/bench_bake.py -- [--repeat 3]

Imports ``../shared/bvh/snu_trial001.bvh`` (3228 frames; ``--bvh`` another clip) with our importer, keys an Empty
on the original hand path (hand tail and hand rotation per frame) moved a few cm forward, then in the same
process, on the same bones, target and frames:

* ours: ``THORAX`` chain with orientation, ``bpy.ops.mocap_ik.bake()`` (median of ``--repeat``);
* Blender's, measured at its best: on a copy of the armature with nothing of ours on it (its own armature data,
  the same bones and action, no custom or add-on property on the object, armature, bones or pose bones; our
  importer's per-frame hinge data on the object is copied by Blender on every depsgraph update and slows
  ``nla.bake`` several times), with our armature out of the scene while it bakes: an IK constraint on the hand
  (Legacy solver, ``use_rotation``, chain up to the thorax, the clavicle and the hinges' other two axes locked
  with ``lock_ik_*`` so it has our 8 DOF), baked as a user bakes it: pose mode, only the chain's bones selected,
  ``bpy.ops.nla.bake(only_selected=True, visual_keying=True, clear_constraints=True, use_current_action=True)``
  into a fresh copy of the clip's action (median of ``--repeat``). The same bake on our armature as imported is
  timed once, for the record.

``lock_ik_*`` can only leave a bone axis free. When our hinge axes (derived from the motion) are not
bone axes, the two solvers cannot have the same DOFs, so two more rows bracket the comparison: ours
with its hinges set to the bone axes Blender keeps free (exactly Blender's 8 DOF), and Blender with
the hinges unlocked (12 DOF, a superset of ours). ``nla.bake`` of the plain motion, with no IK, is
timed once as the floor of Blender's method.

Both results are measured the same way, independently of any report: one ``frame_set`` loop over
every frame, hand tail against the Empty's location, and the angle between the hand bone's world
rotation and the Empty's rotation (atan2 based). Then ``solve.solve_frame`` and the operator
``mocap_ik.solve_frame`` are timed on many frames with the target nudged each time. Prints a table
and a verdict against the issue's goal (10x faster, max error no larger; solve_frame well under 1 ms,
read as a median under 0.5 ms); with ``--profile``, or for each goal missed, prints a cProfile of our
bake or of ``solve_frame``. ``--doc`` writes the table into docs/benchmarks.md. Timings are wall clock: on a busy
machine they move a lot from run to run (the load average is printed). Not a test: it always exits 0 once it ran.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/common.py, also under blender --python
from common import doc_header, quiet, write_doc_section  # noqa: E402
from mathutils import Matrix  # noqa: E402

if TYPE_CHECKING:
    from addon.blender.rig import RigChain

BVH = Path(__file__).resolve().parent.parent.parent / "shared" / "bvh" / "snu_trial001.bvh"
#: How far the target path is moved from the original hand path (metres, along the character's front).
OFFSET_M = 0.05
#: Stored hinge axes within this angle of a principal axis count as that axis.
PRINCIPAL_TOLERANCE_DEG = 10.0


def _args() -> argparse.Namespace:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of each bake (median reported)")
    parser.add_argument("--solve-calls", type=int, default=200, help="timed calls of solve_frame")
    parser.add_argument("--operator-calls", type=int, default=100, help="timed calls of the solve_frame operator")
    parser.add_argument("--profile", action="store_true", help="always print a cProfile of one of our bakes")
    parser.add_argument("--bvh", type=Path, default=BVH, help="the clip (default: ../shared/bvh/snu_trial001.bvh)")
    parser.add_argument("--doc", action="store_true", help="write the table into docs/benchmarks.md")
    return parser.parse_args(argv)


def _timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (degrees) between rotation matrices ``a`` and ``b`` ``(F, 3, 3)``, atan2 based (exact near 0)."""
    r = np.swapaxes(a, -1, -2) @ b
    axis = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], axis=-1)
    return np.degrees(np.arctan2(np.linalg.norm(axis, axis=-1), np.trace(r, axis1=-2, axis2=-1) - 1.0))


def _unit_rotation(m: Matrix) -> np.ndarray:
    r = np.array(m.to_3x3(), dtype=np.float64)
    return r / np.linalg.norm(r, axis=0, keepdims=True)


def _sample_hand(scene: bpy.types.Scene, obj: bpy.types.Object, hand: str, frames: np.ndarray,
                 empty: bpy.types.Object | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One ``frame_set`` loop: hand tail ``(F, 3)`` and rotation ``(F, 3, 3)`` in world space, and the Empty's."""
    f = len(frames)
    tail, rot = np.empty((f, 3)), np.empty((f, 3, 3))
    t_pos, t_rot = np.empty((f, 3)), np.empty((f, 3, 3))
    pb = obj.pose.bones[hand]
    for i, frame in enumerate(frames):
        scene.frame_set(int(frame))
        mw = obj.matrix_world
        tail[i] = mw @ pb.tail
        rot[i] = _unit_rotation(mw @ pb.matrix)
        if empty is not None:
            ew = empty.matrix_world
            t_pos[i] = ew.translation
            t_rot[i] = _unit_rotation(ew)
    return tail, rot, t_pos, t_rot


def _hand_errors(scene: bpy.types.Scene, obj: bpy.types.Object, hand: str, empty: bpy.types.Object,
                 frames: np.ndarray) -> tuple[float, float, int, int]:
    """Max position error (mm), max angle error (deg) of the hand against the Empty, and their frames."""
    tail, rot, t_pos, t_rot = _sample_hand(scene, obj, hand, frames, empty)
    metres = scene.unit_settings.scale_length or 1.0
    pos_mm = np.linalg.norm(tail - t_pos, axis=-1) * metres * 1000.0
    ang = _angle_deg(rot, t_rot)
    return float(pos_mm.max()), float(ang.max()), int(frames[pos_mm.argmax()]), int(frames[ang.argmax()])


def _forward(obj: bpy.types.Object) -> np.ndarray:
    """The character's horizontal front direction at the current frame (world), from its shoulders."""
    bones = obj.pose.bones
    if "lhumerus" in bones and "rhumerus" in bones:
        mw = np.array(obj.matrix_world)
        left = (mw @ np.append(np.array(bones["lhumerus"].head) - np.array(bones["rhumerus"].head), 0.0))[:3]
        fwd = np.cross(left, [0.0, 0.0, 1.0])
        fwd[2] = 0.0
        if np.linalg.norm(fwd) > 1e-6:
            return fwd / np.linalg.norm(fwd)
    return np.array([0.0, -1.0, 0.0])  # Blender's front view looks along +Y at a character facing -Y


def _key_target(scene: bpy.types.Scene, obj: bpy.types.Object, hand: str, empty: bpy.types.Object,
                frames: np.ndarray) -> np.ndarray:
    """Key ``empty`` on the original hand path moved ``OFFSET_M`` forward; returns the offset (world)."""
    from addon.blender import animation

    scene.frame_set(int(frames[0]))
    offset = _forward(obj) * OFFSET_M / (scene.unit_settings.scale_length or 1.0)
    tail, rot, _p, _r = _sample_hand(scene, obj, hand, frames)
    empty.parent = None
    empty.constraints.clear()
    empty.scale = (1.0, 1.0, 1.0)
    if empty.animation_data is not None:
        empty.animation_data_clear()
    animation.key_transform_path(empty, frames, tail + offset, rot)
    scene.frame_set(int(frames[0]))
    return offset


def _hinge_locks(axis: np.ndarray) -> tuple[list[str], str, bool]:
    """The two bone axes to lock for a hinge ``axis`` (bone local), a note, and whether it is a bone axis."""
    a = np.abs(axis) / np.linalg.norm(axis)
    order = np.argsort(a)
    names = "xyz"
    free = names[order[-1]]
    locked = [names[order[0]], names[order[1]]]
    off = float(np.degrees(np.arccos(np.clip(a[order[-1]], -1.0, 1.0))))
    note = f"{off:.2f}° from {free.upper()}"
    if off > PRINCIPAL_TOLERANCE_DEG:
        note += (f" - NOT close to a principal axis (> {PRINCIPAL_TOLERANCE_DEG:g}°): Blender's hinge about "
                 f"{free.upper()} is not the same DOF as ours; locked the two smallest components")
    return locked, note, off <= PRINCIPAL_TOLERANCE_DEG


def _select_only(obj: bpy.types.Object) -> None:
    view_layer = bpy.context.view_layer
    for o in view_layer.objects:
        if o is not None:
            o.select_set(False)
    obj.select_set(True)
    view_layer.objects.active = obj


def _assign(obj: bpy.types.Object, action: bpy.types.Action, slot_identifier: str | None) -> None:
    adt = obj.animation_data or obj.animation_data_create()
    adt.action = action
    if hasattr(action, "slots") and adt.action_slot is None:
        slots = [s for s in action.slots if s.identifier == slot_identifier] or list(action.slots)
        if slots:
            adt.action_slot = slots[0]


def _add_blender_ik(obj: bpy.types.Object, rig: RigChain, empty: bpy.types.Object,
                    locks: dict[str, list[str]]) -> bpy.types.Constraint:
    """Blender's IK constraint on the hand with our chain's DOFs (clavicle locked, hinges one axis)."""
    obj.pose.ik_solver = 'LEGACY'
    for name in rig.path:
        pb = obj.pose.bones[name]
        for ax in "xyz":
            setattr(pb, f"lock_ik_{ax}", ax in locks.get(name, []))
    con = obj.pose.bones[rig.hand].constraints.new('IK')
    con.name = "bench_IK"
    con.target = empty
    con.use_tail = True
    con.use_rotation = True
    con.use_stretch = False
    con.chain_count = len(rig.path)
    con.iterations = 500
    return con


def _strip_properties(idb: bpy.types.bpy_struct) -> None:
    """Remove every custom and add-on (registered) property stored on ``idb``."""
    for key in list(idb.keys()):
        del idb[key]
    system = idb.bl_system_properties_get() if hasattr(idb, "bl_system_properties_get") else None
    if system is not None:
        for key in list(system.keys()):
            del system[key]


def _clean_copy(obj: bpy.types.Object) -> bpy.types.Object:
    """A copy of ``obj`` with nothing of ours on it, linked to the scene: its own armature data (the same bones),
    the same action, and no custom or add-on property on the object, its armature, its bones or pose bones (our
    importer stores per-frame hinge data and the settings on the object, which Blender copies on every depsgraph
    update: it alone made ``nla.bake`` several times slower)."""
    clean = obj.copy()
    clean.data = obj.data.copy()
    clean.name = clean.data.name = f"{obj.name}_clean"
    for idb in (clean, clean.data, *clean.data.bones, *clean.pose.bones):
        _strip_properties(idb)
    bpy.context.scene.collection.objects.link(clean)
    return clean


@contextlib.contextmanager
def _out_of_scene(obj: bpy.types.Object) -> Iterator[None]:
    """Take ``obj`` out of every collection while the block runs (so the depsgraph does not evaluate it on each
    frame of Blender's bake), then put it back."""
    collections = list(obj.users_collection)
    for coll in collections:
        coll.objects.unlink(obj)
    bpy.context.view_layer.update()
    try:
        yield
    finally:
        for coll in collections:
            coll.objects.link(obj)
        bpy.context.view_layer.update()


def _select_bones(obj: bpy.types.Object, names: list[str]) -> None:
    """Select exactly ``names`` among ``obj``'s pose bones (PoseBone.select on 5.0, Bone.select before)."""
    for pb in obj.pose.bones:
        if hasattr(pb, "select"):
            pb.select = pb.name in names
        else:
            pb.bone.select = pb.name in names


def _blender_bake(scene: bpy.types.Scene, obj: bpy.types.Object, rig: RigChain, empty: bpy.types.Object,
                  frames: np.ndarray, original: bpy.types.Action, slot: str | None, locks: dict[str, list[str]] | None,
                  repeat: int) -> tuple[list[float], tuple[float, float, int, int]]:
    """Time ``nla.bake`` of Blender's IK (``locks`` None: no constraint at all), then measure the result.

    As a user bakes it: in pose mode, only the chain's bones selected (Only Selected Bones), visual keying, into
    the current action (a fresh copy of ``original`` each run, so the other bones keep their motion)."""
    times = []
    baked = []
    for _run in range(repeat):
        work = original.copy()
        baked.append(work)
        _assign(obj, work, slot)
        if locks is not None:
            _add_blender_ik(obj, rig, empty, locks)
        _select_only(obj)
        bpy.ops.object.mode_set(mode='POSE')
        _select_bones(obj, list(rig.path))

        def nla_bake() -> None:
            result = bpy.ops.nla.bake(frame_start=int(frames[0]), frame_end=int(frames[-1]), only_selected=True,
                                      visual_keying=True, clear_constraints=True, use_current_action=True,
                                      bake_types={'POSE'})
            assert result == {'FINISHED'}, result

        with quiet():
            times.append(_timed(nla_bake))
        bpy.ops.object.mode_set(mode='OBJECT')
        assert not obj.pose.bones[rig.hand].constraints, "nla.bake left the IK constraint"
        assert obj.animation_data.action == work, "nla.bake did not bake into the current action"
    err = _hand_errors(scene, obj, rig.hand, empty, frames)
    for name in rig.path:  # the locks only matter to Blender's solver; leave the rig as it was
        for ax in "xyz":
            setattr(obj.pose.bones[name], f"lock_ik_{ax}", False)
    _assign(obj, original, slot)
    for work in baked:
        if work.users == 0:
            bpy.data.actions.remove(work)
    return times, err


def _profile(label: str, fn: Callable[[], object], calls: int = 1) -> None:
    """Print the top of a cProfile of ``calls`` calls of ``fn`` (by cumulative and by own time)."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    with quiet():
        prof.enable()
        for _ in range(calls):
            fn()
        prof.disable()
    stats = pstats.Stats(prof)
    print(f"\n--- cProfile of {label}, by cumulative time ---")
    stats.sort_stats("cumulative").print_stats(25)
    print("--- by own (total) time ---")
    stats.sort_stats("tottime").print_stats(15)


def _our_bakes(obj: bpy.types.Object, repeat: int) -> list[float]:
    """Time ``repeat`` runs of ``mocap_ik.bake`` (restoring the original between them; the last stays baked)."""
    times = []
    for run in range(repeat):
        if run:
            with quiet():
                bpy.ops.mocap_ik.restore_original()
        _select_only(obj)
        with quiet():
            times.append(_timed(bpy.ops.mocap_ik.bake))
    return times


def _bone_axis(axis: np.ndarray) -> tuple[float, float, float]:
    """The bone axis (signed unit vector) closest to ``axis``: the hinge Blender gets from ``lock_ik``."""
    i = int(np.argmax(np.abs(axis)))
    out = [0.0, 0.0, 0.0]
    out[i] = float(np.sign(axis[i]) or 1.0)
    return tuple(out)


def _runs(times: list[float]) -> str:
    return ", ".join(f"{t:.3f}" for t in times)


def _solve_line(label: str, times: list[float], errors: list[tuple[float, float]] | None) -> bool:
    """Print one solve_frame timing line; True when the median is well under 1 ms (< 0.5 ms)."""
    us = np.array(times) * 1e6
    line = (f"{label}: {len(us)} calls, median {np.median(us):.0f} µs, p90 {np.percentile(us, 90):.0f} µs, "
            f"max {us.max():.0f} µs")
    if errors:
        err = np.array(errors)
        line += f"; hand error measured: max {err[:, 0].max():.4f} mm, {err[:, 1].max():.4f}°"
    print(line)
    return float(np.median(us)) < 500.0


def main() -> None:
    from addon.blender.solve import last_report
    args = _args()
    bvh = args.bvh
    if not bvh.is_file():
        sys.exit(f"bench_bake: {bvh} not found; this benchmark needs the shared BVH files (../shared/bvh)")
    import addon
    from addon.blender import solve
    from addon.blender.rig import resolve_chain

    addon.register()
    try:
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        with quiet():
            bpy.ops.mocap_ik.import_bvh(filepath=str(bvh))
        scene = bpy.context.scene
        obj = bpy.context.view_layer.objects.active
        obj.mocap_ik.chain = 'THORAX'
        obj.mocap_ik.use_orientation = True
        rig = resolve_chain(obj)
        with quiet():
            bpy.ops.mocap_ik.add_target()
        empty = obj.mocap_ik.target
        _select_only(obj)
        frames = np.arange(scene.frame_start, scene.frame_end + 1)
        n = len(frames)
        original = obj.animation_data.action
        slot = obj.animation_data.action_slot.identifier if getattr(obj.animation_data, "action_slot", None) else None

        t0 = time.perf_counter()
        offset = _key_target(scene, obj, rig.hand, empty, frames)
        t_key = time.perf_counter() - t0
        print(f"Blender {bpy.app.version_string}; {bvh.name}: {n} frames ({frames[0]}..{frames[-1]}), "
              f"{len(obj.data.bones)} bones; chain {rig.kind}: {' > '.join(rig.path)} (IK: {', '.join(rig.ik_bones)})")
        load_start = os.getloadavg()[0]
        print(f"load average at start: {', '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs "
              "(timings are wall clock; other processes inflate them)")
        print(f"target: Empty keyed on the original hand path + {OFFSET_M * 100:g} cm forward "
              f"({np.round(offset, 4).tolist()}), location + quaternion, in {t_key:.2f} s")

        # --- ours -------------------------------------------------------------------------------
        ours = _our_bakes(obj, args.repeat)
        report = last_report(obj)
        our_err = _hand_errors(scene, obj, rig.hand, empty, frames)
        elbow, wrist = np.array(obj.mocap_ik.elbow_axis), np.array(obj.mocap_ik.wrist_axis)
        with quiet():
            bpy.ops.mocap_ik.restore_original()
        assert obj.animation_data.action == original
        # the same at Blender's accuracy: our tolerance 1e-6 m (the default is 1e-5 m)
        default_tol = obj.mocap_ik.tolerance
        obj.mocap_ik.tolerance = 1e-6 / (scene.unit_settings.scale_length or 1.0)
        ours_tight = _our_bakes(obj, args.repeat)
        tight_err = _hand_errors(scene, obj, rig.hand, empty, frames)
        with quiet():
            bpy.ops.mocap_ik.restore_original()
        obj.mocap_ik.tolerance = default_tol

        # --- Blender's IK constraint ------------------------------------------------------------
        elbow_locked, elbow_note, elbow_principal = _hinge_locks(elbow)
        wrist_locked, wrist_note, wrist_principal = _hinge_locks(wrist)
        elbow_bone, wrist_bone = rig.ik_bones[-2], rig.ik_bones[-1]
        fixed = [b for b in rig.path if b not in rig.ik_bones]
        locks = {b: list("xyz") for b in fixed}
        locks[elbow_bone] = elbow_locked
        locks[wrist_bone] = wrist_locked
        print(f"hinge axes (bone local): elbow {elbow_bone} {np.round(elbow, 4).tolist()} ({elbow_note}); "
              f"wrist {wrist_bone} {np.round(wrist, 4).tolist()} ({wrist_note})")
        print("Blender IK: Legacy, 500 iterations, use_rotation, chain_count "
              f"{len(rig.path)}; lock_ik: " + ", ".join(f"{b} {''.join(v).upper()}" for b, v in locks.items()))
        # For the record, once: the same bake on our armature as our importer left it (our data on it).
        t_ours_rig, ours_rig_err = _blender_bake(scene, obj, rig, empty, frames, original, slot, locks, 1)
        # Blender at its best: a copy of the armature with nothing of ours on it, ours out of the scene meanwhile.
        clean = _clean_copy(obj)
        print(f"Blender's side bakes {clean.name!r}: the same bones and action, no custom or add-on property on it; "
              f"{obj.name!r} is out of the scene while it bakes; only the chain's bones are baked")
        with _out_of_scene(obj):
            theirs, blender_err = _blender_bake(scene, clean, rig, empty, frames, original, slot, locks,
                                                args.repeat)
            # Blender's best case: the hinges free (3 DOF each, a strict superset of ours), clavicle still locked.
            free_locks = {b: list("xyz") for b in fixed}
            theirs_free, free_err = _blender_bake(scene, clean, rig, empty, frames, original, slot, free_locks,
                                                  args.repeat)
            # What nla.bake costs without any IK (the same visual-keying bake of the plain motion).
            t_plain, _plain_err = _blender_bake(scene, clean, rig, empty, frames, original, slot, None, 1)
        clean_data = clean.data
        bpy.data.objects.remove(clean)
        bpy.data.armatures.remove(clean_data)
        bpy.context.view_layer.update()
        _assign(obj, original, slot)
        # Exactly Blender's 8 DOF for ours too: hinges about the bone axes lock_ik leaves free.
        obj.mocap_ik.elbow_axis, obj.mocap_ik.wrist_axis = _bone_axis(elbow), _bone_axis(wrist)
        ours_same = _our_bakes(obj, args.repeat)
        same_report = last_report(obj)
        same_err = _hand_errors(scene, obj, rig.hand, empty, frames)
        with quiet():
            bpy.ops.mocap_ik.restore_original()
        obj.mocap_ik.elbow_axis, obj.mocap_ik.wrist_axis = elbow, wrist

        # --- solve_frame: the function and the operator -----------------------------------------
        rng = np.random.default_rng(5)
        view_layer = bpy.context.view_layer
        hand_pb = obj.pose.bones[rig.hand]

        def nudge(frame: int | None, step: np.ndarray) -> None:
            if frame is not None:
                scene.frame_set(frame)  # resets the Empty to its keys
            empty.location = np.array(empty.location) + step
            view_layer.update()

        def solve_error() -> tuple[float, float]:
            view_layer.update()
            mw = obj.matrix_world
            pos = np.linalg.norm(np.array(mw @ hand_pb.tail) - np.array(empty.matrix_world.translation))
            ang = _angle_deg(_unit_rotation(mw @ hand_pb.matrix)[None], _unit_rotation(empty.matrix_world)[None])[0]
            return float(pos) * metres * 1000.0, float(ang)

        metres = scene.unit_settings.scale_length or 1.0
        fn_times, fn_err = [], []
        for frame in np.linspace(frames[0], frames[-1], args.solve_calls).round().astype(int):
            nudge(int(frame), rng.uniform(-0.01, 0.01, 3) / metres)  # up to 1 cm per axis off the keyed path
            fn_times.append(_timed(lambda: solve.solve_frame(scene, obj)))
            fn_err.append(solve_error())
        # A drag: one frame, the Empty moved 2 mm per step, each solve seeded by the previous one.
        drag_frame = int(frames[len(frames) // 3])
        nudge(drag_frame, np.zeros(3))
        drag_times, drag_err = [], []
        direction = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)
        for i in range(args.solve_calls // 2):
            nudge(None, direction * (0.002 if i < args.solve_calls // 4 else -0.002) / metres)
            drag_times.append(_timed(lambda: solve.solve_frame(scene, obj)))
            drag_err.append(solve_error())
        op_times = []
        with quiet():
            for frame in np.linspace(frames[0], frames[-1], args.operator_calls).round().astype(int):
                nudge(int(frame), rng.uniform(-0.01, 0.01, 3) / metres)
                op_times.append(_timed(bpy.ops.mocap_ik.solve_frame))
        scene.frame_set(int(frames[0]))

        # --- table --------------------------------------------------------------------------------
        t_ours, t_theirs, t_free = statistics.median(ours), statistics.median(theirs), statistics.median(theirs_free)
        t_same = statistics.median(ours_same)
        print()
        print(f"{'method':<52} {'s total':>8} {'µs/frame':>9} {'max pos mm':>11} {'max ang °':>10} {'speed-up':>9}")
        print("-" * 104)
        rows = [("ours: mocap_ik.bake (THORAX 8 DOF, orientation)", t_ours, our_err),
                ("ours, tolerance 1e-6 m (Blender's accuracy)", statistics.median(ours_tight), tight_err),
                ("Blender: IK + nla.bake, 8 DOF (locks as above)", t_theirs, blender_err),
                ("ours with Blender's 8 DOF (hinges on bone axes)", t_same, same_err),
                ("Blender: IK + nla.bake, hinges unlocked (12 DOF)", t_free, free_err),
                ("(Blender 8 DOF on our armature, our data on it; 1 run)", t_ours_rig[0], ours_rig_err)]
        for label, t, err in rows:
            print(f"{label:<52} {t:>8.3f} {t / n * 1e6:>9.1f} {err[0]:>11.4f} {err[1]:>10.4f} {t / t_ours:>8.1f}x")
        print("(speed-up = that row's time / ours, so ours vs Blender's is the Blender 8 DOF row's ratio; Blender's "
              "rows but the last bake a copy of the armature with nothing of ours on it)")
        print(f"runs (s): ours {_runs(ours)} (the first also derives the hinge axes); Blender 8 DOF "
              f"{_runs(theirs)}; Blender 12 DOF {_runs(theirs_free)}; nla.bake with no IK at all {_runs(t_plain)}")
        print(f"runs (s): ours with Blender's 8 DOF {_runs(ours_same)}, its report: {same_report['converged']}/"
              f"{same_report['frames']} converged, hinge axes elbow {_bone_axis(elbow)}, wrist {_bone_axis(wrist)}")
        print(f"worst frames (pos, ang): ours {our_err[2]}, {our_err[3]}; Blender 8 DOF {blender_err[2]}, "
              f"{blender_err[3]}; ours with Blender's DOF {same_err[2]}, {same_err[3]}; Blender 12 DOF "
              f"{free_err[2]}, {free_err[3]}")
        print(f"our own report (not used above): {report['converged']}/{report['frames']} converged, max "
              f"{report['max_position_error_mm']:.4f} mm, {report['max_orientation_error_deg']:.4f}°, "
              f"{report['seconds']:.3f} s inside solve.bake")
        print()
        fn_ok = _solve_line("solve.solve_frame, function, frames across the clip, Empty off its keys by <=1 cm",
                            fn_times, fn_err)
        _solve_line("solve.solve_frame, function, a drag (one frame, Empty moved 2 mm per call)", drag_times,
                    drag_err)
        _solve_line("bpy.ops.mocap_ik.solve_frame, operator (poll, undo push, report)", op_times, None)
        faster = t_theirs / t_ours >= 10.0
        no_worse = our_err[0] <= blender_err[0] and our_err[1] <= blender_err[1]
        print(f"load average at end: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print(f"\ngoal (issue 5): >= 10x faster than Blender's 8 DOF: {'yes' if faster else 'NO'} "
              f"({t_theirs / t_ours:.1f}x); max error <= Blender's: {'yes' if no_worse else 'NO'} "
              f"(position {our_err[0]:.4f} vs {blender_err[0]:.4f} mm, angle {our_err[1]:.4f} vs "
              f"{blender_err[1]:.4f}°); solve_frame median < 0.5 ms: {'yes' if fn_ok else 'NO'}")
        print(f"goal (issue 21): >= 10x faster than Blender at its best and at equal accuracy (the 12 DOF row: "
              f"free hinges reach the target, nothing of ours on its armature): "
              f"{'yes' if t_free / t_ours >= 10.0 else 'NO'} ({t_free / t_ours:.1f}x; max error position "
              f"{our_err[0]:.4f} vs {free_err[0]:.4f} mm, angle {our_err[1]:.4f} vs {free_err[1]:.4f}°)")
        same_faster = t_theirs / t_same >= 10.0
        same_no_worse = same_err[0] <= blender_err[0] and same_err[1] <= blender_err[1]
        print(f"exactly the same DOFs (ours with hinges on Blender's bone axes vs Blender 8 DOF): >= 10x faster: "
              f"{'yes' if same_faster else 'NO'} ({t_theirs / t_same:.1f}x); max error <= Blender's: "
              f"{'yes' if same_no_worse else 'NO'} (position {same_err[0]:.4f} vs {blender_err[0]:.4f} mm, angle "
              f"{same_err[1]:.4f} vs {blender_err[1]:.4f}°)")
        if not (elbow_principal and wrist_principal):
            print("note: a stored hinge axis is not a bone axis, so lock_ik cannot give Blender exactly our DOFs; "
                  "the 12 DOF row is Blender's solver with a superset of them")
        if args.doc:
            command = "python3 build.py bench bake " + " ".join(a for a in sys.argv[1:] if a != "--")
            doc = ROOT / "docs" / "benchmarks.md"
            body = [f"## bench bake: {bvh.stem}", "", doc_header(command) + ";",
                    f"load average {load_start:.2f} at the start, {os.getloadavg()[0]:.2f} at the end.", "",
                    f"{n} frames, THORAX 8 DOF with orientation, the Empty on the hand path + {OFFSET_M * 100:g} cm. "
                    "Blender's rows (but the last) bake a copy of the armature with nothing of ours on it (our "
                    "armature out of the scene meanwhile), only the chain's bones, visual keying; medians of "
                    f"{args.repeat} runs. Blender's IK: Legacy, 500 iterations, use_rotation, chain_count "
                    f"{len(rig.path)}; its 8 DOF locks (lock_ik): "
                    + ", ".join(f"{b} {''.join(v).upper()}" for b, v in locks.items()) + ".", "",
                    "| method | s total | µs a frame | max pos mm | max angle ° | time / ours |",
                    "|---|---|---|---|---|---|"]
            body += [f"| {label} | {t:.3f} | {t / n * 1e6:.1f} | {err[0]:.4f} | {err[1]:.4f} | {t / t_ours:.1f}x |"
                     for label, t, err in rows]
            t_tight = statistics.median(ours_tight)
            body += ["", f"Ours against Blender at equal accuracy (12 DOF: its free hinges reach the target): "
                     f"**{t_free / t_ours:.1f}x** faster ({t_free / t_tight:.1f}x with our tolerance at 1e-6 m); "
                     f"against Blender's 8 DOF (hinges on bone axes, which are not our hinge axes here unless the "
                     f"note below says so): {t_theirs / t_ours:.1f}x; nla.bake of the plain motion, no IK: "
                     f"{t_plain[0]:.3f} s."]
            if not (elbow_principal and wrist_principal):
                body.append("Note: a stored hinge axis is not a bone axis, so lock_ik cannot give Blender exactly "
                            "our DOFs (its 8 DOF row misses the target).")
            write_doc_section(doc, f"bench bake {bvh.stem}", "\n".join(body))
            print(f"wrote {doc.relative_to(ROOT)} (bench bake {bvh.stem})")
        _select_only(obj)

        def one_bake() -> None:
            bpy.ops.mocap_ik.bake()
            bpy.ops.mocap_ik.restore_original()

        if args.profile or not (faster and no_worse):
            _profile("one bpy.ops.mocap_ik.bake() (+ restore_original), our hinge axes", one_bake)
        if args.profile or not (same_faster and same_no_worse):
            obj.mocap_ik.elbow_axis, obj.mocap_ik.wrist_axis = _bone_axis(elbow), _bone_axis(wrist)
            _profile("one bpy.ops.mocap_ik.bake() (+ restore_original), hinges on Blender's bone axes", one_bake)
            obj.mocap_ik.elbow_axis, obj.mocap_ik.wrist_axis = elbow, wrist
        if args.profile or not fn_ok:
            picks = np.linspace(frames[0], frames[-1], 20).round().astype(int)

            def twenty_solves() -> None:
                for frame in picks:
                    scene.frame_set(int(frame))
                    solve.solve_frame(scene, obj)

            _profile("20 x solve.solve_frame (frames across the clip; includes 20 frame_set)", twenty_solves)
    finally:
        addon.unregister()


if __name__ == "__main__":
    main()
