# SPDX-License-Identifier: GPL-3.0-or-later
"""Target, solve_frame, bake, restore and live follow, on every Blender version."""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest
from conftest import ROOT, requires_bpy
from helpers import blender_import_bvh, blender_subprocess_command, count_data, last_report

pytestmark = requires_bpy
SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"
ERROR_PROPERTY = "mocap_ik_error_mm"  # the public per-frame error property, spelled out: a rename must fail here
OFFSET = np.array([0.0, -0.05, 0.03])  # metres: 5 cm forward (-Y) and 3 cm up from the original hand path


def _hand_track(obj, hand: str, frames) -> tuple[np.ndarray, np.ndarray]:
    """World tail positions (F, 3) and world rotations (F, 3, 3) of the hand bone, via frame_set."""
    import bpy

    scene = bpy.context.scene
    pos, rot = [], []
    current = scene.frame_current
    for f in frames:
        scene.frame_set(int(f))
        pb = obj.pose.bones[hand]
        pos.append(np.array(obj.matrix_world @ pb.tail))
        m = np.array((obj.matrix_world @ pb.matrix).to_3x3())
        rot.append(m / np.linalg.norm(m, axis=0))
    scene.frame_set(current)
    return np.array(pos), np.array(rot)


def _setup(chain: str = "THORAX", use_orientation: bool = True, rotation_mode: str = "NATIVE"):
    """Import the sample, add a target and key it on the original hand path moved by OFFSET."""
    import bpy

    from addon.blender import animation
    from addon.blender.rig import resolve_chain

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE), rotation_mode=rotation_mode) == {'FINISHED'}
    obj = bpy.context.object
    obj.mocap_ik.chain = chain
    obj.mocap_ik.use_orientation = use_orientation
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    target = obj.mocap_ik.target
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    hand = resolve_chain(obj).hand
    pos, rot = _hand_track(obj, hand, frames)
    animation.key_transform_path(target, frames, pos + OFFSET, rot, name="TargetPath")
    return obj, target, frames, hand


def _curves(obj, action) -> dict[tuple[str, int], np.ndarray]:
    from addon.blender import animation

    return {(fc.data_path, fc.array_index): animation.read_curve(fc) for fc in animation.iter_fcurves(obj, action)}


def _target_track(target, frames) -> tuple[np.ndarray, np.ndarray]:
    import bpy

    scene = bpy.context.scene
    pos, rot = [], []
    for f in frames:
        scene.frame_set(int(f))
        pos.append(np.array(target.matrix_world.translation))
        rot.append(np.array(target.matrix_world.to_3x3()))
    return np.array(pos), np.array(rot)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from addon.core.transforms import rotation_angle

    return np.degrees(rotation_angle(a, b))


@pytest.mark.parametrize("chain,use_orientation,rotation_mode", [
    ("LEFT_ARM", False, "NATIVE"), ("THORAX", True, "NATIVE"), ("THORAX", True, "QUATERNION")])
