# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH import: exact against Blender's bundled importer, atomic on bad files, options honoured."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, requires_bpy, shared_bvh_files

pytestmark = requires_bpy

SAMPLES = {"trial001_like_reach.bvh": 19, "cmu_like_tpose_reach.bvh": 31}

GOOD = """HIERARCHY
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
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 10 0 0
0 90 0 0 0 0 20 0 0
0 90 0 0 0 0 30 0 0
"""


def _deep(levels: int) -> str:
    head = "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
    return head + "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
                          for i in range(levels))


# (case id, text): every one is malformed; the message must name the line.
MALFORMED = [
    ("empty", ""),
    ("whitespace_only", " \n\t\r\n"),
    ("binary", "HIERARCHY\x00\x01\x02"),
    ("missing_brace", GOOD.replace("    }\n  }\n}\n", "    }\n}\n")),
    ("unknown_keyword", GOOD.replace("    OFFSET 0 10 0\n    CHANNELS", "    OFSET 0 10 0\n    CHANNELS")),
    ("unknown_channel", GOOD.replace("3 Zrotation Xrotation Yrotation", "3 Zrotation Xrotation Wrotation")),
    ("non_numeric_value", GOOD.replace("0 90 0 0 0 0 20 0 0", "0 90 0 0 abc 0 20 0 0")),
    ("non_numeric_offset", GOOD.replace("OFFSET 0 10 0\n    CHANNELS", "OFFSET 0 ten 0\n    CHANNELS")),
    ("nan_value", GOOD.replace("0 90 0 0 0 0 20 0 0", "0 90 0 0 nan 0 20 0 0")),
    ("inf_value", GOOD.replace("0 90 0 0 0 0 20 0 0", "0 90 0 0 -inf 0 20 0 0")),
    ("short_row", GOOD.replace("0 90 0 0 0 0 20 0 0", "0 90 0 0 0 0 20 0")),
    ("long_row", GOOD.replace("0 90 0 0 0 0 20 0 0", "0 90 0 0 0 0 20 0 0 1")),
    ("zero_frame_time", GOOD.replace("Frame Time: 0.0333333", "Frame Time: 0")),
    ("negative_frame_time", GOOD.replace("Frame Time: 0.0333333", "Frame Time: -0.01")),
    ("zero_frames", GOOD.split("Frames:")[0] + "Frames: 0\nFrame Time: 0.0333333\n"),
    ("no_rows", GOOD.split("0 90 0 0 0 0 10")[0]),
    ("duplicate_names", GOOD.replace("JOINT Spine", "JOINT Hips")),
    ("too_deep", _deep(300)),
    ("no_motion", GOOD.split("MOTION")[0]),
]


def _snapshot() -> dict:
    import bpy

    scene = bpy.context.scene
    counts = {attr: len(getattr(bpy.data, attr))
              for attr in ("objects", "armatures", "actions", "meshes", "collections", "materials", "cameras")}
    return {**counts, "fps": (scene.render.fps, scene.render.fps_base),
            "range": (scene.frame_start, scene.frame_end, scene.frame_current),
            "names": sorted(o.name for o in bpy.data.objects),
            "active": getattr(bpy.context.view_layer.objects.active, "name", None)}


def _world_heads(obj) -> dict[str, np.ndarray]:
    m = obj.matrix_world
    return {pb.name: np.array(m @ pb.head) for pb in obj.pose.bones}


def _patch_blender_importer(monkeypatch) -> None:
    """Debian's Blender 3.4 runs Python 3.11, where its bundled importer's ``open(path, 'rU')`` fails.

    Strip the obsolete ``U`` from the mode inside that module only (harmless on other versions).
    """
    import builtins
    import importlib

    module = importlib.import_module("io_anim_bvh.import_bvh")

    def open_without_u(file, mode="r", *args, **kwargs):
        return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

    monkeypatch.setattr(module, "open", open_without_u, raising=False)


