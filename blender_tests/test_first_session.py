# SPDX-License-Identifier: GPL-3.0-or-later
"""What a first session in a real Blender tripped over (issue 12), through the public operators.

The missing-numpy check, the fps snapping table, Add Target (reuse, size, keyed along the hand's path),
the report texts of Solve Frame and Bake, the bake report following the active action, the target
standing in for its armature, the import's Detect Unit toggle and the panels' text at the default
sidebar width (drawn into a recording layout). The windowed half (timeline, playback, the real
sidebar) is test_live_windowed.py.
"""

from __future__ import annotations

import json
import subprocess
import textwrap
import types

import numpy as np
import pytest
from conftest import ROOT, requires_bpy
from helpers import blender_subprocess_command

SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"
PANELS = ("VIEW3D_PT_mocap_ik", "VIEW3D_PT_mocap_ik_solver", "VIEW3D_PT_mocap_ik_hinges", "VIEW3D_PT_mocap_ik_solve")


# --- fps snapping (core) ---------------------------------------------------------------------------------------

@pytest.mark.parametrize(("frame_time", "fps", "fps_base"), [
    (0.008333, 120, 1.0), (0.0083333, 120, 1.0), (1 / 120, 120, 1.0), (0.004167, 240, 1.0), (0.0333333, 30, 1.0),
    (0.033333, 30, 1.0), (0.0416667, 24, 1.0), (0.04, 25, 1.0), (0.01, 100, 1.0), (0.0166667, 60, 1.0),
    (0.008342, 120, 1.001), (0.041708, 24, 1.001), (0.033367, 30, 1.001), (0.016683, 60, 1.001),
])
def test_rounded_frame_times_snap_to_the_standard_rate(frame_time, fps, fps_base):
    from addon.core.skeleton import scene_frame_rate

    assert scene_frame_rate(frame_time) == (fps, pytest.approx(fps_base, abs=1e-12))


@pytest.mark.parametrize("frame_time", [0.0123, 0.008, 0.00835, 1 / 119.88, 0.03])
def test_other_frame_times_keep_their_exact_rate(frame_time):
    from addon.core.skeleton import scene_frame_rate

    fps, base = scene_frame_rate(frame_time)
    assert fps / base == pytest.approx(1.0 / frame_time, rel=1e-12)
    assert fps == round(1.0 / frame_time)


@requires_bpy
def test_import_sets_the_snapped_scene_rate_by_default(tmp_path):
    import bpy

    text = SAMPLE.read_text().replace("Frame Time: 0.008333333333333333", "Frame Time: 0.008333")
    assert "Frame Time: 0.008333\n" in text
    path = tmp_path / "rounded.bvh"
    path.write_text(text)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(path)) == {'FINISHED'}
    assert (scene.render.fps, scene.render.fps_base) == (120, 1.0)


# --- numpy missing ---------------------------------------------------------------------------------------------

