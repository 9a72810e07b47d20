"""A track substructure as data: one track mass under each wheel, and its coupling to the vehicle.

The track under each wheel is a single-DOF substructure (the classic P2
model of the wheel–track system, Jenkins et al. 1974; Knothe & Grassie 1993,
Sec. 4): a mass m_t (the rail and sleeper mass that moves with the wheel) on
a spring k_t and a damper c_t to the ground (pad, ballast, subgrade in
series, lumped), read from a track YAML:

    under_each_wheel: {mass_kg, stiffness_N_per_m, damping_Ns_per_m}
    sections:                        # optional: stiffness along the line
      - {from_m, to_m, stiffness_scale}

The wheel no longer sits on a rigid rail: the vehicle's linearised Hertz
spring kH joins the wheel's contact point to the track mass, and the rail
roughness r enters at the contact. With z_t the track mass's (upward)
displacement and w = gᵀu the wheel contact point's, the contact compression is
δ = r + z_t − w and the contact force kH δ acts up on the wheel and down on the
track mass. In the coupled DOF vector q = [u; z_t] that is one element
ĝ_j = [g_j; −e_j]:

    K += kH ĝ ĝᵀ,   W^v_j = ĝ_j,   the input still p = kH r  (Eq. 11.2),

so the estimator's input, and the roughness r = p / kH it reports, keep their
meaning. ``coupled_vehicle`` returns a Vehicle with the extended M, C, K, W^v,
W^a (43 DOFs for the reference car), which ``statespace.continuous_model``
turns into A_c…D_c as before; a rigid track (``track=None``) is today's model.

Sections scale k_t where a wheel is inside [from_m, to_m) (a soft spot, a
stiffer bridge approach). They are the simulator's truth; the estimator
models the nominal (scale 1) track, whose stiffness and damping ``tune
--calibrate`` fits from the data.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..io.paths import config_path
from .vehicle import Vehicle
from ..io.yamlio import load_yaml_file

_TOP_KEYS = ({"under_each_wheel"}, {"name", "sections", "notes"})
_WHEEL_KEYS = ("mass_kg", "stiffness_N_per_m", "damping_Ns_per_m")
_SECTION_KEYS = ("from_m", "to_m", "stiffness_scale")


class TrackError(ValueError):
    """A track file that cannot be used; the message names the file and key."""


@dataclass(frozen=True)
class Section:
    """A stretch of line [from_m, to_m) whose track stiffness is scaled."""

    from_m: float
    to_m: float
    stiffness_scale: float


@dataclass(frozen=True)
class TrackModel:
    """The track under each wheel (SI) and its sections along the line."""

    mass_kg: float
    stiffness_N_per_m: float
    damping_Ns_per_m: float
    sections: tuple[Section, ...] = ()
    name: str = "track"
    source: str = "<track>"
    data: dict = field(default_factory=dict, compare=False, repr=False)

    def scaled(self, stiffness: float = 1.0, damping: float = 1.0) -> "TrackModel":
        """The same track with k_t and c_t scaled (a calibration or a model error)."""
        return replace(self, stiffness_N_per_m=self.stiffness_N_per_m * stiffness,
                       damping_Ns_per_m=self.damping_Ns_per_m * damping)

    def nominal(self) -> "TrackModel":
        """The track without its sections (what an LTI estimator models)."""
        return replace(self, sections=())

    def stiffness_scale_at(self, x_m: np.ndarray) -> np.ndarray:
        """k_t scale at chainages x (1 outside every section)."""
        x = np.asarray(x_m, dtype=float)
        out = np.ones_like(x)
        for s in self.sections:
            out[(x >= s.from_m) & (x < s.to_m)] = s.stiffness_scale
        return out

    def p2_frequency_Hz(self, unsprung_kg: float) -> float:
        """The P2 resonance √(k_t / (m_u + m_t)) / 2π of an unsprung mass m_u on this track."""
        return float(np.sqrt(self.stiffness_N_per_m / (unsprung_kg + self.mass_kg)) / (2 * np.pi))

    def p2_damping_ratio(self, unsprung_kg: float) -> float:
        """c_t / (2 √(k_t (m_u + m_t))): the P2 mode's damping ratio."""
        return float(self.damping_Ns_per_m / (2 * np.sqrt(self.stiffness_N_per_m * (unsprung_kg + self.mass_kg))))

    def describe(self) -> dict:
        return {"name": self.name, "source": self.source, "mass_kg": self.mass_kg,
                "stiffness_N_per_m": self.stiffness_N_per_m, "damping_Ns_per_m": self.damping_Ns_per_m,
                "sections": [vars(s) for s in self.sections]}


def _fail(source: str, where: str, what: str) -> None:
    raise TrackError(f"{source}: {where}: {what}")


