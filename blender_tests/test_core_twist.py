# SPDX-License-Identifier: GPL-3.0-or-later
"""Twist and helper segments: chain finding picks the anatomical joints (pure numpy, no bpy).

Issue 15: on a MakeHuman-style rig (upper arm and forearm each split in two, a second
shoulder-girdle segment) the 3-DOF shoulder must pivot at the first upper-arm segment, the elbow at
the first forearm segment, the thorax must be the spine joint the clavicle hangs from, and the
split, roll and girdle segments are reported as helpers that ride along.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from addon.core.naming import find_chain


def _tree(spec: list[tuple[str, str | None]]) -> tuple[list[str], list[int]]:
    names = [n for n, _ in spec]
    return names, [names.index(p) if p is not None else -1 for _, p in spec]


def _rig(spine: list[str], left: list[str], right: list[str], extra: list[tuple[str, str]] = ()):
    spec: list[tuple[str, str | None]] = [(spine[0], None)]
    spec += [(b, a) for a, b in zip(spine[:-1], spine[1:])]
    for side in (left, right):
        parent = spine[-1]
        for n in side:
            spec.append((n, parent))
            parent = n
    spec.extend(extra)
    return _tree(spec)


# rig: (names, parents), (thorax, clavicle, shoulder, elbow, wrist), helpers
TWIST_RIGS = {
    "makehuman": (
        _rig(["root", "spine05", "spine04", "spine03", "spine02", "spine01"],
             ["clavicle.L", "shoulder01.L", "upperarm01.L", "upperarm02.L", "lowerarm01.L", "lowerarm02.L",
              "wrist.L", "finger3-1.L"],
             ["clavicle.R", "shoulder01.R", "upperarm01.R", "upperarm02.R", "lowerarm01.R", "lowerarm02.R",
              "wrist.R"],
             [("neck01", "spine01"), ("head", "neck01")]),
        ("spine01", "clavicle.L", "upperarm01.L", "lowerarm01.L", "wrist.L"),
        ("shoulder01.L", "upperarm02.L", "lowerarm02.L")),
    "rigify_def": (
        _rig(["DEF-spine", "DEF-spine.001", "DEF-spine.002", "DEF-spine.003"],
             ["DEF-shoulder.L", "DEF-upper_arm.L", "DEF-upper_arm.L.001", "DEF-forearm.L", "DEF-forearm.L.001",
              "DEF-hand.L"],
             ["DEF-shoulder.R", "DEF-upper_arm.R", "DEF-upper_arm.R.001", "DEF-forearm.R", "DEF-forearm.R.001",
              "DEF-hand.R"]),
        ("DEF-spine.003", "DEF-shoulder.L", "DEF-upper_arm.L", "DEF-forearm.L", "DEF-hand.L"),
        ("DEF-upper_arm.L.001", "DEF-forearm.L.001")),
    "game_twist_beside": (
        _rig(["pelvis", "spine_01", "spine_02", "spine_03"],
             ["clavicle_l", "upperarm_l", "lowerarm_l", "hand_l"],
             ["clavicle_r", "upperarm_r", "lowerarm_r", "hand_r"],
             [("upperarm_twist_01_l", "upperarm_l"), ("lowerarm_twist_01_l", "lowerarm_l"),
              ("upperarm_twist_01_r", "upperarm_r")]),
        ("spine_03", "clavicle_l", "upperarm_l", "lowerarm_l", "hand_l"),
        ("upperarm_twist_01_l", "lowerarm_twist_01_l")),
    "roll_bones": (
        _rig(["Hips", "Spine", "Spine2"],
             ["LeftShoulder", "LeftArm", "LeftArmRoll", "LeftForeArm", "LeftForeArmRoll", "LeftHand"],
             ["RightShoulder", "RightArm", "RightForeArm", "RightHand"]),
        ("Spine2", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"),
        ("LeftArmRoll", "LeftForeArmRoll")),
    "twist_in_chain_numbered": (
        _rig(["Hips", "Spine", "Chest"],
             ["Clavicle_L", "Scapula_L", "UpperArm_L", "UpperArm_Twist_01_L", "UpperArm_Twist_02_L", "LowerArm_L",
              "LowerArm_Twist_01_L", "Hand_L"],
             ["Clavicle_R", "UpperArm_R", "LowerArm_R", "Hand_R"]),
        ("Chest", "Clavicle_L", "UpperArm_L", "LowerArm_L", "Hand_L"),
        ("Scapula_L", "UpperArm_Twist_01_L", "UpperArm_Twist_02_L", "LowerArm_Twist_01_L")),
    "daz_genesis": (
        _rig(["hip", "abdomenLower", "abdomenUpper", "chestLower", "chestUpper"],
             ["lCollar", "lShldrBend", "lShldrTwist", "lForearmBend", "lForearmTwist", "lHand"],
             ["rCollar", "rShldrBend", "rShldrTwist", "rForearmBend", "rForearmTwist", "rHand"]),
        ("chestUpper", "lCollar", "lShldrBend", "lForearmBend", "lHand"),
        ("lShldrTwist", "lForearmTwist")),
}


@pytest.mark.parametrize("rig", sorted(TWIST_RIGS))
def test_twist_rigs_resolve_to_the_anatomical_joints(rig: str) -> None:
    (names, parents), expected, helpers = TWIST_RIGS[rig]
    for kind in ("LEFT_ARM", "THORAX"):
        chain = find_chain(names, parents, kind)
        assert chain.names == expected, (rig, kind)
        assert chain.method == "names"
        assert tuple(names[i] for i in chain.helpers) == helpers, (rig, kind)
        ik = [names[i] for i in chain.ik_joints(kind)]
        assert ik == ([expected[0]] if kind == "THORAX" else []) + list(expected[2:])
    shouted = find_chain([n.upper() for n in names], parents, "THORAX")
    assert shouted[:5] == chain[:5] and shouted.helpers == chain.helpers


def test_makehuman_rig_no_longer_pivots_mid_arm() -> None:
    """The two wrong chains of the issue, spelled out."""
    (names, parents), _, _ = TWIST_RIGS["makehuman"]
    arm = find_chain(names, parents, "LEFT_ARM")
    assert [names[i] for i in arm.ik_joints("LEFT_ARM")] == ["upperarm01.L", "lowerarm01.L", "wrist.L"]
    thorax = find_chain(names, parents, "THORAX")
    assert names[thorax.thorax] == "spine01"
    assert names[parents[thorax.shoulder]] == "shoulder01.L"  # the girdle helper is fixed, not the thorax


def _positions(names: list[str], parents: list[int], offsets: dict[str, tuple[float, float, float]]) -> np.ndarray:
    pos = np.zeros((len(names), 3))
    for i, n in enumerate(names):
        if parents[i] >= 0:
            pos[i] = pos[parents[i]] + np.array(offsets.get(n, (0.0, 0.1, 0.0)))
    return pos


def _unnamed_split_rig():
    return _rig(["Hips", "Spine", "Chest"],
                ["LeftShoulder", "LeftArm", "seg_a", "LeftForeArm", "LeftHand"],
                ["RightShoulder", "RightArm", "RightForeArm", "RightHand"])


@pytest.mark.parametrize("second_half,helper", [
    ((14.0, 0.0, 0.0), True),   # continues LeftArm in a straight line, same length: a split of it
    ((13.0, -2.0, 0.0), True),  # within 10 degrees
    ((10.0, -8.0, 0.0), False),  # bent: an anatomical joint
    ((20.0, 0.0, 0.0), False),  # longer than its parent: not a helper segment
])
def test_shape_rule_for_an_unnamed_split(second_half, helper) -> None:
    names, parents = _unnamed_split_rig()
    offsets = {"LeftShoulder": (2.0, 15.0, 0.0), "LeftArm": (15.0, 0.0, 0.0), "seg_a": (14.0, 0.0, 0.0),
               "LeftForeArm": second_half, "LeftHand": (25.0, 0.0, 0.0)}
    pos = _positions(names, parents, offsets)
    chain = find_chain(names, parents, "THORAX", rest_positions=pos)
    if helper:
        assert chain.names == ("Chest", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand")
        assert [names[i] for i in chain.helpers] == ["seg_a"]
    else:
        # seg_a is the upper arm; LeftArm above it is then a (left) girdle segment
        assert chain.names == ("Chest", "LeftShoulder", "seg_a", "LeftForeArm", "LeftHand")
        assert [names[i] for i in chain.helpers] == ["LeftArm"]
    # without positions names alone decide: seg_a is not a known word, so it is the upper arm
    assert find_chain(names, parents, "THORAX").names[2] == "seg_a"


def test_shape_rule_never_merges_named_joints_in_a_t_pose() -> None:
    """A straight T-pose arm is collinear from the clavicle to the hand: names must win over shape."""
    names, parents = _rig(["Hips", "Spine", "Chest"], ["LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"],
                          ["RightShoulder", "RightArm", "RightForeArm", "RightHand"])
    offsets = {"LeftShoulder": (2.0, 15.0, 0.0), "LeftArm": (15.0, 0.0, 0.0), "LeftForeArm": (28.0, 0.0, 0.0),
               "LeftHand": (25.0, 0.0, 0.0)}
    chain = find_chain(names, parents, "THORAX", rest_positions=_positions(names, parents, offsets))
    assert chain.names == ("Chest", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand")
    assert chain.helpers == ()


def test_custom_chain_lists_the_segments_between_as_helpers() -> None:
    (names, parents), _, _ = TWIST_RIGS["makehuman"]
    chain = find_chain(names, parents, "THORAX", custom=["spine01", "upperarm01.L", "lowerarm01.L", "wrist.L"])
    assert chain.method == "custom"
    assert [names[i] for i in chain.helpers] == ["upperarm02.L", "lowerarm02.L"]


SAMPLE = Path(__file__).resolve().parent.parent / "sample_bvh" / "makehuman_like_twist_reach.bvh"


@pytest.mark.parametrize("kind", ["LEFT_ARM", "THORAX"])
def test_chain_model_spans_whole_segments_and_keeps_the_twist(kind: str) -> None:
    """On the twist sample the chain model's fixed transforms span both halves of each bone: the
    upper arm (28 cm) and the forearm (25 cm) are one link each, with the twist halves' animated
    rotation inside, so chain FK with the animated joint rotations is the skeleton's FK exactly, and
    the hinge axes come from the anatomical joints' motion (their local Y axis in this T-pose rig)."""
    from addon.core.bvh import load_bvh
    from addon.core.chain import chain_frames_from_motion
    from addon.core.skeleton import local_transforms, world_transforms

    data = load_bvh(SAMPLE)
    sk, values = data.skeleton, data.motion.values[::8]
    model = chain_frames_from_motion(sk, values, None, kind)
    assert [sk.names[j] for j in model.joints][-3:] == ["upperarm01.L", "lowerarm01.L", "wrist.L"]
    pre = model.frames.pre
    n = model.chain.n_joints
    np.testing.assert_allclose(np.linalg.norm(pre[:, n - 2, :3, 3], axis=-1), 28.0, atol=1e-6)  # both halves
    np.testing.assert_allclose(np.linalg.norm(pre[:, n - 1, :3, 3], axis=-1), 25.0, atol=1e-6)
    for k in (n - 2, n - 1):
        assert model.chain.axis_sources[k] == "motion"
        np.testing.assert_allclose(np.abs(model.chain.hinge_axes[k]), [0.0, 1.0, 0.0], atol=1e-6)
    # FK by the model's own definition: joint_to_world_k = base @ prod(pre_j @ [anim_rot_j])
    world = model.frames.base_to_world.copy()
    for k in range(n):
        rot = np.broadcast_to(np.eye(4), world.shape).copy()
        rot[:, :3, :3] = model.frames.anim_rot[:, k]
        world = world @ pre[:, k] @ rot
    ref = world_transforms(sk, values)[:, sk.index("wrist.L")]
    np.testing.assert_allclose(world, ref, atol=1e-9)
    for helper in ("upperarm02.L", "lowerarm02.L"):  # ... and the twist halves do turn in this clip
        assert np.ptp(local_transforms(sk, values)[:, sk.index(helper), :3, :3], axis=0).max() > 0.1, helper