def _import_ours(path: Path, **kwargs):
    import bpy

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path), **kwargs) == {'FINISHED'}
    return bpy.context.view_layer.objects.active


# --- real files against Blender's importer ---------------------------------------------------------------------

# (3.4's pytest names the empty set's placeholder too: the folder absent, one skipped case)
@pytest.mark.parametrize("path", shared_bvh_files(), ids=lambda p: getattr(p, "stem", "absent"))
def test_shared_file_matches_blender_importer(shared_bvh, path, monkeypatch):
    import bpy

    from addon.core.bvh import load_bvh
    from addon.core.skeleton import guess_unit, tree_diameter

    data = load_bvh(path)
    scale = guess_unit(data.skeleton)[1] / bpy.context.scene.unit_settings.scale_length  # what scale=0 resolves to
    ours = _import_ours(path)
    assert ours.type == 'ARMATURE' and len(ours.data.bones) == len(data.skeleton)
    # the automatic scale really was the guessed unit: a bone with a non-zero offset sits at offset * scale
    root_kids = [i for i, j in enumerate(data.skeleton.joints) if j.parent == 0]
    k = max(root_kids, key=lambda i: np.linalg.norm(data.skeleton.offsets[i]))
    head = ours.data.bones[data.skeleton.joints[k].name].head_local - ours.data.bones[0].head_local
    np.testing.assert_allclose(head, data.skeleton.offsets[k] * scale, atol=1e-6)

    before = set(bpy.data.objects)
    _patch_blender_importer(monkeypatch)
    assert bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale) == {'FINISHED'}
    (theirs,) = set(bpy.data.objects) - before

    frames_n = data.motion.frame_count
    frames = sorted({1, frames_n, *np.linspace(1, frames_n, 12).round().astype(int).tolist()})
    assert len(frames) >= min(12, frames_n)
    tol = 1e-5 * tree_diameter(data.skeleton) * scale  # the skeleton's size (stature) in scene units
    scene = bpy.context.scene
    for frame in frames:
        scene.frame_set(frame)
        a, b = _world_heads(ours), _world_heads(theirs)
        for name, pos in a.items():
            other = b.get(name, b.get(name.replace(" ", "_")))  # Blender joins spaces in names with "_"
            assert other is not None, f"bone {name!r} missing from Blender's import"
            np.testing.assert_allclose(pos, other, atol=tol, err_msg=f"{path.name} frame {frame} bone {name}")


# --- malformed files: error names the line, nothing changes -------------------------------------------------------

@pytest.mark.parametrize("text", [t for _, t in MALFORMED], ids=[c for c, _ in MALFORMED])
def test_malformed_file_reports_line_and_changes_nothing(tmp_path, text):
    import bpy

    path = tmp_path / "bad.bvh"
    path.write_bytes(text.encode("utf-8"))
    bpy.context.scene.render.fps = 25
    before = _snapshot()
    with pytest.raises(RuntimeError, match="line"):
        bpy.ops.mocap_ik.import_bvh(filepath=str(path), update_scene_fps=True, use_frame_range=True)
    assert _snapshot() == before


@pytest.mark.parametrize("text, message", [
    ("# my notes\nnothing here\n", r"line 1: not a BVH file: a BVH text starts with HIERARCHY, found '#'"),
    ("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zrot",
     r"line 5: the file ends inside its HIERARCHY \(line 5\): is it truncated\? \(unknown channel name 'Zrot'"),
])
def test_a_text_file_and_a_file_cut_in_its_hierarchy_say_so_first(tmp_path, text, message):
    import bpy

    path = tmp_path / "notes.bvh"
    path.write_text(text)
    before = _snapshot()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.mocap_ik.import_bvh(filepath=str(path))
    assert _snapshot() == before


