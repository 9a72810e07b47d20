"""A simulated fleet: N runs over one line on different days, for the tests, the bench and the demo.

The line is one random rail pair (the German low spectrum, 8192 spectral lines
so that the profile does not repeat within 8 km) with isolated welds, and
three changes over the period:

- a weld that deepens linearly (``weld_mm`` from → to over the period);
- a 200 m segment whose background roughness grows by ``roughening`` (×1.2);
- a defect that is repaired (removed) at half the period.

Each run is a train (a vehicle perturbation: car, bogie masses and primary
stiffness within a few per cent), a constant speed, a seed and a noise
level; its odometry has an offset (±``offset_m``) and a scale error
(±``scale_error``) applied to the chainage and speed written in the bag
(odometry = s0 + offset + (1 + e)(s − s0)). Run 0 is the line's survey run:
exact odometry, the first date; its bag sorts first, so ``fleet`` takes it as
the line's chainage reference. ``fleet_truth.json`` beside the bags records
every run's date, train, speed, noise and odometry error, and the changes.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..model.vehicle import build_vehicle, load_vehicle_data, perturbed
from ..rail.roughness import Defect, Track
from ..sim.simulation import KMH, SimResult, SpeedProfile, simulate
from .run import DEFAULT_START_NS, write_run_bag

DAY_NS = 86_400 * 10 ** 9
TRUTH_FILE = "fleet_truth.json"


@dataclass(frozen=True)
class FleetSpec:
    line: str = "L1"
    length_m: float = 5000.0
    runs: int = 16
    days: float = 180.0                               # the period the runs spread over
    seed: int = 7
    noise_rel: tuple[float, float] = (0.01, 0.02)     # per-run noise drawn in this range
    speed_kmh: tuple[float, float] = (130.0, 160.0)   # per-run constant speed drawn in this range
    duration_s: float | None = None                   # default: the whole line
    offset_m: float = 5.0                             # odometry offset, ±
    scale_error: float = 0.005                        # odometry scale error, ±
    trains: int = 16                                  # distinct trains; runs take them in turn
    weld_mm: tuple[float, float] = (0.3, 0.9)         # the growing weld, start → end of the period
    roughening: float = 1.2                           # the worsening segment's roughness factor at the end
    repaired_mm: float = 0.8                          # the defect repaired at half the period
    static_welds: int = 6
    start_ns: int = DEFAULT_START_NS

    # where the changes are, as fractions of the line (snapped to the 200 m segments for the segment)
    @property
    def weld_at_m(self) -> float:
        return round(0.3 * self.length_m, 1) + 0.3

    @property
    def segment_m(self) -> tuple[float, float]:
        a = 200.0 * round(0.5 * self.length_m / 200.0)
        return a, a + 200.0

    @property
    def repaired_at_m(self) -> float:
        return round(0.75 * self.length_m, 1) + 0.7

    def static_weld_positions(self) -> list[float]:
        """Evenly spread, clear of the changes and of the first/last 60 m."""
        busy = [self.weld_at_m, self.repaired_at_m, *self.segment_m]
        xs = np.linspace(60.0, self.length_m - 60.0, 4 * self.static_welds + 2)[1:-1]
        out = [float(x) for x in xs if min(abs(x - b) for b in busy) > 40.0]
        return out[::max(1, len(out) // max(self.static_welds, 1))][:self.static_welds]


@dataclass
class LineTrack(Track):
    """A Track whose background roughness is scaled by ``gain`` over [seg_from_m, seg_to_m]
    (10 m cosine ramps at both ends)."""

    seg_from_m: float = 0.0
    seg_to_m: float = 0.0
    gain: float = 1.0

    def background(self, rail: str, x_m: np.ndarray) -> np.ndarray:
        base = super().background(rail, x_m)
        if self.gain == 1.0:
            return base
        x = np.asarray(x_m, dtype=float)
        ramp = 10.0
        w = np.clip(np.minimum(x - self.seg_from_m, self.seg_to_m - x) / ramp + 0.5, 0.0, 1.0)
        w = 0.5 - 0.5 * np.cos(np.pi * w)
        return base * (1.0 + (self.gain - 1.0) * w)


@dataclass
class RunPlan:
    index: int
    bag: str
    day: float
    start_ns: int
    train: str
    speed_kmh: float
    noise_rel: float
    seed: int
    offset_m: float
    scale_error: float
    start_chainage_m: float = 0.0
    extra: dict = field(default_factory=dict)


def weld_depth_mm(spec: FleetSpec, day: float) -> float:
    a, b = spec.weld_mm
    return a + (b - a) * float(np.clip(day / spec.days, 0.0, 1.0))


def line_track(spec: FleetSpec, day: float) -> LineTrack:
    """The line's two rails as they are on ``day`` (days since the first run)."""
    base = Track.random(spec.seed, "low", n=8192)
    f = float(np.clip(day / spec.days, 0.0, 1.0))
    defects = [Defect("weld", "left", spec.weld_at_m, weld_depth_mm(spec, day), 0.8)]
    if day < spec.days / 2:
        defects.append(Defect("weld", "right", spec.repaired_at_m, spec.repaired_mm, 1.0))
    rng = np.random.default_rng([spec.seed, 0x5EED])
    for x in spec.static_weld_positions():
        defects.append(Defect("weld", str(rng.choice(["left", "right"])), x, float(rng.uniform(0.3, 0.6)),
                              float(rng.uniform(0.6, 1.0))))
    a, b = spec.segment_m
    return LineTrack(base.left, base.right, defects, base.level, base.band_m, a, b,
                     1.0 + (spec.roughening - 1.0) * f)