# ----------------------------------------------------------------------------- forearm twist distribution


def _segment_fk(rel_rot: np.ndarray, rel_pos: np.ndarray, basis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotation and head of the last bone of a path (Blender's pose FK, rotations only in the basis)."""
    rot = np.broadcast_to(np.eye(3), basis.shape[:1] + (3, 3))
    pos = np.zeros(basis.shape[:1] + (3,))
    for j in range(len(rel_rot)):
        pos = pos + np.einsum("fab,b->fa", rot, rel_pos[j])
        rot = rot @ rel_rot[j] @ basis[:, j]
    return rot, pos


@pytest.mark.parametrize("segments", [1, 2])
def test_twist_distribution_keeps_the_hand_pose(segments: int) -> None:
    """Any path (random rests and poses, segments not collinear): the hand's world rotation and head stay exactly
    where they were for every share, and share 0 changes nothing."""
    from addon.core.transforms import exp_so3
    from addon.core.twist import distribute_forearm_twist

    rng = np.random.default_rng(segments)
    rel_rot = exp_so3(rng.normal(size=(segments + 1, 3)) * 0.4)
    rel_pos = rng.normal(size=(segments + 1, 3))
    basis = exp_so3(rng.normal(size=(40, segments + 1, 3)) * 0.6)
    rot0, pos0 = _segment_fk(rel_rot, rel_pos, basis)
    np.testing.assert_array_equal(distribute_forearm_twist(rel_rot, rel_pos, basis, 0.0), basis)
    for share in (0.25, 0.5, 1.0):
        out = distribute_forearm_twist(rel_rot, rel_pos, basis, share)
        rot1, pos1 = _segment_fk(rel_rot, rel_pos, out)
        np.testing.assert_allclose(rot1, rot0, atol=1e-12)
        np.testing.assert_allclose(pos1, pos0, atol=1e-12)
        assert np.abs(out[:, :-1] - basis[:, :-1]).max() > 1e-3  # the segments did turn


def test_twist_distribution_moves_the_share_about_the_forearm_axis() -> None:
    """A straight forearm (the twist segment along +Y, the hand beyond it): the segment turns about the forearm
    axis by ``share`` of the wrist's twist, the wrist keeps the rest of it and all of its swing."""
    from addon.core.chain import axis_angle_matrix
    from addon.core.twist import distribute_forearm_twist, wrist_twist

    f = 30
    twist = np.radians(np.linspace(-70.0, 80.0, f))
    swing = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), np.radians(np.linspace(0.0, 40.0, f)))  # wrist flexion
    y = np.array([0.0, 1.0, 0.0])
    animated = axis_angle_matrix(y, np.radians(np.linspace(5.0, 25.0, f)))  # the segment's own animated twist
    basis = np.stack([animated, swing @ axis_angle_matrix(y, twist)], axis=1)
    rel_rot = np.stack([np.eye(3), np.eye(3)])
    rel_pos = np.array([[0.0, 0.125, 0.0], [0.0, 0.125, 0.0]])
    np.testing.assert_allclose(wrist_twist(rel_rot[1], rel_pos[1], basis[:, 1]), twist, atol=1e-12)
    out = distribute_forearm_twist(rel_rot, rel_pos, basis, 0.4)
    np.testing.assert_allclose(out[:, 0], animated @ axis_angle_matrix(y, 0.4 * twist), atol=1e-12)
    np.testing.assert_allclose(wrist_twist(rel_rot[1], rel_pos[1], out[:, 1]), 0.6 * twist, atol=1e-12)