@pytest.mark.parametrize("cut", ["in_row", "at_row"])
def test_a_truncated_file_imports_its_complete_rows_with_a_warning_or_is_refused_on_request(tmp_path, cut):
    """A file cut inside its last row imports as one cut at a row boundary: the complete rows, and a warning in
    the report with the header's frame count and the rows found; with Refuse Truncated Files both are refused and
    the scene stays as it was."""

    import bpy

    lines = (ROOT / "sample_bvh" / "trial001_like_reach.bvh").read_text().splitlines()
    last = len(lines) - 1 - next(i for i, line in enumerate(reversed(lines)) if line.strip())
    keep = lines[:last - 100] + ([" ".join(lines[last - 100].split()[:5])] if cut == "in_row" else [])
    path = tmp_path / "cut.bvh"
    path.write_text("\n".join(keep) + "\n")
    before = _snapshot()
    with pytest.raises(RuntimeError, match=r"the header says 'Frames: \d+' but the file has \d+ complete rows"):
        bpy.ops.mocap_ik.import_bvh(filepath=str(path), refuse_truncated=True)
    assert _snapshot() == before
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
    found = bpy.context.object.mocap_ik.last_import
    warnings = found.warnings.splitlines()
    assert found.done and found.frames < found.declared_frames
    assert any(f"but {found.frames} complete rows follow" in w for w in warnings), warnings
    assert (cut == "in_row") == any("incomplete final row" in w for w in warnings), warnings


def test_a_wrist_with_three_end_sites_imports_with_the_hand_along_the_one_that_continues_it(tmp_path):
    """Pose-estimation writers put several End Sites under a wrist: the file imports (it was refused), the hand
    bone's tail is the End Site along the hand (not the first in the file), the chain resolves and bakes, and the
    exact export writes all three End Sites back."""
    import bpy

    from addon.blender.rig import resolve_chain
    from addon.core.bvh import load_bvh

    text = (ROOT / "sample_bvh" / "trial001_like_reach.bvh").read_text()
    along = "\t\t\t\t\t\tEnd Site\n\t\t\t\t\t\t{\n\t\t\t\t\t\t\tOFFSET 0.000000 -5.000000 0.000000"
    assert text.count(along) >= 1
    sides = "".join(f"\t\t\t\t\t\tEnd Site\n\t\t\t\t\t\t{{\n\t\t\t\t\t\t\tOFFSET {x} -1.0 0.0\n"
                    "\t\t\t\t\t\t}\n" for x in (2.0, -2.0))
    head, rest = text.split("JOINT lhand", 1)
    block, tail = rest.split(along, 1)
    path = tmp_path / "three_sites.bvh"
    path.write_text(head + "JOINT lhand" + block + sides + along + tail)
    data = load_bvh(path)
    hand = data.skeleton.joints[data.skeleton.names.index("lhand")]
    np.testing.assert_allclose(hand.end_site, [0.0, -5.0, 0.0])
    assert [list(s) for s in hand.more_end_sites] == [[2.0, -1.0, 0.0], [-2.0, -1.0, 0.0]]
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
    obj = bpy.context.object
    assert obj.data.bones["lhand"].length == pytest.approx(0.05, abs=1e-6)  # 5 cm, not the 2.2 cm side sites
    assert resolve_chain(obj).hand == "lhand"
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=20) == {'FINISHED'}
    out = tmp_path / "out.bvh"
    bpy.ops.mocap_ik.restore_original()
    assert bpy.ops.mocap_ik.export_bvh(filepath=str(out)) == {'FINISHED'}
    again = load_bvh(out).skeleton.joints[data.skeleton.names.index("lhand")]
    np.testing.assert_allclose(again.end_site, hand.end_site)
    np.testing.assert_allclose(np.array(again.more_end_sites), np.array(hand.more_end_sites))


def test_missing_file_reports_error(tmp_path):
    import bpy

    before = _snapshot()
    with pytest.raises(RuntimeError, match="cannot read"):
        bpy.ops.mocap_ik.import_bvh(filepath=str(tmp_path / "nope.bvh"))
    assert _snapshot() == before


def _fail_after(monkeypatch, module, name: str):
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        original(*args, **kwargs)
        raise RuntimeError("injected failure")

    monkeypatch.setattr(module, name, wrapper)


