"""The commands' bad-input matrix (issue 11): each case exits 0 with a note, or 2 with one line; never a traceback.

Runs in-process (``cli.main``): a traceback would be an exception here and fail the test.
"""
from __future__ import annotations

import json
import numpy as np
import pytest

from cliutil import exits_2
from faultdata import index_of_block, items, write_bag
from train_track_monitor.cli import main
from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario


def _exit0(capsys, argv, words=()):
    capsys.readouterr()
    assert main(argv) == 0, argv
    out = capsys.readouterr().out
    for w in words:
        assert w in out, out
    return out


# ------------------------------------------------------------------ simulate
@pytest.mark.parametrize("extra, words", [
    (["--duration", "1e5"], "simulation steps"),
    (["--duration", "1e9"], "simulation steps"),
    (["--duration", "inf"], "finite"),
    (["--oversample", "100000"], "simulation steps"),
    (["--fs", "1e7"], "outside 100-20000 Hz"),
    (["--fs", "1"], "outside 100-20000 Hz"),
    (["--speed", "1e6"], "outside 1-400 km/h"),
    (["--defect", "weld:left:40:inf:1.0"], "finite"),
    (["--defect", "weld:left:40:nan:1.0"], "finite"),
    (["--noise-sigma", "inf"], "finite"),
    (["--noise-rel", "nan"], "must not be negative"),
])
def test_simulate_refuses_nonsense_before_allocating(tmp_path, capsys, extra, words):
    exits_2(capsys, ["simulate", "--out", str(tmp_path / "b"), *extra], words)
    assert not list(tmp_path.iterdir())                 # nothing written, no .partial


