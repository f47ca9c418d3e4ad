# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH parser and writer tests (numpy only: this file never imports bpy)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from addon.core.bvh import MAX_DEPTH, BvhData, load_bvh, parse_bvh
from addon.core.bvh_writer import format_bvh
from addon.core.errors import BvhParseError
from addon.core.skeleton import (
    CHANNEL_NAMES,
    Joint,
    Motion,
    Skeleton,
    end_positions,
    guess_unit,
    joint_positions,
    world_transforms,
)

REPO = Path(__file__).resolve().parent.parent
SAMPLES = REPO / "sample_bvh"
SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "bvh"

# A small valid file; the malformed cases below edit it by (1-based) line number.
BASE_LINES = [
    "HIERARCHY",                                                                      # 1
    "ROOT Hips",                                                                      # 2
    "{",                                                                              # 3
    "\tOFFSET 0 0 0",                                                                 # 4
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",       # 5
    "\tJOINT Chest",                                                                  # 6
    "\t{",                                                                            # 7
    "\t\tOFFSET 0 10 0",                                                              # 8
    "\t\tCHANNELS 3 Zrotation Xrotation Yrotation",                                   # 9
    "\t\tEnd Site",                                                                   # 10
    "\t\t{",                                                                          # 11
    "\t\t\tOFFSET 0 5 0",                                                             # 12
    "\t\t}",                                                                          # 13
    "\t}",                                                                            # 14
    "}",                                                                              # 15
    "MOTION",                                                                         # 16
    "Frames: 2",                                                                      # 17
    "Frame Time: 0.033333",                                                           # 18
    "0 90 0 0 0 0 1 2 3",                                                             # 19
    "0 91 0 0 0 0 4 5 6",                                                             # 20
]
BASE = "\n".join(BASE_LINES) + "\n"


def edit(**changes: str | None) -> str:
    """BASE with lines replaced: ``edit(l9="...")`` replaces line 9; None deletes it; "\\n" may add lines."""
    lines = list(BASE_LINES)
    for key in sorted(changes, key=lambda k: -int(k[1:])):  # from the bottom, so numbers stay valid
        n = int(key[1:]) - 1
        if changes[key] is None:
            del lines[n]
        else:
            lines[n:n + 1] = changes[key].split("\n")
    return "\n".join(lines) + "\n"


def deep_text(depth: int) -> str:
    """A chain of ``depth`` nested joints (the ROOT counts as one)."""
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Xrotation Yrotation Zrotation"]
    for i in range(1, depth):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    lines += ["}"] * depth + ["MOTION", "Frames: 1", "Frame Time: 0.1", " ".join(["0"] * (depth + 2))]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Valid inline texts


def test_base_parses() -> None:
    data = parse_bvh(BASE)
    assert isinstance(data, BvhData)
    sk, m = data.skeleton, data.motion
    assert sk.names == ("Hips", "Chest")
    assert [j.parent for j in sk.joints] == [-1, 0]
    assert sk.joints[0].channels == CHANNEL_NAMES[:3] + ("Zrotation", "Xrotation", "Yrotation")
    assert sk.joints[0].end_site is None
    np.testing.assert_array_equal(sk.joints[1].end_site, [0, 5, 0])
    np.testing.assert_array_equal(sk.joints[1].offset, [0, 10, 0])
    assert m.values.dtype == np.float64 and m.values.shape == (2, 9) and m.values.flags.c_contiguous
    np.testing.assert_array_equal(m.values[1], [0, 91, 0, 0, 0, 0, 4, 5, 6])
    assert m.frame_time == 0.033333
    assert data.warnings == ()


@pytest.mark.parametrize("eol", ["\n", "\r\n", "\r", "mixed"], ids=["LF", "CRLF", "CR", "mixed"])
def test_line_endings_whitespace_and_numbers(eol: str) -> None:
    lines = [
        "HIERARCHY", "", "ROOT\tHips  ", "{", "  OFFSET\t0.0  0.0\t0.0 ", "CHANNELS 6 Xposition Yposition Zposition "
        "Zrotation Xrotation Yrotation ", "\t", "End Site ", "{", "OFFSET 1e-032 -.5 +2.", "}", "}", "", "MOTION",
        "Frames:\t3", "Frame Time:    .0083333", "", " 1e-032\t2.5E+01 -0 .5 -1.25e2 7 ", "", "1 2 3 4 5 6\t",
        "\t1  2   3    4 5 6", "", "",
    ]
    if eol == "mixed":
        text = "".join(line + ("\r\n" if i % 3 == 0 else "\n" if i % 3 == 1 else "\r") for i, line in enumerate(lines))
    else:
        text = eol.join(lines)
    data = parse_bvh(text)
    assert data.motion.values.shape == (3, 6)
    np.testing.assert_array_equal(data.motion.values[0], [1e-32, 25.0, 0.0, 0.5, -125.0, 7.0])
    assert data.motion.frame_time == 0.0083333
    np.testing.assert_array_equal(data.skeleton.joints[0].end_site, [1e-32, -0.5, 2.0])
    assert data.warnings == ()


