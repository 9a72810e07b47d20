"""Start-up and memory: the model cache (estimation/cache.py) and the streaming ``estimate``."""
from __future__ import annotations

import numpy as np
import pytest

from train_track_monitor.estimation import cache
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.config import CalibrationConfig, EstimatorConfig


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("TTM_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _builds() -> int:
    return cache.stats.builds


def test_second_start_builds_nothing_and_gives_the_same_filter(cache_dir):
    b0 = _builds()
    _, est1, info1 = build_estimator(None, 16, 1000.0)
    assert _builds() == b0 + 1 and len(list(cache_dir.glob("model-*.npz"))) == 1
    hits = cache.stats.hits
    _, est2, info2 = build_estimator(None, 16, 1000.0)
    assert _builds() == b0 + 1 and cache.stats.hits == hits + 1
    assert info1 == info2
    for a, b in ((est1.filter.F, est2.filter.F), (est1.filter.G, est2.filter.G), (est1.model.Phi, est2.model.Phi),
                 (est1.filter.sigma_p, est2.filter.sigma_p)):
        assert np.array_equal(a, b)
    y = np.random.default_rng(0).standard_normal((300, 8))
    assert np.array_equal(est1.filter.run(y), est2.filter.run(y))


def test_every_input_is_in_the_key(cache_dir):
    b0 = _builds()
    build_estimator(None, 16, 1000.0)
    build_estimator(None, 12, 1000.0)                                # modes
    build_estimator(None, 16, 500.0)                                 # rate
    cfg = EstimatorConfig()
    cfg.dkf.Qv = 1e8
    build_estimator(None, 16, 1000.0, cfg)                           # a DKF parameter
    build_estimator(None, 16, 1000.0, EstimatorConfig(calibration=CalibrationConfig(1.05)))   # the vehicle data
    assert _builds() == b0 + 5
    build_estimator(None, 12, 1000.0)
    assert _builds() == b0 + 5


def test_a_corrupt_cache_file_is_rebuilt_not_trusted(cache_dir):
    _, est, _ = build_estimator(None, 16, 1000.0)
    (f,) = cache_dir.glob("model-*.npz")
    blob = bytearray(f.read_bytes())
    blob[len(blob) // 2] ^= 0x40                                     # one flipped bit in the payload
    f.write_bytes(bytes(blob))
    b0, r0 = _builds(), cache.stats.rejected
    _, est2, _ = build_estimator(None, 16, 1000.0)
    assert _builds() == b0 + 1 and cache.stats.rejected == r0 + 1
    assert np.array_equal(est.filter.F, est2.filter.F)
    f.write_bytes(b"")                                               # an empty (cut) file
    build_estimator(None, 16, 1000.0)
    assert _builds() == b0 + 2
    hits = cache.stats.hits
    build_estimator(None, 16, 1000.0)                                # rewritten: verified again
    assert _builds() == b0 + 2 and cache.stats.hits == hits + 1


def test_an_unwritable_cache_folder_only_costs_the_build(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("TTM_CACHE_DIR", str(blocker / "cache"))
    e0 = cache.stats.errors
    _, est, _ = build_estimator(None, 16, 1000.0)
    assert cache.stats.errors == e0 + 1 and est.filter.F.shape[0] > 0


# ------------------------------------------------------------------ streaming estimate
def _close(a, b, path=""):
    """Largest difference of two summaries' numbers: relative, dB values absolute."""
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        return max([_close(a[k], b[k], f"{path}/{k}") for k in a] or [0.0])
    if isinstance(a, float):
        return abs(a - b) if "psd_ratio_db" in path else abs(a - b) / max(abs(a), 1e-300)
    assert a == b, path
    return 0.0


def test_input_lag_grows_only_when_processing_falls_behind(monkeypatch):
    """The node's overload detector: a constant transport delay is not lag; falling behind is."""
    import time
    from train_track_monitor.nodes.estimator import InputLag
    now = [1_000_000_000_000]
    monkeypatch.setattr(time, "time_ns", lambda: now[0])
    lag = InputLag()
    for k in range(100):                      # samples arrive 30 ms after their stamp, in step
        now[0] += 10_000_000
        lag.update(now[0] - 30_000_000)
    assert lag.lag_s == pytest.approx(0.0) and not lag.overloaded
    for k in range(100):                      # processing falls behind: 10 ms of data per 20 ms of wall time
        now[0] += 20_000_000
        lag.update(now[0] - 30_000_000 - (k + 1) * 10_000_000)
    assert lag.lag_s == pytest.approx(1.0) and lag.overloaded and lag.max_s == pytest.approx(1.0)
