# SPDX-License-Identifier: GPL-3.0-or-later
"""numpy's OpenBLAS on one thread while a solve runs (:func:`one_thread`).

The solver's linear algebra is many small matrices at once (8x8 blocks, one per frame), and on those OpenBLAS's
threads cost more than they bring: measured with numpy 1.26 on two cores, a batched inverse of 5,000 8x8 matrices
takes 21 ms on two threads against 7 ms on one, and a 10,000-frame solve uses twice the CPU for the same wall
time. OpenBLAS has no Python interface; numpy loads it as a shared library whose ``openblas_set_num_threads``
(with the suffix ``64_`` in numpy's own wheels, the prefix ``scipy_`` from numpy 2) sets its thread count for the
process. Where no OpenBLAS is found (another BLAS, a platform without it) nothing changes.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import re
from collections.abc import Iterator


@functools.lru_cache(maxsize=1)
def _thread_controls() -> tuple[tuple[object, object], ...]:
    """``((get, set), ...)`` the thread-count functions of each OpenBLAS this process has loaded."""
    import numpy

    paths = set()
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:  # Linux: every loaded library
            paths.update(re.findall(r"(/\S*openblas\S*)", maps.read()))
    except OSError:
        pass
    base = os.path.dirname(numpy.__file__)  # numpy's own wheels bundle it here (Windows, macOS)
    for folder in (os.path.join(base, ".libs"), os.path.join(base, ".dylibs"), base + ".libs"):
        if os.path.isdir(folder):
            paths.update(os.path.join(folder, n) for n in os.listdir(folder) if "openblas" in n.lower())
    found = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ("scipy_openblas", "openblas"):
            for suffix in ("64_", ""):
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype = ctypes.c_int
                    put.argtypes = [ctypes.c_int]
                    found.append((get, put))
    return tuple(found)


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Run the body with numpy's OpenBLAS on one thread, then give it back its thread count."""
    controls = _thread_controls()
    before = [get() for get, _put in controls]
    for _get, put in controls:
        put(1)
    try:
        yield
    finally:
        for (_get, put), n in zip(controls, before):
            put(n)
