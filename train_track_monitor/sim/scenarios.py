"""The public scenarios S0–S6 of evaluation.md and the field scenarios F1–F6, as presets.

All at fs = 1 kHz, the low-disturbance German spectrum over 1–120 m,
independent left and right rails, the reference vehicle, ≥ 10 s (≥ 400 m).

S0–S6 are made by the estimator's own structure (``simulation.simulate``:
FOH at 1 kHz, rigid track, ideal sensors). F1–F6 are made by the field
simulator (``field.simulate_field``: the full model at 16 kHz on a continuous
rail, sampled), each departing from the estimator's model in one more way;
``estimator_track`` / ``estimator_sensor`` say what the estimator is given
(also written to the bag's metadata as ``estimator_given``):

| F1 | continuous rail, 1 % noise | rigid |
| F2 | F1 + 4th-order Butterworth anti-alias at 0.4 fs, ±3 % sensitivity, 2 % noise | filter known |
| F3 | F1 on the ballasted track | that track |
| F4 | F1 on a track 40 % off the nominal (k ×1.4, c ×0.6) | the nominal track |
| F5 | F1 on the ballasted track with a soft spot and a stiff stretch | the nominal track |
| F6 | Hertz contact on the ballasted track, 10 welds, 200 km/h | that track |

F6 runs on the ballasted track: on a rigid track (``--track ""``) the
wheel's only spring is the undamped contact, so a 0.7 mm weld at 200 km/h
sets it bouncing (8× the static load, ~10 losses of contact per wheel),
which no real track does; the track mass and damping keep the same welds at
0.4–1.6× the static load. Deeper defects lose contact on either.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:                     # the presets are read by every node's parameters: keep them light
    from ..rail.roughness import Track
    from .simulation import SimResult, SpeedProfile

from .faults import ChannelFaults, OdometryFaults, Slide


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
    simulator: str = "model"                        # "model" (the estimator's structure) or "field"
    # the model simulator runs at fs × oversample and decimates (zero-phase), so that the rail is continuous
    # within a sample: at oversample 1 the rail is piecewise linear at fs, exactly the estimator's own FOH
    # assumption (an inverse crime that hides the hold's 9 % gain error at 1 kHz; README, issue 12)
    oversample: int = 8
    track: str = ""                                 # truth track YAML (config name or path); "" = rigid
    truth_track_scale: tuple[float, float] = (1.0, 1.0)   # (stiffness, damping) of the truth track
    contact: str = "linear"                         # "linear" or "hertz" (field simulator)
    sensor: dict = field(default_factory=dict)      # AccelerometerModel keys besides noise (field simulator)
    estimator_track: str = ""                       # the track YAML the estimator is given
    estimator_sensor: dict = field(default_factory=dict)  # estimator params-file keys of the sensor model

    odometry: OdometryFaults | None = None          # odometry error model (faults.py); None: exact
    channels: ChannelFaults | None = None           # accelerometer faults (faults.py)

    def estimator_given(self) -> dict:
        """What the estimator is told about this run (bag metadata ``estimator_given``)."""
        return {"track": self.estimator_track, "model": self.estimator_model, **self.estimator_sensor}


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

F2_SENSOR = {"lowpass_order": 4, "lowpass_Hz": 400.0, "sensitivity_error": 0.03}
_F = {"simulator": "field", "noise_rel": 0.01}
SCENARIOS.update({
    "F1": Scenario("F1", **_F, note="continuous rail (16 kHz truth, sampled)"),
    "F2": Scenario("F2", **{**_F, "noise_rel": 0.02}, sensor=F2_SENSOR,
                   estimator_sensor={"accel_lowpass_order": 4, "accel_lowpass_Hz": 400.0},
                   note="F1 + anti-alias 4th order at 0.4 fs, +-3 % sensitivity, 2 % noise"),
    "F3": Scenario("F3", **_F, track="track_ballasted", estimator_track="track_ballasted",
                   note="flexible ballasted track, the estimator given it"),
    "F4": Scenario("F4", **_F, track="track_ballasted", truth_track_scale=(1.4, 0.6),
                   estimator_track="track_ballasted", note="track 40 % off the estimator's nominal"),
    "F5": Scenario("F5", **_F, track="track_ballasted_sections", estimator_track="track_ballasted",
                   note="track stiffness x0.6 at 120-170 m, x1.5 at 260-330 m"),
    "F6": Scenario("F6", **_F, speed_kmh=(200.0, 200.0), welds=10, contact="hertz", track="track_ballasted",
                   estimator_track="track_ballasted",
                   note="Hertz contact on the ballasted track, 10 welds, 200 km/h, losses of contact listed"),
})

# issue 13: odometry and sensors that are not to be trusted (faults.py); 20 s, 1 % noise, 10 welds
T2_SLIDES = (Slide(6.0, 0.8, 0.15), Slide(13.0, 0.6, 0.12))
SCENARIOS.update({
    "T1": Scenario("T1", noise_rel=0.01, welds=10, duration_s=20.0, odometry=OdometryFaults(0.01, fix_every_m=500.0),
                   note="odometry 1 % fast, a fix every 500 m"),
    "T2": Scenario("T2", speed_kmh=(160.0, 80.0), noise_rel=0.01, welds=10, duration_s=20.0,
                   odometry=OdometryFaults(-0.007, T2_SLIDES, fix_every_m=500.0),
                   note="braking 160-80 km/h, odometry 0.7 % slow, two slides"),
    "T3": Scenario("T3", noise_rel=0.01, welds=10, duration_s=20.0, channels=ChannelFaults(gain={2: 0.92}),
                   note="w2_left 8 % low"),
    "T4": Scenario("T4", noise_rel=0.01, welds=10, duration_s=20.0, channels=ChannelFaults(drift={5: 0.2}),
                   note="w3_right gain drifts +20 % over the run"),
})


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
                      vehicle_path: str | None = None, fs_Hz: float = 1000.0, oversample: int | None = None,
                      noise_rel: float | None = None, noise_sigma: float | None = None,
                      welds: int | None = None, defects: list[dict] | None = None,
                      spectrum: str = "low", speed_kmh: tuple[float, float] | None = None,
                      internal_Hz: float | None = None,
                      odometry: OdometryFaults | None = None, channels: ChannelFaults | None = None
                      ) -> SimResult:
    """The simulation behind ``simulate`` (and the tests and benchmarks)."""
    from .simulation import simulate
    truth_vehicle, track, speed, s0 = scenario_setup(scn, seed, duration_s, vehicle_path, welds, defects,
                                                     spectrum, speed_kmh)
    from .faults import apply_faults
    if scn.simulator == "field":
        from .field import INTERNAL_HZ
        res = _simulate_field_scenario(scn, truth_vehicle, track, speed, s0, seed, fs_Hz,
                                       scn.noise_rel if noise_rel is None else noise_rel, noise_sigma,
                                       INTERNAL_HZ if internal_Hz is None else internal_Hz)
    else:
        res = simulate(truth_vehicle, track, speed, fs_Hz=fs_Hz,
                       oversample=scn.oversample if oversample is None else oversample,
                       noise_rel=scn.noise_rel if noise_rel is None else noise_rel,
                       noise_sigma_mps2=noise_sigma, seed=seed, start_chainage_m=s0)
        res.config.update({"scenario": scn.name, "estimator_model": scn.estimator_model,
                           "truth_perturbation": scn.truth_perturbation})
    return apply_faults(res, odometry if odometry is not None else scn.odometry,      # sim/faults.py (issue 13)
                        channels if channels is not None else scn.channels, seed)


def _simulate_field_scenario(scn: Scenario, vehicle, rails: Track, speed: SpeedProfile, s0: float, seed: int,
                             fs_Hz: float, noise_rel: float, noise_sigma: float | None,
                             internal_Hz: float) -> SimResult:
    """A field scenario (or a custom field run): the truth track, contact and sensor of ``scn``."""
    from ..model.track import load_track
    from .field import simulate_field
    from .sensor_model import AccelerometerModel
    track = load_track(scn.track).scaled(*scn.truth_track_scale) if scn.track else None
    sensor = AccelerometerModel(**scn.sensor, noise_rel=noise_rel, noise_sigma_mps2=noise_sigma)
    res = simulate_field(vehicle, rails, speed, fs_Hz, track=track, contact=scn.contact, sensor=sensor,
                         internal_Hz=internal_Hz, seed=seed, start_chainage_m=s0)
    res.config.update({"scenario": scn.name, "estimator_model": scn.estimator_model, "noise_rel": noise_rel,
                       "noise_sigma_mps2": noise_sigma, "truth_perturbation": scn.truth_perturbation,
                       "truth_track_scale": list(scn.truth_track_scale), "estimator_given": scn.estimator_given()})
    return res