@pytest.mark.parametrize("target", ["armature._add_bones", "armature.build_armature", "animation.write_curves",
                                    "animation.new_action_for"])
def test_failure_while_building_leaves_no_data(tmp_path, monkeypatch, target):
    import bpy

    from addon.blender import animation, armature

    module_name, func = target.split(".")
    _fail_after(monkeypatch, {"armature": armature, "animation": animation}[module_name], func)
    path = tmp_path / "good.bvh"
    path.write_text(GOOD)
    scene = bpy.context.scene
    scene.render.fps, scene.frame_start, scene.frame_end, scene.frame_current = 24, 5, 50, 7
    before = _snapshot()
    with pytest.raises(RuntimeError, match="injected failure"):
        bpy.ops.mocap_ik.import_bvh(filepath=str(path), update_scene_fps=True, use_frame_range=True, frame_start=3)
    assert _snapshot() == before
    assert bpy.context.mode == 'OBJECT'
    monkeypatch.undo()  # and a clean import still works afterwards
    assert _import_ours(path).type == 'ARMATURE'


# --- structure and options --------------------------------------------------------------------------------------

@pytest.mark.parametrize("filename,bones", SAMPLES.items())
def test_samples_import(sample_bvh, filename, bones):
    import bpy

    path = sample_bvh / filename
    if not path.is_file():
        pytest.skip(f"{path} not generated yet")
    obj = _import_ours(path)
    assert len(obj.data.bones) == bones
    assert obj.select_get() and bpy.context.view_layer.objects.active == obj
    assert all(b.length > 0 for b in obj.data.bones)


def test_heads_at_joints_and_no_zero_length_bones(shared_bvh):
    from addon.core.bvh import load_bvh
    path = shared_bvh / "cmu_cgspeed_01_01_delfem2.bvh"  # zero-length clavicles, hips, hand
    data = load_bvh(path)
    obj = _import_ours(path, scale=1.0)
    rest = np.zeros((len(data.skeleton), 3))  # cumulative OFFSETs: the joints' rest positions
    for i, joint in enumerate(data.skeleton.joints):
        rest[i] = data.skeleton.offsets[i] + (rest[joint.parent] if joint.parent >= 0 else 0.0)
    for i, joint in enumerate(data.skeleton.joints):
        bone = obj.data.bones[joint.name]
        np.testing.assert_allclose(bone.head_local, rest[i], atol=1e-4, err_msg=joint.name)
        assert bone.length > 0.1, joint.name  # 2 % of ~30 CMU units
        parent = joint.parent
        assert (bone.parent.name if bone.parent else None) == (data.skeleton.joints[parent].name
                                                               if parent >= 0 else None)


def test_options_frame_start_fps_and_range(tmp_path):
    import bpy

    from addon.blender import animation

    path = tmp_path / "clip.bvh"
    path.write_text(GOOD)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    obj = _import_ours(path, frame_start=10, scale=0.5, update_scene_fps=False)
    curves = list(animation.iter_fcurves(obj, obj.animation_data.action))
    keys = animation.read_curve(curves[0])
    np.testing.assert_allclose(keys[:, 0], [10, 11, 12])
    assert (scene.frame_start, scene.frame_end, scene.render.fps) == (10, 12, 24)
    assert obj.data.bones["Spine"].head_local[1] == pytest.approx(5.0)  # offset 10 * scale 0.5

    obj = _import_ours(path, use_fps_scale=True, use_frame_range=False, update_scene_fps=False)
    keys = animation.read_curve(next(iter(animation.iter_fcurves(obj, obj.animation_data.action))))
    np.testing.assert_allclose(keys[:, 0], 1 + np.arange(3) * 24 * 0.0333333, rtol=1e-6)
    assert (scene.frame_start, scene.frame_end) == (10, 12)

    _import_ours(path, use_fps_scale=True)  # the scene takes the file's rate by default (then no stretching)
    assert (scene.render.fps, scene.render.fps_base) == (30, 1.0)  # 0.0333333 s is 1/30 s, rounded
    assert (scene.frame_start, scene.frame_end) == (1, 3)


