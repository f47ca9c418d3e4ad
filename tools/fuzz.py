#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Long fuzzing run of the parser (and the solver, when its fuzz module is present).

    python3 tools/fuzz.py --minutes N [--seed S] [--only NAME ...]
    python3 build.py fuzz --minutes N          (the same, under the bpy 5.0 venv)

Runs the properties of ``blender_tests/fuzz_strategies.py`` (and ``fuzz_solver_strategies.py``)
round-robin, in chunks of hypothesis examples with a random seed per chunk, until N minutes
have passed. Prints the cases run per property (split by outcome), every failure with its
minimal (shrunk) example, and exits 1 when anything failed. ``--seed`` makes a run repeatable.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
for _p in (ROOT, ROOT / "blender_tests"):  # a development tool, run from a checkout: import the tests' helpers
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

import fuzz_strategies  # noqa: E402
from hypothesis import given  # noqa: E402
from hypothesis import seed as hypothesis_seed  # noqa: E402

#: Examples per hypothesis run (a run ends with shrinking when it finds a failure).
CHUNK = 200


def load_properties() -> list[Any]:
    """Parser properties, plus the solver's when ``fuzz_solver_strategies`` imports."""
    props = list(fuzz_strategies.PARSER_PROPERTIES)
    try:
        import fuzz_solver_strategies
    except ImportError as err:
        print(f"solver fuzz not available ({err}); parser only", flush=True)
    else:
        props += list(fuzz_solver_strategies.SOLVER_PROPERTIES)
    return props


def _short(value: Any, limit: int = 3000) -> str:
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def run_chunk(prop: Any, chunk_seed: int, counts: Counter, examples: int) -> tuple[str, str] | None:
    """One hypothesis run of ``examples`` cases; returns ``(error, minimal example)`` on failure."""
    last: dict[str, Any] = {}

    def check(case: Any) -> None:
        try:
            outcome = prop.check(case)
        except BaseException as err:
            last["case"] = case  # hypothesis replays the shrunk example last
            last["error"] = "".join(traceback.format_exception(type(err), err, err.__traceback__)[-3:])
            counts["failing calls"] += 1
            raise
        counts[str(outcome)] += 1

    test = fuzz_strategies.fuzz_settings(prop, examples, derandomize=False)(
        hypothesis_seed(chunk_seed)(given(prop.strategy())(check)))
    try:
        test()
    except Exception as err:  # noqa: BLE001 - the tool reports every failure, whatever its type
        tb = last.get("error") or "".join(traceback.format_exception(type(err), err, err.__traceback__)[-6:])
        return tb, _short(last.get("case"))
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=5.0, help="how long to fuzz (default 5)")
    parser.add_argument("--seed", type=int, default=None, help="base seed (default: random; printed)")
    parser.add_argument("--only", nargs="*", default=None, help="property names to run")
    parser.add_argument("--chunk-seed", type=int, default=None, help="re-run one failing chunk (with --only)")
    args = parser.parse_args(argv)
    base = args.seed if args.seed is not None else random.SystemRandom().randrange(2**32)
    props = [p for p in load_properties() if not args.only or p.name in args.only]
    if not props:
        parser.error(f"no property matches {args.only}")
    print(f"fuzzing {len(props)} properties for {args.minutes:g} min, seed {base}", flush=True)
    counts = {p.name: Counter() for p in props}
    if args.chunk_seed is not None:
        for prop in props:
            found = run_chunk(prop, args.chunk_seed, counts[prop.name], CHUNK)
            print(f"{prop.name}: {dict(counts[prop.name])}")
            if found is not None:
                print(f"{found[0]}\nminimal example:\n{found[1]}")
                return 1
        return 0
    failures: dict[str, tuple[int, str, str]] = {}
    end = time.monotonic() + 60.0 * args.minutes
    rnd = random.Random(base)
    rounds = 0
    while time.monotonic() < end:
        live = [p for p in props if p.name not in failures]
        if not live:
            break
        for prop in live:
            if time.monotonic() >= end:
                break
            chunk_seed = rnd.randrange(2**32)
            found = run_chunk(prop, chunk_seed, counts[prop.name], CHUNK)
            if found is not None:
                failures[prop.name] = (chunk_seed, *found)
                print(f"FAILURE in {prop.name} (chunk seed {chunk_seed})", flush=True)
        rounds += 1
    total = 0
    print(f"\n{rounds} rounds; cases run per property (a case is one call of the check, shrinking included):")
    for p in props:
        c = counts[p.name]
        n = sum(c.values())
        total += n
        split = ", ".join(f"{k} {v}" for k, v in sorted(c.items()))
        print(f"  {p.name:34s} {n:8d}   ({split})")
    print(f"  {'total':34s} {total:8d}")
    if not failures:
        print("no failures")
        return 0
    for name, (chunk_seed, tb, case) in failures.items():
        print(f"\n=== {name}: failed (re-run: --only {name} --chunk-seed {chunk_seed})\n{tb}\n"
              f"minimal example:\n{case}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
