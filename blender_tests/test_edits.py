# SPDX-License-Identifier: GPL-3.0-or-later
"""The edit stack through the public operators: windows, blends, influence, pins, the overlap rule, errors.

Every check reads the baked keys back (``frame_set``), on the bundled sample and on ../shared/bvh (skipped
when absent), with short frame ranges so that each test takes a few seconds.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT, SHARED_BVH, requires_bpy
from helpers import count_data, last_report

pytestmark = requires_bpy
SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"
OFFSET = np.array([0.0, -0.05, 0.03])  # metres: the "cup" is 5 cm forward and 3 cm up from the hand path
#: float32 keys add up to ~1e-6 m to what the solver reached (see docs/demo.md)
KEY_SLACK_M = 2e-6


def _import(path=SAMPLE, chain: str = "THORAX", mode: str = "CLIP"):
    import bpy

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
    obj = bpy.context.object
    obj.mocap_ik.chain = chain
    obj.mocap_ik.mode = mode
    return obj


def _rig(obj):
    from addon.blender.rig import resolve_chain

    return resolve_chain(obj)


def _track(obj, frames, bones=()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: hand tail ``(F, 3)``, hand rotation ``(F, 3, 3)``, basis rotations of ``bones`` ``(F, B, 3, 3)``
    and (as the 4th value) the world head of the chain's first bone ``(F, 3)``, via frame_set."""
    import bpy

    scene = bpy.context.scene
    rig = _rig(obj)
    current = scene.frame_current
    pos, rot, basis, base = [], [], [], []
    for f in frames:
        scene.frame_set(int(f))
        mw = obj.matrix_world
        pb = obj.pose.bones[rig.hand]
        pos.append(np.array(mw @ pb.tail))
        m = np.array((mw @ pb.matrix).to_3x3())
        rot.append(m / np.linalg.norm(m, axis=0))
        basis.append([np.array(obj.pose.bones[b].matrix_basis.to_3x3()) for b in bones])
        base.append(np.array(mw @ obj.pose.bones[rig.path[0]].head))
    scene.frame_set(current)
    return np.array(pos), np.array(rot), np.array(basis), np.array(base)


def _curves(obj, action) -> dict[tuple[str, int], np.ndarray]:
    from addon.blender import animation

    return {(fc.data_path, fc.array_index): animation.read_curve(fc) for fc in animation.iter_fcurves(obj, action)}


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from addon.core.transforms import rotation_angle

    return np.degrees(rotation_angle(a, b))


def _keyed_target(name: str, frames, pos, rot):
    """An Empty keyed on ``frames`` at ``pos`` ``(F, 3)`` and ``rot`` ``(F, 3, 3)``."""
    import bpy

    from addon.blender import animation

    empty = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(empty)
    animation.key_transform_path(empty, np.asarray(frames, dtype=np.float64), pos, rot)
    return empty


def _add_edit(obj, target=None, **window):
    """``add_edit`` with ``target`` selected (None: a pin at the hand on the current frame); returns the edit."""
    import bpy

    for o in bpy.context.scene.objects:
        o.select_set(False)
    if target is not None:
        target.select_set(True)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.mocap_ik.add_edit(**window) == {'FINISHED'}
    return obj.mocap_ik.edits[-1]


def _weights(obj, frames) -> np.ndarray:
    """``(E, F)`` the weights the edits should have (core.edits on the settings, influence from its curve)."""
    from addon.blender import animation
    from addon.blender.edit_bake import influence_path
    from addon.core.edits import EditWindow, edit_weights

    action = obj.mocap_ik.original_action or obj.animation_data.action
    out = []
    for i, e in enumerate(obj.mocap_ik.edits):
        fc = animation.find_fcurve(obj, action, influence_path(i), 0)
        inf = np.array([fc.evaluate(float(f)) for f in frames]) if fc is not None else np.full(len(frames), e.influence)
        window = EditWindow(e.frame_start, e.frame_end, e.blend_in, e.blend_out)
        out.append(edit_weights([window], inf[None], frames)[0])
    return np.array(out)


# ----------------------------------------------------------------------------- outside and inside the windows


