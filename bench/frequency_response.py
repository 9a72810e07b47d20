"""Benchmark: the discrete model's frequency response against the continuous one (issue 12).

    python bench/frequency_response.py [--fs 1000] [--modes 16]

For the model the DKF uses (the reduced model, discretised at fs) and for the
chapter's FOH, the relative error ‖H_d(e^{jωT}) − H(jω)‖_F / ‖H(jω)‖_F against
the continuous reduced model (and the full 35-DOF one), and the gain
‖H_d‖/‖H‖ − 1, at 0.5–100 Hz; then the steady DKF's spectral radius.
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy import linalg

from train_track_monitor.estimation.dkf import DKFParams, SteadyStateDKF
from train_track_monitor.model.modal import reduced_model
from train_track_monitor.model.statespace import continuous_model, discrete_freqresp, discretise, freqresp
from train_track_monitor.model.vehicle import load_vehicle

F_HZ = np.array([0.5, 1, 2, 4, 7, 10, 14, 20, 30, 40, 50, 70, 100])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fs", type=float, default=1000.0)
    ap.add_argument("--modes", type=int, default=16)
    args = ap.parse_args()
    veh = load_vehicle()
    full = continuous_model(veh)
    red = reduced_model(veh, full, args.modes)[0]
    H, Hf = freqresp(red, F_HZ), freqresp(full, F_HZ)

    def nrm(x):
        return np.linalg.norm(x, axis=(1, 2))

    print(f"fs = {args.fs:g} Hz, {args.modes} modes; relative error in % at f (Hz)")
    print(f"{'model':<22}{'against':<9}" + "".join(f"{f:>7g}" for f in F_HZ) + f"{'max':>8}")
    for name, method, degree in (("foh", "foh", 1), ("lagrange 3", "lagrange", 3), ("lagrange 4", "lagrange", 4),
                                 ("lagrange 5 (default)", "lagrange", 5)):
        d = discretise(red, 1.0 / args.fs, method, degree)
        Hd = discrete_freqresp(d, F_HZ)
        for against, ref in (("reduced", H), ("full", Hf)):
            e = 100 * nrm(Hd - ref) / nrm(ref)
            print(f"{name:<22}{against:<9}" + "".join(f"{v:7.3f}" for v in e) + f"{e.max():8.3f}")
        g = 100 * (nrm(Hd) / nrm(H) - 1)
        print(f"{'':<22}{'gain %':<9}" + "".join(f"{v:7.3f}" for v in g))
        rho = np.abs(linalg.eigvals(SteadyStateDKF(d, DKFParams()).F)).max()
        print(f"{'':<22}DKF spectral radius 1 + {rho - 1:.1e}, states {d.n_states}")


if __name__ == "__main__":
    main()