def test_line_numbers_count_crlf_and_cr_once() -> None:
    text = edit(l20="0 91 0 0 0 0 4 x 6")
    for eol in ("\r\n", "\r"):
        with pytest.raises(BvhParseError) as err:
            parse_bvh(text.replace("\n", eol))
        assert err.value.line == 20


def test_names_with_spaces_and_colons() -> None:
    text = edit(l2="ROOT mixamorig:Hips", l6="\tJOINT  Left Arm  ")
    sk = parse_bvh(text).skeleton
    assert sk.names == ("mixamorig:Hips", "Left Arm")
    assert sk.index("Left Arm") == 1


def test_brace_on_the_name_line() -> None:
    text = edit(l2="ROOT Hips {", l3=None)
    assert parse_bvh(text).skeleton.names == ("Hips", "Chest")


def test_channel_names_are_case_insensitive() -> None:
    text = edit(l5="CHANNELS 6 XPOSITION yposition ZPosition zROTATION XRotation yrotation")
    assert parse_bvh(text).skeleton.joints[0].channels == (
        "Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")


def test_any_channel_count_and_order() -> None:
    text = edit(l5="CHANNELS 2 Yrotation Zposition", l9="CHANNELS 0",
                l19="1 2", l20="3 4")
    data = parse_bvh(text)
    assert data.skeleton.joints[0].channels == ("Yrotation", "Zposition")
    assert data.skeleton.joints[1].channels == ()
    assert data.skeleton.joints[0].rotation_order == "Y"
    assert data.motion.values.shape == (2, 2)
    # A non-root joint with six channels in an unusual order, positions last.
    text = edit(l9="CHANNELS 6 Xrotation Zrotation Yrotation Zposition Xposition Yposition",
                l19="0 0 0 0 0 0 1 2 3 4 5 6", l20="0 0 0 0 0 0 1 2 3 4 5 6")
    j = parse_bvh(text).skeleton.joints[1]
    assert j.rotation_order == "XZY" and j.has_position


def test_multiple_roots() -> None:
    extra = ["ROOT Prop", "{", "OFFSET 1 2 3", "CHANNELS 3 Xposition Yposition Zposition", "}"]
    lines = BASE_LINES[:15] + extra + BASE_LINES[15:18] + ["0 90 0 0 0 0 1 2 3 7 8 9", "0 91 0 0 0 0 4 5 6 7 8 9"]
    data = parse_bvh("\n".join(lines))
    assert data.skeleton.names == ("Hips", "Chest", "Prop")
    assert [j.parent for j in data.skeleton.joints] == [-1, 0, -1]
    pos = joint_positions(data.skeleton, data.motion.values)
    np.testing.assert_allclose(pos[:, 2], [[7, 8, 9], [7, 8, 9]])


@pytest.mark.parametrize("rows, header", [(3, 2), (1, 2)])
def test_frames_disagreeing_with_rows_warns(rows: int, header: int) -> None:
    text = edit(l20="\n".join(["0 91 0 0 0 0 4 5 6"] * (rows - 1)) if rows > 1 else None)
    data = parse_bvh(text)
    assert data.motion.frame_count == rows
    assert len(data.warnings) == 1
    assert str(header) in data.warnings[0] and str(rows) in data.warnings[0]
    assert data.warnings[0].startswith("line 17:")


def test_byte_order_mark_is_ignored() -> None:
    assert parse_bvh("\ufeff" + BASE).skeleton.names == ("Hips", "Chest")


def test_error_has_source_prefix() -> None:
    with pytest.raises(BvhParseError, match=r"^walk\.bvh: line 1: ") as err:
        parse_bvh("", source="walk.bvh")
    assert err.value.source == "walk.bvh"


# ---------------------------------------------------------------------------------------------
# Malformed texts: (id, text, expected line, fragment of the message)

