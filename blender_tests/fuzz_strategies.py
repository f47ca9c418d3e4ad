# SPDX-License-Identifier: GPL-3.0-or-later
"""Hypothesis strategies and property checks for fuzzing the BVH parser (numpy only, no bpy).

Shared by ``test_fuzz_parser.py`` (a fixed number of cases with a fixed seed, in CI) and
``tools/fuzz.py`` (a long run with a random seed). Each :class:`Property` pairs a strategy with
a check; a check raises AssertionError (or any unexpected exception) when the property fails.

Properties:
    * a valid file (random skeleton, random but legal formatting) parses to exactly the values
      written, and ``format_bvh`` then ``parse_bvh`` reproduces it;
    * a mutated real file either parses (and then round-trips) or raises :class:`BvhParseError`
      with a line number inside the text: never another exception;
    * every parse runs with ``memory_limit=MEMORY_LIMIT`` (64 MiB), and the tests bound the time
      per case with a hypothesis deadline.

Only hypothesis APIs that Debian's old hypothesis (6.36+, used by Blender 3.4) also has are used.
"""

from __future__ import annotations

import functools
import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from addon.core.bvh import MAX_DEPTH, BvhData, load_bvh, parse_bvh
from addon.core.bvh_writer import format_bvh
from addon.core.errors import BvhParseError
from addon.core.skeleton import CHANNEL_NAMES, Joint, Motion, Skeleton

REPO = Path(__file__).resolve().parent.parent
SAMPLE_BVH = REPO / "sample_bvh"
SHARED_BVH = Path(__file__).resolve().parent.parent.parent / "shared" / "bvh"

#: Bytes the motion array may take in every fuzzed parse (``parse_bvh(memory_limit=...)``).
MEMORY_LIMIT = 64 << 20
#: Frames kept from each real file before mutating (keeps one case in the millisecond range).
SEED_FRAMES = 20

_LINE = re.compile(r"[^\r\n]*(?:\r\n|\r|\n)|[^\r\n]+$")
_WORD = re.compile(r"\S+")
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


# ---------------------------------------------------------------------------------------------
# Seeds: real files, truncated


def split_keepends(text: str) -> list[str]:
    """Lines of ``text`` with their LF / CRLF / CR endings (the parser's notion of a line)."""
    return _LINE.findall(text)


def truncate_frames(text: str, frames: int = SEED_FRAMES) -> str:
    """The hierarchy and header of a BVH text plus its first ``frames`` rows, with 'Frames:' fixed."""
    out: list[str] = []
    rows = -1  # -1 until the Frame Time line has been passed
    for line in split_keepends(text):
        stripped = line.strip()
        if rows >= 0 and stripped:
            if rows == frames:
                break
            rows += 1
        elif re.match(r"\s*frame\s*time\s*:", line, re.IGNORECASE):
            rows = 0
        out.append(line)
    fixed = "".join(out)
    return re.sub(r"(?im)^(\s*frames\s*:\s*)\d+", lambda m: f"{m.group(1)}{rows}", fixed, count=1)


def deep_text(blocks: int, *, end_site: bool = True, eol: str = "\n") -> str:
    """A chain of nested JOINTs: ``blocks`` nested blocks in all, the End Site counting as one."""
    joints = blocks - 1 if end_site else blocks
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition "
             "Zrotation Xrotation Yrotation"]
    for i in range(1, joints):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    if end_site:
        lines += ["End Site", "{", "OFFSET 0 1 0", "}"]
    lines += ["}"] * joints + ["MOTION", "Frames: 2", "Frame Time: 0.04"]
    width = 6 + max(0, joints - 1)
    lines += [" ".join(["0.5"] * width), " ".join(["-1"] * width)]
    return eol.join(lines) + eol


def wide_text(children: int, *, eol: str = "\n") -> str:
    """A ROOT with ``children`` direct children, each with an End Site."""
    lines = ["HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0 0 0", "\tCHANNELS 3 Xposition Yposition Zposition"]
    for i in range(children):
        lines += [f"\tJOINT c:{i}", "\t{", f"\t\tOFFSET {i} 1 0", "\t\tCHANNELS 1 Yrotation",
                  "\t\tEnd Site", "\t\t{", "\t\t\tOFFSET 0 1 0", "\t\t}", "\t}"]
    lines += ["}", "MOTION", "Frames: 2", "Frame Time: 0.0333"]
    lines += [" ".join(str(float(k)) for k in range(children + 3))] * 2
    return eol.join(lines) + eol


#: A file whose joints have no channels: its rows are empty, only 'Frames:' says how many.
NO_CHANNELS = ("HIERARCHY\nROOT Prop\n{\n  OFFSET 1 2 3\n  CHANNELS 0\n  JOINT Tip\n  {\n    OFFSET 0 1 0\n"
               "    CHANNELS 0\n    End Site\n    {\n      OFFSET 0 1 0\n    }\n  }\n}\nMOTION\nFrames: 3\n"
               "Frame Time: 0.05\n")