def test_bake_reaches_target_and_keys_every_frame(chain, use_orientation, rotation_mode):
    import bpy

    from addon.blender.rig import resolve_chain

    obj, target, frames, hand = _setup(chain, use_orientation, rotation_mode)
    original = obj.animation_data.action
    before = _curves(obj, original)
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    report = last_report(obj)
    baked = obj.animation_data.action
    assert baked != original and obj.mocap_ik.original_action == original
    assert report["frames"] == len(frames)
    after = _curves(obj, baked)
    rig = resolve_chain(obj)
    for bone in rig.ik_bones:
        mode = obj.pose.bones[bone].rotation_mode
        assert (mode == 'QUATERNION') == (rotation_mode == 'QUATERNION'), "keys stay in the bone's rotation mode"
        path = f'pose.bones["{bone}"].' + ("rotation_quaternion" if mode == 'QUATERNION' else "rotation_euler")
        for i in range(4 if mode == 'QUATERNION' else 3):
            keys = after[(path, i)]
            assert len(keys) == len(frames), f"{path}[{i}]"
            np.testing.assert_array_equal(keys[:, 0], frames)
        values = np.stack([after[(path, i)][:, 1] for i in range(4 if mode == 'QUATERNION' else 3)], axis=1)
        if mode == 'QUATERNION':  # one hemisphere: consecutive keys never flip sign
            assert (np.sum(values[1:] * values[:-1], axis=1) > 0).all(), f"{bone}: quaternion sign flip"
        else:  # no 360 degree jumps
            assert np.abs(np.diff(values, axis=0)).max() < np.pi / 2, f"{bone}: Euler jump"
    # Every other curve (other bones, locations) is untouched.
    for key, keys in before.items():
        if not any(f'"{b}"].rotation' in key[0] for b in rig.ik_bones):
            np.testing.assert_array_equal(after[key], keys, err_msg=str(key))
    assert (f'["{ERROR_PROPERTY}"]', 0) in after
    # The hand really is on the target on converged frames (measured in the scene, not trusted from the report).
    converged = np.ones(len(frames), dtype=bool)
    converged[np.isin(frames, report["not_converged_frames"] + report["unreachable_frames"])] = False
    # (LEFT_ARM: this target leaves the arm's reach on about half the clip; the soft reach eases 0.25 s around that)
    assert converged.mean() >= (0.99 if chain == "THORAX" else 0.4), report
    pos, rot = _hand_track(obj, hand, frames)
    tpos, trot = _target_track(target, frames)
    err_mm = np.linalg.norm(pos - tpos, axis=1) * 1000.0
    worst = int(np.argmax(np.where(converged, err_mm, 0)))
    assert err_mm[converged].max() < 0.1, f"frame {frames[worst]}: hand {hand!r} {err_mm[worst]:.4f} mm from target"
    if use_orientation:
        assert _angle_deg(rot, trot)[converged].max() < 0.05
    assert report["max_position_error_mm"] == pytest.approx(err_mm.max(), abs=0.01)


def test_baked_file_plays_back_without_the_addon(tmp_path):
    import bpy

    obj, target, frames, hand = _setup("THORAX", True)
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    report = last_report(obj)
    path = tmp_path / "baked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    script = (
        "import bpy, json, addon_utils\n"
        f"bpy.ops.wm.open_mainfile(filepath={str(path)!r})\n"
        "assert not hasattr(bpy.types.Object, 'mocap_ik'), 'the add-on must not be enabled here'\n"
        f"obj = bpy.data.objects[{obj.name!r}]; tgt = bpy.data.objects[{target.name!r}]\n"
        "scene = bpy.context.scene; out = []\n"
        f"for f in range({int(frames[0])}, {int(frames[-1]) + 1}):\n"
        "    scene.frame_set(f)\n"
        f"    tail = obj.matrix_world @ obj.pose.bones[{hand!r}].tail\n"
        "    out.append((f, (tail - tgt.matrix_world.translation).length * 1000.0))\n"
        "print('MOCAP_IK_ERRORS ' + json.dumps(out))\n"
    )
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    proc = subprocess.run(blender_subprocess_command(script), capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("MOCAP_IK_ERRORS "))
    errors = dict(json.loads(line.split(" ", 1)[1]))
    off = report["not_converged_frames"] + report["unreachable_frames"]
    bad = {f: e for f, e in errors.items() if f not in off and e >= 0.1}
    assert not bad, f"frames off target without the add-on (mm): {dict(list(bad.items())[:5])}"


def test_restore_brings_back_the_original_keys_exactly():
    import bpy

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    original = obj.animation_data.action
    name = original.name
    before = _curves(obj, original)
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    baked_name = obj.animation_data.action.name
    assert bpy.ops.mocap_ik.restore_original() == {'FINISHED'}
    assert obj.animation_data.action.name == name
    after = _curves(obj, obj.animation_data.action)
    assert after.keys() == before.keys()
    for key in before:
        np.testing.assert_array_equal(after[key], before[key], err_msg=str(key))
    assert baked_name not in bpy.data.actions, "the baked action is dropped on restore"
    assert ERROR_PROPERTY not in obj.keys()


