# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH export through the public operator: exact round trips, edited channels, generic rigs, bad paths."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, requires_bpy, shared_bvh_files
from helpers import blender_import_bvh

pytestmark = requires_bpy

SAMPLES = sorted((ROOT / "sample_bvh").glob("*.bvh"))
SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"
# Files whose non-root joints have no position channels: Blender's importer reads non-root
# position channels differently from ours (as armature-space positions), so those are left out.
ROOT_ONLY_POSITIONS = ("snu_trial001.bvh", "pymo_av8walk.bvh", "mocapbank_bvhpython.bvh", "cmu_max_131_01_bvh11.bvh",
                       "biovision_example1_bvhio.bvh")


def _hierarchy(text: str) -> str:
    from addon.core.bvh_export import split_source

    layout = split_source(text)
    assert layout is not None
    return layout.hierarchy


def _import(path: Path, **kwargs):
    import bpy

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path), **kwargs) == {'FINISHED'}
    return bpy.context.object


def _export(path: Path, **kwargs) -> set[str]:
    import bpy

    return bpy.ops.mocap_ik.export_bvh(filepath=str(path), **kwargs)


def _world_heads(obj, frames) -> np.ndarray:
    """(F, B, 3) world head positions of every bone (in bone order) via frame_set."""
    import bpy

    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(int(f))
        mw = obj.matrix_world
        out.append([np.array(mw @ pb.head) for pb in obj.pose.bones])
    return np.array(out)


def _read_text(path: Path) -> str:
    data = path.read_bytes()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")


@pytest.mark.parametrize("path", shared_bvh_files() + SAMPLES, ids=lambda p: p.name)
def test_unedited_export_is_exact(path, tmp_path):
    """Import and export, nothing edited: the same hierarchy text and the same float64 numbers."""
    from addon.core.bvh import load_bvh

    _import(path)
    out = tmp_path / "out.bvh"
    assert _export(out) == {'FINISHED'}
    source, exported = load_bvh(path), load_bvh(out)
    assert _hierarchy(_read_text(out)) == _hierarchy(_read_text(path))
    assert exported.skeleton.names == source.skeleton.names
    assert exported.motion.frame_time == source.motion.frame_time
    assert exported.motion.values.shape == source.motion.values.shape
    assert np.array_equal(exported.motion.values, source.motion.values), path.name
    assert not exported.warnings  # e.g. the Frames: count now matches the rows
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]  # no temporary file left


ODD = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0416667
0 90 0 0 0 0 10 0 0.1
0 90 0 0 0 0 20 0 1e-3
"""


def test_a_layout_we_cannot_copy_still_exports_the_exact_values(tmp_path):
    """Old Mac line endings (CR only): the hierarchy is written anew, the values and frame time are still exact."""
    from addon.core.bvh import load_bvh

    path = tmp_path / "odd.bvh"
    path.write_bytes(ODD.replace("\n", "\r").encode())
    _import(path)
    out = tmp_path / "out.bvh"
    assert _export(out) == {'FINISHED'}
    source, exported = load_bvh(path), load_bvh(out)
    assert exported.motion.frame_time == source.motion.frame_time == 0.0416667
    assert np.array_equal(exported.motion.values, source.motion.values)
    assert exported.skeleton.names == source.skeleton.names


def test_quaternion_import_round_trips_exactly(tmp_path):
    from addon.core.bvh import load_bvh

    _import(SAMPLE, rotation_mode='QUATERNION')
    out = tmp_path / "out.bvh"
    assert _export(out) == {'FINISHED'}
    assert np.array_equal(load_bvh(out).motion.values, load_bvh(SAMPLE).motion.values)


def test_renamed_bones_give_a_generic_export(tmp_path):
    from addon.core.bvh import load_bvh

    obj = _import(SAMPLE)
    obj.data.bones["lhand"].name = "hand_L"
    obj.location = (0.5, -0.2, 0.1)  # the object's transform is part of the generic export's world space
    out = tmp_path / "out.bvh"
    assert _export(out) == {'FINISHED'}
    exported = load_bvh(out)
    assert "hand_L" in exported.skeleton.names and "lhand" not in exported.skeleton.names
    assert exported.motion.frame_count == 480
    frames = np.arange(1, 481, 60)
    want = _world_heads(obj, frames)
    again = _import(out, scale=1.0)
    order = [again.pose.bones.find(pb.name) for pb in obj.pose.bones]
    np.testing.assert_allclose(_world_heads(again, frames)[:, order], want, atol=1e-5)


def test_an_armature_from_blenders_importer_exports_its_channel_orders_as_blenders_exporter_does(tmp_path):
    """Blender's importer names each bone's Euler mode after the file's channels as they are (a ZXY joint gets
    mode 'ZXY'), and its exporter writes the mode's letters back: the generic export of such an armature keeps the
    file's channel orders (it wrote them reversed: YXZ became ZXY)."""
    import bpy

    from addon.core.bvh import load_bvh

    clip = tmp_path / "orders.bvh"
    clip.write_text("HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation "
                    "Xrotation Yrotation\n\tJOINT Chest\n\t{\n\t\tOFFSET 0 10 0\n\t\tCHANNELS 3 Yrotation Xrotation "
                    "Zrotation\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 5 0\n\t\t}\n\t}\n}\nMOTION\nFrames: 2\n"
                    "Frame Time: 0.04\n0 90 0 10 20 30 5 15 25\n0 91 0 11 21 31 6 16 26\n")
    source = load_bvh(clip)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert blender_import_bvh(filepath=str(clip)) == {'FINISHED'}
    assert bpy.context.object.type == 'ARMATURE' and not bpy.context.object.mocap_ik.last_import.done
    out = tmp_path / "out.bvh"
    assert _export(out) == {'FINISHED'}
    exported = load_bvh(out)
    orders = {j.name: j.rotation_order for j in source.skeleton.joints}
    got = {j.name: j.rotation_order for j in exported.skeleton.joints if j.name in orders}
    assert got == {name: orders[name] for name in got} and len(got) == len(orders), (got, orders)