@pytest.mark.parametrize("bad,match", [
    (dict(share=1.5), "share"), (dict(rel_pos=np.zeros((2, 3))), "no forearm axis"),
    (dict(basis=np.full((3, 2, 3, 3), np.nan)), "NaN"), (dict(rel_rot=np.eye(3)[None]), "expected"),
])
def test_twist_distribution_rejects_bad_input(bad: dict, match: str) -> None:
    from addon.core.errors import ChainError
    from addon.core.twist import distribute_forearm_twist

    args = dict(rel_rot=np.stack([np.eye(3)] * 2), rel_pos=np.array([[0.0, 1.0, 0.0]] * 2),
                basis=np.broadcast_to(np.eye(3), (3, 2, 3, 3)), share=0.5)
    args.update(bad)
    with pytest.raises(ChainError, match=match):
        distribute_forearm_twist(**args)


def test_follow_twist_sets_the_twist_and_keeps_the_swing() -> None:
    """A twist bone beside the chain (random rest and pose): after ``follow_twist`` its twist about the axis, as
    ``joint_twist`` measures it, is the angle asked for, and its swing is the one it had."""
    from addon.core.hinges import swing_twist
    from addon.core.transforms import exp_so3
    from addon.core.twist import follow_twist, joint_twist

    rng = np.random.default_rng(3)
    rel = exp_so3(rng.normal(size=3) * 0.5)
    axis = rng.normal(size=3)
    basis = exp_so3(rng.normal(size=(25, 3)) * 0.5)
    angle = np.radians(np.linspace(-100.0, 120.0, 25))
    out = follow_twist(rel, axis, basis, angle)
    np.testing.assert_allclose(joint_twist(rel, axis, out), angle, atol=1e-12)
    unit = axis / np.linalg.norm(axis)
    np.testing.assert_allclose(swing_twist(rel @ out @ rel.T, unit)[0], swing_twist(rel @ basis @ rel.T, unit)[0],
                               atol=1e-12)
    np.testing.assert_allclose(out @ np.swapaxes(out, -1, -2), np.broadcast_to(np.eye(3), out.shape), atol=1e-12)


@pytest.mark.parametrize("bad,match", [
    (dict(axis=np.zeros(3)), "zero twist axis"), (dict(angle=np.zeros(2)), "angles"),
    (dict(basis=np.full((3, 3, 3), np.nan)), "NaN"), (dict(rel_rot=np.eye(4)), "expected"),
])
def test_follow_twist_rejects_bad_input(bad: dict, match: str) -> None:
    from addon.core.errors import ChainError
    from addon.core.twist import follow_twist

    args = dict(rel_rot=np.eye(3), axis=np.array([0.0, 1.0, 0.0]), basis=np.broadcast_to(np.eye(3), (3, 3, 3)),
                angle=np.zeros(3))
    args.update(bad)
    with pytest.raises(ChainError, match=match):
        follow_twist(**args)