def test_baking_twice_gives_the_same_keys():
    import bpy

    obj, _target, _frames, _hand = _setup("THORAX", True)
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    first = _curves(obj, obj.animation_data.action)
    n_actions = len(bpy.data.actions)
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    second = _curves(obj, obj.animation_data.action)
    assert len(bpy.data.actions) == n_actions, "a re-bake replaces the previous baked action"
    assert first.keys() == second.keys()
    for key in first:
        # keys are float32: equal to the last bit but where the float64 solve's last bits round the other way (seen
        # once in the full suite on the error curve, 1 of 960 values off by one float32 step: numpy's SIMD loops can
        # depend on the arrays' memory alignment); a different solution would differ by far more
        np.testing.assert_allclose(first[key], second[key], rtol=2.5e-7, atol=1e-12, err_msg=str(key))


def test_solve_frame_poses_the_chain_without_keys():
    import bpy

    obj, target, _frames, hand = _setup("THORAX", True)
    scene = bpy.context.scene
    scene.frame_set(200)
    curves_before = len(_curves(obj, obj.animation_data.action))
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    bpy.context.view_layer.update()
    tail = np.array(obj.matrix_world @ obj.pose.bones[hand].tail)
    np.testing.assert_allclose(tail, np.array(target.matrix_world.translation), atol=1e-4,
                               err_msg=f"frame 200: tail of {hand!r}")
    assert len(_curves(obj, obj.animation_data.action)) == curves_before


def test_add_target_sits_on_the_hand_tail_oriented_like_the_hand():
    import bpy

    from addon.blender.rig import resolve_chain

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
    obj = bpy.context.object
    bpy.context.scene.frame_set(100)
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    target = obj.mocap_ik.target
    assert target is not None and target.type == 'EMPTY' and obj.name in target.name
    pb = obj.pose.bones[resolve_chain(obj).hand]
    bpy.context.view_layer.update()
    np.testing.assert_allclose(np.array(target.matrix_world.translation), np.array(obj.matrix_world @ pb.tail),
                               atol=1e-6)
    hand_rot = np.array((obj.matrix_world @ pb.matrix).to_3x3())
    assert _angle_deg(np.array(target.matrix_world.to_3x3()), hand_rot / np.linalg.norm(hand_rot, axis=0)) < 1e-3


def _state(obj) -> dict:
    """Everything a bake may touch: data counts, action names, every action's keys, the settings, the frame."""
    import bpy

    adt = obj.animation_data
    action = adt.action if adt is not None else None
    slot = getattr(adt, "action_slot", None) if adt is not None else None
    s = obj.mocap_ik
    return {
        "data": count_data(),
        "actions": sorted(a.name for a in bpy.data.actions),
        "keys": {a.name: _curves(obj, a) for a in bpy.data.actions},
        "assigned": action.name if action else None,
        "slot": slot.identifier if slot is not None else None,
        "original_action": s.original_action.name if s.original_action else None,
        "baked_action": s.baked_action.name if s.baked_action else None,
        "error_property": obj.get(ERROR_PROPERTY),
        "report": last_report(obj),
        "frame": bpy.context.scene.frame_current,
        "rotation_modes": [pb.rotation_mode for pb in obj.pose.bones],
    }


def _assert_same_state(obj, before: dict) -> None:
    after = _state(obj)
    for key in before:
        if key != "keys":
            assert after[key] == before[key], f"{key}: {before[key]!r} -> {after[key]!r}"
    assert after["keys"].keys() == before["keys"].keys()
    for name, curves in before["keys"].items():
        assert after["keys"][name].keys() == curves.keys(), name
        for key, keys in curves.items():
            np.testing.assert_array_equal(after["keys"][name][key], keys, err_msg=f"{name} {key}")


def test_missing_target_is_a_clear_error_and_changes_nothing():
    import bpy

    obj, target, _frames, _hand = _setup("LEFT_ARM", False)
    bpy.data.objects.remove(target)
    before = _state(obj)
    with pytest.raises(RuntimeError, match="target"):
        bpy.ops.mocap_ik.bake()
    with pytest.raises(RuntimeError, match="target"):
        bpy.ops.mocap_ik.solve_frame()
    _assert_same_state(obj, before)


def test_renamed_target_still_works():
    import bpy

    obj, target, _frames, _hand = _setup("LEFT_ARM", False)
    target.name = "Renamed Target"
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=10) == {'FINISHED'}


