"""Tests that would have caught real bugs: the Joseph form, the fused σ, the fusion weights.

Each was checked by running the mutation it guards against (see the README):
the Joseph form without ``+ G R Gᵀ``, the fused σ without its square root,
and equal weights instead of inverse-variance weights.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from train_track_monitor.estimation.fusion import fuse_rail, fusion_weights
from train_track_monitor.estimation.kalman import joseph_update, kalman_gain


@pytest.mark.parametrize("a, h, q, r", [(0.9, 1.0, 0.5, 2.0), (1.0, 2.0, 1e-3, 1e-1), (0.3, 0.5, 4.0, 0.01)])
def test_scalar_kalman_filter_converges_to_the_analytic_dare(a, h, q, r):
    """x' = a x + w (Q = q), y = h x + v (R = r). The prior P of the steady state solves
    P = a² P r / (h² P + r) + q, i.e. h² P² + (r − a² r − q h²) P − q r = 0."""
    P = np.array([[1.0]])
    H, R = np.array([[h]]), np.array([[r]])
    for _ in range(500):
        G = kalman_gain(P, H, R)
        P = a * joseph_update(P, G, H, R) * a + q
    b = r - a * a * r - q * h * h
    analytic = (-b + np.sqrt(b * b + 4 * h * h * q * r)) / (2 * h * h)
    assert P[0, 0] == pytest.approx(analytic, rel=1e-10)
    assert P[0, 0] == pytest.approx(linalg.solve_discrete_are(np.array([[a]]), H.T, np.array([[q]]), R)[0, 0],
                                    rel=1e-10)


def test_joseph_update_with_a_suboptimal_gain_is_the_true_covariance():
    """With any gain G the Joseph form is the covariance of (I − G H) e − G v: checked by Monte Carlo."""
    rng = np.random.default_rng(3)
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    H, R = np.array([[1.0, 0.5]]), np.array([[0.4]])
    G = np.array([[0.2], [0.7]])                              # not the Kalman gain
    e = rng.multivariate_normal(np.zeros(2), P, 400_000)
    v = rng.normal(0, np.sqrt(R[0, 0]), 400_000)
    post = e - (e @ H.T + v[:, None]) @ G.T
    assert joseph_update(P, G, H, R) == pytest.approx(np.cov(post.T), rel=1e-2, abs=3e-3)


def test_fused_sigma_is_the_inverse_root_of_the_summed_precisions():
    sigma = np.array([1.0, 2.0, 4.0, 0.5]) * 1e-6
    r = np.zeros((3, 4))
    measured = np.array([[1, 1, 1, 1], [1, 0, 0, 1], [0, 0, 0, 0]], bool)
    _, s = fuse_rail(r, measured, sigma, fusion_weights(sigma))
    want = [1 / np.sqrt(np.sum(1 / sigma ** 2)), 1 / np.sqrt(1 / sigma[0] ** 2 + 1 / sigma[3] ** 2),
            1 / np.sqrt(np.sum(1 / sigma ** 2))]         # none measured: the σ of all four
    assert s == pytest.approx(want, rel=1e-12)
    assert s[1] > s[0] and s[0] < sigma.min()            # fewer wheels: less sure; four: surer than the best one


def test_a_noisier_wheel_weighs_less():
    """Four estimates of one rail, the fourth 10x noisier: inverse-variance weights give it 1/301 of the
    weight, and the fused error is smaller than with equal weights (and smaller than any single wheel's)."""
    rng = np.random.default_rng(7)
    n = 20_000
    truth = rng.normal(0, 1e-3, n)
    sigma = np.array([1.0, 1.0, 1.0, 10.0]) * 1e-4
    r = truth[:, None] + rng.normal(0, 1, (n, 4)) * sigma[None, :]
    measured = np.ones((n, 4), bool)
    w = fusion_weights(sigma)
    assert w[3] / w.sum() == pytest.approx(1 / 301, rel=1e-12)
    fused, s = fuse_rail(r, measured, sigma, w)
    one_hot = np.zeros((1, 4))
    one_hot[0, 3] = 1.0                                      # only the noisy wheel reads 1
    f1, _ = fuse_rail(one_hot, np.ones((1, 4), bool), sigma, w)
    assert f1[0] == pytest.approx(1 / 301, rel=1e-12)
    err = np.std(fused - truth)
    assert err == pytest.approx(s[0], rel=0.03)              # the published σ is the actual error here
    assert err < 0.6 * np.std(r.mean(axis=1) - truth)        # equal weights: (3 + 100)^½ / 4 = 2.5e-4
    assert err < np.std(r[:, 0] - truth)


def test_without_a_posterior_the_wheels_weigh_equally():
    sigma = np.full(4, np.nan)
    w = fusion_weights(sigma)
    assert np.all(w == 1.0)
    fused, s = fuse_rail(np.array([[1.0, 2.0, 3.0, 6.0]]), np.ones((1, 4), bool), sigma, w)
    assert fused[0] == 3.0 and np.isnan(s[0])


def test_published_sigma_is_the_fused_posterior(sample_bag):
    """End to end: without the band σ (issue 13, uncertainty.py), the σ in the estimator's output is
    (Σ_j 1/σ_j²)^(−1/2) of its wheels' posteriors."""
    from train_track_monitor.estimation.setup import build_estimator
    from train_track_monitor.estimation.streaming import ProfileBlock
    from train_track_monitor.pipeline.estimate import feed_recording
    from train_track_monitor.pipeline.recording import load_recording
    rec = load_recording(sample_bag)
    from train_track_monitor.estimation.config import EstimatorConfig
    cfg = EstimatorConfig()
    cfg.uncertainty.enabled = False
    _, est, _ = build_estimator(None, 16, rec.fs_Hz, cfg)
    prof = ProfileBlock.concat(feed_recording(rec, est))
    for name, cols in (("left", est.left), ("right", est.right)):
        want = 1.0 / np.sqrt(np.sum(1.0 / est.sigma_r[cols] ** 2))
        got = getattr(prof, f"{name}_sigma_m")
        valid = prof.valid_mask                        # while the filter settles σ is inflated (streaming.py)
        assert np.all(got[~valid] >= want) and (~valid).sum() < 0.1 * got.size
        got = got[valid]
        assert got.size > 1000 and got == pytest.approx(np.full(got.size, want), rel=1e-12)
        assert 0 < want < est.sigma_r[cols].min()
