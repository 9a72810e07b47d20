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
from scipy import signal

from ..model.modal import real_modal_form
from ..model.statespace import continuous_model, freqresp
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
