# SPDX-License-Identifier: GPL-3.0-or-later
"""Core (bpy-free) parts of the export and the batch command."""

from __future__ import annotations

import numpy as np
import pytest

from addon.core import batch, bvh_export
from addon.core.bvh import parse_bvh
from addon.core.errors import MocapIKError
from addon.core.transforms import euler_to_matrix, rotation_angle

TEXT = ("HIERARCHY\r\nROOT  Hips \r\n{\r\n\tOFFSET 0 0 0\r\n\tCHANNELS 6 Xposition Yposition Zposition "
        "Zrotation Xrotation Yrotation\r\n\tEnd Site\r\n\t{\r\n\t\tOFFSET 0 1 0\r\n\t}\r\n}\r\n"
        "MOTION\r\nFrames:\t2\r\nFrame Time: .0333333\r\n1.0    2 3 -0.000000 5 6 \r\n\r\n7 8 9 10 11 12\r\n")


def test_split_source_keeps_the_text():
    layout = bvh_export.split_source(TEXT)
    assert layout.hierarchy == TEXT[:TEXT.index("MOTION")]
    assert layout.newline == "\r\n" and layout.frame_time_line == "Frame Time: .0333333"
    assert layout.rows == ["1.0    2 3 -0.000000 5 6 ", "7 8 9 10 11 12"]
    assert bvh_export.frames_line(layout.frames_line, 7) == "Frames:\t7"
    unedited = bvh_export.assemble_bvh(layout, bvh_export.format_rows(np.zeros((2, 6)), np.zeros((2, 6), bool),
                                                                      layout.rows))
    assert unedited == TEXT.replace("\r\n\r\n7", "\r\n7")  # only the blank line between rows goes
    assert bvh_export.split_source(TEXT.replace("}\r\nMOTION", "} MOTION")) is None


def test_format_rows_replaces_only_edited_tokens():
    rows = ["1.0    2 3", "4 5.50 6"]
    values = np.array([[0.1, 0.2, 0.3], [1 / 3, 0.5, 0.6]])
    edited = np.array([[False, False, False], [True, False, False]])
    out = bvh_export.format_rows(values, edited, rows)
    assert out == ["1.0    2 3", f"{1 / 3!r} 5.50 6"]
    assert float(out[1].split()[0]) == 1 / 3  # repr reads back to the same double
    assert bvh_export.format_rows(values, edited, None)[0] == "0.1 0.2 0.3"


@pytest.mark.parametrize("order", ["ZXY", "ZYX", "XYZ", "YZX"])
def test_merged_rotations_are_continuous_and_exact_where_untouched(order):
    """A joint spinning past 180 degrees: edited frames continue the source without 360 degree jumps."""
    f = 200
    t = np.linspace(0.0, 1.0, f)
    source = np.stack([400.0 * t - 30.0, 30.0 * np.sin(6 * t), 20.0 * np.cos(5 * t)], axis=1)  # degrees
    edited_deg = source + np.stack([10 * np.sin(9 * t), 5 * t, -8 * t], axis=1)
    rotations = euler_to_matrix(np.radians(edited_deg), order)
    mask = np.zeros(f, dtype=bool)
    mask[:40] = True  # a run at the start
    mask[90:150] = True  # one in the middle, across the 180 degree crossing
    out = bvh_export.merge_rotation_channels(source, order, rotations, mask)
    assert np.array_equal(out[~mask], source[~mask])
    np.testing.assert_allclose(np.degrees(rotation_angle(euler_to_matrix(np.radians(out[mask]), order),
                                                         rotations[mask])), 0.0, atol=1e-9)
    assert np.abs(np.diff(out, axis=0)).max() < 15.0  # source steps are ~2 degrees, edits add ~10 at a boundary
    np.testing.assert_allclose(out[mask], edited_deg[mask], atol=1e-9)  # the same Euler branch as the motion


def test_rotations_and_positions_differ():
    r = euler_to_matrix(np.radians([[10.0, 20.0, 30.0], [10.0, 20.0, 30.0]]), "ZXY")
    moved = r.copy()
    moved[1] = euler_to_matrix(np.radians([10.0, 20.0, 30.001]), "ZXY")
    assert bvh_export.rotations_differ(r, r.astype(np.float32)).tolist() == [False, False]
    assert bvh_export.rotations_differ(r, moved).tolist() == [False, True]
    p = np.array([[100.0, 2.0, 3.0], [100.0, 2.0, 3.0]])
    q = p.astype(np.float32).astype(np.float64)
    q[1, 2] += 0.01
    assert bvh_export.positions_differ(p, q, 170.0).tolist() == [False, True]


def test_exported_text_parses_back_to_the_values():
    layout = bvh_export.split_source(TEXT)
    values = parse_bvh(TEXT).motion.values.copy()
    edited = np.zeros(values.shape, dtype=bool)
    values[1, 3:] = [0.1 + 0.2, -1e-17, 359.99999999999994]
    edited[1, 3:] = True
    text = bvh_export.assemble_bvh(layout, bvh_export.format_rows(values, edited, layout.rows))
    again = parse_bvh(text)
    assert np.array_equal(again.motion.values, values) and not again.warnings


