# SPDX-License-Identifier: GPL-3.0-or-later
"""Distribute Forearm Twist (issue 15), through the public operators on the generated twist rig.

Off (the default) the forearm's twist bone keeps its keys bit for bit; on, it takes the configured share of the
solved wrist's twist about the forearm, and the hand stays where the solver put it. Also: the reach and the hinge
axes of a twist rig span both halves of the forearm.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT, requires_bpy
from helpers import last_report
from test_bake import _hand_track

pytestmark = requires_bpy
SAMPLE = ROOT / "sample_bvh" / "makehuman_like_twist_reach.bvh"
TWIST = "lowerarm02.L"


def _import(path=SAMPLE):
    import bpy

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
    return bpy.context.object


def _curves(obj, action, bone: str) -> dict[tuple[str, int], np.ndarray]:
    from addon.blender import animation

    return {(fc.data_path, fc.array_index): animation.read_curve(fc) for fc in animation.iter_fcurves(obj, action)
            if fc.data_path.startswith(f'pose.bones["{bone}"]')}


def _basis(obj, bone: str, frames) -> np.ndarray:
    import bpy

    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out.append(np.array(obj.pose.bones[bone].matrix_basis.to_3x3()))
    return np.array(out)


def _rel(obj, bone: str) -> np.ndarray:
    b = obj.data.bones[bone]
    return np.linalg.inv(np.array(b.parent.matrix_local)) @ np.array(b.matrix_local)


def _twist_the_wrist(obj, frames, degrees: float) -> None:
    """Key the hand with a twist about the forearm (a slow wave of ``degrees``), as a clip that captured the
    forearm's pronation at the hand has (this sample puts it in the twist bone)."""
    import bpy
    from mathutils import Matrix

    rel = _rel(obj, "wrist.L")
    axis = rel[:3, :3].T @ (rel[:3, 3] / np.linalg.norm(rel[:3, 3]))  # the forearm axis in the hand's frame
    pb = obj.pose.bones["wrist.L"]
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        angle = np.radians(degrees) * np.sin(2.0 * np.pi * (f - frames[0]) / len(frames))
        pb.matrix_basis = pb.matrix_basis @ Matrix.Rotation(float(angle), 4, axis.tolist())
        pb.keyframe_insert("rotation_quaternion" if pb.rotation_mode == 'QUATERNION' else "rotation_euler",
                           frame=int(f))


def _setup(chain: str, wrist_twist_deg: float = 0.0):
    import bpy

    from addon.blender import animation

    obj = _import()
    obj.mocap_ik.chain = chain
    obj.mocap_ik.use_orientation = chain == "THORAX"
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    if wrist_twist_deg:
        _twist_the_wrist(obj, frames, wrist_twist_deg)
    scene.frame_set(scene.frame_start)
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    pos, rot = _hand_track(obj, "wrist.L", frames)
    animation.key_transform_path(obj.mocap_ik.target, frames, pos + np.array([-0.02, 0.0, 0.03]), rot)
    return obj, frames


def test_the_setting_is_off_by_default_and_in_the_solver_panel() -> None:
    import inspect

    from addon import panels

    obj = _import()
    assert obj.mocap_ik.use_twist_distribution is False
    assert obj.mocap_ik.twist_share == pytest.approx(0.5)
    source = inspect.getsource(panels.VIEW3D_PT_mocap_ik_solver.draw)
    assert '"use_twist_distribution"' in source and '"twist_share"' in source


@pytest.mark.parametrize("chain", ["LEFT_ARM", "THORAX"])
def test_off_the_twist_bone_keeps_its_keys_bit_for_bit(chain: str) -> None:
    import bpy

    obj, frames = _setup(chain)
    before = _curves(obj, obj.animation_data.action, TWIST)
    assert before
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    after = _curves(obj, obj.animation_data.action, TWIST)
    assert obj.animation_data.action != obj.mocap_ik.original_action
    assert after.keys() == before.keys()
    for key, keys in before.items():
        np.testing.assert_array_equal(after[key], keys, err_msg=str(key))


