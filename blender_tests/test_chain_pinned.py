# SPDX-License-Identifier: GPL-3.0-or-later
"""The chains found on every real file in ../shared/bvh, pinned as they resolved before the twist-bone work.

Twist and helper recognition (issue 15) must leave these exactly as they were: the core's
``find_chain`` on the parsed skeleton (with and without rest positions) and ``rig.resolve_chain``
on the imported armature, for both presets. Files that are absent are skipped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import requires_bpy

SHARED_BVH = Path(__file__).resolve().parent.parent.parent / "shared" / "bvh"

# file: ((thorax, clavicle, upper arm, forearm, hand), the thorax's parent)
PINNED = {
    "assimp_boxing_toes.bvh": (("Chest", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"), "Ab"),
    "bandai2_wave-left-hand_normal_001.bvh": (("Chest", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"), "Spine"),
    "biovision_example1_bvhio.bvh": (("Chest", "LeftCollar", "LeftUpArm", "LeftLowArm", "LeftHand"), "Hips"),
    "cmu_cgspeed_01_01_delfem2.bvh": (("Spine1", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"), "Spine"),
    "cmu_max_131_01_bvh11.bvh": (("Chest2", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"), "Chest"),
    "mocapbank_bvhpython.bvh": (("Chest2", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"), "Chest"),
    "pymo_av8walk.bvh": (("Spine", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"), "Hips"),
    "snu_trial001.bvh": (("thorax", "lclavicle", "lhumerus", "lradius", "lhand"), "pelvis"),
    "vicon_daito_ofxbvh.bvh": (("Spine3", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"), "Spine2"),
}
KINDS = ("LEFT_ARM", "THORAX")


def _path(name: str) -> Path:
    path = SHARED_BVH / name
    if not path.exists():
        pytest.skip(f"{path} not available")
    return path


def test_pinned_table_covers_every_shared_file() -> None:
    if not SHARED_BVH.is_dir():
        pytest.skip(f"{SHARED_BVH} not present")
    assert sorted(p.name for p in SHARED_BVH.glob("*.bvh")) == sorted(PINNED)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", sorted(PINNED))
def test_core_chain_is_pinned(name: str, kind: str) -> None:
    from addon.core.bvh import load_bvh
    from addon.core.naming import find_chain
    from addon.core.skeleton import world_transforms

    sk = load_bvh(_path(name)).skeleton
    names, _ = PINNED[name]
    rest = world_transforms(sk, np.zeros((1, sk.channel_count)))[0, :, :3, 3]
    for positions in (None, rest):
        chain = find_chain(sk.names, sk.parents, kind, rest_positions=positions)
        assert chain.names == names, (name, kind)
        assert chain.method == "names"
        assert chain[:5] == tuple(sk.index(n) for n in names)
        ik = (names[0],) * (kind == "THORAX") + names[2:]
        assert tuple(sk.names[i] for i in chain.ik_joints(kind)) == ik
        assert getattr(chain, "helpers", ()) == ()


@requires_bpy
@pytest.mark.parametrize("name", sorted(PINNED))
def test_armature_chain_is_pinned(name: str) -> None:
    import bpy

    from addon.blender.rig import resolve_chain

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(_path(name))) == {'FINISHED'}
    obj = bpy.context.object
    (thorax, clavicle, shoulder, elbow, wrist), above = PINNED[name]
    for kind in KINDS:
        obj.mocap_ik.chain = kind
        rig = resolve_chain(obj, remember=False)
        assert rig.kind == kind and rig.hand == wrist
        if kind == "LEFT_ARM":
            assert rig.ik_bones == (shoulder, elbow, wrist)
            assert rig.path == (shoulder, elbow, wrist)
            assert rig.base == clavicle
            assert rig.roles == ("Shoulder", "Elbow", "Wrist")
            assert rig.bones == rig.path
        else:
            assert rig.ik_bones == (thorax, shoulder, elbow, wrist)
            assert rig.path == (thorax, clavicle, shoulder, elbow, wrist)
            assert rig.base == above
            assert rig.roles == ("Thorax", "Clavicle (fixed)", "Shoulder", "Elbow", "Wrist")
            assert rig.bones == rig.path
