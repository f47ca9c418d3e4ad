# SPDX-License-Identifier: GPL-3.0-or-later
"""A clip whose arm does not move (a T-pose, a one-frame file) gives the hinges no motion to learn an axis
from: the elbow and the wrist then flex toward the body's front (taken from the hips and the shoulders),
never about a degenerate or arbitrary axis. Checked through the public operators on the bundled sample's
skeleton (its front is Blender -Y: the hips and toes say so, see tools/demo.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import requires_bpy
from test_bake import SAMPLE

pytestmark = [requires_bpy, pytest.mark.usefixtures("empty_scene")]

FRONT = np.array([0.0, -1.0, 0.0])


def _one_frame_file(tmp_path, name: str, zeros: bool) -> str:
    """The sample's hierarchy with one frame: all channels zero (its rest pose, a T-pose) or, without
    ``zeros``, the sample's first frame."""
    text = SAMPLE.read_text()
    head, motion = text.split("MOTION", 1)
    rows = [r for r in motion.strip().splitlines()[2:] if r.strip()]
    row = " ".join(["0"] * len(rows[0].split())) if zeros else rows[0]
    path = tmp_path / f"{name}.bvh"
    path.write_text(f"{head}MOTION\nFrames: 1\nFrame Time: 0.008333\n{row}\n")
    return str(path)


def _bone_frame(obj, bone: str) -> tuple[np.ndarray, np.ndarray]:
    """World rotation (scale divided out) and head of a pose bone."""
    m = np.array(obj.matrix_world @ obj.pose.bones[bone].matrix)
    return m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0), m[:3, 3]


def _turned(obj, bone: str, axis_local: np.ndarray, tip: np.ndarray, degrees: float) -> np.ndarray:
    """``tip`` turned about the bone's head by ``degrees`` about the hinge axis ``axis_local`` (Rodrigues)."""
    rot, head = _bone_frame(obj, bone)
    a = rot @ axis_local
    a /= np.linalg.norm(a)
    v, t = tip - head, math.radians(degrees)
    return head + v * math.cos(t) + np.cross(a, v) * math.sin(t) + a * (a @ v) * (1.0 - math.cos(t))


def _flexion_moves_toward_front(obj, bone: str, axis_local: np.ndarray, tip: np.ndarray) -> float:
    """How far (metres, along the front) +30 degrees about the stored hinge axis moves ``tip``."""
    return float((_turned(obj, bone, axis_local, tip, 30.0) - tip) @ FRONT)


@pytest.mark.parametrize("pose", ["t_pose", "first_frame"])
@pytest.mark.parametrize("chain", ["LEFT_ARM", "THORAX"])
def test_a_static_arm_flexes_toward_the_front(tmp_path, pose: str, chain: str) -> None:
    import bpy

    from addon.blender.rig import resolve_chain

    path = _one_frame_file(tmp_path, pose, zeros=pose == "t_pose")
    assert bpy.ops.mocap_ik.import_bvh(filepath=path) == {'FINISHED'}
    obj = bpy.context.object
    obj.mocap_ik.chain = chain
    assert bpy.ops.mocap_ik.detect_axes() == {'FINISHED'}
    rig = resolve_chain(obj)
    elbow_bone, wrist_bone = rig.ik_bones[-2], rig.ik_bones[-1]
    s = obj.mocap_ik
    elbow, wrist = np.array(s.elbow_axis), np.array(s.wrist_axis)
    for axis in (elbow, wrist):
        assert np.isfinite(axis).all() and abs(np.linalg.norm(axis) - 1.0) < 1e-6, axis
    bpy.context.view_layer.update()
    hand_tail = np.array(obj.matrix_world @ obj.pose.bones[rig.hand].tail)
    reach = np.linalg.norm(hand_tail - np.array(obj.matrix_world @ obj.pose.bones[elbow_bone].head))
    # positive elbow and wrist angles bend the hand toward the body's front, by a fair share of the
    # motion (a hinge about the limb's own axis, or sideways, would move it along the front hardly at all)
    assert _flexion_moves_toward_front(obj, elbow_bone, elbow, hand_tail) > 0.2 * reach
    assert _flexion_moves_toward_front(obj, wrist_bone, wrist, hand_tail) > 0.1 * obj.pose.bones[rig.hand].length
    # and the chain solves: a target where the hand is with the elbow flexed 20 degrees more is reached
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    goal = _turned(obj, elbow_bone, elbow, hand_tail, 20.0)
    mw = s.target.matrix_world.copy()
    mw.translation = tuple(goal)
    s.target.matrix_world = mw
    bpy.context.view_layer.update()
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    bpy.context.view_layer.update()
    hand = np.array(obj.matrix_world @ obj.pose.bones[rig.hand].tail)
    assert np.linalg.norm(hand - goal) < 1e-4, np.linalg.norm(hand - goal)
