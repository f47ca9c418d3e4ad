# SPDX-License-Identifier: GPL-3.0-or-later
"""Chain finding by name and hierarchy, and the chain model built from motion (pure numpy, no bpy)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from addon.core.chain import (
    BALL,
    HINGE,
    axis_angle_matrix,
    chain_frames_from_motion,
    make_chain_frames,
)
from addon.core.errors import ChainError
from addon.core.hinges import hinge_axis_from_rotations, swing_twist
from addon.core.kinematics import chain_arrays, forward_kinematics
from addon.core.naming import find_chain, split_name
from addon.core.skeleton import Joint, Skeleton, joint_positions

SHARED_BVH = Path(__file__).resolve().parent.parent.parent / "shared" / "bvh"

# From ../shared/bvh/PROVENANCE.md: (thorax, clavicle, upper arm, forearm, hand) per file.
EXPECTED = {
    "cmu_cgspeed_01_01_delfem2.bvh": ("Spine1", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"),
    "cmu_max_131_01_bvh11.bvh": ("Chest2", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"),
    "snu_trial001.bvh": ("thorax", "lclavicle", "lhumerus", "lradius", "lhand"),
    "bandai2_wave-left-hand_normal_001.bvh": ("Chest", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"),
    "vicon_daito_ofxbvh.bvh": ("Spine3", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"),
    "pymo_av8walk.bvh": ("Spine", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"),
    "assimp_boxing_toes.bvh": ("Chest", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"),
    "mocapbank_bvhpython.bvh": ("Chest2", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"),
    "biovision_example1_bvhio.bvh": ("Chest", "LeftCollar", "LeftUpArm", "LeftLowArm", "LeftHand"),
}


def _tree(spec: list[tuple[str, str | None]]) -> tuple[list[str], list[int]]:
    names = [n for n, _ in spec]
    return names, [names.index(p) if p is not None else -1 for _, p in spec]


def _arm_rig(spine: list[str], arm: list[str], right: list[str], extra: list[tuple[str, str]] = ()):
    spec: list[tuple[str, str | None]] = [(spine[0], None)]
    for a, b in zip(spine[:-1], spine[1:]):
        spec.append((b, a))
    for side in (arm, right):
        parent = spine[-1]
        for n in side:
            spec.append((n, parent))
            parent = n
    spec.extend(extra)
    return _tree(spec)


RIGS = {
    "mixamo": (_arm_rig(["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"],
                        ["mixamorig:LeftShoulder", "mixamorig:LeftArm", "mixamorig:LeftForeArm", "mixamorig:LeftHand"],
                        ["mixamorig:RightShoulder", "mixamorig:RightArm", "mixamorig:RightForeArm",
                         "mixamorig:RightHand"]),
               ("mixamorig:Spine2", "mixamorig:LeftShoulder", "mixamorig:LeftArm", "mixamorig:LeftForeArm",
                "mixamorig:LeftHand")),
    "biped": (_arm_rig(["Bip01", "Bip01 Pelvis", "Bip01 Spine", "Bip01 Spine1", "Bip01 Neck"],
                       ["Bip01 L Clavicle", "Bip01 L UpperArm", "Bip01 L Forearm", "Bip01 L Hand"],
                       ["Bip01 R Clavicle", "Bip01 R UpperArm", "Bip01 R Forearm", "Bip01 R Hand"]),
              ("Bip01 Neck", "Bip01 L Clavicle", "Bip01 L UpperArm", "Bip01 L Forearm", "Bip01 L Hand")),
    "metarig": (_arm_rig(["spine", "spine.001", "spine.002", "spine.003"],
                         ["shoulder.L", "upper_arm.L", "forearm.L", "hand.L"],
                         ["shoulder.R", "upper_arm.R", "forearm.R", "hand.R"]),
                ("spine.003", "shoulder.L", "upper_arm.L", "forearm.L", "hand.L")),
    "rigify_def": (_arm_rig(["DEF-spine", "DEF-spine.001", "DEF-spine.003"],
                            ["DEF-shoulder.L", "DEF-upper_arm.L", "DEF-upper_arm.L.001", "DEF-forearm.L",
                             "DEF-forearm.L.001", "DEF-hand.L"],
                            ["DEF-shoulder.R", "DEF-upper_arm.R", "DEF-forearm.R", "DEF-hand.R"]),
                   ("DEF-spine.003", "DEF-shoulder.L", "DEF-upper_arm.L", "DEF-forearm.L", "DEF-hand.L")),
    "xsens": (_arm_rig(["Pelvis", "L5", "L3", "T12", "T8"],
                       ["LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand"],
                       ["RightShoulder", "RightUpperArm", "RightForeArm", "RightHand"]),
              ("T8", "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand")),
    "bandai_like": (_arm_rig(["Hips", "Spine", "Chest"], ["Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"],
                             ["Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"]),
                    ("Chest", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L")),
    "with_twist": (_arm_rig(["Hips", "Spine", "Spine2"],
                            ["LeftShoulder", "LeftArm", "LeftArmRoll", "LeftForeArm", "LeftForeArmTwist", "LeftHand"],
                            ["RightShoulder", "RightArm", "RightForeArm", "RightHand"]),
                   ("Spine2", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand")),
}


@pytest.mark.parametrize("rig", sorted(RIGS))
def test_find_chain_by_name_on_common_rigs(rig: str) -> None:
    (names, parents), expected = RIGS[rig]
    chain = find_chain(names, parents, "THORAX")
    assert chain.names == expected, rig
    assert chain.method == "names"
    upper = names.copy()
    chain_upper = find_chain([n.upper() for n in upper], parents, "LEFT_ARM")  # case-tolerant
    assert chain_upper[:5] == chain[:5]


def test_split_name_examples() -> None:
    assert split_name("mixamorig:LeftForeArm") == ("L", "forearm")
    assert split_name("DEF-upper_arm.L.001") == ("L", "upperarm")
    assert split_name("Bip01 L UpperArm") == ("L", "upperarm")
    assert split_name("lhumerus") == ("L", "humerus")
    assert split_name("LeftUpArm") == ("L", "uparm")
    assert split_name("Hand_R") == ("R", "hand")


def test_hierarchy_fallback_uses_shape_and_positions() -> None:
    spec = [("root", None), ("a", "root"), ("b", "a"), ("n", "b"), ("head", "n"),
            ("c1", "b"), ("u1", "c1"), ("f1", "u1"), ("h1", "f1"),
            ("c2", "b"), ("u2", "c2"), ("f2", "u2"), ("h2", "f2"),
            ("leg", "root"), ("knee", "leg"), ("foot", "knee"), ("toe", "foot")]
    names, parents = _tree(spec)
    pos = np.zeros((len(names), 3))
    pos[names.index("h2"), 0] = 50.0  # the second branch is on +X: the left arm
    chain = find_chain(names, parents, "THORAX", rest_positions=pos)
    assert chain.method == "hierarchy"
    assert chain.names == ("b", "c2", "u2", "f2", "h2")


def test_no_chain_raises_naming_what_was_looked_for() -> None:
    names, parents = _tree([("root", None), ("a", "root"), ("b", "a")])
    with pytest.raises(ChainError, match="LeftForeArm"):
        find_chain(names, parents)


def test_custom_chain_and_bad_custom_chain() -> None:
    (names, parents), _ = RIGS["mixamo"]
    chain = find_chain(names, parents, "THORAX", custom=["mixamorig:Spine1", "mixamorig:LeftArm",
                                                         "mixamorig:LeftForeArm", "mixamorig:LeftHand"])
    assert chain.names[0] == "mixamorig:Spine1" and chain.method == "custom"
    with pytest.raises(ChainError, match="ancestor"):
        find_chain(names, parents, custom=["mixamorig:LeftHand", "mixamorig:LeftForeArm", "mixamorig:LeftArm"])
    with pytest.raises(ChainError, match="not found"):
        find_chain(names, parents, custom=["nope", "mixamorig:LeftForeArm", "mixamorig:LeftHand"])


def _load(name: str):
    from addon.core.bvh import load_bvh

    path = SHARED_BVH / name
    if not path.exists():
        pytest.skip(f"{path} not available")
    return load_bvh(path)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_shared_files_resolve_to_provenance_joints(name: str) -> None:
    data = _load(name)
    sk = data.skeleton
    chain = find_chain(sk.names, sk.parents, "THORAX")
    assert chain.names == EXPECTED[name]


def _toy_skeleton() -> Skeleton:
    """SNU-like arm hanging along -Y, elbow and wrist bending about local X."""
    rot = ("Zrotation", "Xrotation", "Yrotation")
    joints = (
        Joint("pelvis", -1, np.zeros(3), ("Xposition", "Yposition", "Zposition") + rot),
        Joint("thorax", 0, np.array([0.0, 20.0, 0.0]), rot),
        Joint("lclavicle", 1, np.array([0.0, 40.0, 0.0]), rot),
        Joint("lhumerus", 2, np.array([17.0, 5.0, 0.0]), rot),
        Joint("lradius", 3, np.array([0.0, -27.0, 0.0]), rot),
        Joint("lhand", 4, np.array([0.0, -26.0, 0.0]), rot, np.array([0.0, -5.0, 0.0])),
    )
    return Skeleton(joints)


def test_hinge_axis_from_motion_and_flexion_sign() -> None:
    sk = _toy_skeleton()
    f = 50
    values = np.zeros((f, sk.channel_count))
    values[:, 1] = 88.0
    elbow = np.linspace(10.0, 120.0, f)  # Xrotation of lradius
    values[:, sk.channel_column(4, "Xrotation")] = elbow
    values[:, sk.channel_column(5, "Xrotation")] = np.linspace(-20.0, 30.0, f)
    model = chain_frames_from_motion(sk, values, None, "LEFT_ARM")
    axis = model.chain.hinge_axes[1]
    assert model.chain.axis_sources[1] == "motion"
    assert abs(abs(axis[0]) - 1.0) < 1e-9
    theta = model.frames.q_animated[:, 3]
    # positive = flexion: the clip's angles (away from straight) come out positive and inside the limits
    assert np.all(theta > 0.0)
    np.testing.assert_allclose(np.abs(theta), np.radians(elbow), atol=1e-9)
    lo, hi = model.chain.limits[3]
    assert lo <= theta.min() and theta.max() <= hi and hi - lo >= np.radians(160.0)
    # FK of the chain reproduces the skeleton's own FK
    p_end = forward_kinematics(chain_arrays(model.chain, model.frames), model.frames.anim_rot).end
    world_hand = joint_positions(sk, values)[:, 5]
    assert np.linalg.norm(p_end - world_hand, axis=1).max() < 6.0  # end site 5 units below the hand joint


def test_chain_fk_matches_skeleton_fk_thorax() -> None:
    from addon.core.skeleton import world_transforms

    sk = _toy_skeleton()
    rng = np.random.default_rng(3)
    values = rng.uniform(-40.0, 40.0, (20, sk.channel_count))
    model = chain_frames_from_motion(sk, values, None, "THORAX")
    pose = forward_kinematics(chain_arrays(model.chain, model.frames), model.frames.anim_rot)
    p_end, r_end = pose.end, pose.rot[:, -1]
    ref = world_transforms(sk, values)
    np.testing.assert_allclose(pose.pos, ref[:, :, :3, 3][:, [1, 3, 4, 5]], atol=1e-9)
    np.testing.assert_allclose(pose.rot, ref[:, :, :3, :3][:, [1, 3, 4, 5]], atol=1e-12)
    np.testing.assert_allclose(r_end, ref[:, 5, :3, :3], atol=1e-12)
    np.testing.assert_allclose(p_end, ref[:, 5, :3, :3] @ np.array([0.0, -5.0, 0.0]) + ref[:, 5, :3, 3], atol=1e-9)


def test_swing_twist_roundtrip_and_static_clip_geometry_fallback() -> None:
    rng = np.random.default_rng(1)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    swing0 = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 0.4)
    theta = rng.uniform(-1.0, 1.0, 30)
    rot = swing0 @ axis_angle_matrix(axis, theta)
    sw, th = swing_twist(rot, axis)
    np.testing.assert_allclose(sw @ axis_angle_matrix(axis, th), rot, atol=1e-12)
    found = hinge_axis_from_rotations(rot)
    assert found is not None and abs(abs(found[0] @ axis) - 1.0) < 1e-9
    assert hinge_axis_from_rotations(np.broadcast_to(np.eye(3), (10, 3, 3))) is None
    # static clip: the axis comes from the bend of the limb (normal of the limb plane)
    f = 3
    base = np.broadcast_to(np.eye(4), (f, 4, 4)).copy()
    pre = np.broadcast_to(np.eye(4), (f, 3, 4, 4)).copy()
    pre[:, 1, :3, 3] = [0.0, -0.3, 0.0]
    pre[:, 2, :3, 3] = [0.0, -0.25, 0.0]
    anim = np.broadcast_to(np.eye(3), (f, 3, 3, 3)).copy()
    anim[:, 1] = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), 0.5)
    chain, _ = make_chain_frames(base, pre, anim, np.array([0.0, -0.05, 0.0]), [BALL, HINGE, HINGE])
    assert chain.axis_sources[1] == "geometry"
    assert abs(abs(chain.hinge_axes[1][0]) - 1.0) < 1e-9
    # explicit override wins
    chain2, _ = make_chain_frames(base, pre, anim, np.zeros(3), [BALL, HINGE, HINGE],
                                  hinge_axes={1: np.array([0.0, 0.0, 2.0])})
    assert chain2.axis_sources[1] == "explicit"
    np.testing.assert_allclose(chain2.hinge_axes[1], [0.0, 0.0, 1.0])


def test_make_chain_frames_rejects_nan() -> None:
    base = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
    pre = np.broadcast_to(np.eye(4), (2, 3, 4, 4)).copy()
    pre[1, 1, 0, 3] = np.nan
    anim = np.broadcast_to(np.eye(3), (2, 3, 3, 3)).copy()
    with pytest.raises(ChainError, match="NaN"):
        make_chain_frames(base, pre, anim, np.zeros(3), [BALL, HINGE, HINGE])