NO_NUMPY = textwrap.dedent("""
    import sys, types
    sys.path.insert(0, {root!r})
    for name in [m for m in sys.modules if m == "numpy" or m.startswith("numpy.")]:
        del sys.modules[name]
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name == "numpy" or name.startswith("numpy."):
                raise ImportError("blocked: " + name)
            return None
    sys.meta_path.insert(0, Block())
    import bpy
    import addon
    addon.register()
    out = {{}}
    def expect_error(what, call):
        try:
            call()
        except RuntimeError as err:
            out[what] = "OK" if "python3-numpy" in str(err) else "WRONG " + str(err)
        else:
            out[what] = "DID NOT FAIL"
    expect_error("import_bvh", lambda: bpy.ops.mocap_ik.import_bvh(filepath={sample!r}))
    arm = bpy.data.objects.new("Arm", bpy.data.armatures.new("Arm"))
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    expect_error("add_target", lambda: bpy.ops.mocap_ik.add_target())
    expect_error("detect_axes", lambda: bpy.ops.mocap_ik.detect_axes())
    empty = bpy.data.objects.new("T", None)
    bpy.context.scene.collection.objects.link(empty)
    arm.mocap_ik.target = empty
    expect_error("solve_frame", lambda: bpy.ops.mocap_ik.solve_frame())
    expect_error("bake", lambda: bpy.ops.mocap_ik.bake())
    expect_error("add_edit", lambda: bpy.ops.mocap_ik.add_edit())
    expect_error("bake_edits", lambda: bpy.ops.mocap_ik.bake_edits())
    arm.mocap_ik.chain = "THORAX"  # the update callback must not need numpy either
    out["chain_error"] = "OK" if "python3-numpy" in arm.mocap_ik.chain_error else "WRONG"
    arm.mocap_ik.use_live = True  # nor live follow
    bpy.context.scene.frame_set(5)
    labels = []
    class Layout:
        alert = False
        def column(self, **kw): return self
        row = box = column
        def label(self, text="", icon="NONE"): labels.append(text)
        def operator(self, *a, **kw): labels.append("OPERATOR")
        def prop(self, *a, **kw): labels.append("PROP")
    from addon import panels
    panels.VIEW3D_PT_mocap_ik.draw(types.SimpleNamespace(layout=Layout()), bpy.context)
    out["panel"] = " | ".join(labels)
    labels.clear()
    from addon import dependencies
    dependencies.MOCAP_IK_AP_preferences.draw(types.SimpleNamespace(layout=Layout()), bpy.context)
    out["preferences"] = " | ".join(labels)
    out["subpanels"] = [cls.poll(bpy.context) for cls in panels.classes[1:] if issubclass(cls, bpy.types.Panel)]
    out["numpy_imported"] = "numpy" in sys.modules
    addon.unregister()
    import json
    print("RESULT" + json.dumps(out))
""")


@requires_bpy
def test_without_numpy_the_addon_registers_and_every_entry_point_says_what_to_install():
    script = NO_NUMPY.format(root=str(ROOT), sample=str(SAMPLE))
    out = subprocess.run(blender_subprocess_command(script), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    lines = [line for line in out.stdout.splitlines() if line.startswith("RESULT")]
    assert lines, out.stdout[-3000:] + out.stderr[-3000:]
    result = json.loads(lines[0][len("RESULT"):])
    for op in ("import_bvh", "add_target", "detect_axes", "solve_frame", "bake", "add_edit", "bake_edits"):
        assert result[op] == "OK", f"{op}: {result[op]}"
    assert result["chain_error"] == "OK"
    assert "apt-get install | python3-numpy" in result["panel"] and "OPERATOR" not in result["panel"], result["panel"]
    assert result["subpanels"] == [False, False, False, False]
    assert "apt-get install python3-numpy" in result["preferences"], result["preferences"]  # Preferences > Add-ons
    assert result["numpy_imported"] is False
    # On enable: one clear line on the console, no traceback.
    assert "Mocap IK needs numpy" in out.stderr and "apt-get install python3-numpy" in out.stderr
    assert "Traceback" not in out.stderr and "ModuleNotFoundError" not in out.stderr, out.stderr[-3000:]


# --- Add Target ------------------------------------------------------------------------------------------------

def _import(chain: str = "LEFT_ARM"):
    import bpy

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
    obj = bpy.context.object
    obj.mocap_ik.chain = chain
    return obj


@requires_bpy
def test_add_target_twice_reuses_the_empty_and_sizes_it_to_the_forearm():
    import bpy

    obj = _import()
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    first = obj.mocap_ik.target
    bpy.context.scene.frame_set(200)
    objects = len(bpy.data.objects)
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    assert obj.mocap_ik.target == first and len(bpy.data.objects) == objects
    assert not [o.name for o in bpy.data.objects if o.name.endswith(".001")]
    bpy.context.view_layer.update()
    hand = obj.pose.bones["lhand"]
    np.testing.assert_allclose(np.array(first.matrix_world.translation), np.array(obj.matrix_world @ hand.tail),
                               atol=1e-6, err_msg="the reused Empty moved to the hand on frame 200")
    forearm = obj.data.bones["lradius"].length * obj.matrix_world.median_scale
    assert first.empty_display_size == pytest.approx(forearm, rel=1e-6)
    assert forearm > 0.15  # about a forearm on a 1.7 m body, not the 5 cm it used to be


@requires_bpy
def test_target_along_the_hand_path_bakes_back_the_original_motion():
    import bpy

    obj = _import("THORAX")
    obj.mocap_ik.use_orientation = True
    scene = bpy.context.scene
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}  # a static one first: the path replaces it
    assert bpy.ops.mocap_ik.add_target(placement='PATH') == {'FINISHED'}
    target = obj.mocap_ik.target
    assert target.animation_data is not None and target.animation_data.action is not None
    assert len([o for o in bpy.data.objects if o.type == 'EMPTY']) == 1
    frames = [scene.frame_start, 100, 289, scene.frame_end]
    original = {}
    for f in frames:
        scene.frame_set(f)
        original[f] = np.array(obj.matrix_world @ obj.pose.bones["lhand"].tail)
        np.testing.assert_allclose(np.array(target.matrix_world.translation), original[f], atol=1e-5,
                                   err_msg=f"frame {f}: the keyed target is not on the hand")
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    report = obj.mocap_ik.last_bake
    assert report.converged == report.frames == scene.frame_end - scene.frame_start + 1
    assert report.max_error_mm < 0.01 and not report.static_target
    for f in frames:
        scene.frame_set(f)
        np.testing.assert_allclose(np.array(obj.matrix_world @ obj.pose.bones["lhand"].tail), original[f],
                                   atol=1e-5, err_msg=f"frame {f}: the unchanged bake moved the hand")


