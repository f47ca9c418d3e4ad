# SPDX-License-Identifier: GPL-3.0-or-later
"""Median latency of one single-frame solve (``solve.solve_frame`` and the ``mocap_ik.solve_frame`` operator).

    python3 build.py bench solve_frame [THORAX|LEFT_ARM ...] [--parts] [--mode=CLIP|SEED]

``static``: the target is where the hand already is (0 iterations: the fixed per-call cost).
``drag``: before each call the target moves 2-5 mm (the view layer is updated outside the timed
region), as when the user drags the Empty with live follow on: a few solver iterations.
``--mode=``: the solver mode set in the Solver panel (default: the add-on's default).
``--parts``: also the median time of each stage of one drag solve (the stages' own functions timed in place,
nested: ``_build`` is inside ``current_inputs``, the kernel inside ``solve_sequence``).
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


def _mode() -> str:
    """``--mode=X`` (the Solver panel's mode), or "default"."""
    return next((a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--mode=")), "default")


def _setup(chain: str):
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.mocap_ik.import_bvh(filepath=str(ROOT / "sample_bvh" / "trial001_like_reach.bvh"))
    obj = bpy.context.object
    obj.mocap_ik.chain = chain
    obj.mocap_ik.use_orientation = CASES.get(chain, False)
    if _mode() != "default":
        obj.mocap_ik.mode = _mode()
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


#: (module, function) pairs --parts times, in the order of a solve
PARTS = (("addon.blender.solve", "ensure_hinge_axes"), ("addon.blender.solve", "current_inputs"),
         ("addon.blender.inputs", "build_inputs"), ("addon.blender.inputs", "captured_swing"),
         ("addon.blender.inputs", "chain_frames_from_pose"), ("addon.blender.solve", "solver_options"),
         ("addon.blender.solve", "solve_sequence"), ("addon.core.whole_clip", "_reach"),
         ("addon.core.whole_clip", "_minimise"), ("addon.blender.solve", "write_pose"))


def parts(chain: str, n: int = 200) -> dict[str, float]:
    """Median microseconds of each of :data:`PARTS` in a drag solve (the functions wrapped in place)."""
    import importlib

    obj, target = _setup(chain)
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {}
    saved = []
    for mod_name, name in PARTS:
        mod = importlib.import_module(mod_name)
        fn = getattr(mod, name)
        saved.append((mod, name, fn))

        def timed(*args, _fn=fn, _name=name, **kwargs):
            t0 = time.perf_counter()
            out = _fn(*args, **kwargs)
            times.setdefault(_name, []).append(time.perf_counter() - t0)
            return out
        setattr(mod, name, timed)
    try:
        for _ in range(n):
            step = rng.normal(size=3)
            target.location = np.array(target.location) + step * (0.003 / np.linalg.norm(step))
            bpy.context.view_layer.update()
            solve.solve_frame(bpy.context.scene, obj)
    finally:
        for mod, name, fn in saved:
            setattr(mod, name, fn)
    return {f"part {name}": float(np.median(ts) * 1e6) for name, ts in times.items()}


def main() -> None:
    chains = [a for a in sys.argv[1:] if not a.startswith("-")] or ["THORAX", "LEFT_ARM"]
    addon.register()
    rows = []
    for chain in chains:
        out = bench(chain)
        if "--parts" in sys.argv[1:]:
            out.update(parts(chain))
        for k, v in out.items():
            unit = "" if "iterations" in k or "converged" in k else " us"
            print(f"{chain:9s} orient={int(CASES.get(chain, False))} mode={_mode():7s} {k:38s} {v:9.1f}{unit}")
            rows.append((chain, int(CASES.get(chain, False)), k, f"{v:.1f}{unit}"))
    if "--doc" in sys.argv[1:]:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from common import write_bench_doc

        write_bench_doc("solve_frame", ["| chain | orientation | measure | median |", "|---|---|---|---|",
                                        *(f"| {c} | {o} | {k} | {v} |" for c, o, k, v in rows)])


if __name__ == "__main__":
    main()
