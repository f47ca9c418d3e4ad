# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH (Biovision Hierarchy) reading, numpy only (writing: :mod:`addon.core.bvh_writer`).

The HIERARCHY is read by a small hand-written tokenizer that keeps line numbers, so every
error names the 1-based line and what was expected there. The MOTION rows are converted to
floats in bulk with numpy, a block of rows at a time, into one preallocated ``(F, C)`` array:
memory stays near ``frames x channels x 8`` bytes plus one block's temporaries. Plain decimals
(the usual case) are parsed by a vectorised byte-level reader (:func:`addon.core.bvh_numbers.plain_values`); a block
it does not handle (exponents, NaN, unusual characters, errors) goes through Python's string
split and numpy's string-to-float conversion, which also names the exact line of any error.

Accepted: ROOT (several roots are allowed, each gets parent -1), JOINT and End Site blocks,
OFFSET, CHANNELS with any number of channels in any order, channel names in any
capitalisation (stored as :data:`~.skeleton.CHANNEL_NAMES`), joint names with spaces or
colons, any whitespace, CRLF / LF / CR or mixed line endings, blank lines, exponents and
numbers such as ``.0083333``. A ``Frames:`` count that disagrees with the rows is a warning;
every complete row is read.

Values are kept as in the file: positions in file units, rotations in degrees.
"""

from __future__ import annotations

import itertools
import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .bvh_numbers import plain_values
from .errors import BvhParseError
from .skeleton import CHANNEL_NAMES, Joint, Motion, Skeleton

__all__ = ["BvhData", "parse_bvh", "load_bvh", "MAX_DEPTH"]

#: Deepest allowed nesting of ROOT / JOINT / End Site blocks.
MAX_DEPTH = 256

_CANONICAL = {name.lower(): name for name in CHANNEL_NAMES}
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_FRAMES = re.compile(r"\s*frames\s*:\s*(\S*)\s*(.*)$", re.IGNORECASE)
_FRAME_TIME = re.compile(r"\s*frame\s*time\s*:\s*(\S*)\s*(.*)$", re.IGNORECASE)
_BLOCK_VALUES = 1 << 15  # float values converted per block (bounds the temporaries; cache-sized)
_FALLBACK_MEMORY = 2 << 30  # bytes assumed free when the OS does not say
_TEXT_COST = 8  # bytes of working memory per byte of file while parsing (str + lines + tokens + array)


class BvhData(NamedTuple):
    """Result of parsing a BVH text.

    Attributes:
        skeleton: the HIERARCHY.
        motion: the MOTION block (values in file units and degrees).
        warnings: non-fatal problems, each starting with ``"line N: "``.
        declared_frames: the ``Frames:`` count of the header (``motion`` holds the rows that follow, which may
            be fewer: a truncated file), or None when not known.
    """

    skeleton: Skeleton
    motion: Motion
    warnings: tuple[str, ...]
    declared_frames: int | None = None


class _Token(NamedTuple):
    text: str
    line: int  # 1-based
    end: int  # column just after the token


class _JointBuilder:
    """Mutable record of a joint while its block is being read."""

    __slots__ = ("name", "parent", "line", "offset", "channels", "end_sites", "is_end")

    def __init__(self, name: str, parent: int, line: int, *, is_end: bool = False) -> None:
        self.name = name
        self.parent = parent
        self.line = line
        self.offset: np.ndarray | None = None
        self.channels: tuple[str, ...] | None = None
        self.end_sites: list[np.ndarray] = []
        self.is_end = is_end


def _available_memory() -> int:
    """Bytes of memory the OS reports as available (MemAvailable on Linux), or a fixed fallback."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for row in fh:
                if row.startswith("MemAvailable:"):
                    return int(row.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return _FALLBACK_MEMORY


def _split_lines(text: str) -> list[str]:
    """Split on LF, CRLF or lone CR (and only those, so line numbers match a text editor)."""
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text.split("\n")


def _gib(n: float) -> str:
    if n >= 1 << 1050:  # a 'Frames:' count with hundreds of digits: n / 2**30 would overflow a float
        return f"more than {2.0 ** 1020:.1e} GiB"
    return f"{n / (1 << 30):.2f} GiB"


class _Parser:
    """Reads one BVH text; instances hold the per-call state (nothing is module level)."""

    def __init__(self, text: str, source: str, memory_limit: int | None) -> None:
        self.source = source
        self.memory_limit = memory_limit
        if text.startswith("\ufeff"):
            text = text[1:]
        if "\x00" in text:
            raise self.error(1, "binary data (NUL bytes): this is not a BVH text file")
        if not text.strip():
            raise self.error(1, "empty file: expected HIERARCHY")
        self.lines = _split_lines(text)
        self.tokens: list[_Token] = []
        self.pos = 0
        self.motion_line = -1  # 0-based index of the MOTION line
        self.warnings: list[str] = []
        self.declared_frames: int | None = None
        self._next_line = 0  # 0-based index of the next line to tokenize

    # -- helpers ---------------------------------------------------------------------------

    def error(self, line: int, message: str) -> BvhParseError:
        return BvhParseError(line, message, source=self.source)

    def _tokenize_line(self) -> bool:
        """Tokenize the next line, unless the first line that starts with MOTION is already done.

        Lines are tokenized on demand (not all up front), so an error early in a huge
        hierarchy, such as nesting deeper than MAX_DEPTH, costs only the lines read so far.
        Returns False when there is nothing left to tokenize.
        """
        n = self._next_line
        if self.motion_line >= 0 or n >= len(self.lines):
            return False
        self._next_line = n + 1
        found = [_Token(m.group(), n + 1, m.end()) for m in _TOKEN.finditer(self.lines[n])]
        self.tokens.extend(found)
        if found and found[0].text.upper() == "MOTION":
            self.motion_line = n
        return True

    def _last_line(self) -> int:
        n = len(self.lines)
        while n > 1 and not self.lines[n - 1].strip():
            n -= 1
        return n

    def peek(self) -> _Token | None:
        while self.pos >= len(self.tokens) and self._tokenize_line():
            pass
        return self.tokens[self.pos] if self.pos < len(self.tokens) else None

    def take(self, expected: str) -> _Token:
        tok = self.peek()
        if tok is None:
            raise self.error(self._last_line(), f"unexpected end of file: expected {expected}")
        self.pos += 1
        return tok

    def expect(self, word: str, expected: str | None = None) -> _Token:
        tok = self.take(expected or repr(word))
        if tok.text.upper() != word.upper():
            raise self.error(tok.line, f"expected {expected or repr(word)}, found {tok.text!r}")
        return tok

    def same_line(self, line: int) -> list[_Token]:
        """Take the tokens left on ``line`` up to (not including) a brace."""
        out = []
        while (tok := self.peek()) is not None and tok.line == line and tok.text not in "{}":
            out.append(tok)
            self.pos += 1
        return out

    # -- HIERARCHY -------------------------------------------------------------------------

    def read_name(self, keyword: _Token) -> str:
        """The rest of the keyword's line (spaces and colons allowed), without a trailing ``{``."""
        raw = self.lines[keyword.line - 1][keyword.end:]
        name = raw.split("{", 1)[0].strip()
        if not name:
            raise self.error(keyword.line, f"expected a joint name after {keyword.text}")
        if "}" in name:
            raise self.error(keyword.line, f"expected a joint name after {keyword.text}, found '}}'")
        self.same_line(keyword.line)  # skip the name tokens
        return name

    def read_offset(self, keyword: _Token, owner: str) -> np.ndarray:
        toks = self.same_line(keyword.line)
        if len(toks) != 3:
            raise self.error(keyword.line, f"expected 3 numbers after OFFSET of {owner}, found {len(toks)}")
        vals = []
        for t in toks:
            try:
                v = float(t.text)
            except ValueError:
                raise self.error(t.line, f"expected a number in OFFSET of {owner}, found {t.text!r}") from None
            if not np.isfinite(v):
                raise self.error(t.line, f"expected a finite number in OFFSET of {owner}, found {t.text!r}")
            vals.append(v)
        return np.array(vals, dtype=np.float64)

    def read_channels(self, keyword: _Token, owner: str) -> tuple[str, ...]:
        toks = self.same_line(keyword.line)
        if not toks:
            raise self.error(keyword.line, f"expected a channel count after CHANNELS of {owner}")
        try:
            count = int(toks[0].text)
        except ValueError:
            raise self.error(keyword.line, f"expected a channel count after CHANNELS of {owner}, "
                                           f"found {toks[0].text!r}") from None
        if count < 0:
            raise self.error(keyword.line, f"expected a channel count >= 0 after CHANNELS, found {count}")
        names = toks[1:]
        if len(names) != count:
            raise self.error(keyword.line, f"expected {count} channel names after 'CHANNELS {count}' "
                                           f"of {owner}, found {len(names)}")
        out = []
        for t in names:
            canon = _CANONICAL.get(t.text.lower())
            if canon is None:
                raise self.error(t.line, f"unknown channel name {t.text!r}: expected one of "
                                         + ", ".join(CHANNEL_NAMES))
            if canon in out:
                raise self.error(t.line, f"duplicate channel {canon} in joint {owner}")
            out.append(canon)
        return tuple(out)

    def truncated(self, err: BvhParseError) -> BvhParseError:
        """``err`` as it reads when the file ends inside its HIERARCHY (no MOTION line, the error on the last line):
        that it is cut short is said first, the detail after it."""
        if err.line != self._last_line() or self.motion_line >= 0:  # (the lines up to the last were all read)
            return err
        return self.error(err.line, f"the file ends inside its HIERARCHY (line {err.line}): is it truncated? "
                                    f"({err.message})")

    def parse_hierarchy(self) -> list[_JointBuilder]:
        first = self.take("HIERARCHY")
        if first.text.upper() != "HIERARCHY":
            raise self.error(first.line, f"not a BVH file: a BVH text starts with HIERARCHY, found {first.text!r}")
        joints: list[_JointBuilder] = []
        names: dict[str, int] = {}
        stack: list[_JointBuilder] = []
        parent_index: list[int] = []  # joint index of each open block (-1 for End Site)
        while True:
            if not stack:
                expected = "ROOT or MOTION" if joints else "ROOT"
                tok = self.take(expected)
                word = tok.text.upper()
                if word == "MOTION" and joints:
                    return joints
                if word != "ROOT":
                    raise self.error(tok.line, f"expected {expected}, found {tok.text!r}")
                self._open_joint(tok, -1, joints, names, stack, parent_index)
                continue
            top = stack[-1]
            owner = "End Site" if top.is_end else f"joint {top.name!r}"
            tok = self.peek()
            if tok is None or (tok.text.upper() == "MOTION" and tok.line - 1 == self.motion_line):
                line = tok.line if tok is not None else self._last_line()
                raise self.error(line, f"expected '}}' to close {owner} opened on line {top.line}")
            self.pos += 1
            word = tok.text.upper()
            if word == "OFFSET":
                if top.offset is not None:
                    raise self.error(tok.line, f"duplicate OFFSET in {owner}")
                top.offset = self.read_offset(tok, owner)
            elif word == "CHANNELS" and not top.is_end:
                if top.channels is not None:
                    raise self.error(tok.line, f"duplicate CHANNELS in {owner}")
                top.channels = self.read_channels(tok, owner)
            elif word == "JOINT" and not top.is_end:
                self._open_joint(tok, parent_index[-1], joints, names, stack, parent_index)
            elif word == "END" and not top.is_end:
                site = self.take("'Site' after 'End'")
                if site.text.upper() != "SITE" or site.line != tok.line:
                    raise self.error(tok.line, f"expected 'End Site', found 'End {site.text}'")
                self.same_line(tok.line)  # tolerate trailing words such as "End Site Left_End"
                self._push(tok, _JointBuilder("End Site", parent_index[-1], tok.line, is_end=True),
                           stack, parent_index, -1)
            elif word == "}":
                self._close(tok, stack, parent_index, joints)
            else:
                allowed = "OFFSET or '}'" if top.is_end else "OFFSET, CHANNELS, JOINT, End Site or '}'"
                raise self.error(tok.line, f"unknown keyword {tok.text!r} in {owner}: expected {allowed}")

    def _push(self, keyword: _Token, builder: _JointBuilder, stack: list[_JointBuilder],
              parent_index: list[int], index: int) -> None:
        if len(stack) >= MAX_DEPTH:
            raise self.error(keyword.line, f"nesting deeper than {MAX_DEPTH} levels: expected at most "
                                           f"{MAX_DEPTH} nested blocks")
        self.expect("{", f"'{{' after {keyword.text}")
        stack.append(builder)
        parent_index.append(index)

    def _open_joint(self, keyword: _Token, parent: int, joints: list[_JointBuilder], names: dict[str, int],
                    stack: list[_JointBuilder], parent_index: list[int]) -> None:
        name = self.read_name(keyword)
        if name in names:
            raise self.error(keyword.line, f"duplicate joint name {name!r} (first defined on line "
                                           f"{joints[names[name]].line}): expected unique names")
        builder = _JointBuilder(name, parent, keyword.line)
        self._push(keyword, builder, stack, parent_index, len(joints))
        names[name] = len(joints)
        joints.append(builder)

    def _close(self, tok: _Token, stack: list[_JointBuilder], parent_index: list[int],
               joints: list[_JointBuilder]) -> None:
        top = stack.pop()
        parent_index.pop()
        owner = "End Site" if top.is_end else f"joint {top.name!r}"
        if top.offset is None:
            raise self.error(tok.line, f"expected OFFSET in {owner} (opened on line {top.line}) before '}}'")
        if top.is_end:
            # An End Site belongs to the joint whose block encloses it.
            joints[top.parent].end_sites.append(top.offset)
        elif top.channels is None:
            raise self.error(tok.line, f"expected CHANNELS in {owner} (opened on line {top.line}) before '}}'")

    # -- MOTION ----------------------------------------------------------------------------

    def _next_nonblank(self, start: int) -> int:
        n = start
        while n < len(self.lines) and not self.lines[n].strip():
            n += 1
        return n

    def _header(self, start: int, pattern: re.Pattern, label: str) -> tuple[int, str]:
        n = self._next_nonblank(start)
        if n >= len(self.lines):
            raise self.error(self._last_line(), f"unexpected end of file: expected '{label} <value>'")
        m = pattern.match(self.lines[n])
        if m is None or not m.group(1) or m.group(2):
            raise self.error(n + 1, f"expected '{label} <value>', found {self.lines[n].strip()!r}")
        return n, m.group(1)

    def parse_motion(self, channel_count: int) -> Motion:
        while self._tokenize_line():  # find the MOTION line if the hierarchy ended before it ("} MOTION")
            pass
        m = self.motion_line
        extra = self.same_line(m + 1)
        if extra:
            raise self.error(m + 1, f"expected 'Frames:' on the line after MOTION, found {extra[0].text!r}")
        fl, text = self._header(m + 1, _FRAMES, "Frames:")
        try:
            frames = int(text)
        except ValueError:
            raise self.error(fl + 1, f"expected a whole number of frames after 'Frames:', found {text!r}") from None
        if frames <= 0:
            what = "zero frames" if frames == 0 else f"{frames} frames"
            raise self.error(fl + 1, f"expected at least 1 frame after 'Frames:', found {what}")
        limit = self.memory_limit if self.memory_limit is not None else _available_memory() // 2
        need = frames * max(channel_count, 1) * 8  # a frame costs at least one value, even with no channels
        if need > limit:
            raise self.error(fl + 1, f"motion too large for memory: {frames} frames x {channel_count} channels "
                                     f"need {_gib(need)}, more than the {_gib(limit)} available")
        tl, text = self._header(fl + 1, _FRAME_TIME, "Frame Time:")
        try:
            frame_time = float(text)
        except ValueError:
            raise self.error(tl + 1, f"expected a number of seconds after 'Frame Time:', found {text!r}") from None
        if not np.isfinite(frame_time) or frame_time <= 0.0:
            raise self.error(tl + 1, f"expected a frame time > 0 seconds, found {text!r}")
        values = self._rows(tl + 1, channel_count, frames, limit)
        self.declared_frames = frames
        if len(values) != frames:
            self.warnings.append(f"line {fl + 1}: 'Frames: {frames}' but {len(values)} complete rows follow; "
                                 f"read all {len(values)} rows")
        return Motion(frame_time=frame_time, values=values)

    def _rows(self, first: int, width: int, frames: int, limit: int) -> np.ndarray:
        """Bulk-convert the data lines from 0-based line ``first`` on into an ``(F, width)`` array."""
        lines = self.lines
        rows = [n for n in range(first, len(lines)) if lines[n] and not lines[n].isspace()]
        if width == 0:
            if rows:
                raise self.error(rows[0] + 1, "expected no motion values (the HIERARCHY has no channels)")
            return np.zeros((frames, 0))
        if not rows:
            raise self.error(self._last_line(), f"expected {frames} rows of {width} values after 'Frame Time:', "
                                                "found none")
        found = len(lines[rows[-1]].split())
        if len(rows) > 1 and found < width:  # cut inside its last row: read as one cut at a row boundary is
            self.warnings.append(f"line {rows[-1] + 1}: incomplete final row ({found} of {width} values): the file "
                                 "seems cut short; the row is left out")
            rows = rows[:-1]
        need = len(rows) * width * 8
        if need > limit:
            raise self.error(rows[0] + 1, f"motion too large for memory: {len(rows)} rows x {width} channels "
                                          f"need {_gib(need)}, more than the {_gib(limit)} available")
        out = np.empty((len(rows), width), dtype=np.float64)
        step = max(1, _BLOCK_VALUES // width)
        for r0 in range(0, len(rows), step):
            block = rows[r0:r0 + step]
            # Vectorised path on the block's rows as fresh (cache-resident) ASCII bytes.
            text = "\n".join([lines[n] for n in block])
            if text.isascii() and plain_values(np.frombuffer(text.encode("ascii"), dtype=np.uint8), width,
                                                out[r0:r0 + len(block)].reshape(-1)):
                continue
            # General path (exponents, NaN, non-ASCII, ...) and the exact error messages.
            toks = [lines[n].split() for n in block]
            lengths = set(map(len, toks))
            if lengths != {width}:
                k = next(i for i, t in enumerate(toks) if len(t) != width)
                self._row_length_error(block[k], len(toks[k]), width, last=r0 + k == len(rows) - 1)
            try:
                flat = np.array(list(itertools.chain.from_iterable(toks)), dtype=np.float64)
            except ValueError:
                raise self._non_numeric_error(block, toks) from None
            vals = flat.reshape(len(block), width)
            if not np.isfinite(vals).all():
                i, j = np.argwhere(~np.isfinite(vals))[0]
                raise self.error(block[i] + 1, f"expected a finite number, found {toks[i][j]!r} "
                                               f"(value {j + 1} of the row)")
            out[r0:r0 + len(block)] = vals
        return out

    def _row_length_error(self, n: int, found: int, width: int, *, last: bool) -> None:
        if last and found < width:
            raise self.error(n + 1, f"incomplete final row: expected {width} values, found {found} "
                                    "(is the file truncated?)")
        raise self.error(n + 1, f"row of wrong length: expected {width} values (one per channel), found {found}")

    def _non_numeric_error(self, block: list[int], toks: list[list[str]]) -> BvhParseError:
        for n, row in zip(block, toks, strict=True):
            for j, t in enumerate(row):
                try:
                    float(t)
                except ValueError:
                    return self.error(n + 1, f"expected a number, found {t!r} (value {j + 1} of the row)")
        return self.error(block[0] + 1, "expected numbers in the motion rows")


def _joint(b: _JointBuilder) -> Joint:
    """The joint of a builder; of several End Sites, the one along the joint (the largest share of its length
    along the joint's own OFFSET; the longest under a root) is its bone's tail, the others are kept in order."""
    if len(b.end_sites) <= 1:
        return Joint(b.name, b.parent, b.offset, b.channels, b.end_sites[0] if b.end_sites else None)
    sites = np.array(b.end_sites)
    length = np.linalg.norm(b.offset)
    along = sites @ (b.offset / length) if b.parent >= 0 and length > 0.0 else np.linalg.norm(sites, axis=1)
    k = int(np.argmax(along))
    return Joint(b.name, b.parent, b.offset, b.channels, sites[k], tuple(s for i, s in enumerate(sites) if i != k))


def parse_bvh(text: str, *, source: str = "", memory_limit: int | None = None) -> BvhData:
    """Parse the text of a BVH file.

    Args:
        text: the whole file as a string (any line endings).
        source: a file name used as a prefix in error messages.
        memory_limit: bytes the motion array may take; default half of the memory the OS
            reports as available. A larger motion raises instead of swapping.

    Returns:
        :class:`BvhData` with the skeleton (joints in file order, parents first), the motion
        (``(F, C)`` float64, file units and degrees) and warnings.

    Raises:
        BvhParseError: the text is not a valid BVH file; ``.line`` is the 1-based line.
    """
    p = _Parser(text, source, memory_limit)
    try:
        builders = p.parse_hierarchy()
    except BvhParseError as err:
        raise p.truncated(err) from None
    joints = tuple(_joint(b) for b in builders)
    skeleton = Skeleton(joints)
    motion = p.parse_motion(skeleton.channel_count)
    return BvhData(skeleton, motion, tuple(p.warnings), p.declared_frames)


def _decode(data: bytes, source: str) -> tuple[str, tuple[str, ...]]:
    if b"\x00" in data:
        raise BvhParseError(1, "binary data (NUL bytes): this is not a BVH text file", source=source)
    try:
        return data.decode("utf-8-sig"), ()
    except UnicodeDecodeError as err:
        bad = err.start
    # Old exporters write Latin-1 names; accept that, but not binary garbage (control bytes).
    controls = sum(data.count(bytes([c])) for c in range(32) if c not in (9, 10, 11, 12, 13))
    if controls:
        raise BvhParseError(1, f"binary data (control bytes, first undecodable byte at offset {bad}): "
                               "this is not a BVH text file", source=source)
    line = data.count(b"\n", 0, bad) + 1
    return data.decode("latin-1"), (f"line {line}: the file is not UTF-8; read it as Latin-1",)


def load_bvh(path: str | os.PathLike[str], *, memory_limit: int | None = None) -> BvhData:
    """Read and parse a BVH file.

    Args:
        path: file to read.
        memory_limit: as in :func:`parse_bvh`; also bounds the file size (about
            ``8 x size`` bytes are needed while parsing).

    Returns:
        The :class:`BvhData` of the file.

    Raises:
        BvhParseError: the file cannot be read (line 0), is too large for the memory available,
            binary, undecodable or malformed.
    """
    path = Path(path)
    source = path.name
    limit = memory_limit if memory_limit is not None else _available_memory() // 2
    try:
        size = path.stat().st_size
        if size * _TEXT_COST > limit:
            raise BvhParseError(1, f"file too large for memory: {_gib(size)} on disk needs about "
                                   f"{_gib(size * _TEXT_COST)} to parse, more than the {_gib(limit)} available",
                                source=source)
        data = path.read_bytes()
    except OSError as err:
        raise BvhParseError(0, f"cannot read the file: {err.strerror or err}", source=source) from err
    text, warnings = _decode(data, source)
    data = parse_bvh(text, source=source, memory_limit=limit)
    return data._replace(warnings=warnings + data.warnings) if warnings else data
