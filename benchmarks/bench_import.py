# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: our BVH import against Blender's bundled ``import_anim.bvh`` on the same generated clip.

    python benchmarks/bench_import.py [--frames 10000] [--repeat 5] [--profile] [--all-moving]
    blender --background --factory-startup --python benchmarks/bench_import.py -- [--frames 10000]

Generates a 31-joint CMU-like clip with ``tools/make_samples.make_clip`` into a temporary folder,
imports it with both operators in the same process (each into a fresh empty scene, interleaved,
alternating which goes first), checks that the world-space bone heads agree at a few frames, and
prints both times (median of ``--repeat``), wall clock and CPU time of this process, the median
of the per-round ratios and the load average (the machine may be shared). ``--all-moving`` adds a
small motion to every rotation channel, so that no joint is constant (the importer converts a
constant joint once). Not a test: nothing is asserted about time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for p in (ROOT, ROOT / "tools"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import bpy  # noqa: E402
import numpy as np  # noqa: E402


def _args() -> argparse.Namespace:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="print a cProfile of one of our imports")
    parser.add_argument("--all-moving", action="store_true",
                        help="add a small motion to every rotation channel (no constant joints)")
    return parser.parse_args(argv)


def _fresh_scene() -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)


def _time(op, **kwargs) -> tuple[float, float]:
    """Wall-clock and CPU seconds of one operator call into a fresh scene."""
    _fresh_scene()
    before = set(bpy.data.objects)
    t0, c0 = time.perf_counter(), time.process_time()
    assert op(**kwargs) == {'FINISHED'}
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    (_obj,) = set(bpy.data.objects) - before
    return elapsed, cpu


def _clip_text(frames: int, all_moving: bool) -> str:
    from make_samples import make_clip

    text = make_clip(frames, skeleton="cmu")
    if not all_moving:
        return text
    from addon.core.bvh import parse_bvh
    from addon.core.bvh_writer import format_bvh
    from addon.core.skeleton import Motion

    data = parse_bvh(text)
    values = data.motion.values.copy()
    t = np.arange(len(values))[:, None]
    cols = [data.skeleton.channel_start(i) + k for i, j in enumerate(data.skeleton.joints)
            for k, name in enumerate(j.channels) if name.endswith("rotation")]
    values[:, cols] += 2.0 * np.sin(0.01 * t + np.arange(len(cols))[None, :])  # degrees
    return format_bvh(data.skeleton, Motion(frame_time=data.motion.frame_time, values=values), precision=6)


def _runs(values: list[float]) -> str:
    return ", ".join(f"{t:.3f}" for t in values)


def _heads(obj: bpy.types.Object) -> dict[str, np.ndarray]:
    return {pb.name: np.array(obj.matrix_world @ pb.head) for pb in obj.pose.bones}


def main() -> None:
    args = _args()

    import addon

    addon.register()
    try:
        import io_anim_bvh.import_bvh as blender_bvh  # Debian's 3.4 opens files with the obsolete 'rU' mode
        blender_bvh.open = lambda f, mode="r", *a, **k: open(f, mode.replace("U", ""), *a, **k)

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "bench_cmu.bvh"
            path.write_text(_clip_text(args.frames, args.all_moving))
            print(f"Blender {bpy.app.version_string}; clip: {args.frames} frames, 31 joints, "
                  f"{path.stat().st_size / 1e6:.1f} MB{' (all joints moving)' if args.all_moving else ''}")
            print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
                  f"({os.cpu_count()} CPUs)")
            if args.profile:
                import cProfile
                import pstats

                _fresh_scene()
                prof = cProfile.Profile()
                prof.enable()
                bpy.ops.mocap_ik.import_bvh(filepath=str(path), scale=0.01)
                prof.disable()
                pstats.Stats(prof).sort_stats("cumulative").print_stats(25)

            from addon.core.bvh import load_bvh

            ours = bpy.ops.mocap_ik.import_bvh, {"filepath": str(path), "scale": 0.01}
            theirs = bpy.ops.import_anim.bvh, {"filepath": str(path), "global_scale": 0.01}
            wall: dict[str, list[float]] = {"ours": [], "theirs": []}
            cpu: dict[str, list[float]] = {"ours": [], "theirs": []}
            parse = []
            for r in range(args.repeat):
                t0 = time.perf_counter()
                load_bvh(path)
                parse.append(time.perf_counter() - t0)
                for key in (("ours", "theirs") if r % 2 == 0 else ("theirs", "ours")):
                    op, kwargs = ours if key == "ours" else theirs
                    t, c = _time(op, **kwargs)
                    wall[key].append(t)
                    cpu[key].append(c)

            # Same poses: both into one scene, compare world heads at a few frames.
            _fresh_scene()
            bpy.ops.mocap_ik.import_bvh(filepath=str(path), scale=0.01)
            a_obj = bpy.context.view_layer.objects.active
            before = set(bpy.data.objects)
            bpy.ops.import_anim.bvh(filepath=str(path), global_scale=0.01)
            (b_obj,) = set(bpy.data.objects) - before
            worst = 0.0
            for frame in np.linspace(1, args.frames, 7).round().astype(int):
                bpy.context.scene.frame_set(int(frame))
                a, b = _heads(a_obj), _heads(b_obj)
                worst = max(worst, max(float(np.abs(a[n] - b[n]).max()) for n in a))

        med = statistics.median
        ratios = [b / a for a, b in zip(wall["ours"], wall["theirs"], strict=True)]
        print(f"mocap_ik.import_bvh : {med(wall['ours']):.3f} s wall, {med(cpu['ours']):.3f} s CPU  "
              f"(wall runs: {_runs(wall['ours'])})")
        print(f"import_anim.bvh     : {med(wall['theirs']):.3f} s wall, {med(cpu['theirs']):.3f} s CPU  "
              f"(wall runs: {_runs(wall['theirs'])})")
        print(f"  of which load_bvh : {med(parse):.3f} s (parsing, addon.core.bvh)")
        print(f"speed-up            : {med(wall['theirs']) / med(wall['ours']):.1f}x (medians, wall), "
              f"{med(cpu['theirs']) / med(cpu['ours']):.1f}x (CPU), per-round wall ratios "
              f"{', '.join(f'{x:.1f}' for x in ratios)} (median {med(ratios):.1f}x)")
        print(f"max head difference : {worst:.2e} m over 7 frames x 31 bones")
        print(f"load average after  : {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    finally:
        addon.unregister()


if __name__ == "__main__":
    main()
