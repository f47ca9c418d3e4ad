# SPDX-License-Identifier: GPL-3.0-or-later
"""Fuzz tests of the BVH parser and writer (numpy only: this file never imports bpy).

A fixed number of cases per property with a fixed seed (``derandomize=True``), so CI is
repeatable; ``tools/fuzz.py --minutes N`` runs the same properties with a random seed. The
strategies and checks live in ``fuzz_strategies.py``. Bounds stated and checked here:

* time: every case must finish within its property's ``deadline_ms`` (2 s; hypothesis deadline);
* memory: every parse runs with ``memory_limit=64 MiB`` (the motion array can never exceed it);
  the big cases' tracemalloc peaks against ``fuzz_strategies.memory_bound`` are measured by ``bench parse --big``.
"""

from __future__ import annotations

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")

import fuzz_strategies as fs  # noqa: E402
from hypothesis import given  # noqa: E402

from addon.core.bvh import MAX_DEPTH, parse_bvh  # noqa: E402
from addon.core.bvh_writer import format_bvh  # noqa: E402
from addon.core.errors import BvhParseError  # noqa: E402


def ci_settings(name: str):
    """Hypothesis settings for CI: the property's fixed case count and deadline, fixed seed."""
    prop = fs.PROPERTIES_BY_NAME[name]
    return fs.fuzz_settings(prop, prop.ci_examples, derandomize=True)


def test_fuzz_ci_budget() -> None:
    """CI runs at least 2,000 hypothesis cases over the parser properties."""
    assert sum(p.ci_examples for p in fs.PARSER_PROPERTIES) >= 2000


def test_fuzz_seeds_are_valid() -> None:
    """Every seed (real files cut to 20 frames, samples, deep and wide files) parses without warnings."""
    seeds = fs.seed_texts()
    assert len(seeds) >= 4
    for name, text in seeds:
        data = parse_bvh(text, memory_limit=fs.MEMORY_LIMIT)
        assert data.warnings == (), name
        assert data.motion.frame_count <= fs.SEED_FRAMES, name
        fs.assert_well_formed(data)
        fs.assert_round_trip(data)


@ci_settings("valid_text_parses_exactly")
@given(fs.valid_cases(dfs=True))
def test_fuzz_valid_text_parses_exactly(case: fs.ValidCase) -> None:
    """Random skeleton, legal random formatting: parses to exactly what was written; round-trips."""
    fs.check_valid_text(case)


@ci_settings("format_round_trip")
@given(fs.valid_cases(dfs=False))
def test_fuzz_format_round_trip(case: fs.ValidCase) -> None:
    """format_bvh of any parents-first skeleton reads back (depth first) exactly."""
    fs.check_format_round_trip(case)


@ci_settings("mutated_real_files")
@given(fs.mutated_cases())
def test_fuzz_mutated_real_files(case: fs.MutatedCase) -> None:
    """1-3 structured mutations of a real file: parses and round-trips, or BvhParseError with a line."""
    fs.check_mutated(case)


@ci_settings("truncated_real_files")
@given(fs.mutated_cases(("truncate_section", "truncate_anywhere"), 1))
def test_fuzz_truncated_real_files(case: fs.MutatedCase) -> None:
    """A real file cut at a keyword, brace, number or line end, or anywhere."""
    fs.check_mutated(case)


@ci_settings("special_numbers_and_counts")
@given(fs.mutated_cases(("special_number", "wrong_count", "row_length"), 2))
def test_fuzz_special_numbers_and_counts(case: fs.MutatedCase) -> None:
    """Huge, tiny, NaN/inf and malformed numbers; wrong Frames / CHANNELS counts; rows of wrong length."""
    fs.check_mutated(case)


@ci_settings("random_bytes_load_bvh")
@given(fs.byte_cases())
def test_fuzz_random_bytes_load_bvh(case: fs.BytesCase) -> None:
    """A real file with random bytes (broken UTF-8, NUL, controls) through load_bvh."""
    fs.check_bytes(case)


@ci_settings("deep_hierarchy")
@given(fs.deep_cases)
def test_fuzz_deep_hierarchy(case: fs.DeepCase) -> None:
    """Nesting up to MAX_DEPTH parses; beyond it raises at the first block too deep."""
    fs.check_deep(case)


@ci_settings("wide_hierarchy")
@given(fs.wide_cases)
def test_fuzz_wide_hierarchy(case: fs.WideCase) -> None:
    """A root with up to 3,000 children parses and round-trips."""
    fs.check_wide(case)


# ---------------------------------------------------------------------------------------------
# Exhaustive truncation (deterministic, not hypothesis): every line end of every seed


