"""Continuous state space (Eq. 11.3–11.7), FOH/ZOH discretisation (Eq. 11.13–11.16),
a causal polynomial hold of higher degree (``'lagrange'``, the estimator's default),
frequency response and a block ("lifted") simulation of discrete models.

Symbols follow the chapter: A_c, B_c, C_c, D_c for the continuous model,
Φ (``Phi``) and Γ (``Gamma``) for the discrete one. Inputs are the contact
forces p = kH r (N), outputs the axle-box accelerations (m/s²).

Why FOH is not enough at 1 kHz. FOH is exact for a piecewise-linear input,
but a rail is smooth: the state then sees the linear interpolant, whose
baseband gain is sinc²(ωT/2) ≈ 1 − (ωT)²/12, while the feedthrough D_c p_k is
exact. At low frequency the acceleration is a small residue of the two,
y = C_c x + D_c p ≈ −(ω/ω_c)² D_c p (ω_c ≈ 2π·159 Hz, the wheelset on the
contact spring), so the state's error (ωT)²/12 · D_c p is a relative error of
(ω_c T)²/12 ≈ 9 % at every frequency (measured: 9.19 % flat over 0.5–100 Hz
on the 16-mode model at 1 kHz; 0.56 % at 4 kHz).

The remedy (``discretise(..., 'lagrange', degree=J)``): over [t_k, t_{k+1}]
the input is the Lagrange polynomial through the J+1 samples
p_{k+1}, p_k, …, p_{k+1−J} (FOH is J = 1). It is exact for polynomial inputs
of degree J, so the interpolation error of a smooth input falls as (ωT)^{J+1}
instead of (ωT)², and it stays causal: only p_{k+1} lies ahead, and that one
is absorbed by the shifted state as in Eq. 11.16. With
M_i = ∫₀^T e^{A_c(T−τ)} B_c τ^i/i! dτ (one block exponential with a chain of
J integrators) and ℓ_j(τ) = Σ_i c_{ij} τ^i the Lagrange basis on the nodes
τ_j = (1 − j)T,

    x_{k+1} = Φ x_k + Σ_{j=0}^{J} Γ_j p_{k+1−j},      Γ_j = Σ_i c_{ij} i! M_i
    ξ_k = x_k − Γ_0 p_k:
    ξ_{k+1} = Φ ξ_k + (Φ Γ_0 + Γ_1) p_k + Σ_{j=2}^{J} Γ_j p_{k+1−j}
    y_k     = C_c ξ_k + (D_c + C_c Γ_0) p_k

and the past inputs p_{k−1} … p_{k+1−J} join the state (J − 1 blocks of a
shift register). The input still enters y_k directly through a square,
well-conditioned D, which is what the DKF's input update needs; a centred
stencil (p_{k+2}) or an output correction (D_c/12) Δ²p_k would need the next
sample, i.e. a lag the DKF's input update cannot take. Measured on the 16-mode
model at 1 kHz (relative error ‖H_d − H‖/‖H‖, ``test_statespace``):
J = 5 is within 0.23 % up to 100 Hz (J = 4: 0.48 %, J = 3: 1.1 %), its
zeros stay inside the unit circle (the DKF inverts the model) and the cost is
8 (J − 1) extra states.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .vehicle import Vehicle

if TYPE_CHECKING:
    from .track import TrackModel


@dataclass
class StateSpace:
    """Continuous model ẋ = A_c x + B_c p, y = C_c x + D_c p."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


