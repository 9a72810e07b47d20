"""The field simulator: an independent truth, not the estimator's own structure.

The estimator's model is LTI, FOH at the output rate, on a rigid or nominal
track. This simulator departs from it as a real run does:

- **continuous rail**: the rails are evaluated at the internal rate
  (default 16 kHz, 16× the output) and the full model (no modal reduction) is
  integrated there; the output is *sampled* from it (no decimation filter:
  only the accelerometer model's own anti-alias filter, if any). At 16 kHz
  the FOH step's gain error, (ω_c h)²/12, is < 0.1 % (16 kHz against
  32 kHz: ``test_field_sim``);
- **flexible track** under each wheel (model/track.py) with **sections**:
  the track stiffness under wheel j is s(x_j(t)) k_t, switched by the
  wheel's position at every internal step;
- **nonlinear Hertz contact** p = C_H δ^{3/2} about the static wheel load P0
  (the vehicle's weight over its wheels), with C_H from the linearised kH
  (kH = dp/dδ at δ0 = 1.5 P0 / kH), and **loss of contact**: δ ≤ 0 → p = 0,
  each event reported (wheel, chainage, duration);
- an **accelerometer model** (``sensor_model.py``).

Integrator. The equations are those of the coupled vehicle–track model
(``coupled_vehicle``) plus two sets of nonlinear forces, both acting along
fixed directions: the contact residual f_c = C_H (δ0 + δ)₊^{3/2} − P0 − kH δ
along each contact element ĝ_j (the same columns as the input p = kH r), and
the section residual f_t = −(s_j − 1) k_t z_tj on each track mass. So

    ẋ = A_c x + B_c (kH r + f_c(x, r)) + B_t f_t(x, t)

with A_c the exact linear model. The linear part is integrated exactly
(the FOH transition matrices at the internal step h, the exponential
integrator of Hochbruck & Ostermann 2010) and the small residual forces by a
trapezoidal predictor-corrector (ETD2-PC): predict x_{k+1} with the
residual held, evaluate it there, correct. Linear contact on a track without
sections has no residual; then the block recursion of ``simulate_discrete``
runs the same exact recursion ~50× faster.

The rail profile r is the *loaded* rail top (what a track recording car
measures under load): a section changes the track's dynamic stiffness about
the static position, not the static deflection itself.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..model.track import TrackModel, coupled_vehicle
from ..rail.roughness import Track
from .simulation import SimResult, SpeedProfile, quasi_static_state, wheel_inputs
from ..model.statespace import StateSpace, continuous_model, discretise, simulate_discrete
from ..model.vehicle import Vehicle
from .sensor_model import AccelerometerModel, apply

INTERNAL_HZ = 16000.0
GRAVITY_MPS2 = 9.81
CONTACTS = ("linear", "hertz")


@dataclass(frozen=True)
class ContactLoss:
    """One loss of contact of one wheel: δ ≤ 0 from start to end."""

    wheel: str
    start_chainage_m: float     # the wheel's chainage when it lifts off
    end_chainage_m: float
    start_s: float
    duration_s: float

    def as_dict(self) -> dict:
        return {"wheel": self.wheel, "start_chainage_m": round(self.start_chainage_m, 4),
                "end_chainage_m": round(self.end_chainage_m, 4), "start_s": round(self.start_s, 6),
                "duration_s": round(self.duration_s, 6)}


def static_wheel_load_N(vehicle: Vehicle) -> float:
    """P0: the vehicle's weight shared equally by its wheels (a symmetric car), N."""
    mass = sum(float(b["mass_kg"]) for b in vehicle.data["bodies"])
    return mass * GRAVITY_MPS2 / vehicle.Wv.shape[1]


def hertz_constants(kH_N_per_m: float, P0_N: float) -> tuple[float, float]:
    """(δ0 m, C_H N/m^1.5) of p = C_H δ^{3/2} with p(δ0) = P0 and dp/dδ(δ0) = kH."""
    delta0 = 1.5 * P0_N / kH_N_per_m
    return delta0, P0_N / delta0 ** 1.5


