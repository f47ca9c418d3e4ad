# SPDX-License-Identifier: GPL-3.0-or-later
"""The three motion-quality round trips of ../shared/DESIGN.md, through the public operators (needs bpy).

(a) ``edit``: the motion stays; the Empty follows the hand path of the same chain with its ball joints
perturbed smoothly (thorax up to 10 deg, shoulder up to 20 deg, 2 s sine waves about fixed random axes);
(b) ``rest``: the rotation keys of the bones the solver drives are deleted (the fixed clavicle keeps its
own) and the Empty follows the original hand path; (c) ``overreach``: the motion stays; the Empty follows
the hand path moved 25 cm per 1.7 m of body (world +X 0.15, -Y 0.20), partly out of reach.
Position-only for LEFT_ARM (RIGHT_ARM), position + rotation for THORAX (THORAX_RIGHT). The baked keys are read
back with the add-on unregistered. Pass: no NaN; the largest frame-to-frame rotation of any chain bone at most 2x
the reference motion's (the original; in (a) also the perturbed one); (a), (b): >= 99% of frames within 0.1 mm per
1.7 m and 0.05 deg; (c): no frame farther from its target than the original pose (25 cm per 1.7 m).

Used by test_motion_quality.py and benchmarks/bench_roundtrip.py.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

SCENARIOS = ("edit", "rest", "overreach")
CHAINS = (("LEFT_ARM", False), ("THORAX", True))
#: the mirrored chains (the right arm), run on fewer clips in CI
RIGHT_CHAINS = (("RIGHT_ARM", False), ("THORAX_RIGHT", True))
#: ball joints perturbed in (a), by chain position from the hand up: shoulder 20 deg, thorax 10 deg
AMPLITUDE_DEG = {"shoulder": 20.0, "thorax": 10.0}


class Outcome(NamedTuple):
    """One clip x chain x scenario."""

    ok: bool
    frames: int
    within: float  # share of frames within tolerance (position, and rotation for THORAX)
    max_jump_deg: float
    ref_jump_deg: float
    max_error_mm: float  # per 1.7 m of body
    bake_seconds: float
    nan: bool
    note: str = ""

    @property
    def ratio(self) -> float:
        return self.max_jump_deg / max(self.ref_jump_deg, 1e-9)


def assert_passes(out: Outcome, scenario: str) -> None:
    """The pass rule of ../shared/DESIGN.md on ``out``, one assertion per part so a failure says which."""
    assert not out.nan
    assert out.max_jump_deg <= 2.0 * out.ref_jump_deg, (
        f"largest frame-to-frame rotation {out.max_jump_deg:.2f} deg, the reference motion's {out.ref_jump_deg:.2f}")
    if scenario == "overreach":
        assert out.ok, out.note
    else:
        assert out.within >= 0.99, f"{out.within:.1%} of frames within tolerance (max {out.max_error_mm:.3f} mm)"


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (degrees) between rotations ``(..., 3, 3)`` (atan2, exact near 0)."""
    d = np.swapaxes(a, -1, -2) @ b
    w = np.stack([d[..., 2, 1] - d[..., 1, 2], d[..., 0, 2] - d[..., 2, 0], d[..., 1, 0] - d[..., 0, 1]], -1)
    return np.degrees(np.arctan2(np.linalg.norm(w, axis=-1), np.trace(d, axis1=-2, axis2=-1) - 1.0))


def _unit_columns(m: np.ndarray) -> np.ndarray:
    return m / np.linalg.norm(m, axis=-2, keepdims=True)


