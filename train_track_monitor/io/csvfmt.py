"""Numeric CSV rows formatted by numpy, byte for byte what ``%`` formatting gives.

``rows(row_fmt, arr)`` equals ``row_fmt % row`` and a newline, row after row, for a
row format of comma-separated ``%.Nf``, ``%.Ne`` and ``%d`` fields (profile.csv,
truth.csv). Every value's decimal digits come from one correctly rounded product
with an exact power of ten, as integers, four digits at a time from a table of
4-byte words; the words are written straight into one byte matrix of fixed-width
rows (a sign that is absent and an integer part's leading zeros are zero bytes,
dropped at the end), consecutive fields of one format together. Python's formatting
is correctly rounded (the exact binary value, ties to even); the product is within
half an ulp of the exact scaled value, so its rounding is the same except where its
fraction lies within ``TIE_BAND`` of one half. Those values, and any a product cannot
place exactly (non-finite, a power of ten beyond 10^22, an ``%d`` value that is not 0
or 1, an ``%f`` value of 2^39 units of its last digit or more, an ``%e`` with more than
``SCI_MAX_DIGITS`` digits after the point), are left to ``%`` formatting, row by row.

An ``%e`` value's decimal exponent is ``floor(log10)`` of it, corrected where the
scaled value falls outside its ``D + 1`` digits; one too high can only stand for a
value within a few ulps below a power of ten, which ``%`` rounds up to that power
(the same bytes).
"""
from __future__ import annotations

import re

import numpy as np

FIELD = re.compile(r"%\.(\d+)([fe])|%d")
TIE_BAND = 1e-4                      # of a unit; the product's error is < 2e-5 (%e, < 1e11) and 3e-5 (%f)
FIXED_MAX = 2.0 ** 39                # %f: scaled values below this (half an ulp = 3e-5)
SCI_MAX_DIGITS = 10                  # %e: D + 1 digits < 1e11 < 2^37 (half an ulp < 1e-5)
_POW10 = 10.0 ** np.arange(23)       # exact doubles
_ZERO, _DOT, _MINUS, _PLUS, _E, _COMMA, _NL = 48, 46, 45, 43, 101, 44, 10
_U4 = np.dtype("<u4")


def _fields(row_fmt: str) -> list[tuple[str, int]] | None:
    """[(kind, digits)] of a row format the fast path handles, else None."""
    out = []
    for p in row_fmt.split(","):
        mt = FIELD.fullmatch(p)
        if mt is None:
            return None
        kind, digits = ("d", 0) if mt.group(0) == "%d" else (mt.group(2), int(mt.group(1)))
        if kind == "f" and digits > 22 or kind == "e" and not 1 <= digits <= SCI_MAX_DIGITS:
            return None
        out.append((kind, digits))
    return out