def _cup_and_pin(obj, frames):
    """Two overlapping edits on the sample: the hand to a keyed "cup" path (hand path + OFFSET, with rotation,
    influence keyed 0 -> 1 -> 0.4), and a pin later in the list."""
    import bpy

    scene = bpy.context.scene
    pos, rot, _b, _h = _track(obj, frames)
    cup = _keyed_target("cup", frames, pos + OFFSET, rot)
    edit = _add_edit(obj, cup, frame_start=120, frame_end=180, blend_in=10, blend_out=15)
    edit.use_orientation = True
    for frame, value in ((130, 0.0), (150, 1.0), (170, 0.4)):
        edit.influence = value
        obj.keyframe_insert(data_path="mocap_ik.edits[0].influence", frame=frame)
    scene.frame_set(200)
    _add_edit(obj, None, frame_start=170, frame_end=230, blend_in=10, blend_out=10)
    return cup


@pytest.mark.parametrize("path", [SAMPLE, SHARED_BVH / "snu_trial001.bvh", SHARED_BVH / "pymo_av8walk.bvh"],
                         ids=lambda p: p.stem)
def test_outside_the_windows_every_key_is_bit_identical(path) -> None:
    import bpy

    if not path.exists():
        pytest.skip(f"{path} not available")
    obj = _import(path)
    frames = np.arange(100, 251)
    _cup_and_pin(obj, frames)
    original = obj.animation_data.action
    before = _curves(obj, original)
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    baked = obj.animation_data.action
    assert baked != original and baked.name == f"{original.name}_IK"
    untouched = _curves(obj, original)  # the original action is untouched
    assert untouched.keys() == before.keys() and all(np.array_equal(untouched[k], v) for k, v in before.items())
    after = _curves(obj, baked)
    lo, hi = (int(round(v)) for v in original.frame_range)
    all_frames = np.arange(lo, hi + 1)
    active = (_weights(obj, all_frames) > 0).any(axis=0)
    keep = all_frames[~active]  # outside every window, and the zero-weight frames at the blends' edges
    assert keep.min() == lo and keep.max() == hi and 120 in keep and 230 in keep
    rig = _rig(obj)
    changed = 0
    for key, keys in before.items():
        new = after[key]
        if not any(f'"{b}"' in key[0] for b in rig.ik_bones):
            np.testing.assert_array_equal(new, keys, err_msg=str(key))  # other bones: the same curve
            continue
        old_kept = keys[np.isin(keys[:, 0], keep)]
        new_kept = new[np.isin(new[:, 0], keep)]
        np.testing.assert_array_equal(new_kept, old_kept, err_msg=str(key))  # bit-identical
        inside = np.isin(new[:, 0], all_frames[active])
        changed += int((new[inside, 1] != keys[np.isin(keys[:, 0], all_frames[active]), 1]).sum())
    assert changed > 0  # and the windows did change the chain
    report = last_report(obj)
    # (the whole-clip solve may leave a blend's frames short rather than turn a joint past its speed limit: the
    # report names them)
    assert report["frames"] == int(active.sum()) and report["converged"] >= 0.95 * report["frames"], report
    assert report["converged"] == report["frames"] or report["not_converged_frames"], report
    assert [e["name"] for e in report["edits"]] == ["cup", "Pin 2"]