@functools.lru_cache(maxsize=1)
def seed_texts() -> tuple[tuple[str, str], ...]:
    """``(name, text)`` of every seed: the real files (when present), the samples, deep and wide files.

    Real files are read as bytes and decoded like :func:`load_bvh` (UTF-8, Latin-1 fallback), with
    their line endings untouched, then cut to :data:`SEED_FRAMES` frames.
    """
    paths = sorted(SHARED_BVH.glob("*.bvh")) if SHARED_BVH.is_dir() else []
    paths += sorted(SAMPLE_BVH.glob("*.bvh"))
    out = []
    for p in paths:
        data = p.read_bytes()
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError:
            text = data.decode("latin-1")
        out.append((p.name, truncate_frames(text)))
    out += [(f"deep_{MAX_DEPTH}", deep_text(MAX_DEPTH)), ("wide_100", wide_text(100, eol="\r\n")),
            ("no_channels", NO_CHANNELS)]
    return tuple(out)


# ---------------------------------------------------------------------------------------------
# Checks shared by every property


def line_count(text: str) -> int:
    """Number of lines as the parser counts them (LF, CRLF or CR each end one line)."""
    if text.startswith("\ufeff"):
        text = text[1:]
    return text.replace("\r\n", "\n").replace("\r", "\n").count("\n") + 1


def assert_well_formed(data: BvhData) -> None:
    """Invariants of any successful parse: finite arrays, consistent shapes, parents first."""
    sk, m = data.skeleton, data.motion
    assert len(sk) >= 1
    assert len(set(sk.names)) == len(sk), "duplicate joint names"
    for i, j in enumerate(sk.joints):
        assert j.name and j.name == j.name.strip() and not set(j.name) & set("{}\r\n"), repr(j.name)
        assert -1 <= j.parent < i
        assert j.offset.shape == (3,) and np.isfinite(j.offset).all()
        assert len(set(j.channels)) == len(j.channels) and set(j.channels) <= set(CHANNEL_NAMES)
        assert j.end_site is None or (j.end_site.shape == (3,) and np.isfinite(j.end_site).all())
    assert m.values.dtype == np.float64 and m.values.ndim == 2
    assert m.values.shape[0] >= 1 and m.values.shape[1] == sk.channel_count
    assert np.isfinite(m.values).all()
    assert np.isfinite(m.frame_time) and m.frame_time > 0.0
    assert isinstance(data.warnings, tuple) and all(w.startswith("line ") for w in data.warnings)


def _assert_close(a: np.ndarray, b: np.ndarray, rtol: float, what: str) -> None:
    if rtol == 0.0 and np.array_equal(a, b):  # fast path: np.testing is slow for thousands of small arrays
        return
    np.testing.assert_allclose(a, b, rtol=rtol, atol=0, err_msg=what)


def assert_same(got: Skeleton, got_motion: Motion, want: Skeleton, want_motion: Motion, *,
                rtol: float = 1e-9) -> None:
    """Same names, parents, channels, offsets, End Sites and motion (floats to ``rtol``, relative)."""
    assert got.names == want.names
    assert [j.parent for j in got.joints] == [j.parent for j in want.joints]
    for a, b in zip(got.joints, want.joints):
        assert a.channels == b.channels, a.name
        _assert_close(a.offset, b.offset, rtol, f"OFFSET of {a.name!r}")
        assert (a.end_site is None) == (b.end_site is None), f"End Site of {a.name!r}"
        if a.end_site is not None:
            _assert_close(a.end_site, b.end_site, rtol, f"End Site of {a.name!r}")
    assert got_motion.values.shape == want_motion.values.shape
    _assert_close(got_motion.values, want_motion.values, rtol, "motion values")
    assert got_motion.frame_time == want_motion.frame_time


def assert_round_trip(data: BvhData) -> None:
    """``format_bvh`` then ``parse_bvh`` gives back the same data, and formatting again the same text."""
    text = format_bvh(data.skeleton, data.motion)
    again = parse_bvh(text, memory_limit=MEMORY_LIMIT)
    assert again.warnings == ()
    assert_same(again.skeleton, again.motion, data.skeleton, data.motion, rtol=0.0)
    assert format_bvh(again.skeleton, again.motion) == text


def check_parse_or_error(text: str) -> str:
    """Parse ``text``: either it parses, is well formed and round-trips, or it raises BvhParseError.

    The error must name a line inside the text. Any other exception propagates (a failure).

    Returns:
        ``"parsed"`` or ``"error"`` (the tool counts both).
    """
    try:
        data = parse_bvh(text, source="fuzz.bvh", memory_limit=MEMORY_LIMIT)
    except BvhParseError as err:
        assert isinstance(err.line, int) and 1 <= err.line <= line_count(text), (err.line, line_count(text), str(err))
        assert str(err).startswith(f"fuzz.bvh: line {err.line}: ") and err.message
        return "error"
    assert_well_formed(data)
    assert_round_trip(data)
    return "parsed"