def test_empty_frame_range_is_a_clear_error_and_changes_nothing():
    import bpy

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    before = _state(obj)
    with pytest.raises(RuntimeError, match="empty frame range"):
        bpy.ops.mocap_ik.bake(frame_start=20, frame_end=10)
    _assert_same_state(obj, before)


def test_non_armature_cannot_bake():
    import bpy

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    other = bpy.data.objects.new("Unrelated", None)
    bpy.context.scene.collection.objects.link(other)
    bpy.context.view_layer.objects.active = other
    before = _state(obj)
    with pytest.raises(RuntimeError, match="armature or its target"):
        bpy.ops.mocap_ik.bake()
    with pytest.raises(RuntimeError, match="armature or its target"):
        bpy.ops.mocap_ik.solve_frame()
    _assert_same_state(obj, before)


def test_with_the_target_active_the_buttons_act_on_its_armature():
    """Selecting the Empty to move it keeps Solve Frame and Bake working on the armature it belongs to."""
    import bpy

    obj, target, frames, hand = _setup("THORAX", True)
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    target.select_set(True)
    bpy.context.view_layer.objects.active = target
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=30) == {'FINISHED'}
    assert obj.animation_data.action == obj.mocap_ik.baked_action
    assert bpy.context.view_layer.objects.active == target
    bpy.context.scene.frame_set(20)
    tail = np.array(obj.matrix_world @ obj.pose.bones[hand].tail)
    np.testing.assert_allclose(tail, np.array(target.matrix_world.translation), atol=1e-4,
                               err_msg=f"frame 20: tail of {hand!r} after a bake with the target active")


def test_failure_during_bake_leaves_the_original_untouched(monkeypatch):
    import bpy

    from addon.blender import keys, solve

    obj, _target, _frames, _hand = _setup("THORAX", True)
    before = _state(obj)

    def broken(*_args, **_kwargs):
        raise RuntimeError("injected failure after solving")

    monkeypatch.setattr(keys, "_bone_curves", broken)  # after the solve, before any key is written
    with pytest.raises(RuntimeError, match="injected"):
        solve.bake(bpy.context.scene, obj, 1, 100)
    _assert_same_state(obj, before)
    assert obj.mocap_ik.baked_action is None


def test_live_follow_installs_and_removes_its_handlers():
    import bpy

    from addon import live

    obj, target, _frames, hand = _setup("THORAX", True)
    assert not live.handlers_installed()
    obj.mocap_ik.use_live = True
    assert live.handlers_installed()
    bpy.context.scene.frame_set(150)
    target.location.x += 0.02
    bpy.context.view_layer.update()  # runs depsgraph_update_post: the chain follows
    tail = np.array(obj.matrix_world @ obj.pose.bones[hand].tail)
    np.testing.assert_allclose(tail, np.array(target.matrix_world.translation), atol=1e-4)
    obj.mocap_ik.use_live = False
    assert not live.handlers_installed()
    obj.mocap_ik.use_live = True
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)  # loading a file drops them
    assert not live.handlers_installed()


def test_bake_suspends_live_follow(monkeypatch):
    import bpy

    from addon.blender import sampling, solve

    obj, target, _frames, _hand = _setup("LEFT_ARM", False)
    obj.mocap_ik.use_live = True
    sampling_now = [False]
    solved_while_sampling = []
    sampled = []
    real_sample, real_solve = sampling.sample_scene, solve.solve_frame

    def sample_spy(*args, **kwargs):
        sampled.append(1)
        sampling_now[0] = True
        try:
            return real_sample(*args, **kwargs)
        finally:
            sampling_now[0] = False

    def solve_spy(*args, **kwargs):
        solved_while_sampling.append(sampling_now[0])
        return real_solve(*args, **kwargs)

    monkeypatch.setattr(sampling, "sample_scene", sample_spy)
    monkeypatch.setattr(solve, "solve_frame", solve_spy)
    # A constraint on the target makes the bake sample the scene with frame_set, which fires
    # frame_change_post and depsgraph_update_post on every frame.
    target.constraints.new('COPY_SCALE')
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=30) == {'FINISHED'}
    assert sampled, "the bake should have gone through frame_set sampling"
    assert not any(solved_while_sampling), "live follow solved during the bake"
    bpy.context.scene.frame_set(40)  # after the bake, live follow works again
    assert solved_while_sampling, "live follow did not run after the bake"
    obj.mocap_ik.use_live = False


