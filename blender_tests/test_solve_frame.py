# SPDX-License-Identifier: GPL-3.0-or-later
"""The single-frame solve (solve_frame, used by the operator and live follow) poses the chain exactly as the
bake's kernel does on the same frame solved on its own (the bake's first pass, before its seams are healed):
same hinge axes and limits, same inputs, same solution."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import requires_bpy
from test_bake import _setup

pytestmark = requires_bpy


@pytest.mark.parametrize("chain,use_orientation,use_joint_limits", [
    ("THORAX", True, True), ("LEFT_ARM", False, True), ("THORAX", False, False), ("THORAX", True, False),
    ("LEFT_ARM", True, True)])  # (5 DOF cannot match position and rotation: unconverged)
def test_solve_frame_matches_batched_path(chain, use_orientation, use_joint_limits):
    """Solve Frame poses the chain as the bake would on that frame. The whole-clip bake couples a frame to its
    neighbours (smooth in time, the speed limit) and keeps the redundant joints near the motion over them; one
    frame alone, solved from the pose it has, meets the same target where the bake does, on the same branch
    (every bone within 10 deg of the bake's: a branch flip is tens of degrees; the redundant joints settle where
    the neighbours' do, measured 4-8 deg from the one frame's on the THORAX chain with orientation)."""
    import bpy

    from addon.blender import hinge_axes, inputs, solve
    from addon.core.solver import solve_sequence

    obj, target, frames, hand = _setup(chain, use_orientation)
    obj.mocap_ik.use_joint_limits = use_joint_limits
    obj.mocap_ik.lean_limit = math.radians(40.0)  # Max Lean reaches the solver too
    scene = bpy.context.scene
    opts = inputs.solver_options(scene, obj)
    assert opts.use_limits == use_joint_limits and abs(opts.lean_limit - math.radians(40.0)) < 1e-6
    axes = hinge_axes.ensure_hinge_axes(scene, obj)
    batch = inputs.chain_inputs(scene, obj, frames, axes=axes)  # the bake's sampling, chain build and solve
    pos, rot = inputs.target_arrays(batch, use_orientation)
    result = solve_sequence(batch.chain, batch.frames, pos, rot, opts)
    rig = batch.rig
    # Frames near a target out of reach are eased by the soft reach, which looks at the neighbouring frames;
    # one frame alone cannot: compare where the bake left the target as it is.
    plain = np.flatnonzero(result.reachable)
    assert len(plain) >= 7
    for i in plain[np.linspace(0, len(plain) - 1, 7).astype(int)]:
        scene.frame_set(int(frames[i]))
        one = inputs.current_inputs(scene, obj, axes=axes)
        np.testing.assert_allclose(one.chain.hinge_axes, batch.chain.hinge_axes, atol=1e-12)
        np.testing.assert_array_equal(one.chain.limits, batch.chain.limits)
        res = solve.solve_frame(scene, obj)
        bpy.context.view_layer.update()
        assert res.converged or not result.converged[i]
        for k, name in enumerate(rig.ik_bones):
            got = np.array(obj.pose.bones[name].matrix_basis.to_3x3(), dtype=np.float64)
            cos = (np.trace(got.T @ result.local_rotations[i, k]) - 1.0) / 2.0
            assert np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) <= 10.0, f"frame {i} {name}"
        if res.converged:  # on the target, as the bake is
            tail = np.array(obj.matrix_world @ obj.pose.bones[hand].tail, dtype=np.float64)
            np.testing.assert_allclose(tail, result.end_position[i], atol=5e-5, err_msg=f"frame {i} hand")
