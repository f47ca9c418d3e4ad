# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: Blender's own operations on our imported armature against one made by Blender's importer.

    python3 build.py bench blender_ops [--clip PATH] [--frames 600] [--repeat 3] [--doc]

Imports the same clip (default: ``../shared/bvh/snu_trial001.bvh``, else the bundled sample) with
``mocap_ik.import_bvh`` and with Blender's ``import_anim.bvh``, each into a fresh empty scene, and times on each
armature, interleaved (median of ``--repeat``): ``nla.bake`` of the arm's pose over ``--frames`` frames (visual
keying, as a user bakes), inserting a rotation key on every pose bone at 50 frames, and moving a bone in pose mode
200 times (a transform and a depsgraph update each). Whatever our import leaves on the armature that Blender copies on
every update of the object (an ID property of per-frame data) shows here as a ratio above 1. Not a test: nothing is
asserted about time. ``--doc`` writes the table into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for p in (ROOT, ROOT / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import bpy  # noqa: E402
from common import doc_header, quiet, write_doc_section  # noqa: E402

DOC = ROOT / "docs" / "benchmarks.md"


def _import(path: Path, ours: bool) -> bpy.types.Object:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    with quiet():
        if ours:
            assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
        else:
            assert bpy.ops.import_anim.bvh(filepath=str(path)) == {'FINISHED'}
    obj = bpy.context.object
    assert obj.type == 'ARMATURE'
    return obj


def _nla_bake(obj: bpy.types.Object, frames: int) -> float:
    bpy.ops.object.mode_set(mode='POSE')
    bpy.ops.pose.select_all(action='SELECT')
    t = time.perf_counter()
    with quiet():
        bpy.ops.nla.bake(frame_start=1, frame_end=frames, only_selected=True, visual_keying=True, bake_types={'POSE'})
    dt = time.perf_counter() - t
    bpy.ops.object.mode_set(mode='OBJECT')
    return dt


def _insert_keys(obj: bpy.types.Object) -> float:
    t = time.perf_counter()
    for f in range(1, 51):
        for pb in obj.pose.bones:
            pb.keyframe_insert("rotation_quaternion" if pb.rotation_mode == 'QUATERNION' else "rotation_euler",
                               frame=f)
    return time.perf_counter() - t


def _move_bone(obj: bpy.types.Object) -> float:
    pb = obj.pose.bones[len(obj.pose.bones) // 2]
    layer = bpy.context.view_layer
    t = time.perf_counter()
    for i in range(200):
        pb.location = (0.001 * (i % 7), 0.0, 0.0)
        layer.update()
    return time.perf_counter() - t


def main() -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    shared = ROOT.parent / "shared" / "bvh" / "snu_trial001.bvh"
    ap.add_argument("--clip", type=Path, default=shared if shared.exists() else
                    ROOT / "sample_bvh" / "trial001_like_reach.bvh")
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--doc", action="store_true")
    args = ap.parse_args(argv)
    import addon

    addon.register()
    ops = {"nla.bake": lambda o: _nla_bake(o, args.frames), "insert keys (50 frames x every bone)": _insert_keys,
           "move a bone 200 times (pose mode)": _move_bone}
    times: dict[tuple[str, bool], list[float]] = {(name, ours): [] for name in ops for ours in (True, False)}
    for r in range(args.repeat):
        for ours in ((True, False) if r % 2 == 0 else (False, True)):
            for name, op in ops.items():
                times[(name, ours)].append(op(_import(args.clip, ours)))
    rows = []
    for name in ops:
        a, b = statistics.median(times[(name, True)]), statistics.median(times[(name, False)])
        rows.append((name, a, b, a / b))
        print(f"{name:40s} ours {a:8.3f} s   Blender's importer {b:8.3f} s   ratio {a / b:5.2f}")
    load = os.getloadavg()
    print(f"load average at end: {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}")
    if args.doc:
        command = "python3 build.py bench blender_ops " + " ".join(argv)
        lines = ["## bench blender_ops", "", doc_header(command.split(" --doc")[0]) + f"; clip {args.clip.name}; "
                 f"load at end {load[0]:.2f}.", "", "| Blender's operation | on our armature | on Blender's importer's "
                 "| ratio |", "|---|---|---|---|"]
        lines += [f"| {n} | {a:.3f} s | {b:.3f} s | {a / b:.2f} |" for n, a, b, _r in rows]
        write_doc_section(DOC, "bench blender_ops", "\n".join(lines))
        print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