@pytest.mark.parametrize("chain", ["THORAX", "THORAX_RIGHT"])
def test_inside_the_hand_is_on_the_blended_target(chain: str) -> None:
    """Weight 1: on the edit's target, within the solver's tolerance; between 0 and 1 (the blends and the keyed
    influence) the pose is blended in joint space between the motion and the solve (core.edits.joint_blend, tested
    in test_core_whole_clip; no pops there: test_no_pop_at_the_window_edges); the later edit (the pin) applies on
    top where the windows overlap."""
    import bpy

    from addon.core.edits import blend_targets

    obj = _import(chain=chain)
    frames = np.arange(100, 251)
    cup = _cup_and_pin(obj, frames)
    pin = obj.mocap_ik.edits[1].target
    hand_pos, hand_rot, _b, _h = _track(obj, frames)
    cup_pos, cup_rot, _b, _h = (np.array(v) for v in _track_object(cup, frames))
    pin_pos, pin_rot = np.array(pin.matrix_world.translation), np.array(pin.matrix_world.to_3x3())
    w = _weights(obj, frames)
    assert ((w[0] > 0) & (w[0] < 1)).sum() > 20 and (w[0] == 1).any() and (w[1] == 1).any()
    edit_pos = np.stack([cup_pos, np.broadcast_to(pin_pos, cup_pos.shape)])
    edit_rot = np.stack([cup_rot, np.broadcast_to(pin_rot, cup_rot.shape)])
    want_pos, want_rot = blend_targets(hand_pos, hand_rot, edit_pos, edit_rot, w, [True, False])
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    got_pos, got_rot, _b, _h = _track(obj, frames)
    s = obj.mocap_ik
    err = np.linalg.norm(got_pos - want_pos, axis=1)
    whole = ((w == 0) | (w == 1)).all(axis=0)
    assert err[whole].max() <= s.tolerance + KEY_SLACK_M, f"{err[whole].max() * 1000:.4f} mm"
    on_cup = w[0] == 1
    assert np.linalg.norm(got_pos[on_cup & (w[1] == 0)] - cup_pos[on_cup & (w[1] == 0)], axis=1).max() <= \
        s.tolerance + KEY_SLACK_M
    full_pin = w[1] == 1
    assert np.linalg.norm(got_pos[full_pin] - pin_pos, axis=1).max() <= s.tolerance + KEY_SLACK_M
    active = ((w > 0).any(axis=0)) & whole
    ang = _angle_deg(got_rot[active], want_rot[active])
    assert ang.max() <= np.degrees(s.angle_tolerance) + 1e-3, f"{ang.max():.5f} deg"


def test_a_driven_influence_is_read_as_blender_evaluates_it() -> None:
    """An influence with a driver (no keys) shapes the hand path as it plays: the pose is blended in joint space by
    the driver's value on every frame, so the hand is on the target where it is 1, on its path where it is 0, and
    near the target blended by the value between (within a tenth of the offset); the report says the influence was
    animated."""
    import bpy

    from addon.core.edits import blend_targets

    obj = _import(chain="THORAX")
    frames = np.arange(100, 201)
    pos, rot, _b, _h = _track(obj, frames)
    cup = _keyed_target("cup", frames, pos + OFFSET, rot)
    _add_edit(obj, cup, frame_start=100, frame_end=200, blend_in=0, blend_out=0)
    driver = obj.driver_add("mocap_ik.edits[0].influence").driver
    driver.type = 'SCRIPTED'
    driver.expression = "min(max((frame - 120) / 40, 0), 1)"  # a simple expression: no Python needed
    driven = np.clip((frames - 120) / 40.0, 0.0, 1.0)
    bpy.context.scene.frame_set(140)
    assert obj.mocap_ik.edits[0].influence == pytest.approx(0.5)
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    got, _r, _b, _h = _track(obj, frames)
    want, _rot = blend_targets(pos, rot, (pos + OFFSET)[None], rot[None], driven[None], [False])
    err = np.linalg.norm(got - want, axis=1)
    whole = (driven == 0) | (driven == 1)
    assert err[whole].max() <= obj.mocap_ik.tolerance + KEY_SLACK_M, f"{err[whole].max():.2e} m"
    assert err.max() <= 0.1 * np.linalg.norm(OFFSET) + obj.mocap_ik.tolerance, f"{err.max():.2e} m"
    np.testing.assert_allclose(got[frames < 120], pos[frames < 120], atol=1e-6)  # influence 0 there
    report = last_report(obj)
    assert report["edits"][0]["influence"] == "animated" and report["edits"][0]["frames_active"] == 80, report
    assert bpy.context.scene.frame_current == 140, "the frame the user was on"


def _track_object(obj, frames):
    import bpy

    scene = bpy.context.scene
    pos, rot = [], []
    for f in frames:
        scene.frame_set(int(f))
        pos.append(np.array(obj.matrix_world.translation))
        m = np.array(obj.matrix_world.to_3x3())
        rot.append(m / np.linalg.norm(m, axis=0))
    return np.array(pos), np.array(rot), None, None


# ----------------------------------------------------------------------------- no pop at the window edges


def _max_step_deg(basis: np.ndarray) -> float:
    """Largest frame-to-frame rotation of any bone, degrees, of basis rotations ``(F, B, 3, 3)``."""
    return float(_angle_deg(basis[:-1], basis[1:]).max())


