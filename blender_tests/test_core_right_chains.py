# SPDX-License-Identifier: GPL-3.0-or-later
"""The right-arm chains (``RIGHT_ARM``, ``THORAX_RIGHT``): the left rules mirrored (pure numpy, no bpy).

Every rig the left chains are tested on (test_core_chain.RIGS, test_core_twist.TWIST_RIGS) is mirrored name by
name (left <-> right in each naming scheme); the right chains on the mirrored rig must be the mirror of the left
chains on the original, helpers included. On the shared files the right chains resolve to the bones listed here.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from test_core_chain import RIGS
from test_core_twist import TWIST_RIGS

from addon.core.naming import find_chain

SHARED_BVH = Path(__file__).resolve().parent.parent.parent / "shared" / "bvh"

#: file: (thorax, clavicle, upper arm, forearm, hand) of the right arm, read off each file's hierarchy.
RIGHT_EXPECTED = {
    "assimp_boxing_toes.bvh": ("Chest", "RightCollar", "RightShoulder", "RightElbow", "RightWrist"),
    "bandai2_wave-left-hand_normal_001.bvh": ("Chest", "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"),
    "biovision_example1_bvhio.bvh": ("Chest", "RightCollar", "RightUpArm", "RightLowArm", "RightHand"),
    "cmu_cgspeed_01_01_delfem2.bvh": ("Spine1", "RightShoulder", "RightArm", "RightForeArm", "RightHand"),
    "cmu_max_131_01_bvh11.bvh": ("Chest2", "RightCollar", "RightShoulder", "RightElbow", "RightWrist"),
    "mocapbank_bvhpython.bvh": ("Chest2", "RightCollar", "RightShoulder", "RightElbow", "RightWrist"),
    "pymo_av8walk.bvh": ("Spine", "RightShoulder", "RightArm", "RightForeArm", "RightHand"),
    "snu_trial001.bvh": ("thorax", "rclavicle", "rhumerus", "rradius", "rhand"),
    "vicon_daito_ofxbvh.bvh": ("Spine3", "RightShoulder", "RightArm", "RightForeArm", "RightHand"),
}
MIRROR_KIND = {"LEFT_ARM": "RIGHT_ARM", "THORAX": "THORAX_RIGHT"}

_WORDS = {"Left": "Right", "Right": "Left", "left": "right", "right": "left", "LEFT": "RIGHT", "RIGHT": "LEFT"}


def mirror_name(name: str) -> str:
    """``name`` with its side swapped, in the name's own scheme (``LeftArm``, ``hand.L``, ``Bip01 L Hand``,
    ``clavicle_l``, ``lhumerus``, ``lCollar``)."""
    out = re.sub(r"Left|Right|left|right|LEFT|RIGHT", lambda m: _WORDS[m.group(0)], name)
    if out != name:
        return out
    swap = {"L": "R", "R": "L", "l": "r", "r": "l"}
    out = re.sub(r"(?<=[._\- ])([LRlr])(?=$|[._\- ]|\d)", lambda m: swap[m.group(1)], name)
    if out != name:
        return out
    return re.sub(r"^([lr])(?=[a-zA-Z]{3})", lambda m: swap[m.group(1)], name)  # lhumerus, lCollar (glued)


def test_mirror_name_examples() -> None:
    assert [mirror_name(n) for n in ("mixamorig:LeftForeArm", "DEF-upper_arm.L.001", "Bip01 L UpperArm",
                                     "clavicle_l", "upperarm_twist_01_l", "lhumerus", "lCollar", "Hand_R")] == \
        ["mixamorig:RightForeArm", "DEF-upper_arm.R.001", "Bip01 R UpperArm", "clavicle_r", "upperarm_twist_01_r",
         "rhumerus", "rCollar", "Hand_L"]


def _cases():
    for rig, ((names, parents), expected) in sorted(RIGS.items()):
        yield pytest.param(names, parents, expected, None, id=rig)
    for rig, ((names, parents), expected, helpers) in sorted(TWIST_RIGS.items()):
        yield pytest.param(names, parents, expected, helpers, id=f"twist-{rig}")


@pytest.mark.parametrize("names,parents,expected,helpers", list(_cases()))
def test_right_chains_are_the_mirror_of_the_left(names, parents, expected, helpers) -> None:
    mirrored = [mirror_name(n) for n in names]
    for kind, right_kind in MIRROR_KIND.items():
        left = find_chain(names, parents, kind)
        right = find_chain(mirrored, parents, right_kind)
        assert left.names == expected
        assert right.names == tuple(mirror_name(n) if n else n for n in expected), (right_kind, right.names)
        assert right[:5] == left[:5] and right.method == left.method == "names"
        assert right.helpers == left.helpers
        if helpers is not None:
            assert tuple(mirrored[i] for i in right.helpers) == tuple(mirror_name(h) for h in helpers)
        assert right.ik_joints(right_kind) == left.ik_joints(kind)
    shouted = find_chain([n.upper() for n in mirrored], parents, "THORAX_RIGHT")
    assert shouted[:5] == find_chain(mirrored, parents, "THORAX_RIGHT")[:5]


def test_right_chain_on_the_unmirrored_rig_is_the_other_arm() -> None:
    (names, parents), expected = RIGS["mixamo"]
    right = find_chain(names, parents, "THORAX_RIGHT")
    assert right.names == ("mixamorig:Spine2",) + tuple(mirror_name(n) for n in expected[1:])


def test_hierarchy_fallback_takes_the_arm_with_the_smaller_x() -> None:
    spec = [("root", None), ("a", "root"), ("b", "a"), ("n", "b"), ("head", "n"),
            ("c1", "b"), ("u1", "c1"), ("f1", "u1"), ("h1", "f1"),
            ("c2", "b"), ("u2", "c2"), ("f2", "u2"), ("h2", "f2"),
            ("leg", "root"), ("knee", "leg"), ("foot", "knee"), ("toe", "foot")]
    names = [n for n, _ in spec]
    parents = [names.index(p) if p is not None else -1 for _, p in spec]
    pos = np.zeros((len(names), 3))
    pos[names.index("h2"), 0] = 50.0  # the second branch is on +X: the left arm, so the first is the right
    left = find_chain(names, parents, "THORAX", rest_positions=pos)
    right = find_chain(names, parents, "THORAX_RIGHT", rest_positions=pos)
    assert left.names == ("b", "c2", "u2", "f2", "h2")
    assert right.names == ("b", "c1", "u1", "f1", "h1") and right.method == "hierarchy"


def test_no_right_chain_says_right() -> None:
    from addon.core.errors import ChainError

    with pytest.raises(ChainError, match="no right-arm chain found"):
        find_chain(["root", "spine", "LeftArm", "LeftForeArm", "LeftHand"], [-1, 0, 1, 2, 3], "RIGHT_ARM")


def test_right_table_covers_every_shared_file() -> None:
    if not SHARED_BVH.is_dir():
        pytest.skip(f"{SHARED_BVH} not present")
    assert sorted(p.name for p in SHARED_BVH.glob("*.bvh")) == sorted(RIGHT_EXPECTED)


@pytest.mark.parametrize("name", sorted(RIGHT_EXPECTED))
def test_shared_files_resolve_the_right_arm(name: str) -> None:
    from addon.core.bvh import load_bvh
    from addon.core.skeleton import world_transforms

    path = SHARED_BVH / name
    if not path.exists():
        pytest.skip(f"{path} not available")
    sk = load_bvh(path).skeleton
    rest = world_transforms(sk, np.zeros((1, sk.channel_count)))[0, :, :3, 3]
    expected = RIGHT_EXPECTED[name]
    for positions in (None, rest):
        for kind in ("RIGHT_ARM", "THORAX_RIGHT"):
            chain = find_chain(sk.names, sk.parents, kind, rest_positions=positions)
            assert chain.names == expected, (name, kind)
            assert chain.method == "names" and chain.helpers == ()
            ik = (expected[0],) * (kind == "THORAX_RIGHT") + expected[2:]
            assert tuple(sk.names[i] for i in chain.ik_joints(kind)) == ik