def test_frame_range_selects_rows(tmp_path):
    from addon.core.bvh import load_bvh

    _import(SAMPLE)
    out = tmp_path / "part.bvh"
    assert _export(out, frame_start=10, frame_end=19) == {'FINISHED'}
    values = load_bvh(SAMPLE).motion.values
    part = load_bvh(out).motion.values
    assert part.shape == (10, values.shape[1])
    assert np.array_equal(part, values[9:19])  # scene frame 1 is the first row
    with pytest.raises(RuntimeError, match="no frames"):
        _export(tmp_path / "none.bvh", frame_start=5000, frame_end=5010)
    assert not (tmp_path / "none.bvh").exists()


@pytest.mark.parametrize("how", ["deleted", "changed"])
def test_missing_or_changed_source_writes_from_keys(how, tmp_path):
    """Without the unchanged source: the imported hierarchy, every channel from the keys (float32)."""
    from addon.core.bvh import load_bvh
    from addon.core.transforms import euler_to_matrix, rotation_angle

    copy = tmp_path / "clip.bvh"
    shutil.copyfile(SAMPLE, copy)
    _import(copy)
    if how == "deleted":
        copy.unlink()
    else:
        copy.write_text(SAMPLE.read_text() + "\n")
    out = tmp_path / "out.bvh"
    assert _export(out) == {'FINISHED'}
    source, exported = load_bvh(SAMPLE), load_bvh(out)
    assert _hierarchy(out.read_text()) == _hierarchy(SAMPLE.read_text())
    a, b = source.motion.values, exported.motion.values
    assert a.shape == b.shape
    assert not np.array_equal(a, b)  # from the keys: float32, not the source's numbers
    sk = source.skeleton
    for i, joint in enumerate(sk.joints):
        order = joint.rotation_order
        cols = [sk.channel_column(i, f"{c}rotation") for c in order]
        angle = rotation_angle(euler_to_matrix(np.radians(a[:, cols]), order),
                               euler_to_matrix(np.radians(b[:, cols]), order))
        assert np.degrees(angle).max() < 1e-3, joint.name
        assert np.abs(b[:, cols] - a[:, cols]).max() < 1e-2, f"{joint.name}: not the source's Euler branch"
    pos = [c for c in range(a.shape[1]) if c < 3]
    np.testing.assert_allclose(b[:, pos], a[:, pos], atol=1e-4)


def _bake_sample(offset=(0.0, -0.05, 0.03)):
    """Import the sample, bake THORAX with orientation onto the frame-1 hand pose moved by ``offset``."""
    import bpy

    obj = _import(SAMPLE)
    obj.mocap_ik.chain = "THORAX"
    obj.mocap_ik.use_orientation = True
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    target = obj.mocap_ik.target
    target.location = np.array(target.location) + np.array(offset)
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    return obj


