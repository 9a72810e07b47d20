"""simulator_node -> estimator_node -> recorder_node as three processes; the recorded bag is scored (issue 5)."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rosutil import next_domain  # noqa: I100 - skips the module without rclpy

from train_track_monitor.io import messages as m  # noqa: E402
from train_track_monitor.io.bags import read_bag  # noqa: E402
from train_track_monitor.pipeline.recording import read_profile_topic  # noqa: E402
from train_track_monitor.evaluation.scoring import score_profile  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / "config"


def executable(name: str) -> list[str]:
    """The console script on PATH (pip set-up), else the module."""
    found = shutil.which(name)
    return [found] if found else [sys.executable, "-m", f"train_track_monitor.nodes.{name.split('_')[0]}"]


def ros_env(tmp_path) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(tmp_path / "ros_log"), PYTHONUNBUFFERED="1")
    return env


def start(name: str, args: list[str], env: dict, log: Path) -> subprocess.Popen:
    fh = open(log, "w")
    return subprocess.Popen(executable(name) + ["--ros-args", *args], env=env, stdout=fh, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


def test_simulator_estimator_recorder_processes(tmp_path):
    env = ros_env(tmp_path)
    bag = tmp_path / "recorded"
    logs = {n: tmp_path / f"{n}.log" for n in ("recorder", "estimator", "simulator")}
    rec = start("recorder_node", ["--params-file", str(CONFIG / "recorder.yaml"), "-p", f"bag:={bag}",
                                  "-p", "discovery_period_s:=0.2"], env, logs["recorder"])
    # a deep input queue: on a busy machine the estimator may fall behind for a while, and a dropped block
    # would restart the filter (that case has its own tests); here the three processes' chain is the subject
    est = start("estimator_node", ["--params-file", str(CONFIG / "estimator.yaml"), "-p", "accel_qos_depth:=10000"],
                env, logs["estimator"])
    sim = start("simulator_node", ["--params-file", str(CONFIG / "simulator.yaml"), "-p", "scenario:=S1",
                                   "-p", "duration_s:=12.0", "-p", "rate:=2.0", "-p", "start_delay_s:=3.0",
                                   "-p", "wait_for_subscribers:=1", "-p", "shutdown_when_done:=true"],
                env, logs["simulator"])
    try:
        assert sim.wait(60) == 0, logs["simulator"].read_text()
        time.sleep(1.5)                                   # the last profile blocks
    finally:
        codes = {"estimator": stop(est), "recorder": stop(rec)}
        if sim.poll() is None:
            sim.kill()
    text = {n: p.read_text() for n, p in logs.items()}
    for n, code in codes.items():
        assert code == 0, text[n]
        assert "Traceback" not in text[n], text[n]
    assert bag.is_dir() and (bag / "metadata.yaml").is_file(), text["recorder"]
    raw = read_bag(bag)
    assert not raw.truncated
    est_prof = read_profile_topic(raw, m.PROFILE_TOPIC)
    truth = read_profile_topic(raw, m.TRUTH_PROFILE_TOPIC)
    assert raw.of(m.TRUTH_DEFECTS_TOPIC), "latched ground truth not recorded"
    for rail in ("left", "right"):
        sc = score_profile(est_prof["x"], est_prof[rail], truth["x"], truth[rail])
        assert sc["D1"]["corr"] >= 0.995 and sc["short"]["corr"] >= 0.999, (rail, sc["D1"], sc["short"])


def test_recorder_after_sigkill_is_recoverable(tmp_path, capsys):
    from train_track_monitor.cli import main
    env = ros_env(tmp_path)
    bag = tmp_path / "killed"
    rec = start("recorder_node", ["-p", f"bag:={bag}", "-p", "flush_period_s:=0.2", "-p", "discovery_period_s:=0.2"],
                env, tmp_path / "rec.log")
    sim = start("simulator_node", ["-p", "duration_s:=30.0", "-p", "start_delay_s:=1.5", "-p", "scenario:=S2"],
                env, tmp_path / "sim.log")
    try:
        # kill once a few seconds of data are on disk (not after a fixed time: a busy machine starts slowly)
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and sum(
                f.stat().st_size for f in tmp_path.glob(f".{bag.name}.*.partial/*/*.mcap")) < 150_000:
            time.sleep(0.2)
        time.sleep(0.5)
        rec.kill()                                        # SIGKILL: no clean-up at all
        rec.wait(10)
    finally:
        stop(sim)
    assert not bag.exists()
    out = tmp_path / "recovered"
    assert main(["recover", str(bag), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "recovered" in said
    raw = read_bag(out)
    n_accel = len(raw.of(m.ACCEL_TOPIC))
    # about 4 s of 20 blocks/s were recorded; at most the last flush period is lost
    assert n_accel >= 40, said
    assert not raw.truncated


@pytest.mark.skipif(shutil.which("colcon") is None, reason="colcon is not installed (the README set-up installs it)")
def test_colcon_build_installs_the_executables(tmp_path):
    # the README's recipe: the checkout linked into a workspace (a copy would take .venv along)
    ws = tmp_path / "ws"
    (ws / "src").mkdir(parents=True)
    root = Path(__file__).resolve().parent.parent
    (ws / "src" / "train_track_monitor").symlink_to(root)
    r = subprocess.run(["colcon", "build", "--packages-select", "train_track_monitor"],
                       cwd=ws, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    lib = ws / "install" / "train_track_monitor" / "lib" / "train_track_monitor"
    for exe in ("estimator_node", "estimator_lifecycle_node", "simulator_node", "recorder_node",
                "train-track-monitor"):
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe
    share = ws / "install" / "train_track_monitor" / "share" / "train_track_monitor"
    for f in ("package.xml", "config/estimator.yaml", "config/simulator.yaml", "config/recorder.yaml"):
        assert (share / f).is_file(), f


def test_bad_parameter_at_start_up_is_one_line_and_exit_2(tmp_path):
    env = ros_env(tmp_path)
    r = subprocess.run(executable("estimator_node") + ["--ros-args", "-p", "input:=serial"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "input must be one of block, imu" in r.stderr and "Traceback" not in r.stderr
