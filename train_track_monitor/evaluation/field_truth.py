"""Truths the estimator did not make: a continuous rail and a filtering accelerometer.

The scenarios S0–S6 make their data with the estimator's own structure (a rail
that is piecewise linear at 1 kHz, exactly what FOH assumes). Here the full
35-DOF model runs at ``rate`` × fs (FOH at 16 kHz: 0.04 % from the converged
response, the error falls as 1/rate²), so the rail is as good as continuous;
the accelerometer then optionally low-passes (a digital Butterworth at the
fast rate, equal to the analogue one to < 0.1 % below 500 Hz), is sampled
at fs (every ``rate``-th sample, no other anti-alias filter) and gets white
noise σ = noise_rel × channel RMS. A stand-in until the field simulator
(issue 12, sim/) is on main; ``bench/accuracy.py`` and the tests use it.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy import signal

from ..sim.scenarios import Scenario, simulate_scenario
from ..sim.simulation import SimResult


def continuous_rail_run(scn: Scenario, seed: int = 1, duration_s: float | None = None, fs_Hz: float = 1000.0,
                        rate: int = 16, lowpass: tuple[int, float] | None = None,
                        noise_rel: float | None = None) -> SimResult:
    """A run of scenario ``scn`` on a continuous rail, sampled at fs_Hz (module docstring)."""
    fast = simulate_scenario(scn, seed=seed, duration_s=duration_s, fs_Hz=fs_Hz * rate, noise_rel=0.0)
    y = fast.accel_clean
    if lowpass is not None and lowpass[0] > 0:
        sos = signal.butter(lowpass[0], lowpass[1], fs=fs_Hz * rate, output="sos")
        y = signal.sosfilt(sos, y, axis=0)
    y = y[::rate]
    rel = scn.noise_rel if noise_rel is None else noise_rel
    sigma = rel * np.sqrt(np.mean(y ** 2, axis=0))
    noisy = y + np.random.default_rng([seed, 0xF1E1D]).standard_normal(y.shape) * sigma
    cfg = {**fast.config, "fs_Hz": fs_Hz, "truth_rate_Hz": fs_Hz * rate, "accel_lowpass": lowpass,
           "noise_rel": rel}
    return replace(fast, t_s=fast.t_s[::rate], accel=noisy, accel_clean=y, chainage_m=fast.chainage_m[::rate],
                   speed_mps=fast.speed_mps[::rate], fs_Hz=fs_Hz, noise_sigma=sigma, config=cfg)