def test_bake_export_import_gives_the_baked_poses(tmp_path):
    """import -> bake -> export -> import: the baked poses within float32 rounding; untouched joints exact."""
    import bpy

    from addon.blender.rig import resolve_chain
    from addon.core.bvh import load_bvh

    obj = _bake_sample()
    chain = resolve_chain(obj)
    out = tmp_path / "baked.bvh"
    assert _export(out) == {'FINISHED'}
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1, 7)
    baked = _world_heads(obj, frames)
    baked_tail = []
    for f in frames:
        scene.frame_set(int(f))
        baked_tail.append(np.array(obj.matrix_world @ obj.pose.bones[chain.hand].tail))
    again = _import(out)
    assert again != obj
    np.testing.assert_allclose(_world_heads(again, frames), baked, atol=2e-6)  # metres; float32 keys
    for n, f in enumerate(frames):
        scene.frame_set(int(f))
        np.testing.assert_allclose(np.array(again.matrix_world @ again.pose.bones[chain.hand].tail), baked_tail[n],
                                   atol=2e-6, err_msg=f"hand tail, frame {f}")

    source, exported = load_bvh(SAMPLE), load_bvh(out)
    sk = source.skeleton
    changed = set()
    for i, joint in enumerate(sk.joints):
        cols = list(range(sk.channel_start(i), sk.channel_start(i) + len(joint.channels)))
        a, b = source.motion.values[:, cols], exported.motion.values[:, cols]
        if np.array_equal(a, b):
            continue
        changed.add(joint.name)
        jumps = np.abs(np.diff(b, axis=0)).max()
        assert jumps < 10.0, f"{joint.name}: {jumps:.1f} degrees between frames (Euler not continuous)"
    assert changed and changed <= set(chain.ik_bones), f"edited {changed}, chain {chain.ik_bones}"


@pytest.mark.parametrize("name", ["baked_sample", *ROOT_ONLY_POSITIONS])
def test_blender_importer_reads_our_exports(name, tmp_path):
    """Blender's import_anim.bvh reads our export to the same world joint positions as our importer."""
    import bpy

    from addon.core.bvh import load_bvh

    if name == "baked_sample":
        _bake_sample()
    else:
        path = Path(__file__).resolve().parent.parent.parent / "shared" / "bvh" / name
        if not path.exists():
            pytest.skip(f"{path} not present")
        _import(path)
    out = tmp_path / "out.bvh"
    assert _export(out) == {'FINISHED'}
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    ours = _import(out, scale=1.0)
    assert blender_import_bvh(filepath=str(out), global_scale=1.0) == {'FINISHED'}
    theirs = bpy.context.object
    assert theirs != ours and theirs.type == 'ARMATURE'
    frames = np.linspace(1, load_bvh(out).motion.frame_count, 12).round()
    a, b = _world_heads(ours, frames), _world_heads(theirs, frames)
    order = [theirs.pose.bones.find(pb.name) for pb in ours.pose.bones]
    height = np.ptp(a[0], axis=0).max()  # the figure's extent, file units
    np.testing.assert_allclose(b[:, order], a, atol=1e-5 * height)


