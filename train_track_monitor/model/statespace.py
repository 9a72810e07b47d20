"""Continuous state space (Eq. 11.3–11.7), FOH/ZOH discretisation (Eq. 11.13–11.16),
frequency response and a block ("lifted") simulation of discrete models.

Symbols follow the chapter: A_c, B_c, C_c, D_c for the continuous model,
Φ (``Phi``) and Γ (``Gamma``) for the discrete one. Inputs are the contact
forces p = kH r (N), outputs the axle-box accelerations (m/s²).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import linalg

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
    C_c and D_c + C_c Γ₂. For ``'zoh'`` ξ = x and Γ₂ = 0.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    method: str
    Gamma2: np.ndarray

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


def discretise(ss: StateSpace, dt: float, method: str = "foh") -> DiscreteModel:
    """FOH (Eq. 11.16) or ZOH discretisation by one block matrix exponential.

    exp([[A dt, B dt, 0], [0, 0, I], [0, 0, 0]]) = [[Φ, Γ₁, Γ₂], [0, I, I], [0, 0, I]]
    gives Φ = e^{A dt}, Γ₁ = ∫₀^dt e^{Aη} dη B and Γ₂ = (1/dt) ∫₀^dt e^{Aη}(dt − η) dη B
    without A⁻¹, so a singular A (rigid-body modes) is fine. FOH: with
    ξ = x − Γ₂ p, ξ_{k+1} = Φ ξ_k + (Γ₁ + (Φ − I) Γ₂) p_k and
    y_k = C ξ_k + (D + C Γ₂) p_k, exact for piecewise-linear p.
    """
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    n, m = ss.B.shape
    if method == "zoh":
        em = np.zeros((n + m, n + m))
        em[:n, :n] = ss.A * dt
        em[:n, n:] = ss.B * dt
        ex = linalg.expm(em)
        return DiscreteModel(ex[:n, :n], ex[:n, n:], ss.C.copy(), ss.D.copy(), dt, "zoh", np.zeros((n, m)))
    if method != "foh":
        raise ValueError(f"unknown discretisation {method!r} (foh or zoh)")
    em = np.zeros((n + 2 * m, n + 2 * m))
    em[:n, :n] = ss.A * dt
    em[:n, n:n + m] = ss.B * dt
    em[n:n + m, n + m:] = np.eye(m)
    ex = linalg.expm(em)
    phi, g1, g2 = ex[:n, :n], ex[:n, n:n + m], ex[:n, n + m:]
    return DiscreteModel(phi, g1 + (phi - np.eye(n)) @ g2, ss.C.copy(), ss.D + ss.C @ g2, dt, "foh", g2)


def foh_closed_form(ss: StateSpace, dt: float) -> DiscreteModel:
    """The chapter's closed form of Eq. 11.16 (needs a regular A; for checks).

    Γ₁ = A⁻¹(Φ − I) B,  Γ₂ = A⁻²(Φ − I − A dt) B / dt.
    """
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
    y = np.empty((N, p))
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
        y[:n_full * L] = (X0 @ O.T + U @ T.T).reshape(n_full * L, p)
    for k in range(n_full * L, N):
        y[k] = C @ x + D @ u[k]
        x = Phi @ x + Gamma @ u[k]
    return y, x