MALFORMED = [
    ("empty", "", 1, "empty file"),
    ("whitespace only", " \n\t\r\n\n", 1, "empty file"),
    ("binary NUL", "HIERARCHY\x00\x01\x02", 1, "binary"),
    ("not HIERARCHY", edit(l1="HIERARCHIE"), 1, "not a BVH file: a BVH text starts with HIERARCHY, found 'HIERARCHIE'"),
    ("a text file", "# notes\nHIERARCHY\n", 1, "not a BVH file: a BVH text starts with HIERARCHY, found '#'"),
    ("cut in a channel name", "\n".join(BASE_LINES[:8] + ["CHANNELS 3 Zrotation Xrotation Yrot"]), 9,
     "the file ends inside its HIERARCHY (line 9): is it truncated? (unknown channel name 'Yrot'"),
    ("cut in an OFFSET", "\n".join(BASE_LINES[:7] + ["OFFSET 0 10"]), 8,
     "the file ends inside its HIERARCHY (line 8): is it truncated? (expected 3 numbers after OFFSET"),
    ("ROOT missing", edit(l2="JOINT Hips"), 2, "expected ROOT"),
    ("ROOT without name", edit(l2="ROOT"), 2, "expected a joint name"),
    ("missing open brace", edit(l3=None), 3, "expected '{' after ROOT"),
    ("missing open brace End Site", edit(l11=None), 11, "expected '{' after End"),
    ("missing close brace", edit(l15=None), 15, "expected '}' to close joint 'Hips'"),
    ("missing inner close brace", edit(l14=None), 15, "expected '}' to close joint 'Hips'"),
    ("extra close brace", edit(l15="}\n}"), 16, "expected ROOT or MOTION, found '}'"),
    ("unknown keyword", edit(l9="CHANNELZ 3 Zrotation Xrotation Yrotation"), 9, "unknown keyword 'CHANNELZ'"),
    ("unknown keyword in End Site", edit(l12="OFSET 0 5 0"), 12, "unknown keyword 'OFSET'"),
    ("End without Site", edit(l10="End"), 10, "expected 'End Site'"),
    ("unknown channel", edit(l9="CHANNELS 3 Zrotation Xrotation Wrotation"), 9, "unknown channel name 'Wrotation'"),
    ("duplicate channel", edit(l9="CHANNELS 3 Zrotation Xrotation Zrotation"), 9, "duplicate channel"),
    ("channel count too high", edit(l9="CHANNELS 4 Zrotation Xrotation Yrotation"), 9, "expected 4 channel names"),
    ("channel count too low", edit(l9="CHANNELS 2 Zrotation Xrotation Yrotation"), 9, "expected 2 channel names"),
    ("channel count not a number", edit(l9="CHANNELS three Zrotation"), 9, "expected a channel count"),
    ("missing OFFSET", edit(l8=None), 13, "expected OFFSET in joint 'Chest'"),
    ("missing CHANNELS", edit(l9=None), 13, "expected CHANNELS in joint 'Chest'"),
    ("duplicate OFFSET", edit(l9="OFFSET 0 1 0"), 9, "duplicate OFFSET"),
    ("OFFSET short", edit(l8="OFFSET 0 10"), 8, "expected 3 numbers after OFFSET"),
    ("OFFSET non-numeric", edit(l8="OFFSET 0 abc 0"), 8, "expected a number in OFFSET"),
    ("OFFSET NaN", edit(l8="OFFSET 0 nan 0"), 8, "expected a finite number in OFFSET"),
    ("OFFSET inf", edit(l12="OFFSET 0 -inf 0"), 12, "expected a finite number in OFFSET"),
    ("duplicate joint name", edit(l6="JOINT Hips"), 6, "duplicate joint name 'Hips'"),
    ("nesting too deep", deep_text(MAX_DEPTH + 1), 6 + 4 * (MAX_DEPTH - 1), f"deeper than {MAX_DEPTH}"),
    ("unexpected end in hierarchy", "\n".join(BASE_LINES[:9]), 9,
     "the file ends inside its HIERARCHY (line 9): is it truncated? (expected '}' to close joint 'Chest'"),
    ("missing MOTION", edit(l16=None), 16, "expected ROOT or MOTION, found 'Frames:'"),
    ("text after MOTION", edit(l16="MOTION 2"), 16, "expected 'Frames:'"),
    ("missing Frames", edit(l17=None), 17, "expected 'Frames: <value>'"),
    ("Frames not a number", edit(l17="Frames: two"), 17, "expected a whole number of frames"),
    ("Frames fractional", edit(l17="Frames: 2.5"), 17, "expected a whole number of frames"),
    ("zero frames", edit(l17="Frames: 0"), 17, "zero frames"),
    ("negative frames", edit(l17="Frames: -3"), 17, "expected at least 1 frame"),
    ("missing Frame Time", edit(l18=None), 18, "expected 'Frame Time: <value>'"),
    ("Frame Time not a number", edit(l18="Frame Time: fast"), 18, "expected a number of seconds"),
    ("zero frame time", edit(l18="Frame Time: 0.0"), 18, "expected a frame time > 0"),
    ("negative frame time", edit(l18="Frame Time: -0.01"), 18, "expected a frame time > 0"),
    ("NaN frame time", edit(l18="Frame Time: nan"), 18, "expected a frame time > 0"),
    ("no rows", edit(l19=None, l20=None), 18, "found none"),
    ("motion non-numeric", edit(l20="0 91 0 0 0 0 4 x 6"), 20, "expected a number, found 'x'"),
    ("motion NaN", edit(l19="0 90 0 0 0 0 1 2 NaN"), 19, "expected a finite number, found 'NaN'"),
    ("motion inf", edit(l20="0 91 0 0 0 0 4 -inf 6"), 20, "expected a finite number, found '-inf'"),
    ("row too short", edit(l19="0 90 0 0 0 0 1 2"), 19, "row of wrong length: expected 9 values"),
    ("row too long", edit(l19="0 90 0 0 0 0 1 2 3 4"), 19, "row of wrong length: expected 9 values"),
    ("last row too long", edit(l20="0 91 0 0 0 0 4 5 6 7"), 20, "row of wrong length: expected 9 values"),
    ("the only row incomplete", edit(l19="0 90 0 0", l20=None), 19,
     "incomplete final row: expected 9 values, found 4"),
    ("motion too big for memory", edit(l17="Frames: 1000000000000000"), 17, "too large for memory"),
]