def test_axes_set_the_object_matrix(tmp_path):
    import bpy
    from bpy_extras.io_utils import axis_conversion

    path = tmp_path / "clip.bvh"
    path.write_text(GOOD)
    obj = _import_ours(path, scale=1.0)
    np.testing.assert_allclose(np.array(obj.matrix_world),
                               np.array(axis_conversion(from_forward='-Z', from_up='Y').to_4x4()), atol=1e-7)
    bpy.context.scene.frame_set(1)
    # BVH up (+Y) is Blender's up (+Z): the root at y = 90 is 90 above the floor.
    assert (obj.matrix_world @ obj.pose.bones["Hips"].head)[2] == pytest.approx(90.0, abs=1e-4)
    obj = _import_ours(path, scale=1.0, axis_forward='Y', axis_up='Z')
    np.testing.assert_allclose(np.array(obj.matrix_world), np.eye(4), atol=1e-7)


def test_names_with_spaces_colons_and_long_names(tmp_path):
    from addon.blender.armature import MAX_NAME_BYTES, bone_names

    long_a = "mixamorig:" + "VeryLongJointName" * 5 + "A"
    long_b = "mixamorig:" + "VeryLongJointName" * 5 + "B"
    text = GOOD.replace("ROOT Hips", "ROOT mixamorig:Hips Bone").replace(
        "JOINT Spine\n  {\n    OFFSET 0 10 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n    End Site\n"
        "    {\n      OFFSET 0 10 0\n    }\n  }\n",
        f"JOINT {long_a}\n  {{\n    OFFSET 0 10 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n    End Site\n"
        f"    {{\n      OFFSET 0 10 0\n    }}\n  }}\n  JOINT {long_b}\n  {{\n    OFFSET 0 10 0\n    CHANNELS 0\n"
        "    End Site\n    {\n      OFFSET 0 10 0\n    }\n  }\n")
    path = tmp_path / "names.bvh"
    path.write_text(text)
    obj = _import_ours(path, scale=1.0)
    names = [b.name for b in obj.data.bones]
    assert names[0] == "mixamorig:Hips Bone"
    assert len(set(names)) == 3 and all(len(n.encode()) <= MAX_NAME_BYTES for n in names)
    from addon.core.bvh import parse_bvh

    assert tuple(names) == bone_names(parse_bvh(text).skeleton)  # deterministic


def test_menu_entry_and_poll(tmp_path):
    import bpy

    import addon.ops_import as ops_import

    assert ops_import.menu_func_import in bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
    path = tmp_path / "clip.bvh"
    path.write_text(GOOD)
    obj = _import_ours(path)
    bpy.ops.object.mode_set(mode='POSE')
    assert not bpy.ops.mocap_ik.import_bvh.poll()
    bpy.ops.object.mode_set(mode='OBJECT')
    assert obj.name in bpy.data.objects and bpy.ops.mocap_ik.import_bvh.poll()


#: How the import report names the reading it detected in each kind of :func:`tools.make_samples.positions_clip`
POSITION_READINGS = {"displacement": "Add to the Offset", "offset": "Replace the Offset",
                     "stretch": "Replace the Offset"}


def _heads(obj, frames) -> np.ndarray:
    """``(frames, bones, 3)`` world head positions."""
    import bpy

    out = []
    for f in frames:
        bpy.context.scene.frame_set(f)
        out.append([list(obj.matrix_world @ pb.head) for pb in obj.pose.bones])
    return np.array(out)


def _import_text(path: Path, text: str, **options):
    import bpy

    path.write_text(text)
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path), **options) == {'FINISHED'}
    return bpy.context.object


