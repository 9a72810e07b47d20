"""Model calibration from the data: the wheelset lateral mode, the estimator's most sensitive parameter.

The reference car's wheelset lateral modes (≈ 22.2 Hz) are undamped in the
rigid-track model and the vertical axle-box channels see them through roll,
so the inverse model is very sensitive to their frequency: a wheelset 10 %
heavier than the model (scenario S6) shifts them by 5 % and costs the short
band (1–3 m at 150 km/h) 0.03 of correlation; a 5 % error still costs 0.015.
The filter's innovations do not reveal it (the input absorbs any misfit:
eight inputs for eight outputs), but the spectrum does: roughness excites
the undamped modes, so the roll combinations a_left − a_right of the four
wheelsets show a sharp peak at the vehicle's true lateral-mode frequency.

``lateral_mode_Hz`` finds that peak (Welch, 16 s segments, within ±8 % of the
model's frequency) and ``wheelset_mass_scale`` turns the ratio into the
wheelset mass scale that puts the model's mode there (f ∝ m^−½), applied
beyond a 1 % dead band. It needs ≥ 8 s of data (16 s for full resolution);
``tune --calibrate`` writes the scale to the params file. On S6 (truth
×1.10) it finds 1.099–1.103 over three seeds and lifts the short band from
0.968 to 0.998; on nominal runs it finds 1.000–1.002 and leaves the model.
"""
from __future__ import annotations

import numpy as np
from scipy import linalg, signal

from ..model.modal import real_modal_form
from ..model.statespace import continuous_model, freqresp
from ..model.track import TrackModel
from ..model.vehicle import Vehicle


def model_lateral_mode_Hz(vehicle: Vehicle) -> float:
    """Where the model's roll channels peak: the wheelset lateral mode the data will show.

    The frequency response of a_left − a_right per wheelset to all contact
    forces (``freqresp``), on a 0.002 Hz grid around the wheelset lateral
    modes, summed over wheelsets and inputs; its maximum.
    """
    ss = continuous_model(vehicle)
    mm = real_modal_form(ss, vehicle)
    f = [g.frequency_Hz for g in mm.groups
         if g.dominant_motion == "lateral" and g.dominant_body.startswith("ws") and g.kind == "pair"]
    if not f:
        raise ValueError(f"{vehicle.name}: no wheelset lateral mode to calibrate")
    grid = np.arange(min(f) - 0.3, max(f) + 0.3, 0.002)
    H = freqresp(ss, grid)
    roll = H[:, 0::2, :] - H[:, 1::2, :]
    return float(grid[int(np.argmax(np.sum(np.abs(roll) ** 2, axis=(1, 2))))])


def lateral_mode_Hz(accel: np.ndarray, fs_Hz: float, f_model_Hz: float, span: float = 0.08
                    ) -> tuple[float, float]:
    """(peak frequency Hz, peak / median PSD) of the wheelsets' roll channels near f_model."""
    n = accel.shape[0]
    nper = int(min(2 ** 14, 2 ** np.floor(np.log2(n))))
    if n < 8 * fs_Hz:
        raise ValueError(f"{n / fs_Hz:.1f} s of data: the lateral-mode calibration needs at least 8 s")
    good = np.all(np.isfinite(accel), axis=1)
    a = accel[good]
    roll = a[:, 0::2] - a[:, 1::2]
    # zero-padded 8x: the peak of a narrow line is then found to a small fraction of a bin
    f, p = signal.welch(roll, fs=fs_Hz, nperseg=nper, nfft=8 * nper, axis=0)
    p = p.mean(axis=1)
    sel = (f >= f_model_Hz * (1 - span)) & (f <= f_model_Hz * (1 + span))
    if sel.sum() < 5:
        raise ValueError("too short a record to resolve the lateral mode")
    k = int(np.argmax(p[sel]))
    i = np.flatnonzero(sel)[k]
    # sub-bin peak: a parabola through log PSD
    if 0 < i < f.size - 1:
        y0, y1, y2 = np.log(p[i - 1:i + 2])
        den = y0 - 2 * y1 + y2
        shift = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    else:
        shift = 0.0
    return float(f[i] + shift * (f[1] - f[0])), float(p[i] / np.median(p[sel]))


