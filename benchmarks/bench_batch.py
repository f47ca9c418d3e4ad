# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: the batch command on every file in ../shared/bvh, against one Blender start per clip.

    python benchmarks/bench_batch.py [--blender PATH] [--repeat 1] [--folder DIR]
    python3 build.py bench batch [--blender /usr/bin/blender]

The work is the issue's: every clip, THORAX chain with orientation, target = the original hand path
moved 5 cm (forward, -Y), outputs bvh + json. Three ways, each timed as wall clock of the whole run:

* ``--jobs 1``: one batch command, one worker process baking the clips one after another;
* ``--jobs 2``: one batch command, two worker processes;
* per clip: one ``cli.py bake <clip> --jobs 0`` process per clip, one after another (what a shell loop
  over the clips would do).

Runs the command as a user would (``python addon/cli.py`` with pip bpy, or ``blender -b
--factory-startup --python addon/cli.py --`` with ``--blender``), checks that every clip worked, and
prints wall time and clips per minute, plus the load average (the machine may be shared). Not a
test: nothing is asserted about time.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CLI = ROOT / "addon" / "cli.py"
ARGS = ["--chain", "THORAX", "--orientation", "--target-offset", "0,-0.05,0", "--format", "bvh,json"]


def _command(blender: str | None, args: list[str]) -> list[str]:
    if blender:
        return [blender, "--background", "--factory-startup", "--python", str(CLI), "--", *args]
    return [sys.executable, str(CLI), *args]


def _run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    run = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seconds = time.perf_counter() - t0
    if run.returncode != 0:
        raise SystemExit(f"failed ({run.returncode}): {' '.join(cmd)}\n{run.stderr[-3000:]}")
    return seconds


def _check(out: Path, count: int) -> dict:
    summaries = list(out.rglob("summary.json"))
    results = [r for s in summaries for r in json.loads(s.read_text())["results"]]
    ok = [r for r in results if r["status"] == "ok"]
    if len(ok) != count:
        raise SystemExit(f"{len(ok)} of {count} clips worked in {out}")
    return {"frames": sum(r["report"]["frames"] for r in ok),
            "converged": sum(r["report"]["converged"] for r in ok),
            "max_mm": max(r["report"]["max_position_error_mm"] for r in ok),
            "bake_s": sum(r["timing"]["bake_s"] for r in ok)}


def main() -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blender", help="a Blender binary (default: this Python, with pip bpy)")
    parser.add_argument("--folder", default=str(ROOT.parent / "shared" / "bvh"), help="the clips")
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args(argv)
    clips = sorted(Path(args.folder).glob("*.bvh"))
    if not clips:
        raise SystemExit(f"no BVH files in {args.folder}")
    runner = args.blender or f"{sys.executable} (pip bpy)"
    print(f"{len(clips)} clips from {args.folder}; runner: {runner}; {os.cpu_count()} CPUs")
    print(f"work: {' '.join(ARGS)}")
    times: dict[str, list[float]] = {"--jobs 1": [], "--jobs 2": [], "one start per clip": []}
    info = {}
    for _ in range(args.repeat):
        for name in times:
            with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
                out = Path(tmp)
                if name == "one start per clip":
                    t = 0.0
                    for clip in clips:
                        t += _run(_command(args.blender, ["bake", str(clip), *ARGS, "--jobs", "0",
                                                          "--output", str(out / clip.stem)]))
                else:
                    jobs = name.split()[-1]
                    t = _run(_command(args.blender, ["bake", *map(str, clips), *ARGS, "--jobs", jobs,
                                                     "--output", str(out)]))
                info[name] = _check(out, len(clips))
                times[name].append(t)
            print(f"  {name}: {t:.1f} s (load {os.getloadavg()[0]:.2f})", flush=True)
    base = statistics.median(times["one start per clip"])
    print()
    print("| run | wall time | clips per minute | vs one start per clip |")
    print("|---|---|---|---|")
    for name, ts in times.items():
        t = statistics.median(ts)
        print(f"| {name} | {t:.1f} s | {60.0 * len(clips) / t:.1f} | {base / t:.2f}x |")
    i = info["--jobs 1"]
    print(f"\n{i['frames']} frames, {i['converged']} converged, max error {i['max_mm']:.4f} mm, "
          f"bake time (sum over clips, --jobs 1) {i['bake_s']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