def test_chain_resolves_on_blenders_own_bvh_import():
    import bpy

    from addon.blender.rig import resolve_chain

    assert blender_import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
    obj = bpy.context.object
    obj.mocap_ik.chain = 'THORAX'
    rig = resolve_chain(obj)
    assert rig.ik_bones == ("thorax", "lhumerus", "lradius", "lhand")
    assert rig.path == ("thorax", "lclavicle", "lhumerus", "lradius", "lhand")
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    obj.mocap_ik.target.location.z += 0.03
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=40) == {'FINISHED'}
    assert last_report(obj)["converged"] == 40


@pytest.mark.parametrize("names", [
    ("spine.003", "shoulder.L", "upper_arm.L", "forearm.L", "hand.L"),
    ("mixamorig:Spine2", "mixamorig:LeftShoulder", "mixamorig:LeftArm", "mixamorig:LeftForeArm",
     "mixamorig:LeftHand"),
])
def test_chain_resolves_on_rigify_and_mixamo_names(names):
    import bpy

    from addon.blender.rig import resolve_chain

    arm = bpy.data.armatures.new("Rig")
    obj = bpy.data.objects.new("Rig", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    heads = [(0, 0, 1.3), (0.02, 0, 1.45), (0.18, 0, 1.45), (0.45, 0, 1.45), (0.7, 0, 1.45)]
    tails = heads[1:] + [(0.85, 0, 1.45)]
    parent = None
    for name, head, tail in zip(names, heads, tails):
        eb = arm.edit_bones.new(name)
        eb.head, eb.tail = head, tail
        eb.parent = parent
        parent = eb
    mirror = arm.edit_bones.new(names[2].replace("Left", "Right").replace(".L", ".R"))
    mirror.head, mirror.tail, mirror.parent = (-0.18, 0, 1.45), (-0.45, 0, 1.45), arm.edit_bones[names[0]]
    bpy.ops.object.mode_set(mode='OBJECT')
    obj.mocap_ik.chain = 'THORAX'
    rig = resolve_chain(obj)
    assert rig.ik_bones == (names[0], names[2], names[3], names[4])
    obj.mocap_ik.chain = 'LEFT_ARM'
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    obj.mocap_ik.target.location = (0.6, -0.2, 1.4)
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    bpy.context.view_layer.update()
    tail = np.array(obj.matrix_world @ obj.pose.bones[names[4]].tail)
    np.testing.assert_allclose(tail, (0.6, -0.2, 1.4), atol=1e-4)


def test_missing_chain_names_what_was_looked_for():
    import bpy

    arm = bpy.data.armatures.new("Blob")
    obj = bpy.data.objects.new("Blob", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    eb = arm.edit_bones.new("tentacle")
    eb.head, eb.tail = (0, 0, 0), (0, 0, 1)
    bpy.ops.object.mode_set(mode='OBJECT')
    before = count_data()
    with pytest.raises(RuntimeError, match="forearm"):
        bpy.ops.mocap_ik.add_target()
    assert count_data() == before


def test_rebake_keeps_the_action_name():
    import bpy

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    source = obj.animation_data.action.name
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=20) == {'FINISHED'}
    obj.mocap_ik.chain = 'THORAX'
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=20) == {'FINISHED'}
    assert obj.animation_data.action.name == f"{source}_IK"
    assert [a.name for a in bpy.data.actions if a.name.startswith(source)] == sorted([source, f"{source}_IK"])


