"""Dual Kalman filter for joint input and state estimation.

Eftekhar Azam, Chatzi & Papadimitriou (2015), "A dual Kalman filter approach
for state estimation via output-only acceleration measurements", MSSP 60–61.
Model (discrete, FOH: ξ the shifted state of Eq. 11.16):

    ξ_{k+1} = Φ ξ_k + Γ p_k + w_k,       w ~ N(0, Q^w)
    y_k     = C ξ_k + D p_k + ε_k,       ε ~ N(0, Q^r)
    p_{k+1} = p_k + v_k,                 v ~ N(0, Q^v)   (random-walk input)

Steps at sample k (``variant='consistent'``, the default):

 1. input prediction   p⁻ = p_{k−1},            P^p⁻ = P^p_{k−1} + Q^v
 2. state prediction   ξ⁻ = Φ ξ_{k−1} + Γ p_{k−1}, P^ξ⁻ = Φ P^ξ Φᵀ + Q^w
 3. input update       G^p = P^p⁻ Dᵀ (D P^p⁻ Dᵀ + Q^r)⁻¹
                       p_k = p⁻ + G^p (y_k − C ξ⁻ − D p⁻),  P^p = (I − G^p D) P^p⁻ (…)ᵀ + G^p Q^r G^pᵀ
 4. state update       G^ξ = P^ξ⁻ Cᵀ (C P^ξ⁻ Cᵀ + Q^r)⁻¹
                       ξ_k = ξ⁻ + G^ξ (y_k − C ξ⁻ − D p_k), P^ξ Joseph form likewise

The paper orders the same four steps input-first, with the input innovation
taken against the previous state estimate, y_k − G x_{k−1} − J p⁻, and the
state predicted with the updated input p_k (``variant='paper'``). Here the
state prediction of step 2 uses p_{k−1}, which is the input that drives the
FOH model from k−1 to k, and the input innovation uses that prediction; at
1 kHz the wheelset modes (≈ 160 Hz) move noticeably within a step, and the
paper's order then biases p by D⁻¹C(ξ_k − ξ_{k−1}). Both are offered; the
benchmark compares them.

The covariance recursions of the input and of the state do not depend on
the data, so the gains converge; ``steady_state_gains`` solves the two
discrete algebraic Riccati equations (scipy ``solve_discrete_are``), and the
steady filter is then a linear time-invariant map y → (ξ, p), run by block
recursion (``statespace.simulate_discrete``). Samples with NaN/Inf skip
their updates (prediction only).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kalman import joseph_update, kalman_gain
from ..model.statespace import DiscreteModel, lifted_matrices, simulate_discrete


@dataclass
class DKFParams:
    """Noise covariances (scalars × I): Q^w (state, model units²), Q^v (input
    increment per step, N²), Q^r (measurement, (m/s²)²)."""

    Qw: float = 1e-10
    Qv: float = 1e10
    Qr: float = 1e-2
    variant: str = "consistent"
    P0_state: float = 1e-8
    P0_input_N: float = 1e6


class DualKalmanFilter:
    """Time-varying DKF: the reference (``step`` one sample at a time).

    State: ξ (``xi``) with covariance P^ξ (``P_xi``), input p (``p``, N) with P^p
    (``P_p``); the noise covariances Q^w, Q^v, Q^r are scalars × I (``params``).
    """

    def __init__(self, model: DiscreteModel, params: DKFParams):
        if params.variant not in ("consistent", "paper"):
            raise ValueError(f"unknown DKF variant {params.variant!r}")
        self.m = model
        self.params = params
        n, nu = model.Gamma.shape
        ny = model.C.shape[0]
        self.Qw = params.Qw * np.eye(n)
        self.Qv = params.Qv * np.eye(nu)
        self.Qr = params.Qr * np.eye(ny)
        self.xi = np.zeros(n)
        self.p = np.zeros(nu)
        self.P_xi = params.P0_state * np.eye(n)
        self.P_p = params.P0_input_N ** 2 * np.eye(nu)

    def step(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One sample; returns (p_k (N), σ_p (N)). NaN channels: their prediction stands in;
        all NaN: prediction only."""
        Phi, Gamma, C, D, Qw, Qr = self.m.Phi, self.m.Gamma, self.m.C, self.m.D, self.Qw, self.Qr
        P_p_pred = self.P_p + self.Qv                                  # 1. P^p⁻ = P^p_{k−1} + Q^v  (p⁻ = p_{k−1})
        finite = np.isfinite(y)
        ok = bool(finite.any())
        if ok and not finite.all():
            # a missing channel is replaced by its prediction (no information from it),
            # as SteadyStateDKF does; the covariances are updated as if it were measured
            y_pred = C @ (Phi @ self.xi + Gamma @ self.p) + D @ self.p
            y = np.where(finite, y, y_pred)
        if self.params.variant == "consistent":
            xi_pred = Phi @ self.xi + Gamma @ self.p                    # 2. ξ⁻ = Φ ξ_{k−1} + Γ p_{k−1}
            P_xi_pred = Phi @ self.P_xi @ Phi.T + Qw                   #    P^ξ⁻ = Φ P^ξ Φᵀ + Q^w
            if ok:
                G_p = kalman_gain(P_p_pred, D, Qr)                     # 3. G^p = P^p⁻ Dᵀ (D P^p⁻ Dᵀ + Q^r)⁻¹
                self.p = self.p + G_p @ (y - C @ xi_pred - D @ self.p)  #    p_k = p⁻ + G^p (y_k − C ξ⁻ − D p⁻)
                self.P_p = joseph_update(P_p_pred, G_p, D, Qr)         #    P^p = (I − G^p D) P^p⁻ (…)ᵀ + G^p Q^r G^pᵀ
                G_xi = kalman_gain(P_xi_pred, C, Qr)                   # 4. G^ξ = P^ξ⁻ Cᵀ (C P^ξ⁻ Cᵀ + Q^r)⁻¹
                self.xi = xi_pred + G_xi @ (y - C @ xi_pred - D @ self.p)  # ξ_k = ξ⁻ + G^ξ (y_k − C ξ⁻ − D p_k)
                self.P_xi = joseph_update(P_xi_pred, G_xi, C, Qr)      #    P^ξ = (I − G^ξ C) P^ξ⁻ (…)ᵀ + G^ξ Q^r G^ξᵀ
            else:
                self.xi, self.P_xi, self.P_p = xi_pred, P_xi_pred, P_p_pred   # prediction only
        else:                                                          # the chapter's order: input first
            if ok:
                G_p = kalman_gain(P_p_pred, D, Qr)                     # G^p = P^p⁻ Dᵀ (D P^p⁻ Dᵀ + Q^r)⁻¹
                self.p = self.p + G_p @ (y - C @ self.xi - D @ self.p)  # p_k = p⁻ + G^p (y_k − C ξ_{k−1} − D p⁻)
                self.P_p = joseph_update(P_p_pred, G_p, D, Qr)
            else:
                self.P_p = P_p_pred
            xi_pred = Phi @ self.xi + Gamma @ self.p                    # ξ⁻ = Φ ξ_{k−1} + Γ p_k
            P_xi_pred = Phi @ self.P_xi @ Phi.T + Qw                   # P^ξ⁻ = Φ P^ξ Φᵀ + Q^w
            if ok:
                G_xi = kalman_gain(P_xi_pred, C, Qr)                   # G^ξ = P^ξ⁻ Cᵀ (C P^ξ⁻ Cᵀ + Q^r)⁻¹
                self.xi = xi_pred + G_xi @ (y - C @ xi_pred - D @ self.p)  # ξ_k = ξ⁻ + G^ξ (y_k − C ξ⁻ − D p_k)
                self.P_xi = joseph_update(P_xi_pred, G_xi, C, Qr)
            else:
                self.xi, self.P_xi = xi_pred, P_xi_pred
        return self.p.copy(), np.sqrt(np.diag(self.P_p))                # p_k, σ_p = √diag P^p

    def run(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = [self.step(y) for y in Y]
        return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def steady_state_gains(model: DiscreteModel, params: DKFParams) -> dict[str, np.ndarray]:
    """Converged gains and covariances of both recursions (two DAREs)."""
    from scipy import linalg             # here: a cached model needs no scipy.linalg (start-up)
    n, nu = model.Gamma.shape
    ny = model.C.shape[0]
    Qr = params.Qr * np.eye(ny)
    # input: random walk p observed through D (A = I): prior P^p⁻
    Pu_prior = linalg.solve_discrete_are(np.eye(nu), model.D.T, params.Qv * np.eye(nu), Qr)
    Gu = kalman_gain(Pu_prior, model.D, Qr)
    Pu_post = joseph_update(Pu_prior, Gu, model.D, Qr)
    Px_prior = linalg.solve_discrete_are(model.Phi.T, model.C.T, params.Qw * np.eye(n), Qr)
    Gx = kalman_gain(Px_prior, model.C, Qr)
    return {"Gu": Gu, "Gx": Gx, "Pu": Pu_post, "Pu_prior": Pu_prior, "Px_prior": Px_prior,
            "sigma_p": np.sqrt(np.diag(Pu_post))}


class SteadyStateDKF:
    """The DKF with converged gains: an LTI map z_k = F z_{k−1} + G y_k, z = [ξ; p].

    ``run`` processes a block of samples (N×8) and keeps its state between
    calls, so it streams. A NaN/Inf channel gives no update: the filter uses
    its prediction for it (the map for that missing-channel pattern); a row
    with every channel missing is prediction only.

    Filter consistency: the innovation ν_k = y_k − C ξ⁻_k − D p⁻_k is an extra
    output of the same map, and ``nis`` is the running mean of the normalised
    innovation squared ν_kᵀ S⁻¹ ν_k / n_y, S = C P^ξ⁻ Cᵀ + D P^p⁻ Dᵀ + Q^r
    (the state–input cross-covariance, which the DKF does not carry, left
    out); about 1 when the noise covariances fit the data.
    """

    def __init__(self, model: DiscreteModel, params: DKFParams, block: int = 50, gains: dict | None = None):
        self.m = model
        self.params = params
        g = steady_state_gains(model, params) if gains is None else gains   # gains: from the model cache
        self.sigma_p = g["sigma_p"]
        S = model.C @ g["Px_prior"] @ model.C.T + model.D @ g["Pu_prior"] @ model.D.T + \
            params.Qr * np.eye(model.C.shape[0])
        self._S_inv = np.linalg.inv(0.5 * (S + S.T))
        self._H_pred = np.hstack([model.C @ model.Phi, model.C @ model.Gamma + model.D])
        self.nis_sum, self.nis_count = 0.0, 0
        self._maps: dict[bytes, tuple] = {}     # per missing-channel pattern (``_pattern_map``)
        Phi, Gam, C, D = model.Phi, model.Gamma, model.C, model.D
        Gu, Gx = g["Gu"], g["Gx"]
        n, nu = Gam.shape
        ny = C.shape[0]
        Iu = np.eye(nu)
        # express each step as linear maps of (ξ_{k-1}, p_{k-1}, y_k)
        if params.variant == "consistent":
            Xp = np.hstack([Phi, Gam, np.zeros((n, ny))])                  # ξ⁻
            U = np.hstack([np.zeros((nu, n)), Iu, np.zeros((nu, ny))]) + \
                Gu @ (np.hstack([np.zeros((ny, n + nu)), np.eye(ny)]) - C @ Xp -
                      D @ np.hstack([np.zeros((nu, n)), Iu, np.zeros((nu, ny))]))
        else:
            U = np.hstack([np.zeros((nu, n)), Iu, np.zeros((nu, ny))]) + \
                Gu @ np.hstack([-C, -D, np.eye(ny)])
            Xp = np.hstack([Phi, np.zeros((n, nu)), np.zeros((n, ny))]) + Gam @ U
        Xn = Xp + Gx @ (np.hstack([np.zeros((ny, n + nu)), np.eye(ny)]) - C @ Xp - D @ U)
        M = np.vstack([Xn, U])
        self._setup(M[:, :n + nu], M[:, n + nu:], np.block([[Phi, Gam], [np.zeros((nu, n)), Iu]]), n, nu, block)

    def _setup(self, F: np.ndarray, G: np.ndarray, F0: np.ndarray, n: int, nu: int, block: int) -> None:
        """The LTI map z_k = F z_{k−1} + G y_k (F0: prediction only), z = [ξ; p], p the last nu rows."""
        self.F, self.G, self.F0 = F, G, F0
        self.n, self.nu = n, nu
        self.z = np.zeros(n + nu)
        self._pending = np.zeros((0, G.shape[1]))
        self.block = block
        out_rows = np.arange(n, n + nu)
        self._C, self._D = self.F[out_rows], self.G[out_rows]
        H_pred = getattr(self, "_H_pred", None)
        if H_pred is not None:                      # the innovation as a second output
            self._C = np.vstack([self._C, -H_pred])
            self._D = np.vstack([self._D, np.eye(G.shape[1])])
        self._lifted = lifted_matrices(self.F, self.G, self._C, self._D, block)

    @property
    def nis(self) -> float:
        """Mean normalised innovation squared per output so far (NaN before data)."""
        return self.nis_sum / self.nis_count if self.nis_count else float("nan")

    def reset(self) -> None:
        """Back to z = 0 with nothing pending (a cold restart); the gains and maps stay."""
        self.z = np.zeros(self.n + self.nu)
        self._pending = np.zeros((0, self.G.shape[1]))

    def run(self, Y: np.ndarray) -> np.ndarray:
        """Inputs p_k (N×nu, N) for all of Y (N×ny) at once (push + flush)."""
        return np.vstack([self.push(Y), self.flush()])

    def push(self, Y: np.ndarray) -> np.ndarray:
        """Stream: add samples, return p for those processed so far (in order).

        Samples are processed in blocks of exactly ``block`` at boundaries
        fixed by the data (not by how the caller splits it), so any chunking
        of the same stream gives bit-identical results; up to block−1
        samples wait for the next call (or ``flush``).
        """
        Y = np.asarray(Y, dtype=float)
        buf = np.concatenate([self._pending, Y]) if self._pending.shape[0] else Y
        finite = np.isfinite(buf)
        if finite.all():                            # one run, nothing missing (the usual block)
            n_full = buf.shape[0] // self.block * self.block
            self._pending = buf[n_full:].copy()
            return self._segment(buf[:n_full]) if n_full else np.zeros((0, self.nu))
        miss = ~finite
        # runs of one missing-channel pattern (most often: none missing)
        change = np.flatnonzero(np.any(miss[1:] != miss[:-1], axis=1)) + 1
        bounds = np.r_[0, change, buf.shape[0]]
        outs = []
        start = 0
        for a, b in zip(bounds[:-1], bounds[1:]):
            last_run = b == buf.shape[0]
            n_full = (b - a) // self.block * self.block
            if n_full:
                outs.append(self._segment(buf[a:a + n_full], miss[a]))
            if last_run:                            # the tail waits for more samples of its run
                start = a + n_full
                break
            if b > a + n_full:
                outs.append(self._segment(buf[a + n_full:b], miss[a]))
            start = b
        self._pending = buf[start:].copy()          # (buf may be the caller's Y)
        return np.vstack(outs) if outs else np.zeros((0, self.nu))

    def flush(self) -> np.ndarray:
        """Process the samples still waiting (end of data)."""
        buf = self._pending
        self._pending = np.zeros((0, self.G.shape[1]))
        return self._segment(buf, ~np.isfinite(buf[0])) if buf.shape[0] else np.zeros((0, self.nu))

    def _pattern_map(self, missing: np.ndarray) -> tuple:
        """(F_S, G_S, C_S, D_S, lifted) with the missing channels S replaced by their
        prediction (an infinite measurement variance: no update from them). All
        channels missing gives the prediction-only map F0."""
        key = missing.tobytes()
        if key not in self._maps:
            S = np.flatnonzero(missing)
            F = self.F + self.G[:, S] @ self._H_pred[S]
            G = self.G.copy()
            G[:, S] = 0.0
            rows = np.arange(self.n, self.n + self.nu)
            C, D = F[rows], G[rows]
            self._maps[key] = (F, G, C, D, lifted_matrices(F, G, C, D, self.block))
        return self._maps[key]

    def _segment(self, seg: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        if missing is not None and missing.any():
            F, G, C, D, lift = self._pattern_map(missing)
            out, self.z = simulate_discrete(F, G, C, D, np.where(np.isfinite(seg), seg, 0.0), self.z,
                                            block=self.block, lifted=lift if seg.shape[0] >= self.block else None)
            return out
        lifted = self._lifted if seg.shape[0] >= self.block else None
        out, self.z = simulate_discrete(self.F, self.G, self._C, self._D, seg, self.z,
                                        block=self.block, lifted=lifted)
        if out.shape[1] > self.nu:
            nu_k = out[:, self.nu:]
            # Σ_k ν_kᵀ S⁻¹ ν_k: one product and a sum (einsum's three-operand loop: 10x dearer at 500 rows)
            self.nis_sum += float(((nu_k @ self._S_inv) * nu_k).sum()) / nu_k.shape[1]
            self.nis_count += nu_k.shape[0]
        return out[:, :self.nu]
