# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark of the whole-clip DLS solver, with ikpy on the same 5-DOF targets.

Run: ``python3 build.py bench solver [-- --frames 10000 --ikpy-frames 200]``

The clip is synthetic and smooth (a 1.7 m figure's left arm, metres): the animated pose
moves with a few sinusoids, and the targets are the forward kinematics of the animated pose
plus a smooth edit of about 0.2 rad per DOF (so every target is reachable, with orientation).
``start="animated"`` is the bake use case (the solve starts from the motion); ``"rest"`` is a cold start (balls
identity, hinges 0).
ikpy (benchmark-only dependency, never imported by the add-on) solves the same 5-DOF
position + orientation targets frame by frame from the animated pose.

``jump deg`` is the largest frame-to-frame change of a chain joint's local rotation in the result
(the clip's own motion row gives the animated pose's); the targets keep the wrist 1e-3 rad inside
its limit where the edit would pass it, so the solution has kinks there.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from addon.core.chain import (  # noqa: E402  # noqa: E402
    BALL,
    HINGE,
    axis_angle_matrix,
    make_chain_frames,
)
from addon.core.kinematics import chain_arrays, forward_kinematics, local_rotations  # noqa: E402
from addon.core.solver import SolverOptions, solve_dls, solve_sequence  # noqa: E402
from addon.core.transforms import (  # noqa: E402
    euler_to_matrix,
    exp_so3,  # noqa: E402
    rotation_angle,
)

OFFSETS = {"thorax": (0.0, 0.2, 0.0), "shoulder": (0.17, 0.30, 0.0), "elbow": (0.0, -0.30, 0.0),
           "wrist": (0.0, -0.27, 0.0)}
END = np.array([0.0, -0.08, 0.0])


def make_clip(kind: str, f: int):
    """Chain, frames, targets (position, rotation) for a smooth synthetic clip of ``f`` frames."""
    t = np.linspace(0.0, 40.0, f)
    names = (["thorax"] if kind == "THORAX" else []) + ["shoulder", "elbow", "wrist"]
    types = [BALL] * (len(names) - 2) + [HINGE, HINGE]
    pre = np.broadcast_to(np.eye(4), (f, len(names), 4, 4)).copy()
    for k, n in enumerate(names):
        pre[:, k, :3, 3] = OFFSETS[n]
    base = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
    base[:, :3, 3] = [0.0, 1.1, 0.0]
    base[:, :3, :3] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), 0.3 * np.sin(0.2 * t))
    anim = np.empty((f, len(names), 3, 3))
    for k, ty in enumerate(types):
        if ty == BALL:
            ang = np.stack([0.4 * np.sin(0.7 * t + k), 0.3 * np.sin(0.5 * t + 2 * k), 0.5 + 0.3 * np.cos(0.3 * t)], 1)
            anim[:, k] = euler_to_matrix(ang * (0.3 if names[k] == "thorax" else 1.0), "XYZ")
        else:
            anim[:, k] = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), 0.9 + 0.5 * np.sin(0.9 * t + k))
    chain, frames = make_chain_frames(base, pre, anim, END, types, names=names,
                                      hinge_axes={len(names) - 2: np.array([1.0, 0.0, 0.0]),
                                                  len(names) - 1: np.array([1.0, 0.0, 0.0])})
    edit = 0.2 * np.sin(np.outer(0.37 * t, np.ones(chain.n_dof)) + np.arange(chain.n_dof))
    q = frames.q_animated + edit
    q = np.clip(q, chain.limits[:, 0] + 1e-3, chain.limits[:, 1] - 1e-3)  # reachable within the hinge limits
    arrays = chain_arrays(chain, frames)
    balls = [chain.dof_offsets[k] + i for k, t in enumerate(chain.joint_types) if t == BALL for i in range(3)]
    hinges = [chain.dof_offsets[k] for k, t in enumerate(chain.joint_types) if t == HINGE]
    pose = forward_kinematics(arrays, local_rotations(chain, arrays, exp_so3(q[:, balls].reshape(f, -1, 3)),
                                                      q[:, hinges]))
    return chain, frames, pose.end, pose.rot[:, -1]


def time_solver(chain, frames, tp, tr, start: str, repeats: int = 3, **options):
    """Best wall and best CPU (process) time over ``repeats`` solves, and the last result."""
    best, best_cpu, res = np.inf, np.inf, None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = solve_sequence(chain, frames, tp, tr, SolverOptions(start=start, **options))
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return best, best_cpu, res


def max_jump(local: np.ndarray) -> float:
    """Largest frame-to-frame change of any chain joint's local rotation, degrees (smoothness of a result)."""
    return float(np.degrees(rotation_angle(local[:-1], local[1:]).max())) if len(local) > 1 else 0.0


