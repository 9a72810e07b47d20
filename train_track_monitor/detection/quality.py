"""Track quality index per segment: the standard deviation of the longitudinal level (EN 13848-6 style).

For each rail, the profile is band-passed to the D1 band (3–25 m, the same
zero-phase 4th-order Butterworth as the scoring of evaluation.md) and its
standard deviation (mm) is taken over fixed 200 m segments of chainage,
[k·L, (k+1)·L). Streaming: a segment is computed once the profile reaches
``margin_m`` beyond its end (the band-pass is zero-phase, so it needs data on
both sides); the filter runs over the segment and its margins. A segment is
``complete`` when it and both margins were covered; ``finish`` also reports
the last, partial ones (coverage ≥ 50 %), marked incomplete.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .filters import BANDS_M, bandpass


@dataclass
class QualityConfig:
    segment_m: float = 200.0   # segment length (EN 13848-6 uses 200 m); 0: no quality index
    margin_m: float = 100.0    # profile needed beyond each end before a segment is judged (zero-phase band-pass)


class QualityIndex:
    """Feed consecutive profile points with ``add``; read finished segments."""

    def __init__(self, dx_m: float, segment_m: float = QualityConfig.segment_m,
                 band_m: tuple[float, float] = BANDS_M["D1"], margin_m: float = QualityConfig.margin_m):
        if not segment_m > 0:
            raise ValueError(f"segment length must be positive, got {segment_m}")
        self.dx, self.L, self.band, self.margin = dx_m, segment_m, band_m, margin_m
        self._x0: float | None = None
        self._z = {"left": np.zeros(0), "right": np.zeros(0)}
        self._next: int | None = None          # index k of the next segment
        self.segments: list[dict] = []

    def add(self, x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray) -> list[dict]:
        if x_m.size == 0:
            return []
        if self._x0 is None:
            self._x0 = float(x_m[0])
            self._next = int(np.floor(self._x0 / self.L))
        self._z["left"] = np.concatenate([self._z["left"], left_m])
        self._z["right"] = np.concatenate([self._z["right"], right_m])
        out = []
        while self._x_end() >= (self._next + 1) * self.L + self.margin:
            out += self._segment(self._next)
            self._next += 1
        return out

    def finish(self) -> list[dict]:
        out = []
        if self._x0 is None:
            return out
        while self._next * self.L < self._x_end():
            out += self._segment(self._next, min_coverage=0.5)
            self._next += 1
        return out

    def _x_end(self) -> float:
        return self._x0 + (self._z["left"].size - 1) * self.dx

    def _segment(self, k: int, min_coverage: float = 0.0) -> list[dict]:
        a, b = k * self.L, (k + 1) * self.L
        x = self._x0 + np.arange(self._z["left"].size) * self.dx
        w = (x >= a - self.margin) & (x < b + self.margin)
        seg = (x[w] >= a) & (x[w] < b)
        coverage = float(seg.sum() * self.dx / self.L)
        res = []
        if seg.sum() > 10 and coverage >= min_coverage and w.sum() > 100:
            sd = {rail: float(np.std(bandpass(self._z[rail][w], self.dx, self.band)[seg]) * 1e3)
                  for rail in ("left", "right")}
            complete = bool(x[0] <= a - self.margin + self.dx and x[-1] >= b + self.margin - self.dx)
            res = [{"start_m": a, "end_m": b, "left_sd_mm": sd["left"], "right_sd_mm": sd["right"],
                    "coverage": min(coverage, 1.0), "complete": complete}]
            self.segments += res
        # what the next segment's left margin no longer needs
        drop = int(np.searchsorted(x, b - self.margin))
        if drop > 0:
            self._z = {r: z[drop:] for r, z in self._z.items()}
            self._x0 += drop * self.dx
        return res


def quality_of(x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray, dx_m: float,
               segment_m: float = 200.0) -> list[dict]:
    """The index of a whole profile (the same streaming computation, in one go)."""
    q = QualityIndex(dx_m, segment_m)
    return q.add(x_m, left_m, right_m) + q.finish()