def _pop_ratios(path, chain: str, first: int, window: tuple[int, int], blends: tuple[int, int], offset,
                mode: str = "CLIP") -> list:
    """Bake an edit onto the hand path moved by ``offset`` (with the original rotation) over ``window``, blended,
    and fully (no blends); per blend: the largest frame-to-frame rotation of any chain bone over its frames
    against the larger of the original's and the full edit's there."""
    import bpy

    obj = _import(path, chain, mode)
    a, b = window
    frames = np.arange(first, b + 11)
    bones = list(_rig(obj).path)
    pos, rot, orig, head = _track(obj, frames, bones)
    if np.ndim(offset) == 0:  # the arm swung about the shoulder by this many degrees (about world X)
        from addon.core.transforms import axis_angle_matrix

        swing = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), np.radians(float(offset)))
        cup = _keyed_target("cup", frames, head + (pos - head) @ swing.T, rot)
    else:
        cup = _keyed_target("cup", frames, pos + np.asarray(offset), rot)
    edit = _add_edit(obj, cup, frame_start=a, frame_end=b, blend_in=0, blend_out=0)
    edit.use_orientation = chain.startswith("THORAX")
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    _p, _r, full, _h = _track(obj, frames, bones)
    edit.blend_in, edit.blend_out = blends
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    report = last_report(obj)
    assert report["converged"] == report["frames"], report
    _p, _r, blended, _h = _track(obj, frames, bones)
    out = []
    for lo, hi in ((a, a + blends[0]), (b - blends[1], b)):
        sl = slice(lo - first, hi - first + 1)
        ref = max(_max_step_deg(orig[sl]), _max_step_deg(full[sl]))
        out.append((lo, hi, _max_step_deg(blended[sl]), ref))
    return out


POP_CASES = [
    pytest.param(SAMPLE, "THORAX", 1, (120, 180), (10, 15), (0.0, -0.02, 0.01), id="sample-THORAX"),
    # the arm alone: swung 3 degrees about the shoulder (the sample's arm is almost straight, so an offset that
    # shortens it needs a large elbow bend, which no 10-frame blend makes slowly: the swing keeps the reach)
    pytest.param(SAMPLE, "LEFT_ARM", 1, (120, 180), (10, 15), 3.0, id="sample-LEFT_ARM"),
    pytest.param(SHARED_BVH / "snu_trial001.bvh", "RIGHT_ARM", 1, (120, 180), (10, 15), 3.0, id="snu-RIGHT_ARM"),
    pytest.param(SHARED_BVH / "snu_trial001.bvh", "THORAX_RIGHT", 1, (120, 180), (10, 15), (0.0, -0.02, 0.01),
                 id="snu-THORAX_RIGHT"),
    pytest.param(SHARED_BVH / "cmu_cgspeed_01_01_delfem2.bvh", "THORAX", 1, (60, 120), (10, 15), (0.0, -0.02, 0.01),
                 id="cmu-THORAX"),
]


@pytest.mark.parametrize("path,chain,first,window,blends,offset", POP_CASES)
def test_no_pop_at_the_window_edges(path, chain, first, window, blends, offset) -> None:
    if not path.exists():
        pytest.skip(f"{path} not available")
    for lo, hi, step, ref in _pop_ratios(path, chain, first, window, blends, offset):
        print(f"{path.stem} {chain} blend {lo}-{hi}: {step:.3f} deg vs {ref:.3f} ({step / ref:.2f}x)")
        assert step <= 1.5 * ref, f"blend {lo}-{hi}: {step:.3f} deg per frame, 1.5 x {ref:.3f} allowed"


# ----------------------------------------------------------------------------- pins


#: (clip, chain, first frame). The arm alone (shoulder fixed) can hold the hand only where the body does not carry
#: the shoulder away from the pin beyond the arm's reach: those windows are picked where the shoulder comes closer.
PIN_CASES = [pytest.param(SAMPLE, "LEFT_ARM", 101, id="sample-LEFT_ARM"),
             pytest.param(SAMPLE, "THORAX", 200, id="sample-THORAX"),
             pytest.param(SHARED_BVH / "snu_trial001.bvh", "LEFT_ARM", 101, id="snu-LEFT_ARM")] + [
    pytest.param(SHARED_BVH / "snu_trial001.bvh", chain, 400, id=f"snu-{chain}")
    for chain in ("THORAX", "RIGHT_ARM", "THORAX_RIGHT")]