@pytest.mark.parametrize("kind", sorted(POSITION_READINGS))
def test_joint_positions_are_read_the_way_the_file_writes_them(tmp_path, kind, capsys):
    """Displacement channels (MakeHuman's export), OFFSET-valued channels (Mixamo-style) and bones that stretch all
    stand the figure up as the same clip without joint positions does (the displacement file collapsed into a knot,
    its arm of zero length); the report says which reading was detected."""
    from tools.make_samples import make_clip, positions_clip

    frames = (1, 60, 120)
    ref = _heads(_import_text(tmp_path / "rotations_only.bvh", make_clip(120, "makehuman")), frames)
    capsys.readouterr()
    obj = _import_text(tmp_path / f"{kind}.bvh", positions_clip(kind))
    assert f"joint positions: {POSITION_READINGS[kind]}" in capsys.readouterr().out
    heads = _heads(obj, frames)
    names = [pb.name for pb in obj.pose.bones]
    stretched = np.array([kind == "stretch" and n.endswith(".L") and "arm" in n for n in names])
    moved = stretched.copy()
    for i, n in enumerate(names):  # (below a stretched bone, every joint moves with it)
        parent = obj.pose.bones[n].parent
        moved[i] |= parent is not None and moved[names.index(parent.name)]
    np.testing.assert_allclose(heads[:, ~moved], ref[:, ~moved], atol=1e-5)
    forearm = np.linalg.norm(heads[:, names.index("lowerarm02.L")] - heads[:, names.index("lowerarm01.L")], axis=1)
    if kind == "stretch":  # 12.5 cm * (1 + 8% sin(2 pi t / 2 s)): the stretch is kept, not either constant
        np.testing.assert_allclose(forearm, 0.125 * (1.0 + 0.08 * np.sin(np.pi * (np.array(frames) - 1) / 120.0)),
                                   atol=1e-6)
    else:
        np.testing.assert_allclose(forearm, 0.125, atol=1e-6)


def test_the_joint_positions_option_overrides_what_is_detected(tmp_path, capsys):
    """Replace the Offset on a displacement file collapses the arm (what every file was read as before); Ignore
    Joint Positions on stretching bones keeps them at their OFFSET's length; the report says it was set."""
    from tools.make_samples import positions_clip

    obj = _import_text(tmp_path / "displacement.bvh", positions_clip("displacement"), joint_positions='REPLACE')
    assert "joint positions: Replace the Offset (set in the import options)" in capsys.readouterr().out
    heads = _heads(obj, (1,))[0]
    names = [pb.name for pb in obj.pose.bones]
    assert np.linalg.norm(heads[names.index("wrist.L")] - heads[names.index("upperarm01.L")]) < 1e-6
    obj = _import_text(tmp_path / "stretch.bvh", positions_clip("stretch"), joint_positions='IGNORE')
    heads = _heads(obj, (1, 30, 60))
    names = [pb.name for pb in obj.pose.bones]
    forearm = np.linalg.norm(heads[:, names.index("lowerarm02.L")] - heads[:, names.index("lowerarm01.L")], axis=1)
    np.testing.assert_allclose(forearm, 0.125, atol=1e-6)


def test_a_displacement_file_exports_displacements(tmp_path):
    """The exact export of a displacement file is the file itself; a bone moved after the import is written back
    as a displacement from its OFFSET (not as the translation, which would read as twice the OFFSET)."""
    import bpy

    from addon.core.bvh import load_bvh
    from tools.make_samples import positions_clip

    src = tmp_path / "displacement.bvh"
    obj = _import_text(src, positions_clip("displacement"))
    out = tmp_path / "out.bvh"
    assert bpy.ops.mocap_ik.export_bvh(filepath=str(out)) == {'FINISHED'}
    assert out.read_text() == src.read_text()
    pb = obj.pose.bones["wrist.L"]
    bpy.context.scene.frame_set(1)
    before = obj.matrix_world @ pb.head
    pb.location = (0.0, 0.01, 0.0)  # 1 cm along the bone
    pb.keyframe_insert("location", frame=1)
    bpy.context.scene.frame_set(1)
    moved = np.array(obj.matrix_world @ pb.head - before)
    assert np.linalg.norm(moved) == pytest.approx(0.01, abs=1e-6)
    assert bpy.ops.mocap_ik.export_bvh(filepath=str(out)) == {'FINISHED'}
    data = load_bvh(out)
    sk = data.skeleton
    i = sk.names.index("wrist.L")
    cols = [sk.channel_column(i, c) for c in ("Xposition", "Yposition", "Zposition")]
    along = sk.joints[i].offset / np.linalg.norm(sk.joints[i].offset)  # the bone's direction in its parent's axes
    np.testing.assert_allclose(data.motion.values[0, cols], 1.0 * along, atol=1e-4)  # 1 cm from the OFFSET
    np.testing.assert_allclose(data.motion.values[1:, cols], 0.0, atol=1e-9)


