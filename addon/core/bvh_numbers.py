# SPDX-License-Identifier: GPL-3.0-or-later
"""The BVH reader's vectorised parser of plain decimals (MOTION rows), numpy only: see :func:`plain_values`.

:func:`addon.core.bvh.parse_bvh` uses it block by block and falls back to Python's string split and numpy's
string-to-float conversion for a block it does not handle.
"""

from __future__ import annotations

import numpy as np

__all__ = ["plain_values", "MAX_DIGITS"]

MAX_DIGITS = 15  # digits per token on the vectorised path: the mantissa stays below 2**53


def plain_values(c: np.ndarray, width: int, out: np.ndarray) -> bool:
    """Parse LF-separated rows of ``width`` plain decimals each into ``out``, vectorised; False if it cannot.

    ``c`` is the ASCII text as ``uint8``; lines without tokens (blank) are skipped, every other line
    must hold ``width`` tokens, and ``out`` (1-D) receives the values of all rows in order.

    Handles the usual MOTION text: tokens of the form ``[+-]digits[.digits]`` (``1.``, ``.5``
    included) with at most :data:`MAX_DIGITS` digits, no exponents. Each token is parsed as an
    exact integer mantissa (digits combined in small integer types, at most 15 digits, so below
    2**53) divided by an exact power of ten: IEEE division rounds correctly, so the result is the
    same double as ``float(token)``. Anything else (exponents, NaN, other characters, long
    mantissas, a row of the wrong length, a malformed token) returns False, and the caller uses
    the general per-token path, which also finds the exact error.

    Works on the bytes: token edges from whitespace transitions, the dot of every token located
    from its end (one pass per distinct number of decimals), then the digits gathered into
    ``(digits, tokens)`` rows aligned on the dot.
    """
    if not c.size:
        return False
    n_minus = np.count_nonzero(c == 45)
    n_plus = np.count_nonzero(c == 43)
    dots = np.count_nonzero(c == 46)
    n_other = (np.count_nonzero((c - np.uint8(48)) < 10) + np.count_nonzero(c == 32)
               + np.count_nonzero((c - np.uint8(9)) < 4))  # digits, spaces, \t \n \v \f
    if n_minus + n_plus + dots + n_other != c.size:
        return False
    tok = c > 32
    edges = np.flatnonzero(tok[1:] != tok[:-1]) + 1
    if tok[0]:
        edges = np.concatenate(([0], edges))
    if tok[-1]:
        edges = np.concatenate((edges, [c.size]))
    s, e = edges[0::2], edges[1::2]
    t = s.size
    if t != out.size:
        return False
    per_line = np.diff(np.searchsorted(s, np.flatnonzero(c == 10)), prepend=0, append=t)
    if not ((per_line == width) | (per_line == 0)).all():
        return False
    first = c[s]
    neg = first == 45
    signed = neg | (first == 43)
    if np.count_nonzero(signed) != n_minus + n_plus:
        return False
    length = e - s
    if dots:
        # Dot position per token: try the first token's number of decimals for all tokens at once
        # (fixed-format files need no second pass), then every other count on the tokens left.
        lead = c[s[0]:e[0]].tobytes().rfind(b".")
        f0 = int(e[0] - 1 - s[0] - lead) if lead >= 0 else 0
        pos = e - (1 + f0)
        hit = (length > f0) & (c[np.maximum(pos, 0)] == 46)
        found = int(np.count_nonzero(hit))
        q = np.where(hit, pos, e)
        if found != dots:
            rem = np.flatnonzero(~hit)
            for f in range(int(length.max())):
                if f == f0:
                    continue
                pos = e[rem] - (1 + f)
                hit = (length[rem] > f) & (c[np.maximum(pos, 0)] == 46)
                nh = int(np.count_nonzero(hit))
                if nh:
                    q[rem[hit]] = pos[hit]
                    found += nh
                    if found == dots:
                        break
                    rem = rem[~hit]
            if found != dots:
                return False
    else:
        q = e
    ip = q - s - signed
    fp = e - q - (q < e)
    if (ip + fp < 1).any():
        return False
    a, fm = int(ip.max()), int(fp.max())
    n = a + fm
    if n > MAX_DIGITS:
        return False
    rows = np.arange(n + 1)
    idx = (q - a)[None, :] + rows[:, None]
    g = np.take(c, idx, mode="clip")  # (n + 1, t): row a holds the dot
    ip8, fp8 = ip.astype(np.int8), fp.astype(np.int8)
    m = 16 if n > 8 else 8 if n > 4 else 4
    d = np.zeros((m, t), dtype=np.uint8)
    lo = d[m - n:m - n + a]
    np.subtract(g[:a], 48, out=lo)
    lo *= ip8[None, :] >= (a - rows[:a])[:, None]
    hi = d[m - fm:] if fm else d[m:]
    np.subtract(g[a + 1:], 48, out=hi)
    if fp.min() < fm:  # (fixed-format rows all have fm decimals)
        hi *= fp8[None, :] >= (rows[a + 1:] - a)[:, None]
    # Tree of base-10 combines in small integer types: pairs, quads, octets.
    x = d[0::2] * np.uint8(10) + d[1::2]  # uint8 <= 99
    x = x.astype(np.uint16)
    if x.shape[0] > 1:
        x = x[0::2] * np.uint16(100) + x[1::2]  # <= 9999
    x = x.astype(np.uint32)
    if x.shape[0] > 1:
        x = x[0::2] * np.uint32(10000) + x[1::2]  # <= 99999999
    if x.shape[0] > 1:
        mant = x[0].astype(np.float64) * 1e8 + x[1]
    else:
        mant = x[0].astype(np.float64)
    np.divide(mant, 10.0 ** fm, out=out)
    if n_minus:
        out *= 1.0 - 2.0 * neg
    return True
