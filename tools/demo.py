# SPDX-License-Identifier: GPL-3.0-or-later
"""The main job on the bundled sample: one reachable target path per chain, baked with both chains.

    python3 build.py demo [--out DIR] [--update-docs]

Imports ``sample_bvh/trial001_like_reach.bvh`` and adds two target Empties:

* ``THORAX`` (position + orientation): the original left-hand path moved 10 cm forward, rotated like
  the original hand. The arm alone cannot get there (it is almost straight on every frame and its
  shoulder is fixed); leaning the thorax can.
* ``LEFT_ARM`` (position only): the path the hand tail traces when the elbow is bent 30 degrees more
  (flexion, about the detected hinge axis) on every frame, moved 2 cm forward. It is checked to lie
  inside the arm's reach from the animated shoulder on every frame before anything is baked.

Each chain is baked onto its own target. Then one edit of the edit stack: a pin (``mocap_ik.add_edit`` on frame
PIN_START: the left hand held where it is for one second, 10-frame blends in and out), baked with
``mocap_ik.bake_edits`` on the THORAX chain; the demo checks that the hand stays still where the weight is 1 and
that every key outside the window is the original's.

The demo writes ``DIR/demo.blend`` (the pin bake assigned, the THORAX and LEFT_ARM bakes kept as fake-user
actions), ``DIR/demo_report.json`` (with the edit) and ``DIR/demo.png``.
``--update-docs`` also copies the picture to ``docs/demo.png``. Nothing else in the repository is
written; the working directory does not matter.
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
OFFSET_M = 0.10  # THORAX target: the original hand path moved this far forward
BEND_DEG = 30.0  # LEFT_ARM target: the hand path with the elbow flexed this much more ...
ARM_OFFSET_M = 0.02  # ... then moved this far forward
REACH_MARGIN_MM = 10.0  # the LEFT_ARM target must lie at least this far inside the arm's reach
CHAINS = (("LEFT_ARM", False), ("THORAX", True))
COLORS = {"original": "#9a9a9a", "LEFT_ARM": "#e07b00", "THORAX": "#1f6fd1", "PIN": "#2a9d3c"}
PIN_START = 200  # the pin: the left hand held from this frame for one second ...
PIN_BLEND = 10  # ... easing in and out over this many frames
TARGET_TEXT = {
    "THORAX": f"original left-hand path moved {OFFSET_M * 100:.0f} cm forward, hand's original rotation",
    "LEFT_ARM": f"left-hand path with the elbow flexed {BEND_DEG:.0f}° more on every frame, moved "
                f"{ARM_OFFSET_M * 100:.0f} cm forward (position only)",
}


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


def _pose_segments(scene, obj, frame: int, bones: tuple[str, ...] | None = None) -> np.ndarray:
    """``(B, 2, 3)`` world head/tail of every bone (or of ``bones``) at ``frame`` (a stick figure)."""
    scene.frame_set(frame)
    mw = obj.matrix_world
    pbs = obj.pose.bones if bones is None else [obj.pose.bones[n] for n in bones]
    return np.array([[mw @ pb.head, mw @ pb.tail] for pb in pbs], dtype=np.float64)


def _rotation4(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` rotations by ``angles`` (radians) about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    a = np.asarray(angles, dtype=np.float64)[..., None, None]
    out = np.broadcast_to(np.eye(4), a.shape[:-2] + (4, 4)).copy()
    out[..., :3, :3] = np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)
    return out


def _bent_elbow_path(bpy, scene, obj, rig, frames: np.ndarray) -> dict:
    """The hand-tail path with the elbow flexed ``BEND_DEG`` more, and the arm's reach, per frame.

    Uses the elbow hinge axis of ``mocap_ik.detect_axes`` (forearm bone's local frame, positive =
    flexion). On every frame the forearm's animated rotation is composed with the extra rotation
    (``R_anim @ Rot(axis, BEND_DEG)``) and Blender evaluates the pose (the keys are untouched; the
    next ``frame_set`` restores the motion); the same hand tail is also computed in numpy from the
    unbent pose matrices, and both must agree.
    The reach from the shoulder (the upper arm's head; a free ball joint) is the range of
    shoulder-to-hand-tail distances over the elbow's whole hinge range, the wrist as animated.
    """
    from mathutils import Matrix

    from addon.core.hinges import swing_twist

    if bpy.ops.mocap_ik.detect_axes() != {'FINISHED'}:
        raise DemoError("mocap_ik.detect_axes failed")
    axis = np.array(obj.mocap_ik.elbow_axis, dtype=np.float64)
    lo, hi = obj.mocap_ik.elbow_limits
    if abs(np.linalg.norm(axis) - 1.0) > 1e-4 or not hi > lo:
        raise DemoError(f"detect_axes gave elbow axis {axis.round(4)} and limits ({lo:.3f}, {hi:.3f}) rad")
    shoulder, elbow = rig.ik_bones[-3], rig.ik_bones[-2]
    bend = np.radians(BEND_DEG)
    rot = _rotation4(axis, bend)
    sweep = np.linspace(lo, hi, 331)
    out = {name: np.empty(len(frames)) for name in ("theta", "reach_min", "reach_max")}
    out.update(tail=np.empty((len(frames), 3)), shoulder=np.empty((len(frames), 3)), gap=0.0)
    pbs = obj.pose.bones
    for i, f in enumerate(frames):
        scene.frame_set(int(f))
        mw = np.array(obj.matrix_world)
        elbow_world = mw @ np.array(pbs[elbow].matrix)
        tail_local = np.linalg.solve(np.array(pbs[elbow].matrix), np.append(np.array(pbs[rig.hand].tail), 1.0))
        out["shoulder"][i] = (mw @ np.append(np.array(pbs[shoulder].head), 1.0))[:3]
        basis = np.array(pbs[elbow].matrix_basis)
        theta = float(swing_twist(basis[None, :3, :3], axis)[1][0])
        out["theta"][i] = theta
        numpy_tail = (elbow_world @ rot @ tail_local)[:3]
        # The elbow at every angle of its hinge range: the distances the hand can have from the shoulder.
        swept = np.einsum("ij,sjk,k->si", elbow_world, _rotation4(axis, sweep - theta), tail_local)[:, :3]
        dist = np.linalg.norm(swept - out["shoulder"][i], axis=1)
        out["reach_min"][i], out["reach_max"][i] = dist.min(), dist.max()
        # Blender's own evaluation of the bent pose (only the keyed rotation channel is written, so
        # the next frame_set restores it; matrix_basis would leave float32 residue in the unkeyed scale).
        bent_rot = Matrix((basis[:3, :3] @ rot[:3, :3]).tolist())
        if pbs[elbow].rotation_mode == 'QUATERNION':
            pbs[elbow].rotation_quaternion = bent_rot.to_quaternion()
        elif pbs[elbow].rotation_mode == 'AXIS_ANGLE':
            raise DemoError(f"{elbow!r} uses axis-angle rotation; the demo expects Euler or quaternion keys")
        else:
            pbs[elbow].rotation_euler = bent_rot.to_euler(pbs[elbow].rotation_mode, pbs[elbow].rotation_euler)
        bpy.context.view_layer.update()
        out["tail"][i] = np.array(obj.matrix_world @ pbs[rig.hand].tail, dtype=np.float64)
        out["gap"] = max(out["gap"], float(np.linalg.norm(out["tail"][i] - numpy_tail)))
    if out["gap"] > 1e-5:
        raise DemoError(f"bent elbow: Blender's pose and the numpy FK differ by {out['gap'] * 1000:.4f} mm")
    bent = out["theta"] + bend
    if bent.max() > hi:
        raise DemoError(f"elbow +{BEND_DEG:.0f}° leaves its hinge range on frame {int(frames[np.argmax(bent)])} "
                        f"({np.degrees(bent.max()):.1f}° > {np.degrees(hi):.1f}°)")
    out["limits"] = (lo, hi)
    out["axis"] = axis
    return out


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


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-frame angle (degrees) between rotation stacks ``a`` and ``b``."""
    rel = np.einsum("fji,fjk->fik", a, b)
    cos = (np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0
    # sin from the skew part: arccos alone loses small angles to float32 noise in the matrices.
    axial = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], axis=1)
    return np.degrees(np.arctan2(np.linalg.norm(axial, axis=1) / 2.0, cos))


