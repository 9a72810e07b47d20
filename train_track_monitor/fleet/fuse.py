"""Fusion across runs: one σ-weighted profile per line from all its aligned runs.

Each run's profile (already on aligned chainage) is resampled onto the
line's grid k·dx and combined point by point with inverse-variance weights,

    z(x) = Σ_i z_i(x) / σ_i(x)²  /  Σ_i 1/σ_i(x)²,     σ(x) = (Σ_i 1/σ_i(x)²)^(-1/2),

so independent run errors fall as 1/√n. The sums are accumulated run by
run, so memory is one line grid, whatever the number of runs. A run's mean
level is arbitrary (the estimator high-passes the drift), so each run's
mean over the line is removed before it is added.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from . import store as st
from .align import line_grid_profile

PROFILE_COLUMNS = ("chainage_m", "left_m", "right_m", "left_sigma_m", "right_sigma_m")


class Fusion:
    """Accumulates runs on a line grid (dx) and returns the fused profile."""

    def __init__(self, dx_m: float):
        self.dx = dx_m
        self.k0: int | None = None
        self.sw = {r: np.zeros(0) for r in ("left", "right")}
        self.swz = {r: np.zeros(0) for r in ("left", "right")}
        self.n = np.zeros(0, np.int64)

    def add(self, x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray, left_sigma_m: np.ndarray,
            right_sigma_m: np.ndarray) -> None:
        g, vals, valid = line_grid_profile(x_m, [left_m, right_m, left_sigma_m, right_sigma_m], self.dx)
        if g.size == 0:
            return
        k = np.round(g / self.dx).astype(np.int64)
        self._grow(int(k[0]), int(k[-1]))
        idx = k[valid] - self.k0
        for rail, z, s in (("left", vals[0], vals[2]), ("right", vals[1], vals[3])):
            w = 1.0 / s ** 2 if np.all(np.isfinite(s)) and np.all(s > 0) else np.ones_like(z)
            z = z - np.mean(z[valid])
            np.add.at(self.sw[rail], idx, w[valid])
            np.add.at(self.swz[rail], idx, (w * z)[valid])
        np.add.at(self.n, idx, 1)

    def _grow(self, k_lo: int, k_hi: int) -> None:
        if self.k0 is None:
            self.k0 = k_lo
        lo, hi = min(self.k0, k_lo), max(self.k0 + self.n.size - 1, k_hi)
        pad_lo, pad_hi = self.k0 - lo, hi - (self.k0 + self.n.size - 1)
        if pad_lo or pad_hi:
            for d in (self.sw, self.swz):
                for r in d:
                    d[r] = np.pad(d[r], (pad_lo, pad_hi))
            self.n = np.pad(self.n, (pad_lo, pad_hi))
            self.k0 = lo

    def result(self) -> pa.Table:
        have = self.n > 0
        x = (self.k0 + np.flatnonzero(have)) * self.dx if self.k0 is not None else np.zeros(0)
        cols = {"chainage_m": x}
        for rail in ("left", "right"):
            sw = self.sw[rail][have]
            cols[f"{rail}_m"] = self.swz[rail][have] / sw
        for rail in ("left", "right"):
            cols[f"{rail}_sigma_m"] = 1.0 / np.sqrt(self.sw[rail][have])
        cols["n_runs"] = self.n[have]
        return pa.table(cols)


def fuse_line(store: str | Path, line: str, dx_m: float | None = None, run_ids: list[str] | None = None
              ) -> pa.Table:
    """Fuse the line's ok runs (or the given ones) and write STORE/fused/line=L/part-0.parquet."""
    runs = st.query(store, "SELECT run_id FROM runs WHERE line = ? AND status = 'ok' ORDER BY is_reference DESC, "
                    "start_time, run_id",
                    [line]).column("run_id").to_pylist()
    if run_ids is not None:
        runs = [r for r in runs if r in set(run_ids)]
    fusion = None
    for run_id in runs:
        t = pq.read_table(st.partition(store, "profile", line, run_id) / st.PART, columns=list(PROFILE_COLUMNS))
        x = t.column("chainage_m").to_numpy()
        if fusion is None:
            fusion = Fusion(dx_m or float(np.round(np.median(np.diff(x)), 6)))   # the reference's grid
        fusion.add(x, *(t.column(c).to_numpy() for c in PROFILE_COLUMNS[1:]))
    table = fusion.result() if fusion is not None else pa.table({c: pa.array([], pa.float64()) for c in
                                                                 PROFILE_COLUMNS})
    st.write_table_atomic(table, st.partition(store, "fused", line) / st.PART)
    return table