@pytest.mark.parametrize("text, line, fragment", [c[1:] for c in MALFORMED], ids=[c[0] for c in MALFORMED])
def test_malformed_raises_with_line(text: str, line: int, fragment: str) -> None:
    with pytest.raises(BvhParseError) as err:
        parse_bvh(text)
    assert err.value.line == line, str(err.value)
    assert fragment in err.value.message, str(err.value)
    assert str(err.value).startswith(f"line {line}: ")


def test_depth_limit_is_inclusive() -> None:
    assert len(parse_bvh(deep_text(MAX_DEPTH)).skeleton) == MAX_DEPTH


def test_memory_limit_is_checked_on_the_rows() -> None:
    with pytest.raises(BvhParseError, match="too large for memory") as err:
        parse_bvh(BASE, memory_limit=100)
    assert err.value.line == 17
    parse_bvh(BASE, memory_limit=2 * 9 * 8)


# ---------------------------------------------------------------------------------------------
# load_bvh (files written to pytest's tmp_path, never into the repo)


def test_load_bvh_reads_bytes(tmp_path: Path) -> None:
    path = tmp_path / "base.bvh"
    path.write_bytes(BASE.replace("\n", "\r\n").encode())
    data = load_bvh(path)
    assert data.skeleton.names == ("Hips", "Chest")


BINARY_PAYLOADS = [b"HIERARCHY\nROOT \x00\x00\x01", bytes(range(256)) * 4, b"\x89PNG\r\n\x1a\n\xff\xfe"]


@pytest.mark.parametrize("payload", BINARY_PAYLOADS, ids=["NUL", "all bytes", "PNG-like"])
def test_load_bvh_binary_is_line_1(tmp_path: Path, payload: bytes) -> None:
    path = tmp_path / "bin.bvh"
    path.write_bytes(payload)
    with pytest.raises(BvhParseError, match="binary") as err:
        load_bvh(path)
    assert err.value.line == 1 and err.value.source == "bin.bvh"


def test_load_bvh_latin1_names_warn(tmp_path: Path) -> None:
    path = tmp_path / "latin.bvh"
    path.write_bytes(edit(l6="JOINT Épaule").encode("latin-1"))
    data = load_bvh(path)
    assert data.skeleton.names[1] == "Épaule"
    assert any("Latin-1" in w and w.startswith("line 6:") for w in data.warnings)


def test_load_bvh_missing_file(tmp_path: Path) -> None:
    with pytest.raises(BvhParseError, match="cannot read") as err:
        load_bvh(tmp_path / "nope.bvh")
    assert err.value.line == 0


def test_load_bvh_file_too_big(tmp_path: Path) -> None:
    path = tmp_path / "base.bvh"
    path.write_text(BASE)
    with pytest.raises(BvhParseError, match="file too large for memory"):
        load_bvh(path, memory_limit=len(BASE))


