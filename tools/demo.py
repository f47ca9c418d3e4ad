# SPDX-License-Identifier: GPL-3.0-or-later
"""The main job on the bundled sample: a target path 10 cm in front of the hand, baked with both chains.

    python3 build.py demo [--out DIR] [--update-docs]

Imports ``sample_bvh/trial001_like_reach.bvh``, adds the target Empty and animates it along the
original left-hand path moved 10 cm forward (rotation: the hand's original world rotation), bakes
the ``LEFT_ARM`` chain (position only) and the ``THORAX`` chain (position + orientation), and writes
``DIR/demo.blend`` (THORAX bake assigned, the LEFT_ARM bake kept as a fake-user action),
``DIR/demo_report.json`` and ``DIR/demo.png``. ``--update-docs`` also copies the picture to
``docs/demo.png``. Nothing else in the repository is written; the working directory does not matter.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"
DOCS_PNG = ROOT / "docs" / "demo.png"
OFFSET_M = 0.10
CHAINS = (("LEFT_ARM", False), ("THORAX", True))
COLORS = {"original": "#9a9a9a", "target": "#111111", "LEFT_ARM": "#e07b00", "THORAX": "#1f6fd1"}


class DemoError(RuntimeError):
    """A step of the demo failed; the message says which and why."""


def _setup_blender():
    """Import bpy and register the add-on from this checkout."""
    sys.dont_write_bytecode = True  # no __pycache__ in the checkout
    sys.path.insert(0, str(ROOT))
    import bpy

    import addon

    addon.register()
    return bpy


def _world_tail_and_rot(obj, bone: str) -> tuple[np.ndarray, np.ndarray]:
    """World position of ``bone``'s tail and its world rotation (3x3, scale removed), current frame."""
    pb = obj.pose.bones[bone]
    tail = np.array(obj.matrix_world @ pb.tail, dtype=np.float64)
    rot = np.array((obj.matrix_world @ pb.matrix).to_3x3().normalized(), dtype=np.float64)
    return tail, rot


