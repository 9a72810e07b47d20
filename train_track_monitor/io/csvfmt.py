"""Numeric CSV rows formatted by numpy, byte for byte what ``%`` formatting gives.

``rows(row_fmt, arr)`` equals ``row_fmt % row`` and a newline, row after row, for a
row format of comma-separated ``%.Nf``, ``%.Ne`` and ``%d`` fields (profile.csv,
truth.csv), in about 0.6 of the CPU time (125 000 profile rows: 0.116 s against
0.186 s): every value's decimal digits come from one correctly rounded product
with an exact power of ten, four digits at a time from a table, and the rows are
laid out in one byte matrix. Python's formatting is correctly rounded (the exact binary
value, ties to even); the product is within half an ulp of the exact scaled
value, so its rounding is the same except where its fraction lies within
``TIE_BAND`` of one half. Those values, and any a product cannot place exactly
(non-finite, a power of ten beyond 10^22, an ``%d`` value that is not 0 or 1,
an ``%f`` value of 2^39 units of its last digit or more), are left to ``%`` formatting, row by row.
"""
from __future__ import annotations

import re

import numpy as np

FIELD = re.compile(r"%\.(\d+)([fe])|%d")
TIE_BAND = 1e-4                      # of a unit; the product's error is < 1e-6 (%e, ≤ 1e10) and 3e-5 (%f)
FIXED_MAX = 2.0 ** 39                # %f: scaled values below this (half an ulp = 3e-5)
_POW10 = 10.0 ** np.arange(23)       # exact doubles
_ZERO, _DOT, _MINUS, _PLUS, _E = 48, 46, 45, 43, 101


def _fields(row_fmt: str) -> list[tuple[str, int]] | None:
    """[(kind, digits)] of a row format the fast path handles, else None."""
    parts = row_fmt.split(",")
    out = []
    for p in parts:
        mt = FIELD.fullmatch(p)
        if mt is None:
            return None
        out.append(("d", 0) if mt.group(0) == "%d" else (mt.group(2), int(mt.group(1))))
    return out


def rows(row_fmt: str, arr: np.ndarray) -> str:
    """``arr``'s rows as CSV lines (each ending in a newline) in ``row_fmt``."""
    arr = np.asarray(arr, dtype=float)
    if not arr.size:
        return ""
    fields = _fields(row_fmt)
    if fields is None or arr.ndim != 2 or arr.shape[1] != len(fields):
        return ((row_fmt + "\n") * arr.shape[0]) % tuple(arr.ravel().tolist())
    n = arr.shape[0]
    parts, slow = [], np.zeros(n, bool)
    for j, (kind, digits) in enumerate(fields):
        got, bad = (_fixed if kind == "f" else _sci if kind == "e" else _flag)(arr[:, j], digits)
        parts += got + [(ord(",") if j < len(fields) - 1 else ord("\n"), None)]
        slow |= bad
    width = sum(1 if np.ndim(p) == 0 else p.shape[1] for p, _ in parts)
    mat, keep = np.empty((n, width), np.uint8), np.ones((n, width), bool)
    at = 0
    for p, k in parts:                                   # bytes (one, or n × w), and which are kept
        w = 1 if np.ndim(p) == 0 else p.shape[1]
        mat[:, at:at + w] = p
        if k is not None:
            keep[:, at:at + w] = k
        at += w
    if not slow.any():
        return mat[keep].tobytes().decode("ascii")
    keep[slow] = False                                   # those rows come from % formatting
    fast = mat[keep].tobytes().decode("ascii")
    ends = np.cumsum(keep.sum(axis=1))
    line = row_fmt + "\n"
    out, at = [], 0
    for i in np.flatnonzero(slow).tolist():
        end = int(ends[i])
        out += [fast[at:end], line % tuple(arr[i].tolist())]
        at = end
    out.append(fast[at:])
    return "".join(out)