def run(out: Path) -> dict:
    """Do the whole demo; return what the picture and the summary need."""
    from addon.blender.solve import last_report
    bpy = _setup_blender()
    from addon.blender import animation
    from addon.blender.keys import ERROR_PROPERTY
    from addon.blender.rig import resolve_chain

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
    obj.mocap_ik.chain = "LEFT_ARM"  # the target construction below uses this chain's bones and elbow axis
    hand = resolve_chain(obj).hand

    # The original motion, sampled once before any bake.
    forward, left = _body_frame(scene, obj, frames)
    orig_tail, orig_rot, _ = _sample_hand(scene, obj, hand, frames)
    reach = orig_tail - orig_tail[0]
    peak = int(np.argmax(reach @ forward))
    if reach[peak] @ forward < 0.1:
        raise DemoError(f"the sample's hand does not reach forward (peak {reach[peak] @ forward:.3f} m)")
    rest_frame, peak_frame = int(frames[0]), int(frames[peak])
    arm_bones = resolve_chain(obj).path  # LEFT_ARM: upper arm, forearm, hand
    figures = {"original": _pose_segments(scene, obj, peak_frame), "rest": _pose_segments(scene, obj, rest_frame),
               "arm": _pose_segments(scene, obj, peak_frame, arm_bones)}

    # LEFT_ARM's target: the hand path of the same motion with the elbow bent further, then a little forward.
    bent = _bent_elbow_path(bpy, scene, obj, resolve_chain(obj), frames)
    scene.frame_set(int(frames[0]))
    restored = np.linalg.norm(_world_tail_and_rot(obj, hand)[0] - orig_tail[0])
    if restored > 1e-9:
        raise DemoError(f"frame_set did not restore the unbent pose (hand {restored * 1000:.6f} mm off)")
    targets = {"THORAX": orig_tail + OFFSET_M * forward, "LEFT_ARM": bent["tail"] + ARM_OFFSET_M * forward}
    dist = np.linalg.norm(targets["LEFT_ARM"] - bent["shoulder"], axis=1)
    slack = np.minimum(bent["reach_max"] - dist, dist - bent["reach_min"]) * 1000.0
    worst = int(np.argmin(slack))
    if slack[worst] < REACH_MARGIN_MM:
        raise DemoError(f"LEFT_ARM target out of the arm's reach on frame {int(frames[worst])}: {dist[worst]:.4f} m "
                        f"from the shoulder, reach {bent['reach_min'][worst]:.4f}-{bent['reach_max'][worst]:.4f} m "
                        f"(needs {REACH_MARGIN_MM:.0f} mm inside)")
    reach_check = {"min_margin_mm": float(slack[worst]), "frame": int(frames[worst]),
                   "elbow_deg": (float(np.degrees(bent["theta"].min())), float(np.degrees(bent["theta"].max()))),
                   "elbow_limits_deg": tuple(float(np.degrees(v)) for v in bent["limits"])}

    # One Empty per chain; THORAX's is also rotated like the original hand (orientation is solved there).
    empties = {}
    for chain, _ori in CHAINS:
        if bpy.ops.mocap_ik.add_target() != {'FINISHED'}:
            raise DemoError("mocap_ik.add_target failed")
        empty = empties[chain] = obj.mocap_ik.target
        empty.name = f"{obj.name}_target_{chain}"
        animation.key_transform_path(empty, frames, targets[chain], orig_rot if chain == "THORAX" else None,
                                     name=f"Target_{chain}")

    results = {}
    for chain, use_orientation in CHAINS:
        obj.mocap_ik.chain = chain
        obj.mocap_ik.use_orientation = use_orientation
        obj.mocap_ik.target = empties[chain]
        bpy.context.view_layer.objects.active = obj
        if bpy.ops.mocap_ik.bake() != {'FINISHED'}:
            raise DemoError(f"baking {chain} failed (see the messages above)")
        report = last_report(obj)
        if report["converged"] != report["frames"]:
            raise DemoError(f"{chain}: only {report['converged']}/{report['frames']} frames converged on a "
                            f"reachable target (worst frame {report['worst_frame']})")
        if chain == "LEFT_ARM" and np.abs(np.array(obj.mocap_ik.elbow_axis) - bent["axis"]).max() > 1e-6:
            raise DemoError(f"the bake's elbow axis {tuple(obj.mocap_ik.elbow_axis)} is not the one the target "
                            f"was bent about {tuple(bent['axis'])}")
        tails, rots, err_prop = _sample_hand(scene, obj, hand, frames, ERROR_PROPERTY)
        measured = np.linalg.norm(tails - targets[chain], axis=1) * 1000.0
        # The keyed error must be what the baked keys really give (to float32 key precision).
        gap = float(np.abs(measured - err_prop).max())
        if gap > 0.05:
            raise DemoError(f"{chain}: keyed error differs from the baked hand's distance by {gap:.3f} mm")
        angle = _angle_deg(rots, orig_rot)
        if use_orientation and abs(float(angle.max()) - report["max_orientation_error_deg"]) > 0.01:
            raise DemoError(f"{chain}: reported max orientation error {report['max_orientation_error_deg']:.4f}° "
                            f"but the baked hand is {float(angle.max()):.4f}° off")
        results[chain] = {"report": report, "tails": tails, "error_mm": measured, "target": targets[chain],
                          "key_gap_mm": gap, "angle_deg": angle, "use_orientation": use_orientation,
                          "empty": empties[chain].name,
                          "pose": _pose_segments(scene, obj, peak_frame),
                          "arm": _pose_segments(scene, obj, peak_frame, arm_bones)}
        # keep this bake for inspection; the next bake replaces the assigned one
        keep = obj.animation_data.action.copy()
        keep.name = f"{obj.name}_IK_{chain}"
        keep.use_fake_user = True

    pin = _pin(bpy, scene, obj, hand, frames, orig_tail)
    scene.frame_set(int(frames[0]))
    out.mkdir(parents=True, exist_ok=True)
    blend = out / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=False)
    return {"bpy": bpy.app.version_string, "frames": frames, "forward": forward, "left": left,
            "original": orig_tail, "results": results, "pin": pin, "figures": figures, "reach": reach_check,
            "peak_frame": peak_frame, "rest_frame": rest_frame, "tolerance_mm": obj.mocap_ik.tolerance * 1000.0,
            "fps": scene.render.fps / scene.render.fps_base, "seconds": time.perf_counter() - t_start}


