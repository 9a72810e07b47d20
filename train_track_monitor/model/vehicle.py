"""A vehicle as data: bodies, points and spring-dampers → M, C, K, W^v, W^a.

The multibody model of ``docs/vehicle.md``: rigid bodies with five
DOFs each (lateral ``y``, vertical ``z``, roll ``phi``, pitch ``theta``, yaw
``psi``), small rotations, linear spring-dampers between body points, and a
rigid track under linearised Hertz contact springs. A point at offset r from
a body's centre of mass moves by u + ω × r with u = (0, y, z) and
ω = (phi, theta, psi); its displacement along the unit direction d is g·q with

    g = [d_y, d_z, (r×d)_x, (r×d)_y, (r×d)_z]            (one body's 5 DOFs)

and a spring-damper (k, c) between two points contributes k gᵀg and c gᵀg to
K and C, so M, C, K are symmetric by construction.

The equations of motion (Eq. 11.1–11.2) are

    M ü + C u̇ + K u = W^v p,      p = kH r,

with p one contact force per wheel, and the measured axle-box accelerations
are y = W^a ü. All quantities SI (kg, kg m², N/m, N s/m, m).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from ..io.paths import config_path
from ..io.yamlio import load_yaml_file

DOFS_PER_BODY = 5
DOF_NAMES = ("y", "z", "phi", "theta", "psi")
MOTION_NAMES = ("lateral", "bounce", "roll", "pitch", "yaw")
_DIRECTIONS = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}

DEFAULT_VEHICLE_FILE = "vehicle_ice3.yaml"


class VehicleError(ValueError):
    """A vehicle file that cannot be used; the message names the file and key."""


@dataclass(frozen=True)
class Element:
    """One linear spring-damper, or a contact or sensor row.

    ``g`` is the 35-row that maps the DOF vector to the relative displacement
    (m) of the two points along the element's direction.
    """

    name: str
    group: str
    k_N_per_m: float
    c_Ns_per_m: float
    g: np.ndarray


@dataclass
class Vehicle:
    """Assembled vehicle: matrices of Eq. 11.1–11.2 and the track geometry.

    Attributes:
        M, C, K: mass (kg, kg m²), damping (N s/m), stiffness (N/m), n×n.
        Wv: contact matrix W^v (n×8): generalised force per unit wheel force p.
        Wa: sensor matrix W^a (8×n): axle-box vertical motion per DOF.
        kH_N_per_m: linearised Hertz stiffness per wheel.
        wheel_names / sensor_names: channel names (``w1_left`` …).
        wheel_delay_m: d_j, distance of each wheel behind the leading wheelset.
        wheel_y_m: lateral position of each contact (+ left).
        wheel_radius_m: R0, wheelset centre above the rail top.
    """

    name: str
    source: str
    body_names: list[str]
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    Wv: np.ndarray
    Wa: np.ndarray
    kH_N_per_m: float
    wheel_names: list[str]
    sensor_names: list[str]
    wheel_delay_m: np.ndarray
    wheel_y_m: np.ndarray
    wheel_radius_m: float
    elements: list[Element] = field(default_factory=list)
    data: dict = field(default_factory=dict)
    track_dofs: list[str] = field(default_factory=list)   # vertical DOFs of track masses after the bodies'

    @property
    def n_dof(self) -> int:
        return self.M.shape[0]

    @property
    def dof_labels(self) -> list[str]:
        return [f"{b}.{d}" for b in self.body_names for d in DOF_NAMES] + [f"{t}.z" for t in self.track_dofs]

    def dof_owner(self, i: int) -> tuple[str, str]:
        """(body or track mass, motion name) of DOF i."""
        nb = len(self.body_names) * DOFS_PER_BODY
        if i >= nb:
            return self.track_dofs[i - nb], "bounce"
        return self.body_names[i // DOFS_PER_BODY], MOTION_NAMES[i % DOFS_PER_BODY]

    def vertical_dof_mask(self) -> np.ndarray:
        """True for z, roll and pitch of each body and for every track mass (vertical)."""
        body = np.zeros((len(self.body_names), DOFS_PER_BODY), dtype=bool)
        body[:, [DOF_NAMES.index(d) for d in ("z", "phi", "theta")]] = True
        return np.concatenate([body.ravel(), np.ones(len(self.track_dofs), dtype=bool)])

    @property
    def half_gauge_m(self) -> float:
        """Half the contact gauge b0 (m): the y of the left contact."""
        return float(np.max(self.wheel_y_m))

    def rail_of_wheel(self) -> list[str]:
        """'left' or 'right' for each wheel channel."""
        return ["left" if y > 0 else "right" for y in self.wheel_y_m]


# --------------------------------------------------------------------- YAML
_SCHEMA: dict[str, tuple[set[str], set[str]]] = {
    # section: (required keys, optional keys)
    "top": ({"name", "bodies", "connections", "contact", "sensors"}, set()),
    "body": ({"name", "mass_kg", "inertia_kg_m2", "cg_m"}, set()),
    "connection": ({"group", "between", "at_m", "direction", "k_N_per_m"}, {"c_Ns_per_m", "mirror_y"}),
    "contact": ({"kH_N_per_m", "kHy_N_per_m", "kHx_N_per_m", "wheels"}, set()),
    "wheel": ({"name", "wheelset", "at_m"}, {"mirror_y"}),
    "sensor": ({"name", "body", "at_m", "direction"}, {"mirror_y"}),
}


class _Checker:
    """Validates one vehicle mapping; every error names the file and key."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, what: str) -> None:
        raise VehicleError(f"{self.source}: {where}: {what}")

    def keys(self, obj: Any, kind: str, where: str) -> Mapping:
        if not isinstance(obj, Mapping):
            self.fail(where, f"expected a mapping, got {type(obj).__name__}")
        required, optional = _SCHEMA[kind]
        missing = sorted(required - set(obj))
        if missing:
            self.fail(where, f"missing key '{missing[0]}'")
        unknown = sorted(set(obj) - required - optional)
        if unknown:
            self.fail(where, f"unknown key '{unknown[0]}'")
        return obj

    def number(self, obj: Mapping, key: str, where: str, *, positive: bool = False,
               non_negative: bool = False) -> float:
        val = obj[key]
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
            self.fail(f"{where}.{key}", f"not a finite number: {val!r}")
        if positive and val <= 0:
            self.fail(f"{where}.{key}", f"must be positive, got {val}")
        if non_negative and val < 0:
            self.fail(f"{where}.{key}", f"must not be negative, got {val}")
        return float(val)

    def vector(self, obj: Mapping, key: str, where: str, *, positive: bool = False) -> np.ndarray:
        val = obj[key]
        if not isinstance(val, (list, tuple)) or len(val) != 3:
            self.fail(f"{where}.{key}", f"expected a list of 3 numbers, got {val!r}")
        return np.array([self.number({key: v}, key, where, positive=positive) for v in val])

    def name(self, obj: Mapping, key: str, where: str, choices: list[str] | None = None) -> str:
        val = obj[key]
        if not isinstance(val, str) or not val:
            self.fail(f"{where}.{key}", f"expected a name, got {val!r}")
        if choices is not None and val not in choices:
            self.fail(f"{where}.{key}", f"unknown body '{val}' (bodies: {', '.join(choices)})")
        return val

    def direction(self, obj: Mapping, where: str) -> np.ndarray:
        val = obj["direction"]
        if val not in _DIRECTIONS:
            self.fail(f"{where}.direction", f"expected one of x, y, z, got {val!r}")
        return np.array(_DIRECTIONS[val])

    def items(self, obj: Any, key: str, where: str) -> list:
        if not isinstance(obj, list) or not obj:
            self.fail(f"{where}{key}", "expected a non-empty list")
        return obj