@dataclass
class DiscreteModel:
    """Discrete model ξ_{k+1} = Φ ξ_k + Γ p_k, y_k = C ξ_k + D p_k at step dt (s).

    For ``method == 'foh'`` ξ is the *shifted* state ξ = x − Γ₂ p (Eq. 11.16):
    the physical state at sample k is x_k = ξ_k + Γ₂ p_k, and C, D are
    C_c and D_c + C_c Γ₂. For ``'zoh'`` ξ = x and Γ₂ = 0. For ``'lagrange'``
    ξ = [x − Γ₀ p; p_{k−1}; …; p_{k+1−J}] and ``Gamma2`` = [Γ₀; 0] (the module
    docstring); ``n_physical`` is the size of x.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    method: str
    Gamma2: np.ndarray
    n_physical: int | None = None      # size of x (None: all of ξ)

    @property
    def n_states(self) -> int:
        return self.Phi.shape[0]


def continuous_model(vehicle: Vehicle, track: "TrackModel | None" = None) -> StateSpace:
    """A_c, B_c, C_c, D_c of Eq. 11.5 and 11.7 for x = [u; u̇], input p = kH r.

        A_c = [[0, I], [−M⁻¹K, −M⁻¹C]],    B_c = [[0], [M⁻¹ W^v]]
        C_c = W^a [−M⁻¹K, −M⁻¹C],          D_c = W^a M⁻¹ W^v

    With a ``track`` (model/track.py) the DOFs are those of the vehicle on a
    track mass under each wheel (``coupled_vehicle``); None is the rigid track.
    An already coupled vehicle is taken as it is.
    """
    from scipy import linalg             # here: a cached model needs no scipy.linalg (start-up)
    if track is not None:
        from .track import coupled_vehicle
        vehicle = coupled_vehicle(vehicle, track)
    n = vehicle.n_dof
    minv_k = linalg.solve(vehicle.M, vehicle.K, assume_a="pos")
    minv_c = linalg.solve(vehicle.M, vehicle.C, assume_a="pos")
    minv_w = linalg.solve(vehicle.M, vehicle.Wv, assume_a="pos")
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-minv_k, -minv_c]])
    B = np.vstack([np.zeros((n, vehicle.Wv.shape[1])), minv_w])
    C = vehicle.Wa @ np.hstack([-minv_k, -minv_c])
    D = vehicle.Wa @ minv_w
    info = {"model": "full", "n_dof": n}
    if vehicle.track_dofs:
        info["track"] = track.describe() if track is not None else "coupled"
    return StateSpace(A, B, C, D, info=info)


DISCRETISATIONS = ("foh", "zoh", "lagrange")
LAGRANGE_DEGREE = 5


def discretise(ss: StateSpace, dt: float, method: str = "foh", degree: int = LAGRANGE_DEGREE) -> DiscreteModel:
    """FOH (Eq. 11.16) or ZOH discretisation by one block matrix exponential.

    exp([[A dt, B dt, 0], [0, 0, I], [0, 0, 0]]) = [[Φ, Γ₁, Γ₂], [0, I, I], [0, 0, I]]
    gives Φ = e^{A dt}, Γ₁ = ∫₀^dt e^{Aη} dη B and Γ₂ = (1/dt) ∫₀^dt e^{Aη}(dt − η) dη B
    without A⁻¹, so a singular A (rigid-body modes) is fine. FOH: with
    ξ = x − Γ₂ p, ξ_{k+1} = Φ ξ_k + (Γ₁ + (Φ − I) Γ₂) p_k and
    y_k = C ξ_k + (D + C Γ₂) p_k, exact for piecewise-linear p.
    """
    from scipy import linalg
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    n, m = ss.B.shape
    if method == "zoh":
        em = np.zeros((n + m, n + m))
        em[:n, :n] = ss.A * dt
        em[:n, n:] = ss.B * dt
        ex = linalg.expm(em)
        return DiscreteModel(ex[:n, :n], ex[:n, n:], ss.C.copy(), ss.D.copy(), dt, "zoh", np.zeros((n, m)))
    if method == "lagrange":
        return lagrange_hold(ss, dt, degree)
    if method != "foh":
        raise ValueError(f"unknown discretisation {method!r} ({', '.join(DISCRETISATIONS)})")
    em = np.zeros((n + 2 * m, n + 2 * m))
    em[:n, :n] = ss.A * dt
    em[:n, n:n + m] = ss.B * dt
    em[n:n + m, n + m:] = np.eye(m)
    ex = linalg.expm(em)
    phi, g1, g2 = ex[:n, :n], ex[:n, n:n + m], ex[:n, n + m:]
    return DiscreteModel(phi, g1 + (phi - np.eye(n)) @ g2, ss.C.copy(), ss.D + ss.C @ g2, dt, "foh", g2)


def hold_moments(ss: StateSpace, dt: float, order: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Φ and M_i = ∫₀^dt e^{A(dt−τ)} B τ^i/i! dτ, i = 0…order, by one block exponential:
    the input driven by a chain of ``order`` integrators, exp([[A, B, 0…], [0, 0, I…], …] dt)."""
    from scipy import linalg
    n, m = ss.B.shape
    N = n + (order + 1) * m
    E = np.zeros((N, N))
    E[:n, :n] = ss.A
    E[:n, n:n + m] = ss.B
    for i in range(order):
        E[n + i * m:n + (i + 1) * m, n + (i + 1) * m:n + (i + 2) * m] = np.eye(m)
    ex = linalg.expm(E * dt)
    return ex[:n, :n], [ex[:n, n + i * m:n + (i + 1) * m] for i in range(order + 1)]


