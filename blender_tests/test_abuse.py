# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators under abuse (issue 6): bad files, odd ranges, injected failures, live follow, two rigs, manifest.

Every test asserts on data: ``bpy.data`` counts, the assigned action, and every key of every F-curve.
Undo/redo needs a window and lives in test_undo_windowed.py.
"""

from __future__ import annotations

import ast
import random
import re
import sys

import numpy as np
import pytest
from conftest import ROOT, requires_bpy
from helpers import count_data, last_report
from test_bake import ERROR_PROPERTY, SAMPLE, _assert_same_state, _curves, _hand_track, _setup, _state, _target_track
from test_import import MALFORMED

pytestmark = requires_bpy

LINE = re.compile(r"\bline \d+")


# --- 1. import of many bad files ---------------------------------------------------------------------------------

def _mutations() -> list[tuple[str, bytes]]:
    """Deterministic mutations of the sample clips: truncation, a token made "nan" or "x", braces removed.

    Half of the positions fall in the hierarchy (small), half in the motion section (most of the file).
    """
    rng = random.Random(20261212)
    out: list[tuple[str, bytes]] = []
    for path in sorted((ROOT / "sample_bvh").glob("*.bvh")):
        text = path.read_text()
        motion = text.index("MOTION")
        tokens = [m.span() for m in re.finditer(r"\S+", text)]
        head = [t for t in tokens if t[1] <= motion]
        tail = [t for t in tokens if t[0] > motion]
        braces = [m.start() for m in re.finditer(r"[{}]", text)]
        stem = path.stem.split("_")[0]

        for k in range(6):
            cut = rng.randrange(motion) if k % 2 == 0 else rng.randrange(motion, len(text))
            out.append((f"{stem}-truncate-{cut}", text[:cut].encode()))
        for word in ("nan", "x"):
            for k in range(4):
                spans = head if k % 2 == 0 else tail
                a, b = spans[rng.randrange(len(spans))]
                out.append((f"{stem}-{word}-at-{a}", (text[:a] + word + text[b:]).encode()))
        for _ in range(3):
            at = braces[rng.randrange(len(braces))]
            out.append((f"{stem}-drop-brace-{at}", (text[:at] + text[at + 1:]).encode()))
        out.append((f"{stem}-no-braces", re.sub(r"[{}]", "", text).encode()))
        # Mutations that may still be valid: a joint named "nan" or "x", a cut at the end of a motion row.
        names = [m.span(1) for m in re.finditer(r"JOINT (\S+)", text)]
        for word in ("nan", "x"):
            a, b = names[rng.randrange(len(names))]
            out.append((f"{stem}-joint-named-{word}", (text[:a] + word + text[b:]).encode()))
        rows = [m.end() for m in re.finditer(r"\n", text) if m.start() > motion]
        cut = rows[rng.randrange(len(rows) // 2, len(rows) - 1)]
        out.append((f"{stem}-truncate-row-{cut}", text[:cut].encode()))
    return out


BAD_FILES = [(f"table-{case}", text.encode("utf-8")) for case, text in MALFORMED] + _mutations()


@pytest.mark.parametrize("data", [d for _, d in BAD_FILES], ids=[c for c, _ in BAD_FILES])
def test_bad_file_imports_cleanly_or_names_a_line_and_changes_nothing(tmp_path, data):
    import bpy

    path = tmp_path / "bad.bvh"
    path.write_bytes(data)
    before = count_data()
    names = sorted(o.name for o in bpy.data.objects)
    try:
        result = bpy.ops.mocap_ik.import_bvh(filepath=str(path))
    except RuntimeError as err:
        message = str(err)
        assert "Traceback" not in message, f"not one of our errors:\n{message}"
        assert LINE.search(message), f"the error does not name a line: {message}"
        assert count_data() == before, "a failed import changed bpy.data"
        assert sorted(o.name for o in bpy.data.objects) == names
        return
    assert result == {'FINISHED'}
    obj = bpy.context.view_layer.objects.active
    assert obj is not None and obj.type == 'ARMATURE' and len(obj.data.bones) > 0
    after = count_data()
    assert (after["objects"], after["armatures"]) == (before["objects"] + 1, before["armatures"] + 1)


def test_mutation_table_is_big_and_deterministic():
    assert len(_mutations()) >= 36
    assert _mutations() == _mutations()


# --- 2. odd bakes -----------------------------------------------------------------------------------------------

def test_bake_in_edit_mode_is_refused_and_changes_nothing():
    import bpy

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    bpy.ops.object.mode_set(mode='EDIT')
    before = _state(obj)
    for op in (bpy.ops.mocap_ik.bake, bpy.ops.mocap_ik.solve_frame, bpy.ops.mocap_ik.add_target):
        assert not op.poll(), op
        with pytest.raises(RuntimeError, match="poll"):
            op()
    assert obj.mode == 'EDIT'
    _assert_same_state(obj, before)
    bpy.ops.object.mode_set(mode='OBJECT')


def test_bake_without_any_animation_makes_an_action_and_restore_gives_none_back():
    import bpy

    from addon.blender.rig import resolve_chain

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
    obj = bpy.context.object
    imported = obj.animation_data.action
    obj.animation_data_clear()
    bpy.data.actions.remove(imported)
    assert obj.animation_data is None and len(bpy.data.actions) == 0
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    target = obj.mocap_ik.target
    target.location.z += 0.03  # a static target 3 cm above the rest hand
    before = count_data()
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=20) == {'FINISHED'}
    baked = obj.animation_data.action
    assert baked is not None and baked.name == f"{obj.name}_IK"
    assert obj.mocap_ik.baked_action == baked and obj.mocap_ik.original_action is None
    assert count_data()["actions"] == before["actions"] + 1
    hand = resolve_chain(obj).hand
    curves = _curves(obj, baked)
    assert all(len(k) == 20 for k in curves.values()), {k: len(v) for k, v in curves.items()}
    pos, _rot = _hand_track(obj, hand, range(1, 21))
    err = np.linalg.norm(pos - np.array(target.matrix_world.translation), axis=1) * 1000.0
    assert err.max() < 0.1, f"hand {err.max():.4f} mm from the target"
    assert bpy.ops.mocap_ik.restore_original() == {'FINISHED'}
    assert obj.animation_data.action is None, "restore must bring back 'no action'"
    assert count_data() == before
    assert ERROR_PROPERTY not in obj.keys()


def test_bake_one_frame():
    import bpy

    from addon.blender.rig import resolve_chain

    obj, target, _frames, hand = _setup("THORAX", True)
    original = obj.animation_data.action
    assert bpy.ops.mocap_ik.bake(frame_start=100, frame_end=100) == {'FINISHED'}
    report = last_report(obj)
    assert report["frames"] == 1 and report["worst_frame"] == 100
    baked = obj.animation_data.action
    assert baked != original
    curves = _curves(obj, baked)
    rig = resolve_chain(obj)
    ik = [k for k in curves if k[0] == f'["{ERROR_PROPERTY}"]' or any(f'"{b}"].rotation' in k[0] for b in rig.ik_bones)]
    assert len(ik) >= 1 + 4 * 3
    before = _curves(obj, original)
    for key in ik:
        if key[0] == f'["{ERROR_PROPERTY}"]':  # the error curve covers the baked range only
            np.testing.assert_array_equal(curves[key][:, 0], [100.0], err_msg=str(key))
            continue
        # One frame baked: the other frames keep the original keys.
        np.testing.assert_array_equal(curves[key][:, 0], before[key][:, 0], err_msg=str(key))
        others = curves[key][:, 0] != 100.0
        np.testing.assert_array_equal(curves[key][others], before[key][others], err_msg=str(key))
    pos, _rot = _hand_track(obj, hand, [100])
    tpos, _trot = _target_track(target, [100])
    off = report["not_converged_frames"] + report["unreachable_frames"]
    assert np.linalg.norm(pos - tpos) * 1000.0 < 0.1 or off == [100]


def test_bake_long_range_completes_and_holds_the_last_pose():
    import bpy

    from addon.blender.rig import resolve_chain

    n = 30000
    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    bpy.context.scene.frame_end = n  # the armature's and the target's keys hold their last value
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    report = last_report(obj)
    assert report["frames"] == n
    curves = _curves(obj, obj.animation_data.action)
    rig = resolve_chain(obj)
    ik = [k for k in curves if any(f'"{b}"].rotation' in k[0] for b in rig.ik_bones)]
    assert len(ik) >= 9
    for key in ik:
        keys = curves[key]
        assert len(keys) == n, key
        np.testing.assert_array_equal(keys[:, 0], np.arange(1, n + 1))
        # frames 481..n all see the same inputs: the whole-clip solve couples each to its neighbours and settles
        # them within its settle tolerance (1e-4 rad); measured 2e-6 to 1.6e-5
        held = keys[480:, 1]
        assert np.ptp(held) <= 1e-4, f"{key}: the held pose drifts by {np.ptp(held)}"


def test_chunking_gives_the_same_keys_and_no_seam(monkeypatch):
    import bpy

    from addon.blender import solve

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    bpy.context.scene.frame_end = 9000
    results = {}
    for chunk in (solve.CHUNK_FRAMES, 4096):
        monkeypatch.setattr(solve, "CHUNK_FRAMES", chunk)
        assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=9000) == {'FINISHED'}
        results[chunk] = _curves(obj, obj.animation_data.action)
    one, many = results.values()
    assert one.keys() == many.keys()
    # the same keys to 1e-5 rad: a chunk starts from the previous chunk's last frame, and the whole-clip solve
    # settles the frames next to that seam within its settle tolerance of where the whole clip puts them (3e-6)
    for key in one:
        np.testing.assert_allclose(one[key], many[key], rtol=0, atol=1e-5, err_msg=str(key))
    # Chunk boundaries inside the moving part of the clip: each chunk continues from the previous chunk's
    # last solved frame, so the keys stay near one chunk's over the same range, and no boundary adds a jump
    # (a seam wave that crosses a boundary restarts its merge there: within 0.01 rad).
    bakes = {}
    for chunk in (100000, 128):
        monkeypatch.setattr(solve, "CHUNK_FRAMES", chunk)
        assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=480) == {'FINISHED'}
        bakes[chunk] = _curves(obj, obj.animation_data.action)
    whole, chunked = bakes.values()
    assert whole.keys() == chunked.keys()
    for key in whole:
        np.testing.assert_array_equal(chunked[key][:, 0], whole[key][:, 0], err_msg=str(key))
        if "rotation" in key[0]:
            np.testing.assert_allclose(chunked[key][:, 1], whole[key][:, 1], rtol=0, atol=1e-2, err_msg=str(key))
            step = np.abs(np.diff(chunked[key][:, 1]))
            at_seams = step[[127, 255, 383]]  # frames 128|129, 256|257, 384|385 (the first key is frame 1)
            assert at_seams.max() <= 1.5 * np.abs(np.diff(whole[key][:, 1])).max() + 1e-6, key


# --- 3. an exception in the middle of a bake ----------------------------------------------------------------------

class Injected(RuntimeError):
    """The failure the tests inject."""


def _inject(monkeypatch, point: str, obj, target) -> None:
    """Make the next bake fail at ``point``, after part of the work at that point was done."""
    from addon.blender import animation, sampling, solve

    if point == "sampling_keys":  # the key-evaluation path: fail on the second chunk's sampling
        monkeypatch.setattr(solve, "CHUNK_FRAMES", 100)
        real = sampling.pose_basis_matrices
        calls = [0]

        def pose_basis(*args, **kwargs):
            calls[0] += 1
            if calls[0] > 2:  # ensure_hinge_axes and the first chunk went through
                raise Injected("injected failure inside sampling")
            return real(*args, **kwargs)

        monkeypatch.setattr(sampling, "pose_basis_matrices", pose_basis)
    elif point == "sampling_frame_set":  # the frame_set loop: fail on frame 40 of the loop
        target.constraints.new('COPY_SCALE')
        real_scene = sampling.sample_scene

        def stop(i: int) -> None:
            if i >= 256:
                raise Injected("injected failure inside the frame_set loop")

        def sample_scene(*args, **kwargs):
            kwargs["progress"] = stop
            return real_scene(*args, **kwargs)

        monkeypatch.setattr(sampling, "sample_scene", sample_scene)
    elif point == "solve_sequence":  # the solver, on the second chunk
        monkeypatch.setattr(solve, "CHUNK_FRAMES", 100)
        real_solve = solve.solve_sequence
        calls = [0]

        def solve_sequence(*args, **kwargs):
            calls[0] += 1
            if calls[0] > 1:
                raise Injected("injected failure inside solve_sequence")
            return real_solve(*args, **kwargs)

        monkeypatch.setattr(solve, "solve_sequence", solve_sequence)
    elif point == "write_curves":  # after 5 curves of the new action were written
        real_new = animation._CurveFactory.new
        made = [0]

        def new(self, *args, **kwargs):
            made[0] += 1
            if made[0] > 5:
                raise Injected("injected failure inside write_curves")
            return real_new(self, *args, **kwargs)

        monkeypatch.setattr(animation._CurveFactory, "new", new)
    else:
        raise AssertionError(point)


POINTS = ("sampling_keys", "sampling_frame_set", "solve_sequence", "write_curves")


@pytest.mark.parametrize("previous_bake", [False, True], ids=["first_bake", "rebake"])
@pytest.mark.parametrize("point", POINTS)
def test_failure_in_the_middle_of_a_bake_loses_nothing(monkeypatch, point, previous_bake):
    import bpy

    obj, target, _frames, _hand = _setup("THORAX", True)
    scene = bpy.context.scene
    if previous_bake:
        assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=300) == {'FINISHED'}
        assert obj.mocap_ik.baked_action == obj.animation_data.action
    scene.frame_set(77)
    before = _state(obj)
    _inject(monkeypatch, point, obj, target)
    with pytest.raises(RuntimeError, match="injected failure"):
        bpy.ops.mocap_ik.bake(frame_start=1, frame_end=400)
    _assert_same_state(obj, before)
    if previous_bake:
        assert obj.animation_data.action == obj.mocap_ik.baked_action, "the previous bake must stay assigned"
    else:
        assert obj.mocap_ik.baked_action is None and ERROR_PROPERTY not in obj.keys()
    monkeypatch.undo()  # and the next bake works
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=50) == {'FINISHED'}


def test_keyboard_interrupt_while_writing_keys_loses_nothing(monkeypatch):
    """Ctrl+C in the console during a long bake is a BaseException, not an Exception: still atomic."""
    import bpy

    from addon.blender import animation, solve

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=100) == {'FINISHED'}
    before = _state(obj)
    real_new = animation._CurveFactory.new
    made = [0]

    def new(self, *args, **kwargs):
        made[0] += 1
        if made[0] > 3:
            raise KeyboardInterrupt
        return real_new(self, *args, **kwargs)

    monkeypatch.setattr(animation._CurveFactory, "new", new)
    with pytest.raises(KeyboardInterrupt):
        solve.bake(bpy.context.scene, obj, 1, 200)
    assert made[0] == 4
    _assert_same_state(obj, before)


# --- 4. only our error types become reports -----------------------------------------------------------------------

def test_a_bug_inside_the_bake_shows_its_traceback(monkeypatch):
    import bpy

    from addon.blender import solve

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    before = _state(obj)

    def broken(*_args, **_kwargs):
        raise ValueError("a bug, not a user error")

    monkeypatch.setattr(solve, "solve_sequence", broken)
    with pytest.raises(RuntimeError) as info:
        bpy.ops.mocap_ik.bake(frame_start=1, frame_end=20)
    message = str(info.value)
    assert "Traceback" in message and "ValueError" in message, message
    with pytest.raises(RuntimeError, match="Traceback.*ValueError|ValueError"):
        bpy.ops.mocap_ik.solve_frame()
    _assert_same_state(obj, before)


def test_our_error_inside_the_bake_is_a_clean_report(monkeypatch):
    import bpy

    from addon.blender import solve
    from addon.core.errors import SolverError

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    before = _state(obj)

    def refuses(*_args, **_kwargs):
        raise SolverError("injected solver error")

    monkeypatch.setattr(solve, "solve_sequence", refuses)
    with pytest.raises(RuntimeError) as info:
        bpy.ops.mocap_ik.bake(frame_start=1, frame_end=20)
    message = str(info.value)
    assert message.startswith("Error: injected solver error"), message
    assert "Traceback" not in message, message
    _assert_same_state(obj, before)


def test_a_bug_inside_the_import_shows_its_traceback(monkeypatch):
    import bpy

    from addon.blender import importer

    def broken(*_args, **_kwargs):
        raise ValueError("a bug in the importer")

    monkeypatch.setattr(importer, "import_bvh_data", broken)
    before = count_data()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE))
    assert "Traceback" in str(info.value) and "ValueError" in str(info.value), str(info.value)
    assert count_data() == before


def _broad_handlers(tree: ast.AST) -> list[int]:
    """Lines of handlers that catch everything (bare, Exception, BaseException) without re-raising."""
    bad = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.ExceptHandler):
            continue
        names = [n.id for n in ast.walk(node.type) if isinstance(n, ast.Name)] if node.type else ["<bare>"]
        broad = {"<bare>", "Exception", "BaseException"} & set(names)
        reraises = isinstance(node.body[-1], ast.Raise) and node.body[-1].exc is None
        if broad and not reraises:
            bad.append(node.lineno)
    return bad


def test_no_catch_all_handler_in_the_addon():
    found = {}
    for path in sorted((ROOT / "addon").rglob("*.py")):
        lines = _broad_handlers(ast.parse(path.read_text()))
        if lines:
            found[str(path.relative_to(ROOT))] = lines
    assert not found, f"catch-all handlers that swallow errors: {found}"
    assert _broad_handlers(ast.parse("try:\n    pass\nexcept Exception:\n    pass\n")) == [3]  # the check works


# --- 5. live follow under abuse -----------------------------------------------------------------------------------

def _pose(obj) -> np.ndarray:
    return np.array([np.array(pb.matrix_basis) for pb in obj.pose.bones])


def test_live_follow_on_while_the_file_is_reopened(tmp_path):
    import bpy

    from addon import live

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    obj.mocap_ik.use_live = True
    assert live.handlers_installed()
    path = tmp_path / "live.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert not live.handlers_installed(), "opening a file must not keep our handlers"
    bpy.context.scene.frame_set(30)  # no exception, nothing stale runs
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert not live.handlers_installed()


def test_live_follow_on_while_the_addon_is_unregistered(addon_registered):
    import bpy

    from addon import live

    obj, target, _frames, hand = _setup("THORAX", True)
    obj.mocap_ik.use_live = True
    assert live.handlers_installed()
    try:
        addon_registered.unregister()
        assert not live.handlers_installed(), "unregister left a live-follow handler"
        assert not hasattr(bpy.types.Object, "mocap_ik")
        target.location.x += 0.01
        bpy.context.view_layer.update()
        bpy.context.scene.frame_set(20)
    finally:
        addon_registered.register()
    assert not live.handlers_installed(), "re-registering must not install handlers by itself"
    obj.mocap_ik.use_live = False
    obj.mocap_ik.use_live = True  # and toggling works again
    assert live.handlers_installed()
    bpy.context.scene.frame_set(150)
    target.location.x += 0.02
    bpy.context.view_layer.update()
    tail = np.array(obj.matrix_world @ obj.pose.bones[hand].tail)
    np.testing.assert_allclose(tail, np.array(target.matrix_world.translation), atol=1e-4)
    obj.mocap_ik.use_live = False
    assert not live.handlers_installed()


def test_live_follow_on_while_the_armature_is_deleted():
    import bpy

    from addon import live

    obj, target, _frames, _hand = _setup("LEFT_ARM", False)
    obj.mocap_ik.use_live = True
    scene = bpy.context.scene
    before = {a.name: a for a in bpy.data.actions}
    bpy.data.objects.remove(obj)
    target.location.x += 0.01
    bpy.context.view_layer.update()
    scene.frame_set(33)
    live._on_update(scene, None)  # called directly so an exception would reach the test
    assert set(a.name for a in bpy.data.actions) == set(before)
    assert target.name in bpy.data.objects
    live.sync_handlers()
    assert not live.handlers_installed(), "no live armature left: sync must drop the handlers"


def test_live_follow_target_deleted_does_not_raise():
    import bpy

    from addon import live

    obj, target, _frames, _hand = _setup("LEFT_ARM", False)
    obj.mocap_ik.use_live = True
    pose = _pose(obj)
    bpy.data.objects.remove(target)
    bpy.context.scene.frame_set(bpy.context.scene.frame_current)
    live._on_update(bpy.context.scene, None)
    assert obj.mocap_ik.target is None
    np.testing.assert_array_equal(_pose(obj), pose)
    obj.mocap_ik.use_live = False


def _two_rigs():
    import bpy

    a, ta, frames, hand_a = _setup("LEFT_ARM", False)
    b, tb, _frames, hand_b = _setup("THORAX", True)
    assert a != b and ta != tb and a.animation_data.action != b.animation_data.action
    bpy.context.view_layer.objects.active = a
    return (a, ta, hand_a), (b, tb, hand_b), frames


def test_two_armatures_each_bake_their_own_chain():
    import bpy

    (a, ta, hand_a), (b, tb, hand_b), _frames = _two_rigs()
    frames = np.arange(1, 121)
    layer = bpy.context.view_layer
    for obj, other in ((a, b), (b, a)):
        layer.objects.active = obj
        before = _state(other)
        assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=120) == {'FINISHED'}
        after = _state(other)
        for key in ("assigned", "slot", "original_action", "baked_action", "error_property", "report"):
            assert after[key] == before[key], f"{other.name} {key}: {before[key]!r} -> {after[key]!r}"
        for name, curves in before["keys"].items():  # every action that existed: keys untouched
            for key, keys in curves.items():
                np.testing.assert_array_equal(after["keys"][name][key], keys, err_msg=f"{name} {key}")
    for obj, target, hand in ((a, ta, hand_a), (b, tb, hand_b)):
        report = last_report(obj)
        assert report["chain"] == ("LEFT_ARM" if obj == a else "THORAX")
        ok = ~np.isin(frames, report["not_converged_frames"] + report["unreachable_frames"])
        assert ok.mean() > 0.5, report
        pos, _rot = _hand_track(obj, hand, frames)
        tpos, _trot = _target_track(target, frames)
        err = np.linalg.norm(pos - tpos, axis=1)[ok] * 1000.0
        assert err.max() < 0.1, f"{obj.name}: {err.max():.4f} mm from its own target"
    assert a.mocap_ik.baked_action != b.mocap_ik.baked_action
    assert a.mocap_ik.original_action != b.mocap_ik.original_action


def test_bake_of_an_armature_sharing_its_action_leaves_the_other_alone():
    import bpy

    obj, _target, _frames, _hand = _setup("LEFT_ARM", False)
    twin = obj.copy()  # a second character driven by the same action (a linked duplicate)
    bpy.context.scene.collection.objects.link(twin)
    shared = obj.animation_data.action
    assert twin.animation_data.action == shared
    before = _state(twin)
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=60) == {'FINISHED'}
    assert obj.animation_data.action != shared and twin.animation_data.action == shared
    after = _state(twin)
    for key, keys in before["keys"][shared.name].items():
        np.testing.assert_array_equal(after["keys"][shared.name][key], keys, err_msg=str(key))


def test_two_armatures_live_follow_moves_only_the_owner():
    import bpy

    from addon import live

    (a, ta, hand_a), (b, tb, hand_b), _frames = _two_rigs()
    scene = bpy.context.scene
    scene.frame_set(60)  # a frame both chains can reach
    a.mocap_ik.use_live = True
    b.mocap_ik.use_live = True
    assert live.handlers_installed()
    bpy.context.view_layer.update()
    for mover, target, hand, still in ((a, ta, hand_a, b), (b, tb, hand_b, a)):
        still_pose = _pose(still)
        target.location.x += 0.02
        bpy.context.view_layer.update()
        tail = np.array(mover.matrix_world @ mover.pose.bones[hand].tail)
        np.testing.assert_allclose(tail, np.array(target.matrix_world.translation), atol=1e-4,
                                   err_msg=f"{mover.name} did not follow its target")
        np.testing.assert_array_equal(_pose(still), still_pose, err_msg=f"{still.name} moved with the other target")
    a.mocap_ik.use_live = False
    assert live.handlers_installed(), "the other armature is still live"
    b.mocap_ik.use_live = False
    assert not live.handlers_installed()



def test_live_follow_holds_the_hand_when_the_pose_is_replaced_on_the_same_frame():
    """Whatever puts the chain's keyed pose back after live follow solved it (Blender evaluating the animation again
    after a frame change made from a script's timer; a script resetting the bones), the next update of the scene
    solves again: the hand goes back on the target without the target moving, once (no solve loop)."""
    import bpy

    from addon import live
    from addon.blender import solve

    obj, target, _frames, hand = _setup("LEFT_ARM", False)
    scene = bpy.context.scene
    scene.frame_set(60)
    keyed = _pose(obj)
    obj.mocap_ik.use_live = True
    target.location.x += 0.02
    bpy.context.view_layer.update()

    def off() -> float:
        return float(np.linalg.norm(np.array(obj.matrix_world @ obj.pose.bones[hand].tail)
                                    - np.array(target.matrix_world.translation)))

    assert off() < 1e-4
    for pb, basis in zip(obj.pose.bones, keyed):  # the keys' pose back, as an evaluation of the animation puts it
        pb.matrix_basis = basis.tolist()
    bpy.context.view_layer.update()
    assert off() < 1e-4, f"the hand stayed {off() * 1000:.1f} mm off its target"
    calls = []
    real = solve.solve_frame

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    solve.solve_frame = counting
    try:
        for _ in range(3):
            bpy.context.view_layer.update()
            scene.update_tag()
        assert not calls, "an update with the hand on its target solved again"
    finally:
        solve.solve_frame = real
        obj.mocap_ik.use_live = False
    assert not live.handlers_installed()


# --- 6. extension manifest ----------------------------------------------------------------------------------------

def test_manifest_declares_only_file_access_with_a_reason():
    if sys.version_info < (3, 11):
        pytest.skip("tomllib needs Python 3.11")
    import tomllib

    manifest = tomllib.loads((ROOT / "addon" / "blender_manifest.toml").read_text())
    permissions = manifest.get("permissions")
    assert isinstance(permissions, dict) and set(permissions) == {"files"}, permissions
    reason = permissions["files"]
    assert isinstance(reason, str) and len(reason.split()) >= 3 and "BVH" in reason, reason
    assert not reason.endswith("."), "Blender's manifest check rejects a reason ending in a period"
    # What the code uses matches: no network, clipboard, camera or microphone access anywhere in the add-on.
    used = {"network": r"\b(socket|urllib|http\.client|requests)\b", "clipboard": r"\bclipboard\b",
            "camera|microphone": r"\b(cv2|sounddevice|pyaudio)\b"}
    for path in (ROOT / "addon").rglob("*.py"):
        text = path.read_text()
        for what, pattern in used.items():
            assert not re.search(pattern, text), f"{path.name} looks like it uses {what}"

