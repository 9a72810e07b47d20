"""Continuous state space (Eq. 11.5, 11.7) and discretisation (Eq. 11.16)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

from train_track_monitor.model.statespace import (StateSpace, discrete_freqresp, discretise, foh_closed_form,
                                                  freqresp, simulate_discrete)
from train_track_monitor.model.vehicle import DOFS_PER_BODY


def newton_euler_accel(v, u, ud, p):
    """Axle-box accelerations from forces and moments summed element by element.

    Independent of the gᵀg assembly: each element's force k δ + c δ̇ along d is
    applied at its point on each body as a force and a moment r × F; contact
    forces p act upwards at the contact points; then ü = M⁻¹ (forces).
    """
    nb = len(v.body_names)
    cg = {b["name"]: np.array(b["cg_m"], float) for b in v.data["bodies"]}
    q = u.reshape(nb, DOFS_PER_BODY)
    qd = ud.reshape(nb, DOFS_PER_BODY)
    gen = np.zeros((nb, DOFS_PER_BODY))
    dirs = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}

    def point_motion(i, r, qq):
        trans = np.array([0.0, qq[i, 0], qq[i, 1]])
        return trans + np.cross(qq[i, 2:5], r)

    def apply(i, r, F):
        gen[i, 0] += F[1]
        gen[i, 1] += F[2]
        gen[i, 2:5] += np.cross(r, F)

    def mirror(item):
        at = np.array(item["at_m"], float)
        return [at, at * [1, -1, 1]] if item.get("mirror_y") else [at]

    idx = {n: i for i, n in enumerate(v.body_names)}
    for conn in v.data["connections"]:
        a, b = (idx[x] for x in conn["between"])
        d = dirs[conn["direction"]]
        for at in mirror(conn):
            ra, rb = at - cg[conn["between"][0]], at - cg[conn["between"][1]]
            delta = d @ (point_motion(a, ra, q) - point_motion(b, rb, q))
            deltad = d @ (point_motion(a, ra, qd) - point_motion(b, rb, qd))
            F = -(conn["k_N_per_m"] * delta + conn.get("c_Ns_per_m", 0.0) * deltad) * d
            apply(a, ra, F)
            apply(b, rb, -F)
    contact = v.data["contact"]
    j = 0
    for w in contact["wheels"]:
        i = idx[w["wheelset"]]
        for at in mirror(w):
            r = at - cg[w["wheelset"]]
            m = point_motion(i, r, q)
            F = np.array([-contact["kHx_N_per_m"] * m[0], -contact["kHy_N_per_m"] * m[1],
                          -contact["kH_N_per_m"] * m[2] + p[j]])
            apply(i, r, F)
            j += 1
    acc = np.linalg.solve(v.M, gen.ravel())
    return v.Wa @ acc


def test_Dc_equals_Wa_Minv_Wv(vehicle, full_ss):
    np.testing.assert_allclose(full_ss.D, vehicle.Wa @ np.linalg.solve(vehicle.M, vehicle.Wv), rtol=1e-12)


def test_Cc_Dc_against_finite_difference_of_equations_of_motion(vehicle, full_ss):
    rng = np.random.default_rng(1)
    n = vehicle.n_dof
    x0 = rng.normal(size=2 * n) * 1e-3
    p0 = rng.normal(size=8) * 1e4
    f0 = newton_euler_accel(vehicle, x0[:n], x0[n:], p0)
    np.testing.assert_allclose(f0, full_ss.C @ x0 + full_ss.D @ p0, rtol=1e-9, atol=1e-9 * np.abs(f0).max())
    h = 1e-6
    Cfd = np.column_stack([(newton_euler_accel(vehicle, *np.split(x0 + h * e, 2), p0) -
                            newton_euler_accel(vehicle, *np.split(x0 - h * e, 2), p0)) / (2 * h)
                           for e in np.eye(2 * n)])
    Dfd = np.column_stack([(newton_euler_accel(vehicle, x0[:n], x0[n:], p0 + 1e3 * e) -
                            newton_euler_accel(vehicle, x0[:n], x0[n:], p0 - 1e3 * e)) / 2e3 for e in np.eye(8)])
    np.testing.assert_allclose(Cfd, full_ss.C, rtol=1e-6, atol=1e-6 * np.abs(full_ss.C).max())
    np.testing.assert_allclose(Dfd, full_ss.D, rtol=1e-6, atol=1e-9 * np.abs(full_ss.D).max())


# reference eigenvalue table of vehicle.md: (Hz, zeta, count of groups)
REFERENCE_TABLE = [
    (0.45, 0.18, 1), (0.86, 0.35, 1), (1.01, 0.40, 1), (1.12, 0.20, 1), (1.13, 0.23, 1),
    (2.74, 1, 1), (2.83, 1, 1), (3.09, 1, 1), (3.17, 1, 1), (4.84, 0.71, 2), (9.25, 0.16, 2),
    (11.41, 0, 2), (12.48, 1, 1), (12.59, 1, 1), (13.30, 1, 1), (13.45, 1, 1),
    (22.21, 0, 2), (22.31, 0, 2), (31.11, 0, 2), (32.75, 0, 2), (46.30, 0, 4),
    (159.02, 0.021, 2), (159.08, 0.021, 2), (169.09, 0.039, 2), (169.48, 0.039, 2),
]


def test_eigenvalues_match_reference_table(reduced):
    _, modal, _ = reduced
    groups = modal.groups
    assert len(groups) == 39
    assert sum(g.kind == "pair" for g in groups) == 31 and sum(g.kind == "real" for g in groups) == 8
    expected = [(f, z) for f, z, n in REFERENCE_TABLE for _ in range(n)]
    got = sorted((g.frequency_Hz, g.damping_ratio) for g in groups)
    for (fe, ze), (fg, zg) in zip(expected, got):
        assert fg == pytest.approx(fe, abs=0.006)
        assert zg == pytest.approx(ze, abs=0.006)


@pytest.mark.parametrize("lo, hi, body, motion", [
    (0.7, 0.9, "car", "bounce"), (0.8, 1.1, "car", "pitch"),
    (150, 170, "ws", "bounce"), (160, 175, "ws", "roll"),
])
def test_reference_frequencies(reduced, lo, hi, body, motion):
    _, modal, _ = reduced
    hits = [g for g in modal.groups if g.dominant_body.startswith(body) and g.dominant_motion == motion
            and g.kind == "pair"]
    assert hits and all(lo <= g.frequency_Hz <= hi for g in hits)


def _small_system(rng, singular=False):
    n, m = 6, 2
    A = rng.normal(size=(n, n)) - 3 * np.eye(n)
    if singular:
        A[:, 0] = 0.0  # a rigid-body-like zero eigenvalue
    return StateSpace(A, rng.normal(size=(n, m)), rng.normal(size=(3, n)), rng.normal(size=(3, m)))


@pytest.mark.parametrize("method", ["foh", "zoh"])
@pytest.mark.parametrize("which", ["small", "singular", "vehicle"])
def test_discretisation_matches_scipy(method, which, full_ss):
    ss = full_ss if which == "vehicle" else _small_system(np.random.default_rng(2), which == "singular")
    dt = 1e-3 if which == "vehicle" else 0.05
    d = discretise(ss, dt, method)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((ss.A, ss.B, ss.C, ss.D), dt, method=method)
    for mine, ref in ((d.Phi, Ad), (d.Gamma, Bd), (d.C, Cd), (d.D, Dd)):
        assert np.abs(mine - ref).max() <= 1e-10 * np.abs(ref).max()


def test_foh_closed_form_equals_block_exponential(full_ss):
    a, b = discretise(full_ss, 1e-3, "foh"), foh_closed_form(full_ss, 1e-3)
    for x, y in ((a.Phi, b.Phi), (a.Gamma, b.Gamma), (a.D, b.D), (a.Gamma2, b.Gamma2)):
        assert np.abs(x - y).max() <= 1e-8 * np.abs(x).max()


def test_foh_exact_for_piecewise_linear_input():
    """FOH at dt against a 100x finer exact integration of the same ramps."""
    rng = np.random.default_rng(3)
    ss = _small_system(rng)
    dt, N = 0.05, 40
    u = rng.normal(size=(N + 1, 2))
    d = discretise(ss, dt, "foh")
    xi = -d.Gamma2 @ u[0]                        # physical x0 = 0
    y, _ = simulate_discrete(d.Phi, d.Gamma, d.C, d.D, u, xi, block=8)
    t = np.arange(N + 1) * dt

    def rhs(tt, x):
        return ss.A @ x + ss.B @ np.array([np.interp(tt, t, u[:, i]) for i in range(2)])

    sol = solve_ivp(rhs, (0, t[-1]), np.zeros(6), t_eval=t, rtol=1e-12, atol=1e-14, max_step=dt / 100)
    y_ref = (ss.C @ sol.y).T + u @ ss.D.T
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-9 * np.abs(y_ref).max())


def test_block_simulation_equals_loop():
    rng = np.random.default_rng(4)
    d = discretise(_small_system(rng), 0.01, "foh")
    u = rng.normal(size=(203, 2))
    x0 = rng.normal(size=6)
    y_blk, x_blk = simulate_discrete(d.Phi, d.Gamma, d.C, d.D, u, x0, block=16)
    x = x0.copy()
    y_ref = np.empty_like(y_blk)
    for k in range(len(u)):
        y_ref[k] = d.C @ x + d.D @ u[k]
        x = d.Phi @ x + d.Gamma @ u[k]
    np.testing.assert_allclose(y_blk, y_ref, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(x_blk, x, rtol=1e-11, atol=1e-12)


def test_lagrange_hold_of_degree_one_is_foh(full_ss):
    a, b = discretise(full_ss, 1e-3, "foh"), discretise(full_ss, 1e-3, "lagrange", degree=1)
    for x, y in ((a.Phi, b.Phi), (a.Gamma, b.Gamma), (a.C, b.C), (a.D, b.D), (a.Gamma2, b.Gamma2)):
        assert np.abs(x - y).max() <= 1e-10 * np.abs(x).max()


@pytest.mark.parametrize("degree", [2, 5])
def test_lagrange_hold_exact_for_polynomial_input(degree):
    """The degree-J hold against a fine exact integration of a degree-J polynomial input
    (FOH, degree 1, is not exact for it: the check can fail)."""
    rng = np.random.default_rng(5)
    ss = _small_system(rng)
    dt, N = 0.05, 30
    coef = rng.normal(size=(degree + 1, 2))
    t = np.arange(-degree, N + 1) * dt                   # the register holds samples before t = 0

    def u_at(tt):
        return np.polynomial.polynomial.polyval(np.asarray(tt) / (N * dt), coef).T

    u = u_at(t)
    for method, exact in (("lagrange", True), ("foh", False)):
        d = discretise(ss, dt, method, degree=degree)
        n = ss.n_states
        xi = np.zeros(d.n_states)
        xi[:n] = -d.Gamma2[:n] @ u[degree]               # physical x0 = 0
        xi[n:] = u[degree - 1:0:-1].ravel() if method == "lagrange" else xi[n:]
        y, _ = simulate_discrete(d.Phi, d.Gamma, d.C, d.D, u[degree:], xi, block=8)
        sol = solve_ivp(lambda tt, x: ss.A @ x + ss.B @ u_at(tt), (0, N * dt), np.zeros(n),
                        t_eval=t[degree:], rtol=1e-12, atol=1e-14, max_step=dt / 50)
        y_ref = (ss.C @ sol.y).T + u[degree:] @ ss.D.T
        err = np.abs(y - y_ref).max() / np.abs(y_ref).max()
        assert (err <= 1e-8) == exact, (method, err)


def test_estimator_model_frequency_response_matches_continuous(reduced):
    """The model the DKF uses (16 modes, 1 kHz) within 0.5 % of the continuous 16-mode model
    over 0.5-100 Hz; FOH misses by ~9 % (statespace docstring)."""
    from train_track_monitor.estimation.setup import build_estimator
    f = np.geomspace(0.5, 100.0, 80)
    H = freqresp(reduced[0], f)
    _, est, info = build_estimator(None, 16, 1000.0)
    assert info["discretisation"] == "lagrange"

    def rel(model):
        return np.linalg.norm(discrete_freqresp(model, f) - H, axis=(1, 2)) / np.linalg.norm(H, axis=(1, 2))

    assert rel(est.model).max() <= 0.005
    assert rel(discretise(reduced[0], 1e-3, "foh")).min() >= 0.08


def test_estimator_filter_stays_stable():
    """Steady DKF map on the lagrange model: every pole inside the unit circle but the 16 near
    z = 1 (the double zero at DC of the 8 channels; eig returns a defective eigenvalue to
    O(√eps): |z| − 1 = 9e-9…4e-8 depending on the states' scaling) and the undamped modes'
    (|z| = 1 to round-off)."""
    from scipy import linalg
    from train_track_monitor.estimation.setup import build_estimator
    _, est, _ = build_estimator(None, 16, 1000.0)
    ev = linalg.eigvals(est.filter.F)
    at_one = np.abs(ev - 1) < 1e-4
    assert at_one.sum() == 16
    assert np.abs(ev[at_one]).max() <= 1 + 1e-7
    assert np.abs(ev[~at_one]).max() <= 1 + 1e-8