# ---------------------------------------------------------------------------------------------
# format_bvh


def _random_data(seed: int) -> tuple[Skeleton, Motion]:
    rng = np.random.default_rng(seed)
    joints = [Joint("Root Joint", -1, rng.normal(size=3), ("Zposition", "Xposition", "Yposition", "Yrotation")),
              Joint("mixamorig:Spine", 0, rng.normal(size=3) * 1e-7, ("Zrotation", "Xrotation", "Yrotation"),
                    rng.normal(size=3)),
              Joint("b", 1, rng.normal(size=3) * 1e5, ()),
              Joint("Prop", -1, np.zeros(3), ("Xrotation",), np.array([0.0, 1e-300, -0.0]))]
    sk = Skeleton(tuple(joints))
    values = rng.normal(size=(7, sk.channel_count)) * np.logspace(-30, 30, sk.channel_count)
    return sk, Motion(1.0 / 120.0, values)


def _assert_same(a: BvhData, b: BvhData, atol: float = 1e-9) -> None:
    assert a.skeleton.names == b.skeleton.names
    for ja, jb in zip(a.skeleton.joints, b.skeleton.joints, strict=True):
        assert ja.parent == jb.parent and ja.channels == jb.channels
        np.testing.assert_allclose(ja.offset, jb.offset, rtol=0, atol=atol)
        assert (ja.end_site is None) == (jb.end_site is None)
        if ja.end_site is not None:
            np.testing.assert_allclose(ja.end_site, jb.end_site, rtol=0, atol=atol)
    np.testing.assert_allclose(a.motion.values, b.motion.values, rtol=0, atol=atol)
    assert a.motion.frame_time == pytest.approx(b.motion.frame_time, rel=1e-15)


def test_format_round_trip_is_exact() -> None:
    sk, m = _random_data(1)
    back = parse_bvh(format_bvh(sk, m))
    _assert_same(BvhData(sk, m, ()), back, atol=0.0)


def test_format_reorders_to_depth_first() -> None:
    joints = (Joint("r", -1, np.zeros(3), ("Xrotation",)), Joint("a", 0, np.ones(3), ("Yrotation",)),
              Joint("b", 0, np.ones(3), ("Zrotation",)), Joint("a1", 1, np.ones(3), ("Xposition",)))
    sk = Skeleton(joints)
    m = Motion(0.5, np.array([[1.0, 2.0, 3.0, 4.0]]))
    back = parse_bvh(format_bvh(sk, m))
    assert back.skeleton.names == ("r", "a", "a1", "b")
    np.testing.assert_array_equal(back.motion.values, [[1.0, 2.0, 4.0, 3.0]])


def test_format_precision() -> None:
    text = format_bvh(*_random_data(2), precision=3)
    assert "Frame Time: 0.008333333333333333" in text
    row = text.rstrip("\n").split("\n")[-1].split()
    assert all(len(v.split(".")[1]) == 3 for v in row)


def test_format_rejects_bad_shape() -> None:
    sk, m = _random_data(3)
    with pytest.raises(ValueError, match="shape"):
        format_bvh(sk, Motion(0.1, m.values[:, :-1]))


# ---------------------------------------------------------------------------------------------
# The real files in ../shared/bvh (see PROVENANCE.md there)

# name: (joints, end sites, data rows, channels, fps, unit)
SHARED_FILES = {
    "cmu_cgspeed_01_01_delfem2.bvh": (31, 7, 2752, 96, 120.0, "CMU"),
    "cmu_max_131_01_bvh11.bvh": (31, 7, 994, 96, 120.0, "CMU"),
    "snu_trial001.bvh": (19, 5, 3228, 60, 119.88, "cm"),
    "bandai2_wave-left-hand_normal_001.bvh": (22, 5, 197, 132, 30.0, "cm"),
    "vicon_daito_ofxbvh.bvh": (32, 7, 600, 192, 60.0, "cm"),
    "pymo_av8walk.bvh": (23, 7, 1064, 72, 120.0, "in"),
    "assimp_boxing_toes.bvh": (21, 5, 3070, 66, 100.0, "cm"),
    "mocapbank_bvhpython.bvh": (19, 5, 455, 60, 30.0, "cm"),
    "biovision_example1_bvhio.bvh": (18, 5, 2, 57, 30.0, "in"),
}