def lagrange_hold(ss: StateSpace, dt: float, degree: int = LAGRANGE_DEGREE) -> DiscreteModel:
    """The causal polynomial hold of the module docstring: the input over [t_k, t_{k+1}]
    is the Lagrange polynomial through p_{k+1}, p_k, …, p_{k+1−J} (J = ``degree``);
    degree 1 is FOH. The past inputs are states of a shift register."""
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    J = int(degree)
    if J < 1:
        raise ValueError(f"the hold's degree must be at least 1, got {degree}")
    n, m = ss.B.shape
    phi, M = hold_moments(ss, dt, J)
    nodes = (1.0 - np.arange(J + 1)) * dt                      # τ_j of p_{k+1−j}
    coef = np.linalg.inv(np.vander(nodes, J + 1, increasing=True))  # ℓ_j(τ) = Σ_i coef[i, j] τ^i
    G = [sum(coef[i, j] * math.factorial(i) * M[i] for i in range(J + 1)) for j in range(J + 1)]
    na = n + (J - 1) * m
    Phi = np.zeros((na, na))
    Gamma = np.zeros((na, m))
    Phi[:n, :n] = phi
    Gamma[:n] = phi @ G[0] + G[1]                               # p_k
    for j in range(2, J + 1):                                   # p_{k+1−j} = register block j − 2
        Phi[:n, n + (j - 2) * m:n + (j - 1) * m] = G[j]
    if J >= 2:
        Gamma[n:n + m] = np.eye(m)                              # register: p_k in, shifted on
        for i in range(1, J - 1):
            Phi[n + i * m:n + (i + 1) * m, n + (i - 1) * m:n + i * m] = np.eye(m)
    C = np.hstack([ss.C, np.zeros((ss.C.shape[0], na - n))])
    shift = np.vstack([G[0], np.zeros((na - n, m))])
    return DiscreteModel(Phi, Gamma, C, ss.D + ss.C @ G[0], dt, "lagrange", shift, n)


def discrete_freqresp(model: DiscreteModel, f_Hz: np.ndarray) -> np.ndarray:
    """H_d(e^{j2πf dt}) = C (zI − Φ)⁻¹ Γ + D for each frequency: (nf, ny, nu)."""
    f_Hz = np.atleast_1d(np.asarray(f_Hz, dtype=float))
    z = np.exp(2j * np.pi * f_Hz * model.dt)
    lhs = z[:, None, None] * np.eye(model.n_states)[None] - model.Phi[None]
    X = np.linalg.solve(lhs, np.broadcast_to(model.Gamma.astype(complex), (f_Hz.size,) + model.Gamma.shape))
    return model.C[None] @ X + model.D[None]


