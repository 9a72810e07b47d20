"""Full-model simulator: against an independent integration, speed profiles, noise."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from train_track_monitor.rail.roughness import Track
from train_track_monitor.sim.simulation import KMH, SpeedProfile, quasi_static_state, simulate, wheel_inputs


def test_accelerations_match_independent_lsim(vehicle, full_ss):
    track = Track.random(7)
    speed = SpeedProfile.constant(150 * KMH, 0.5)
    res = simulate(vehicle, track, speed, fs_Hz=1000.0)
    t = res.t_s
    p = vehicle.kH_N_per_m * wheel_inputs(track, vehicle, res.chainage_m)
    x0 = quasi_static_state(vehicle, p[0], (p[1] - p[0]) * 1000.0)
    _, y_ref, _ = signal.lsim((full_ss.A, full_ss.B, full_ss.C, full_ss.D), p, t, X0=x0, interp=True)
    scale = np.abs(y_ref).max()
    assert np.abs(res.accel_clean - y_ref).max() <= 1e-6 * scale


def test_oversampling_converges(vehicle):
    """FOH is exact for a piecewise-linear rail; a smooth rail needs oversampling.

    At 1 kHz the piecewise-linear rail's kinks excite the wheelsets on their
    contact springs and alias back (~9 % RMS at 150 km/h); the error falls as
    1/oversample², so 8× is within ~0.1 % of the converged response.
    """
    track = Track.random(8)
    speed = SpeedProfile.constant(150 * KMH, 2.0)
    runs = {k: simulate(vehicle, track, speed, oversample=k).accel_clean[200:-200] for k in (1, 2, 4, 8, 16)}

    def err(k):
        return np.sqrt(np.mean((runs[k] - runs[16]) ** 2) / np.mean(runs[16] ** 2))

    assert 3.0 < err(2) / err(4) < 5.0
    assert err(8) < 2e-3
    assert 0.03 < err(1) < 0.2


def test_speed_ramp_and_chainage(vehicle):
    track = Track.random(9)
    sp = SpeedProfile(120 * KMH, 180 * KMH, 4.0)
    res = simulate(vehicle, track, sp, fs_Hz=500.0)
    assert res.speed_mps[0] == pytest.approx(120 * KMH) and res.speed_mps[-1] == pytest.approx(180 * KMH, rel=1e-3)
    integ = res.chainage_m[0] + np.concatenate([[0], np.cumsum(0.5 * (res.speed_mps[1:] + res.speed_mps[:-1]))]) / 500
    np.testing.assert_allclose(res.chainage_m, integ, rtol=0, atol=1e-9)


def test_noise_relative_and_seeded(vehicle):
    track = Track.random(1)
    sp = SpeedProfile.constant(150 * KMH, 2.0)
    a = simulate(vehicle, track, sp, noise_rel=0.02, seed=3)
    b = simulate(vehicle, track, sp, noise_rel=0.02, seed=3)
    np.testing.assert_array_equal(a.accel, b.accel)
    noise = a.accel - a.accel_clean
    rms = np.sqrt(np.mean(a.accel_clean ** 2, axis=0))
    np.testing.assert_allclose(noise.std(axis=0), 0.02 * rms, rtol=0.1)
    c = simulate(vehicle, track, sp, noise_sigma_mps2=0.05, seed=3)
    np.testing.assert_allclose((c.accel - c.accel_clean).std(axis=0), 0.05, rtol=0.1)


@pytest.mark.parametrize("kwargs, words", [
    (dict(fs_Hz=0.0), "sampling rate"), (dict(oversample=0), "oversample"), (dict(noise_rel=-1.0), "noise"),
])
def test_bad_arguments(vehicle, kwargs, words):
    with pytest.raises(ValueError, match=words):
        simulate(vehicle, Track.random(1), SpeedProfile.constant(40.0, 1.0), **kwargs)
    with pytest.raises(ValueError, match="speed"):
        SpeedProfile.constant(0.0, 1.0)
    with pytest.raises(ValueError, match="duration"):
        SpeedProfile.constant(10.0, -1.0)


@pytest.mark.parametrize("oversample", [1, 8])
def test_chunked_simulation_is_one_continuous_run(oversample):
    """simulate_chunks (simulator_node) carries the state over, and at 8x decimates as simulate does
    (the same FIR, 10 samples of look-ahead): the response equals simulate's, chunk edges included."""
    from train_track_monitor.sim.scenarios import SCENARIOS
    from train_track_monitor.sim.scenarios import scenario_setup, simulate_scenario
    from train_track_monitor.sim.simulation import simulate_chunks
    full = simulate_scenario(SCENARIOS["S1"], seed=3, duration_s=3.0, oversample=oversample)
    veh, track, speed, s0 = scenario_setup(SCENARIOS["S1"], seed=3, duration_s=3.0)
    chunks = list(simulate_chunks(veh, track, speed, 1000.0, 0.0, None, 3, s0, chunk_samples=700,
                                  oversample=oversample))
    assert [c.t_s.size for c in chunks] == [700, 700, 700, 700, 200]
    y = np.vstack([c.accel_clean for c in chunks])
    assert np.abs(y - full.accel_clean).max() <= 1e-9 * np.abs(full.accel_clean).max()
    assert np.allclose(np.concatenate([c.chainage_m for c in chunks]), full.chainage_m)


def test_chunked_truth_is_sent_once_on_one_grid():
    """run_messages over simulate_chunks (simulator_node, bench/estimate_speed.py's synthesis): each
    truth point once, in increasing chainage, the grid of one run. Before, the point past each
    chunk's end was sent again by the next chunk (1e-11 m apart), and a stream reader that saw the
    two in different batches read the whole bag instead (10 min of Imu form: 3.2 GB)."""
    from train_track_monitor.io import messages as m
    from train_track_monitor.pipeline.recording import TRUTH_DX_M, run_messages
    from train_track_monitor.sim.scenarios import SCENARIOS, scenario_setup
    from train_track_monitor.sim.simulation import simulate_chunks
    veh, track, speed, s0 = scenario_setup(SCENARIOS["S1"], seed=3, duration_s=3.0)
    xs, prev = [], None
    for chunk in simulate_chunks(veh, track, speed, 1000.0, 0.0, None, 3, s0, chunk_samples=700):
        for _, msgs in run_messages(chunk, "block", 50, with_truth_defects=prev is None, truth_after_m=prev):
            for topic, _, data in msgs:
                if topic == m.TRUTH_PROFILE_TOPIC:
                    prof = m.decode_profile(m.deserialize(data, m.POINTCLOUD2))
                    xs.append(prof["x"][prof["y"] > 0])
        prev = float(chunk.chainage_m[-1])
    x = np.concatenate(xs)
    assert np.all(np.diff(x) > 0.5 * TRUTH_DX_M) and np.allclose(np.diff(x), TRUTH_DX_M)
    assert x[-1] > prev                                   # the grid still covers the run's end
