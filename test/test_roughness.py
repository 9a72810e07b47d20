"""Rails and defects (vehicle.md): spectrum, RMS, continuity, defect shapes."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from train_track_monitor.rail.roughness import Defect, Track, german_psd, random_welds, spectrum_variance
from train_track_monitor.evaluation.scoring import third_octave_psd


def test_psd_matches_target_within_1db_over_20_seeds():
    dx = 0.1
    x = np.arange(0, 2064, dx)
    acc = 0
    for seed in range(20):
        acc = acc + third_octave_psd(Track.random(seed).left(x), dx, (2, 100), nperseg=8192)[1]
    lam, _ = third_octave_psd(x * 0 + 1, dx, (2, 100), nperseg=8192)
    f, _ = signal.welch(x, fs=1 / dx, nperseg=8192)
    om = 2 * np.pi * f
    assert lam.min() <= 2.1 and lam.max() >= 80
    for lc, p in zip(lam, acc / 20):
        sel = (om >= 2 * np.pi / (lc * 2 ** (1 / 6))) & (om < 2 * np.pi / (lc / 2 ** (1 / 6)))
        assert abs(10 * np.log10(p / german_psd(om[sel]).mean())) <= 1.0, lc


@pytest.mark.parametrize("level", ["low", "high"])
def test_rms_matches_integral_of_spectrum(level):
    x = np.arange(0, 2064, 0.05)
    var = np.mean([Track.random(s, level).right(x).var() for s in range(20)])
    assert var == pytest.approx(spectrum_variance(level), rel=0.1)


def test_fast_evaluation_equals_direct_sum_and_is_continuous():
    tr = Track.random(5)
    x = np.random.default_rng(0).uniform(-50, 3000, 3000)
    exact = tr.left.exact(x)
    assert np.abs(tr.left(x) - exact).max() < 1e-8 * exact.std()
    # continuous in s: no steps at any grid (finite differences of a smooth function)
    xs = np.linspace(100, 101, 100001)
    d = np.diff(tr.left(xs))
    assert np.abs(np.diff(d)).max() < 1e-9


def test_left_and_right_independent_and_seeded():
    a, b = Track.random(1), Track.random(1)
    x = np.linspace(0, 500, 5001)
    np.testing.assert_array_equal(a.left(x), b.left(x))
    assert abs(np.corrcoef(a.left(x), a.right(x))[0, 1]) < 0.3
    assert not np.allclose(Track.random(2).left(x), a.left(x))
    with pytest.raises(ValueError, match="unknown spectrum"):
        Track.random(1, "medium")


def test_defect_shapes():
    x = np.linspace(95, 105, 100001)
    weld = Defect("weld", "left", 100.0, 0.5, 1.0)
    z = weld(x)
    assert z.min() == pytest.approx(-0.5e-3, rel=1e-6) and x[np.argmin(z)] == pytest.approx(100.0, abs=1e-3)
    assert np.all(z[(x < 99.5) | (x > 100.5)] == 0)
    peak = Defect("weld", "left", 100.0, -0.3, 0.8)
    assert peak(x).max() == pytest.approx(0.3e-3, rel=1e-6)
    joint = Defect("dipped_joint", "right", 100.0, 2.5, 1.0)   # 2.5 mm deep over 1 m: 2α = 10 mrad
    assert joint(x).min() == pytest.approx(-2.5e-3, rel=1e-4)
    assert joint.angle_rad * 2 == pytest.approx(0.01)
    squat = Defect("squat", "left", 100.0, 0.3, 0.03)
    zs, raw = squat(x), squat._raw(x)
    assert raw.min() == pytest.approx(-0.3e-3, rel=1e-3)
    # the wheel (R0 = 0.46 m) cannot reach the bottom of a 30 mm dip: it sinks
    # less than a flat-bottomed gap of that width would let it, R - sqrt(R² - (λ/2)²)
    bridge = 0.46 - np.sqrt(0.46 ** 2 - 0.015 ** 2)
    assert 0.5 * bridge < -zs.min() < bridge < 0.3e-3
    assert np.all(zs <= 1e-15) and np.all(zs >= raw - 1e-15)   # an envelope: above the dip, never above the rail
    with pytest.raises(ValueError):
        Defect("crack", "left", 1.0, 0.1, 0.1)
    with pytest.raises(ValueError):
        Defect("weld", "middle", 1.0, 0.1, 0.1)


def test_track_adds_defects_to_their_rail():
    tr = Track.random(1, defects=[Defect("weld", "left", 100.0, 0.5, 1.0)])
    x = np.array([100.0])
    assert tr("left", x)[0] == pytest.approx(tr.background("left", x)[0] - 0.5e-3)
    assert tr("right", x)[0] == tr.background("right", x)[0]


def test_random_welds_spacing_and_ranges():
    w = random_welds(np.random.default_rng(0), 10, (55.0, 380.0))
    xs = sorted(d.chainage_m for d in w)
    assert len(w) == 10 and min(np.diff(xs)) >= 10 and 55 <= xs[0] and xs[-1] <= 380
    assert all(0.2 <= d.amplitude_mm <= 0.8 and 0.5 <= d.length_m <= 1.2 for d in w)
    with pytest.raises(ValueError, match="need"):
        random_welds(np.random.default_rng(0), 10, (0.0, 50.0))
