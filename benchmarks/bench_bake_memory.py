# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: peak memory of a very long bake (100,000 frames by default), chunked and in one chunk.

    python3 build.py bench bake_memory [--frames 100000] [--chain THORAX] [--orientation]
    blender --background --factory-startup --python benchmarks/bench_bake_memory.py -- [--frames 100000]

Imports ``sample_bvh/trial001_like_reach.bvh`` (480 frames), keys a target on the original hand path
moved 5 cm forward and 3 cm up, then extends the scene to ``--frames`` frames (the armature's and the
target's keys hold their last value) and bakes the whole range with ``bpy.ops.mocap_ik.bake``:

* with the add-on's ``CHUNK_FRAMES`` and with one chunk for the whole range (``CHUNK_FRAMES = frames``);
* each once for the resident set (``VmHWM`` after resetting it through ``/proc/self/clear_refs``,
  minus the RSS before the bake) and once under ``tracemalloc`` (peak of Python and numpy
  allocations; numpy reports its buffers to tracemalloc), so tracing does not inflate the RSS figure.

Between bakes ``restore_original`` drops the baked action. Prints a table; not a test: exits 0 once it ran.
"""

from __future__ import annotations

import argparse
import gc
import resource
import sys
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/common.py, also under blender --python
from common import quiet  # noqa: E402

SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"
OFFSET = np.array([0.0, -0.05, 0.03])  # metres: the target path is the hand path moved forward and up
MB = 1024.0 * 1024.0


def _args() -> argparse.Namespace:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000, help="frames to bake (scene range 1..N)")
    parser.add_argument("--chain", choices=("LEFT_ARM", "THORAX"), default="THORAX")
    parser.add_argument("--orientation", action="store_true", help="also match the target's rotation")
    return parser.parse_args(argv)


def _status_kb(field: str) -> int | None:
    """A ``/proc/self/status`` field in kB (VmRSS, VmHWM), or None off Linux."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False when not possible."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def setup(chain: str, orientation: bool) -> bpy.types.Object:
    """Import the sample, add a target keyed on the hand path + OFFSET; returns the armature."""
    from addon.blender import animation
    from addon.blender.rig import resolve_chain

    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    with quiet():
        assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
        obj = bpy.context.object
        obj.mocap_ik.chain = chain
        obj.mocap_ik.use_orientation = orientation
        assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    target = obj.mocap_ik.target
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    pb = obj.pose.bones[resolve_chain(obj).hand]
    pos, rot = [], []
    for f in frames:
        scene.frame_set(int(f))
        pos.append(np.array(obj.matrix_world @ pb.tail))
        m = np.array((obj.matrix_world @ pb.matrix).to_3x3())
        rot.append(m / np.linalg.norm(m, axis=0))
    animation.key_transform_path(target, frames, np.array(pos) + OFFSET, np.array(rot), name="TargetPath")
    scene.frame_set(1)
    return obj


def bake_once(obj: bpy.types.Object, frames: int, *, trace: bool) -> dict:
    """One bake of 1..frames; returns seconds, RSS before/peak/after (MB) and the tracemalloc peak (MB)."""
    from addon.blender.solve import last_report
    gc.collect()
    rss0 = _status_kb("VmRSS")
    exact_peak = _reset_peak_rss()
    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with quiet():
            assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=frames) == {'FINISHED'}
    finally:
        seconds = time.perf_counter() - t0
        traced = tracemalloc.get_traced_memory()[1] / MB if trace else None
        if trace:
            tracemalloc.stop()
    peak_kb = _status_kb("VmHWM") if exact_peak else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    report = last_report(obj)
    out = {"seconds": seconds, "rss_before_mb": (rss0 or 0) / 1024.0, "rss_peak_mb": (peak_kb or 0) / 1024.0,
           "rss_after_mb": (_status_kb("VmRSS") or 0) / 1024.0, "tracemalloc_peak_mb": traced,
           "exact_peak": exact_peak, "frames": report["frames"], "converged": report["converged"]}
    out["rss_peak_delta_mb"] = out["rss_peak_mb"] - out["rss_before_mb"]
    with quiet():
        assert bpy.ops.mocap_ik.restore_original() == {'FINISHED'}
    return out


def main() -> None:
    args = _args()
    import addon
    from addon.blender import solve

    if not hasattr(bpy.types.Object, "mocap_ik"):
        addon.register()
    obj = setup(args.chain, args.orientation)
    bpy.context.scene.frame_end = args.frames
    default_chunk = solve.CHUNK_FRAMES
    rows = []
    for label, chunk in ((f"chunks of {default_chunk}", default_chunk), ("one chunk", max(args.frames, 1))):
        solve.CHUNK_FRAMES = chunk
        rss = bake_once(obj, args.frames, trace=False)
        traced = bake_once(obj, args.frames, trace=True)
        rows.append((label, rss, traced))
    solve.CHUNK_FRAMES = default_chunk
    print(f"Blender {bpy.app.version_string}, numpy {np.__version__}; bake of {args.frames} frames, chain "
          f"{args.chain}{' + orientation' if args.orientation else ''} (sample clip: 480 frames, then held)")
    print(f"{'':<22}{'seconds':>9}{'RSS before':>12}{'RSS peak':>10}{'peak delta':>12}{'tracemalloc':>13}"
          f"{'per frame':>11}")
    for label, rss, traced in rows:
        per_frame = traced["tracemalloc_peak_mb"] * MB / args.frames
        print(f"{label:<22}{rss['seconds']:>8.2f}s{rss['rss_before_mb']:>9.1f} MB{rss['rss_peak_mb']:>7.1f} MB"
              f"{rss['rss_peak_delta_mb']:>9.1f} MB{traced['tracemalloc_peak_mb']:>10.1f} MB{per_frame:>8.0f} B")
    exact = all(r[1]["exact_peak"] for r in rows)
    print(f"converged {rows[0][1]['converged']}/{rows[0][1]['frames']}; RSS peak "
          f"{'from VmHWM reset before each bake' if exact else 'is the process max (ru_maxrss): no reset possible'}")
    sys.stdout.flush()


main()