# ---------------------------------------------------------------------------------------------
# Random valid files

_NAME_ALPHABET = "abcXYZ019_-.:| \t()[]#'\"éß日本"


@st.composite
def names(draw: Callable[..., Any]) -> str:
    """A joint name: spaces, tabs and colons allowed inside, no braces, no line breaks."""
    raw = draw(st.text(alphabet=_NAME_ALPHABET, min_size=1, max_size=10))
    name = raw.strip()
    return name if name else "j"


def _finite_floats() -> st.SearchStrategy[float]:
    return st.one_of(st.floats(-1000, 1000), st.floats(allow_nan=False, allow_infinity=False),
                     st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1.7976931348623157e308, 1e-300, 1e300]))


@st.composite
def vectors(draw: Callable[..., Any]) -> np.ndarray:
    """A finite ``(3,)`` vector, zeros, subnormals and huge values included."""
    return np.array([draw(_finite_floats()) for _ in range(3)], dtype=np.float64)


@st.composite
def skeletons(draw: Callable[..., Any], max_joints: int = 12, dfs: bool = False) -> Skeleton:
    """A random skeleton (1 to ``max_joints`` joints, several roots allowed).

    With ``dfs`` the joints come in depth-first order (the order of a file); otherwise parents only
    precede their children, as :func:`format_bvh` accepts.
    """
    n = draw(st.integers(1, max_joints))
    joint_names = draw(st.lists(names(), min_size=n, max_size=n, unique=True))
    joints: list[Joint] = []
    path: list[int] = []  # ancestors of the next joint in depth-first order
    for i in range(n):
        if i == 0:
            parent = -1
        elif dfs:
            k = draw(st.integers(0, len(path)))  # 0: a new root
            parent = -1 if k == 0 else path[k - 1]
            path = path[:k]
        else:
            parent = draw(st.integers(-1, i - 1)) if draw(st.integers(0, 9)) else -1
        if dfs:
            path.append(i)
        count = draw(st.integers(0, 6))
        channels = tuple(draw(st.permutations(CHANNEL_NAMES))[:count])
        end = draw(vectors()) if draw(st.booleans()) else None
        joints.append(Joint(joint_names[i], parent, draw(vectors()), channels, end))
    return Skeleton(tuple(joints))


@st.composite
def motions(draw: Callable[..., Any], width: int) -> Motion:
    """``(F, width)`` finite values: a seeded numpy draw at a random scale plus hypothesis-chosen specials.

    Drawing every value through hypothesis would overflow its buffer on wide skeletons, so the bulk
    comes from a seeded generator and a few cells get values hypothesis can shrink.
    """
    frames = draw(st.integers(1, 20))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = draw(st.sampled_from([1.0, 180.0, 1e-300, 1e300, 1e-6, 1e6]))
    values = rng.standard_normal((frames, width)) * scale
    if width:
        for _ in range(draw(st.integers(0, 4))):
            values[draw(st.integers(0, frames - 1)), draw(st.integers(0, width - 1))] = draw(_finite_floats())
    frame_time = draw(st.one_of(st.sampled_from([1 / 30, 1 / 120, 0.0083333, 0.04, 1.0]),
                                st.floats(5e-324, 1e6, allow_nan=False)))
    return Motion(frame_time=frame_time, values=values)


class Style(NamedTuple):
    """Legal formatting choices for :func:`write_text`."""

    eol: str
    indent: str
    sep: str
    brace_on_name_line: bool
    keyword_case: str
    channel_case: str
    number: str
    blank_lines: bool
    trailing_space: bool
    end_site_suffix: bool
    bom: bool
    frames_label: str
    frame_time_label: str


NUMBER_FORMATS = ("repr", "%.17g", "%.17e", "%+.17g", "%.6f", "%.3e", "%.9g", "dot")
_CASES = {"same": str, "upper": str.upper, "lower": str.lower, "swap": str.swapcase}

styles = st.builds(
    Style,
    eol=st.sampled_from(["\n", "\r\n", "\r"]),
    indent=st.sampled_from(["\t", "  ", "", " \t"]),
    sep=st.sampled_from([" ", "\t", "   ", " \t "]),
    brace_on_name_line=st.booleans(),
    keyword_case=st.sampled_from(sorted(_CASES)),
    channel_case=st.sampled_from(sorted(_CASES)),
    number=st.sampled_from(NUMBER_FORMATS),
    blank_lines=st.booleans(),
    trailing_space=st.booleans(),
    end_site_suffix=st.booleans(),
    bom=st.booleans(),
    frames_label=st.sampled_from(["Frames:", "FRAMES :", "frames:\t"]),
    frame_time_label=st.sampled_from(["Frame Time:", "FRAME TIME :", "FrameTime:", "frame  time:"]),
)


