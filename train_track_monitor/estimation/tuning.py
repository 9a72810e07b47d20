"""L-curve tuning of Q^v, the random-walk input noise of the DKF (the chapter's choice).

For each Q^v of a log-spaced sweep the steady-state DKF runs over the same
accelerations Y (N×8, m/s²), and two norms are taken:

    ρ(Q^v) = ‖y_k − C ξ_k − D p_k‖   residual of the posterior fit (m/s², RMS over k and channels)
    η(Q^v) = ‖p_k‖                    input norm (N, RMS), after a zero-phase high-pass at
                                      ``highpass_Hz`` (the drift below it is not the input's size)

A small Q^v trusts the model (a big residual, a smooth small input); a big
Q^v fits the data (a small residual, a rough input). On log–log axes the
curve (log ρ, log η) is an L; the chosen Q^v is its corner, the point of
maximum curvature κ = (ρ′η″ − ρ″η′) / (ρ′² + η′²)^{3/2} with derivatives
taken along log Q^v (``numpy.gradient`` on the sweep). Curvature depends on
the axes' scales, so both log axes are first normalised to [0, 1] over the
sweep; points whose residual has reached the round-off floor (ρ < 10 ρ_min:
with eight inputs and eight outputs a large Q^v fits the data exactly) are
left out, since their ρ is numerical noise.

A second rule, ``plateau``, takes the smallest Q^v whose input norm is
within 0.1 % of the largest: the input is then fully identified. On the
simulated scenarios the corner (≈ 2e6 N²) is 2–3 decades below the Q^v that
scores best, and accuracy does not fall with larger Q^v (D is square and
well conditioned, so D⁻¹ε stays small); the plateau rule lands near 1e8.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import signal

from ..model.statespace import DiscreteModel, simulate_discrete
from .dkf import DKFParams, SteadyStateDKF


@dataclass
class LCurve:
    Qv: np.ndarray            # the sweep, N²
    residual: np.ndarray      # ρ, m/s²
    input_norm: np.ndarray    # η, N
    curvature: np.ndarray     # κ along log Q^v
    best: int                 # index of the chosen point
    rule: str = "corner"

    @property
    def Qv_best(self) -> float:
        return float(self.Qv[self.best])

    def as_dict(self) -> dict:
        return {"Qv": self.Qv.tolist(), "residual_mps2": self.residual.tolist(),
                "input_norm_N": self.input_norm.tolist(), "curvature": self.curvature.tolist(),
                "Qv_best": self.Qv_best, "rule": self.rule}


def dkf_norms(model: DiscreteModel, params: DKFParams, Y: np.ndarray, highpass_Hz: float = 0.5
              ) -> tuple[float, float]:
    """(ρ, η) of one DKF run over Y; NaN rows are left out of both norms."""
    f = SteadyStateDKF(model, params)
    good = np.all(np.isfinite(Y), axis=1)
    Yg = np.where(good[:, None], Y, 0.0)
    # the full filter state z_k = [ξ_k; p_k] after each update (the LTI map of SteadyStateDKF)
    z, _ = simulate_discrete(f.F, f.G, f.F, f.G, Yg, np.zeros(f.F.shape[0]))
    xi, p = z[:, :f.n], z[:, f.n:]
    res = Y - xi @ model.C.T - p @ model.D.T
    sos = signal.butter(2, highpass_Hz, btype="highpass", fs=1.0 / model.dt, output="sos")
    p_hp = signal.sosfiltfilt(sos, p, axis=0)
    return float(np.sqrt(np.mean(res[good] ** 2))), float(np.sqrt(np.mean(p_hp[good] ** 2)))


def l_curve(model: DiscreteModel, Y: np.ndarray, params: DKFParams | None = None,
            Qv: np.ndarray | None = None, highpass_Hz: float = 0.5, rule: str = "corner",
            progress=None) -> LCurve:
    """Sweep Q^v (default 1e4…1e14 N², 3 per decade) and pick the corner (or the plateau)."""
    if rule not in ("corner", "plateau"):
        raise ValueError(f"unknown L-curve rule {rule!r} (corner or plateau)")
    base = params or DKFParams()
    sweep = np.asarray(Qv if Qv is not None else np.logspace(4, 14, 31), dtype=float)
    if sweep.size < 5 or np.any(sweep <= 0) or np.any(np.diff(sweep) <= 0):
        raise ValueError("the Q^v sweep needs at least 5 increasing positive values")
    rho, eta = np.empty(sweep.size), np.empty(sweep.size)
    for i, q in enumerate(sweep):
        rho[i], eta[i] = dkf_norms(model, replace(base, Qv=float(q)), Y, highpass_Hz)
        if progress is not None:
            progress(i + 1, sweep.size)
    valid = rho >= 10 * rho.min()
    if valid.sum() < 5:
        raise ValueError("the residual is at its floor over the whole sweep: start the sweep at a smaller Q^v")
    a, b = np.log10(rho), np.log10(eta)
    a = (a - a[valid].min()) / max(np.ptp(a[valid]), 1e-300)
    b = (b - b[valid].min()) / max(np.ptp(b[valid]), 1e-300)
    kappa = np.where(valid, curvature(np.log10(sweep), a, b), np.nan)
    interior = np.flatnonzero(valid)[1:-1]        # the end points have one-sided derivatives
    if rule == "corner":
        best = int(interior[np.nanargmax(kappa[interior])])
    else:
        best = int(np.flatnonzero(eta >= (1 - 1e-3) * eta.max())[0])
    return LCurve(sweep, rho, eta, kappa, best, rule)


def curvature(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed curvature of the plane curve (a(t), b(t)); positive where it turns like an L's corner."""
    a1, b1 = np.gradient(a, t), np.gradient(b, t)
    a2, b2 = np.gradient(a1, t), np.gradient(b1, t)
    return (a1 * b2 - a2 * b1) / np.maximum((a1 ** 2 + b1 ** 2) ** 1.5, 1e-300)


def l_curve_figure(lc: LCurve):
    """The L-curve on log–log axes with the corner marked; a point's Q^v label is kept
    only where it collides with no label already placed (the points crowd at the corner)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.8), dpi=120)
    ax.loglog(lc.residual, lc.input_norm, "o-", ms=3, lw=1, label="$Q^v$ sweep (labels: $Q^v$, N²)")
    ax.loglog(lc.residual[lc.best], lc.input_norm[lc.best], "r*", ms=14,
              label=f"{lc.rule}: $Q^v$ = {lc.Qv_best:.3g} N²")
    ax.set_xlabel("residual norm ‖y − Cξ − Dp‖ (m/s², RMS)")
    ax.set_ylabel("input norm ‖p‖ (N, RMS, high-passed)")
    ax.set_title("L-curve of the DKF input noise $Q^v$")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    renderer = fig.canvas.get_renderer()
    placed = []
    for i in [lc.best] + [k for k in range(lc.Qv.size) if k != lc.best]:
        a = ax.annotate(f"{lc.Qv[i]:.0e}", (lc.residual[i], lc.input_norm[i]), fontsize=7,
                        textcoords="offset points", xytext=(5, 5), gid="qv-label")
        box = a.get_window_extent(renderer)
        if any(box.overlaps(b) for b in placed):
            a.remove()
        else:
            placed.append(box)
    return fig


def plot_l_curve(lc: LCurve, path) -> None:
    """The L-curve (``l_curve_figure``) as a PNG."""
    import matplotlib.pyplot as plt
    fig = l_curve_figure(lc)
    fig.savefig(path)
    plt.close(fig)
