# SPDX-License-Identifier: GPL-3.0-or-later
"""Key writing through addon.blender.animation on every action API, and the importer's channels."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import requires_bpy

pytestmark = requires_bpy

# Root with positions (ZXY), a ZYX joint, an XYZ joint with non-root position channels, a joint
# without channels, zero-length segments (zero OFFSET and zero End Site).
CLIP = """HIERARCHY
ROOT Hips
{
  OFFSET 1 2 3
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT Arm
    {
      OFFSET 0 0 0
      CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
      JOINT Hand
      {
        OFFSET 8 0 0
        CHANNELS 0
        End Site
        {
          OFFSET 0 0 0
        }
      }
    }
  }
}
MOTION
Frames: {frames}
Frame Time: 0.008333
{rows}
"""


def _clip(frames: int = 40, seed: int = 0) -> tuple[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, frames)[:, None]
    values = np.hstack([
        np.array([[1, 90, 3]]) + 5 * np.sin(3 * t + rng.normal(size=3)),  # root position
        200 * np.sin(2 * t + rng.normal(size=3)),  # root rotation: wide, crosses +-180
        60 * np.sin(4 * t + rng.normal(size=3)),
        np.array([[0.5, 0.2, -0.1]]) * np.cos(5 * t),  # Arm position channels (absolute, near its zero offset)
        80 * np.sin(6 * t + rng.normal(size=3)),
    ])
    rows = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in values)
    return CLIP.replace("{frames}", str(frames)).replace("{rows}", rows), values


def _empty_with_action():
    import bpy

    from addon.blender import animation

    obj = bpy.data.objects.new("Probe", None)
    bpy.context.scene.collection.objects.link(obj)
    return obj, animation.new_action_for(obj, "ProbeAction")


def test_write_curves_counts_values_interpolation_groups():
    import bpy

    from addon.blender import animation

    obj, action = _empty_with_action()
    assert obj.animation_data.action == action
    if animation.uses_slots(action):  # 4.4+: a slot is assigned and the curves live in its channelbag
        assert obj.animation_data.action_slot is not None
        assert obj.animation_data.action_slot.target_id_type == 'OBJECT'
    frames = np.arange(5, 105, dtype=np.float64)
    values = np.random.default_rng(1).normal(size=(100, 5))
    curves = [("location", i, "Loc") for i in range(3)] + [("rotation_euler", 0, "Rot"), ("scale", 2, "")]
    made = animation.write_curves(obj, action, curves, frames, values)

    found = list(animation.iter_fcurves(obj, action))
    assert len(made) == len(found) == 5
    for k, (path, index, group) in enumerate(curves):
        fc = animation.find_fcurve(obj, action, path, index)
        assert fc is not None and fc == made[k]
        keys = animation.read_curve(fc)
        assert keys.shape == (100, 2)
        np.testing.assert_allclose(keys[:, 0], frames)
        np.testing.assert_allclose(keys[:, 1], values[:, k], rtol=1e-6, atol=1e-6)
        assert {p.interpolation for p in fc.keyframe_points} == {'LINEAR'}
        assert (fc.group.name if fc.group else "") == group
    # Keys evaluate as written (LINEAR between keys).
    fc = made[0]
    assert fc.evaluate(5.5) == pytest.approx((values[0, 0] + values[1, 0]) / 2, abs=1e-5)
    bpy.context.scene.frame_set(7)
    assert obj.location[1] == pytest.approx(values[2, 1], abs=1e-5)


def test_write_curves_replaces_and_remove():
    from addon.blender import animation

    obj, action = _empty_with_action()
    animation.write_curves(obj, action, [("location", i, "Loc") for i in range(3)], np.arange(10.0),
                           np.zeros((10, 3)))
    animation.write_curves(obj, action, [("location", 1, "Loc")], [1.0, 2.0], [[4.0], [5.0]])
    fcurves = list(animation.iter_fcurves(obj, action))
    assert len(fcurves) == 3
    np.testing.assert_allclose(animation.read_curve(animation.find_fcurve(obj, action, "location", 1)),
                               [[1, 4], [2, 5]])
    assert animation.remove_fcurves(obj, action, fcurves[:2]) == 2
    assert len(list(animation.iter_fcurves(obj, action))) == 1
    assert animation.find_fcurve(obj, action, "rotation_euler", 0) is None
    with pytest.raises(ValueError):
        animation.write_curves(obj, action, [("location", 0, "")], np.arange(3.0), np.zeros((3, 2)))


def test_action_without_curves_iterates_empty():
    from addon.blender import animation

    obj, action = _empty_with_action()
    assert list(animation.iter_fcurves(obj, action)) == []
    assert animation.find_fcurve(obj, action, "location", 0) is None


def _import(tmp_path, text: str, **kwargs):
    import bpy

    path = tmp_path / "clip.bvh"
    path.write_text(text)
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path), scale=1.0, **kwargs) == {'FINISHED'}
    return bpy.context.view_layer.objects.active


def _curves_by_bone(obj):
    from addon.blender import animation

    out: dict[str, dict[str, list]] = {}
    for fc in animation.iter_fcurves(obj, obj.animation_data.action):
        bone = fc.data_path.split('"')[1]
        prop = fc.data_path.rsplit(".", 1)[1]
        out.setdefault(bone, {}).setdefault(prop, []).append(fc)
    return out


@pytest.mark.parametrize("mode", ["NATIVE", "QUATERNION"])
def test_import_channels_per_bone(tmp_path, mode):
    text, values = _clip()
    obj = _import(tmp_path, text, rotation_mode=mode)
    by_bone = _curves_by_bone(obj)
    rot = "rotation_quaternion" if mode == "QUATERNION" else "rotation_euler"
    width = 4 if mode == "QUATERNION" else 3
    assert set(by_bone) == {"Hips", "Chest", "Arm"}  # Hand has no channels
    assert {k: sorted(v) for k, v in ((b, list(p)) for b, p in by_bone.items())} == {
        "Hips": sorted(["location", rot]), "Chest": [rot], "Arm": sorted(["location", rot])}
    total = sum(len(c) for p in by_bone.values() for c in p.values())
    assert total == 3 * width + 6
    for bone, props in by_bone.items():
        for prop, fcs in props.items():
            assert sorted(fc.array_index for fc in fcs) == list(range(width if prop == rot else 3))
            for fc in fcs:
                assert len(fc.keyframe_points) == len(values)
                assert fc.group is not None and fc.group.name == bone
                assert {p.interpolation for p in fc.keyframe_points} == {'LINEAR'}
    expected = {"Hips": "YXZ", "Chest": "XYZ", "Arm": "ZYX", "Hand": "XYZ"} if mode == "NATIVE" else None
    for pb in obj.pose.bones:
        assert pb.rotation_mode == (expected[pb.name] if expected else 'QUATERNION')


def test_native_euler_keys_are_continuous_and_exact(tmp_path):
    import bpy

    from addon.core.bvh import parse_bvh
    from addon.core.skeleton import joint_positions

    text, values = _clip(frames=60)
    obj = _import(tmp_path, text, axis_forward='Y', axis_up='Z')  # identity object matrix
    for fc in (f for p in _curves_by_bone(obj).values() for f in p.get("rotation_euler", [])):
        co = np.array([p.co[1] for p in fc.keyframe_points])
        assert np.abs(np.diff(co)).max() < np.radians(60), fc.data_path  # no 360-degree jumps
    data = parse_bvh(text)
    expected = joint_positions(data.skeleton, data.motion.values)
    scene = bpy.context.scene
    for f in (1, 17, 33, 60):
        scene.frame_set(f)
        for i, joint in enumerate(data.skeleton.joints):
            np.testing.assert_allclose(obj.pose.bones[joint.name].head, expected[f - 1, i], atol=1e-4,
                                       err_msg=f"frame {f} bone {joint.name}")


def test_quaternion_keys_unit_and_continuous(tmp_path):
    obj = _import(tmp_path, _clip(frames=60)[0], rotation_mode='QUATERNION')
    for bone, props in _curves_by_bone(obj).items():
        fcs = sorted(props["rotation_quaternion"], key=lambda fc: fc.array_index)
        q = np.array([[p.co[1] for p in fc.keyframe_points] for fc in fcs]).T
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
        assert (np.sum(q[1:] * q[:-1], axis=1) > 0).all(), bone


def test_position_channels_keyed_as_location(tmp_path):
    import bpy

    text, values = _clip(frames=20)
    obj = _import(tmp_path, text, axis_forward='Y', axis_up='Z')
    scene = bpy.context.scene
    for f in (1, 20):
        scene.frame_set(f)
        # Root: absolute position replaces the OFFSET (1, 2, 3), it is not added to it.
        np.testing.assert_allclose(obj.pose.bones["Hips"].head, values[f - 1, :3], atol=1e-4)
    by_bone = _curves_by_bone(obj)
    assert len(by_bone["Arm"]["location"]) == 3


def test_convert_rules():
    from addon.blender import convert
    from addon.core.transforms import euler_to_matrix

    rng = np.random.default_rng(3)
    rest = euler_to_matrix(rng.normal(size=(4, 3)), "ZXY")
    local = euler_to_matrix(rng.normal(size=(7, 4, 3)), "XYZ")
    basis = convert.local_to_basis_rotation(rest, local)
    np.testing.assert_allclose(basis[:, 1], rest[1].T @ local[:, 1] @ rest[1], atol=1e-12)
    t, o = rng.normal(size=(7, 4, 3)), rng.normal(size=(4, 3))
    loc = convert.local_to_basis_location(rest, t, o)
    np.testing.assert_allclose(loc[2, 3], rest[3].T @ (t[2, 3] - o[3]), atol=1e-12)
    walk = np.cumsum(rng.normal(scale=0.2, size=(500, 3)), axis=0)
    e = convert.rotations_to_euler(euler_to_matrix(walk, "ZXY")[:, None], ["YXZ"])  # Blender YXZ == Rz Rx Ry
    np.testing.assert_allclose(euler_to_matrix(e[:, 0, [2, 0, 1]], "ZXY"), euler_to_matrix(walk, "ZXY"),
                               atol=1e-12)


def test_bone_segments_zero_lengths():
    from addon.blender.armature import SHORT_BONE_FRACTION, bone_segments
    from addon.core.bvh import parse_bvh
    from addon.core.skeleton import tree_diameter

    data = parse_bvh(_clip()[0])
    heads, tails, connect = bone_segments(data.skeleton, 2.0)
    np.testing.assert_allclose(heads, 2.0 * np.array([[1, 2, 3], [1, 12, 3], [1, 12, 3], [9, 12, 3]]))
    short = SHORT_BONE_FRACTION * tree_diameter(data.skeleton) * 2.0
    np.testing.assert_allclose(tails[0], heads[1])  # single child
    # Chest's child Arm has a zero offset: a short bone along Chest's own direction (+Y)
    np.testing.assert_allclose(tails[1], heads[1] + [0, short, 0])
    np.testing.assert_allclose(tails[2], heads[3])  # Arm -> Hand
    # Hand's End Site is zero: short bone continuing Arm -> Hand (+X)
    np.testing.assert_allclose(tails[3], heads[3] + [short, 0, 0])
    assert connect.tolist() == [False, True, False, True]


def test_fast_quaternion_path_matches_matrices_and_chunks():
    from addon.blender import convert
    from addon.core.transforms import euler_to_matrix, quaternion_to_matrix

    rng = np.random.default_rng(5)
    rest = euler_to_matrix(rng.normal(size=(3, 3)), "YZX")
    walk = np.cumsum(rng.normal(scale=0.3, size=(3, 3, 400)), axis=-1)  # (J, n, F), crosses gimbal and +-pi
    for order in ("ZXY", "ZYX", "XZ", "Y"):
        angles = walk[:, :len(order)]
        local = euler_to_matrix(np.moveaxis(angles, -1, 0), order)  # (F, J, 3, 3)
        basis = convert.local_to_basis_rotation(rest, local)
        q = convert.bvh_euler_to_basis_quaternions(rest, angles, order)
        np.testing.assert_allclose(quaternion_to_matrix(np.moveaxis(q, -1, 0)), basis, atol=1e-12)
        for blender_order in ("YXZ", "XYZ", "ZYX"):
            full = convert.quaternion_rows_to_euler(q, blender_order)
            np.testing.assert_allclose(np.moveaxis(full, -1, 0), convert.rotations_to_euler(basis, [blender_order] * 3),
                                       atol=1e-9)
            first = convert.quaternion_rows_to_euler(q[..., :150], blender_order)
            rest_part = convert.quaternion_rows_to_euler(q[..., 150:], blender_order, first[..., -1])
            np.testing.assert_allclose(np.concatenate([first, rest_part], axis=-1), full, atol=1e-9)
        qc = convert.quaternion_rows_continuous(q)
        first = convert.quaternion_rows_continuous(q[..., :150])
        np.testing.assert_allclose(
            np.concatenate([first, convert.quaternion_rows_continuous(q[..., 150:], first[..., -1])], axis=-1), qc)


def test_key_transform_path_reproduces_the_world_path():
    import bpy

    from addon.blender import animation
    from addon.core.transforms import euler_to_matrix

    empty = bpy.data.objects.new("Path", None)
    bpy.context.scene.collection.objects.link(empty)
    frames = np.arange(1, 41)
    rng = np.random.default_rng(5)
    loc = np.cumsum(rng.normal(scale=0.01, size=(40, 3)), axis=0)
    rot = euler_to_matrix(np.cumsum(rng.normal(scale=0.3, size=(40, 3)), axis=0), "XYZ")
    animation.key_transform_path(empty, frames, loc, rot, name="P")
    assert empty.rotation_mode == 'QUATERNION' and empty.animation_data.action.name == "P"
    keys = np.stack([animation.read_curve(animation.find_fcurve(empty, empty.animation_data.action,
                                                                "rotation_quaternion", i))[:, 1] for i in range(4)], 1)
    assert (np.sum(keys[1:] * keys[:-1], axis=1) > 0).all(), "quaternion keys change hemisphere"
    for f in (1, 17, 40):
        bpy.context.scene.frame_set(f)
        m = np.array(empty.matrix_world)
        np.testing.assert_allclose(m[:3, 3], loc[f - 1], atol=1e-6, err_msg=f"frame {f}")
        np.testing.assert_allclose(m[:3, :3], rot[f - 1], atol=1e-5, err_msg=f"frame {f}")
