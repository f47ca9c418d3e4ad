# SPDX-License-Identifier: GPL-3.0-or-later
"""Median latency of one single-frame solve (``solve.solve_frame`` and the ``mocap_ik.solve_frame`` operator).

    /work/venvs/bpy50/bin/python benchmarks/bench_solve_frame.py [THORAX|LEFT_ARM ...] [--parts]

``static``: the target is where the hand already is (0 iterations: the fixed per-call cost).
``drag``: before each call the target moves 2-5 mm (the view layer is updated outside the timed
region), as when the user drags the Empty with live follow on: a few solver iterations.
"""

from __future__ import annotations

import io
import sys
import time
from contextlib import redirect_stdout
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import addon  # noqa: E402
from addon.blender import solve  # noqa: E402

#: chain -> use_orientation: THORAX (8 DOF) can match position and rotation; LEFT_ARM (5 DOF) position only
CASES = {"THORAX": True, "LEFT_ARM": False}


def _setup(chain: str):
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.mocap_ik.import_bvh(filepath=str(ROOT / "sample_bvh" / "trial001_like_reach.bvh"))
    obj = bpy.context.object
    obj.mocap_ik.chain = chain
    obj.mocap_ik.use_orientation = CASES.get(chain, False)
    bpy.ops.mocap_ik.add_target()
    target = obj.mocap_ik.target
    target.location.z += 0.05
    bpy.context.view_layer.update()
    solve.solve_frame(bpy.context.scene, obj)
    return obj, target


def _median_us(fn, n: int, before=None) -> tuple[float, list]:
    ts, out = [], []
    for _ in range(n):
        if before is not None:
            before()
        t0 = time.perf_counter()
        r = fn()
        ts.append(time.perf_counter() - t0)
        out.append(r)
    return float(np.median(ts) * 1e6), out


def bench(chain: str, n: int = 200) -> dict[str, float]:
    obj, target = _setup(chain)
    scene = bpy.context.scene
    rng = np.random.default_rng(0)
    home = np.array(target.location)

    def move():
        step = rng.normal(size=3)
        step *= rng.uniform(0.002, 0.005) / np.linalg.norm(step)
        loc = np.array(target.location) + step
        if np.linalg.norm(loc - home) > 0.04:  # stay in reach: drift back toward the start
            loc = np.array(target.location) - step
        target.location = loc
        bpy.context.view_layer.update()

    out = {}
    out["solve_frame static"], _ = _median_us(lambda: solve.solve_frame(scene, obj), n)
    out["solve_frame drag"], res = _median_us(lambda: solve.solve_frame(scene, obj), n, move)
    its = [r.iterations for r in res]
    out["drag iterations (median)"] = float(np.median(its))
    out["drag converged"] = float(np.mean([r.converged for r in res]))
    sink = io.StringIO()
    with redirect_stdout(sink):  # the operator reports every call
        out["operator static"], _ = _median_us(bpy.ops.mocap_ik.solve_frame, n // 2)
        out["operator drag"], _ = _median_us(bpy.ops.mocap_ik.solve_frame, n // 2, move)
    return out


def main() -> None:
    chains = [a for a in sys.argv[1:] if not a.startswith("-")] or ["THORAX", "LEFT_ARM"]
    addon.register()
    for chain in chains:
        for k, v in bench(chain).items():
            unit = "" if "iterations" in k or "converged" in k else " us"
            print(f"{chain:9s} orient={int(CASES.get(chain, False))} {k:26s} {v:9.1f}{unit}")


if __name__ == "__main__":
    main()
