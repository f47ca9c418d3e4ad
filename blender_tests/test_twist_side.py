# SPDX-License-Identifier: GPL-3.0-or-later
"""Twist bones that hang beside the arm, as game rigs have them (issue 15), through the public operators.

On the generated Unreal-mannequin-style sample (``clavicle_l > upperarm_l > lowerarm_l > hand_l`` with
``upperarm_twist_01_l`` under ``upperarm_l`` and ``lowerarm_twist_01_l`` under ``lowerarm_l``, both arms): the four
presets resolve to the anatomical joints and the panel lists the side twist bones as riding along; with
*Distribute Forearm Twist* off (the default) they keep their keys bit for bit; on, the forearm's takes ``share``
of the solved wrist's twist about the forearm and the upper arm's the counter-twist, ``-share`` of the solved
upper arm's twist about its axis, on every baked frame, and the hand reaches the target as before; the three round
trips of ../shared/DESIGN.md pass on the sample.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT, requires_bpy
from helpers import last_report
from roundtrip_cases import SCENARIOS, assert_passes, run

pytestmark = requires_bpy
SAMPLE = ROOT / "sample_bvh" / "game_like_twist_reach.bvh"
FRAMES = 300


def _side(name: str, side: str) -> str:
    return name.replace("_l", "_" + side) if side == "r" else name


def _expected(kind: str) -> tuple[tuple[str, ...], tuple[str, ...], str, tuple[tuple[str, str], ...]]:
    """(ik bones, path, base, panel rows) of a preset on the sample."""
    s = "r" if "RIGHT" in kind else "l"
    arm = tuple(_side(n, s) for n in ("upperarm_l", "lowerarm_l", "hand_l"))
    rows = ((arm[0], "Shoulder"), (_side("upperarm_twist_01_l", s), "Upper arm (rides along)"), (arm[1], "Elbow"),
            (_side("lowerarm_twist_01_l", s), "Forearm (rides along)"), (arm[2], "Wrist"))
    if kind in ("LEFT_ARM", "RIGHT_ARM"):
        return arm, arm, _side("clavicle_l", s), rows
    return (("spine_03",) + arm, ("spine_03", _side("clavicle_l", s)) + arm, "spine_02",
            (("spine_03", "Thorax"), (_side("clavicle_l", s), "Clavicle")) + rows)


def _import():
    import bpy

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
    return bpy.context.object


def _rest(obj, name: str) -> np.ndarray:
    return np.array(obj.data.bones[name].matrix_local, dtype=np.float64)


def _rel(obj, name: str) -> np.ndarray:
    return np.linalg.inv(_rest(obj, obj.data.bones[name].parent.name)) @ _rest(obj, name)


def _axis(obj, frame: str, toward: str) -> np.ndarray:
    """Direction from ``frame``'s head to ``toward``'s head, in ``frame``'s rest frame."""
    bones = obj.data.bones
    return _rest(obj, frame)[:3, :3].T @ (np.array(bones[toward].head_local) - np.array(bones[frame].head_local))


def _basis(obj, bones, frames) -> dict[str, np.ndarray]:
    """``{bone: (F, 3, 3)}`` pose-basis rotations read back frame by frame (frame_set)."""
    import bpy

    out = {b: [] for b in bones}
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        for b in bones:
            out[b].append(np.array(obj.pose.bones[b].matrix_basis.to_3x3()))
    return {b: np.array(v) for b, v in out.items()}


