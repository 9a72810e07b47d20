"""The public scenarios S0–S6 of evaluation.md, as presets.

All at fs = 1 kHz, the low-disturbance German spectrum over 1–120 m,
independent left and right rails, the reference vehicle, ≥ 10 s (≥ 400 m).
"""
from __future__ import annotations

from dataclasses import dataclass, field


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
