"""Rows of stamps and a float matrix in preallocated arrays (the streaming core's buffers)."""
from __future__ import annotations

import numpy as np


class Rows:
    """Rows of stamps ``t`` and a float matrix ``f`` (views of the live rows), appended at the
    end and dropped from the front in preallocated arrays, so a call costs what it adds, not a
    copy of all the rows held. A view taken stays valid: rows are only ever written past the
    live ones, and a move to the front goes to new arrays."""

    def __init__(self, width: int, capacity: int = 2048):
        self._t = np.zeros(capacity, np.int64)
        self._f = np.zeros((capacity, width))
        self.lo = self.hi = 0

    def append(self, t: np.ndarray, *cols: np.ndarray) -> None:
        """Rows of stamps t, their columns given side by side (each k×w or k)."""
        k, live = t.size, self.hi - self.lo
        if self.hi + k > self._t.size:                     # full: move the live rows to the front, or grow
            # (to 4x what is live: a move then comes after three times as many rows as are live)
            cap = self._t.size if live + k <= self._t.size // 4 else 4 * (live + k)
            t_new, f_new = np.zeros(cap, np.int64), np.zeros((cap, self._f.shape[1]))
            t_new[:live], f_new[:live] = self._t[self.lo:self.hi], self._f[self.lo:self.hi]
            self._t, self._f, self.lo, self.hi = t_new, f_new, 0, live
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
        self._t, self._f = np.zeros_like(self._t), np.zeros_like(self._f)   # (new arrays: views stay valid)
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