def _twists(obj, s: str, frames) -> dict[str, np.ndarray]:
    """The measured twists (radians, per frame): the hand's about the forearm (in the forearm's frame), the side
    forearm bone's about the same axis, the upper arm's about its own axis (in the clavicle's frame), the side
    upper-arm bone's about that axis (in the upper arm's frame)."""
    from addon.core.twist import joint_twist

    upper, lower, hand = (_side(n, s) for n in ("upperarm_l", "lowerarm_l", "hand_l"))
    up_tw, low_tw = _side("upperarm_twist_01_l", s), _side("lowerarm_twist_01_l", s)
    b = _basis(obj, [upper, hand, up_tw, low_tw], frames)
    fore = _axis(obj, lower, hand)
    arm = _axis(obj, upper, lower)
    rel = {n: _rel(obj, n)[:3, :3] for n in (upper, hand, up_tw, low_tw)}
    return {"hand": joint_twist(rel[hand], fore, b[hand]), "forearm side": joint_twist(rel[low_tw], fore, b[low_tw]),
            "upper": joint_twist(rel[upper], rel[upper] @ arm, b[upper]),
            "upper side": joint_twist(rel[up_tw], arm, b[up_tw]),
            "swing": np.array([swing for name in (up_tw, low_tw) for swing in _swing_angle(obj, name, b[name])])}


def _swing_angle(obj, name: str, basis: np.ndarray) -> np.ndarray:
    """Per frame, the angle (radians) of a side bone's swing about its parent's axis toward the next joint."""
    from addon.core.hinges import swing_twist
    from addon.core.transforms import rotation_angle

    parent = obj.data.bones[name].parent.name
    toward = {"upperarm": "lowerarm", "lowerarm": "hand"}[parent.split("_")[0]] + parent[-2:]
    axis = _axis(obj, parent, toward)
    rel = _rel(obj, name)[:3, :3]
    swing, _ = swing_twist(rel @ basis @ rel.T, axis / np.linalg.norm(axis))
    return rotation_angle(swing, np.eye(3)[None])


def _curves(obj, action, bone: str) -> dict[tuple[str, int], np.ndarray]:
    from addon.blender import animation

    return {(fc.data_path, fc.array_index): animation.read_curve(fc) for fc in animation.iter_fcurves(obj, action)
            if fc.data_path.startswith(f'pose.bones["{bone}"]')}


def _setup(chain: str):
    """Import, pick ``chain``, add the target and key it on the hand's path moved by a few centimetres."""
    import bpy
    from test_bake import _hand_track

    from addon.blender import animation

    obj = _import()
    obj.mocap_ik.chain = chain
    obj.mocap_ik.use_orientation = chain.startswith("THORAX")
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    scene.frame_set(scene.frame_start)
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    hand = obj.mocap_ik.chain_bones[-1].bone
    pos, rot = _hand_track(obj, hand, frames)
    animation.key_transform_path(obj.mocap_ik.target, frames, pos + np.array([-0.02, 0.0, 0.03]), rot)
    return obj, frames, hand


def test_the_capture_twist_bones_carry_their_share() -> None:
    """The sample as game rigs drive it: the forearm's side bone half the hand's twist, the upper arm's side bone
    minus half the upper arm's (the same measures the bake is tested with), nothing else (no swing)."""
    from tools.make_samples import GAME_TWIST_SHARE

    obj = _import()
    frames = np.arange(1, 481, 7)
    for s in ("l", "r"):
        tw = _twists(obj, s, frames)
        assert np.degrees(np.ptp(tw["hand"])) > (20.0 if s == "l" else 2.0)
        assert np.degrees(np.ptp(tw["upper"])) > (20.0 if s == "l" else 2.0)
        np.testing.assert_allclose(tw["forearm side"], GAME_TWIST_SHARE * tw["hand"], atol=1e-4)
        np.testing.assert_allclose(tw["upper side"], -GAME_TWIST_SHARE * tw["upper"], atol=1e-4)
        assert np.abs(tw["swing"]).max() < 1e-4


@pytest.mark.parametrize("kind", ["LEFT_ARM", "THORAX", "RIGHT_ARM", "THORAX_RIGHT"])
def test_presets_resolve_to_the_anatomical_joints(kind: str) -> None:
    from addon.blender.rig import resolve_chain

    obj = _import()
    obj.mocap_ik.chain = kind
    rig = resolve_chain(obj)
    ik, path, base, rows = _expected(kind)
    s = "r" if "RIGHT" in kind else "l"
    assert (rig.ik_bones, rig.path, rig.base, rig.hand) == (ik, path, base, ik[-1])
    assert rig.helpers == (_side("upperarm_twist_01_l", s), _side("lowerarm_twist_01_l", s))
    shown = tuple((r.bone, r.role) for r in obj.mocap_ik.chain_bones)  # the rows the panel draws
    assert shown == rows
    fixed = {r.bone for r in obj.mocap_ik.chain_bones if r.fixed}
    assert fixed == ({_side("clavicle_l", s)} if kind.startswith("THORAX") else set())