@requires_bpy
def test_the_hand_path_from_the_keys_is_the_one_blender_evaluates():
    """Add Target along the hand's path reads the path from the keys where they alone pose the hand (it stepped
    through every frame, 0.4-2.6 s on 3,228 frames without progress); where a constraint takes part it steps through
    the frames with progress: both give Blender's own hand."""
    import bpy

    from addon.blender import rig

    obj = _import("THORAX")
    scene = bpy.context.scene
    chain = rig.resolve_chain(obj)
    frames = np.arange(scene.frame_start, scene.frame_end + 1, 7, dtype=np.float64)
    shares = []
    fast, fast_rot = rig.hand_path(scene, obj, chain, frames, shares.append)
    assert not shares  # (no frame stepped through)
    con = obj.pose.bones["lhand"].constraints.new('COPY_ROTATION')
    con.influence = 0.0
    slow, slow_rot = rig.hand_path(scene, obj, chain, frames, shares.append)
    assert shares and 0.0 <= min(shares) and max(shares) < 1.0
    np.testing.assert_allclose(fast, slow, atol=1e-6)
    np.testing.assert_allclose(fast_rot, slow_rot, atol=1e-6)


# --- report texts ----------------------------------------------------------------------------------------------

class Reports:
    """Collects what the operators report (the console echo of ``self.report``)."""

    def __init__(self, capsys) -> None:
        self.capsys = capsys

    def lines(self) -> list[str]:
        return [line for line in self.capsys.readouterr().out.splitlines()
                if line.startswith(("Info:", "Warning:", "Error:"))]


@requires_bpy
def test_solve_frame_names_the_rotation_only_when_it_is_solved(capsys):
    import bpy

    obj = _import()
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    obj.mocap_ik.target.rotation_euler.x += 0.5
    reports = Reports(capsys)
    reports.lines()
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    (line,) = reports.lines()
    assert "°" not in line and "rotation" not in line, line
    assert "solver iterations (all attempts)" in line, line
    obj.mocap_ik.use_orientation = True
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    (line,) = reports.lines()
    assert "rotation" in line and "°" in line, line


@requires_bpy
def test_bake_onto_a_static_target_says_why_and_what_to_do_last(capsys):
    import bpy

    obj = _import("LEFT_ARM")
    scene = bpy.context.scene
    scene.frame_set(289)  # the reach: the rest of the clip cannot get there with the shoulder fixed
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    target = obj.mocap_ik.target
    target.location.y -= 0.3
    reports = Reports(capsys)
    reports.lines()
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    lines = reports.lines()
    report = obj.mocap_ik.last_bake
    assert report.converged < report.frames / 2, (report.converged, report.frames)
    assert report.static_target
    assert lines[-1].startswith("Warning:") and "stands still" in lines[-1] and "Along the Hand's Path" in lines[-1]
    assert any(line.startswith("Warning: Baked") for line in lines), lines
    # A target that moves gets no such hint, even when frames fail.
    assert bpy.ops.mocap_ik.restore_original() == {'FINISHED'}
    target.keyframe_insert("location", frame=1)
    target.location.x += 0.05
    target.keyframe_insert("location", frame=480)
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    assert not obj.mocap_ik.last_bake.static_target
    assert not any("stands still" in line for line in reports.lines())