@pytest.mark.parametrize("path,chain,start", PIN_CASES)
def test_a_pin_holds_the_hand_still_while_the_body_moves(path, chain, start) -> None:
    """The demo's pin: the hand held for one second with 10-frame blends, pinned where it is on the first frame."""
    import bpy

    if not path.exists():
        pytest.skip(f"{path} not available")
    obj = _import(path, chain)
    scene = bpy.context.scene
    fps = int(round(scene.render.fps / scene.render.fps_base))
    end = start + fps
    scene.frame_set(start)
    edit = _add_edit(obj, None, frame_start=start, frame_end=end, blend_in=10, blend_out=10)
    assert edit.target.type == 'EMPTY' and edit.target.animation_data is None
    frames = np.arange(start + 10, end - 10 + 1)  # weight 1
    _p, _r, _b, base_before = _track(obj, frames)
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    report = last_report(obj)
    assert report["converged"] == report["frames"], report
    pos, _r, _b, base = _track(obj, frames)
    np.testing.assert_allclose(base, base_before, atol=1e-6 if chain in ("LEFT_ARM", "RIGHT_ARM") else 1.0)
    drift = np.linalg.norm(pos - pos[0], axis=1).max()
    on_pin = np.linalg.norm(pos - np.array(edit.target.matrix_world.translation), axis=1).max()
    body = np.linalg.norm(base_before - base_before[0], axis=1).max()
    print(f"{path.stem} {chain}: drift {drift * 1000:.4f} mm, on pin {on_pin * 1000:.4f} mm, body moves "
          f"{body * 1000:.1f} mm")
    tol = obj.mocap_ik.tolerance
    assert drift <= tol + KEY_SLACK_M and on_pin <= tol + KEY_SLACK_M
    assert body > 0.01, f"the body should move in this window ({body * 1000:.1f} mm)"


# ----------------------------------------------------------------------------- errors, restore, the list


def _state(obj) -> dict:
    import bpy

    adt = obj.animation_data
    return dict(count_data(), action=adt.action.name if adt and adt.action else None,
                actions=sorted(a.name for a in bpy.data.actions), report=last_report(obj),
                baked=obj.mocap_ik.baked_action, error="mocap_ik_error_mm" in obj.keys())


@pytest.mark.parametrize("break_it,match", [
    (lambda obj: obj.mocap_ik.edits.clear(), "has no edits"),
    (lambda obj: setattr(obj.mocap_ik.edits[0], "target", None), "has no target"),
    (lambda obj: setattr(obj.mocap_ik.edits[0], "frame_end", 100), "before it starts"),
    (lambda obj: setattr(obj.mocap_ik.edits[0], "blend_out", 50), "longer than the window"),
    (lambda obj: setattr(obj.mocap_ik.edits[0], "influence", 0.0), "nothing to bake"),
])
def test_bad_edits_are_clear_errors_and_change_nothing(break_it, match) -> None:
    import bpy

    obj = _import()
    bpy.context.scene.frame_set(150)
    _add_edit(obj, None, frame_start=150, frame_end=200, blend_in=10, blend_out=10)
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}  # a good bake first: a failed one must keep it
    break_it(obj)
    before = _state(obj)
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.mocap_ik.bake_edits()
    assert _state(obj) == before


def test_a_deleted_target_and_a_bad_new_window_are_errors() -> None:
    import bpy

    obj = _import()
    edit = _add_edit(obj, None, frame_start=10, frame_end=40)
    pin = edit.target
    bpy.data.objects.remove(pin)
    before = _state(obj)
    with pytest.raises(RuntimeError, match="no target|deleted"):
        bpy.ops.mocap_ik.bake_edits()
    assert _state(obj) == before
    n = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="before it starts"):
        bpy.ops.mocap_ik.add_edit(frame_start=50, frame_end=40)
    with pytest.raises(RuntimeError, match="longer than the window"):
        bpy.ops.mocap_ik.add_edit(frame_start=50, frame_end=60, blend_in=8, blend_out=8)
    assert len(bpy.data.objects) == n and len(obj.mocap_ik.edits) == 1  # no Empty, no edit