def _pin(bpy, scene, obj, hand: str, frames: np.ndarray, orig_tail: np.ndarray) -> dict:
    """The edit: pin the left hand on PIN_START for one second (PIN_BLEND-frame blends), THORAX, bake_edits."""
    from addon.blender import animation
    from addon.blender.keys import ERROR_PROPERTY
    from addon.blender.solve import last_report

    fps = scene.render.fps / scene.render.fps_base
    start, end = PIN_START, PIN_START + int(round(fps))
    obj.mocap_ik.chain = "THORAX"
    obj.mocap_ik.use_orientation = False
    baked = obj.mocap_ik.baked_action
    scene.frame_set(start)
    for o in scene.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = obj
    if bpy.ops.mocap_ik.add_edit(frame_start=start, frame_end=end, blend_in=PIN_BLEND, blend_out=PIN_BLEND) \
            != {'FINISHED'}:
        raise DemoError("mocap_ik.add_edit failed")
    edit = obj.mocap_ik.edits[0]
    original = obj.mocap_ik.original_action
    if bpy.ops.mocap_ik.bake_edits() != {'FINISHED'}:
        raise DemoError("mocap_ik.bake_edits failed (see the messages above)")
    if baked is not None and obj.animation_data.action == baked:
        raise DemoError("bake_edits did not make a new action")
    report = last_report(obj)
    if report["converged"] != report["frames"]:
        raise DemoError(f"pin: only {report['converged']}/{report['frames']} frames converged")
    tails, _rots, err = _sample_hand(scene, obj, hand, frames, ERROR_PROPERTY)
    full = (frames >= start + PIN_BLEND) & (frames <= end - PIN_BLEND)
    pin_at = np.array(edit.target.matrix_world.translation)
    drift = float(np.linalg.norm(tails[full] - pin_at, axis=1).max()) * 1000.0
    tol_mm = obj.mocap_ik.tolerance * 1000.0
    if drift > tol_mm:
        raise DemoError(f"pin: the hand drifts {drift:.4f} mm where the pin holds it (tolerance {tol_mm:.3g} mm)")
    outside = (frames <= start) | (frames >= end)
    moved = float(np.linalg.norm(tails[outside] - orig_tail[outside], axis=1).max()) * 1000.0
    for fc in animation.iter_fcurves(obj, original):  # keys outside the window: the original's, exactly
        new = animation.find_fcurve(obj, obj.animation_data.action, fc.data_path, fc.array_index)
        old_keys, new_keys = animation.read_curve(fc), animation.read_curve(new)
        keep_old = (old_keys[:, 0] <= start) | (old_keys[:, 0] >= end)
        keep_new = (new_keys[:, 0] <= start) | (new_keys[:, 0] >= end)
        if not np.array_equal(old_keys[keep_old], new_keys[keep_new]):
            raise DemoError(f"pin: keys of {fc.data_path}[{fc.array_index}] outside the window changed")
    return {"report": report, "edit": report["edits"][0], "tails": tails, "error_mm": err, "window": (start, end),
            "blend": PIN_BLEND, "at": pin_at, "drift_mm": drift, "outside_moved_mm": moved,
            "empty": edit.target.name, "hand_travel_mm": float(np.linalg.norm(orig_tail[full] - pin_at, axis=1).max())
            * 1000.0}


