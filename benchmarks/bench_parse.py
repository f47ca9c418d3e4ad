# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: parse a generated 10,000-frame, 31-joint (96-channel) CMU-like BVH clip.

Usage: ``python benchmarks/bench_parse.py [frames]`` from any directory. Prints the median of
three runs of :func:`addon.core.bvh.parse_bvh` on the text (the text is generated once with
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


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10000)