@pytest.fixture(scope="module")
def shared() -> dict[str, BvhData]:
    """Every shared file, parsed once for this module (skips when ../shared/bvh is absent)."""
    if not SHARED.is_dir():
        pytest.skip(f"shared BVH files not found at {SHARED}")
    missing = [n for n in SHARED_FILES if not (SHARED / n).is_file()]
    if missing:
        pytest.skip(f"shared BVH files missing: {missing}")
    return {name: load_bvh(SHARED / name) for name in SHARED_FILES}


@pytest.mark.parametrize("name", list(SHARED_FILES))
def test_shared_file_counts(shared: dict[str, BvhData], name: str) -> None:
    joints, ends, rows, channels, fps, _ = SHARED_FILES[name]
    data = shared[name]
    sk = data.skeleton
    assert len(sk) == joints
    assert sum(j.end_site is not None for j in sk.joints) == ends
    assert sk.channel_count == channels
    assert data.motion.values.shape == (rows, channels)
    assert data.motion.fps == pytest.approx(fps, rel=1e-3)
    assert np.isfinite(data.motion.values).all()
    assert all(set(j.channels) <= set(CHANNEL_NAMES) for j in sk.joints)
    if name != "assimp_boxing_toes.bvh":
        assert data.warnings == ()


def test_shared_assimp_warns_3069_vs_3070(shared: dict[str, BvhData]) -> None:
    (warning,) = shared["assimp_boxing_toes.bvh"].warnings
    assert "3069" in warning and "3070" in warning


@pytest.mark.parametrize("name", list(SHARED_FILES))
def test_shared_guess_unit(shared: dict[str, BvhData], name: str) -> None:
    assert guess_unit(shared[name].skeleton)[0] == SHARED_FILES[name][5]


@pytest.mark.parametrize("name", list(SHARED_FILES))
def test_shared_round_trip(shared: dict[str, BvhData], name: str) -> None:
    data = shared[name]
    _assert_same(data, parse_bvh(format_bvh(data.skeleton, data.motion)))


def test_shared_rotation_orders(shared: dict[str, BvhData]) -> None:
    orders = [j.rotation_order for j in shared["cmu_max_131_01_bvh11.bvh"].skeleton.joints]
    assert orders.count("ZYX") == 19 and orders.count("ZXY") == 12
    assert {j.rotation_order for j in shared["pymo_av8walk.bvh"].skeleton.joints} == {"XYZ"}


def _rest_values(sk: Skeleton) -> np.ndarray:
    """One MOTION row: zero rotations, position channels equal to the joint's OFFSET."""
    row = np.zeros((1, sk.channel_count))
    for i, j in enumerate(sk.joints):
        for axis in range(3):
            col = sk.channel_column(i, CHANNEL_NAMES[axis])
            if col is not None:
                row[0, col] = j.offset[axis]
    return row


def _cumulative_offsets(sk: Skeleton) -> np.ndarray:
    out = np.zeros((len(sk), 3))
    for i, j in enumerate(sk.joints):
        out[i] = j.offset + (out[j.parent] if j.parent >= 0 else 0.0)
    return out


@pytest.mark.parametrize("name", list(SHARED_FILES))
def test_shared_rest_fk_reproduces_offsets(shared: dict[str, BvhData], name: str) -> None:
    sk = shared[name].skeleton
    np.testing.assert_allclose(joint_positions(sk, _rest_values(sk))[0], _cumulative_offsets(sk), atol=1e-9)


# ---------------------------------------------------------------------------------------------
# The generated samples in sample_bvh/

# name: (joints, rotation order, left-hand joint carrying the End Site, unit)
SAMPLE_FILES = {
    "trial001_like_reach.bvh": (19, "ZXY", "lhand", "cm"),
    "cmu_like_tpose_reach.bvh": (31, "ZYX", "LeftHandIndex1", "CMU"),
    "makehuman_like_twist_reach.bvh": (30, "ZXY", "wrist.L", "cm"),
    "rigify_like_twist_reach.bvh": (30, "XYZ", "DEF-hand.L", "cm"),
    "game_like_twist_reach.bvh": (26, "ZXY", "hand_l", "cm"),
}
#: The toe joints of each sample (they stay planted).
SAMPLE_TOES = {"trial001_like_reach.bvh": ("ltoes", "rtoes"),
               "cmu_like_tpose_reach.bvh": ("LeftToeBase", "RightToeBase"),
               "makehuman_like_twist_reach.bvh": ("toe1-1.L", "toe1-1.R"),
               "rigify_like_twist_reach.bvh": ("DEF-toe.L", "DEF-toe.R"),
               "game_like_twist_reach.bvh": ("ball_l", "ball_r")}