def _keys(source: str, obj: Any, where: str, required: set[str], optional: set[str]) -> Mapping:
    if not isinstance(obj, Mapping):
        _fail(source, where, f"expected a mapping, got {type(obj).__name__}")
    missing = sorted(required - set(obj))
    if missing:
        _fail(source, where, f"missing key '{missing[0]}'")
    unknown = sorted(set(obj) - required - optional)
    if unknown:
        _fail(source, where, f"unknown key '{unknown[0]}'")
    return obj


def _positive(source: str, obj: Mapping, key: str, where: str) -> float:
    val = obj[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
        _fail(source, f"{where}.{key}", f"not a finite number: {val!r}")
    if val <= 0:
        _fail(source, f"{where}.{key}", f"must be positive, got {val}")
    return float(val)


def _finite(source: str, obj: Mapping, key: str, where: str) -> float:
    val = obj[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
        _fail(source, f"{where}.{key}", f"not a finite number: {val!r}")
    return float(val)


def build_track(data: Any, source: str = "<track>") -> TrackModel:
    """Validate track data (see the module docstring) into a TrackModel."""
    top = _keys(source, data, "top level", *_TOP_KEYS)
    w = _keys(source, top["under_each_wheel"], "under_each_wheel", set(_WHEEL_KEYS), set())
    values = {k: _positive(source, w, k, "under_each_wheel") for k in _WHEEL_KEYS}
    sections: list[Section] = []
    raw = top.get("sections") or []
    if not isinstance(raw, list):
        _fail(source, "sections", f"expected a list, got {type(raw).__name__}")
    for i, s in enumerate(raw):
        where = f"sections[{i}]"
        _keys(source, s, where, set(_SECTION_KEYS), set())
        lo, hi = _finite(source, s, "from_m", where), _finite(source, s, "to_m", where)
        if hi <= lo:
            _fail(source, f"{where}.to_m", f"must be greater than from_m ({lo}), got {hi}")
        sections.append(Section(lo, hi, _positive(source, s, "stiffness_scale", where)))
    order = sorted(range(len(sections)), key=lambda i: sections[i].from_m)
    for a, b in zip(order, order[1:]):
        if sections[b].from_m < sections[a].to_m:
            _fail(source, f"sections[{b}]", f"overlaps sections[{a}] ({sections[a].from_m:g}-{sections[a].to_m:g} m)")
    name = top.get("name", Path(source).stem)
    return TrackModel(values["mass_kg"], values["stiffness_N_per_m"], values["damping_Ns_per_m"],
                      tuple(sections[i] for i in order), str(name), source, copy.deepcopy(dict(top)))


def load_track(path: str | Path) -> TrackModel:
    """Read and validate a track YAML; a bare name (``track_ballasted``) is looked up in config/."""
    p = Path(path)
    if not p.exists() and p.parent == Path("."):
        try:
            p = config_path(p.with_suffix(".yaml").name)
        except FileNotFoundError:
            pass
    return build_track(load_yaml_file(p, "track file", TrackError), str(p))


def optional_track(path: str | Path | None) -> TrackModel | None:
    """``load_track`` for a CLI/node setting where empty or None means the rigid track."""
    return load_track(path) if path else None


def coupled_vehicle(vehicle: Vehicle, track: TrackModel | None) -> Vehicle:
    """The vehicle on ``track``: M, C, K, W^v, W^a over q = [u; z_t] (module docstring).

    ``track=None`` returns ``vehicle`` itself (the rigid track). The track's
    sections are not part of an LTI model: its nominal k_t is used.
    """
    if track is None:
        return vehicle
    n, m = vehicle.n_dof, vehicle.Wv.shape[1]
    e = np.eye(m)
    G = np.vstack([vehicle.Wv, -e])                         # ĝ_j = [g_j; −e_j], one column per wheel
    M = np.zeros((n + m, n + m))
    C = np.zeros_like(M)
    K = np.zeros_like(M)
    M[:n, :n], C[:n, :n], K[:n, :n] = vehicle.M, vehicle.C, vehicle.K
    M[n:, n:] = track.mass_kg * e
    C[n:, n:] = track.damping_Ns_per_m * e
    K[n:, n:] = track.stiffness_N_per_m * e
    # the vehicle's K holds kH g gᵀ (the wheel on a rigid rail); the rest of kH ĝ ĝᵀ:
    K[:n, n:] = -vehicle.kH_N_per_m * vehicle.Wv
    K[n:, :n] = K[:n, n:].T
    K[n:, n:] += vehicle.kH_N_per_m * e
    Wa = np.hstack([vehicle.Wa, np.zeros((vehicle.Wa.shape[0], m))])
    return replace(vehicle, name=f"{vehicle.name} on {track.name}", M=M, C=C, K=K, Wv=G, Wa=Wa,
                   track_dofs=[f"track_{w}" for w in vehicle.wheel_names])


DEFAULT_TRACK_FILE = "track_ballasted.yaml"


def default_track() -> TrackModel:
    """config/track_ballasted.yaml: the nominal ballasted track."""
    return load_track(config_path(DEFAULT_TRACK_FILE))