def test_defaults_restore_rebake_and_one_edit_bake_agree() -> None:
    """add_edit's defaults (one second from the current frame, 10-frame blends); a bake_edits of one edit with hard
    edges over a range gives bake's result on it; a second bake_edits starts from the original again; restore."""
    import bpy

    obj = _import(chain="THORAX")
    scene = bpy.context.scene
    frames = np.arange(1, 481)
    pos, rot, _b, _h = _track(obj, frames)
    cup = _keyed_target("cup", frames, pos + OFFSET, rot)
    scene.frame_set(100)
    edit = _add_edit(obj, cup)
    assert (edit.frame_start, edit.frame_end, edit.blend_in, edit.blend_out) == (100, 220, 10, 10)
    assert edit.name == "cup" and edit.target == cup and edit.influence == 1.0
    edit.blend_in = edit.blend_out = 0
    original = obj.animation_data.action
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    by_edits = _curves(obj, obj.animation_data.action)
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}  # again: from the original, the same result
    again = _curves(obj, obj.animation_data.action)
    assert again.keys() == by_edits.keys() and all(np.array_equal(again[k], v) for k, v in by_edits.items())
    assert len([a for a in bpy.data.actions if a.name.startswith(original.name + "_IK")]) == 1
    obj.mocap_ik.target = cup
    assert bpy.ops.mocap_ik.bake(frame_start=100, frame_end=220) == {'FINISHED'}
    by_bake = _curves(obj, obj.animation_data.action)
    rig = _rig(obj)
    for key, keys in by_bake.items():
        if any(f'"{b}"' in key[0] for b in rig.ik_bones):
            np.testing.assert_allclose(by_edits[key], keys, atol=1e-6, err_msg=str(key))
    assert bpy.ops.mocap_ik.restore_original() == {'FINISHED'}
    assert obj.animation_data.action == original and "mocap_ik_error_mm" not in obj.keys()


def test_list_operations_keep_keyed_influence_and_markers_in_step() -> None:
    import bpy

    obj = _import()
    scene = bpy.context.scene
    scene.frame_set(50)
    a = _add_edit(obj, None, frame_start=50, frame_end=100)
    scene.frame_set(300)
    _add_edit(obj, None, frame_start=300, frame_end=360, blend_in=5, blend_out=20)
    a.influence = 0.25
    obj.keyframe_insert(data_path="mocap_ik.edits[0].influence", frame=60)
    markers = sorted((m.name, m.frame) for m in scene.timeline_markers)
    assert markers == [("Pin 1 ]", 100), ("Pin 2 ]", 360), ("[ Pin 1", 50), ("[ Pin 2", 300)]
    obj.mocap_ik.active_edit = 0
    assert bpy.ops.mocap_ik.move_edit(direction='DOWN') == {'FINISHED'}
    assert [e.name for e in obj.mocap_ik.edits] == ["Pin 2", "Pin 1"] and obj.mocap_ik.active_edit == 1
    from addon.blender import animation

    action = obj.animation_data.action
    assert animation.find_fcurve(obj, action, "mocap_ik.edits[1].influence", 0) is not None
    assert animation.find_fcurve(obj, action, "mocap_ik.edits[0].influence", 0) is None
    obj.mocap_ik.edits[1].frame_end = 110
    assert ("Pin 1 ]", 110) in [(m.name, m.frame) for m in scene.timeline_markers]
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    report = last_report(obj)
    assert [e["influence"] for e in report["edits"]] == [1.0, "keyed"]
    # the keyed influence stays with the action that plays; removing its edit removes the curve
    baked = obj.animation_data.action
    assert animation.find_fcurve(obj, baked, "mocap_ik.edits[1].influence", 0) is not None
    assert bpy.ops.mocap_ik.jump_to_edit(index=1) == {'FINISHED'}
    assert scene.frame_current == 50 and (scene.frame_preview_start, scene.frame_preview_end) == (50, 110)
    obj.mocap_ik.active_edit = 1
    assert bpy.ops.mocap_ik.remove_edit() == {'FINISHED'}
    assert [e.name for e in obj.mocap_ik.edits] == ["Pin 2"]
    assert all(animation.find_fcurve(obj, act, "mocap_ik.edits[1].influence", 0) is None
               for act in (baked, obj.mocap_ik.original_action))
    assert sorted((m.name, m.frame) for m in scene.timeline_markers) == [("Pin 2 ]", 360), ("[ Pin 2", 300)]


