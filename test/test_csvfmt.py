"""io/csvfmt: numpy-formatted CSV rows are byte for byte what % formatting gives."""
from __future__ import annotations

import numpy as np
import pytest

from train_track_monitor.io import csvfmt
from train_track_monitor.pipeline.estimate import PROFILE_CSV, TRUTH_CSV

FMT, TRUTH = PROFILE_CSV[1], TRUTH_CSV[1]


def reference(fmt: str, arr: np.ndarray) -> str:
    return ((fmt + "\n") * arr.shape[0]) % tuple(arr.ravel().tolist())


def same(fmt: str, arr: np.ndarray) -> None:
    got, want = csvfmt.rows(fmt, arr).splitlines(), reference(fmt, arr).splitlines()
    assert len(got) == len(want)
    bad = [(i, g, w) for i, (g, w) in enumerate(zip(got, want)) if g != w]
    assert not bad, bad[:3]


@pytest.mark.parametrize("scale", [(-6, -2), (-14, 14)])
def test_random_profiles(scale):
    rng = np.random.default_rng(1)
    n = 50_000
    x = np.cumsum(np.full(n, 0.04)) + rng.uniform(-1e5, 2e5)
    vals = rng.normal(size=(n, 4)) * 10.0 ** rng.uniform(*scale, (n, 4))
    arr = np.column_stack([x, vals, rng.uniform(size=n) > 0.3])
    same(FMT, arr)
    same(TRUTH, arr[:, :3])


def test_edges_ties_and_powers_of_ten():
    ed = np.array([0.0, -0.0, 1.0, -1.0, 0.5, 2.5, 9.9999999995, 99.99999999949999, 1e-300, 5e-324, 1e300,
                   np.nan, np.inf, -np.inf, 0.0078125, 1e22, 1e23, 1e-22, 1e-23, 999999.9999995, 0.0000005,
                   -0.0000004, 2.0 ** 39 / 1e6, 9.9995e-5, 9.9994999e-5, 1e100, 1e-100, 9.9995, 1.0005])
    same(FMT, np.column_stack([ed, ed, ed, ed, ed, np.resize([0.0, 1.0, -0.0], ed.size)]))
    p = 10.0 ** np.arange(-30, 30)
    near = np.concatenate([p, np.nextafter(p, 0), np.nextafter(p, np.inf), p * (1 - 5e-10), p * (1 - 5e-4)])
    same(FMT, np.column_stack([near % 1e5, near, -near, near, -near, np.ones(near.size)]))
    t = np.arange(1, 100_000) / 2.0 ** 20                  # exact binary fractions: true ties
    same(FMT, np.column_stack([t, t, t, t, t, np.zeros(t.size)]))


def test_other_formats_and_values_fall_back():
    arr = np.array([[1.0, 2.0], [3.0, 4.5]])
    assert csvfmt.rows("%g;%s", arr) == reference("%g;%s", arr)
    assert csvfmt.rows("%.3f,%d", np.array([[1.0, 2.0]])) == "1.000,2\n"      # %d of 2: % formatting
    assert csvfmt.rows(FMT, np.zeros((0, 6))) == ""


@pytest.mark.parametrize("fmt", ["%.0f,%.1f,%.2f,%.3f", "%.2f,%.2f,%.1f", "%.1f,%.1f", "%.4f,%.5f,%d",
                                 "%.1e,%.2e,%.10e,%.11e", "%.8f,%.7e,%.7e,%.4e"])
def test_other_digit_counts(fmt):
    """Fields of one format side by side, digit groups that end inside a field or at the row's
    end, %e with the most digits the fast path takes (and one more: % formatting)."""
    rng = np.random.default_rng(7)
    n, c = 20_000, len(fmt.split(","))
    vals = rng.normal(size=(n, c)) * 10.0 ** rng.uniform(-12, 12, (n, c))
    pick = rng.uniform(size=(n, c))
    vals = np.where(pick < 0.05, np.round(vals * 1e3) / 1e3 + 5e-4, vals)                   # near ties
    vals = np.where((pick > 0.05) & (pick < 0.1), 10.0 ** rng.integers(-20, 20, (n, c)) *
                    (1 - rng.choice([0.0, 1e-16, 2e-16, 5e-11], (n, c))), vals)              # powers of ten
    vals = np.where((pick > 0.1) & (pick < 0.12),
                    rng.choice([0.0, -0.0, np.nan, np.inf, 5e-324, 1.0, -1.0], (n, c)), vals)
    for j, p in enumerate(fmt.split(",")):
        if p == "%d":
            vals[:, j] = rng.integers(0, 2, n)
    same(fmt, vals)
    same(fmt, vals[:3])


@pytest.mark.parametrize("x0", [9.0, 1000.0, 9990.0, 123456.0])
def test_profile_batches_as_estimate_writes_them(x0):
    """Chainage of one digit count in a batch (written without zero bytes), or crossing a power
    of ten; sigma columns with no negative value (no sign byte), and with one."""
    rng = np.random.default_rng(int(x0))
    n = 8192
    x = x0 + np.arange(n) * 0.04
    lr = rng.normal(size=(n, 2)) * 1e-4
    sig = np.abs(rng.normal(size=(n, 2))) * 1e-6
    arr = np.column_stack([x, lr, sig, rng.uniform(size=n) > 0.5])
    same(FMT, arr)
    arr[17, 3] = -arr[17, 3]
    same(FMT, arr)
    same(TRUTH, np.abs(arr[:, :3]))
