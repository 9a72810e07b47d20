"""Rows of stamps and a float matrix in preallocated arrays (the streaming core's buffers)."""
from __future__ import annotations

import numpy as np


class Rows:
    """Rows of stamps ``t`` and a float matrix ``f`` (views of the live rows), appended at the
    end and dropped from the front in preallocated arrays, so a call costs what it adds, not a
    copy of all the rows held. A view taken stays valid until the next ``append`` or ``keep``:
    an append that finds the arrays full moves the live rows to their front, in place (fresh
    arrays only to grow: a new array's pages cost the kernel more than the copy, 1 ms for a
    10 000-row block), and ``keep`` rewrites them."""

    def __init__(self, width: int, capacity: int = 2048):
        self._t = np.zeros(capacity, np.int64)
        self._f = np.zeros((capacity, width))
        self.lo = self.hi = 0

    def append(self, t: np.ndarray, *cols: np.ndarray) -> None:
        """Rows of stamps t, their columns given side by side (each k×w or k)."""
        k, live = t.size, self.hi - self.lo
        if self.hi + k > self._t.size:                     # full: move the live rows to the front, or grow
            if live + k <= self._t.size // 2:              # (then a move comes after at least as many rows
                #                                            as are live: each row moved once on average)
                self._t[:live], self._f[:live] = self._t[self.lo:self.hi], self._f[self.lo:self.hi]
            else:                                          # (to 4x what is live and added)
                cap = 4 * (live + k)
                t_new, f_new = np.empty(cap, np.int64), np.empty((cap, self._f.shape[1]))
                t_new[:live], f_new[:live] = self._t[self.lo:self.hi], self._f[self.lo:self.hi]
                self._t, self._f = t_new, f_new
            self.lo, self.hi = 0, live
        hi, j = self.hi, 0
        self._t[hi:hi + k] = t
        for c in cols:
            w = c.shape[1] if c.ndim > 1 else 1
            self._f[hi:hi + k, j:j + w] = c if c.ndim > 1 else c[:, None]
            j += w
        self.hi += k

    def drop(self, k: int) -> None:
        self.lo += k

    def clear(self) -> None:
        self.lo = self.hi = 0

    def keep(self, mask: np.ndarray) -> None:
        """Keep only the live rows where mask is True (in order)."""
        t, f = self.t[mask], self.f[mask]
        self.lo = self.hi = 0
        self.append(t, f)

    def __len__(self) -> int:
        return self.hi - self.lo

    @property
    def t(self) -> np.ndarray:
        return self._t[self.lo:self.hi]

    @property
    def f(self) -> np.ndarray:
        return self._f[self.lo:self.hi]