def test_an_armature_saved_by_an_earlier_version_edits_and_bakes() -> None:
    """Files of earlier versions hold JSON strings under the settings' old names (``edit_markers``,
    ``report_json``, ``resolved_chain``): they are left alone, and the markers, the chain and the report work."""
    import bpy

    obj = _import()
    scene = bpy.context.scene
    old = {"edit_markers": '[["Scene", "[ gone", 5]]', "report_json": '{"frames": 3}', "resolved_chain": '{"key": []}'}
    for name, text in old.items():
        obj.mocap_ik[name] = text
    scene.frame_set(50)
    _add_edit(obj, None, frame_start=50, frame_end=100)
    assert sorted((m.name, m.frame) for m in scene.timeline_markers) == [("Pin 1 ]", 100), ("[ Pin 1", 50)]
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    report = last_report(obj)
    assert report["frames"] > 0 and [e["name"] for e in report["edits"]] == ["Pin 1"]
    assert {name: obj.mocap_ik[name] for name in old} == old


def test_the_panel_draws_with_edits() -> None:
    """The Edits sub-panel and its list are registered and poll with an armature (drawing needs a window)."""
    import bpy

    assert hasattr(bpy.types, "VIEW3D_PT_mocap_ik_edits") and hasattr(bpy.types, "MOCAP_IK_UL_edits")
    obj = _import()
    _add_edit(obj, None, frame_start=10, frame_end=40)
    assert bpy.types.VIEW3D_PT_mocap_ik_edits.poll(bpy.context)


# ----------------------------------------------------------------------------- the right arm in Blender


def test_right_chains_resolve_on_every_shared_file(shared_bvh) -> None:
    import bpy
    from test_core_right_chains import RIGHT_EXPECTED

    assert sorted(p.name for p in shared_bvh.glob("*.bvh")) == sorted(RIGHT_EXPECTED)
    for name, (thorax, clavicle, shoulder, elbow, wrist) in sorted(RIGHT_EXPECTED.items()):
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        obj = _import(shared_bvh / name, "RIGHT_ARM")
        rig = _rig(obj)
        assert (rig.kind, rig.ik_bones, rig.base) == ("RIGHT_ARM", (shoulder, elbow, wrist), clavicle), name
        obj.mocap_ik.chain = "THORAX_RIGHT"
        rig = _rig(obj)
        assert rig.ik_bones == (thorax, shoulder, elbow, wrist) and rig.path == (thorax, clavicle, shoulder, elbow,
                                                                                   wrist), name
        assert rig.roles == ("Thorax", "Clavicle (fixed)", "Shoulder", "Elbow", "Wrist")
        assert not obj.mocap_ik.chain_error and [r.bone for r in obj.mocap_ik.chain_bones] == list(rig.path)


def test_removing_an_edit_removes_the_pin_it_made_and_keeps_a_picked_target() -> None:
    """Remove Edit used to leave its pin Empty (``<armature>_pin_N``) behind: a few tries left stray Empties. The pin
    an edit made goes with it; an object the user picked, or a pin another edit also uses, stays."""
    import bpy

    obj = _import()
    scene = bpy.context.scene
    scene.frame_set(100)
    before = set(bpy.data.objects.keys())
    pin = _add_edit(obj, frame_start=90, frame_end=130).target
    assert pin.name not in before and obj.mocap_ik.edits[0].made_pin
    assert bpy.ops.mocap_ik.remove_edit() == {'FINISHED'}
    assert set(bpy.data.objects.keys()) == before
    picked = bpy.data.objects.new("picked", None)
    scene.collection.objects.link(picked)
    assert not _add_edit(obj, picked, frame_start=140, frame_end=170).made_pin
    assert bpy.ops.mocap_ik.remove_edit() == {'FINISHED'}
    assert "picked" in bpy.data.objects
    pin = _add_edit(obj, frame_start=90, frame_end=130).target
    _add_edit(obj, pin, frame_start=10, frame_end=40)  # a second edit onto the first one's pin
    assert bpy.ops.mocap_ik.remove_edit(index=0) == {'FINISHED'}
    assert pin.name in bpy.data.objects and obj.mocap_ik.edits[0].target == pin