def test_every_property_and_operator_has_a_tooltip():
    import bpy

    import addon.ops_chain
    import addon.ops_edits
    import addon.ops_export
    import addon.ops_import
    from addon.properties import MOCAP_IK_PG_settings

    missing = []
    groups = [("settings", MOCAP_IK_PG_settings.bl_rna)]
    for module in (addon.ops_chain, addon.ops_import, addon.ops_edits, addon.ops_export):
        for cls in module.classes:
            if not (cls.__doc__ or "").strip():
                missing.append(f"{cls.__name__} (operator)")
            module_name, op_name = cls.bl_idname.split(".")
            rna = getattr(getattr(bpy.ops, module_name), op_name).get_rna_type()
            assert rna.description.strip(), cls.bl_idname
            groups.append((cls.bl_idname, rna))
    for owner, rna in groups:
        for prop in rna.properties:
            if prop.identifier in ("rna_type", "name") or prop.is_hidden:
                continue
            if not prop.description.strip():
                missing.append(f"{owner}.{prop.identifier}")
    assert not missing, f"no tooltip: {missing}"
    assert bpy.types.Object.bl_rna.properties["mocap_ik"].fixed_type.identifier == "MOCAP_IK_PG_settings"


def test_joint_limits_toggle_reaches_the_solver(monkeypatch):
    import bpy

    from addon.blender import solve

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    seen = []
    real = solve.solve_sequence

    def spy(chain, frames, target_pos, target_rot, options):
        seen.append(options.use_limits)
        return real(chain, frames, target_pos, target_rot, options)

    monkeypatch.setattr(solve, "solve_sequence", spy)
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    obj.mocap_ik.use_joint_limits = False
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    assert seen == [True, False], "the Joint Limits toggle reaches the solver's options"


def test_hinge_axes_come_from_the_import_and_outlive_deleted_keys():
    import bpy

    from addon.blender import animation

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    s = obj.mocap_ik
    elbow = np.array(s.elbow_axis)
    for axis in (s.elbow_axis, s.wrist_axis):  # derived by the import, from the whole motion
        assert np.linalg.norm(np.array(axis)) == pytest.approx(1.0, abs=1e-5)
    assert s.elbow_limits[1] > s.elbow_limits[0] and s.hinge_bones == "lradius|lhand"
    s.chain = 'THORAX'  # the same elbow and wrist bones: the same axes
    np.testing.assert_allclose(np.array(s.elbow_axis), elbow, atol=0)
    assert bpy.ops.mocap_ik.detect_axes() == {'FINISHED'}  # derives them again, from the same motion
    np.testing.assert_allclose(np.array(s.elbow_axis), elbow, atol=1e-9)
    # the arm's rotation keys deleted (a bad capture): the bake still bends about the motion's axes
    action = obj.animation_data.action
    arm_curves = [fc for fc in animation.iter_fcurves(obj, action)
                  if any(f'"{b}"].rotation' in fc.data_path for b in ("lhumerus", "lradius", "lhand"))]
    assert animation.remove_fcurves(obj, action, arm_curves) == len(arm_curves) > 0
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    np.testing.assert_allclose(np.array(s.elbow_axis), elbow, atol=0)
    forget = bpy.ops.mocap_ik.detect_axes()  # now there is no elbow motion left: a geometric axis, not a crash
    assert forget == {'FINISHED'} and np.linalg.norm(np.array(s.elbow_axis)) == pytest.approx(1.0, abs=1e-5)