def test_batch_argument_values(tmp_path):
    assert batch.parse_vector("0, -0.05,0.03") == (0.0, -0.05, 0.03)
    for bad in ("1,2", "a,b,c", "1,2,nan"):
        with pytest.raises(batch.UsageError):
            batch.parse_vector(bad)
    assert batch.parse_frames("10:20") == (10, 20) and batch.parse_frames("5:") == (5, None)
    assert batch.parse_frames(":7") == (None, 7)
    for bad in ("10", "a:b", "9:3"):
        with pytest.raises(batch.UsageError):
            batch.parse_frames(bad)
    assert batch.parse_formats("json,BVH") == ("bvh", "json")
    with pytest.raises(batch.UsageError):
        batch.parse_formats("bvh,fbx")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for p in (tmp_path / "a" / "x.bvh", tmp_path / "a" / "y.BVH", tmp_path / "b" / "x.bvh"):
        p.write_text("")
    assert [p.name for p in batch.expand_inputs([str(tmp_path / "a")])] == ["x.bvh", "y.BVH"]
    assert len(batch.expand_inputs([str(tmp_path / "a" / "*.bvh"), str(tmp_path / "a" / "x.bvh")])) == 1
    with pytest.raises(batch.UsageError, match="same outputs"):
        batch.expand_inputs([str(tmp_path / "a"), str(tmp_path / "b")])
    with pytest.raises(batch.UsageError, match="no BVH files"):
        batch.expand_inputs([str(tmp_path / "c*.bvh")])


def test_target_csv():
    track = batch.parse_target_csv("frame,x,y,z,qw,qx,qy,qz\n# comment\n1,0,0,1,2,0,0,0\n3,1,0,1,1,0,0,0\n")
    assert track.frames.tolist() == [1.0, 3.0] and track.positions[1].tolist() == [1.0, 0.0, 1.0]
    assert track.quaternions[0].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert batch.parse_target_csv("1,0,0,0\n").quaternions is None
    for bad, msg in (("", "no rows"), ("1,2,3\n", "4 columns"), ("1,0,0,0\n1,0,0,0\n", "increase"),
                     ("1,0,0,0\n2,0,0,0,1,0,0,0\n", "columns"), ("1,0,0,0\n2,0,0,x\n", "line 2"),
                     ("1,0,0,0\n2,0,0,inf\n", "finite"), ("1,0,0,0,0,0,0,0\n", "zero length")):
        with pytest.raises(MocapIKError, match=msg):
            batch.parse_target_csv(bad)


def test_table():
    results = [{"clip": "a", "status": "ok", "report": {"frames": 10, "converged": 9, "max_position_error_mm": 0.5,
                                                         "max_orientation_error_deg": None},
                "timing": {"total_s": 1.25}},
               {"clip": "broken_clip", "status": "failed", "reason": "line 3: expected OFFSET"}]
    lines = batch.format_table(results).splitlines()
    assert lines[0].split() == ["clip", "status", "frames", "converged", "max", "mm", "max", "deg", "warnings",
                                "seconds", "reason"]
    assert lines[2].split() == ["a", "ok", "10", "9", "0.5000", "-", "0", "1.25"]
    assert lines[3].split()[:2] == ["broken_clip", "failed"] and lines[3].endswith("line 3: expected OFFSET")
    assert batch.count_statuses(results) == {"ok": 1, "failed": 1, "skipped": 0}


def test_shards_cover_the_list_once():
    items = list(range(23))
    for n in (1, 4, 23, 30):
        parts = [batch.shard(items, k, n) for k in range(1, n + 1)]
        assert sum(parts, []) == items and max(map(len, parts)) - min(map(len, parts)) <= 1
    assert batch.parse_shard("3/10") == (3, 10)
    for bad in ("0/3", "4/3", "a/b", "3"):
        with pytest.raises(batch.UsageError):
            batch.parse_shard(bad)


def test_merge_summaries_keeps_the_worked_entry():
    first = {"blender": "5.0.1", "wall_seconds": 2.0, "results": [
        {"input": "/a.bvh", "clip": "a", "status": "ok", "report": {"frames": 3}},
        {"input": "/b.bvh", "clip": "b", "status": "failed", "reason": "crash"}]}
    retry = {"wall_seconds": 1.0, "results": [
        {"input": "/a.bvh", "clip": "a", "status": "skipped", "report": {"frames": 3}},
        {"input": "/b.bvh", "clip": "b", "status": "ok", "report": {"frames": 5}}]}
    merged = batch.merge_summaries([first, retry])
    assert [(r["clip"], r["status"]) for r in merged["results"]] == [("a", "ok"), ("b", "ok")]
    assert (merged["ok"], merged["failed"], merged["summaries"], merged["blender"]) == (2, 0, 2, "5.0.1")