def run_ikpy(chain, frames, tp, tr, n: int):
    """ikpy on the first ``n`` frames (position + full orientation), from the animated pose; None if n < 1."""
    if n < 1:
        return None
    try:
        from ikpy.chain import Chain
        from ikpy.link import OriginLink, URDFLink
    except ImportError:
        return None
    names = chain.names
    links = [OriginLink()]
    for axis in ("x", "y", "z"):
        off = OFFSETS[names[0]] if axis == "x" else (0.0, 0.0, 0.0)
        vec = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}[axis]
        links.append(URDFLink(name=f"shoulder_{axis}", origin_translation=off, origin_orientation=[0, 0, 0],
                              rotation=vec))
    for k in (1, 2):
        links.append(URDFLink(name=names[k], origin_translation=OFFSETS[names[k]], origin_orientation=[0, 0, 0],
                              rotation=chain.hinge_axes[k].tolist(), bounds=tuple(chain.limits[2 + k])))
    links.append(URDFLink(name="end", origin_translation=END, origin_orientation=[0, 0, 0], joint_type="fixed"))
    mask = [False, True, True, True, True, True, False]
    ik = Chain(name="arm", links=links, active_links_mask=mask)
    from addon.core.transforms import matrix_to_euler

    errs, angs = [], []
    t0 = time.perf_counter()
    for i in range(n):
        base = frames.base_to_world[i]
        inv = np.linalg.inv(base)
        p_local = inv[:3, :3] @ tp[i] + inv[:3, 3]
        r_local = inv[:3, :3] @ tr[i]
        init = np.zeros(len(links))
        init[1:4] = matrix_to_euler(frames.anim_rot[i, 0], "XYZ")
        init[4:6] = frames.q_animated[i, 3:5]
        sol = ik.inverse_kinematics(p_local, target_orientation=r_local, orientation_mode="all",
                                    initial_position=init)
        fk = ik.forward_kinematics(sol)
        errs.append(np.linalg.norm(fk[:3, 3] - p_local))
        rel = fk[:3, :3].T @ r_local
        angs.append(np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1))))
    dt = time.perf_counter() - t0
    return dt / n, np.array(errs), np.array(angs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--ikpy-frames", type=int, default=200, help="frames for ikpy (0 skips it)")
    ap.add_argument("--repeats", type=int, default=3, help="timed solves per case (best is reported)")
    ap.add_argument("--doc", action="store_true", help="write the table into docs/benchmarks.md")
    args = ap.parse_args()
    f = args.frames
    rows = []
    for kind in ("THORAX", "LEFT_ARM"):
        chain, frames, tp, tr = make_clip(kind, f)
        runs = [("", "animated", {}), ("", "rest", {})]
        for label, start, options in runs:
            dt, cpu, res = time_solver(chain, frames, tp, tr, start, max(1, args.repeats), **options)
            rows.append((f"{chain.n_dof}-DOF + orientation{label}", start, f, dt / f * 1e6, cpu / f * 1e6,
                         float(np.median(res.iterations)),
                         float(res.converged.mean()) * 100, res.position_error_m.max() * 1e3,
                         np.degrees(res.angle_error.max()), max_jump(res.local_rotations)))
        if kind == "LEFT_ARM":
            one = frames._replace(**{k: np.asarray(v)[:1] for k, v in frames._asdict().items()})
            t0, c0 = time.perf_counter(), time.process_time()
            reps = 200
            for _ in range(reps):
                r1 = solve_dls(chain, one, tp[0], tr[0])
            rows.append(("5-DOF solve_dls (1 frame)", "animated", 1, (time.perf_counter() - t0) / reps * 1e6,
                         (time.process_time() - c0) / reps * 1e6, float(r1.iterations[0]),
                         float(r1.converged[0]) * 100, r1.position_error_m[0] * 1e3, np.degrees(r1.angle_error[0]),
                         np.nan))
            n_ik = min(args.ikpy_frames, f)
            ik = run_ikpy(chain, frames, tp, tr, n_ik)
            if ik is None:
                label = "ikpy 5-DOF (skipped)" if n_ik < 1 else "ikpy 5-DOF (not installed)"
                rows.append((label, "-", 0, np.nan, np.nan, np.nan, np.nan, np.nan, np.nan, np.nan))
            else:
                per, errs, angs = ik
                rows.append(("ikpy 4.x 5-DOF + orientation", "animated", len(errs), per * 1e6, np.nan, np.nan,
                             float(np.mean((errs <= 1e-5) & (angs <= 0.01))) * 100, errs.max() * 1e3, angs.max(),
                             np.nan))
        rows.append((f"(the clip's own motion, {chain.n_dof}-DOF)", "-", f, np.nan, np.nan, np.nan, np.nan, np.nan,
                     np.nan, max_jump(frames.anim_rot)))
    print(f"{'case':36} {'start':9} {'frames':>6} {'us/frame':>10} {'cpu us/f':>9} {'med it':>7} {'conv %':>7} "
          f"{'max mm':>9} {'max deg':>9} {'jump deg':>9}")
    for r in rows:
        print(f"{r[0]:36} {r[1]:9} {r[2]:6d} {r[3]:10.1f} {r[4]:9.1f} {r[5]:7.1f} {r[6]:7.1f} {r[7]:9.2g} {r[8]:9.2g} "
              f"{r[9]:9.2f}")
    if args.doc:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from common import write_bench_doc

        write_bench_doc("solver", [
            "| case | start | frames | us a frame | CPU us a frame | median iterations | converged | max mm | "
            "max deg | largest jump deg |", "|---|---|---|---|---|---|---|---|---|---|",
            *(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.1f} | {r[4]:.1f} | {r[5]:.1f} | {r[6]:.1f}% | {r[7]:.2g} | "
              f"{r[8]:.2g} | {r[9]:.2f} |".replace("nan%", "-").replace("nan", "-") for r in rows)])


if __name__ == "__main__":
    main()
