"""A minimal progress bar on stderr (only when stderr is a terminal)."""
from __future__ import annotations

import sys
import time


class Progress:
    """Call with (done, total); draws ``label [#####     ]  50%`` at most 10×/s."""

    def __init__(self, label: str, stream=None, force: bool = False):
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = force or self.stream.isatty()
        self._last = 0.0

    def __call__(self, done: float, total: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{self.label} [{bar:<30}] {100 * frac:3.0f}%")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()