@pytest.mark.parametrize("chain,share", [("LEFT_ARM", 0.5), ("THORAX", 1.0)])
def test_on_the_twist_bone_takes_the_share_and_the_hand_stays(chain: str, share: float) -> None:
    """Bake off, then on (the re-bake starts from the original motion): the hand's world pose read back from the keys
    is the same, the twist bone turned about the forearm axis by ``share`` of the off-bake wrist's twist, and
    the wrist keeps the rest of it. Frames outside the baked range keep the twist bone's own keys."""
    import bpy

    from addon.core.chain import axis_angle_matrix
    from addon.core.twist import wrist_twist

    obj, frames = _setup(chain, 40.0)
    inside = frames[(frames >= 20) & (frames <= 300)]
    animated = _basis(obj, TWIST, inside)
    source = _curves(obj, obj.animation_data.action, TWIST)
    assert bpy.ops.mocap_ik.bake(frame_start=int(inside[0]), frame_end=int(inside[-1])) == {'FINISHED'}
    pos_off, rot_off = _hand_track(obj, "wrist.L", inside)
    wrist_off = _basis(obj, "wrist.L", inside)
    np.testing.assert_allclose(_basis(obj, TWIST, inside), animated, atol=1e-6)

    obj.mocap_ik.use_twist_distribution = True
    obj.mocap_ik.twist_share = share
    assert bpy.ops.mocap_ik.bake(frame_start=int(inside[0]), frame_end=int(inside[-1])) == {'FINISHED'}
    report = last_report(obj)
    assert report["converged"] == len(inside)
    pos_on, rot_on = _hand_track(obj, "wrist.L", inside)
    np.testing.assert_allclose(pos_on, pos_off, atol=2e-6)  # metres: float32 keys
    from addon.core.transforms import rotation_angle

    assert np.degrees(rotation_angle(rot_on, rot_off)).max() < 0.01

    rel = _rel(obj, "wrist.L")
    phi = wrist_twist(rel[:3, :3], rel[:3, 3], wrist_off)
    assert np.degrees(np.abs(phi)).max() > 1.0, "the clip's wrist twists, so the test can see a share of it"
    axis = rel[:3, 3] / np.linalg.norm(rel[:3, 3])  # the forearm axis in the twist bone's frame
    turned = _basis(obj, TWIST, inside)
    np.testing.assert_allclose(turned, animated @ axis_angle_matrix(axis, share * phi), atol=2e-5)
    np.testing.assert_allclose(wrist_twist(rel[:3, :3], rel[:3, 3], _basis(obj, "wrist.L", inside)),
                               (1.0 - share) * phi, atol=5e-5)
    after = _curves(obj, obj.animation_data.action, TWIST)
    for key, keys in source.items():  # outside the range: the twist bone's own keys
        out = keys[(keys[:, 0] < inside[0]) | (keys[:, 0] > inside[-1])]
        got = after[key][(after[key][:, 0] < inside[0]) | (after[key][:, 0] > inside[-1])]
        np.testing.assert_array_equal(got, out, err_msg=str(key))


def test_solve_frame_distributes_the_twist_and_keeps_the_hand() -> None:
    import bpy

    obj, _frames = _setup("LEFT_ARM", 40.0)
    bpy.context.scene.frame_set(120)
    animated = np.array(obj.pose.bones[TWIST].matrix_basis.to_3x3())
    hands = []
    for on in (False, True):
        obj.mocap_ik.use_twist_distribution = on
        assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
        bpy.context.view_layer.update()
        pb = obj.pose.bones["wrist.L"]
        hands.append((np.array(obj.matrix_world @ pb.tail), np.array((obj.matrix_world @ pb.matrix).to_3x3())))
        twist = np.array(obj.pose.bones[TWIST].matrix_basis.to_3x3())
        if on:
            assert np.abs(twist - animated).max() > 1e-3
        else:
            np.testing.assert_allclose(twist, animated, atol=1e-6)
    np.testing.assert_allclose(hands[1][0], hands[0][0], atol=1e-6)
    np.testing.assert_allclose(hands[1][1], hands[0][1], atol=1e-6)


def test_on_without_forearm_twist_bones_says_so() -> None:
    import bpy

    obj = _import(ROOT / "sample_bvh" / "trial001_like_reach.bvh")
    obj.mocap_ik.use_twist_distribution = True
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    before = {k: v.copy() for k, v in _curves(obj, obj.animation_data.action, "lradius").items()}
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=20) == {'FINISHED'}
    report = last_report(obj)
    assert any("nothing to distribute" in w for w in report["warnings"]), report["warnings"]
    assert _curves(obj, obj.animation_data.action, "lradius").keys() == before.keys()


def test_reach_and_hinge_axes_span_both_forearm_halves() -> None:
    """The reach the solver reports (LEFT_ARM, from the shoulder) is the whole upper arm (28 cm, both halves) plus
    the whole forearm (25 cm, both halves) plus the hand (9 cm); the elbow's hinge axis, derived at import from the
    motion, is perpendicular to the whole forearm (elbow head to hand head, across the twist half), not along it
    (the twist half's axis)."""
    import bpy

    from addon.blender import solve
    from addon.blender.rig import resolve_chain

    obj = _import()
    scene = bpy.context.scene
    rig = resolve_chain(obj)
    assert rig.ik_bones == ("upperarm01.L", "lowerarm01.L", "wrist.L")
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    scene.frame_set(1)
    bpy.context.view_layer.update()
    shoulder = np.array(obj.matrix_world @ obj.pose.bones["upperarm01.L"].head)
    units = np.linalg.norm(np.array(obj.matrix_world @ obj.pose.bones["lowerarm01.L"].head) - shoulder) / 28.0
    expected = 62.0 * units  # metres: the clip is in centimetres
    target = obj.mocap_ik.target
    target.matrix_world.translation = (shoulder + np.array([0.0, 0.0, 1.0]) * (expected + 0.5)).tolist()
    bpy.context.view_layer.update()
    res = solve.solve_frame(scene, obj)
    assert not res.reachable
    assert res.beyond_reach_mm == pytest.approx(500.0, abs=0.2), res  # a half forearm would give 625 mm

    elbow_axis = np.array(obj.mocap_ik.elbow_axis)
    bones = obj.data.bones
    whole = np.linalg.inv(np.array(bones["lowerarm01.L"].matrix_local)) @ np.array([*bones["wrist.L"].head_local, 1.0])
    half = np.linalg.inv(np.array(bones["lowerarm01.L"].matrix_local)) @ np.array([*bones[TWIST].head_local, 1.0])
    assert np.linalg.norm(whole[:3]) == pytest.approx(2.0 * np.linalg.norm(half[:3]), rel=1e-4)  # 25 = 2 x 12.5
    assert abs(elbow_axis @ whole[:3]) / np.linalg.norm(whole[:3]) < 1e-3
    assert obj.mocap_ik.hinge_bones == "lowerarm01.L|wrist.L"