def foh_closed_form(ss: StateSpace, dt: float) -> DiscreteModel:
    """The chapter's closed form of Eq. 11.16 (needs a regular A; for checks).

    Γ₁ = A⁻¹(Φ − I) B,  Γ₂ = A⁻²(Φ − I − A dt) B / dt.
    """
    from scipy import linalg
    n = ss.n_states
    phi = linalg.expm(ss.A * dt)
    ainv = linalg.inv(ss.A)
    g1 = ainv @ (phi - np.eye(n)) @ ss.B
    g2 = ainv @ ainv @ (phi - np.eye(n) - ss.A * dt) @ ss.B / dt
    return DiscreteModel(phi, g1 + (phi - np.eye(n)) @ g2, ss.C.copy(), ss.D + ss.C @ g2, dt, "foh", g2)


def freqresp(ss: StateSpace, f_Hz: np.ndarray) -> np.ndarray:
    """H(j2πf) = C_c (j2πf I − A_c)⁻¹ B_c + D_c for each frequency: (nf, ny, nu)."""
    f_Hz = np.atleast_1d(np.asarray(f_Hz, dtype=float))
    n = ss.n_states
    # one batched LAPACK solve over all frequencies (numpy broadcasts the stack)
    lhs = 2j * np.pi * f_Hz[:, None, None] * np.eye(n)[None] - ss.A[None]
    X = np.linalg.solve(lhs, np.broadcast_to(ss.B.astype(complex), (f_Hz.size,) + ss.B.shape))
    return ss.C[None] @ X + ss.D[None]


def lifted_matrices(Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray, D: np.ndarray,
                    L: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Block ("lifted") form of x_{k+1} = Φ x_k + Γ u_k, y_k = C x_k + D u_k over L steps.

    Returns (O, T, PhiL, R) with, for a block of inputs U = [u_0 … u_{L−1}]
    stacked sample-major (L·m):  Y = O x_0 + T U  (L·p) and
    x_L = Φ^L x_0 + R U.
    """
    n, m = Gamma.shape
    p = C.shape[0]
    powers = [np.eye(n)]
    for _ in range(L):
        powers.append(Phi @ powers[-1])
    O = np.vstack([C @ powers[k] for k in range(L)])  # noqa: E741 - the lifted model's observability matrix
    markov = [D] + [C @ powers[k - 1] @ Gamma for k in range(1, L)]  # impulse response h_k
    T = np.zeros((L * p, L * m))
    for i in range(L):
        for j in range(i + 1):
            T[i * p:(i + 1) * p, j * m:(j + 1) * m] = markov[i - j]
    R = np.hstack([powers[L - 1 - j] @ Gamma for j in range(L)])
    return O, T, powers[L], R


def simulate_discrete(Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray, D: np.ndarray,
                      u: np.ndarray, x0: np.ndarray | None = None, block: int = 64,
                      lifted: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Response of a discrete LTI model to inputs u (N×m), by blocks of L samples.

    Each block is two matrix products (see ``lifted_matrices``), which is
    exact up to round-off and ~100× faster than a Python loop over samples.
    Returns (y (N×p), x_N (the state after the last sample)).
    """
    u = np.asarray(u, dtype=float)
    N, m = u.shape
    n = Phi.shape[0]
    p = C.shape[0]
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).copy()
    L = block
    n_full = N // L
    if n_full:
        O, T, PhiL, R = lifted if lifted is not None else lifted_matrices(Phi, Gamma, C, D, L)
        U = u[:n_full * L].reshape(n_full, L * m)
        RU = U @ R.T                      # each block's input effect on its end state
        X0 = np.empty((n_full, n))        # state at the start of each block: a short
        for b in range(n_full):           # recursion of N/L steps
            X0[b] = x
            x = PhiL @ x + RU[b]
        Y = (X0 @ O.T + U @ T.T).reshape(n_full * L, p)
        if n_full * L == N:               # whole blocks only (the streaming filter's usual call)
            return Y, x
        y = np.empty((N, p))
        y[:n_full * L] = Y
    else:
        y = np.empty((N, p))
    for k in range(n_full * L, N):
        y[k] = C @ x + D @ u[k]
        x = Phi @ x + Gamma @ u[k]
    return y, x