def format_number(x: float, how: str) -> str:
    """``x`` as text in the format ``how``; falls back to ``repr`` where a format would overflow to inf."""
    if how == "repr":
        s = repr(float(x))
    elif how == "dot":
        s = re.sub(r"^(-?)0\.", r"\1.", repr(float(x)))
    else:
        s = how % x
    return s if np.isfinite(float(s)) else repr(float(x))


def write_text(skeleton: Skeleton, motion: Motion, style: Style) -> tuple[str, Skeleton, Motion]:
    """Write a depth-first ``skeleton`` as BVH text in ``style``, independently of :func:`format_bvh`.

    Returns:
        ``(text, skeleton, motion)`` where the arrays hold exactly what the written text says (a
        lossy number format changes the values).
    """
    kw = _CASES[style.keyword_case]
    ch = _CASES[style.channel_case]
    out: list[str] = []
    joints = list(skeleton.joints)
    read_back: list[Joint] = []

    def num_vec(v: np.ndarray) -> tuple[str, np.ndarray]:
        toks = [format_number(x, style.number) for x in v]
        return style.sep.join(toks), np.array([float(t) for t in toks])

    def line(depth: int, text: str) -> None:
        out.append(style.indent * depth + text + (" " if style.trailing_space else ""))
        if style.blank_lines and len(out) % 5 == 0:
            out.append("")

    def write(i: int, depth: int) -> None:
        j = joints[i]
        head = f"{kw('ROOT' if j.parent < 0 else 'JOINT')}{style.sep}{j.name}"
        if style.brace_on_name_line:
            line(depth, head + " {")
        else:
            line(depth, head)
            line(depth, "{")
        text, offset = num_vec(j.offset)
        line(depth + 1, f"{kw('OFFSET')}{style.sep}{text}")
        line(depth + 1, style.sep.join([kw("CHANNELS"), str(len(j.channels)), *map(ch, j.channels)]))
        end = None
        position = len(read_back)
        read_back.append(j)  # replaced below once the End Site is known
        for c in (k for k, other in enumerate(joints) if other.parent == i):
            write(c, depth + 1)
        if j.end_site is not None:
            text, end = num_vec(j.end_site)
            site = f"{kw('End')} {kw('Site')}" + (" Tip_End" if style.end_site_suffix else "")
            line(depth + 1, site + (" {" if style.brace_on_name_line else ""))
            if not style.brace_on_name_line:
                line(depth + 1, "{")
            line(depth + 2, f"{kw('OFFSET')}{style.sep}{text}")
            line(depth + 1, "}")
        line(depth, "}")
        read_back[position] = Joint(j.name, j.parent, offset, j.channels, end)

    line(0, kw("HIERARCHY"))
    for i, j in enumerate(joints):
        if j.parent < 0:
            write(i, 0)
    frames, width = motion.values.shape
    line(0, kw("MOTION"))
    line(0, f"{style.frames_label} {frames}")
    frame_time = repr(float(motion.frame_time))
    line(0, f"{style.frame_time_label} {frame_time}")
    rows = []
    for row in motion.values:
        toks = [format_number(x, style.number) for x in row]
        rows.append([float(t) for t in toks])
        if width:
            line(0, style.sep.join(toks))
    text = ("\ufeff" if style.bom else "") + style.eol.join(out) + style.eol
    values = np.array(rows, dtype=np.float64).reshape(frames, width)
    return text, Skeleton(tuple(read_back)), Motion(frame_time=float(frame_time), values=values)


class ValidCase(NamedTuple):
    """A random skeleton and motion with a formatting style."""

    skeleton: Skeleton
    motion: Motion
    style: Style


@st.composite
def valid_cases(draw: Callable[..., Any], dfs: bool = True) -> ValidCase:
    """A random valid file's content: skeleton, matching motion and style."""
    sk = draw(skeletons(dfs=dfs))
    return ValidCase(sk, draw(motions(sk.channel_count)), draw(styles))


def depth_first(skeleton: Skeleton, motion: Motion) -> tuple[Skeleton, Motion]:
    """The skeleton and motion reordered depth first (roots and children in index order), as a file lists them."""
    children: list[list[int]] = [[] for _ in skeleton.joints]
    for i, j in enumerate(skeleton.joints):
        if j.parent >= 0:
            children[j.parent].append(i)
    order: list[int] = []
    stack = [i for i, j in reversed(list(enumerate(skeleton.joints))) if j.parent < 0]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children[i]))
    new = {old: k for k, old in enumerate(order)}
    joints = tuple(skeleton.joints[i]._replace(parent=new.get(skeleton.joints[i].parent, -1)) for i in order)
    cols = [skeleton.channel_start(i) + c for i in order for c in range(len(skeleton.joints[i].channels))]
    return Skeleton(joints), Motion(frame_time=motion.frame_time, values=motion.values[:, cols])