def _generic_rig():
    """A hand-made armature (not from our importer): rolls, a disconnected child, Euler and quaternion bones."""
    import bpy

    arm = bpy.data.armatures.new("rig")
    obj = bpy.data.objects.new("rig", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    root = arm.edit_bones.new("root")
    root.head, root.tail, root.roll = (0.1, 0.2, 1.0), (0.1, 0.25, 1.5), 0.3
    spine = arm.edit_bones.new("spine")
    spine.head, spine.tail, spine.roll, spine.parent = (0.1, 0.25, 1.5), (0.0, 0.3, 1.9), -0.7, root
    spine.use_connect = True
    arm_l = arm.edit_bones.new("arm.L")
    arm_l.head, arm_l.tail, arm_l.roll, arm_l.parent = (0.2, 0.3, 1.8), (0.5, 0.2, 1.6), 1.2, spine
    hand = arm.edit_bones.new("hand.L")
    hand.head, hand.tail, hand.parent, hand.use_connect = (0.5, 0.2, 1.6), (0.6, 0.1, 1.55), arm_l, True
    bpy.ops.object.mode_set(mode='OBJECT')
    modes = {"root": 'XYZ', "spine": 'YXZ', "arm.L": 'QUATERNION', "hand.L": 'ZXY'}
    rng = np.random.default_rng(7)
    for f in range(1, 11):
        for name, mode in modes.items():
            pb = obj.pose.bones[name]
            pb.rotation_mode = mode
            if mode == 'QUATERNION':
                q = rng.normal(size=4)
                pb.rotation_quaternion = q / np.linalg.norm(q)
                pb.keyframe_insert("rotation_quaternion", frame=f)
            else:
                pb.rotation_euler = rng.uniform(-1.5, 1.5, 3)
                pb.keyframe_insert("rotation_euler", frame=f)
        obj.pose.bones["root"].location = rng.uniform(-0.3, 0.3, 3)
        obj.pose.bones["root"].keyframe_insert("location", frame=f)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 10
    return obj


@pytest.mark.parametrize("rig", ["hand_made", "blender_import"])
def test_generic_export_reads_back_to_the_same_poses(rig, tmp_path):
    """Any armature: ours and Blender's importer read the export back to the rig's world joint positions."""
    import bpy

    if rig == "hand_made":
        obj = _generic_rig()
    else:
        assert blender_import_bvh(filepath=str(SAMPLE), global_scale=0.01) == {'FINISHED'}
        obj = bpy.context.object
        bpy.context.scene.frame_end = 40
    out = tmp_path / "generic.bvh"
    assert _export(out) == {'FINISHED'}
    text = out.read_text()
    assert text.startswith("HIERARCHY\n") and all(b.name in text for b in obj.data.bones)
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1, 3)
    want = _world_heads(obj, frames)
    names = [pb.name for pb in obj.pose.bones]
    ours = _import(out, scale=1.0)
    assert blender_import_bvh(filepath=str(out), global_scale=1.0) == {'FINISHED'}
    theirs = bpy.context.object
    for other in (ours, theirs):
        got = _world_heads(other, frames)
        order = [other.pose.bones.find(n) for n in names]
        assert min(order) >= 0
        np.testing.assert_allclose(got[:, order], want, atol=1e-5, err_msg=other.name)


def test_export_menu_and_poll():
    import bpy

    import addon.ops_export as ops_export

    assert ops_export.menu_func_export in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
    assert not bpy.ops.mocap_ik.export_bvh.poll()  # nothing selected
    _import(SAMPLE)
    assert bpy.ops.mocap_ik.export_bvh.poll()


def _unwritable_folder(tmp_path: Path) -> Path:
    if os.geteuid() != 0:
        folder = tmp_path / "locked"
        folder.mkdir()
        folder.chmod(0o500)
        return folder
    for cand in (Path("/sys"), Path("/proc")):  # root may write anywhere else
        try:
            fd = os.open(cand / "mocap_ik_probe", os.O_CREAT | os.O_WRONLY, 0o600)
        except OSError:
            return cand
        os.close(fd)
        os.unlink(cand / "mocap_ik_probe")
    pytest.skip("no folder this user cannot write to")


@pytest.mark.parametrize("case", ["folder", "missing_folder", "no_permission", "empty"])
def test_bad_paths_give_clear_errors_and_write_nothing(case, tmp_path):
    _import(SAMPLE)
    target = {
        "folder": tmp_path,
        "missing_folder": tmp_path / "nope" / "out.bvh",
        "no_permission": _unwritable_folder(tmp_path) / "out.bvh",
        "empty": "",
    }[case]
    message = {"folder": "is a folder", "missing_folder": "does not exist", "no_permission": "[Pp]ermission",
               "empty": "no file path"}[case]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    with pytest.raises(RuntimeError, match=message):
        _export(target)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    """A failure after the temporary file is written (here: the rename) keeps the old file as it was."""
    _import(SAMPLE)
    out = tmp_path / "out.bvh"
    out.write_text("old contents")

    def fail(*_args, **_kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(RuntimeError, match="No space left"):
        _export(out)
    assert out.read_text() == "old contents"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]


def test_export_over_a_symlink_writes_through_it_and_keeps_the_mode(tmp_path):
    """Exporting to a symlink replaces the file it points to (the link stays a link) and keeps that file's mode; a
    new file gets the usual mode."""
    _import(SAMPLE)
    real = tmp_path / "store" / "take.bvh"
    real.parent.mkdir()
    real.write_text("old contents")
    os.chmod(real, 0o640)
    link = tmp_path / "take.bvh"
    link.symlink_to(real)
    assert _export(link) == {'FINISHED'}
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert real.read_text().startswith("HIERARCHY")
    assert (real.stat().st_mode & 0o777) == 0o640
    assert sorted(p.name for p in real.parent.iterdir()) == ["take.bvh"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store", "take.bvh"]
    fresh = tmp_path / "fresh.bvh"
    assert _export(fresh) == {'FINISHED'}
    mask = os.umask(0)
    os.umask(mask)
    assert (fresh.stat().st_mode & 0o777) == 0o666 & ~mask