def test_simulate_overwrite_replaces_only_a_bag(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("months of work")
    exits_2(capsys, ["simulate", "--out", str(mine), "--duration", "1", "--overwrite"], "not a bag")
    assert (mine / "thesis.tex").read_text() == "months of work"
    (mine / "metadata.yaml").write_text("x: 1")
    (mine / "mine.mcap").write_bytes(b"")
    exits_2(capsys, ["simulate", "--out", str(mine), "--duration", "1", "--overwrite"], "holds thesis.tex")
    a_file = tmp_path / "file"
    a_file.write_text("keep")
    exits_2(capsys, ["simulate", "--out", str(a_file), "--duration", "1", "--overwrite"], "is a file")
    assert a_file.read_text() == "keep" and not list(tmp_path.glob(".*partial"))
    bag = tmp_path / "bag"
    _exit0(capsys, ["simulate", "--out", str(bag), "--duration", "1"])
    _exit0(capsys, ["simulate", "--out", str(bag), "--duration", "1", "--overwrite"])   # a bag: replaced


def test_a_vehicle_file_is_bounded(tmp_path, capsys):
    from train_track_monitor.io.paths import config_path
    from train_track_monitor.io.yamlio import load_yaml
    import yaml
    huge = tmp_path / "huge.yaml"
    huge.write_text("bodies:\n" + "  - {name: b, mass_kg: 1.0}\n" * 60000)
    exits_2(capsys, ["model", "--vehicle", str(huge)], "more than a vehicle file may hold")
    data = load_yaml(config_path("vehicle_ice3.yaml").read_text())
    body = data["bodies"][0]
    data["bodies"] = [{**body, "name": f"b{i}"} for i in range(150)]
    many = tmp_path / "many.yaml"
    many.write_text(yaml.safe_dump(data))
    exits_2(capsys, ["simulate", "--out", str(tmp_path / "b"), "--vehicle", str(many)], "more than the 100")


# ------------------------------------------------------------------ estimate
@pytest.fixture(scope="module")
def run():
    return simulate_scenario(SCENARIOS["S5"], seed=3, duration_s=10.0)


@pytest.fixture(scope="module")
def clean(run, tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_input")
    bag = write_bag(items(run, truth=True), root / "clean")
    assert main(["estimate", str(bag), "--out", str(root / "clean_est")]) == 0
    return bag, json.loads((root / "clean_est" / "summary.json").read_text()), root


def _estimate(capsys, bag, out, words=()):
    _exit0(capsys, ["estimate", str(bag), "--out", str(out)], words)
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("text, words", [
    ("Qv: 0", "Qv = 0 is below its minimum"),
    ("defect_threshold: 0", "defect_threshold = 0 is below its minimum"),
    ("saturation_mps2: 0", "saturation_mps2 = 0 is below its minimum"),
    ("highpass_wavelength_m: .nan", "must be finite"),
    ("dx_m: 1.0e-7", "dx_m = 1e-07 is below its minimum"),
    ("estimator: 5", "expected a mapping of settings, got int"),
    ("estimator: [1, 2]", "expected a mapping of settings, got list"),
    ("max_speed_mps: 1.0e+9", "max_speed_mps = 1000000000.0 is above its maximum"),
])
def test_params_file_takes_the_nodes_ranges(clean, tmp_path, capsys, text, words):
    bag, _, _ = clean
    params = tmp_path / "p.yaml"
    params.write_text(text + "\n")
    exits_2(capsys, ["estimate", str(bag), "--out", str(tmp_path / "o"), "--params", str(params)], words)


def test_output_paths_are_checked_before_the_work(clean, tmp_path, capsys, monkeypatch):
    import train_track_monitor.pipeline.estimate as est_mod
    bag, _, _ = clean
    a_file = tmp_path / "f"
    a_file.write_text("x")
    exits_2(capsys, ["estimate", str(bag), "--out", str(a_file)], "is a file")

    def never(*a, **k):
        raise AssertionError("estimated before checking --out")
    monkeypatch.setattr(est_mod, "feed_recording", never)
    exits_2(capsys, ["estimate", str(bag), "--out", "/proc/ttm_out"], "cannot write")


def test_a_metadata_syntax_error_is_noted(clean, tmp_path, capsys):
    import shutil
    bag, _, _ = clean
    broken = tmp_path / "broken"
    shutil.copytree(bag, broken)
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: {unclosed\n")
    _estimate(capsys, broken, tmp_path / "o", ["metadata.yaml is unreadable"])
    _exit0(capsys, ["recover", str(broken), "--out", str(tmp_path / "r")], ["metadata.yaml is unreadable"])


def _faulty(run, root, name, edit):
    its = items(run, truth=True)
    edit(its)
    return write_bag(its, root / name)


def _odom(its):
    return [it for it in its if it[0] == "odom"]


def _dup_block(its):
    i = index_of_block(its, 60)
    its.insert(i + 1, list(its[i]))


def _clock_back(its):
    i = index_of_block(its, 100)
    for it in its[i:]:
        if it[0] in ("odom", "accel"):
            it[1] -= 2 * 10**9


def _set_odom(k, col, value):
    def edit(its):
        _odom(its)[k][col] = value
    return edit


def _jump_back(its):
    for it in _odom(its)[400:]:
        it[2] -= 100.0


def _outlier(its):
    _odom(its)[400][2] += 1000.0


@pytest.mark.parametrize("name, edit, words", [
    ("duplicated block", _dup_block, ["50 duplicated"]),
    ("clock 2 s back", _clock_back, ["stepped back", "odometry moved"]),
    ("NaN odometry", _set_odom(300, 2, float("nan")), ["odometry dropped: 1 nonfinite"]),
    ("Inf speed", _set_odom(300, 3, float("inf")), ["odometry dropped: 1 nonfinite"]),
    ("odometry outlier +1000 m", _outlier, ["odometry dropped: 1 outliers"]),
    ("chainage back 100 m", _jump_back, ["odometry moved 1 time"]),
])
def test_faults_the_readme_drops_are_dropped_and_noted(run, clean, capsys, name, edit, words):
    _, base, root = clean
    bag = _faulty(run, root, name.replace(" ", "_"), edit)
    s = _estimate(capsys, bag, root / (name.replace(" ", "_") + "_est"), words)
    assert s["profile_points"] >= 0.85 * base["profile_points"], name
    if name != "chainage back 100 m":                  # its truth is in the old chainage frame
        assert s["defect_scores"]["false_alarms"] <= base["defect_scores"]["false_alarms"], name
        assert s["scores"]["left"]["short"]["corr"] > 0.99, name


def _insert_stop(run, root, name, speed_fn, seconds):
    """A stop (or a reversal) of ``seconds`` after 4 s: odometry speed_fn(t), noise-only accelerations."""
    its = items(run, truth=True)
    i = index_of_block(its, 80)
    t0 = its[i][1]
    s = next(it[2] for it in reversed(its[:i]) if it[0] == "odom")
    rng = np.random.default_rng(1)
    ins, t_rel = [], np.arange(50) * 1e-3
    for k in range(int(seconds * 20)):
        st = t0 + k * 50_000_000
        for j in range(5):
            v = speed_fn((k * 5 + j) * 0.01)
            s += v * 0.01
            ins.append(["odom", st + j * 10_000_000, s, v])
        ins.append(["accel", st, t_rel, 0.01 * rng.standard_normal((50, 8))])
    shift = s - next(it[2] for it in its[i:] if it[0] == "odom")
    for it in its[i:]:
        if it[0] in ("odom", "accel"):
            it[1] += int(seconds * 1e9)
        if it[0] == "odom":
            it[2] += shift
    return write_bag(its[:i] + ins + its[i:], root / name)


@pytest.mark.parametrize("name, speed_fn, words", [
    ("standstill", lambda t: 0.0, ["below the minimum speed (standstill)", "motion resumed 1 time"]),
    ("reversing", lambda t: -10.0 * np.sin(2 * np.pi * t / 3.0), ["reversing: not mapped"]),   # back, then forth
])
def test_standstill_and_reversing_give_no_false_defects(run, clean, capsys, name, speed_fn, words):
    _, base, root = clean
    bag = _insert_stop(run, root, name, speed_fn, 3.0)
    s = _estimate(capsys, bag, root / (name + "_est"), words)
    assert s["profile_points"] >= 0.85 * base["profile_points"]
    # no defect the depth of a real weld (S5: 0.2-0.8 mm) away from every true one; shallower echoes on the
    # other rail are the detector's known cross-talk (issue 14), there with or without the stop
    truth = [line.split(",") for line in (root / (name + "_est") / "truth_defects.csv").read_text().splitlines()[1:]]
    false = [d for d in s["defects"] if d["amplitude_mm"] >= 0.2 and not any(
        abs(d["chainage_m"] - float(t[0])) <= 1.0 and d["rail"] == t[1] for t in truth)]
    assert not false, false


def test_a_1_hz_bag_is_noted_as_too_poor(run, clean, capsys):
    _, _, root = clean
    its = [it for it in items(run) if it[0] == "odom" or (it[0] == "accel" and it[1] % 10**9 == 0)]
    for it in its:
        if it[0] == "accel":
            it[2], it[3] = it[2][:1], it[3][:1]
    bag = write_bag(its, root / "one_hz")
    _estimate(capsys, bag, root / "one_hz_est", ["the data are too poor: sampled at 1 Hz"])


@pytest.mark.parametrize("name", ["standstill", "reversing", "chainage back 100 m", "clock 2 s back"])
def test_gathered_calls_give_the_estimate_of_one_call_per_block(run, clean, monkeypatch, name):
    """estimate gathers the estimator's calls (pipeline/estimate.Gathered); where the order of
    odometry and samples matters (a stop, a reversal, a re-localisation, a clock step), it gives
    what it holds first: the same profile, valid flags and defects as one call per intake block."""
    from train_track_monitor.pipeline import estimate
    _, _, root = clean
    if name in ("standstill", "reversing"):
        fn = {"standstill": lambda t: 0.0, "reversing": lambda t: -10.0 * np.sin(2 * np.pi * t / 3.0)}[name]
        bag = _insert_stop(run, root, "gather_" + name, fn, 3.0)
    else:
        edit = {"chainage back 100 m": _jump_back, "clock 2 s back": _clock_back}[name]
        bag = _faulty(run, root, "gather_" + name.replace(" ", "_"), edit)
    got = {}
    for call_samples in (1, estimate.OFFLINE_CALL_SAMPLES):
        monkeypatch.setattr(estimate, "OFFLINE_CALL_SAMPLES", call_samples)
        out = root / f"gather_{name.replace(' ', '_')}_{call_samples}"
        assert main(["estimate", str(bag), "--out", str(out)]) == 0
        prof = np.loadtxt(out / "profile.csv", delimiter=",", skiprows=1, ndmin=2)
        got[call_samples] = (prof, (out / "defects.csv").read_text())
    (p1, d1), (pn, dn) = got.values()
    assert p1.shape == pn.shape and p1.shape[0] > 1000
    np.testing.assert_array_equal(p1[:, [0, 5]], pn[:, [0, 5]])           # chainage, valid
    assert np.abs(p1[:, 1:3] - pn[:, 1:3]).max() <= 1e-9
    assert d1 == dn
