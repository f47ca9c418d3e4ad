# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: our BVH import against Blender's bundled ``import_anim.bvh`` on the same generated clip.

    python benchmarks/bench_import.py [--frames 10000] [--repeat 3] [--profile]
    blender --background --factory-startup --python benchmarks/bench_import.py -- [--frames 10000]

Generates a 31-joint CMU-like clip with ``tools/make_samples.make_clip`` into a temporary folder,
imports it with both operators in the same process (each into a fresh empty scene), checks that
the world-space bone heads agree at a few frames, and prints both times (median of ``--repeat``)
and their ratio. Not a test: nothing is asserted about time.
"""

from __future__ import annotations

import argparse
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
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--profile", action="store_true", help="print a cProfile of one of our imports")
    return parser.parse_args(argv)


def _fresh_scene() -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)


def _time(op, **kwargs) -> tuple[float, bpy.types.Object]:
    _fresh_scene()
    before = set(bpy.data.objects)
    t0 = time.perf_counter()
    assert op(**kwargs) == {'FINISHED'}
    elapsed = time.perf_counter() - t0
    (obj,) = set(bpy.data.objects) - before
    return elapsed, obj


def _heads(obj: bpy.types.Object) -> dict[str, np.ndarray]:
    return {pb.name: np.array(obj.matrix_world @ pb.head) for pb in obj.pose.bones}


def main() -> None:
    args = _args()
    from make_samples import make_clip

    import addon

    addon.register()
    try:
        import io_anim_bvh.import_bvh as blender_bvh  # Debian's 3.4 opens files with the obsolete 'rU' mode
        blender_bvh.open = lambda f, mode="r", *a, **k: open(f, mode.replace("U", ""), *a, **k)

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "bench_cmu.bvh"
            path.write_text(make_clip(args.frames, skeleton="cmu"))
            print(f"Blender {bpy.app.version_string}; clip: {args.frames} frames, 31 joints, "
                  f"{path.stat().st_size / 1e6:.1f} MB")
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

            ours, theirs, parse = [], [], []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                load_bvh(path)
                parse.append(time.perf_counter() - t0)
                t, _obj = _time(bpy.ops.mocap_ik.import_bvh, filepath=str(path), scale=0.01)
                ours.append(t)
                t, _obj = _time(bpy.ops.import_anim.bvh, filepath=str(path), global_scale=0.01)
                theirs.append(t)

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

        t_ours, t_theirs = statistics.median(ours), statistics.median(theirs)
        print(f"mocap_ik.import_bvh : {t_ours:.3f} s  (runs: {', '.join(f'{t:.3f}' for t in ours)})")
        print(f"import_anim.bvh     : {t_theirs:.3f} s  (runs: {', '.join(f'{t:.3f}' for t in theirs)})")
        print(f"  of which load_bvh : {statistics.median(parse):.3f} s (parsing, addon.core.bvh)")
        print(f"speed-up            : {t_theirs / t_ours:.1f}x")
        print(f"max head difference : {worst:.2e} m over 7 frames x 31 bones")
    finally:
        addon.unregister()


if __name__ == "__main__":
    main()
