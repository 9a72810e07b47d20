"""One schema for the estimator's settings: params file, node parameters, CLI (estimation/settings.py)."""
from __future__ import annotations

import math

import pytest

from train_track_monitor.estimation.config import EstimatorConfig
from train_track_monitor.estimation.settings import (LEAVES, PATHS, SETTINGS, SettingsError, config_from_values,
                                                     config_values, load_params, write_params)
from train_track_monitor.nodes.params import ESTIMATOR


def test_defaults_come_from_the_dataclasses():
    d = EstimatorConfig()
    assert {s.name: s.default for s in SETTINGS} == config_values(d)
    assert config_from_values({}) == d


def test_every_setting_is_a_node_parameter_with_the_same_spec():
    node = {s.name: s for s in ESTIMATOR}
    for s in SETTINGS:
        assert node[s.name] == s


def test_every_config_field_is_a_setting_or_named_internal():
    internal = {"block", "dkf.P0_state", "dkf.P0_input_N"}   # lifted block (node = offline), initial covariances
    internal |= {p for p in LEAVES if p.startswith("detector.") and p not in PATHS.values()}  # template bank
    internal |= {"quality.margin_m"}
    internal |= {p for p in LEAVES if p.split(".")[0] in ("chainage", "health", "uncertainty")   # issue 13's models
                 and p not in PATHS.values()}
    assert set(LEAVES) - set(PATHS.values()) == internal


def test_round_trip_of_every_setting(tmp_path):
    """A config with every setting off its default is written and read back equal (tune's params.yaml)."""
    values = {}
    for s in SETTINGS:
        if s.choices:
            values[s.name] = s.choices[-1] if s.default != s.choices[-1] else s.choices[0]
        elif isinstance(s.default, bool):
            values[s.name] = not s.default
        elif isinstance(s.default, float):
            lo, hi = s.low, s.high
            values[s.name] = math.sqrt(lo * hi) if lo and lo > 0 else (lo + hi) / 3
        elif isinstance(s.default, int):
            values[s.name] = s.high if s.default != s.high else s.low
        elif isinstance(s.default, list):                           # channel_gains (issue 13)
            values[s.name] = [1.1] * len(s.default)
        elif isinstance(s.default, str):                    # a file name (defect_limits)
            values[s.name] = "my limits.yaml"
        else:
            raise AssertionError(s.name)
    cfg = config_from_values(values)
    assert config_values(cfg) == values
    path = tmp_path / "params.yaml"
    write_params(path, cfg, "a comment\nof two lines")
    assert load_params(path) == cfg


def test_tune_keeps_the_given_params(tmp_path, sample_bag):
    """tune --params: every setting given comes back in params.yaml (it used to drop method, defect_*, ...)."""
    from train_track_monitor.pipeline.tune import run_tune
    given = tmp_path / "given.yaml"
    given.write_text("estimator:\n  defect_threshold: 7.5\n  defect_min_mm: 0.15\n  max_fill_s: 0.004\n"
                     "  saturation_mps2: 300\n  silent_s: 0.5\n  method: dkf\n  dx_m: 0.05\n")
    run_tune(str(sample_bag), str(tmp_path / "t"), params=str(given), seconds=3.0, per_decade=1,
             qv_range=(1e2, 1e9))
    back = load_params(tmp_path / "t" / "params.yaml")
    want = load_params(given)
    want.dkf.Qv = back.dkf.Qv
    assert back == want


@pytest.mark.parametrize("text, words", [
    ("Qv: 0", "Qv = 0 is below its minimum"),
    ("defect_threshold: 0", "defect_threshold = 0 is below its minimum"),
    ("saturation_mps2: 0", "saturation_mps2 = 0 is below its minimum"),
    ("dx_m: 1.0e-7", "dx_m = 1e-07 is below its minimum"),
    ("highpass_wavelength_m: .nan", "highpass_wavelength_m must be finite"),
    ("method: magic", "method must be one of"),
    ("Qv: fast", "Qv must be a number"),
    ("detect: 3", "detect must be true or false"),
    ("gain: 3", "unknown setting 'gain'"),
])
def test_the_params_file_applies_the_node_ranges(tmp_path, text, words):
    p = tmp_path / "p.yaml"
    p.write_text(f"estimator:\n  {text}\n")
    with pytest.raises(SettingsError, match=words):
        load_params(p)


def test_every_error_at_once_in_one_line(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("estimator:\n  Qv: 0\n  defect_threshold: 0\n  colour: red\n")
    with pytest.raises(SettingsError) as e:
        load_params(p)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(p))
    assert "Qv" in msg and "defect_threshold" in msg and "colour" in msg


@pytest.mark.parametrize("text", ["estimator: 3\n", "estimator: [1, 2]\n", "[1, 2]\n", "estimator:\n  Qv: [1\n"])
def test_params_that_are_not_a_mapping(tmp_path, text):
    p = tmp_path / "p.yaml"
    p.write_text(text)
    with pytest.raises(SettingsError, match=str(p)):
        load_params(p)