_LUT4 = (np.arange(10_000)[:, None] // np.array([1000, 100, 10, 1]) % 10 + _ZERO).astype(np.uint8)   # 0000..9999


def _digits(d: np.ndarray, width: int) -> np.ndarray:
    """The decimal digits (ASCII) of non-negative integers below 2^53 (given as floats or
    ints), zero-padded to ``width``: four at a time from a table (float quotients: exact here)."""
    d = np.asarray(d, float)
    groups = []
    for _ in range((width + 3) // 4):
        q = np.floor(d / 1e4)
        groups.append(_LUT4[(d - q * 1e4).astype(np.intp)])
        d = q
    out = np.hstack(groups[::-1]) if len(groups) > 1 else groups[0]
    return out[:, out.shape[1] - width:]


def _sign(neg: np.ndarray) -> list:
    return [(np.where(neg, _MINUS, 0).astype(np.uint8)[:, None], neg[:, None])]


def _near_tie(r: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Where r's rounding d = floor(r + 0.5) is within TIE_BAND of going the other way."""
    return np.abs(r - d) > 0.5 - TIE_BAND


def _fixed(v: np.ndarray, digits: int):
    """``%.{digits}f``: the bytes (and which are kept), the rows left to % formatting."""
    a = np.abs(v)
    r = a * _POW10[digits]
    ok = r < FIXED_MAX                                   # finite, and the product within 3e-5 of a unit
    r = np.where(ok, r, 0.0)
    d = np.floor(r + 0.5)
    bad = ~ok | _near_tie(r, d)
    ip = np.floor(d / _POW10[digits])
    idig = _digits(ip, INT_DIGITS)
    n_int = np.maximum(1, np.searchsorted(_POW10[:INT_DIGITS], ip, side="right"))
    parts = _sign(np.signbit(v)) + [(idig, np.arange(INT_DIGITS)[None, :] >= INT_DIGITS - n_int[:, None])]
    if digits:
        parts += [(_DOT, None), (_digits(d - ip * _POW10[digits], digits), None)]
    return parts, bad


INT_DIGITS = 12                      # of an %f value's integer part below 2^39


def _sci(v: np.ndarray, digits: int):
    """``%.{digits}e``: the bytes (and which are kept), the rows left to % formatting."""
    a = np.abs(v)
    pos = np.isfinite(a) & (a > 0)
    a = np.where(pos, a, 1.0)                            # zeros, NaN and inf: not scaled
    e = np.floor(np.log10(a)).astype(np.int64)
    lo, hi = 10 ** digits, 10 ** (digits + 1)
    r, exact = _scaled(a, digits - e)
    d = np.floor(r + 0.5)
    tie = _near_tie(r, d)
    off = np.flatnonzero((d < lo) | (d >= hi))           # log10 one off near a power of ten
    for _ in range(2):
        if not off.size:
            break
        e[off] += np.where(d[off] >= hi, 1, -1)
        r[off], exact[off] = _scaled(a[off], digits - e[off])
        d[off] = np.floor(r[off] + 0.5)
        tie[off] |= _near_tie(r[off], d[off])            # a rounding that chose the exponent: % decides
        off = off[(d[off] < lo) | (d[off] >= hi)]
    bad = ~np.isfinite(v) | (pos & (~exact | tie | (d < lo) | (d >= hi) | (np.abs(e) >= 100)))
    d = np.where(pos & ~bad, d, 0.0)
    dig = _digits(np.where(bad, lo, d), digits + 1)
    e = np.where(pos & ~bad, e, 0)
    es = np.where(e < 0, _MINUS, _PLUS).astype(np.uint8)[:, None]
    parts = _sign(np.signbit(v)) + [(dig[:, :1], None)]
    if digits:
        parts += [(_DOT, None), (dig[:, 1:], None)]
    return parts + [(_E, None), (es, None), (_LUT4[np.abs(e)][:, 2:], None)], bad


def _scaled(a: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a × 10^k with one rounding (10^|k| exact for |k| ≤ 22: one factor is 1), and where that holds."""
    exact = np.abs(k) <= 22
    return a * _POW10[np.clip(k, 0, 22)] / _POW10[np.clip(-k, 0, 22)], exact


def _flag(v: np.ndarray, _digits_unused: int):
    """``%d`` of a 0/1 column (the valid flag)."""
    one = v == 1
    return [(np.where(one, _ZERO + 1, _ZERO).astype(np.uint8)[:, None], None)], ~(one | (v == 0))