MAX_VEHICLE_FILE_BYTES = 1_000_000
MAX_BODIES = 100


def load_vehicle_data(path: str | Path | None = None) -> tuple[dict, str]:
    """Read a vehicle YAML file (default: the reference ICE3-type car)."""
    p = Path(path) if path is not None else config_path(DEFAULT_VEHICLE_FILE)
    size = p.stat().st_size if p.is_file() else 0
    if size > MAX_VEHICLE_FILE_BYTES:                   # bound the model before reading it
        raise VehicleError(f"{p}: {size} bytes, more than a vehicle file may hold ({MAX_VEHICLE_FILE_BYTES} bytes)")
    return load_yaml_file(p, "vehicle file", VehicleError), str(p)


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Load, validate and assemble a vehicle YAML file."""
    data, source = load_vehicle_data(path)
    return build_vehicle(data, source)


def perturbed(data: Mapping, *, mass_scale: Mapping[str, float] | None = None,
              stiffness_scale: Mapping[str, float] | None = None,
              kH_scale: float = 1.0) -> dict:
    """A copy of vehicle data with masses/inertias of named bodies and the
    stiffness of named connection groups scaled (for model-error studies, S6).

    ``mass_scale`` keys are body names or the prefixes ``ws``/``bogie``.
    """
    out = copy.deepcopy(dict(data))
    for body in out["bodies"]:
        for key, s in (mass_scale or {}).items():
            if body["name"] == key or body["name"].startswith(key + "_"):
                body["mass_kg"] = body["mass_kg"] * s
                body["inertia_kg_m2"] = [i * s for i in body["inertia_kg_m2"]]
    for conn in out["connections"]:
        s = (stiffness_scale or {}).get(conn["group"])
        if s is not None:
            conn["k_N_per_m"] = conn["k_N_per_m"] * s
    out["contact"] = dict(out["contact"])
    out["contact"]["kH_N_per_m"] = out["contact"]["kH_N_per_m"] * kH_scale
    return out


def point_row(body_index: int, n_bodies: int, offset_m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Row g mapping the DOF vector to the motion of a body point along d.

    g = [d_y, d_z, (r×d)_x, (r×d)_y, (r×d)_z] in the body's five slots.
    """
    g = np.zeros(n_bodies * DOFS_PER_BODY)
    rxd = np.cross(offset_m, d)
    g[body_index * DOFS_PER_BODY:(body_index + 1) * DOFS_PER_BODY] = [d[1], d[2], *rxd]
    return g