def test_import_keeps_the_hinge_axes_of_both_arms():
    """The import derives the hinge axes of every arm of the rig from the whole motion: switching to the right
    arm after its keys were deleted bends it about its motion's axes, not about axes found in a still arm; and
    switching back gives the left arm its own again."""
    import bpy

    from addon.blender import animation
    from addon.blender.hinge_store import HINGE_PROPERTY

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    s = obj.mocap_ik
    left = np.array(s.elbow_axis), np.array(s.wrist_axis), np.array(s.elbow_limits)
    # on the armature's data, not the object (Blender copies an object's ID properties on every update of it)
    assert HINGE_PROPERTY not in obj.keys() and not any(np.size(obj[k]) > 100 for k in obj.keys()), obj.keys()
    store = obj.data[HINGE_PROPERTY]
    assert set(store.keys()) == {"lradius|lhand", "rradius|rhand"}, list(store.keys())
    right_axis = np.array(store["rradius|rhand"]["elbow_axis"])
    assert np.linalg.norm(right_axis) == pytest.approx(1.0, abs=1e-6)
    lo, hi = store["rradius|rhand"]["elbow_limits"]
    assert hi > lo, "the right elbow's limits come from its motion too"
    s.chain = 'RIGHT_ARM'
    assert bpy.ops.mocap_ik.detect_axes() == {'FINISHED'}  # from the motion, all keys still there
    motion = np.array(s.elbow_axis), np.array(s.wrist_axis)
    np.testing.assert_allclose(motion[0], right_axis, atol=1e-9)
    action = obj.animation_data.action
    arm = [fc for fc in animation.iter_fcurves(obj, action)
           if any(f'"{b}"].rotation' in fc.data_path for b in ("rhumerus", "rradius", "rhand"))]
    assert animation.remove_fcurves(obj, action, arm) == len(arm) > 0
    s.chain = 'LEFT_ARM'
    s.chain = 'RIGHT_ARM'  # settings changed after the keys went: the stored axes stay the motion's
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=60) == {'FINISHED'}
    assert s.hinge_bones == "rradius|rhand"
    np.testing.assert_allclose(np.array(s.elbow_axis), motion[0], atol=1e-9)
    np.testing.assert_allclose(np.array(s.wrist_axis), motion[1], atol=1e-9)
    s.chain = 'THORAX'  # the left arm's elbow and wrist again: the import's axes, as they were
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    assert s.hinge_bones == "lradius|lhand"
    for got, want in zip((s.elbow_axis, s.wrist_axis, s.elbow_limits), left):
        np.testing.assert_allclose(np.array(got), want, atol=1e-9)


def test_bake_honours_target_parents_and_constraints():
    import bpy

    obj, target, frames, hand = _setup("THORAX", False)
    # Parent the target to a moving Empty and add a constraint: its world transform must come from the scene.
    carrier = bpy.data.objects.new("Carrier", None)
    bpy.context.scene.collection.objects.link(carrier)
    carrier.location = (0.0, 0.0, 0.0)
    carrier.keyframe_insert("location", frame=1)
    carrier.location = (0.0, 0.0, 0.04)
    carrier.keyframe_insert("location", frame=480)
    target.parent = carrier
    limit = target.constraints.new('LIMIT_LOCATION')
    limit.use_max_z, limit.max_z = True, 1.2
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=120) == {'FINISHED'}
    report = last_report(obj)
    assert report["converged"] == 120, report
    check = frames[:120:7]
    pos, _rot = _hand_track(obj, hand, check)
    tpos, _trot = _target_track(target, check)
    err = np.linalg.norm(pos - tpos, axis=1) * 1000.0
    assert err.max() < 0.1, f"frame {check[int(np.argmax(err))]}: {err.max():.4f} mm"


def test_long_bake_prints_progress_to_the_console(capsys):
    import bpy

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=100) == {'FINISHED'}
    assert "Mocap IK bake" not in capsys.readouterr().out, "short bakes stay quiet"
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=2500) == {'FINISHED'}
    out = capsys.readouterr().out
    assert f"Mocap IK bake {obj.name}: 100%" in out, out
    assert last_report(obj)["frames"] == 2500


def test_orientation_weight_zero_means_position_only():
    import bpy

    obj, _target, _frames, _hand = _setup("THORAX", True)
    obj.mocap_ik.orientation_weight = 0.0
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=60) == {'FINISHED'}
    report = last_report(obj)
    assert report["converged"] == 60 and report["max_orientation_error_deg"] is None, report


def test_baking_part_of_the_clip_keeps_the_rest_of_the_motion():
    import bpy

    from addon.blender.rig import resolve_chain

    obj, _target, _frames, _hand = _setup("THORAX", True)
    before = _curves(obj, obj.animation_data.action)
    assert bpy.ops.mocap_ik.bake(frame_start=200, frame_end=260) == {'FINISHED'}
    after = _curves(obj, obj.animation_data.action)
    rig = resolve_chain(obj)
    for key, old in before.items():
        new = after[key]
        if not any(f'"{b}"].rotation' in key[0] for b in rig.ik_bones):
            np.testing.assert_array_equal(new, old, err_msg=str(key))
            continue
        outside = (old[:, 0] < 200) | (old[:, 0] > 260)
        np.testing.assert_array_equal(new[(new[:, 0] < 200) | (new[:, 0] > 260)], old[outside], err_msg=str(key))
        np.testing.assert_array_equal(new[:, 0], old[:, 0])  # same frames: one key per frame, inside and out
        # The pose itself changes where the baked range starts (the target is 5 cm off the original hand),
        # but never by a full turn: the new keys are brought next to the old ones.
        assert np.abs(np.diff(new[:, 1])).max() < 1.0, f"{key}: turn where the baked range meets the original"


