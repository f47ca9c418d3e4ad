# SPDX-License-Identifier: GPL-3.0-or-later
"""The three motion-quality round trips (edit, rest, overreach) on every clip in ../shared/bvh (or DIR).

    python3 build.py bench roundtrip [--frames 900] [--dir DIR] [--scenario edit|rest|overreach ...]
                                     [--mode ROBUST|CLIP]

One row per clip x chain x scenario: pass, share of frames within tolerance, largest frame-to-frame joint
rotation against the reference motion's, max error (mm per 1.7 m of body), bake seconds; then a total.
The scenarios and the pass rule are those of ../shared/DESIGN.md (blender_tests/roundtrip_cases.py).
"""

from __future__ import annotations

import argparse
import io
import sys
from contextlib import redirect_stdout
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "blender_tests"))

from roundtrip_cases import CHAINS, SCENARIOS, run  # noqa: E402

import addon  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--dir", type=Path, default=ROOT.parent / "shared" / "bvh")
    ap.add_argument("--scenario", action="append", choices=SCENARIOS)
    ap.add_argument("--mode", choices=["ROBUST", "CLIP"], help="the solver mode set in the Solver panel "
                    "(default: the add-on's default)")
    args = ap.parse_args()
    files = sorted(args.dir.glob("*.bvh"))
    if not files:
        print(f"no BVH files in {args.dir}")
        return 2
    addon.register()
    rows = []
    print(f"{'clip':34} {'chain':8} {'scenario':9} {'pass':4} {'within':>7} {'jump':>7} {'ref':>7} {'ratio':>6} "
          f"{'max mm':>9} {'bake s':>7}", flush=True)
    for path in files:
        for chain, _rot in CHAINS:
            for scenario in args.scenario or SCENARIOS:
                with redirect_stdout(io.StringIO()):
                    out = run(path, chain, scenario, max_frames=args.frames,
                              settings=None if args.mode is None else {"mode": args.mode})
                rows.append(out)
                print(f"{path.stem[:34]:34} {chain:8} {scenario:9} {'yes' if out.ok else 'NO':4} {out.within:7.1%} "
                      f"{out.max_jump_deg:7.2f} {out.ref_jump_deg:7.2f} {out.ratio:6.2f} {out.max_error_mm:9.4f} "
                      f"{out.bake_seconds:7.2f}", flush=True)
    for scenario in args.scenario or SCENARIOS:
        n = len(files) * len(CHAINS)
        ok = sum(r.ok for r, (_p, _c, s) in zip(rows, _keys(files, args.scenario or SCENARIOS)) if s == scenario)
        print(f"{scenario}: {ok}/{n} pass")
    print(f"total: {sum(r.ok for r in rows)}/{len(rows)} pass, {sum(r.frames for r in rows)} frames, "
          f"{sum(r.bake_seconds for r in rows):.1f} s baking")
    addon.unregister()
    return 0


def _keys(files, scenarios):
    return [(p, c, s) for p in files for c, _r in CHAINS for s in scenarios]


if __name__ == "__main__":
    sys.exit(main())