def check_valid_text(case: ValidCase) -> str:
    """A legally formatted random file parses to exactly what was written, then round-trips."""
    text, want, want_motion = write_text(case.skeleton, case.motion, case.style)
    data = parse_bvh(text, memory_limit=MEMORY_LIMIT)
    assert data.warnings == ()
    assert_well_formed(data)
    assert_same(data.skeleton, data.motion, want, want_motion, rtol=0.0)
    assert_round_trip(data)
    return "parsed"


def check_format_round_trip(case: ValidCase) -> str:
    """``format_bvh`` of any parents-first skeleton parses back to its depth-first reordering, exactly."""
    text = format_bvh(case.skeleton, case.motion)
    data = parse_bvh(text, memory_limit=MEMORY_LIMIT)
    want, want_motion = depth_first(case.skeleton, case.motion)
    assert data.warnings == ()
    assert_same(data.skeleton, data.motion, want, want_motion, rtol=0.0)
    assert format_bvh(data.skeleton, data.motion) == text
    return "parsed"


# ---------------------------------------------------------------------------------------------
# Mutations of real files

#: Replacements for a number: huge, tiny, subnormal, non-finite, malformed, exotic digits.
SPECIAL_NUMBERS = (
    "1e308", "-1.7976931348623157e308", "1.8e308", "1e309", "-1e999", "5e-324", "1e-400", "-0", "+0.", "0e0",
    "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "INF", "1" * 400, "0." + "0" * 400 + "1", "9" * 5000,
    "1e", "e5", ".", "-", "+", "1.5.5", "0x1p3", "1_000", "١٢", "1,5", "1d3", "", "--1", "2147483648",
    "-2147483649", "18446744073709551616", "1e-5", "1E+05", ".5", "5.",
)
#: Replacements for a count (Frames:, CHANNELS n).
SPECIAL_COUNTS = ("0", "-1", "1", "2", "7", "1000000", "1000000000000", "9" * 30, "1" * 400, "9" * 4000, "9" * 5000,
                  "2.5", "1e3",
                  "x", "", "+3", "0003", "٣", "-0")
#: Keywords a mutation may swap in.
KEYWORDS = ("HIERARCHY", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:", "Frame",
            "Time:", "{", "}", "Xrotation", "Zposition", "End Site", "Frame Time:")
#: Single characters that stress the tokenizer and the line splitter.
ODD_CHARS = ("\x00", "\r", "\n", "\r\n", "\t", "\x0b", "\x0c", "\x1c", "\x85", "\xa0", "\u2028", "\ufeff",
             "{", "}", ":", "#", "\\", "é", "\udcff", "\U0001f600")

MUTATIONS = ("drop_token", "duplicate_token", "swap_tokens", "swap_adjacent_tokens", "drop_line",
             "duplicate_line", "swap_lines", "truncate_section", "truncate_anywhere", "special_number",
             "wrong_count", "row_length", "keyword", "random_chars", "odd_char", "delete_range",
             "duplicate_block", "case_flip")


_MOTION_LINE = re.compile(r"(?im)^[ \t]*MOTION\b")
_TIME_LINE = re.compile(r"(?i)frame\s*time\s*:[^\r\n]*")
_EOL = re.compile(r"\r\n|\r|\n")


def _regions(text: str) -> dict[str, tuple[int, int]]:
    """Character spans: 'hierarchy' (to MOTION), 'header' (to the end of Frame Time), 'rows' (3 rows), 'tail'."""
    m = _MOTION_LINE.search(text)
    motion = m.start() if m else len(text)
    t = _TIME_LINE.search(text, motion)
    rows = t.end() if t else motion
    first = len(text)
    for k, eol in enumerate(_EOL.finditer(text, rows)):
        if k == 3:  # the end of the third row after the Frame Time line
            first = eol.start()
            break
    return {"hierarchy": (0, motion), "header": (motion, rows), "rows": (rows, first),
            "tail": (max(first, len(text) - 2000), len(text))}


def _words(text: str, region: str) -> list[re.Match]:
    """Word matches in ``region``: 'hierarchy', 'header', 'rows' (a few rows) or 'any' (all of these)."""
    spans = _regions(text)
    parts = [spans["rows"], spans["tail"]] if region == "rows" else [spans[region]] if region in spans else \
        list(spans.values())
    found = [m for a, b in parts for m in _WORD.finditer(text, a, b)]
    return found or list(_WORD.finditer(text, 0, 4000))