def write_report(data: dict, path: Path) -> dict:
    """``demo_report.json``: the sample and, per chain, its target and the bake report's figures."""
    chains = {}
    for chain, res in data["results"].items():
        r = res["report"]
        chains[chain] = {
            "target": TARGET_TEXT[chain],
            "target_empty": res["empty"],
            "orientation": res["use_orientation"],
            "frames": r["frames"],
            "converged": r["converged"],
            "max_position_error_mm": r["max_position_error_mm"],
            "mean_position_error_mm": r["mean_position_error_mm"],
            "max_orientation_error_deg": r["max_orientation_error_deg"],
            "max_position_error_on_keys_mm": float(res["error_mm"].max()),
            "seconds": r["seconds"],
            "worst_frame": r["worst_frame"],
            "not_converged_frames": len(r["not_converged_frames"]),
            "warnings": r["warnings"],
        }
    reach = data["reach"]
    chains["LEFT_ARM"]["reach_check"] = {
        "min_margin_inside_reach_mm": round(reach["min_margin_mm"], 2), "at_frame": reach["frame"],
        "animated_elbow_deg": [round(v, 2) for v in reach["elbow_deg"]],
        "elbow_limits_deg": [round(v, 2) for v in reach["elbow_limits_deg"]]}
    pin = data["pin"]
    r = pin["report"]
    edits = [dict(pin["edit"], chain="THORAX", frames_baked=r["frames"], converged=r["converged"],
                  max_position_error_mm=r["max_position_error_mm"], seconds=r["seconds"],
                  hand_drift_while_pinned_mm=pin["drift_mm"], original_hand_travel_in_window_mm=pin["hand_travel_mm"],
                  hand_moved_outside_window_mm=pin["outside_moved_mm"], warnings=r["warnings"])]
    report = {"sample": SAMPLE.name, "blender": data["bpy"],
              "forward": [round(float(v), 4) for v in data["forward"]], "chains": chains, "edits": edits}
    path.write_text(json.dumps(report, indent=2, ensure_ascii=False) + "\n")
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

    peak = data["peak_frame"]
    stick(data["figures"]["original"], "#c4c4c4", 5, 1.0, f"original pose and hand path (dashed), frame {peak}")
    x, y = _side(data["original"], fwd)
    ax.plot(x, y, color=COLORS["original"], lw=2.5, ls="--")
    stick(data["results"]["THORAX"]["pose"], COLORS["THORAX"], 1.5, 0.6, None)
    stick(data["results"]["LEFT_ARM"]["arm"], COLORS["LEFT_ARM"], 1.5, 0.7, None)
    short = {"THORAX": f"original + {OFFSET_M * 100:.0f} cm forward",
             "LEFT_ARM": f"elbow +{BEND_DEG:.0f}°, + {ARM_OFFSET_M * 100:.0f} cm forward"}
    pose = {"THORAX": "body", "LEFT_ARM": "arm"}
    for chain in ("THORAX", "LEFT_ARM"):
        res = data["results"][chain]
        x, y = _side(res["target"], fwd)
        ax.plot(x, y, color=COLORS[chain], lw=9, alpha=0.22, solid_capstyle="round",
                label=f"{chain} target: {short[chain]}")
        x, y = _side(res["tails"], fwd)
        ax.plot(x, y, color=COLORS[chain], lw=1.8, label=f"{chain} baked hand ({pose[chain]} at frame {peak}: thin)")
    pin = data["pin"]
    (p0, p1), blend = pin["window"], pin["blend"]
    in_window = (data["frames"] >= p0) & (data["frames"] <= p1)
    x, y = _side(pin["tails"][in_window], fwd)
    ax.plot(x, y, color=COLORS["PIN"], lw=2.2, label=f"pin (THORAX, bake_edits): hand held, frames {p0}-{p1}")
    x, y = _side(pin["at"], fwd)
    ax.plot([x], [y], marker="o", ms=9, color=COLORS["PIN"], mfc="white", mew=2)
    # "+10 cm": a horizontal arrow from the original path to THORAX's target, a little below the peak.
    orig, thorax_target = data["original"], data["results"]["THORAX"]["target"]
    i = int(np.argmax(orig @ fwd))
    j = int(np.argmin(np.abs(orig[:i + 1, 2] - (orig[i, 2] - 0.12))))
    (x0, x1), (y0, _y1) = _side(np.stack([orig[j], thorax_target[j]]), fwd)
    ax.annotate("", (x1, y0), (x0, y0), arrowprops={"arrowstyle": "->", "lw": 1.5, "color": "#333333"})
    ax.text(x1 + 0.02, y0, f"+{OFFSET_M * 100:.0f} cm", ha="left", va="center", fontsize=12)
    pts = np.concatenate([orig] + [res["target"] for res in data["results"].values()])
    lo_x, hi_x = (pts @ fwd).min(), (pts @ fwd).max()
    lo_y, hi_y = pts[:, 2].min(), data["figures"]["original"][..., 2].max()
    ax.set_xlim(min(lo_x, -0.2) - 0.05, hi_x + 0.2)
    ax.set_ylim(lo_y - 0.36, hi_y + 0.06)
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
    # How far the float32 keys move the hand from the solver's float64 result (measured minus keyed error).
    key_gap = max(res["key_gap_mm"] for res in data["results"].values())
    ex.axhspan(floor, key_gap, color="#eeeeee", lw=0)
    ex.text(seconds[0] + 0.02 * (seconds[-1] - seconds[0]), 1.3 * floor,
            f"float32 key rounding (changes the distance by up to {key_gap:.1g} mm here)", color="#777777",
            fontsize=11, va="bottom")
    ex.axhline(data["tolerance_mm"], color="#555555", lw=1, ls=":")
    ex.text(seconds[-1], data["tolerance_mm"] * 1.15, f"solver tolerance {data['tolerance_mm']:.2g} mm",
            ha="right", va="bottom", color="#555555", fontsize=11)
    for chain in ("LEFT_ARM", "THORAX"):
        res = data["results"][chain]
        r = res["report"]
        label = (f"{chain}{' + orientation' if res['use_orientation'] else ''}: "
                 f"{r['converged']}/{r['frames']} converged, max {res['error_mm'].max():.2g} mm")
        if r["max_orientation_error_deg"] is not None:
            label += f", {r['max_orientation_error_deg']:.2g}°"
        label += f", {r['seconds']:.2f} s"
        ex.plot(seconds, np.maximum(res["error_mm"], floor), color=COLORS[chain], lw=2, label=label)
    fps = data["fps"]
    ex.axvspan(p0 / fps, p1 / fps, color=COLORS["PIN"], alpha=0.08, lw=0)
    ex.axvspan((p0 + blend) / fps, (p1 - blend) / fps, color=COLORS["PIN"], alpha=0.10, lw=0)
    e = pin["edit"]
    ex.plot(seconds[in_window], np.maximum(pin["error_mm"][in_window], floor), color=COLORS["PIN"], lw=2,
            label=f"pin window {p0}-{p1} (blends {e['blend_in']}/{e['blend_out']}): keyed error to the blended target, "
                  f"drift {pin['drift_mm']:.2g} mm")
    ex.set_yscale("log")
    ex.set_xlim(seconds[0], seconds[-1])
    worst = max(float(res["error_mm"].max()) for res in data["results"].values())
    ex.set_ylim(floor, max(20.0 * data["tolerance_mm"], 5.0 * worst))
    ex.set_xlabel("time (s)")
    ex.set_ylabel("hand-to-target distance (mm)")
    ex.set_title("Position error per frame (baked keys, measured in Blender)")
    ex.grid(alpha=0.25, which="both")
    ex.legend(loc="upper left", frameon=False,
              title="each chain on its own target, every frame reached; green: the pin",
              title_fontsize=12, alignment="left")

    fig.suptitle(f"Mocap IK on {SAMPLE.name}: a reachable target path for each chain, "
                 f"{len(frames)} frames baked (Blender {data['bpy']})", fontsize=17, y=0.98)
    fig.text(0.5, 0.925, f"LEFT_ARM (shoulder 3 + elbow 1 + wrist 1 DOF, shoulder fixed, position only): the hand "
             f"path with the elbow flexed {BEND_DEG:.0f}° more, + {ARM_OFFSET_M * 100:.0f} cm forward",
             ha="center", fontsize=12.5, color=COLORS["LEFT_ARM"])
    fig.text(0.5, 0.895, f"THORAX (+ thorax 3 DOF, position and orientation): the original hand path "
             f"+ {OFFSET_M * 100:.0f} cm forward, the hand's rotation", ha="center", fontsize=12.5,
             color=COLORS["THORAX"])
    fig.tight_layout(rect=(0, 0, 1, 0.89))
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
    print(f"demo: {SAMPLE.name}, forward = {report['forward']}")
    for chain, c in report["chains"].items():
        print(f"  {chain:8s} target: {c['target']}")
        ori = "" if c["max_orientation_error_deg"] is None else f", max {c['max_orientation_error_deg']:.3g} deg"
        print(f"  {chain:8s} {c['converged']}/{c['frames']} frames converged, max {c['max_position_error_mm']:.3g} mm, "
              f"mean {c['mean_position_error_mm']:.3g} mm{ori}, bake {c['seconds']:.2f} s")
    for e in report["edits"]:
        print(f"  edit {e['name']!r} ({e['chain']}): frames {e['frame_start']}-{e['frame_end']}, blends "
              f"{e['blend_in']}/{e['blend_out']}, {e['converged']}/{e['frames_baked']} converged, hand drift "
              f"{e['hand_drift_while_pinned_mm']:.3g} mm while pinned (the original hand moves "
              f"{e['original_hand_travel_in_window_mm']:.0f} mm there)")
    print(f"  wrote {out / 'demo.blend'}, {out / 'demo_report.json'}, {out / 'demo.png'}"
          + (f", {DOCS_PNG}" if args.update_docs else "") + f" in {data['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