@pytest.mark.parametrize("chain", ["LEFT_ARM", "THORAX"])
def test_off_the_side_twist_bones_keep_their_keys_bit_for_bit(chain: str) -> None:
    import bpy

    obj, _frames, _hand = _setup(chain)
    side = ("upperarm_twist_01_l", "lowerarm_twist_01_l")
    before = {b: _curves(obj, obj.animation_data.action, b) for b in side}
    assert all(before.values())
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    assert obj.animation_data.action != obj.mocap_ik.original_action
    for b in side:
        after = _curves(obj, obj.animation_data.action, b)
        assert after.keys() == before[b].keys()
        for key, keys in before[b].items():
            np.testing.assert_array_equal(after[key], keys, err_msg=str(key))


@pytest.mark.parametrize("chain,share", [("LEFT_ARM", 0.5), ("THORAX", 1.0), ("RIGHT_ARM", 0.3)])
def test_on_the_side_twist_bones_follow_the_solved_twist(chain: str, share: float) -> None:
    """On every baked frame, read back from the keys: the forearm's side bone's twist is ``share`` x the wrist's, the
    upper arm's side bone's ``-share`` x the upper arm's (within 1e-4 rad), their swing stays; the hand's world
    pose is the one the bake with the setting off gave, on the target; frames outside the range keep their keys;
    one bake is one action (the original stays)."""
    import bpy
    from test_bake import _hand_track

    obj, frames, hand = _setup(chain)
    s = "r" if "RIGHT" in chain else "l"
    side = (_side("upperarm_twist_01_l", s), _side("lowerarm_twist_01_l", s))
    inside = frames[(frames >= 20) & (frames <= 300)]
    original = obj.animation_data.action
    source = {b: _curves(obj, original, b) for b in side}
    captured = _twists(obj, s, inside)
    assert bpy.ops.mocap_ik.bake(frame_start=int(inside[0]), frame_end=int(inside[-1])) == {'FINISHED'}
    pos_off, rot_off = _hand_track(obj, hand, inside)

    obj.mocap_ik.use_twist_distribution = True
    obj.mocap_ik.twist_share = share
    assert bpy.ops.mocap_ik.bake(frame_start=int(inside[0]), frame_end=int(inside[-1])) == {'FINISHED'}
    assert obj.mocap_ik.original_action == original and obj.animation_data.action != original
    report = last_report(obj)
    assert report["converged"] == len(inside), report
    assert not any("nothing to distribute" in w for w in report["warnings"])
    tw = _twists(obj, s, inside)
    np.testing.assert_allclose(tw["forearm side"], share * tw["hand"], atol=1e-4)
    np.testing.assert_allclose(tw["upper side"], -share * tw["upper"], atol=1e-4)
    assert np.abs(tw["swing"]).max() < 1e-4  # the capture's side bones have none; the bake keeps it so
    moved = max(np.abs(tw["forearm side"] - captured["forearm side"]).max(),
                np.abs(tw["upper side"] - captured["upper side"]).max())
    assert np.degrees(moved) > 0.5, "the side bones follow the solve, not the capture"

    pos_on, rot_on = _hand_track(obj, hand, inside)
    np.testing.assert_allclose(pos_on, pos_off, atol=2e-6)  # metres: the side bones move nothing below them
    from addon.core.transforms import rotation_angle

    assert np.degrees(rotation_angle(rot_on, rot_off)).max() < 0.01
    target = []
    for f in inside:
        bpy.context.scene.frame_set(int(f))
        target.append(np.array(obj.mocap_ik.target.matrix_world.translation))
    tol = obj.mocap_ik.tolerance * (bpy.context.scene.unit_settings.scale_length or 1.0)  # scene units -> m
    assert np.linalg.norm(pos_on - np.array(target), axis=1).max() <= tol + 2e-6

    for b in side:  # outside the range: the side bones' own keys
        after = _curves(obj, obj.animation_data.action, b)
        for key, keys in source[b].items():
            out = keys[(keys[:, 0] < inside[0]) | (keys[:, 0] > inside[-1])]
            got = after[key][(after[key][:, 0] < inside[0]) | (after[key][:, 0] > inside[-1])]
            np.testing.assert_array_equal(got, out, err_msg=str(key))


