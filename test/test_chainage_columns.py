"""The chainage fusion's row buffers (estimation/chainage.py _Columns): rows of several widths
appended and dropped keep their order and values through growth, as the concatenations they
replace did."""
from __future__ import annotations

import numpy as np

from train_track_monitor.estimation.chainage import _Columns


def test_columns_of_rows_keep_order_through_growth_and_drops():
    rng = np.random.default_rng(0)
    cols = _Columns(t=np.int64, r=(float, 3), v=(bool, 3))
    t, r, v = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), bool)
    for step in range(60):
        k = int(rng.integers(0, 70))
        nt, nr, nv = np.arange(k) + 1000 * step, rng.normal(size=(k, 3)), rng.random((k, 3)) > 0.5
        cols.extend(nt, nr, nv)
        t, r, v = np.concatenate([t, nt]), np.vstack([r, nr]), np.vstack([v, nv])
        d = int(rng.integers(0, len(cols) + 1)) if step % 3 == 0 else 0
        cols.drop(d)
        t, r, v = t[d:], r[d:], v[d:]
        assert len(cols) == t.size
        assert np.array_equal(cols.t, t) and np.array_equal(cols.r, r) and np.array_equal(cols.v, v)
        assert cols.r.shape == (t.size, 3) and cols.v.dtype == bool
    cols.append(7, np.ones(3), np.ones(3, bool))
    assert cols.t[-1] == 7 and cols.r[-1].tolist() == [1.0, 1.0, 1.0] and cols.v[-1].all()