def contact_losses(force_N: np.ndarray, wheel_chainage: np.ndarray, t_s: np.ndarray,
                   names: list[str]) -> list[ContactLoss]:
    """The runs of a wheel-rail force ≤ 0 of each wheel (columns of ``force_N``) as events."""
    out: list[ContactLoss] = []
    h = float(t_s[1] - t_s[0]) if t_s.size > 1 else 0.0
    for j, name in enumerate(names):
        off = np.concatenate([[False], force_N[:, j] <= 0, [False]])
        edges = np.flatnonzero(np.diff(off.astype(np.int8)))
        for a, b in zip(edges[0::2], edges[1::2]):
            out.append(ContactLoss(name, float(wheel_chainage[a, j]), float(wheel_chainage[b - 1, j]),
                                   float(t_s[a]), float((b - a) * h)))
    return sorted(out, key=lambda e: (e.start_s, e.wheel))


def _input_model(cv: Vehicle, ss: StateSpace, with_track_forces: bool) -> StateSpace:
    """A_c with inputs [p (8), f_t (8)]: B_t = [0; M⁻¹ E_t], E_t the track DOFs; D_t = 0."""
    if not with_track_forces:
        return ss
    n, m = cv.n_dof, cv.Wv.shape[1]
    E = np.zeros((n, m))
    E[n - m:] = np.eye(m)
    Bt = np.vstack([np.zeros((n, m)), np.linalg.solve(cv.M, E)])
    return StateSpace(ss.A, np.hstack([ss.B, Bt]), ss.C, np.hstack([ss.D, np.zeros((ss.D.shape[0], m))]), ss.info)


def integrate(cv: Vehicle, r: np.ndarray, h: float, x0: np.ndarray, *, hertz: tuple[float, float, float] | None,
              track_scale: np.ndarray | None, track: TrackModel | None) -> tuple[np.ndarray, np.ndarray]:
    """Internal-rate outputs y (N, 8) and dynamic contact compressions δ = r − ĝᵀq (N, 8).

    ``r`` (N, 8): the rail under each wheel at the internal steps; ``hertz`` =
    (δ0, C_H, P0) or None (linear contact); ``track_scale`` (N, 8): the stiffness
    scale under each wheel, or None (no sections). The inputs are
    u = [kH r + f_c, f_t] with the residuals of the module docstring.
    """
    kH = cv.kH_N_per_m
    m = cv.Wv.shape[1]
    ss = _input_model(cv, continuous_model(cv), track_scale is not None)
    dm = discretise(ss, h, "foh")
    Sd = np.zeros((m, ss.n_states))
    Sd[:, :cv.n_dof] = cv.Wv.T                          # ĝ_jᵀ q; δ = r − Sd x
    if hertz is None and track_scale is None:           # no residual: the exact block recursion
        p = kH * r
        xi0 = x0 - dm.Gamma2 @ p[0]
        y, _ = simulate_discrete(dm.Phi, dm.Gamma, dm.C, dm.D, p, xi0)
        closure, _ = simulate_discrete(dm.Phi, dm.Gamma, Sd, Sd @ dm.Gamma2, p, xi0)
        return y, r - closure
    # FOH without the shift: x_{k+1} = Φ x_k + (Γ₁ − Γ₂) u_k + Γ₂ u_{k+1}
    g2 = dm.Gamma2
    g1 = dm.Gamma - (dm.Phi - np.eye(dm.n_states)) @ g2
    Pk = np.hstack([dm.Phi, g1 - g2])                   # acts on [x_k; u_k]
    n, nu = ss.n_states, ss.B.shape[1]
    t0 = cv.n_dof - m                                    # first track DOF in q
    kt = track.stiffness_N_per_m if track is not None else 0.0

    def inputs(x: np.ndarray, k: int) -> np.ndarray:
        """u_k = [kH r_k + f_c, f_t] at state x."""
        u = np.zeros(nu)
        u[:m] = kH * r[k]
        if hertz is not None:
            delta0, CH, P0 = hertz
            d = r[k] - Sd @ x
            u[:m] += CH * np.maximum(delta0 + d, 0.0) ** 1.5 - P0 - kH * d     # f_c = F_H(δ) − kH δ
        if track_scale is not None:
            u[m:] = -(track_scale[k] - 1.0) * kt * x[t0:cv.n_dof]              # f_t = −(s − 1) k_t z_t
        return u

    N = r.shape[0]
    X = np.empty((N, n))
    U = np.empty((N, nu))
    x = x0.copy()
    u = inputs(x, 0)
    X[0], U[0] = x, u
    xu = np.empty(n + nu)
    for k in range(N - 1):
        xu[:n], xu[n:] = x, u
        u_pred = u.copy()                               # residuals held over the step (predictor)
        u_pred[:m] += kH * (r[k + 1] - r[k])
        x_pred = Pk @ xu + g2 @ u_pred
        u_new = inputs(x_pred, k + 1)
        x = x_pred + g2 @ (u_new - u_pred)              # corrector: trapezoidal in the residual
        u = u_new
        X[k + 1], U[k + 1] = x, u
    return X @ ss.C.T + U @ ss.D.T, r - X @ Sd.T