@pytest.fixture(scope="module")
def samples() -> dict[str, BvhData]:
    return {name: load_bvh(SAMPLES / name) for name in SAMPLE_FILES}


@pytest.mark.parametrize("name", list(SAMPLE_FILES))
def test_sample_structure(samples: dict[str, BvhData], name: str) -> None:
    joints, order, _, unit = SAMPLE_FILES[name]
    data = samples[name]
    sk = data.skeleton
    assert len(sk) == joints
    assert {j.rotation_order for j in sk.joints} == {order}
    assert sk.joints[0].channels == ("Xposition", "Yposition", "Zposition") + tuple(f"{a}rotation" for a in order)
    assert all(len(j.channels) == 3 for j in sk.joints[1:])
    assert data.motion.fps == pytest.approx(120.0, rel=1e-12)
    assert 3.0 <= data.motion.frame_count / data.motion.fps <= 6.0
    assert guess_unit(sk)[0] == unit
    assert (SAMPLES / name).stat().st_size < 1_000_000
    assert data.warnings == ()


def test_sample_trial001_structure(samples: dict[str, BvhData]) -> None:
    sk = samples["trial001_like_reach.bvh"].skeleton
    assert sk.names == ("pelvis", "lfemur", "ltibia", "lfoot", "ltoes", "rfemur", "rtibia", "rfoot", "rtoes",
                        "thorax", "head", "lclavicle", "lhumerus", "lradius", "lhand",
                        "rclavicle", "rhumerus", "rradius", "rhand")
    # Arms hang along -Y in the rest offsets.
    for name in ("lradius", "lhand", "rradius", "rhand"):
        off = sk.joints[sk.index(name)].offset
        assert off[1] < 0 and abs(off[0]) < 1e-12 and abs(off[2]) < 1e-12


def test_sample_cmu_structure(samples: dict[str, BvhData]) -> None:
    sk = samples["cmu_like_tpose_reach.bvh"].skeleton
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        for name in ("ForeArm", "Hand"):
            off = sk.joints[sk.index(side + name)].offset
            assert sign * off[0] > 0 and abs(off[1]) < 1e-12 and abs(off[2]) < 1e-12
    for name in ("LHipJoint", "RHipJoint", "LeftShoulder", "RightShoulder", "LThumb", "RThumb"):
        assert sk.index(name) > 0


@pytest.mark.parametrize("name", list(SAMPLE_FILES))
def test_sample_left_arm_reaches_forward(samples: dict[str, BvhData], name: str) -> None:
    _, _, hand, _ = SAMPLE_FILES[name]
    data = samples[name]
    sk = data.skeleton
    metres = guess_unit(sk)[1]
    world = world_transforms(sk, data.motion.values)
    tip = end_positions(sk, world)[sk.index(hand)] * metres  # (F, 3), Y up, +Z forward
    forward = tip[:, 2] - tip[0, 2]
    assert forward.max() > 0.15, f"{name}: the left hand moves forward by only {forward.max():.3f} m"
    # ... and comes back (the reach is forward *and back*), smoothly (no jumps between frames).
    assert forward[-1] < 0.05
    assert np.abs(np.diff(tip, axis=0)).max() < 0.02
    # The feet stay planted while the pelvis shifts weight.
    pos = joint_positions(sk, data.motion.values) * metres
    for foot in SAMPLE_TOES[name]:
        assert np.ptp(pos[:, sk.index(foot)], axis=0).max() < 1e-4
    assert np.ptp(pos[:, 0, 0]) > 0.02  # the pelvis does move sideways


@pytest.mark.parametrize("name", list(SAMPLE_FILES))
def test_sample_rest_fk_and_round_trip(samples: dict[str, BvhData], name: str) -> None:
    data = samples[name]
    sk = data.skeleton
    np.testing.assert_allclose(joint_positions(sk, _rest_values(sk))[0], _cumulative_offsets(sk), atol=1e-9)
    _assert_same(data, parse_bvh(format_bvh(sk, data.motion)))


def test_samples_match_the_generator(samples: dict[str, BvhData]) -> None:
    from tools.make_samples import SAMPLES as GENERATED
    from tools.make_samples import make_clip

    def zeros(text: str) -> str:
        # the sign of a value that prints as zero (+-1e-17) follows the last bit of the platform's libm and numpy
        # (the game sample differs there between pip numpy 1.26 and Debian's): that sign is not compared
        return re.sub(r"(?<![\d.])-(0\.0+)(?![\d])", r"\1", text)

    for name, kind in GENERATED:
        data = samples[name]
        assert zeros((SAMPLES / name).read_text(encoding="utf-8")) == zeros(make_clip(data.motion.frame_count, kind))


