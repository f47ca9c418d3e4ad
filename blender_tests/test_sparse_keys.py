# SPDX-License-Identifier: GPL-3.0-or-later
"""Sparse keys: a bake keyed on few frames, the hand within the tolerance of the every-frame bake as Blender plays
the keys, every chain bone within 1 deg; the report says how many keys and how far."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT, requires_bpy
from helpers import last_report

pytestmark = requires_bpy

SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"
OFFSET = (0.0, -0.05, 0.03)


def _bake(chain: str, mode: str, tolerance: float = 0.5, edits: bool = False):
    """Import, a target along the hand's path moved by OFFSET, bake with ``mode``; the hand (F, 3) and the chain
    bones' ``matrix_basis`` (F, n, 3, 3) on every frame as Blender evaluates them, the curves and the report."""
    import bpy

    from addon.blender import animation
    from addon.blender.rig import resolve_chain

    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
    obj = bpy.context.object
    obj.mocap_ik.chain = chain
    obj.mocap_ik.use_orientation = chain == "THORAX"
    obj.mocap_ik.key_mode = mode
    obj.mocap_ik.key_tolerance = tolerance
    scene = bpy.context.scene
    if edits:
        scene.frame_set(200)
        assert bpy.ops.mocap_ik.add_edit(frame_start=150, frame_end=330) == {'FINISHED'}
        assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    else:
        assert bpy.ops.mocap_ik.add_target(placement='PATH') == {'FINISHED'}
        obj.mocap_ik.target.delta_location = OFFSET
        assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    rig = resolve_chain(obj)
    hand, basis = [], []
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        hand.append(np.array(obj.matrix_world @ obj.pose.bones[rig.hand].tail))
        basis.append([np.array(obj.pose.bones[b].matrix_basis.to_3x3()) for b in rig.ik_bones])
    curves = {(fc.data_path, fc.array_index): (np.array([p.co[:] for p in fc.keyframe_points]),
                                               [p.interpolation for p in fc.keyframe_points])
              for fc in animation.iter_fcurves(obj, obj.animation_data.action)}
    return np.array(hand), np.array(basis), curves, last_report(obj), rig


@pytest.mark.parametrize("chain", ["LEFT_ARM", "THORAX"])
def test_sparse_keys_play_within_the_tolerance_of_the_every_frame_bake(chain):
    from addon.core.transforms import rotation_angle

    hand, basis, curves, report, rig = _bake(chain, "EVERY_FRAME")
    assert report["keys"] == 0  # (every frame: the report says nothing of sparse keys)
    frames = report["frames"]
    s_hand, s_basis, s_curves, s_report, _rig = _bake(chain, "SPARSE")
    chain_curves = [k for k in s_curves if any(f'"{b}"' in k[0] for b in rig.ik_bones) and "rotation" in k[0]]
    written = sum(len(s_curves[k][0]) for k in chain_curves)
    assert s_report["keys"] == written and s_report["every_frame_keys"] == frames * len(chain_curves)
    assert written * 4 < s_report["every_frame_keys"], (written, s_report["every_frame_keys"])
    for k in chain_curves:  # the range's first and last frame are keyed
        co = s_curves[k][0]
        assert co[0, 0] == 1.0 and co[-1, 0] == float(frames)
    # as Blender plays the keys: the hand within 0.5 mm per 1.7 m of body (this figure is 1.7 m tall), the bones 1 deg
    error_mm = np.linalg.norm(s_hand - hand, axis=1) * 1000.0
    assert error_mm.max() <= 0.5 * 1.02 and error_mm.max() > 0.0
    assert s_report["sparse_max_hand_mm"] == pytest.approx(error_mm.max(), abs=2e-3)
    assert np.degrees(rotation_angle(s_basis, basis)).max() <= 1.0 + 1e-3


def test_a_tighter_tolerance_writes_more_keys_and_every_frame_is_unchanged():
    _h, _b, curves, report, rig = _bake("LEFT_ARM", "SPARSE", tolerance=0.05)
    _h2, _b2, _c2, loose, _r = _bake("LEFT_ARM", "SPARSE", tolerance=0.5)
    assert report["keys"] > loose["keys"] and report["sparse_max_hand_mm"] <= 0.05 * 1.02
    _h3, _b3, every, _rep, _r3 = _bake("LEFT_ARM", "EVERY_FRAME")
    for k, (co, ipo) in every.items():
        if "rotation" in k[0] and any(f'"{b}"' in k[0] for b in rig.ik_bones):
            assert len(co) == _rep["frames"] and set(ipo) == {'LINEAR'}


def test_sparse_edits_keep_every_key_outside_their_window():
    _h, _b, every, _report, rig = _bake("THORAX", "EVERY_FRAME", edits=True)
    _h2, _b2, sparse, s_report, _rig = _bake("THORAX", "SPARSE", edits=True)
    assert 0 < s_report["keys"] < s_report["every_frame_keys"]
    for k, (co, _ipo) in sparse.items():
        if "rotation" not in k[0] or not any(f'"{b}"' in k[0] for b in rig.ik_bones):
            continue
        ref = every[k][0]
        outside = (co[:, 0] < 150) | (co[:, 0] > 330)
        np.testing.assert_array_equal(co[outside], ref[(ref[:, 0] < 150) | (ref[:, 0] > 330)])