def test_a_hinge_store_saved_on_the_object_by_an_earlier_version_is_read_and_moved_to_the_data():
    """Files saved before the store moved to the armature's data keep their hinge axes and captured swing: a
    bake reads them from the object, and the next write moves them to the data (the object keeps nothing)."""
    import bpy

    from addon.blender import animation
    from addon.blender.hinge_store import HINGE_PROPERTY

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    saved = obj.data[HINGE_PROPERTY].to_dict()
    obj[HINGE_PROPERTY] = saved  # as an earlier version left it
    del obj.data[HINGE_PROPERTY]
    action = obj.animation_data.action
    arm = [fc for fc in animation.iter_fcurves(obj, action) if '"lradius"].rotation' in fc.data_path]
    assert animation.remove_fcurves(obj, action, arm) == len(arm) > 0  # the elbow's swing comes from the store
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=30) == {'FINISHED'}
    assert last_report(obj)["converged"] == 30
    assert bpy.ops.mocap_ik.detect_axes() == {'FINISHED'}  # a write: the store moves
    assert HINGE_PROPERTY not in obj.keys()
    moved = obj.data[HINGE_PROPERTY].to_dict()
    assert set(moved) == set(saved)
    np.testing.assert_allclose(moved["lradius|lhand"]["quaternions"], saved["lradius|lhand"]["quaternions"])


def test_a_baked_run_ends_on_the_euler_solution_of_the_keys_after_it(tmp_path):
    """A bake over the first 60 frames, whose neighbours' keys sit on the other Euler solution ``(a + pi, pi - b,
    c + pi)`` of the same rotations: the run's channels meet the keys after it without a flip (they jumped by about
    180 deg there, continuous from the frame before the run only)."""
    import bpy

    from addon.blender import animation
    from addon.blender.rig import resolve_chain

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    rig = resolve_chain(obj)
    action = obj.animation_data.action
    for name in rig.ik_bones:
        pb = obj.pose.bones[name]
        middle = "XYZ".index(pb.rotation_mode[1])
        for i in range(3):
            fc = animation.find_fcurve(obj, action, f'pose.bones["{name}"].rotation_euler', i)
            for kp in fc.keyframe_points:
                v = kp.co[1]
                kp.co[1] = np.pi - v if i == middle else v + np.pi
                kp.handle_left[1] = kp.handle_right[1] = kp.co[1]
            fc.update()
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=60) == {'FINISHED'}
    baked = _curves(obj, obj.animation_data.action)
    source = _curves(obj, action)
    for name in rig.ik_bones:
        for i in range(3):
            key = (f'pose.bones["{name}"].rotation_euler', i)
            k = baked[key]
            at = {float(f): v for f, v in k}
            jump = np.degrees(abs(at[61.0] - at[60.0]))
            steps = np.degrees(np.abs(np.diff(k[:61, 1])))
            assert jump < 20.0 and steps.max() < 20.0, (name, i, jump, steps.max())
            np.testing.assert_array_equal(k[60:], source[key][60:])  # the keys after the run, as they were
    # the export writes the run in the file's own Euler solution, meeting the file's rows after it
    from addon.core.bvh import load_bvh

    out = tmp_path / "out.bvh"
    assert bpy.ops.mocap_ik.export_bvh(filepath=str(out)) == {'FINISHED'}
    data = load_bvh(out)
    for name in rig.ik_bones:
        i = data.skeleton.names.index(name)
        cols = [data.skeleton.channel_column(i, f"{a}rotation") for a in data.skeleton.joints[i].rotation_order]
        steps = np.abs(np.diff(data.motion.values[:62, cols], axis=0))
        assert steps.max() < 20.0, (name, steps.max())