def _section_cuts(text: str) -> list[int]:
    """Character offsets at the start, middle and end of every keyword, brace and number up to a few rows."""
    cuts = [0, len(text)]
    for m in _words(text, "any"):
        cuts += [m.start(), (m.start() + m.end()) // 2, m.end()]
    cuts += [m.start() for m in re.finditer(r"[\r\n]", text)]
    return sorted(set(cuts))


@st.composite
def mutate(draw: Callable[..., Any], text: str, kinds: tuple[str, ...] = MUTATIONS) -> tuple[str, str]:
    """One structured mutation of ``text``, of one of ``kinds``; returns ``(kind, new text)``."""
    kind = draw(st.sampled_from(kinds))
    region = draw(st.sampled_from(["hierarchy", "header", "rows", "any"]))
    words = _words(text, region)

    def pick_word() -> re.Match:
        return words[draw(st.integers(0, len(words) - 1))]

    def replace(m: re.Match, new: str) -> str:
        return text[:m.start()] + new + text[m.end():]

    if not words:
        return kind, text + draw(st.sampled_from(ODD_CHARS))
    if kind == "drop_token":
        return kind, replace(pick_word(), "")
    if kind == "duplicate_token":
        m = pick_word()
        return kind, replace(m, m.group() + draw(st.sampled_from([" ", "\n", "\t"])) + m.group())
    if kind in ("swap_tokens", "swap_adjacent_tokens"):
        i = draw(st.integers(0, len(words) - 1))
        if kind == "swap_tokens":
            k = draw(st.integers(0, len(words) - 1))
        else:
            k = min(i + 1, len(words) - 1)
        a, b = sorted((words[i], words[k]), key=lambda m: m.start())
        if a.start() == b.start():
            return kind, text
        return kind, text[:a.start()] + b.group() + text[a.end():b.start()] + a.group() + text[b.end():]
    if kind in ("drop_line", "duplicate_line", "swap_lines"):
        lines = split_keepends(text)
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "drop_line":
            del lines[i]
        elif kind == "duplicate_line":
            lines.insert(i, lines[i] if lines[i].endswith(("\n", "\r")) else lines[i] + "\n")
        else:
            k = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[k] = lines[k], lines[i]
        return kind, "".join(lines)
    if kind == "truncate_section":
        cuts = _section_cuts(text)
        return kind, text[:cuts[draw(st.integers(0, len(cuts) - 1))]]
    if kind == "truncate_anywhere":
        return kind, text[:draw(st.integers(0, len(text)))]
    if kind == "special_number":
        nums = [m for m in words if _NUMBER.fullmatch(m.group())] or words
        return kind, replace(nums[draw(st.integers(0, len(nums) - 1))], draw(st.sampled_from(SPECIAL_NUMBERS)))
    if kind == "wrong_count":
        sites = [m for m in re.finditer(r"(?i)(frames\s*:\s*|channels\s+)(\S+)", text)]
        if not sites:
            return kind, text
        m = sites[draw(st.integers(0, len(sites) - 1))]
        old = int(m.group(2)) if m.group(2).isdigit() and len(m.group(2)) < 20 else 0
        new = draw(st.one_of(st.sampled_from(SPECIAL_COUNTS), st.integers(-3, 3).map(lambda d: str(old + d))))
        return kind, text[:m.start(2)] + new + text[m.end(2):]
    if kind == "row_length":
        m = pick_word()
        extra = draw(st.sampled_from(["", " 0", " 1 2", " 0 0 0 0 0 0"]))
        return kind, replace(m, "" if not extra else m.group() + extra)
    if kind == "keyword":
        return kind, replace(pick_word(), draw(st.sampled_from(KEYWORDS)))
    if kind == "random_chars":
        pos = draw(st.integers(0, len(text)))
        junk = draw(st.text(min_size=1, max_size=8))
        cut = draw(st.integers(0, 3))
        return kind, text[:pos] + junk + text[pos + cut:]
    if kind == "odd_char":
        pos = draw(st.integers(0, len(text)))
        return kind, text[:pos] + draw(st.sampled_from(ODD_CHARS)) + text[pos + draw(st.integers(0, 1)):]
    if kind == "delete_range":
        a = draw(st.integers(0, len(text)))
        return kind, text[:a] + text[a + draw(st.integers(1, 400)):]
    if kind == "duplicate_block":
        opens = [m for m in re.finditer(r"(?im)^\s*(joint|end site)\b", text)]
        if not opens:
            return kind, text
        m = opens[draw(st.integers(0, len(opens) - 1))]
        depth, end = 0, None
        for k in range(text.find("{", m.end()), len(text)):
            depth += {"{": 1, "}": -1}.get(text[k], 0)
            if depth == 0:
                end = k + 1
                break
        if end is None:
            return kind, text
        block = text[m.start():end]
        return kind, text[:end] + "\n" + block.replace("JOINT ", "JOINT dup_", 1) + text[end:]
    # case_flip
    m = pick_word()
    return kind, replace(m, m.group().swapcase())


class MutatedCase(NamedTuple):
    """A seed file's name, the mutations applied, and the mutated text."""

    seed: str
    mutations: tuple[str, ...]
    text: str


@st.composite
def mutated_cases(draw: Callable[..., Any], kinds: tuple[str, ...] = MUTATIONS, max_mutations: int = 3
                  ) -> MutatedCase:
    """A seed file with 1 to ``max_mutations`` structured mutations, each one of ``kinds``."""
    seed, text = draw(st.sampled_from(seed_texts()))
    applied = []
    for _ in range(draw(st.integers(1, max_mutations))):
        kind, text = draw(mutate(text, kinds))
        applied.append(kind)
    return MutatedCase(seed, tuple(applied), text)


def check_mutated(case: MutatedCase) -> str:
    """A mutated file parses and round-trips, or raises BvhParseError at a line of the file."""
    return check_parse_or_error(case.text)


# ---------------------------------------------------------------------------------------------
# Bytes, deep and wide files


class BytesCase(NamedTuple):
    """A seed file encoded to bytes with some bytes replaced or inserted."""

    seed: str
    data: bytes


_TEXT_BYTES = bytes([9, 10, 13, *range(32, 256)])  # what a Latin-1 text may hold (decodes, then parses)


@st.composite
def byte_cases(draw: Callable[..., Any]) -> BytesCase:
    """A seed file's bytes with 1 to 6 random bytes inserted or overwritten (UTF-8 breakage, NULs, controls)."""
    seed, text = draw(st.sampled_from(seed_texts()))
    data = bytearray(text.encode("utf-8"))
    for _ in range(draw(st.integers(1, 6))):
        pos = draw(st.integers(0, len(data)))
        junk = draw(st.one_of(st.binary(min_size=1, max_size=4),  # any bytes: mostly binary or broken UTF-8
                              st.lists(st.sampled_from(_TEXT_BYTES), min_size=1, max_size=4).map(bytes)))
        data[pos:pos + draw(st.integers(0, 2))] = junk
    return BytesCase(seed, bytes(data))


def check_bytes(case: BytesCase) -> str:
    """``load_bvh`` of mutated bytes parses and round-trips, or raises BvhParseError with line >= 1."""
    with tempfile.TemporaryDirectory(prefix="mocap_ik_fuzz_") as tmp:
        path = os.path.join(tmp, "fuzz.bvh")
        with open(path, "wb") as fh:
            fh.write(case.data)
        try:
            data = load_bvh(path, memory_limit=MEMORY_LIMIT)
        except BvhParseError as err:
            lines = case.data.count(b"\n") + case.data.count(b"\r") + 1  # CRLF counted twice: an upper bound
            assert 1 <= err.line <= lines, (err.line, str(err))
            return "error"
    assert_well_formed(data)
    assert_round_trip(data)
    return "parsed"


class DeepCase(NamedTuple):
    """A nested chain: blocks, whether the deepest is an End Site, the line ending."""

    blocks: int
    end_site: bool
    eol: str


deep_cases = st.builds(
    DeepCase,
    blocks=st.one_of(st.integers(1, MAX_DEPTH + 40),
                     st.sampled_from([MAX_DEPTH - 1, MAX_DEPTH, MAX_DEPTH + 1, 2 * MAX_DEPTH, 5000])),
    end_site=st.booleans(),
    eol=st.sampled_from(["\n", "\r\n", "\r"]),
)


def check_deep(case: DeepCase) -> str:
    """Up to MAX_DEPTH nested blocks parse (and round-trip); one more raises at the line of that block."""
    if case.blocks == 1 and case.end_site:
        case = case._replace(end_site=False)
    text = deep_text(case.blocks, end_site=case.end_site, eol=case.eol)
    if case.blocks <= MAX_DEPTH:
        data = parse_bvh(text, memory_limit=MEMORY_LIMIT)
        assert len(data.skeleton) == case.blocks - case.end_site
        assert_well_formed(data)
        assert_round_trip(data)
        return "parsed"
    try:
        parse_bvh(text, memory_limit=MEMORY_LIMIT)
    except BvhParseError as err:
        # Block k (1-based) opens on line 2 + 4 (k - 1): HIERARCHY, then 4 lines per JOINT.
        assert err.line == 2 + 4 * MAX_DEPTH, (err.line, str(err))
        assert "deeper" in err.message
        return "error"
    raise AssertionError(f"{case.blocks} nested blocks parsed; the limit is {MAX_DEPTH}")


class WideCase(NamedTuple):
    """A flat skeleton: the number of children of the root and the line ending."""

    children: int
    eol: str


wide_cases = st.builds(WideCase, children=st.one_of(st.integers(0, 50), st.integers(50, 3000)),
                       eol=st.sampled_from(["\n", "\r\n"]))


def check_wide(case: WideCase) -> str:
    """A root with thousands of children parses in file order and round-trips."""
    data = parse_bvh(wide_text(case.children, eol=case.eol), memory_limit=MEMORY_LIMIT)
    assert len(data.skeleton) == case.children + 1
    assert data.motion.values.shape == (2, case.children + 3)
    assert all(j.parent == 0 for j in data.skeleton.joints[1:])
    assert_well_formed(data)
    assert_round_trip(data)
    return "parsed"


# ---------------------------------------------------------------------------------------------
# The registry (tests and tools/fuzz.py read it)


class Property(NamedTuple):
    """A named property: a strategy factory, a check, the number of cases CI runs, and the longest time one
    case may take (ms)."""

    name: str
    strategy: Callable[[], st.SearchStrategy]
    check: Callable[[Any], str]
    ci_examples: int
    deadline_ms: int = 2000


def fuzz_settings(prop: Property, examples: int, *, derandomize: bool) -> settings:
    """Hypothesis settings of a fuzz run (tests: fixed seed; tools/fuzz.py: a random one): no example database,
    the property's deadline, and the health checks that big generated cases trip on purpose switched off."""
    return settings(max_examples=examples, derandomize=derandomize, database=None, deadline=prop.deadline_ms,
                    print_blob=False, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                             HealthCheck.filter_too_much,
                                                             HealthCheck.large_base_example])