def _sample_hand(scene, obj, bone: str, frames: np.ndarray, prop: str | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Per frame: hand tail (F, 3), hand rotation (F, 3, 3) and, if ``prop`` is given, that custom property."""
    tails = np.empty((len(frames), 3))
    rots = np.empty((len(frames), 3, 3))
    values = np.empty(len(frames)) if prop else None
    for i, f in enumerate(frames):
        scene.frame_set(int(f))
        tails[i], rots[i] = _world_tail_and_rot(obj, bone)
        if prop:
            values[i] = float(obj[prop])
    return tails, rots, values


def _pose_segments(scene, obj, frame: int) -> np.ndarray:
    """``(B, 2, 3)`` world head/tail of every bone at ``frame`` (a stick figure)."""
    scene.frame_set(frame)
    mw = obj.matrix_world
    return np.array([[mw @ pb.head, mw @ pb.tail] for pb in obj.pose.bones], dtype=np.float64)


def _body_frame(scene, obj, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The character's horizontal forward and left directions, measured on the motion.

    Left is the right-hip-to-left-hip vector (mean over the clip), forward is left x up; the toes
    must agree (they point forward), otherwise the data is not what this demo expects.
    """
    up = np.array([0.0, 0.0, 1.0])
    hips, toes = [], []
    mw = obj.matrix_world
    for f in frames[:: max(1, len(frames) // 40)]:
        scene.frame_set(int(f))
        pb = obj.pose.bones
        hips.append(np.array(mw @ pb["lfemur"].head) - np.array(mw @ pb["rfemur"].head))
        toes.append(np.array(mw @ pb["ltoes"].tail) - np.array(mw @ pb["lfoot"].head))
    left = np.mean(hips, axis=0)
    left -= up * left.dot(up)
    left /= np.linalg.norm(left)
    forward = np.cross(left, up)
    toe = np.mean(toes, axis=0)
    toe -= up * toe.dot(up)
    toe /= np.linalg.norm(toe)
    if forward.dot(toe) < 0.9:
        raise DemoError(f"forward from the hips {forward.round(3)} disagrees with the toes {toe.round(3)}")
    return forward, left


def _quaternions(rots: np.ndarray) -> np.ndarray:
    """``(F, 4)`` w-first unit quaternions of ``rots``, signs made continuous."""
    from mathutils import Matrix

    q = np.array([list(Matrix(r.tolist()).to_quaternion()) for r in rots])
    for i in range(1, len(q)):
        if q[i].dot(q[i - 1]) < 0.0:
            q[i] = -q[i]
    return q


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-frame angle (degrees) between rotation stacks ``a`` and ``b``."""
    rel = np.einsum("fji,fjk->fik", a, b)
    cos = (np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0
    # sin from the skew part: arccos alone loses small angles to float32 noise in the matrices.
    axial = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], axis=1)
    return np.degrees(np.arctan2(np.linalg.norm(axial, axis=1) / 2.0, cos))


def run(out: Path) -> dict:
    """Do the whole demo; return what the picture and the summary need."""
    bpy = _setup_blender()
    from addon.blender import animation
    from addon.blender.rig import resolve_chain
    from addon.blender.solve import ERROR_PROPERTY

    t_start = time.perf_counter()
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    if not SAMPLE.is_file():
        raise DemoError(f"bundled sample missing: {SAMPLE}")
    if bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE), update_scene_fps=True) != {'FINISHED'}:
        raise DemoError(f"importing {SAMPLE.name} failed")
    scene = bpy.context.scene
    obj = bpy.context.object
    if obj is None or obj.type != 'ARMATURE':
        raise DemoError("the import did not leave an active armature")
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    hand = resolve_chain(obj).hand

    # The original motion, sampled once before any bake.
    forward, left = _body_frame(scene, obj, frames)
    orig_tail, orig_rot, _ = _sample_hand(scene, obj, hand, frames)
    reach = orig_tail - orig_tail[0]
    peak = int(np.argmax(reach @ forward))
    if reach[peak] @ forward < 0.1:
        raise DemoError(f"the sample's hand does not reach forward (peak {reach[peak] @ forward:.3f} m)")
    rest_frame, peak_frame = int(frames[0]), int(frames[peak])
    figures = {"original": _pose_segments(scene, obj, peak_frame), "rest": _pose_segments(scene, obj, rest_frame)}

    # The target: the hand path moved forward, rotated like the hand.
    scene.frame_set(int(frames[0]))
    if bpy.ops.mocap_ik.add_target() != {'FINISHED'}:
        raise DemoError("mocap_ik.add_target failed")
    empty = obj.mocap_ik.target
    target_pos = orig_tail + OFFSET_M * forward
    empty.rotation_mode = 'QUATERNION'
    action = animation.new_action_for(empty, "Target")
    curves = [("location", i, "Object Transforms") for i in range(3)]
    curves += [("rotation_quaternion", i, "Object Transforms") for i in range(4)]
    animation.write_curves(empty, action, curves, frames, np.hstack([target_pos, _quaternions(orig_rot)]))

    results = {}
    for chain, use_orientation in CHAINS:
        obj.mocap_ik.chain = chain
        obj.mocap_ik.use_orientation = use_orientation
        bpy.context.view_layer.objects.active = obj
        if bpy.ops.mocap_ik.bake() != {'FINISHED'}:
            raise DemoError(f"baking {chain} failed (see the messages above)")
        report = json.loads(obj.mocap_ik.report_json)
        tails, rots, err_prop = _sample_hand(scene, obj, hand, frames, ERROR_PROPERTY)
        measured = np.linalg.norm(tails - target_pos, axis=1) * 1000.0
        # The keyed error must be what the baked keys really give (to float32 key precision).
        gap = float(np.abs(measured - err_prop).max())
        if gap > 0.05:
            raise DemoError(f"{chain}: keyed error differs from the baked hand's distance by {gap:.3f} mm")
        angle = _angle_deg(rots, orig_rot)
        if use_orientation and abs(float(angle.max()) - report["max_orientation_error_deg"]) > 0.01:
            raise DemoError(f"{chain}: reported max orientation error {report['max_orientation_error_deg']:.4f}° "
                            f"but the baked hand is {float(angle.max()):.4f}° off")
        results[chain] = {"report": report, "tails": tails, "error_mm": measured,
                          "angle_deg": angle, "use_orientation": use_orientation,
                          "pose": _pose_segments(scene, obj, peak_frame)}
        if chain != CHAINS[-1][0]:  # keep this bake for inspection; the next bake replaces the assigned one
            keep = obj.animation_data.action.copy()
            keep.name = f"{obj.name}_IK_{chain}"
            keep.use_fake_user = True

    scene.frame_set(int(frames[0]))
    out.mkdir(parents=True, exist_ok=True)
    blend = out / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=False)
    return {"bpy": bpy.app.version_string, "frames": frames, "forward": forward, "left": left,
            "original": orig_tail, "target": target_pos, "results": results, "figures": figures,
            "peak_frame": peak_frame, "rest_frame": rest_frame, "tolerance_mm": obj.mocap_ik.tolerance * 1000.0,
            "fps": scene.render.fps / scene.render.fps_base, "seconds": time.perf_counter() - t_start}


def write_report(data: dict, path: Path) -> dict:
    """``demo_report.json``: the sample, the target offset and, per chain, the bake report's figures."""
    chains = {}
    for chain, res in data["results"].items():
        r = res["report"]
        chains[chain] = {
            "orientation": res["use_orientation"],
            "frames": r["frames"],
            "converged": r["converged"],
            "max_position_error_mm": r["max_position_error_mm"],
            "mean_position_error_mm": r["mean_position_error_mm"],
            "max_orientation_error_deg": r["max_orientation_error_deg"],
            "seconds": r["seconds"],
            "worst_frame": r["worst_frame"],
            "not_converged_frames": len(r["not_converged_frames"]),
            "warnings": r["warnings"],
        }
    report = {"sample": SAMPLE.name, "blender": data["bpy"],
              "target": f"original left-hand path moved {OFFSET_M * 100:.0f} cm forward, hand's original rotation",
              "forward": [round(float(v), 4) for v in data["forward"]], "chains": chains}
    path.write_text(json.dumps(report, indent=2) + "\n")
    return report


def _side(points: np.ndarray, forward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Side-view coordinates (forward, up) of ``(..., 3)`` points."""
    return points @ forward, points[..., 2]


def draw(data: dict, path: Path) -> None:
    """``demo.png``: the hand paths seen from the side, and the per-frame error of both bakes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 13, "axes.titlesize": 15, "axes.labelsize": 13, "legend.fontsize": 11.5,
                         "axes.spines.top": False, "axes.spines.right": False})
    fwd = data["forward"]
    fig, (ax, ex) = plt.subplots(1, 2, figsize=(16, 8), dpi=100, gridspec_kw={"width_ratios": [1, 1.25]})

    # Left: side view (forward to the right, up), stick figures at the rest frame and at the peak of the reach.
    def stick(segs: np.ndarray, color: str, lw: float, alpha: float, label: str | None) -> None:
        for k, seg in enumerate(segs):
            x, y = _side(seg, fwd)
            ax.plot(x, y, color=color, lw=lw, alpha=alpha, solid_capstyle="round", label=label if k == 0 else None)

    stick(data["figures"]["original"], "#c4c4c4", 5, 1.0, f"original pose, frame {data['peak_frame']}")
    stick(data["results"]["THORAX"]["pose"], COLORS["THORAX"], 2, 0.6, f"THORAX bake, frame {data['peak_frame']}")
    x, y = _side(data["original"], fwd)
    ax.plot(x, y, color=COLORS["original"], lw=2.5, ls="--", label="original hand path")
    x, y = _side(data["target"], fwd)
    ax.plot(x, y, color=COLORS["target"], lw=7, alpha=0.18, solid_capstyle="round",
            label=f"target: original + {OFFSET_M * 100:.0f} cm forward")
    for chain in ("LEFT_ARM", "THORAX"):
        x, y = _side(data["results"][chain]["tails"], fwd)
        ax.plot(x, y, color=COLORS[chain], lw=2, label=f"{chain} baked hand")
    i = int(np.argmax(data["original"] @ fwd))
    (x0, x1), (y0, _y1) = _side(np.stack([data["original"][i], data["target"][i]]), fwd)
    ax.annotate("", (x1, y0 + 0.05), (x0, y0 + 0.05), arrowprops={"arrowstyle": "->", "lw": 1.5, "color": "#333333"})
    ax.text(0.5 * (x0 + x1), y0 + 0.06, f"+{OFFSET_M * 100:.0f} cm", ha="center", va="bottom", fontsize=12)
    pts = np.concatenate([data["original"], data["target"]])
    lo_x, hi_x = (pts @ fwd).min(), (pts @ fwd).max()
    lo_y, hi_y = pts[:, 2].min(), data["figures"]["original"][..., 2].max()
    ax.set_xlim(min(lo_x, -0.2) - 0.05, hi_x + 0.1)
    ax.set_ylim(lo_y - 0.3, hi_y + 0.08)
    ax.set_aspect("equal")
    ax.set_xlabel("forward (m)")
    ax.set_ylabel("height (m)")
    ax.set_title("Upper body and left-hand paths, seen from the left")
    ax.grid(alpha=0.25)
    ax.legend(loc="lower right", frameon=False)

    # Right: per-frame error of both bakes, log scale.
    frames = data["frames"]
    seconds = frames / data["fps"]
    floor = 2e-5
    ex.axhspan(floor, 1e-4, color="#eeeeee", lw=0)
    ex.text(seconds[0] + 0.02 * (seconds[-1] - seconds[0]), 1.3 * floor, "float32 key precision", color="#777777",
            fontsize=11, va="bottom")
    ex.axhline(data["tolerance_mm"], color="#555555", lw=1, ls=":")
    ex.text(seconds[-1], data["tolerance_mm"] * 1.15, f"solver tolerance {data['tolerance_mm']:.2g} mm",
            ha="right", va="bottom", color="#555555", fontsize=11)
    for chain in ("LEFT_ARM", "THORAX"):
        res = data["results"][chain]
        r = res["report"]
        label = (f"{chain}{' + orientation' if res['use_orientation'] else ''}: "
                 f"{r['converged']}/{r['frames']} converged, max {r['max_position_error_mm']:.3g} mm")
        if r["max_orientation_error_deg"] is not None:
            label += f", {r['max_orientation_error_deg']:.2g}°"
        label += f", {r['seconds']:.2f} s"
        ex.plot(seconds, np.maximum(res["error_mm"], floor), color=COLORS[chain], lw=2, label=label)
        mid = 0.5 * (seconds[0] + seconds[-1])
        if r["converged"] == r["frames"]:
            note, y, va = "reached on every frame", 1.25 * res["error_mm"].max(), "bottom"
        else:
            note, y, va = "out of reach: the arm is straight, the shoulder fixed", 0.8 * res["error_mm"].min(), "top"
        ex.text(mid, y, note, ha="center", va=va, color=COLORS[chain], fontsize=12.5)
    ex.set_yscale("log")
    ex.set_xlim(seconds[0], seconds[-1])
    ex.set_ylim(floor, None)
    ex.set_xlabel("time (s)")
    ex.set_ylabel("hand-to-target distance (mm)")
    ex.set_title("Position error per frame (baked keys, measured in Blender)")
    ex.grid(alpha=0.25, which="both")
    ex.legend(loc="center left", bbox_to_anchor=(0.0, 0.56), frameon=False)

    fig.suptitle(f"Mocap IK on {SAMPLE.name}: target {OFFSET_M * 100:.0f} cm in front of the left hand, "
                 f"{len(frames)} frames baked (Blender {data['bpy']})", fontsize=17, y=0.98)
    fig.text(0.5, 0.915, "LEFT_ARM: shoulder 3 + elbow 1 + wrist 1 DOF, shoulder fixed, position only    "
             "THORAX: + thorax 3 DOF, position and orientation", ha="center", fontsize=12.5, color="#444444")
    fig.tight_layout(rect=(0, 0, 1, 0.915))
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "out", help="output folder (default: <repo>/out)")
    parser.add_argument("--update-docs", action="store_true", help="also copy the picture to docs/demo.png")
    args = parser.parse_args(argv)
    out = args.out.resolve()
    try:
        data = run(out)
        report = write_report(data, out / "demo_report.json")
        draw(data, out / "demo.png")
        if args.update_docs:
            DOCS_PNG.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(out / "demo.png", DOCS_PNG)
    except Exception as err:  # noqa: BLE001 - one clear line instead of a traceback for the user
        print(f"demo: FAILED: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    print(f"demo: {SAMPLE.name}, target = hand path + {OFFSET_M * 100:.0f} cm along {report['forward']} (forward)")
    for chain, c in report["chains"].items():
        ori = "" if c["max_orientation_error_deg"] is None else f", max {c['max_orientation_error_deg']:.3g} deg"
        print(f"  {chain:8s} {c['converged']}/{c['frames']} frames converged, max {c['max_position_error_mm']:.3g} mm, "
              f"mean {c['mean_position_error_mm']:.3g} mm{ori}, bake {c['seconds']:.2f} s")
    print(f"  wrote {out / 'demo.blend'}, {out / 'demo_report.json'}, {out / 'demo.png'}"
          + (f", {DOCS_PNG}" if args.update_docs else "") + f" in {data['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