def test_solve_frame_moves_the_side_twist_bones_and_keeps_the_hand() -> None:
    import bpy

    obj, _frames, hand = _setup("LEFT_ARM")
    bpy.context.scene.frame_set(120)
    side = ("upperarm_twist_01_l", "lowerarm_twist_01_l")
    animated = {b: np.array(obj.pose.bones[b].matrix_basis.to_3x3()) for b in side}
    hands = []
    for on in (False, True):
        obj.mocap_ik.use_twist_distribution = on
        assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
        bpy.context.view_layer.update()
        pb = obj.pose.bones[hand]
        hands.append(np.array(obj.matrix_world @ pb.tail))
        for b in side:
            now = np.array(obj.pose.bones[b].matrix_basis.to_3x3())
            if on:
                assert np.abs(now - animated[b]).max() > 1e-4, b
            else:
                np.testing.assert_allclose(now, animated[b], atol=1e-6)
    np.testing.assert_allclose(hands[1], hands[0], atol=1e-6)
    tw = _twists(obj, "l", [120])
    np.testing.assert_allclose(tw["forearm side"], 0.5 * tw["hand"], atol=1e-4)
    np.testing.assert_allclose(tw["upper side"], -0.5 * tw["upper"], atol=1e-4)


#: chain, scenario -> why it fails (measured on game_like_twist_reach, 300 frames, bpy 5.0.1); none since the
#: waves merge at 0.75 deg a frame (LEFT_ARM rest, THORAX edit and rest failed on jumps before)
KNOWN_FAILURES: dict[tuple[str, str], str] = {}


def _round_trips() -> list:
    """Both chains x the three round trips under bpy 5.0; one (LEFT_ARM edit) on the other versions, to keep CI short:
    the solver is the same numpy code there, and the distribution tests above cover their key and action APIs."""
    try:
        import bpy
    except ImportError:
        return []
    full = bpy.app.version >= (5, 0, 0)
    return [pytest.param(c, s, marks=[pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[(c, s)])]
                         if (c, s) in KNOWN_FAILURES else [], id=f"{c}-{s}")
            for c in ("LEFT_ARM", "THORAX") for s in SCENARIOS if full or (c, s) == ("LEFT_ARM", "edit")]


@pytest.mark.parametrize("chain,scenario", _round_trips())
def test_side_twist_round_trip(chain: str, scenario: str) -> None:
    out = run(SAMPLE, chain, scenario, max_frames=FRAMES)
    print(f"game_like_twist_reach {chain} {scenario}: within {out.within:.1%}, jump {out.max_jump_deg:.2f} deg "
          f"(ref {out.ref_jump_deg:.2f}, ratio {out.ratio:.2f}), max {out.max_error_mm:.4f} mm, "
          f"bake {out.bake_seconds:.2f} s")
    assert_passes(out, scenario)


def test_out_of_reach_the_thorax_chain_keeps_to_the_speed_limit() -> None:
    """THORAX overreach (the hand path 25 cm away, held by Max Lean where out of reach): the largest frame-to-frame
    turn of a chain bone stays near the speed limit, 1.25x the motion's fastest (measured 1.96x the motion's with the
    limit weighing 1 m per rad, which a frame ~0.2 m short outpulls by ~5 deg a frame, and Max Lean's bound L / fade;
    1.59x now)."""
    out = run(SAMPLE, "THORAX", "overreach", max_frames=FRAMES)
    assert_passes(out, "overreach")
    assert out.ratio <= 1.75, out
