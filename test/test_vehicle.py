"""Vehicle assembly (vehicle.md): matrices, statics, YAML validation."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from train_track_monitor.model.vehicle import (VehicleError, build_vehicle, load_vehicle, load_vehicle_data,
                                               perturbed)

S6 = dict(mass_scale={"car": 1.2, "ws": 1.1}, stiffness_scale={"primary_z": 0.9}, kH_scale=0.8)


def _spd(a: np.ndarray) -> bool:
    return np.allclose(a, a.T, rtol=0, atol=1e-9 * np.abs(a).max()) and np.linalg.eigvalsh(a).min() > 0


@pytest.mark.parametrize("variant", ["reference", "perturbed"])
def test_matrices_symmetric_definite(variant):
    data, src = load_vehicle_data()
    if variant == "perturbed":
        data = perturbed(data, **S6)
    v = build_vehicle(data, src)
    assert v.M.shape == v.K.shape == v.C.shape == (35, 35)
    assert v.Wv.shape == (35, 8) and v.Wa.shape == (8, 35)
    assert _spd(v.M) and _spd(v.K)
    assert np.allclose(v.C, v.C.T)
    assert np.linalg.eigvalsh(v.C).min() > -1e-9 * np.abs(v.C).max()


def test_perturbation_changes_what_it_says():
    data, src = load_vehicle_data()
    ref, per = build_vehicle(data, src), build_vehicle(perturbed(data, **S6), src)
    assert per.M[0, 0] == pytest.approx(1.2 * ref.M[0, 0])
    ws1 = ref.body_names.index("ws_1") * 5
    assert per.M[ws1 + 1, ws1 + 1] == pytest.approx(1.1 * ref.M[ws1 + 1, ws1 + 1])
    assert per.kH_N_per_m == pytest.approx(0.8 * ref.kH_N_per_m)
    assert not np.allclose(per.K, ref.K)


def test_channel_order_and_geometry(vehicle):
    assert vehicle.wheel_names == ["w1_left", "w1_right", "w2_left", "w2_right",
                                   "w3_left", "w3_right", "w4_left", "w4_right"]
    assert vehicle.sensor_names == vehicle.wheel_names
    np.testing.assert_allclose(vehicle.wheel_delay_m, [0, 0, 2.5, 2.5, 17.375, 17.375, 19.875, 19.875])
    assert vehicle.rail_of_wheel() == ["left", "right"] * 4
    assert vehicle.wheel_radius_m == pytest.approx(0.46)
    assert vehicle.half_gauge_m == pytest.approx(0.75)


def _static(v, r_m: np.ndarray) -> np.ndarray:
    """K u = W^v kH r: the static response to a rail lift r under each wheel."""
    return np.linalg.solve(v.K, v.Wv @ (v.kH_N_per_m * r_m))


def test_uniform_lift_lifts_every_body(vehicle):
    u = _static(vehicle, np.full(8, 1e-3)).reshape(7, 5)
    np.testing.assert_allclose(u[:, 1], 1e-3, rtol=1e-9)          # z
    np.testing.assert_allclose(u[:, [0, 2, 3, 4]], 0, atol=1e-12)  # y, phi, theta, psi


def test_left_rail_lift_rolls_wheelsets(vehicle):
    r = np.array([1e-3, 0.0] * 4)
    u = _static(vehicle, r).reshape(7, 5)
    b0 = 0.75
    for j in range(3, 7):  # ws_1..ws_4
        assert u[j, 2] == pytest.approx(1e-3 / (2 * b0), rel=1e-9)
        assert u[j, 1] == pytest.approx(0.5e-3, rel=1e-9)
    # a rigid rotation of the whole vehicle about the rail-level axis: every
    # body rolls alike and moves laterally by -phi * (its CG height)
    heights = np.array([1.51, 0.41, 0.41, 0.46, 0.46, 0.46, 0.46])
    np.testing.assert_allclose(u[:, 2], 1e-3 / (2 * b0), rtol=1e-9)
    np.testing.assert_allclose(u[:, 0], -u[:, 2] * heights, rtol=1e-8, atol=1e-14)


# ------------------------------------------------------------ bad YAML cases
def _mutated(fn):
    data, _ = load_vehicle_data()
    data = copy.deepcopy(data)
    fn(data)
    return data


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["bodies"][0].pop("mass_kg"), ["bodies[0]", "missing key 'mass_kg'"]),
    (lambda d: d["connections"][3].update(colour="red"), ["connections[3]", "unknown key 'colour'"]),
    (lambda d: d.update(wheels=[]), ["top level", "unknown key 'wheels'"]),
    (lambda d: d["bodies"][1].update(mass_kg=0), ["bodies[1].mass_kg", "must be positive"]),
    (lambda d: d["bodies"][2].update(inertia_kg_m2=[1.0, -5.0, 1.0]), ["bodies[2].inertia_kg_m2", "positive"]),
    (lambda d: d["connections"][0].update(k_N_per_m=-1.0), ["connections[0].k_N_per_m", "negative"]),
    (lambda d: d["connections"][0].update(c_Ns_per_m="soft"), ["connections[0].c_Ns_per_m", "not a finite number"]),
    (lambda d: d["contact"].update(kH_N_per_m="1.2e9 N/m"), ["contact.kH_N_per_m", "not a finite number"]),
    (lambda d: d["contact"].pop("kHy_N_per_m"), ["contact", "missing key 'kHy_N_per_m'"]),
    (lambda d: d["connections"][0].update(between=["car", "bogie_9"]), ["connections[0].between", "bogie_9"]),
    (lambda d: d["sensors"][0].update(direction="w"), ["sensors[0].direction"]),
])
def test_bad_yaml_is_named(mutate, words):
    with pytest.raises(VehicleError) as err:
        build_vehicle(_mutated(mutate), "bad.yaml")
    msg = str(err.value)
    assert msg.startswith("bad.yaml: ")
    for w in words:
        assert w in msg


def test_bad_files(tmp_path):
    with pytest.raises(VehicleError, match="cannot read"):
        load_vehicle(tmp_path / "absent.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("bodies: [\n")
    with pytest.raises(VehicleError, match="broken.yaml: not valid YAML"):
        load_vehicle(bad)
    bad.write_text("- just a list\n")
    with pytest.raises(VehicleError, match="expected a mapping"):
        load_vehicle(bad)


def test_yaml12_floats(tmp_path):
    """1.2e9 without a sign reads as a float (YAML 1.2), not a string."""
    data, _ = load_vehicle_data()
    assert isinstance(data["contact"]["kH_N_per_m"], float)