def _mirrored(item: Mapping) -> list[tuple[str, np.ndarray]]:
    """(suffix, point) for an item and, with mirror_y, its -y image."""
    at = np.asarray(item["at_m"], dtype=float)
    if not item.get("mirror_y", False):
        return [("", at)]
    return [("_left", at), ("_right", at * np.array([1.0, -1.0, 1.0]))]


def build_vehicle(data: Any, source: str = "<vehicle>") -> Vehicle:
    """Validate vehicle data and assemble M, C, K, W^v, W^a (vehicle.md)."""
    ck = _Checker(source)
    top = ck.keys(data, "top", "top level")
    bodies = ck.items(top["bodies"], "bodies", "")
    if len(bodies) > MAX_BODIES:                        # the eigen-analysis grows as (6 x bodies)^3
        ck.fail("bodies", f"{len(bodies)} bodies, more than the {MAX_BODIES} a model may have")
    names: list[str] = []
    cg: list[np.ndarray] = []
    masses: list[float] = []
    for i, b in enumerate(bodies):
        where = f"bodies[{i}]"
        ck.keys(b, "body", where)
        nm = ck.name(b, "name", where)
        if nm in names:
            ck.fail(f"{where}.name", f"duplicate body '{nm}'")
        names.append(nm)
        m = ck.number(b, "mass_kg", where, positive=True)
        inertia = ck.vector(b, "inertia_kg_m2", where, positive=True)
        masses.extend([m, m, *inertia])
        cg.append(ck.vector(b, "cg_m", where))
    nb = len(names)
    n = nb * DOFS_PER_BODY
    M = np.diag(masses)
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    elements: list[Element] = []

    def add(element: Element) -> None:
        elements.append(element)
        K[:] += element.k_N_per_m * np.outer(element.g, element.g)
        C[:] += element.c_Ns_per_m * np.outer(element.g, element.g)

    for i, conn in enumerate(ck.items(top["connections"], "connections", "")):
        where = f"connections[{i}]"
        ck.keys(conn, "connection", where)
        pair = conn["between"]
        if not isinstance(pair, list) or len(pair) != 2:
            ck.fail(f"{where}.between", f"expected two body names, got {pair!r}")
        a, b = (names.index(ck.name({"between": x}, "between", where, names)) for x in pair)
        d = ck.direction(conn, where)
        k = ck.number(conn, "k_N_per_m", where, non_negative=True)
        c = ck.number(conn, "c_Ns_per_m", where, non_negative=True) if "c_Ns_per_m" in conn else 0.0
        ck.vector(conn, "at_m", where)
        for suffix, at in _mirrored(conn):
            g = point_row(a, nb, at - cg[a], d) - point_row(b, nb, at - cg[b], d)
            add(Element(conn["group"] + suffix, conn["group"], k, c, g))

    contact = ck.keys(top["contact"], "contact", "contact")
    kH = ck.number(contact, "kH_N_per_m", "contact", positive=True)
    kHy = ck.number(contact, "kHy_N_per_m", "contact", non_negative=True)
    kHx = ck.number(contact, "kHx_N_per_m", "contact", non_negative=True)
    wheel_names: list[str] = []
    wv_cols: list[np.ndarray] = []
    delays: list[float] = []
    wheel_y: list[float] = []
    radii: list[float] = []
    for i, w in enumerate(ck.items(contact["wheels"], "wheels", "contact.")):
        where = f"contact.wheels[{i}]"
        ck.keys(w, "wheel", where)
        ws = names.index(ck.name(w, "wheelset", where, names))
        ck.vector(w, "at_m", where)
        for suffix, at in _mirrored(w):
            nm = w["name"] + suffix
            r = at - cg[ws]
            g_z = point_row(ws, nb, r, np.array(_DIRECTIONS["z"]))
            add(Element(nm + "_vertical", "contact_z", kH, 0.0, g_z))
            add(Element(nm + "_lateral", "contact_y", kHy, 0.0, point_row(ws, nb, r, np.array(_DIRECTIONS["y"]))))
            add(Element(nm + "_longitudinal", "contact_x", kHx, 0.0, point_row(ws, nb, r, np.array(_DIRECTIONS["x"]))))
            wheel_names.append(nm)
            wv_cols.append(g_z)
            delays.append(float(at[0]))
            wheel_y.append(float(at[1]))
            radii.append(float(-r[2]))
    delays_arr = max(delays) - np.array(delays)

    sensor_names: list[str] = []
    wa_rows: list[np.ndarray] = []
    for i, s in enumerate(ck.items(top["sensors"], "sensors", "")):
        where = f"sensors[{i}]"
        ck.keys(s, "sensor", where)
        body = names.index(ck.name(s, "body", where, names))
        d = ck.direction(s, where)
        ck.vector(s, "at_m", where)
        for suffix, at in _mirrored(s):
            sensor_names.append(s["name"] + suffix)
            wa_rows.append(point_row(body, nb, at - cg[body], d))
    if sensor_names != wheel_names:
        ck.fail("sensors", f"sensor names {sensor_names} must equal the wheel names {wheel_names} "
                "(one axle-box sensor per wheel, same order)")
    return Vehicle(
        name=str(top["name"]), source=source, body_names=names, M=M, C=C, K=K,
        Wv=np.array(wv_cols).T, Wa=np.array(wa_rows), kH_N_per_m=kH,
        wheel_names=wheel_names, sensor_names=sensor_names, wheel_delay_m=delays_arr,
        wheel_y_m=np.array(wheel_y), wheel_radius_m=float(np.mean(radii)), elements=elements,
        data=copy.deepcopy(dict(top)),
    )