# --- the panels ------------------------------------------------------------------------------------------------

class Layout:
    """Records what a panel's draw() puts on the screen: (kind, shown text)."""

    def __init__(self, log: list) -> None:
        self.log = log
        self.alert = self.active = self.enabled = True
        self.use_property_split = self.use_property_decorate = False

    def _child(self, *_args, **_kwargs) -> Layout:
        return Layout(self.log)

    row = column = box = split = _child

    def label(self, text: str = "", icon: str = 'NONE') -> None:
        self.log.append(("label", text))

    def prop(self, data, name: str, text: str | None = None, **_kwargs) -> None:
        shown = data.bl_rna.properties[name].name if text is None else text
        self.log.append(("prop", shown))

    def prop_search(self, data, name: str, *_args, text: str | None = None, **_kwargs) -> None:
        self.prop(data, name, text=text)

    def operator(self, idname: str, text: str | None = None, **_kwargs) -> types.SimpleNamespace:
        import bpy

        module, name = idname.split(".")
        shown = getattr(getattr(bpy.ops, module), name).get_rna_type().name if text is None else text
        self.log.append(("operator", shown))
        return types.SimpleNamespace()

    def operator_menu_enum(self, idname: str, _prop: str, text: str = "", **_kwargs) -> None:
        self.log.append(("operator", text))


def _draw(name: str) -> list[tuple[str, str]]:
    import bpy

    from addon import panels

    cls = getattr(panels, name)
    log: list[tuple[str, str]] = []
    if cls.poll(bpy.context) if hasattr(cls, "poll") else True:
        cls.draw(types.SimpleNamespace(layout=Layout(log)), bpy.context)
    return log


def _texts() -> list[tuple[str, str]]:
    return [item for name in PANELS for item in _draw(name)]


def _report_shown() -> bool:
    return ("label", "Last bake") in _draw("VIEW3D_PT_mocap_ik_solve")


@requires_bpy
def test_panel_texts_fit_the_default_sidebar_width():
    import bpy

    from addon.panels import LINE_CHARS

    seen = list(_draw("VIEW3D_PT_mocap_ik"))  # nothing selected
    obj = _import("THORAX")
    obj.mocap_ik.use_orientation = True
    seen += _texts()
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    obj.mocap_ik.target.location.y -= 1.5  # out of reach on every frame: the longest report
    assert bpy.ops.mocap_ik.bake() == {'FINISHED'}
    seen += _texts()
    assert ("label", "The target stands still") in seen
    assert any(kind == "label" and text.startswith("Out of reach: ") for kind, text in seen)
    obj.mocap_ik.chain = 'CUSTOM'
    seen += _texts()
    too_long = sorted({text for _kind, text in seen if len(text) > LINE_CHARS})
    assert not too_long, f"cut at the default sidebar width: {too_long}"
    assert ("prop", "Iterations") in seen and ("operator", "Solve Frame") in seen


@requires_bpy
def test_panel_lists_the_chain_without_resolving_it_in_draw(monkeypatch):
    import bpy

    from addon.blender import rig

    obj = _import("THORAX")
    calls = []
    original = rig.resolve_chain
    monkeypatch.setattr(rig, "resolve_chain", lambda *a, **k: calls.append(1) or original(*a, **k))
    texts = _texts()
    assert not calls, "draw() resolved the chain"
    assert ("label", "Thorax:") in texts and ("label", "thorax") in texts and ("label", "lhand") in texts
    rows = {row.role: (row.bone, row.fixed) for row in obj.mocap_ik.chain_bones}
    assert rows["Clavicle"] == ("lclavicle", True) and rows["Shoulder"] == ("lhumerus", False), rows
    obj.mocap_ik.chain = 'LEFT_ARM'  # a change of settings updates the stored rows
    texts = _draw("VIEW3D_PT_mocap_ik")
    assert ("label", "Thorax:") not in texts and ("label", "Shoulder:") in texts
    assert bpy.context.object == obj


