"""Start-up and memory: the model cache (estimation/cache.py) and the streaming ``estimate``."""
from __future__ import annotations

import numpy as np
import pytest

from train_track_monitor.estimation import cache
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.config import CalibrationConfig, EstimatorConfig


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("TTM_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _builds() -> int:
    return cache.stats.builds


def test_second_start_builds_nothing_and_gives_the_same_filter(cache_dir):
    b0 = _builds()
    _, est1, info1 = build_estimator(None, 16, 1000.0)
    assert _builds() == b0 + 1 and len(list(cache_dir.glob(f"model-*{cache.SUFFIX}"))) == 1
    hits = cache.stats.hits
    _, est2, info2 = build_estimator(None, 16, 1000.0)
    assert _builds() == b0 + 1 and cache.stats.hits == hits + 1
    assert info1 == info2
    for a, b in ((est1.filter.F, est2.filter.F), (est1.filter.G, est2.filter.G), (est1.model.Phi, est2.model.Phi),
                 (est1.filter.sigma_p, est2.filter.sigma_p)):
        assert np.array_equal(a, b)
    y = np.random.default_rng(0).standard_normal((300, 8))
    assert np.array_equal(est1.filter.run(y), est2.filter.run(y))


def test_every_input_is_in_the_key(cache_dir):
    b0 = _builds()
    build_estimator(None, 16, 1000.0)
    build_estimator(None, 12, 1000.0)                                # modes
    build_estimator(None, 16, 500.0)                                 # rate
    cfg = EstimatorConfig()
    cfg.dkf.Qv = 1e8
    build_estimator(None, 16, 1000.0, cfg)                           # a DKF parameter
    build_estimator(None, 16, 1000.0, EstimatorConfig(calibration=CalibrationConfig(1.05)))   # the vehicle data
    assert _builds() == b0 + 5
    build_estimator(None, 12, 1000.0)
    assert _builds() == b0 + 5


def test_a_corrupt_cache_file_is_rebuilt_not_trusted(cache_dir):
    _, est, _ = build_estimator(None, 16, 1000.0)
    (f,) = cache_dir.glob(f"model-*{cache.SUFFIX}")
    blob = bytearray(f.read_bytes())
    blob[len(blob) // 2] ^= 0x40                                     # one flipped bit in the payload
    f.write_bytes(bytes(blob))
    b0, r0 = _builds(), cache.stats.rejected
    _, est2, _ = build_estimator(None, 16, 1000.0)
    assert _builds() == b0 + 1 and cache.stats.rejected == r0 + 1
    assert np.array_equal(est.filter.F, est2.filter.F)
    f.write_bytes(b"")                                               # an empty (cut) file
    build_estimator(None, 16, 1000.0)
    assert _builds() == b0 + 2
    hits = cache.stats.hits
    build_estimator(None, 16, 1000.0)                                # rewritten: verified again
    assert _builds() == b0 + 2 and cache.stats.hits == hits + 1


def test_an_unwritable_cache_folder_only_costs_the_build(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("TTM_CACHE_DIR", str(blocker / "cache"))
    e0 = cache.stats.errors
    _, est, _ = build_estimator(None, 16, 1000.0)
    assert cache.stats.errors == e0 + 1 and est.filter.F.shape[0] > 0


# ------------------------------------------------------------------ streaming estimate
def _close(a, b, path=""):
    """Largest difference of two summaries' numbers: relative, dB values absolute."""
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        return max([_close(a[k], b[k], f"{path}/{k}") for k in a] or [0.0])
    if isinstance(a, float):
        return abs(a - b) if "psd_ratio_db" in path else abs(a - b) / max(abs(a), 1e-300)
    assert a == b, path
    return 0.0


@pytest.mark.parametrize("gaps, invalid", [([], []), ([(90_000, 300), (200_000, 5)], [(30_000, 800)])])
def test_streaming_scores_equal_score_profile(monkeypatch, gaps, invalid):
    """RailScore fed in chunks equals score_profile on the whole arrays, the worst windows
    included (backward windows exercised; holes, invalid points)."""
    from train_track_monitor.evaluation import streaming_scores
    from train_track_monitor.evaluation.scoring import score_profile
    monkeypatch.setattr(streaming_scores, "WINDOW_OVERLAPS", 1)
    monkeypatch.setattr(streaming_scores, "MIN_WINDOW", 4096)
    rng = np.random.default_rng(3)
    n = 260_000
    x = np.arange(5000, 5000 + n) * 0.04
    keep = np.ones(n, bool)
    for g0, gl in gaps:
        keep[g0:g0 + gl] = False
    valid = np.ones(n, bool)
    for v0, vl in invalid:
        valid[v0:v0 + vl] = False
    x, valid = x[keep], valid[keep]
    walk = np.cumsum(np.cumsum(rng.standard_normal(x.size))) * 1e-7
    truth = walk - np.polyval(np.polyfit(x, walk, 3), x)
    est = truth + 1e-5 * rng.standard_normal(x.size) + 2e-5 * np.sin(x / 7.0)
    est[(x > 5000 * 0.04 + 3000) & (x < 5000 * 0.04 + 3020)] += 3e-4 * rng.standard_normal(500)[:1]   # a bad stretch
    ref = score_profile(x, est, x, truth, valid=valid)
    rs = streaming_scores.RailScore()
    for i in range(0, x.size, 7777):
        rs.add(x[i:i + 7777], est[i:i + 7777], truth[i:i + 7777], valid[i:i + 7777])
    got = rs.result()
    assert got["pieces"] == ref["pieces"] == len(gaps) + 1
    assert ref["D1"]["worst_window"] is not None and ref["D2"]["worst_window"] is None
    assert _close(ref, got) <= 1e-8


def _same_run(tmp_path, bag, name, batch_bytes=20_000, processes=1):
    """The bag estimated as a stream (read in small batches; ``processes``: estimate's) and read
    whole: the same files and summary (but the timing); returns how the stream read it."""
    from train_track_monitor.pipeline import recording
    from train_track_monitor.pipeline.estimate import run_estimate, run_estimate_whole
    old = recording.STREAM_BATCH_BYTES
    try:
        recording.STREAM_BATCH_BYTES = batch_bytes
        a = run_estimate(str(bag), str(tmp_path / f"{name}_stream"), processes=processes)
    finally:
        recording.STREAM_BATCH_BYTES = old
    (tmp_path / f"{name}_whole").mkdir()
    b = run_estimate_whole(tmp_path / f"{name}_whole", str(bag))
    for f in ("profile.csv", "defects.csv", "quality.csv", "truth.csv", "truth_defects.csv"):
        fa, fb = tmp_path / f"{name}_stream" / f, tmp_path / f"{name}_whole" / f
        assert fa.is_file() == fb.is_file(), f
        assert not fa.is_file() or fa.read_bytes() == fb.read_bytes(), f
    from train_track_monitor.io.bags import read_bag
    ea, eb = (read_bag(tmp_path / f"{name}_{k}" / "estimate_bag") for k in ("stream", "whole"))
    assert [(r.topic, r.log_time_ns, r.data) for r in ea.messages] == \
        [(r.topic, r.log_time_ns, r.data) for r in eb.messages]
    read = a["timing"].pop("read")
    for s in (a, b):
        for k in ("build_s", "estimate_s", "real_time_factor", "read", "peak_rss_MB", "processes"):
            s["timing"].pop(k, None)
        s["run"].pop("estimated_utc")
    assert _close(a, b) <= 1e-9
    return read, a


def test_streamed_estimate_equals_the_whole_recording(tmp_path):
    """The bag read in batches of ~20 kB (hundreds of batches) gives the files and the summary
    of the whole-recording run, scores to round-off."""
    from train_track_monitor.pipeline.recording import write_run_bag
    from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario
    run = simulate_scenario(SCENARIOS["S5"], seed=4, duration_s=12.0)
    write_run_bag(run, tmp_path / "bag")
    read, s = _same_run(tmp_path, tmp_path / "bag", "s5")
    assert read == "stream" and s["scores"]["left"]["D1"]["worst_window"] is not None and s["defects"]
    write_run_bag(run, tmp_path / "imu", input_form="imu")
    assert _same_run(tmp_path, tmp_path / "imu", "imu", batch_bytes=200_000)[0] == "stream"


def _clock_back(its):
    from faultdata import index_of_block
    for it in its[index_of_block(its, 100):]:
        if it[0] in ("odom", "accel"):
            it[1] -= 2 * 10**9


def _samples_back_only(its):
    from faultdata import index_of_block
    for it in its[index_of_block(its, 100):]:
        if it[0] == "accel":
            it[1] -= 2 * 10**9


def _relocalised_back(its):
    for it in [it for it in its if it[0] == "odom"][400:]:
        it[2] -= 100.0


def _cut_chunk(path):
    """A chunk in the middle damaged (its CRC fails)."""
    (f,) = path.glob("*.mcap")
    blob = bytearray(f.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    f.write_bytes(bytes(blob))


@pytest.mark.parametrize("name, edit, read", [
    ("clock_2s_back", _clock_back, "stream"),              # both streams step back: paired as they come
    ("samples_back_only", _samples_back_only, "whole"),    # only the samples: the whole reading's single stretch
    ("relocalised_back", _relocalised_back, "whole"),      # the profile's chainage goes back
    ("damaged_chunk", None, "stream"),
])
@pytest.mark.parametrize("processes", [1, 2])
def test_faulty_bags_stream_as_the_whole_recording(tmp_path, name, edit, read, processes):
    """Clock steps, re-localisations, damaged chunks: the stream gives the whole reading's result,
    reading the bag whole itself only where the stream cannot know (and saying why); the same
    where the outputs run in a second process (which finds the chainage going back itself)."""
    from faultdata import items, write_bag
    from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario
    run = simulate_scenario(SCENARIOS["S5"], seed=4, duration_s=10.0)
    its = items(run, truth=True)
    if edit is not None:
        edit(its)
    bag = write_bag(its, tmp_path / name)
    if edit is None:
        _cut_chunk(bag)
    got, s = _same_run(tmp_path, bag, name, processes=processes)
    assert got.split(" ")[0] == read
    assert s["damaged"] == (edit is None)
    assert s["input_faults"]["relocalisations"] >= (name in ("clock_2s_back", "relocalised_back"))


def test_input_lag_grows_only_when_processing_falls_behind(monkeypatch):
    """The node's overload detector: a constant transport delay is not lag; falling behind is."""
    import time
    from train_track_monitor.nodes.estimator import InputLag
    now = [1_000_000_000_000]
    monkeypatch.setattr(time, "time_ns", lambda: now[0])
    lag = InputLag()
    for k in range(100):                      # samples arrive 30 ms after their stamp, in step
        now[0] += 10_000_000
        lag.update(now[0] - 30_000_000)
    assert lag.lag_s == pytest.approx(0.0) and not lag.overloaded
    for k in range(100):                      # processing falls behind: 10 ms of data per 20 ms of wall time
        now[0] += 20_000_000
        lag.update(now[0] - 30_000_000 - (k + 1) * 10_000_000)
    assert lag.lag_s == pytest.approx(1.0) and lag.overloaded and lag.max_s == pytest.approx(1.0)


# ------------------------------------------------------------------ estimate on two processes
def _outputs(folder):
    """Every output file's bytes, the estimate bag's messages and the summary but its timing figures."""
    import json
    from train_track_monitor.io.bags import read_bag
    files = {f.name: f.read_bytes() for f in sorted(folder.iterdir()) if f.is_file() and f.name != "summary.json"}
    bag = [(r.topic, r.log_time_ns, r.data) for r in read_bag(folder / "estimate_bag").messages]
    summary = json.loads((folder / "summary.json").read_text())
    for k in ("build_s", "estimate_s", "real_time_factor", "processes", "peak_rss_MB"):
        summary["timing"].pop(k)
    summary["run"].pop("estimated_utc")
    return files, bag, summary


@pytest.fixture(scope="module")
def s5_bag(tmp_path_factory):
    from train_track_monitor.pipeline.recording import write_run_bag
    from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario
    path = tmp_path_factory.mktemp("split") / "bag"
    write_run_bag(simulate_scenario(SCENARIOS["S5"], seed=4, duration_s=12.0), path)
    return path


def _children() -> set[int]:
    """This process's children, zombies included (other tests may leave their own running)."""
    import os
    from pathlib import Path
    me, out = os.getpid(), set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == me:
            out.add(int(stat.parent.name))
    return out


@pytest.fixture
def no_child_left():
    """The test's run leaves no child of this process behind, running or zombie."""
    before = _children()
    yield
    assert not _children() - before


def test_two_processes_give_the_bytes_of_one(tmp_path, s5_bag, no_child_left):
    """The outputs in a second process (pipeline/split.py): every file, the estimate bag and the
    summary the same as in one process; the second process is reaped."""
    from train_track_monitor.pipeline.estimate import run_estimate
    from train_track_monitor.pipeline import recording
    one = run_estimate(str(s5_bag), str(tmp_path / "one"), processes=1)
    old = recording.STREAM_BATCH_BYTES
    try:
        recording.STREAM_BATCH_BYTES = 20_000             # hundreds of batches: many messages through the pipe
        two = run_estimate(str(s5_bag), str(tmp_path / "two"), processes=2)
    finally:
        recording.STREAM_BATCH_BYTES = old
    assert (one["timing"]["processes"], two["timing"]["processes"]) == (1, 2)
    assert two["timing"]["read"] == "stream" and two["defects"] and "scores" in two
    a, b = _outputs(tmp_path / "one"), _outputs(tmp_path / "two")
    assert set(a[0]) >= {"profile.csv", "defects.csv", "quality.csv", "truth.csv", "truth_defects.csv"}
    assert a == b


def test_an_error_in_the_output_process_comes_back_as_itself(tmp_path, s5_bag, monkeypatch, no_child_left):
    """An exception in the second process is raised in the first as the one-process run raises
    it: the stream gives up, clears what it wrote and the bag is read whole (saying why)."""
    from train_track_monitor.pipeline import estimate

    def broken(self, *a):
        raise ValueError("the disk said no")
    monkeypatch.setattr(estimate.EstimateOutputs, "add_truth", broken)     # the forked process has it too
    s = estimate.run_estimate(str(s5_bag), str(tmp_path / "two"), processes=2)
    assert s["timing"]["read"] == "whole (the disk said no)"
    assert not list((tmp_path / "two").glob(".*.partial"))
    monkeypatch.undo()
    estimate.run_estimate(str(s5_bag), str(tmp_path / "one"), processes=1)
    assert _outputs(tmp_path / "one")[:2] == _outputs(tmp_path / "two")[:2]


def test_a_killed_output_process_is_one_line_and_exit_2(tmp_path, s5_bag, monkeypatch, capsys, no_child_left):
    """The second process killed mid-run: the command exits 2 with one line, leaves none of
    its files (nor the estimate bag's partial folder) and no process behind."""
    import os
    import signal
    from train_track_monitor.cli.main import main
    from train_track_monitor.pipeline import estimate
    monkeypatch.setattr(estimate, "OFFLINE_CALL_SAMPLES", 500)   # calls of 0.5 s: many outputs' adds
    n = [0]

    def dies(self, blocks):
        n[0] += 1
        if n[0] == 3:
            os.kill(os.getpid(), signal.SIGKILL)
        return add(self, blocks)
    add = estimate.EstimateOutputs.add
    monkeypatch.setattr(estimate.EstimateOutputs, "add", dies)
    out = tmp_path / "out"
    assert main(["estimate", str(s5_bag), "--out", str(out), "--processes", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["train-track-monitor estimate: error: the output process ended without a word (signal 9)"]
    assert out.is_dir() and not list(out.iterdir())


def test_processes_auto_is_two_only_on_a_long_recording_with_a_core_free(monkeypatch):
    import os
    from train_track_monitor.pipeline.split import AUTO_MAX_LOAD_BELOW_CORES, AUTO_MIN_DURATION_S, processes_for
    cores = len(os.sched_getaffinity(0))
    monkeypatch.setattr(os, "getloadavg", lambda: (cores - AUTO_MAX_LOAD_BELOW_CORES, 0.0, 0.0))
    assert processes_for("auto", AUTO_MIN_DURATION_S) == (2 if cores >= 2 else 1)
    monkeypatch.setattr(os, "getloadavg", lambda: (cores - 1.0, 0.0, 0.0))       # one core busy already
    assert processes_for("auto", AUTO_MIN_DURATION_S) == 1
    assert processes_for("auto", AUTO_MIN_DURATION_S / 2) == processes_for("auto", None) == 1
    assert processes_for("2", 1.0) == 2 and processes_for(1, 1e6) == 1
    with pytest.raises(ValueError):
        processes_for("3", 100.0)


def test_ctrl_c_stops_both_processes_and_leaves_nothing(tmp_path, s5_bag, monkeypatch, no_child_left):
    """Ctrl-C (SIGINT to both processes) mid-run: KeyboardInterrupt out of run_estimate (the
    command prints 'interrupted', exit 130), none of the outputs left, the second reaped."""
    import os
    import signal
    from train_track_monitor.pipeline import estimate
    monkeypatch.setattr(estimate, "OFFLINE_CALL_SAMPLES", 500)   # calls of 0.5 s: many outputs' adds
    n = [0]

    def interrupted(self, blocks):
        n[0] += 1
        if n[0] == 3:                                  # in the second process: as the terminal does
            os.kill(os.getppid(), signal.SIGINT)
            raise KeyboardInterrupt
        return add(self, blocks)
    add = estimate.EstimateOutputs.add
    monkeypatch.setattr(estimate.EstimateOutputs, "add", interrupted)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        estimate.run_estimate(str(s5_bag), str(out), processes=2)
    assert out.is_dir() and not list(out.iterdir())