PARSER_PROPERTIES: tuple[Property, ...] = (
    Property("valid_text_parses_exactly", lambda: valid_cases(dfs=True), check_valid_text, 400),
    Property("format_round_trip", lambda: valid_cases(dfs=False), check_format_round_trip, 250),
    Property("mutated_real_files", lambda: mutated_cases(), check_mutated, 900),
    Property("truncated_real_files", lambda: mutated_cases(("truncate_section", "truncate_anywhere"), 1),
             check_mutated, 200),
    Property("special_numbers_and_counts", lambda: mutated_cases(("special_number", "wrong_count", "row_length"), 2),
             check_mutated, 250),
    Property("random_bytes_load_bvh", byte_cases, check_bytes, 150),
    Property("deep_hierarchy", lambda: deep_cases, check_deep, 60),
    Property("wide_hierarchy", lambda: wide_cases, check_wide, 25),
)
PROPERTIES_BY_NAME = {p.name: p for p in PARSER_PROPERTIES}


# ---------------------------------------------------------------------------------------------
# Big and hostile inputs (the tests check what a parse of each gives; ``bench parse --big`` its memory and time)


def memory_bound(text_chars: int, motion_values: int) -> int:
    """Peak bytes a parse may take beyond the text itself: 64 per character, 16 per motion value, 4 MiB.

    64 bytes per character covers the worst measured inputs: one line of 200,000 braces (about 56:
    a token object per brace), a hierarchy (about 43: line strings plus one token per word), a
    motion row of one-character non-ASCII values (about 42: one str per value while a block of
    rows is converted); ordinary motion rows take 3-5, the motion array included.
    """
    return 64 * text_chars + 16 * motion_values + (4 << 20)