def train_data(spec: FleetSpec, train: int) -> dict:
    """Vehicle data of train k: the reference car perturbed (train 0 is the nominal car)."""
    data, _ = load_vehicle_data(None)
    if train == 0:
        return data
    rng = np.random.default_rng([spec.seed, 0x7A1, train])
    return perturbed(data, mass_scale={"car": 1 + rng.uniform(-0.1, 0.1), "bogie": 1 + rng.uniform(-0.03, 0.03)},
                     stiffness_scale={"primary_z": 1 + rng.uniform(-0.05, 0.05)})


def plan(spec: FleetSpec) -> list[RunPlan]:
    """The runs: dates over the period (run 0 the survey at day 0), trains, speeds, noise, odometry."""
    rng = np.random.default_rng([spec.seed, 0xF1EE7])
    out = []
    for i in range(spec.runs):
        day = 0.0 if i == 0 else float(np.clip(spec.days * i / max(spec.runs - 1, 1) + rng.uniform(-2, 2),
                                               1.0, spec.days))
        survey = i == 0
        out.append(RunPlan(
            index=i, bag=f"run_{i:03d}", day=day, start_ns=spec.start_ns + int(round(day * DAY_NS)),
            train=f"T{(i % spec.trains):02d}", speed_kmh=float(rng.uniform(*spec.speed_kmh)),
            noise_rel=float(rng.uniform(*spec.noise_rel)), seed=spec.seed * 1000 + i,
            offset_m=0.0 if survey else float(rng.uniform(-spec.offset_m, spec.offset_m)),
            scale_error=0.0 if survey else float(rng.uniform(-spec.scale_error, spec.scale_error))))
    return out


def simulate_run(spec: FleetSpec, run: RunPlan) -> SimResult:
    """The run as the train saw it (true chainage and speed; the odometry error is applied on writing)."""
    veh = build_vehicle(train_data(spec, int(run.train[1:])), f"train {run.train}")
    s0 = float(veh.wheel_delay_m.max())
    v = run.speed_kmh * KMH
    dur = spec.duration_s if spec.duration_s is not None else (spec.length_m - s0) / v
    res = simulate(veh, line_track(spec, run.day), SpeedProfile.constant(v, dur), noise_rel=run.noise_rel,
                   seed=run.seed, start_chainage_m=s0)
    run.start_chainage_m = s0
    return res


def with_odometry_error(res: SimResult, offset_m: float, scale_error: float) -> SimResult:
    """The run with the odometry a wheel-diameter error and an offset would give:
    s_odom = s0 + offset + (1 + e)(s − s0), v_odom = (1 + e) v."""
    s0 = float(res.chainage_m[0])
    return replace(res, chainage_m=s0 + offset_m + (1 + scale_error) * (res.chainage_m - s0),
                   speed_mps=(1 + scale_error) * res.speed_mps, config=dict(res.config))


def write_fleet_run(spec: FleetSpec, run: RunPlan, out_dir: str) -> dict:
    """Simulate one run and write its bag (a Dask task of ``simulate-fleet``); returns its truth record."""
    res = simulate_run(spec, run)
    odo = with_odometry_error(res, run.offset_m, run.scale_error)
    odo.config["fleet"] = {"line": spec.line, "train": run.train, "run_index": run.index, "day": run.day}
    write_run_bag(odo, Path(out_dir) / run.bag, "block", block_len=50, start_ns=run.start_ns, overwrite=True)
    rec = asdict(run)
    rec["wheel_delay_mean_m"] = float(np.mean(res.wheel_delay_m))
    rec["duration_s"] = res.duration_s
    return rec


def simulate_fleet(spec: FleetSpec, out_dir: str | Path, client=None, progress=None) -> list[dict]:
    """Write the fleet's bags into ``out_dir`` (with Dask when a client is given) and fleet_truth.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = plan(spec)
    if client is None:
        recs = []
        for k, r in enumerate(runs):
            recs.append(write_fleet_run(spec, r, str(out)))
            if progress is not None:
                progress(k + 1, len(runs))
    else:
        from distributed import as_completed
        futs = client.map(write_fleet_run, [spec] * len(runs), runs, [str(out)] * len(runs), pure=False)
        done = {}
        for k, f in enumerate(as_completed(futs)):
            r = f.result()
            done[r["index"]] = r
            if progress is not None:
                progress(k + 1, len(runs))
        recs = [done[i] for i in range(len(runs))]
    truth = {"spec": {**asdict(spec), "weld_at_m": spec.weld_at_m, "segment_m": list(spec.segment_m),
                      "repaired_at_m": spec.repaired_at_m, "repaired_day": spec.days / 2,
                      "static_welds_m": spec.static_weld_positions()},
             "runs": recs}
    (out / TRUTH_FILE).write_text(json.dumps(truth, indent=2, sort_keys=True) + "\n")
    return recs


def true_chainage(x_odom_m: np.ndarray, run: dict) -> np.ndarray:
    """Where profile points at odometry chainage x really are (the inverse of the odometry error,
    with the wheels' mean delay: the fused profile of a rail blends its four wheels)."""
    s0, d = run["start_chainage_m"], run["wheel_delay_mean_m"]
    return s0 + (np.asarray(x_odom_m) + d - s0 - run["offset_m"]) / (1 + run["scale_error"]) - d