@pytest.mark.parametrize("turn", ["z_up", "z_up_left", "y_down"])
def test_a_z_up_or_upside_down_file_stands_up_facing_the_front(tmp_path, turn, capsys):
    """The same clip written Z-up (right- and left-handed) or in a camera's Y-down axes imports standing, as the
    Y-up file does with Blender's default axes (the left-handed one as its mirror image: its left side is where
    the file puts it); the report says which axes were detected. Before, all three came in lying or upside down."""
    from tools.make_samples import make_clip, turned_clip

    frames = (1, 60, 120)
    ref = _heads(_import_text(tmp_path / "y_up.bvh", make_clip(120, "cmu")), frames)
    capsys.readouterr()
    obj = _import_text(tmp_path / f"{turn}.bvh", turned_clip(turn))
    up = {"z_up": "Z", "z_up_left": "Z", "y_down": "-Y"}[turn]
    assert f"axes: up {up}, facing" in capsys.readouterr().out
    mirror = np.diag([-1.0, 1.0, 1.0]) if turn == "z_up_left" else np.eye(3)
    np.testing.assert_allclose(_heads(obj, frames), ref @ mirror.T, atol=1e-5)
    names = [pb.name for pb in obj.pose.bones]
    heads = _heads(obj, (1,))[0]
    assert heads[names.index("Head"), 2] - heads[names.index("LeftFoot"), 2] > 1.2  # of a 1.7 m figure, along +Z


def test_the_axis_options_override_what_is_detected(tmp_path, capsys):
    """Axes passed by a script mean those axes (the Z-up file lies down with Up = Y), as Detect Axes off does; a
    Y-up file imports with Blender's default axes either way."""
    import bpy
    from mathutils import Matrix

    from tools.make_samples import make_clip, turned_clip

    obj = _import_text(tmp_path / "z_up.bvh", turned_clip("z_up"), axis_forward='-Z', axis_up='Y')
    assert "axes:" not in capsys.readouterr().out
    assert np.allclose(np.array(obj.matrix_world), np.array(Matrix(((1, 0, 0, 0), (0, 0, -1, 0), (0, 1, 0, 0),
                                                                   (0, 0, 0, 1)))), atol=1e-6)
    obj = _import_text(tmp_path / "z_up_off.bvh", turned_clip("z_up"), use_detect_axes=False)
    assert np.allclose(np.array(obj.matrix_world), np.array(Matrix(((1, 0, 0, 0), (0, 0, -1, 0), (0, 1, 0, 0),
                                                                   (0, 0, 0, 1)))), atol=1e-6)
    obj = _import_text(tmp_path / "z_up_on.bvh", turned_clip("z_up"))
    assert np.allclose(np.array(obj.matrix_world), np.eye(4), atol=1e-6)
    obj = _import_text(tmp_path / "y_up.bvh", make_clip(60, "cmu"))
    assert "axes: up Y, facing Z (its toes): Blender's default axes" in capsys.readouterr().out
    assert bpy.context.object is obj
    assert np.allclose(np.array(obj.matrix_world), np.array(Matrix(((1, 0, 0, 0), (0, 0, -1, 0), (0, 1, 0, 0),
                                                                   (0, 0, 0, 1)))), atol=1e-6)
