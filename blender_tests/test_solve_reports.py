# SPDX-License-Identifier: GPL-3.0-or-later
"""What the solve found reaches every message, through the operators, in both solver modes: frames out of reach
(how far beyond), held by Max Lean (how far short), not converged (the first few), in scene frame numbers, one line
per finding, in the bake report, the status-bar message, the panel, the edit bake's report and the batch command's
JSON, progress line and summary."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from conftest import ROOT, requires_bpy
from helpers import last_report
from test_bake import _hand_track
from test_first_session import Reports, _draw

SAMPLE = ROOT / "sample_bvh" / "trial001_like_reach.bvh"
FIRST, LAST = 21, 28  # the baked frames: scene frames, not the solver's indices 0..7
FAR = np.array([0.0, -1.2, 0.0])  # metres: the hand path moved beyond what the THORAX chain reaches
LEAN = math.radians(5.0)  # a small Max Lean: the thorax is held at it chasing FAR
MODES = ("CLIP",)


def _armature(mode: str, chain: str, offset, **settings):
    """The sample with ``chain`` and ``mode`` set, and a target keyed on the hand path + ``offset`` over the range."""
    import bpy

    from addon.blender import animation
    from addon.blender.rig import resolve_chain

    assert bpy.ops.mocap_ik.import_bvh(filepath=str(SAMPLE)) == {'FINISHED'}
    obj = bpy.context.object
    obj.mocap_ik.chain, obj.mocap_ik.mode = chain, mode
    for name, value in settings.items():
        setattr(obj.mocap_ik, name, value)
    assert bpy.ops.mocap_ik.add_target() == {'FINISHED'}
    frames = np.arange(FIRST, LAST + 1)
    pos, rot = _hand_track(obj, resolve_chain(obj).hand, frames)
    animation.key_transform_path(obj.mocap_ik.target, frames, pos + offset, rot, name="TargetPath")
    return obj


def _names(text: str, frame: int) -> bool:
    """``text`` names scene frame ``frame`` ("frame 21", "frames 21, 22, ...")."""
    return re.search(rf"\bframes? {frame}\b", text) is not None


def _bake(obj, reports: Reports) -> tuple[dict, list[str]]:
    """Bake the range through the operator: its report and what it reported (the status bar shows the last)."""
    import bpy

    reports.lines()
    assert bpy.ops.mocap_ik.bake(frame_start=FIRST, frame_end=LAST) == {'FINISHED'}
    lines = reports.lines()
    report = last_report(obj)
    assert lines[:-1] == [f"Warning: {w}" for w in report["warnings"]], lines  # every line reported, in order
    return report, lines


def _panel(obj) -> list[str]:
    """The texts the Bake panel shows, with its findings unfolded."""
    from addon.panels import LINE_CHARS

    obj.mocap_ik.last_bake.show_findings = True
    texts = [text for _kind, text in _draw("VIEW3D_PT_mocap_ik_solve")]
    assert not [t for t in texts if len(t) > LINE_CHARS], texts
    return texts


def _shown(texts: list[str], line: str) -> bool:
    """The finding ``line`` is in the panel, wrapped over consecutive labels."""
    flat = "".join(texts).replace(" ", "")
    return line.replace(" ", "") in flat


@requires_bpy
@pytest.mark.parametrize("mode", MODES)
def test_a_bake_names_the_frames_out_of_reach_and_held_by_max_lean(mode, capsys):
    obj = _armature(mode, "THORAX", FAR, lean_limit=LEAN)
    report, lines = _bake(obj, Reports(capsys))
    warnings = report["warnings"]
    assert not any("frame index" in w for w in warnings), warnings  # scene frames only
    reach = [w for w in warnings if "out of reach or at its edge" in w]
    assert len(reach) == 1 and "mm beyond" in reach[0] and _names(reach[0], FIRST), warnings  # one line, not two
    lean = [w for w in warnings if "Max Lean" in w]
    assert len(lean) == 1 and "mm short" in lean[0] and _names(lean[0], FIRST), warnings
    assert report["unreachable_frames"] == list(range(FIRST, LAST + 1))
    # (kept once, typed: the frames as one run, not one entry per frame)
    runs = obj.mocap_ik.last_bake.unreachable_runs
    assert [(r.first, r.last) for r in runs] == [(FIRST, LAST)]
    assert report["held"] == LAST - FIRST + 1 and report["first_held_frames"][0] == FIRST, report
    assert 0.0 < report["max_held_short_mm"] <= report["max_position_error_mm"] + 1e-9
    status = lines[-1]
    assert status.startswith(f"Warning: Baked {LAST - FIRST + 1} frames (0 converged)"), status
    assert (f"{LAST - FIRST + 1} out of reach (up to {report['max_beyond_reach_mm']:.1f} mm beyond, first: frames "
            f"{FIRST}, {FIRST + 1}") in status, status
    if report["held"]:
        assert (f"{report['held']} held by Max Lean (up to {report['max_held_short_mm']:.1f} mm short, first: "
                f"frames {FIRST},") in status, status
    texts = _panel(obj)
    assert f"Out of reach: {LAST - FIRST + 1}" in texts and f"Findings ({len(warnings)})" in texts, texts
    assert (f"Held by Max Lean: {report['held']}" in texts) == bool(report["held"]), texts
    assert all(_shown(texts, w) for w in warnings), texts


@requires_bpy
@pytest.mark.parametrize("mode", MODES)
def test_frames_that_do_not_converge_are_named_with_the_first_few(mode, capsys):
    from addon.core.reports import frame_list

    obj = _armature(mode, "LEFT_ARM", np.array([0.0, -0.05, 0.03]), max_iterations=1)  # in reach, too few steps
    report, lines = _bake(obj, Reports(capsys))
    failed = report["not_converged_frames"]
    assert failed and not report["unreachable_frames"] and not report["held"], report
    (line,) = [w for w in report["warnings"] if "did not converge" in w]
    assert line.startswith(f"{len(failed)} of {LAST - FIRST + 1} frames") and _names(line, failed[0]), line
    assert lines[-1].endswith(f"; {len(failed)} not converged (first: {frame_list(failed)})"), lines[-1]
    texts = _panel(obj)
    assert "Not converged:" in texts and "Out of reach: 0" not in texts and _shown(texts, line), texts


@requires_bpy
@pytest.mark.parametrize("mode", MODES)
def test_an_edit_bake_reports_what_the_solve_found_per_run(mode, capsys):
    import bpy

    from addon.blender.rig import resolve_chain

    obj = _armature(mode, "THORAX", np.zeros(3), lean_limit=LEAN)
    bpy.context.scene.frame_set(FIRST)
    far = bpy.data.objects.new("Far", None)
    bpy.context.scene.collection.objects.link(far)
    far.location = tuple(np.array(obj.matrix_world @ obj.pose.bones[resolve_chain(obj).hand].tail) + FAR)
    runs = ((FIRST, LAST), (FIRST + 20, LAST + 20))
    for start, end in runs:
        far.select_set(True)
        bpy.context.view_layer.objects.active = obj
        assert bpy.ops.mocap_ik.add_edit(frame_start=start, frame_end=end, blend_in=1, blend_out=1) == {'FINISHED'}
    reports = Reports(capsys)
    reports.lines()
    assert bpy.ops.mocap_ik.bake_edits() == {'FINISHED'}
    lines = reports.lines()
    report = last_report(obj)
    assert lines[:-1] == [f"Warning: {w}" for w in report["warnings"]], lines
    findings = [w for w in report["warnings"] if w.startswith("frames ")]
    for start, end in runs:  # each run's findings with its own frames (the window's ends have weight 0)
        mine = [w for w in findings if w.startswith(f"frames {start + 1}-{end - 1}: ")]
        assert any("out of reach" in w and _names(w, start + 1) for w in mine), findings
        assert any("Max Lean" in w and "mm short" in w for w in mine), findings
    assert not any("frame index" in w for w in report["warnings"])
    assert lines[-1].startswith("Warning: Baked 2 edits:") and " out of reach (up to " in lines[-1], lines[-1]
    if report["held"]:
        assert f"{report['held']} held by Max Lean" in lines[-1], lines[-1]
    assert obj.mocap_ik.last_bake.findings.split("\n") == report["warnings"]


@requires_bpy
@pytest.mark.parametrize("mode", MODES)
def test_the_batch_command_carries_the_findings_per_clip(mode, tmp_path, capsys):
    from addon import cli

    out = tmp_path / "out"
    argv = ["bake", str(SAMPLE), "--chain", "THORAX", "--mode", mode, "--target-offset", ",".join(map(str, FAR)),
            "--frames", f"{FIRST}:{LAST}", "--set", f"lean_limit={LEAN}", "--format", "json", "--output", str(out),
            "--jobs", "0"]
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    result = json.loads((out / "trial001_like_reach.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["results"][0]["report"] == result["report"]
    warnings = result["report"]["warnings"]
    assert any("Max Lean" in w and _names(w, FIRST) for w in warnings), warnings
    assert sum("out of reach or at its edge" in w for w in warnings) == 1, warnings
    assert not any("frame index" in w for w in warnings), warnings
    assert f"trial001_like_reach: ok, {LAST - FIRST + 1} frames" in captured.err  # the progress line ...
    assert f"; {LAST - FIRST + 1} out of reach (up to " in captured.err, captured.err  # ... with the findings
    table = captured.out.split("findings:\n", 1)[1]  # the summary, below the table
    for w in warnings:
        assert f"  trial001_like_reach: {w}\n" in table, table


def test_solver_frame_indices_become_scene_frames_and_clauses_name_each_finding():
    from addon.core.batch import format_findings
    from addon.core.reports import finding_clauses, scene_frames

    frames = [101.0, 102.0, 103.0, 104.0, 110.5]
    assert scene_frames("3 of 5 frames x (first: frame index 2, up to 4 mm)", frames) == \
        "3 of 5 frames x (first: frame 103, up to 4 mm)"
    assert scene_frames("(frame index 0, 1, 4, ..., up to 1 mm)", frames) == "(frames 101, 102, 110.5, ..., up to 1 mm)"
    assert scene_frames("frame index 9", frames) == "frame index 9"  # not one of these frames: left as it is
    report = {"unreachable_frames": [5, 6, 7, 8, 9, 10], "max_beyond_reach_mm": 12.345, "held": 7,
              "max_held_short_mm": 3.0, "first_held_frames": [5, 6, 7, 8, 9], "not_converged_frames": [20]}
    assert finding_clauses(report) == ["6 out of reach (up to 12.3 mm beyond, first: frames 5, 6, 7, 8, 9, ...)",
                                       "7 held by Max Lean (up to 3.0 mm short, first: frames 5, 6, 7, 8, 9, ...)",
                                       "1 not converged (first: frame 20)"]
    assert finding_clauses({"not_converged_frames": [], "unreachable_frames": []}) == []
    results = [{"clip": "a", "report": {"warnings": ["w1", "w2"]}}, {"clip": "b", "report": None}]
    assert format_findings(results) == "findings:\n  a: w1\n  a: w2"
    assert format_findings(results[1:]) == ""


@requires_bpy
def test_what_the_add_on_keeps_on_an_armature_is_typed_not_json(capsys):
    """After an import, a bake and an export, no string the add-on keeps in ``obj.mocap_ik`` (at any depth) is
    JSON: the reports, the import record, the resolved chain and the markers are property groups."""
    import bpy

    obj = _armature("CLIP", "THORAX", FAR, lean_limit=LEAN)
    _bake(obj, Reports(capsys))
    assert obj.mocap_ik.source.version and obj.mocap_ik.resolved.valid and obj.mocap_ik.last_import.done

    def strings(group, where):
        for prop in group.bl_rna.properties:
            if prop.identifier == "rna_type":
                continue
            value = getattr(group, prop.identifier)
            if prop.type == 'STRING':
                yield where + prop.identifier, value
            elif prop.type == 'POINTER' and isinstance(value, bpy.types.PropertyGroup):
                yield from strings(value, f"{where}{prop.identifier}.")
            elif prop.type == 'COLLECTION':
                for k, item in enumerate(value):
                    yield from strings(item, f"{where}{prop.identifier}[{k}].")

    found = dict(strings(obj.mocap_ik, ""))
    assert "last_bake.findings" in found and "source.hierarchy" in found, sorted(found)
    looks_like_json = {k: v[:40] for k, v in found.items() if v.lstrip()[:1] in ("{", "[")}
    assert not looks_like_json, looks_like_json


@requires_bpy
@pytest.mark.parametrize("mode", MODES)
def test_frames_whose_rotation_the_chain_cannot_meet_with_the_position_name_the_orientation(mode, capsys):
    # the hand's own rotation kept while its position moves 20 cm along each axis, within the THORAX chain's reach:
    # the position alone is met there, not with the rotation
    obj = _armature(mode, "THORAX", np.array([0.2, -0.2, 0.2]), use_orientation=True)
    report, lines = _bake(obj, Reports(capsys))
    (line,) = [w for w in report["warnings"] if "do not meet the hand's rotation with its position" in w]
    failed = report["not_converged_frames"]
    assert failed and not report["unreachable_frames"] and not report["held"], report
    assert line.startswith(f"{len(failed)} of {LAST - FIRST + 1} frames") and _names(line, failed[0]), line
    assert "the rotation target is what holds the hand off" in line, line
    assert "lower the Rotation Weight, turn Orientation off, or raise Max Lean" in line, line
    assert not [w for w in report["warnings"] if "did not converge" in w], report["warnings"]
    assert _shown(_panel(obj), line)
    # without the rotation the same targets are met on every frame
    obj.mocap_ik.use_orientation = False
    report, _lines = _bake(obj, Reports(capsys))
    assert not report["not_converged_frames"] and not report["warnings"], report