def rows_text(frames: int, width: int, declared: int | None = None) -> str:
    head = ["HIERARCHY", "ROOT r", "{", "OFFSET 0 0 0", f"CHANNELS {min(width, 6)} "
            + " ".join(("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")[:min(width, 6)])]
    rest = width - min(width, 6)
    for i in range(rest // 3):
        head += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation", "}"]
    head += ["}", "MOTION", f"Frames: {declared if declared is not None else frames}", "Frame Time: 0.01"]
    row = " ".join(f"{k * 0.123456789:.6f}" for k in range(width))
    return "\n".join(head + [row] * frames) + "\n"


BIG_CASES = {
    # name: (text factory, expect an error)
    "10k frames x 66 channels": (lambda: rows_text(10000, 66), False),
    "declares 10^9 frames, has 2": (lambda: rows_text(2, 66, declared=10**9), True),
    "declares 10^6 frames of 6 channels, has 2": (lambda: rows_text(2, 6, declared=10**6), False),
    "100k nested joints": (lambda: deep_text(100000), True),
    "2k sibling joints": (lambda: wide_text(2000), False),
    "one 4 MB row of 1-digit values": (lambda: rows_text(1, 6) + "1 " * 2_000_000, True),
    "one 1.5 MB row of 2-digit values": (lambda: rows_text(1, 6) + "12 " * 500_000, True),
    "one 0.4 MB row of Arabic-Indic digits": (lambda: rows_text(1, 6) + "\u0661 " * 200_000, True),
    "0.4 MB hierarchy line of braces": (lambda: "HIERARCHY\nROOT a\n" + "{ " * 200_000, True),
}