def _track(obj, hand: str, bones: list[str], frames: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: hand tail ``(F, 3)``, hand world rotation ``(F, 3, 3)``, bones' basis rotations ``(F, B, 3, 3)``."""
    import bpy

    scene = bpy.context.scene
    tail, rot, basis = [], [], []
    for f in frames:
        scene.frame_set(f)
        mw = np.array(obj.matrix_world)
        pb = obj.pose.bones[hand]
        tail.append((mw @ np.array([*pb.tail, 1.0]))[:3])
        rot.append(_unit_columns((mw @ np.array(pb.matrix))[:3, :3]))
        basis.append([np.array(obj.pose.bones[b].matrix_basis)[:3, :3] for b in bones])
    return np.array(tail), np.array(rot), np.array(basis)


def _max_jump(basis: np.ndarray) -> float:
    return float(_angle_deg(basis[:-1], basis[1:]).max()) if len(basis) > 1 else 0.0


def judge_bones(obj, empty, chain: str) -> list[str]:
    """The bones ../shared/tools/roundtrip picks, hand first: the bone whose tail is nearest the Empty and its
    parents, 2 for LEFT_ARM, 4 for THORAX (on a twist rig these are the twist halves, not the anatomical joints:
    its "shoulder" (index 2) is the elbow, its "thorax" (index 4) the shoulder and its "clavicle" (index 3) the
    upper arm's twist half)."""
    mw = np.array(obj.matrix_world)
    e = np.array(empty.matrix_world)[:3, 3]
    end = min(obj.pose.bones, key=lambda b: np.linalg.norm((mw @ np.array([*b.tail, 1.0]))[:3] - e))
    out = [end.name]
    for _ in range(2 if chain == "LEFT_ARM" else 4):
        end = end.parent
        out.append(end.name)
    return out


def run(path: Path, chain: str, scenario: str, max_frames: int = 900, seed: int = 7, pick: str = "chain",
        settings: dict | None = None) -> Outcome:
    """Import ``path``, set up ``scenario`` for ``chain`` through the operators, bake, read the keys back.

    ``pick``: ``"chain"`` measures (and in (a) perturbs) the anatomical chain's bones as the add-on resolves
    them; ``"judge"`` the bones ../shared/tools/roundtrip picks from the hierarchy (:func:`judge_bones`), and
    deletes the keys it deletes in (b). ``settings``: ``obj.mocap_ik`` properties set before the bake (as a user
    sets them in the Solver panel).
    """
    import bpy
    from mathutils import Matrix

    import addon
    from addon.blender import animation
    from addon.blender.rig import resolve_chain

    use_rot = chain.startswith("THORAX")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
    obj = bpy.context.object
    scene = bpy.context.scene
    fa, fb = (int(round(v)) for v in obj.animation_data.action.frame_range)
    frames = list(range(fa, min(fb, fa + max_frames - 1) + 1))
    scene.frame_set(fa)
    obj.mocap_ik.chain = chain
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    empty = obj.mocap_ik.target
    rig = resolve_chain(obj)
    hand = rig.hand
    bones = list(rig.path)  # the anatomical chain, fixed bones between its joints included
    if pick == "judge":
        bones = judge_bones(obj, empty, chain)
    height = float(np.ptp(np.array([list(obj.matrix_world @ b.head) for b in obj.pose.bones]), axis=0).max())
    tail, rot, orig = _track(obj, hand, bones, frames)
    ref_jump = _max_jump(orig)
    if scenario == "edit":
        rng = np.random.default_rng(seed)
        if pick == "judge":  # its "thorax" (index 4) and "shoulder" (index 2)
            balls = {bones[k]: a for k, a in ((4, AMPLITUDE_DEG["thorax"]), (2, AMPLITUDE_DEG["shoulder"]))
                     if k < len(bones)}
        else:
            balls = {rig.ik_bones[-3]: AMPLITUDE_DEG["shoulder"]}
            if chain.startswith("THORAX"):
                balls[rig.ik_bones[0]] = AMPLITUDE_DEG["thorax"]
        waves = {b: (rng.normal(size=3), rng.uniform(0.0, 2.0 * math.pi), a) for b, a in balls.items()}
        fps = scene.render.fps / scene.render.fps_base
        tail_, rot_, pert = [], [], []
        for f in frames:
            scene.frame_set(f)
            t = (f - fa) / fps
            for b, (axis, phase, amp) in waves.items():
                ang = math.radians(amp) * math.sin(2.0 * math.pi * t / 2.0 + phase)
                pb = obj.pose.bones[b]
                pb.matrix_basis = pb.matrix_basis @ Matrix.Rotation(ang, 4, tuple(axis / np.linalg.norm(axis)))
            bpy.context.view_layer.update()
            mw = np.array(obj.matrix_world)
            pb = obj.pose.bones[hand]
            tail_.append((mw @ np.array([*pb.tail, 1.0]))[:3])
            rot_.append(_unit_columns((mw @ np.array(pb.matrix))[:3, :3]))
            pert.append([np.array(obj.pose.bones[b].matrix_basis)[:3, :3] for b in bones])
        tail, rot = np.array(tail_), np.array(rot_)
        ref_jump = max(ref_jump, _max_jump(np.array(pert)))
    elif scenario == "rest":
        action = obj.animation_data.action
        cleared = list(rig.ik_bones) if pick == "chain" else bones[:3] + bones[4:]  # the judge keeps its "clavicle"
        solved = [f'pose.bones["{b}"].rotation' for b in cleared]
        curves = [fc for fc in animation.iter_fcurves(obj, action) if any(fc.data_path.startswith(s) for s in solved)]
        animation.remove_fcurves(obj, action, curves)
        for b in cleared:
            obj.pose.bones[b].matrix_basis.identity()
    offset = np.zeros(3)
    if scenario == "overreach":
        offset = np.array([0.15, -0.20, 0.0]) * height / 1.7
    scene.frame_set(fa)
    animation.key_transform_path(empty, np.array(frames, dtype=np.float64), tail + offset, rot)
    obj.mocap_ik.use_orientation = use_rot
    for name, value in (settings or {}).items():
        setattr(obj.mocap_ik, name, value)
    t0 = time.perf_counter()
    assert bpy.ops.mocap_ik.bake(frame_start=frames[0], frame_end=frames[-1]) == {'FINISHED'}
    seconds = time.perf_counter() - t0
    # the keys alone, with the add-on unregistered: nothing is computed at playback
    addon.unregister()
    try:
        got_tail, got_rot, got_basis = _track(obj, hand, bones, frames)
        target = []
        for f in frames:
            scene.frame_set(f)
            target.append(np.array(empty.matrix_world))
        target = np.array(target)
    finally:
        addon.register()
    nan = not (np.isfinite(got_tail).all() and np.isfinite(got_basis).all())
    err = np.linalg.norm(got_tail - target[:, :3, 3], axis=1)
    ang = _angle_deg(got_rot, _unit_columns(target[:, :3, :3]))
    tol = 1e-4 * height / 1.7
    ok_frames = (err <= tol) & ((ang <= 0.05) if use_rot else True)
    jump = _max_jump(got_basis)
    max_mm = float(err.max()) / height * 1700.0
    smooth = jump <= 2.0 * ref_jump
    if scenario == "overreach":
        worse = max_mm > float(np.linalg.norm(offset)) / height * 1700.0 + 1e-3
        ok, note = not nan and smooth and not worse, "farther than the original pose" if worse else ""
    else:
        ok, note = not nan and smooth and ok_frames.mean() >= 0.99, ""
    return Outcome(ok, len(frames), float(ok_frames.mean()), jump, ref_jump, max_mm, seconds, nan, note)
