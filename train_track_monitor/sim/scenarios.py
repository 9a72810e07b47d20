"""The public scenarios S0–S6 of evaluation.md, as presets.

All at fs = 1 kHz, the low-disturbance German spectrum over 1–120 m,
independent left and right rails, the reference vehicle, ≥ 10 s (≥ 400 m).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:                     # the presets are read by every node's parameters: keep them light
    from .simulation import SimResult


@dataclass(frozen=True)
class Scenario:
    name: str
    speed_kmh: tuple[float, float] = (150.0, 150.0)   # start, end (a ramp if they differ)
    noise_rel: float = 0.0
    welds: int = 0
    estimator_model: str = "reduced"                # "full" (35 DOF) or "reduced" (16 modes)
    truth_perturbation: dict = field(default_factory=dict)
    duration_s: float = 10.0
    note: str = ""


S6_PERTURBATION = {"mass_scale": {"car": 1.2, "ws": 1.1}, "stiffness_scale": {"primary_z": 0.9}, "kH_scale": 0.8}

SCENARIOS: dict[str, Scenario] = {
    "S0": Scenario("S0", estimator_model="full", note="paper, Figs. 11.2-11.3"),
    "S1": Scenario("S1", note="paper, Figs. 11.4-11.5"),
    "S2": Scenario("S2", noise_rel=0.01),
    "S3": Scenario("S3", noise_rel=0.02),
    "S4": Scenario("S4", speed_kmh=(120.0, 180.0), noise_rel=0.01, note="speed from odom"),
    "S5": Scenario("S5", noise_rel=0.01, welds=10, note="10 welds, a = 0.2-0.8 mm, lambda = 0.5-1.2 m"),
    "S6": Scenario("S6", noise_rel=0.01, truth_perturbation=S6_PERTURBATION, note="model error"),
}


EDGE_M = 55.0  # random defects stay clear of the 50 m the scoring drops at each end


def scenario_setup(scn: Scenario, seed: int = 1, duration_s: float | None = None,
                   vehicle_path: str | None = None, welds: int | None = None, defects: list[dict] | None = None,
                   spectrum: str = "low", speed_kmh: tuple[float, float] | None = None):
    """(truth vehicle, track with defects, speed profile, start chainage) of a scenario run."""
    import numpy as np

    from ..model.vehicle import build_vehicle, load_vehicle_data, perturbed
    from ..rail.roughness import Defect, Track, random_welds
    from .simulation import KMH, SpeedProfile
    data, src = load_vehicle_data(vehicle_path)
    truth_vehicle = build_vehicle(perturbed(data, **scn.truth_perturbation) if scn.truth_perturbation else data, src)
    duration = duration_s if duration_s is not None else scn.duration_s
    v0, v1 = speed_kmh if speed_kmh is not None else scn.speed_kmh
    speed = SpeedProfile(v0 * KMH, v1 * KMH, duration)
    s0 = float(truth_vehicle.wheel_delay_m.max())
    lo, hi = s0 - float(truth_vehicle.wheel_delay_m.max()), s0 + float(speed.distance(duration))
    track = Track.random(seed, spectrum)
    n_welds = scn.welds if welds is None else welds
    if n_welds:
        rng = np.random.default_rng([seed, 0xDEF])
        track.defects.extend(random_welds(rng, n_welds, (lo + EDGE_M, hi - EDGE_M)))
    for d in defects or []:
        if not lo <= d["chainage_m"] <= hi:
            raise ValueError(f"defect at {d['chainage_m']} m is outside the run ({lo:.1f}-{hi:.1f} m)")
        track.defects.append(Defect(wheel_radius_m=truth_vehicle.wheel_radius_m, **d))
    return truth_vehicle, track, speed, s0


def simulate_scenario(scn: Scenario, seed: int = 1, duration_s: float | None = None,
                      vehicle_path: str | None = None, fs_Hz: float = 1000.0, oversample: int = 1,
                      noise_rel: float | None = None, noise_sigma: float | None = None,
                      welds: int | None = None, defects: list[dict] | None = None,
                      spectrum: str = "low", speed_kmh: tuple[float, float] | None = None) -> SimResult:
    """The simulation behind ``simulate`` (and the tests and benchmarks)."""
    from .simulation import simulate
    truth_vehicle, track, speed, s0 = scenario_setup(scn, seed, duration_s, vehicle_path, welds, defects,
                                                     spectrum, speed_kmh)
    res = simulate(truth_vehicle, track, speed, fs_Hz=fs_Hz, oversample=oversample,
                   noise_rel=scn.noise_rel if noise_rel is None else noise_rel,
                   noise_sigma_mps2=noise_sigma, seed=seed, start_chainage_m=s0)
    res.config.update({"scenario": scn.name, "estimator_model": scn.estimator_model,
                       "truth_perturbation": scn.truth_perturbation})
    return res