def wheelset_mass_scale(vehicle: Vehicle, accel: np.ndarray, fs_Hz: float, deadband: float = 0.01) -> dict:
    """The wheelset mass scale that moves the model's lateral mode onto the measured one.

    The peak is found to about 0.03 Hz (0.3 % of mass), and the short band is
    so sensitive that even that error costs it (a 0.2 % error: short-band
    correlation 0.996 instead of 0.99999 on S2); so the scale is applied only
    when it differs from 1 by more than ``deadband`` (1 %), and
    ``fitted_scale`` says what was found either way.
    """
    f_model = model_lateral_mode_Hz(vehicle)
    f_meas, prominence = lateral_mode_Hz(accel, fs_Hz, f_model)
    fitted = (f_model / f_meas) ** 2
    return {"wheelset_mass_scale": fitted if abs(fitted - 1) > deadband else 1.0, "fitted_scale": fitted,
            "lateral_mode_model_Hz": f_model, "lateral_mode_measured_Hz": f_meas, "peak_prominence": prominence}


# ------------------------------------------------------------------ the track
TRACK_BAND_HZ = (2.0, 40.0)
TRACK_SCALE_BOUNDS = (0.3, 3.0)


def rail_subspace(vehicle: Vehicle, track: TrackModel, f_Hz: np.ndarray, speed_mps: float) -> np.ndarray:
    """G(f) (nf, 8, 2): the axle-box response to the left and the right rail profile.

    The four wheels of a rail run over the same profile, wheel j delayed by
    τ_j = d_j / v, so Y(f) = H(f) P(f) = G(f) R(f) with
    G[:, rail] = Σ_{j on rail} H[:, j](f) e^{−jωτ_j}: eight channels driven by two signals.
    """
    ss = continuous_model(vehicle, track)
    lam, V = linalg.eig(ss.A)                          # H = C V (jω − Λ)⁻¹ V⁻¹ B + D: one eig for all f
    CV, ViB = ss.C @ V, linalg.solve(V, ss.B)
    H = np.einsum("in,fn,nj->fij", CV, 1.0 / (2j * np.pi * f_Hz[:, None] - lam[None, :]), ViB) + ss.D[None]
    ph = np.exp(-2j * np.pi * f_Hz[:, None] * vehicle.wheel_delay_m[None, :] / speed_mps)
    rails = np.array(vehicle.rail_of_wheel())
    return np.stack([np.einsum("fij,fj->fi", H[:, :, rails == r], ph[:, rails == r]) for r in ("left", "right")],
                    axis=2)


