# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: a bake whose target is far out of reach (the whole-clip solver issue's "+43 cm" case).

    python3 build.py bench far [--beyond 0.43] [--chain THORAX] [--repeat 3] [--doc]
    blender --background --factory-startup --python benchmarks/bench_far.py -- [--beyond 0.43]

Imports ``sample_bvh/trial001_like_reach.bvh`` (480 frames), keys a target on the original hand path moved
``--beyond`` metres farther along the line from the shoulder (the upper arm's head) to the hand on every frame,
and bakes the whole range through ``bpy.ops.mocap_ik.bake`` (median of ``--repeat``; ``restore_original`` between
runs). Prints the seconds, what the bake report says (frames out of reach, held by Max Lean, converged) and the
largest frame-to-frame turn of a chain bone against the motion's. The issue asks for this bake in under 1.5 s.
Not a test: it exits 0 once it ran.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/common.py, also under blender --python
from common import quiet, write_bench_doc  # noqa: E402

SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"


def _args() -> argparse.Namespace:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--beyond", type=float, default=0.43, help="metres beyond the hand path (default 0.43)")
    parser.add_argument("--chain", choices=("LEFT_ARM", "THORAX"), default="THORAX")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--doc", action="store_true", help="write the result into docs/benchmarks.md")
    return parser.parse_args(argv)


def _chain_pose(obj: bpy.types.Object, bones: list[str], frames: np.ndarray) -> np.ndarray:
    """``(F, bones, 4, 4)`` each bone's world matrix per frame, as Blender evaluates it (one ``frame_set`` loop)."""
    from addon.blender import sampling

    worlds, pose, _basis = sampling.sample_scene(bpy.context.scene, frames, [obj], obj, bones)
    return worlds[:, :1] @ pose


def _turns_deg(world: np.ndarray) -> np.ndarray:
    """``(F - 1, bones)`` each bone's turn from one frame to the next, degrees."""
    from addon.core.transforms import rotation_angle

    rot = world[..., :3, :3] / np.linalg.norm(world[..., :3, :3], axis=-2, keepdims=True)
    return np.degrees(rotation_angle(rot[:-1], rot[1:]))


def main() -> None:
    args = _args()
    import addon
    from addon.blender import animation
    from addon.blender.rig import hand_path, resolve_chain
    from addon.blender.solve import last_report

    if not hasattr(bpy.types.Object, "mocap_ik"):
        addon.register()
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    with quiet():
        assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
        obj = bpy.context.object
        obj.mocap_ik.chain = args.chain
        assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    rig = resolve_chain(obj)
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    bones = list(rig.ik_bones)
    tail, rot = hand_path(scene, obj, rig, frames.astype(np.float64))
    head = _chain_pose(obj, [rig.ik_bones[-3]], frames)[:, 0, :3, 3]  # the shoulder
    out = tail - head
    pos = tail + args.beyond * out / np.linalg.norm(out, axis=1, keepdims=True)
    animation.key_transform_path(obj.mocap_ik.target, frames, pos, rot, name="FarPath")
    motion_turns = _turns_deg(_chain_pose(obj, bones, frames))
    motion_turn = float(motion_turns.max())
    seconds = []
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        with quiet():
            assert bpy.ops.mocap_ik.bake(frame_start=int(frames[0]), frame_end=int(frames[-1])) == {'FINISHED'}
        seconds.append(time.perf_counter() - t0)
        if len(seconds) < max(1, args.repeat):
            with quiet():
                assert bpy.ops.mocap_ik.restore_original() == {'FINISHED'}
    report = last_report(obj)  # (the last bake, still on the armature)
    turns = _turns_deg(_chain_pose(obj, bones, frames))
    baked_turn = float(turns.max())
    median = statistics.median(seconds)
    out_of_reach = len(report["unreachable_frames"])
    line = (f"{args.chain}, {len(frames)} frames, target {args.beyond * 100:.0f} cm beyond the hand path: bake "
            f"{median:.3f} s (median of {len(seconds)}: {', '.join(f'{s:.3f}' for s in seconds)}), "
            f"{report['converged']} converged, {out_of_reach} out of reach, {report['held']} held by Max Lean; "
            f"largest frame-to-frame turn of a chain bone {baked_turn:.2f} deg (the motion's {motion_turn:.2f}), "
            + ", ".join(f"{b} {turns[:, i].max():.2f} at frame {int(frames[turns[:, i].argmax()])} (motion "
                        f"{motion_turns[:, i].max():.2f})" for i, b in enumerate(bones)))
    print(line)
    if args.doc:
        write_bench_doc("far", [line + ". The issue asks for this bake in under 1.5 s."])


if __name__ == "__main__":
    main()
