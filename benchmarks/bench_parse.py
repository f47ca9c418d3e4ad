# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: parse a generated 10,000-frame, 31-joint (96-channel) CMU-like BVH clip.

Usage: ``python benchmarks/bench_parse.py [frames]`` from any directory (``python3 build.py bench parse``), or
``... bench parse -- --big`` for the big and hostile inputs of ``blender_tests/fuzz_strategies.BIG_CASES``: each
one's tracemalloc peak against ``memory_bound`` (what a parse may take beyond its text), its time, and the peak per
character of 100,000 nested joints (refused at the 257th block without tokenizing the file). Otherwise prints the
median of three runs of :func:`addon.core.bvh.parse_bvh` on the text (the text is generated once with
:func:`tools.make_samples.make_clip`; reading the file from disk is not timed), the same with the
vectorised number reader switched off (the general per-token path, which every block falls
back to for exponents, NaN or errors; the two must give identical arrays, which is checked), and
:func:`~addon.core.bvh_writer.format_bvh` for reference. This is a script, not a timed test.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # allow "python benchmarks/bench_parse.py" from any directory
    sys.path.insert(0, str(ROOT))

from addon.core import bvh  # noqa: E402
from addon.core.bvh import parse_bvh  # noqa: E402
from addon.core.bvh_writer import format_bvh  # noqa: E402
from tools.make_samples import make_clip  # noqa: E402


def median_seconds(fn, repeats: int = 3) -> float:
    """Median wall time of ``repeats`` calls of ``fn()``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(frames: int = 10000) -> float:
    """Run the benchmark and return the median parse time in seconds."""
    text = make_clip(frames, "cmu")
    data = parse_bvh(text)
    sk, motion = data.skeleton, data.motion
    parse_s = median_seconds(lambda: parse_bvh(text))
    plain_values = bvh.plain_values
    bvh.plain_values = lambda *_args: False  # every block through the general path
    try:
        general = parse_bvh(text)
        general_s = median_seconds(lambda: parse_bvh(text))
    finally:
        bvh.plain_values = plain_values
    if not (np.array_equal(general.motion.values, motion.values)
            and np.array_equal(np.signbit(general.motion.values), np.signbit(motion.values))):
        raise SystemExit("the vectorised and the general path disagree")
    format_s = median_seconds(lambda: format_bvh(sk, motion, precision=6))
    print(f"clip: {motion.frame_count} frames x {len(sk)} joints ({sk.channel_count} channels), "
          f"{len(text) / 1e6:.1f} MB of text")
    print(f"parse_bvh:  {parse_s:.3f} s (median of 3)")
    print(f"  general path only: {general_s:.3f} s (identical values)")
    print(f"format_bvh: {format_s:.3f} s (median of 3, 6 decimals)")
    return parse_s


def big() -> None:
    """The big and hostile inputs: peak memory against the stated bound, and time."""
    import tracemalloc

    sys.path.insert(0, str(ROOT / "blender_tests"))  # (the fuzz tests' generators)
    import fuzz_strategies as fs

    from addon.core.bvh import BvhParseError

    def peak(fn) -> tuple[int, float, object]:
        tracemalloc.start()
        t0 = time.perf_counter()
        try:
            out = fn()
        except BvhParseError as err:
            out = err
        finally:
            seconds = time.perf_counter() - t0
            _, top = tracemalloc.get_traced_memory()
            tracemalloc.stop()
        return top, seconds, out

    print(f"{'case':42} {'text MB':>8} {'peak MiB':>9} {'bound MiB':>10} {'within':>7} {'s':>6}  outcome")
    rows = []
    for name in sorted(fs.BIG_CASES):
        text = fs.BIG_CASES[name][0]()
        top, seconds, out = peak(lambda t=text: parse_bvh(t, memory_limit=fs.MEMORY_LIMIT))
        values = 0 if isinstance(out, Exception) else out.motion.values.size
        bound = fs.memory_bound(len(text), values)
        outcome = "refused" if isinstance(out, Exception) else f"{out.motion.frame_count} frames"
        rows.append((name, len(text) / 1e6, top / 2**20, bound / 2**20, top <= bound, seconds, outcome))
        print(f"{name:42} {rows[-1][1]:8.2f} {rows[-1][2]:9.1f} {rows[-1][3]:10.1f} "
              f"{'yes' if top <= bound else 'NO':>7} {seconds:6.2f}  {outcome}")
    text = fs.deep_text(100_000)
    top, seconds, out = peak(lambda: parse_bvh(text, memory_limit=fs.MEMORY_LIMIT))
    deep = (f"100,000 nested joints ({len(text) / 1e6:.1f} MB): refused={isinstance(out, Exception)} in {seconds:.2f} "
            f"s, peak {top / len(text):.1f} bytes per character (tokenizing the whole file took about 30)")
    print(deep)
    if "--doc" in sys.argv[1:]:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from common import doc_header, write_doc_section

        lines = ["## bench parse --big", "", doc_header("python3 build.py bench parse -- --big --doc") + ".", "",
                 f"- {sum(r[4] for r in rows)} of {len(rows)} big inputs within their stated memory bound; {deep}", "",
                 "| case | text MB | peak MiB | bound MiB | within | seconds | outcome |",
                 "|---|---|---|---|---|---|---|"]
        lines += [f"| {r[0]} | {r[1]:.2f} | {r[2]:.1f} | {r[3]:.1f} | {'yes' if r[4] else 'no'} | {r[5]:.2f} | {r[6]} |"
                  for r in rows]
        write_doc_section(ROOT / "docs" / "benchmarks.md", "bench parse --big", "\n".join(lines) + "\n")


if __name__ == "__main__":
    if "--big" in sys.argv[1:]:
        big()
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 10000)