def _cross_spectra(accel: np.ndarray, fs_Hz: float, smooth_Hz: float, band_Hz: tuple[float, float],
                   max_bins: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """(f, S_yy (nf, 8, 8)): the cross-spectral matrix of the channels in the band.

    One FFT of the whole (tapered) record, each bin on its own (``smooth_Hz``
    = 0: no averaging of adjacent bins, whose delay phases e^{−jωτ} differ):
    unlike Welch segments, the record is long against the wheels' delays (up
    to 0.5 s), so the delayed copies stay coherent. A single bin's matrix is
    rank one, y yᴴ: the residual asks whether y lies in span G.
    """
    a = accel[np.all(np.isfinite(accel), axis=1)]
    a = (a - a.mean(axis=0)) * signal.windows.tukey(a.shape[0], 0.1)[:, None]
    X = np.fft.rfft(a, axis=0)                                                        # (nf, 8)
    f = np.fft.rfftfreq(a.shape[0], 1 / fs_Hz)
    width = max(1, int(round(smooth_Hz / (f[1] - f[0]))))
    sel = np.flatnonzero((f >= band_Hz[0]) & (f <= band_Hz[1]))
    sel = sel[: sel.size // width * width]
    if width == 1 and sel.size > max_bins:              # independent bins: a subset is as good, and faster
        sel = sel[np.linspace(0, sel.size - 1, max_bins).round().astype(int)]
    P = np.einsum("fi,fj->fij", X[sel], np.conj(X[sel]))
    return f[sel].reshape(-1, width).mean(axis=1), P.reshape(-1, width, 8, 8).mean(axis=1)


def subspace_residual(G: np.ndarray, S: np.ndarray) -> float:
    """Σ_f tr((I − P_G) S) / Σ_f tr S: the share of the data's power that two rails cannot explain."""
    q, _ = np.linalg.qr(G)
    explained = np.einsum("fia,fij,fja->f", np.conj(q), S, q).real
    total = np.trace(S, axis1=1, axis2=2).real
    return float(1.0 - explained.sum() / total.sum())


def track_scales(vehicle: Vehicle, track: TrackModel, accel: np.ndarray, fs_Hz: float, speed_mps: float,
                 band_Hz: tuple[float, float] = TRACK_BAND_HZ, smooth_Hz: float = 0.0) -> dict:
    """Fit the track's stiffness and damping scales to the data (``tune --calibrate --track``).

    What the data can tell. Eight accelerations, but only two rail profiles
    behind them: each rail's four wheels see the same profile at known delays
    (``rail_subspace``). So at each frequency the data's cross-spectral matrix
    S_yy (8×8) must lie in the two-dimensional column space of G(f; k_t, c_t);
    a wrong track tilts that space (the P2 bounce and roll modes, the bogie
    pitch that links a bogie's two wheelsets, shift differently), and the
    share of S_yy outside it grows. ``track_scales`` minimises that share
    over (k_t, c_t) scales in [0.3, 3]: a grid in log scale, then Nelder–Mead.
    No assumption on the rail's spectrum is needed.

    What it cannot tell. A change common to every wheel's transfer function
    (the same gain at a frequency on all channels) is indistinguishable from
    the rail's own spectrum: the subspace sees only the *differences* between
    the wheels' responses. The stiffness is identified (F4, true ×1.4, three
    seeds, 1 % noise: 1.31–1.39 from 10 s, 1.40–1.49 from 20 s, 1.42–1.44
    from 40 s); the damping much less (true 0.6: 0.55–1.42 from 10 s,
    0.59–0.98 from 40 s), and a damping error matters less for the estimate.
    It needs a run at near-constant speed (the delays τ_j = d_j / v are taken
    as fixed; ±2 %), roughness with content over the band (2–40 Hz: 1–20 m
    at 150 km/h) and ≥ 10 s of data (20–40 s for a few per cent); per-channel
    sensitivity errors bias it (they tilt the subspace as well). It fits one
    (k, c) for the whole run: sections of different stiffness give their mean.
    """
    from scipy import optimize
    n = accel.shape[0]
    if n < 10 * fs_Hz:
        raise ValueError(f"{n / fs_Hz:.1f} s of data: the track calibration needs at least 10 s")
    f, S = _cross_spectra(accel, fs_Hz, smooth_Hz, band_Hz)

    def cost(logs: np.ndarray) -> float:
        ks, cs = np.exp(np.clip(logs, *np.log(TRACK_SCALE_BOUNDS)))
        return subspace_residual(rail_subspace(vehicle, track.scaled(ks, cs), f, speed_mps), S)

    grid = np.log(np.geomspace(*TRACK_SCALE_BOUNDS, 9))
    best = min(((cost(np.array([a, b])), a, b) for a in grid for b in grid[::2]), key=lambda t: t[0])
    res = optimize.minimize(cost, np.array(best[1:]), method="Nelder-Mead",
                            options={"xatol": 5e-3, "fatol": 1e-7, "maxiter": 80})
    ks, cs = np.exp(np.clip(res.x, *np.log(TRACK_SCALE_BOUNDS)))
    return {"track_stiffness_scale": float(ks), "track_damping_scale": float(cs), "residual": float(res.fun),
            "residual_nominal": cost(np.zeros(2)), "band_Hz": list(band_Hz), "seconds": n / fs_Hz,
            "speed_mps": float(speed_mps)}