@pytest.mark.parametrize("name", [n for n, _ in fs.seed_texts() if n.endswith(".bvh")])
def test_fuzz_truncate_at_every_line(name: str) -> None:
    """Cutting a real file or sample (3 frames) after every line, and in the middle of every line, never crashes."""
    text = fs.truncate_frames(dict(fs.seed_texts())[name], 3)
    cuts, pos = [], 0
    for line in fs.split_keepends(text):
        if len(cuts) < 2500:
            cuts += [pos + len(line.rstrip("\r\n")) // 2, pos + len(line)]
        pos += len(line)
    outcomes = {fs.check_parse_or_error(text[:c]) for c in cuts}
    assert "error" in outcomes


# ---------------------------------------------------------------------------------------------
# Big inputs (fuzz_strategies.BIG_CASES; their memory and time are measured by ``bench parse --big``)


@pytest.mark.parametrize("name", sorted(fs.BIG_CASES))
def test_fuzz_big_inputs_parse_or_are_refused(name: str) -> None:
    """Big and hostile inputs: each parses to well-formed data or is refused with a BvhParseError, as stated."""
    make, fails = fs.BIG_CASES[name]
    text = make()
    try:
        data = parse_bvh(text, memory_limit=fs.MEMORY_LIMIT)
    except BvhParseError:
        assert fails, name
        return
    assert not fails, name
    fs.assert_well_formed(data)
    if len(text) < 2_000_000:
        fs.assert_round_trip(data)


def test_fuzz_memory_limit_is_enforced() -> None:
    """A motion bigger than memory_limit raises with the Frames: line instead of allocating."""
    text = fs.rows_text(2, 66, declared=10**6)
    with pytest.raises(BvhParseError, match="too large") as err:
        parse_bvh(text, memory_limit=fs.MEMORY_LIMIT)  # 10^6 x 66 x 8 B = 504 MiB > 64 MiB
    assert err.value.line == text.splitlines().index("Frames: 1000000") + 1


def test_fuzz_deep_limit_matches_parser() -> None:
    """The deep strategy's expectation agrees with MAX_DEPTH at the boundary."""
    assert len(parse_bvh(fs.deep_text(MAX_DEPTH)).skeleton) == MAX_DEPTH - 1
    with pytest.raises(BvhParseError):
        parse_bvh(fs.deep_text(MAX_DEPTH + 1))


def test_fuzz_writer_independent_of_format_bvh() -> None:
    """write_text (the fuzz's own writer) and format_bvh agree on a fixed skeleton."""
    data = parse_bvh(dict(fs.seed_texts())[f"deep_{MAX_DEPTH}"])
    style = fs.Style("\n", "\t", " ", False, "same", "same", "repr", False, False, False, False,
                     "Frames:", "Frame Time:")
    text, sk, m = fs.write_text(data.skeleton, data.motion, style)
    assert parse_bvh(text).skeleton.names == parse_bvh(format_bvh(sk, m)).skeleton.names
    np.testing.assert_array_equal(parse_bvh(text).motion.values, data.motion.values)


# ---------------------------------------------------------------------------------------------
# Regressions found by the fuzz


def test_fuzz_regression_too_deep_fails_fast() -> None:
    """100,000 nested joints (5.8 MB) are rejected at the 257th block (``bench parse --big`` shows that it happens
    without tokenizing the whole file: the peak memory per character of the text).

    Found by the big-input case: the parser tokenized every HIERARCHY line before reading any
    block, so the depth error came after ~6 s and a 175 MB peak (30 bytes per character).
    """
    text = fs.deep_text(100_000)
    with pytest.raises(BvhParseError, match="deeper") as err:
        parse_bvh(text, memory_limit=fs.MEMORY_LIMIT)
    assert err.value.line == 2 + 4 * MAX_DEPTH


_NO_CHANNELS = ("HIERARCHY\nROOT a\n{{\nOFFSET 0 0 0\nCHANNELS {channels}\n}}\nMOTION\nFrames: {frames}\n"
                "Frame Time: 0.1\n")


@pytest.mark.parametrize("frames", ["1" * 400, "9" * 4000])
def test_fuzz_regression_frames_with_hundreds_of_digits(frames: str) -> None:
    """'Frames:' with hundreds of digits raises BvhParseError (was OverflowError formatting the size in GiB)."""
    text = _NO_CHANNELS.format(channels="1 Xrotation", frames=frames) + "0\n"
    with pytest.raises(BvhParseError, match="too large") as err:
        parse_bvh(text, memory_limit=fs.MEMORY_LIMIT)
    assert err.value.line == 8


@pytest.mark.parametrize("frames", ["1000000000000", "1" + "0" * 30, "1" * 400])
def test_fuzz_regression_zero_channels_huge_frame_count(frames: str) -> None:
    """No channels and a huge 'Frames:' raises BvhParseError.

    Was: 10^12 frames parsed into a (10^12, 0) motion (format_bvh then writes 10^12 lines, an
    importer keys 10^12 frames) and 10^30 raised numpy's ValueError. A frame now costs at least
    one value against memory_limit.
    """
    with pytest.raises(BvhParseError, match="too large") as err:
        parse_bvh(_NO_CHANNELS.format(channels="0", frames=frames), memory_limit=fs.MEMORY_LIMIT)
    assert err.value.line == 8
    assert parse_bvh(_NO_CHANNELS.format(channels="0", frames="25")).motion.values.shape == (25, 0)