@requires_bpy
def test_the_target_active_shows_its_armature_in_the_panel():
    import bpy

    obj = _import("THORAX")
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    bpy.context.view_layer.objects.active = obj.mocap_ik.target
    texts = _texts()
    assert ("label", "Target of:") in texts and ("label", obj.name) in texts
    assert ("operator", "Solve Frame") in texts and ("operator", "Bake") in texts
    bpy.context.view_layer.objects.active = None
    assert ("label", "Select an armature") in _draw("VIEW3D_PT_mocap_ik")


@requires_bpy
def test_bake_report_follows_the_active_action():
    import bpy

    obj = _import()
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    assert not _report_shown()
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=40) == {'FINISHED'}
    assert _report_shown()
    texts = _draw("VIEW3D_PT_mocap_ik_solve")
    assert ("label", "40 / 40 converged") in texts, texts
    assert bpy.ops.mocap_ik.restore_original() == {'FINISHED'}
    assert not _report_shown(), "the report of a bake that is no longer played"
    assert bpy.ops.mocap_ik.bake(frame_start=1, frame_end=40) == {'FINISHED'}
    assert _report_shown()
    obj.animation_data.action = obj.mocap_ik.original_action  # the user picks another action
    assert not _report_shown()


# --- import: Detect Unit ---------------------------------------------------------------------------------------

@requires_bpy
def test_detect_unit_toggle_and_an_explicit_scale():
    import bpy

    def hand_height() -> float:
        obj = bpy.context.object
        return obj.data.bones["lhand"].head_local.length

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}  # detects centimetres
    detected = hand_height()
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE), use_detect_unit=True, scale=1.0) == {'FINISHED'}
    assert hand_height() == pytest.approx(detected)
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE), scale=0.02) == {'FINISHED'}  # a script's own scale
    assert hand_height() == pytest.approx(2 * detected)
    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE), use_detect_unit=False, scale=0.03) == {'FINISHED'}
    assert hand_height() == pytest.approx(3 * detected)


@requires_bpy
def test_target_along_the_path_samples_the_animation_even_with_live_follow_on():
    import bpy

    from addon.blender import animation

    obj = _import()
    scene = bpy.context.scene
    frames = [1, 100, 289]
    original = []
    for f in frames:
        scene.frame_set(f)
        original.append(np.array(obj.matrix_world @ obj.pose.bones["lhand"].tail))
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    obj.mocap_ik.target.location.z += 0.1  # live follow would pull the hand 10 cm off its path
    obj.mocap_ik.use_live = True
    try:
        assert bpy.ops.mocap_ik.add_target(placement='PATH') == {'FINISHED'}
        target = obj.mocap_ik.target
        curves = {fc.array_index: fc for fc in animation.iter_fcurves(target, target.animation_data.action)
                  if fc.data_path == "location"}
        keyed = np.array([[curves[i].evaluate(f) for i in range(3)] for f in frames])
    finally:
        obj.mocap_ik.use_live = False
    np.testing.assert_allclose(keyed, np.array(original), atol=1e-5,
                               err_msg="the keyed path is not the animated hand's (frames 1, 100, 289)")


@requires_bpy
def test_an_armature_not_imported_here_gets_its_chain_listed_by_the_first_operator():
    import bpy

    arm = bpy.data.armatures.new("snu_arm")
    obj = bpy.data.objects.new("snu_arm", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    parent = None
    for name, head, tail in (("thorax", (0, 0, 1.2), (0, 0, 1.45)), ("lclavicle", (0, 0, 1.45), (0.15, 0, 1.5)),
                             ("lhumerus", (0.15, 0, 1.5), (0.45, 0, 1.5)), ("lradius", (0.45, 0, 1.5), (0.7, 0, 1.5)),
                             ("lhand", (0.7, 0, 1.5), (0.8, 0, 1.5))):
        bone = arm.edit_bones.new(name)
        bone.head, bone.tail, bone.parent = head, tail, parent
        parent = bone
    bpy.ops.object.mode_set(mode='OBJECT')
    assert ("operator", "Find Chain") in _draw("VIEW3D_PT_mocap_ik")
    empty = bpy.data.objects.new("Goal", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.location = (0.6, 0.2, 1.4)
    obj.mocap_ik.target = empty
    assert bpy.ops.mocap_ik.solve_frame() == {'FINISHED'}
    texts = _draw("VIEW3D_PT_mocap_ik")
    assert ("operator", "Find Chain") not in texts and ("label", "lradius") in texts, texts
