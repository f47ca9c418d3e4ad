# SPDX-License-Identifier: GPL-3.0-or-later
"""Twist and helper bones through the public operators (issue 15).

On the generated MakeHuman-style twist rig and its Rigify-named variant: both presets resolve to the
anatomical joints, the panel lists the helpers as riding along, and a bake (import_bvh, add_target,
bake) puts the hand on the target from the baked keys alone while every helper keeps its own motion.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT, requires_bpy
from helpers import last_report
from test_bake import _hand_track

pytestmark = requires_bpy
SAMPLES = ROOT / "sample_bvh"

# file: {chain: (ik bones, path, base)}, helpers (the girdle helper first, then the two twist halves)
TWIST_SAMPLES = {
    "makehuman_like_twist_reach.bvh": (
        {"LEFT_ARM": (("upperarm01.L", "lowerarm01.L", "wrist.L"),
                      ("upperarm01.L", "upperarm02.L", "lowerarm01.L", "lowerarm02.L", "wrist.L"), "shoulder01.L"),
         "THORAX": (("spine01", "upperarm01.L", "lowerarm01.L", "wrist.L"),
                    ("spine01", "clavicle.L", "shoulder01.L", "upperarm01.L", "upperarm02.L", "lowerarm01.L",
                     "lowerarm02.L", "wrist.L"), "spine02")},
        ("shoulder01.L", "upperarm02.L", "lowerarm02.L")),
    "rigify_like_twist_reach.bvh": (
        {"LEFT_ARM": (("DEF-upper_arm.L", "DEF-forearm.L", "DEF-hand.L"),
                      ("DEF-upper_arm.L", "DEF-upper_arm.L.001", "DEF-forearm.L", "DEF-forearm.L.001", "DEF-hand.L"),
                      "DEF-shoulder_blade.L"),
         "THORAX": (("DEF-spine.005", "DEF-upper_arm.L", "DEF-forearm.L", "DEF-hand.L"),
                    ("DEF-spine.005", "DEF-shoulder.L", "DEF-shoulder_blade.L", "DEF-upper_arm.L",
                     "DEF-upper_arm.L.001", "DEF-forearm.L", "DEF-forearm.L.001", "DEF-hand.L"), "DEF-spine.004")},
        ("DEF-shoulder_blade.L", "DEF-upper_arm.L.001", "DEF-forearm.L.001")),
}


def _import(name: str):
    import bpy

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLES / name)) == {'FINISHED'}
    return bpy.context.object


@pytest.mark.parametrize("name", sorted(TWIST_SAMPLES))
def test_both_presets_resolve_to_the_anatomical_joints(name: str) -> None:
    from addon.blender.rig import resolve_chain

    obj = _import(name)
    chains, helpers = TWIST_SAMPLES[name]
    for kind, (ik, path, base) in chains.items():
        obj.mocap_ik.chain = kind
        rig = resolve_chain(obj)
        assert (rig.ik_bones, rig.path, rig.base) == (ik, path, base), kind
        assert rig.helpers == helpers
        shown = dict(zip(rig.bones, rig.roles))
        assert tuple(shown) == path, "the panel lists every bone of the path, in order"
        for bone in path:
            riding = shown[bone].endswith("(rides along)")
            assert riding == (bone in helpers), (kind, bone, shown[bone])
        if kind == "THORAX":
            assert shown[path[1]] == "Clavicle (fixed)"


def test_panel_draws_the_helpers() -> None:
    """The sidebar's chain box gets the helper rows (the rows the panel's draw() reads, stored on a chain change)."""
    obj = _import("makehuman_like_twist_reach.bvh")
    obj.mocap_ik.chain = 'THORAX'
    rows = [(r.role, r.bone) for r in obj.mocap_ik.chain_bones]
    assert ("Girdle (rides along)", "shoulder01.L") in rows
    assert ("Upper arm (rides along)", "upperarm02.L") in rows
    assert ("Forearm (rides along)", "lowerarm02.L") in rows
    assert ("Shoulder", "upperarm01.L") in rows and ("Elbow", "lowerarm01.L") in rows


def _basis_track(obj, bones, frames) -> np.ndarray:
    import bpy

    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out.append([np.array(obj.pose.bones[b].matrix_basis) for b in bones])
    return np.array(out)


def _curves(obj, action) -> dict[tuple[str, int], np.ndarray]:
    from addon.blender import animation

    return {(fc.data_path, fc.array_index): animation.read_curve(fc) for fc in animation.iter_fcurves(obj, action)}


@pytest.mark.parametrize("chain,rest_start", [("LEFT_ARM", True), ("THORAX", False), ("THORAX", True)])
@pytest.mark.parametrize("name", sorted(TWIST_SAMPLES))
def test_bake_through_twist_bones_reaches_the_target(name: str, chain: str, rest_start: bool) -> None:
    """import_bvh, add_target, bake; the baked keys alone put the hand on the Empty.

    rest_start: the IK bones' rotation keys are deleted first and the Empty follows the original hand
    path, so the solver has to find the pose through the animated helpers (a helper folded wrongly,
    or solved instead of the anatomical joint, leaves the hand off the path). Otherwise the Empty
    follows the original hand path moved 3 cm up and 2 cm toward the body's midline.
    """
    import bpy

    from addon.blender import animation
    from addon.blender.rig import resolve_chain

    obj = _import(name)
    obj.mocap_ik.chain = chain
    use_orientation = chain == "THORAX"
    obj.mocap_ik.use_orientation = use_orientation
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    target = obj.mocap_ik.target
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    rig = resolve_chain(obj)
    helpers = list(rig.helpers)
    assert rig.hand == TWIST_SAMPLES[name][0][chain][0][-1]
    pos, rot = _hand_track(obj, rig.hand, frames)
    helper_motion = _basis_track(obj, helpers, frames)
    for k, bone in enumerate(helpers):  # the sample animates every helper
        assert np.ptp(helper_motion[:, k, :3, :3], axis=0).max() > 0.01, bone
    original = obj.animation_data.action
    if rest_start:
        ik_curves = [fc for fc in animation.iter_fcurves(obj, original)
                     if any(fc.data_path.startswith(f'pose.bones["{b}"].rotation') for b in rig.ik_bones)]
        assert ik_curves and animation.remove_fcurves(obj, original, ik_curves) == len(ik_curves)
        for b in rig.ik_bones:
            obj.pose.bones[b].matrix_basis.identity()
        goal = pos
    else:
        goal = pos + np.array([-0.02, 0.0, 0.03])
    animation.key_transform_path(target, frames, goal, rot, name="TargetPath")
    before = _curves(obj, original)

    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    report = last_report(obj)
    baked = obj.animation_data.action
    assert baked != original
    after = _curves(obj, baked)
    for key, keys in before.items():  # helpers (and every non-IK bone) keep their own keys
        if not any(f'"{b}"].rotation' in key[0] for b in rig.ik_bones):
            np.testing.assert_array_equal(after[key], keys, err_msg=str(key))
    for b in rig.ik_bones:
        assert any(k[0].startswith(f'pose.bones["{b}"].rotation') and len(v) == len(frames) for k, v in after.items())
    for b in helpers:
        assert not any(k[0].startswith(f'pose.bones["{b}"].rotation') for k in after if k not in before), b

    # Measured from the baked keys in the scene, not trusted from the report.
    hand_pos, hand_rot = _hand_track(obj, rig.hand, frames)
    err_mm = np.linalg.norm(hand_pos - goal, axis=1) * 1000.0
    worst = int(np.argmax(err_mm))
    assert report["converged"] == len(frames), report["not_converged_frames"][:10]
    assert err_mm.max() < 0.1, f"frame {frames[worst]}: hand {rig.hand!r} {err_mm[worst]:.4f} mm from the target"
    if use_orientation:
        from addon.core.transforms import rotation_angle

        assert np.degrees(rotation_angle(hand_rot, rot)).max() < 0.05
    np.testing.assert_allclose(_basis_track(obj, helpers, frames), helper_motion, atol=1e-6,
                               err_msg="a helper bone lost its animated rotation")


@pytest.mark.parametrize("chain", ["LEFT_ARM", "THORAX"])
def test_solve_frame_through_twist_bones(chain: str) -> None:
    """solve_frame (the operator behind a drag) poses the anatomical joints so the hand reaches a moved
    Empty, and leaves the helpers at their animated rotation."""
    import bpy

    from addon.blender.rig import resolve_chain

    obj = _import("makehuman_like_twist_reach.bvh")
    obj.mocap_ik.chain = chain
    obj.mocap_ik.use_orientation = False
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    scene = bpy.context.scene
    rig = resolve_chain(obj)
    target = obj.mocap_ik.target
    for frame in (scene.frame_start, 150, 300):
        scene.frame_set(frame)
        helpers = _basis_track(obj, rig.helpers, [frame])[0]
        tail = np.array(obj.matrix_world @ obj.pose.bones[rig.hand].tail)
        goal = tail + np.array([-0.02, 0.0, 0.02])  # toward the midline and up: inside the reach
        target.matrix_world.translation = goal.tolist()
        bpy.context.view_layer.update()
        assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
        bpy.context.view_layer.update()
        got = np.array(obj.matrix_world @ obj.pose.bones[rig.hand].tail)
        assert np.linalg.norm(got - goal) * 1000.0 < 0.1, f"frame {frame}: {np.linalg.norm(got - goal) * 1000:.3f} mm"
        now = np.array([np.array(obj.pose.bones[b].matrix_basis) for b in rig.helpers])
        np.testing.assert_allclose(now, helpers, atol=1e-6)