def _table(width: int, blank_zeros: bool, keep_last: bool) -> np.ndarray:
    """4-byte words (little-endian: the first character lowest) of 0..9999 as ``width``
    digits (the leading ones shifted out), optionally leading zeros as zero bytes
    (``keep_last``: the units digit stays, as the only digit of 0)."""
    v = np.arange(10_000)
    dig = (v[:, None] // np.array([1000, 100, 10, 1]) % 10 + _ZERO).astype(np.uint8)
    if blank_zeros:
        place = np.array([1000, 100, 10, 1])
        lead = v[:, None] < place                        # a leading zero
        if keep_last:
            lead[:, 3] = False
        dig[lead] = 0
    word = np.ascontiguousarray(dig).view(_U4).ravel()
    return word >> np.uint32(8 * (4 - width)) if width < 4 else word


_LUT = {g: _table(g, False, False) for g in (1, 2, 3, 4)}   # _LUT[g][v]: v's last g digits, zero-padded
_LUT_BLANK = _table(4, True, False)                          # leading zeros (all of 0) as zero bytes
_LUT_UNITS = _table(4, True, True)                           # the same, 0 as "0"
_LUT_DD = np.ascontiguousarray(np.column_stack([                # 10..99 as "d.d" (0 as "0.0"), 4th byte 0
    np.arange(100) // 10 + _ZERO, np.full(100, _DOT), np.arange(100) % 10 + _ZERO, np.zeros(100)
]).astype(np.uint8)).view(_U4).ravel()
_LUT_EXP = np.ascontiguousarray(np.column_stack([                # e = -99..99 as "e-05", "e+07" (index e + 99)
    np.full(199, _E), np.where(np.arange(-99, 100) < 0, _MINUS, _PLUS),
    np.abs(np.arange(-99, 100)) // 10 + _ZERO, np.abs(np.arange(-99, 100)) % 10 + _ZERO
]).astype(np.uint8)).view(_U4).ravel()


def rows(row_fmt: str, arr: np.ndarray) -> str:
    """``arr``'s rows as CSV lines (each ending in a newline) in ``row_fmt``."""
    arr = np.asarray(arr, dtype=float)
    if not arr.size:
        return ""
    fields = _fields(row_fmt)
    if fields is None or arr.ndim != 2 or arr.shape[1] != len(fields):
        return ((row_fmt + "\n") * arr.shape[0]) % tuple(arr.ravel().tolist())
    n = arr.shape[0]
    cols_first = np.ascontiguousarray(arr.T)  # a column's values adjacent: numpy's loops run over n
    pieces: list[tuple] = []                 # (offset in the row, dtype, values (c, n), field stride, fields)
    slow = np.zeros(n, bool)
    at = j = 0
    while j < len(fields):
        c = 1
        while j + c < len(fields) and fields[j + c] == fields[j]:
            c += 1                           # a run of one format: computed and written together
        kind, digits = fields[j]
        v = cols_first[j:j + c]
        width, got, bad = (_fixed if kind == "f" else _sci if kind == "e" else _flag)(v, digits)
        stride = width + 1
        pieces += [(at + o, dt, x, stride, c) for o, dt, x in got]
        pieces.append((at + width, np.uint8, np.uint8(_COMMA), stride, c - 1))      # separators
        pieces.append((at + width + (c - 1) * stride, np.uint8, np.uint8(_NL if j + c == len(fields) else _COMMA),
                       stride, 1))
        for i in range(c):
            slow |= bad[i]
        at += c * stride
        j += c
    row_w = at
    buf = np.empty(n * row_w, np.uint8)
    for offset, dt, x, stride, cols in pieces:          # in order: a word's spare bytes are written after it
        for i in range(cols):                            # one field at a time: numpy's loop runs over the rows
            np.ndarray((n,), dt, buf, offset + i * stride, (row_w,))[...] = x[i] if np.ndim(x) else x
    if not slow.any():
        return buf.tobytes().translate(None, b"\0").decode("ascii")
    whole = buf.tobytes()                    # the slow rows' bytes come from % formatting
    line = row_fmt + "\n"
    out, start = [], 0
    for i in np.flatnonzero(slow).tolist():
        out += [whole[start * row_w:i * row_w].translate(None, b"\0"), (line % tuple(arr[i].tolist())).encode()]
        start = i + 1
    out.append(whole[start * row_w:].translate(None, b"\0"))
    return b"".join(out).decode("ascii")


def _digits(x: np.ndarray, m: int, offset: int) -> list[tuple]:
    """Pieces writing integers ``x`` (int64, 0 ≤ x < 10^m) as ``m`` zero-padded digits at
    ``offset``: the leading 1-4 digits as one word whose spare bytes the following
    groups (or whatever the field writes after them, within 3 bytes) overwrite."""
    if m <= 0:
        return []
    groups = []
    for _ in range((m - 1) // 4):
        q = x // 10_000
        groups.append(x - q * 10_000)
        x = q
    g0 = m - 4 * len(groups)
    out = [(offset, _U4, _LUT[g0][x])]
    out += [(offset + g0 + 4 * i, _U4, _LUT[4][g]) for i, g in enumerate(reversed(groups))]
    return out


def _sign(v: np.ndarray) -> tuple[list, int]:
    """The sign byte's piece ('-' or a zero byte) and its width; none where no value is
    negative (fewer zero bytes to drop)."""
    neg = np.signbit(v)
    if not neg.any():
        return [], 0
    return [(0, np.uint8, neg.view(np.uint8) * np.uint8(_MINUS))], 1


def _near_tie(r: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Where r's rounding d = floor(r + 0.5) is within TIE_BAND of going the other way."""
    return np.abs(r - d) > 0.5 - TIE_BAND


def _fixed(v: np.ndarray, digits: int):
    """``%.{digits}f`` of (c, n) values: the field width, its pieces, where % must format."""
    a = np.abs(v)
    r = a * _POW10[digits]
    ok = r < FIXED_MAX                                   # finite, and the product within 3e-5 of a unit
    r = np.where(ok, r, 0.0)
    d = np.floor(r + 0.5)
    bad = ~ok | _near_tie(r, d)
    di = d.astype(np.int64)
    unit = 10 ** digits
    ip = whole = di // unit
    pieces, s = _sign(v)
    n_int = len(str(int(ip.max())))
    if digits and n_int == len(str(int(ip.min()))):     # one width: the digits as they are (no zeros to drop)
        pieces += _digits(ip, n_int, s)                  # (a spare byte of the first word: the point, the fraction)
        at = s + n_int
    else:
        at = _int_part(ip, n_int, s, pieces)
    if digits:
        frac = di - whole * unit
        pieces.append((at, np.uint8, np.uint8(_DOT)))
        pieces += (_digits if digits >= 3 else _byte_digits)(frac, digits, at + 1)
        at += 1 + digits
    return at, pieces, bad


def _int_part(ip: np.ndarray, n_int: int, offset: int, pieces: list) -> int:
    """An integer part of up to ``n_int`` digits at ``offset`` in 4-digit groups, its leading
    zeros zero bytes (to be dropped); where it ends."""
    groups = max(1, (n_int + 3) // 4)
    g = []
    for _ in range(groups - 1):
        q = ip // 10_000
        g.append(ip - q * 10_000)
        ip = q
    g.append(ip)                                         # g[k]: digits 4k..4k+3 from the right
    higher = None                                        # a nonzero group above: zeros are digits
    for k in range(groups - 1, -1, -1):
        blank = _LUT_UNITS if k == 0 else _LUT_BLANK
        word = blank[g[k]] if higher is None else np.where(higher, _LUT[4][g[k]], blank[g[k]])
        pieces.append((offset + 4 * (groups - 1 - k), _U4, word))
        if k:
            higher = g[k] > 0 if higher is None else higher | (g[k] > 0)
    return offset + 4 * groups


def _byte_digits(x: np.ndarray, m: int, offset: int) -> list[tuple]:
    """``_digits`` one byte at a time (where a word would reach past the field's separator)."""
    word = _LUT[m][x]
    return [(offset + i, np.uint8, ((word >> np.uint32(8 * i)) & np.uint32(0xFF)).astype(np.uint8))
            for i in range(m)]


def _sci(v: np.ndarray, digits: int):
    """``%.{digits}e`` of (c, n) values: the field width, its pieces, where % must format."""
    a = np.abs(v)
    pos = (a > 0) & (a < np.inf)
    a = np.where(pos, a, 1.0)                            # zeros, NaN and inf: not scaled
    e = np.floor(np.log10(a)).astype(np.int64)
    lo, hi = 10.0 ** digits, 10.0 ** (digits + 1)
    k = digits - e
    if 0 <= int(k.min()) and int(k.max()) <= 22:        # one exact power of ten multiplies (|e| < 100)
        r, exact = a * _POW10[k], None
    else:
        r, exact = _scaled(a, k)
    d = np.floor(r + 0.5)
    tie = _near_tie(r, d)
    outside = (d < lo) | (d >= hi)
    off = np.flatnonzero(outside)                        # log10 one off near a power of ten
    if off.size:
        e1, r1, d1, t1, o1 = (x.reshape(-1) for x in (e, r, d, tie, outside))
        exact = np.ones(a.shape, bool) if exact is None else exact
        x1, a1 = exact.reshape(-1), a.reshape(-1)
        for _ in range(2):
            if not off.size:
                break
            e1[off] += np.where(d1[off] >= hi, 1, -1)
            r1[off], x1[off] = _scaled(a1[off], digits - e1[off])
            d1[off] = np.floor(r1[off] + 0.5)
            t1[off] |= _near_tie(r1[off], d1[off])       # a rounding that chose the exponent: % decides
            o1[off] = (d1[off] < lo) | (d1[off] >= hi)
            off = off[o1[off]]
    wrong = tie | outside
    if exact is not None:
        wrong |= ~exact | (np.abs(e) >= 100)             # (exact: |e| ≤ digits + 22)
    bad = np.where(pos, wrong, v != 0)                   # and non-finite values: %
    good = pos & ~bad
    di = np.where(good, d, 0.0).astype(np.int64)         # zeros (and what % formats): 0.000e+00
    e = np.where(good, e, 0)
    unit = 10 ** (digits - 1)
    top = di // unit                                     # the first two digits
    pieces, s = _sign(v)
    pieces += [(s, _U4, _LUT_DD[top])] + _digits(di - top * unit, digits - 1, s + 3) + \
        [(s + digits + 2, _U4, _LUT_EXP[e + 99])]
    return s + digits + 6, pieces, bad


def _scaled(a: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a × 10^k with one rounding (10^|k| exact for |k| ≤ 22: one factor is 1), and where that holds."""
    exact = np.abs(k) <= 22
    return a * _POW10[np.clip(k, 0, 22)] / _POW10[np.clip(-k, 0, 22)], exact


def _flag(v: np.ndarray, _digits_unused: int):
    """``%d`` of 0/1 columns (the valid flag)."""
    one = v == 1
    return 1, [(0, np.uint8, (one.view(np.uint8) + np.uint8(_ZERO)))], ~(one | (v == 0))