def simulate_field(vehicle: Vehicle, rails: Track, speed: SpeedProfile, fs_Hz: float = 1000.0, *,
                   track: TrackModel | None = None, contact: str = "linear",
                   sensor: AccelerometerModel = AccelerometerModel(), internal_Hz: float = INTERNAL_HZ,
                   seed: int = 0, start_chainage_m: float | None = None) -> SimResult:
    """The field truth over ``rails`` at ``speed``, sampled at ``fs_Hz`` (module docstring)."""
    if contact not in CONTACTS:
        raise ValueError(f"unknown contact model {contact!r} (one of {', '.join(CONTACTS)})")
    if not fs_Hz > 0:
        raise ValueError(f"sampling rate must be positive, got {fs_Hz} Hz")
    step = int(round(internal_Hz / fs_Hz))
    if step < 1 or abs(step * fs_Hz - internal_Hz) > 1e-6 * internal_Hz:
        raise ValueError(f"internal rate {internal_Hz:g} Hz must be a whole multiple of fs = {fs_Hz:g} Hz")
    sensor.check_rates(fs_Hz)
    n_out = int(round(speed.duration_s * fs_Hz))
    if n_out < 2:
        raise ValueError(f"a run of {speed.duration_s} s at {fs_Hz} Hz has fewer than 2 samples")
    s0 = float(vehicle.wheel_delay_m.max()) if start_chainage_m is None else float(start_chainage_m)
    h = 1.0 / internal_Hz
    t_int = np.arange(n_out * step) * h
    s_int = s0 + speed.distance(t_int)
    r = wheel_inputs(rails, vehicle, s_int)
    wheel_x = s_int[:, None] - vehicle.wheel_delay_m[None, :]
    cv = coupled_vehicle(vehicle, track.nominal() if track is not None else None)
    P0 = static_wheel_load_N(vehicle)
    hertz = (*hertz_constants(vehicle.kH_N_per_m, P0), P0) if contact == "hertz" else None
    scale = track.stiffness_scale_at(wheel_x) if track is not None and track.sections else None
    p = vehicle.kH_N_per_m * r
    cv0 = cv
    if scale is not None:                                # start in equilibrium on the first sections
        K0 = cv.K.copy()
        t0 = cv.n_dof - scale.shape[1]
        K0[t0:, t0:] += np.diag((scale[0] - 1.0) * track.stiffness_N_per_m)
        cv0 = replace(cv, K=K0)
    x0 = quasi_static_state(cv0, p[0], (p[1] - p[0]) / h)
    y_int, delta = integrate(cv, r, h, x0, hertz=hertz, track_scale=scale, track=track)
    sensed = apply(sensor, y_int, internal_Hz, step, seed)
    t = np.arange(n_out) / fs_Hz
    force = (hertz[1] * np.maximum(hertz[0] + delta, 0) ** 1.5 if hertz is not None
             else P0 + vehicle.kH_N_per_m * delta)       # total wheel-rail force (linear: may pull)
    losses = contact_losses(force, wheel_x, t_int, vehicle.wheel_names)
    cfg = {"simulator": "field", "half_gauge_m": vehicle.half_gauge_m, "fs_Hz": fs_Hz, "internal_Hz": internal_Hz,
           "seed": seed,
           "start_chainage_m": s0, "v_start_mps": speed.v_start_mps, "v_end_mps": speed.v_end_mps,
           "duration_s": speed.duration_s, "vehicle": vehicle.name, "spectrum": rails.level,
           "band_m": list(rails.band_m), "contact": contact, "static_wheel_load_N": P0,
           "track": track.describe() if track is not None else None, "sensor": sensor.describe(),
           "sensitivity": sensed.sensitivity.tolist(), "bias_mps2": sensed.bias_mps2.tolist(),
           "wheel_force_min_over_P0": float(force.min() / P0), "wheel_force_max_over_P0": float(force.max() / P0),
           "loss_of_contact": [e.as_dict() for e in losses]}
    return SimResult(t, sensed.accel, sensed.clean, s0 + speed.distance(t), speed.speed(t), fs_Hz, rails,
                     vehicle.wheel_delay_m.copy(), vehicle.rail_of_wheel(), sensed.noise_sigma, cfg)