def test_fast_number_path_gives_the_same_doubles_as_float():
    """The vectorised MOTION reader must agree bit for bit with float() on plain decimals."""
    from addon.core.bvh_numbers import plain_values

    rng = np.random.default_rng(7)
    accepted = 0
    for trial in range(200):
        width = int(rng.integers(1, 12))
        rows = int(rng.integers(1, 30))
        tokens = []
        for _ in range(rows * width):
            digits = int(rng.integers(1, 15))
            decimals = int(rng.integers(0, digits + 1))
            mant = "".join(str(d) for d in rng.integers(0, 10, digits))
            tok = (mant[:digits - decimals] or "") + ("." + mant[digits - decimals:] if decimals else "")
            if tok.startswith("."):
                tok = ("0" if rng.random() < 0.5 else "") + tok
            tokens.append(("-" if rng.random() < 0.4 else "") + tok)
        lines = [" ".join(tokens[r * width:(r + 1) * width]) for r in range(rows)]
        text = ("\n".join(lines) + "\n").encode("ascii")
        out = np.empty(rows * width)
        if plain_values(np.frombuffer(text, dtype=np.uint8), width, out):  # when it takes the text, it is exact
            accepted += 1
            expected = np.array([float(t) for t in tokens])
            assert np.array_equal(out, expected) and np.array_equal(np.signbit(out), np.signbit(expected)), trial
    assert accepted > 0
    # Typical exporter output (up to 4 integer digits, up to 8 decimals) always takes the fast path, exactly.
    for decimals in range(0, 9):
        values = rng.uniform(-5000, 5000, (40, 9))
        text = "".join(" ".join(f"{v:.{decimals}f}" for v in row) + "\n" for row in values).encode("ascii")
        out = np.empty(values.size)
        assert plain_values(np.frombuffer(text, dtype=np.uint8), 9, out), decimals
        np.testing.assert_array_equal(out, [float(f"{v:.{decimals}f}") for v in values.ravel()])
    # Anything unusual falls back to the general path (which reports errors with line numbers).
    for bad in (b"1e5 2\n", b"nan 1\n", b"1 2 3\n", b"1.2.3 4\n", b"- 1\n"):
        assert not plain_values(np.frombuffer(bad, dtype=np.uint8), 2, np.empty(2)), bad


def test_twist_samples_are_the_same_clip_under_two_namings(samples: dict[str, BvhData]) -> None:
    """The Rigify-named variant is the MakeHuman-style clip renamed: same hierarchy, same joint positions."""
    from tools.make_samples import RIGIFY_NAMES

    mh, rigify = samples["makehuman_like_twist_reach.bvh"], samples["rigify_like_twist_reach.bvh"]
    assert tuple(RIGIFY_NAMES[n] for n in mh.skeleton.names) == rigify.skeleton.names
    np.testing.assert_array_equal(mh.skeleton.parents, rigify.skeleton.parents)
    np.testing.assert_allclose(joint_positions(rigify.skeleton, rigify.motion.values),
                               joint_positions(mh.skeleton, mh.motion.values), atol=1e-4)
    sk = mh.skeleton
    # the upper arm and the forearm are each split in two collinear halves (a straight line at rest)
    for first, second, child in (("upperarm01.L", "upperarm02.L", "lowerarm01.L"),
                                 ("lowerarm01.L", "lowerarm02.L", "wrist.L")):
        a = sk.joints[sk.index(second)].offset
        b = sk.joints[sk.index(child)].offset
        assert sk.parents[sk.index(second)] == sk.index(first)
        assert np.linalg.norm(np.cross(a, b)) < 1e-9 and a @ b > 0


def test_a_file_cut_inside_its_last_row_reads_as_one_cut_at_a_row_boundary() -> None:
    """Both kinds of truncated file import their complete rows, with a warning that gives both counts (the
    header's frames, the rows found); the cut row is named with its line."""
    cut_in_row = parse_bvh(edit(l20="0 91 0 0"))
    cut_at_row = parse_bvh(edit(l20=None))
    for data in (cut_in_row, cut_at_row):
        assert data.motion.frame_count == 1 and data.declared_frames == 2
        np.testing.assert_array_equal(data.motion.values, cut_at_row.motion.values)
        assert any("'Frames: 2' but 1 complete rows follow" in w for w in data.warnings), data.warnings
    assert any(w.startswith("line 20: incomplete final row (4 of 9 values)") for w in cut_in_row.warnings)
