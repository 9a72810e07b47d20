"""``train-track-monitor estimate``: the streaming estimator over a bag, faster than real time.

Writes profile.csv, defects.csv, summary.json and an output bag of the
estimator's topics into DIR; scores the estimate when the bag holds truth.
"""
from __future__ import annotations

import itertools
import json
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..io import csvfmt, messages as m
from ..io.bags import BagWriter, qos
from .outputs import output_folder
from .split import peak_rss_MB
from ..estimation.intake import ODOM_ACCEPT, ODOM_ADOPT, InputConditioner, OdometryGate, drive
from ..estimation.settings import MODEL
from ..estimation.setup import build_estimator, load_params
from ..estimation.streaming import ProfileBlock, StreamingEstimator
from .recording import BagStream, Recording, StreamBatch, load_recording, simulation_config
from ..detection.quality import QualityConfig, QualityIndex, quality_of
from ..detection.limits import load_limits


PROCESSES = "1"          # estimate's processes: 1, 2 or auto (split.processes_for); the CLI's --processes


INTAKE_BLOCK_SAMPLES = 500       # samples per block through the intake and the odometry gate offline
# Samples per call of the streaming estimator offline (``Gathered``). Each call costs some 150 small
# numpy operations whatever its size: 10 s calls run the 600 s S5 bag in 7.1 s where 0.5 s calls
# took 9.8 s (one sitting), for 40 MB more peak RSS. The result does not depend on it beyond
# round-off (test_streaming_is_independent_of_block_size_and_interleaving: 1e-10 m). add_samples
# cuts a call longer than max_unmapped_s/4 (7.5 s) into pieces that long itself: uncut 10 s calls
# measured the same within 2 % (600 s S5, farm-bench, n = 3), so the cut stays as the one bound.
OFFLINE_CALL_SAMPLES = 10_000


def feed_recording(rec: Recording, est: StreamingEstimator, block: int = INTAKE_BLOCK_SAMPLES,
                   progress=None, call_samples: int | None = None) -> list[ProfileBlock]:
    """Drive the streaming estimator with a recording: odometry and sample
    blocks in file order, each odometry message before the first block that
    reaches its stamp, as the node receives them, through the same
    ``InputConditioner`` and ``OdometryGate`` as the node (holes, NaN,
    saturation, dead channels; odometry outliers, re-localisations).
    ``StreamFeed`` does the same over a bag read as a stream (the same result: test_speed).
    The estimator's calls are gathered into about ``call_samples`` samples each (``Gathered``)."""
    c = est.cfg
    est = Gathered(est, call_samples)
    cond = InputConditioner.from_config(rec.fs_Hz, rec.accel.shape[1], c.intake, c.limits)
    gate = OdometryGate(c.limits)
    ot, os_, ov = rec.odom_stamps_ns, rec.odom_chainage_m, rec.odom_speed_mps
    out: list[ProfileBlock] = []
    pos = [0]

    def odometry_up_to(reach: int, end: int) -> list[ProfileBlock]:
        oi = oj = pos[0]
        while oj < end and ot[oj] <= reach:           # file order, even where stamps step back
            oj += 1
        pos[0] = oj
        var = rec.odom_cov_m2
        return _gated(est, gate, ot[oi:oj], os_[oi:oj], ov[oi:oj], None if var is None else var[oi:oj])

    n = rec.stamps_ns.size
    # where the clock stepped back in both streams alike (a clock step, a source restart), each
    # stretch of samples goes with its own stretch of odometry
    steps, odom_steps = _steps_back(rec.stamps_ns), _steps_back(ot)
    ends = zip(np.r_[steps, n], np.r_[odom_steps, ot.size]) if steps.size == odom_steps.size \
        else [(n, ot.size)]
    b0 = 0
    for s_end, o_end in ends:
        for b0 in range(b0, s_end, block):
            b1 = min(s_end, b0 + block)
            out += odometry_up_to(int(rec.stamps_ns[b0:b1].max()), o_end)
            out += drive(est, cond.add(rec.stamps_ns[b0:b1], rec.accel[b0:b1]))
            if progress is not None:
                progress(b1, n)
        out += odometry_up_to(np.iinfo(np.int64).max, o_end)
        b0 = s_end
    out += drive(est, cond.finish())
    out += est.finish()
    est.est.conditioner = cond
    est.est.odometry_gate = gate
    return [b for b in out if b.x_m.size or b.defects or b.quality]


class Gathered:
    """The streaming estimator's calls from an offline driver, gathered into fewer, larger ones:
    the odometry messages the gate accepts and the conditioned samples are held, and given as one
    ``add_odometry_many`` then one ``add_samples`` once ``call_samples`` samples are held. The
    result is the estimator's for any interleaving of odometry and samples (to round-off:
    test_streaming_is_independent_of_block_size_and_interleaving); what depends on the order is
    not held: before a re-localisation, a restart, odometry below ``min_speed_mps`` (a standstill
    or a reversal, where the filter restarts at the resumption) and the end, the held calls are
    given first, the odometry that came after the last samples after them (what those samples
    were mapped without: the last point of a stretch). Stands in for the estimator in ``drive``
    and ``_gated`` (test_bad_input: the same profile and defects as one call per intake block)."""

    def __init__(self, est: StreamingEstimator, call_samples: int | None = None):
        self.est = est
        self.call_samples = OFFLINE_CALL_SAMPLES if call_samples is None else call_samples
        self.health = est.health
        self._odo: list[tuple] = []                    # odometry before the last samples held
        self._odo_after: list[tuple] = []              # and after them
        self._smp: list[tuple] = []
        self._n = 0

    def add_odometry_many(self, stamps_ns, chainage_m, speed_mps, variance_m2=None) -> list[ProfileBlock]:
        if np.size(speed_mps) and np.abs(speed_mps).min() < self.est.cfg.limits.min_speed_mps:
            return self.flush() + self.est.add_odometry_many(stamps_ns, chainage_m, speed_mps, variance_m2)
        self._odo_after.append((stamps_ns, chainage_m, speed_mps,
                                np.zeros(np.size(stamps_ns)) if variance_m2 is None else variance_m2))
        return []

    def add_samples(self, stamps_ns, accel, saturated=None) -> list[ProfileBlock]:
        self._odo += self._odo_after
        self._odo_after = []
        self._smp.append((np.asarray(stamps_ns, np.int64), np.asarray(accel, float),
                          np.zeros(np.shape(accel), bool) if saturated is None else np.asarray(saturated, bool)))
        self._n += len(stamps_ns)
        return self.flush() if self._n >= self.call_samples else []

    def relocalise(self, msgs) -> list[ProfileBlock]:
        return self.flush() + self.est.relocalise(msgs)

    def restart(self) -> list[ProfileBlock]:
        return self.flush() + self.est.restart()

    def finish(self) -> list[ProfileBlock]:
        return self.flush() + self.est.finish()

    def flush(self) -> list[ProfileBlock]:
        """Give what is held: the odometry, the samples, the odometry after them, each in one call."""
        out = []
        for held in (self._odo, self._smp, self._odo_after):
            if held:
                cols = [np.concatenate(col) for col in zip(*held)]
                out += self.est.add_samples(*cols) if held is self._smp else self.est.add_odometry_many(*cols)
        self._odo, self._smp, self._odo_after, self._n = [], [], [], 0
        return out


def _gated(est: StreamingEstimator, gate: OdometryGate, ot: np.ndarray, os_: np.ndarray, ov: np.ndarray,
           var: np.ndarray | None) -> list[ProfileBlock]:
    """Odometry messages through the gate into the estimator: the accepted ones together,
    with their pose.covariance[0] (a fix: chainage.py); a confirmed jump re-localises."""
    var = np.zeros(ot.size) if var is None else np.asarray(var, float)
    got, accepted = [], []                       # runs of accepted messages: (first, end) indices
    for verdict, i, j, msgs in gate.check_many(ot, os_, ov):
        if verdict == ODOM_ACCEPT:
            accepted.append((i, j))
        elif verdict == ODOM_ADOPT:
            got += _add_odometry(est, ot, os_, ov, var, accepted) + est.relocalise(msgs)
            accepted = []
    return got + _add_odometry(est, ot, os_, ov, var, accepted)


class Inexact(Exception):
    """The stream cannot give the whole-recording result (the caller reads the bag whole)."""


MAX_AHEAD_SAMPLES = 1 << 21       # samples held while waiting for the odometry's step back (~4 min)


class StreamFeed:
    """``feed_recording`` over a stream of ``StreamBatch``es: the same blocks of samples
    (counted from each stretch's start), the same odometry with each, in file order,
    holding only what is not yet fed. ``add`` a batch, ``finish`` at the end; ``sink``
    gets the ``ProfileBlock``s that carry anything, as they come.

    Where the clock steps back, ``feed_recording`` pairs the k-th step of the samples
    with the k-th of the odometry when both streams step back equally often; here the
    k-th stretch of samples ends at the k-th step back found in the samples and its
    odometry at the k-th found in the odometry (read ahead until it comes). That is
    the same whenever the counts agree at the end; ``finish`` raises ``Inexact``
    where they do not (or when the odometry's step never comes within
    ``MAX_AHEAD_SAMPLES``).
    """

    def __init__(self, est: StreamingEstimator, fs_Hz: float, n_channels: int, sink,
                 block: int = INTAKE_BLOCK_SAMPLES, call_samples: int | None = None):
        c = est.cfg
        self.base, self.sink, self.block = est, sink, block
        self.est = Gathered(est, call_samples)
        self.cond = InputConditioner.from_config(fs_Hz, n_channels, c.intake, c.limits)
        self.gate = OdometryGate(c.limits)
        self._st, self._acc = np.zeros(0, np.int64), np.zeros((0, n_channels))
        self._s0 = 0                                   # global index of _st[0]
        self._o = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0))
        self._o0 = 0
        self.b0 = 0                                    # next sample to feed (global)
        self.opos = 0                                  # next odometry message to feed (global)
        self.k = 0                                     # stretch
        self.steps: list[int] = []                     # global indices where the stamps step back
        self.odom_steps: list[int] = []
        self._last_s: int | None = None
        self._last_o: int | None = None
        self.ended = False
        self.samples_fed = 0

    def add(self, stamps_ns: np.ndarray, accel: np.ndarray, ot: np.ndarray, os_: np.ndarray, ov: np.ndarray,
            var: np.ndarray) -> None:
        if stamps_ns.size:
            self.steps += (self._back(stamps_ns, self._last_s) + self._s0 + self._st.size).tolist()
            self._last_s = int(stamps_ns[-1])
            self._st = np.concatenate([self._st, stamps_ns])
            self._acc = np.concatenate([self._acc, accel])
        if ot.size:
            self.odom_steps += (self._back(ot, self._last_o) + self._o0 + self._o[0].size).tolist()
            self._last_o = int(ot[-1])
            self._o = tuple(np.concatenate([a, b]) for a, b in zip(self._o, (ot, os_, ov, var)))
        self._run()

    @staticmethod
    def _back(st: np.ndarray, last: int | None) -> np.ndarray:
        if last is None:
            return _steps_back(st)
        return _steps_back(np.r_[last, st]) - 1

    def finish(self) -> None:
        self.ended = True
        self._run()
        if len(self.steps) != len(self.odom_steps):
            raise Inexact(f"the samples step back {len(self.steps)} time(s), the odometry "
                          f"{len(self.odom_steps)}")
        est = self.est
        self._emit(drive(est, self.cond.finish()))
        self._emit(est.finish())
        self.base.conditioner = self.cond
        self.base.odometry_gate = self.gate

    def _emit(self, blocks: list[ProfileBlock]) -> None:
        kept = [b for b in blocks if b.x_m.size or b.defects or b.quality]
        if kept:
            self.sink(kept)

    def _feed_odometry(self, j: int) -> None:
        a, b = self.opos - self._o0, j - self._o0
        if b > a:
            ot, os_, ov, var = (x[a:b] for x in self._o)
            self._emit(_gated(self.est, self.gate, ot, os_, ov, var))
        self.opos = j

    def _run(self) -> None:
        while True:
            n_s = self._s0 + self._st.size              # samples held up to (global)
            n_o = self._o0 + self._o[0].size
            s_end = self.steps[self.k] if self.k < len(self.steps) else (n_s if self.ended else None)
            o_end = self.odom_steps[self.k] if self.k < len(self.odom_steps) else (n_o if self.ended else None)
            if s_end is None or self.b0 < s_end:
                b1 = self.b0 + self.block if s_end is None else min(s_end, self.b0 + self.block)
                if b1 > n_s:
                    break                                # more samples to come
                st = self._st[self.b0 - self._s0:b1 - self._s0]
                reach = int(st.max())
                ot = self._o[0]
                j = self.opos
                cap = n_o if o_end is None else o_end
                while j < cap and ot[j - self._o0] <= reach:
                    j += 1
                if j == n_o and o_end is None:
                    break                                # odometry up to this block may still come
                self._feed_odometry(j)
                self._emit(drive(self.est, self.cond.add(st, self._acc[self.b0 - self._s0:b1 - self._s0])))
                self.samples_fed += b1 - self.b0
                self.b0 = b1
                continue
            if o_end is None:                            # the stretch's odometry ends at a step still to come
                if n_s - self.b0 > MAX_AHEAD_SAMPLES:
                    raise Inexact("the odometry did not step back with the samples")
                break
            self._feed_odometry(max(o_end, self.opos))
            if self.k >= len(self.steps):                # the last stretch: all fed
                break
            self.k += 1
        # what is fed is dropped
        ds, do = self.b0 - self._s0, self.opos - self._o0
        if ds > 65536 or ds == self._st.size:
            self._st, self._acc, self._s0 = self._st[ds:], self._acc[ds:], self.b0
        if do > 4096 or do == self._o[0].size:
            self._o, self._o0 = tuple(x[do:] for x in self._o), self.opos


def _steps_back(stamps_ns: np.ndarray, min_s: float = 0.5) -> np.ndarray:
    """Indices where stamps step back by more than min_s (not a late or repeated block)."""
    return np.flatnonzero(np.diff(stamps_ns) < -min_s * 1e9) + 1


def _add_odometry(est: StreamingEstimator, ot: np.ndarray, os_: np.ndarray, ov: np.ndarray, var: np.ndarray,
                  runs: list[tuple[int, int]]) -> list[ProfileBlock]:
    """The messages of the runs (index ranges of ot, os_, ov, var) to the estimator, in one call."""
    if not runs:
        return []
    sel = np.concatenate([np.arange(i, j) for i, j in runs]) if len(runs) > 1 else slice(*runs[0])
    return est.add_odometry_many(np.asarray(ot[sel], np.int64), np.asarray(os_[sel], float),
                                 np.asarray(ov[sel], float), var[sel])


def csv_rows(row_fmt: str, arr: np.ndarray) -> str:
    """Rows of a numeric CSV: the bytes of ``row_fmt % row`` per row (``io/csvfmt``, vectorised)."""
    return csvfmt.rows(row_fmt, arr)


def write_csv(path: Path, header: str, row_fmt: str, arr: np.ndarray) -> None:
    path.write_text(header + "\n" + csv_rows(row_fmt, arr))


class CsvOut:
    """A numeric CSV written as its rows come, formatted ``CSV_BATCH_ROWS`` at a time
    (``csvfmt`` costs per call as much as per row below a few thousand rows)."""

    def __init__(self, path: Path, header: str, row_fmt: str):
        self._f = open(path, "w")
        self._f.write(header + "\n")
        self.row_fmt = row_fmt
        self._rows: list[np.ndarray] = []
        self._n = 0

    def add(self, rows: np.ndarray) -> None:
        self._rows.append(rows)
        self._n += rows.shape[0]
        if self._n >= CSV_BATCH_ROWS:
            self.flush()

    def flush(self) -> None:
        if self._rows:
            self._f.write(csv_rows(self.row_fmt, np.concatenate(self._rows) if len(self._rows) > 1
                                   else self._rows[0]))
            self._rows, self._n = [], 0

    def close(self) -> None:
        self.flush()
        self._f.close()

    def abort(self) -> None:
        self._f.close()


CSV_BATCH_ROWS = 8192            # ~330 m of profile at 0.04 m
PROFILE_CSV = ("chainage_m,left_m,right_m,left_sigma_m,right_sigma_m,valid", "%.6f,%.9e,%.9e,%.3e,%.3e,%d")
TRUTH_CSV = ("chainage_m,left_m,right_m", "%.6f,%.9e,%.9e")


def profile_rows(prof: ProfileBlock) -> np.ndarray:
    return np.column_stack([prof.x_m, prof.left_m, prof.right_m, prof.left_sigma_m, prof.right_sigma_m,
                            prof.valid_mask])


def write_profile_csv(path: Path, prof: ProfileBlock) -> None:
    write_csv(path, *PROFILE_CSV, profile_rows(prof))


DEFECTS_HEADER = "chainage_m,rail,kind,amplitude_mm,length_m,score,level,confidence,alt_kind,resolved,fit,seen_mm"


def defect_line(d: dict) -> str:
    """One row of defects.csv (detection/defects.py's record; the truth's lack level, confidence, fit)."""
    return (f"{d['chainage_m']:.3f},{d['rail']},{d['kind']},{d['amplitude_mm']:.4f},{d['length_m']:.3f},"
            f"{d['score']:.3f},{d.get('level', '')},{d.get('confidence', 1.0):.3f},{d.get('alt_kind', '')},"
            f"{int(d.get('resolved', True))},{d.get('fit', 1.0):.3f},{d.get('seen_mm', d['amplitude_mm']):.4f}")


def write_defects_csv(path: Path, defects: list[dict]) -> None:
    bounds = bool(defects) and all("depth_pm_mm" in d for d in defects)   # uncertainty.py, last columns
    lines = [DEFECTS_HEADER + (",depth_pm_mm,location_pm_m" if bounds else "")]
    lines += [defect_line(d) + (f",{d['depth_pm_mm']:.4f},{d['location_pm_m']:.3f}" if bounds else "")
              for d in defects]
    path.write_text("\n".join(lines) + "\n")


def write_quality_csv(path: Path, segments: list[dict]) -> None:
    bounds = bool(segments) and all("left_sd_pm_mm" in q for q in segments)   # uncertainty.py, last columns
    lines = ["start_m,end_m,left_sd_mm,right_sd_mm,coverage,complete"
             + (",left_sd_pm_mm,right_sd_pm_mm" if bounds else "")]
    lines += [f"{q['start_m']:.1f},{q['end_m']:.1f},{q['left_sd_mm']:.4f},{q['right_sd_mm']:.4f},"
              f"{q['coverage']:.3f},{int(q['complete'])}"
              + (f",{q['left_sd_pm_mm']:.4f},{q['right_sd_pm_mm']:.4f}" if bounds else "") for q in segments]
    path.write_text("\n".join(lines) + "\n")


def write_truth_csv(path: Path, x_m: np.ndarray, rec: Recording) -> None:
    """Ground truth on the estimate's grid (for the report); the true defects follow in truth_defects.csv."""
    write_csv(path, *TRUTH_CSV, np.column_stack([x_m, rec.truth_at("left", x_m), rec.truth_at("right", x_m)]))
    write_truth_defects(path, rec.truth_defects)


def write_truth_defects(truth_csv: Path, defects: list[dict]) -> None:
    write_defects_csv(truth_csv.with_name("truth_defects.csv"), [{**d, "score": 1.0} for d in defects])


class _BagOut:
    """The estimator's topics: roughness/profile blocks and roughness/defects as they became final."""

    def __init__(self, path: Path, half_gauge_m: float):
        self.bw = BagWriter(path, overwrite=True)
        self.bw.add_topic(m.PROFILE_TOPIC, m.POINTCLOUD2, qos(depth=100))
        self.bw.add_topic(m.DEFECTS_TOPIC, m.DIAGNOSTIC_ARRAY, qos(depth=100))
        self.half_gauge, self.last = half_gauge_m, 0

    def add(self, b: ProfileBlock) -> None:
        if b.x_m.size:
            self.last = st = int(b.final_stamp_ns.max())
            self.bw.write(m.PROFILE_TOPIC, st, m.encode_rails(st, b.x_m, b.left_m, b.right_m, self.half_gauge,
                                                              b.left_sigma_m, b.right_sigma_m, b.valid_mask))
        if b.defects:
            self.bw.write(m.DEFECTS_TOPIC, self.last, m.encode_defects(self.last, b.defects))


def write_estimate_bag(path: Path, blocks: list[ProfileBlock], half_gauge_m: float) -> None:
    out = _BagOut(path, half_gauge_m)
    try:
        for b in blocks:
            out.add(b)
    except BaseException:
        out.bw.abort()
        raise
    out.bw.close()


def score_defects(defects: list[dict], truth_defects: list[dict], x_ends: tuple[float, float],
                  margin_m: float) -> dict:
    """Defect matching (evaluation.md) over the judged chainage (the detector skips the ends)."""
    from ..evaluation.defect_scoring import match_defects      # scoring only (--processes 2: the second's)
    lo, hi = x_ends[0] + margin_m, x_ends[1] - margin_m
    truth = [d for d in truth_defects if lo <= d["chainage_m"] <= hi]
    res = match_defects(defects, truth, length_km=(hi - lo) / 1000)
    res.pop("pairs")
    return res


def score_recording(rec: Recording, prof: ProfileBlock) -> dict:
    from ..evaluation.scoring import score_profile
    return {rail: score_profile(prof.x_m, getattr(prof, f"{rail}_m"), rec.truth_x_m,
                                getattr(rec, f"truth_{rail}_m"), valid=prof.valid_mask) for rail in ("left", "right")}


@dataclass
class RunInput:
    """What the summary says of the input (from a ``Recording`` or a ``BagStream``)."""

    input_form: str
    duration_s: float
    fs_Hz: float
    samples: int
    notes: list[str]
    truncated: bool
    damaged: bool
    first_ns: int | None
    speed_range: list[float] | None
    odom_ends: tuple[float, float] | None
    truth_ends: tuple[float, float] | None
    truth_defects: list[dict]

    @classmethod
    def of_recording(cls, rec: Recording) -> "RunInput":
        v, s = rec.odom_speed_mps, rec.odom_chainage_m
        return cls(rec.input_form, rec.duration_s, rec.fs_Hz, int(rec.stamps_ns.size), rec.notes, rec.truncated,
                   rec.damaged, int(rec.stamps_ns[0]) if rec.stamps_ns.size else None,
                   [float(v.min()), float(v.max())] if v.size else None,
                   (float(s[0]), float(s[-1])) if s.size else None,
                   (float(rec.truth_x_m[0]), float(rec.truth_x_m[-1])) if rec.has_truth else None, rec.truth_defects)

    @classmethod
    def of_stream(cls, bs: BagStream) -> "RunInput":
        return cls(bs.input_form, bs.duration_s, bs.fs_Hz(), bs.samples, bs.notes, bs.raw.truncated,
                   bool(bs.raw.damage), bs.first_ns, bs.speed_range,
                   (bs.odom_first[0], bs.odom_last[0]) if bs.odom_first else None,
                   (bs.truth_first_x, bs.truth_last_x) if bs.has_truth else None, bs.truth_defects)


@dataclass
class ProfileFacts:
    """What the summary says of the profile: points, invalid points, first and last chainage."""

    points: int
    invalid: int
    ends: tuple[float, float] | None


def _prepare(bag: str, modes, vehicle, params, method, track, fs_Hz: float, n_channels: int, notes: list[str]):
    """The settings and the estimator (timed); the notes get what the bag's scenario gives."""
    cfg = load_params(params)
    if method is not None:
        cfg.method = method
    t0 = time.perf_counter()
    veh, est, info = build_estimator(vehicle, modes, fs_Hz, cfg, track=track)
    given = simulation_config(bag).get("estimator_given") or {}
    if given.get("track") and not track:
        notes.append(f"the bag's scenario gives the estimator the track {given['track']!r}; none was given "
                     f"(--track): estimated on a rigid track")
    if len(veh.sensor_names) != n_channels or veh.sensor_names != list(m.CHANNELS):
        raise ValueError(f"vehicle {veh.source} has channels {veh.sensor_names}, the bag {list(m.CHANNELS)}")
    return cfg, veh, est, info, time.perf_counter() - t0


def run_estimate(bag: str, out: str, modes: int | None = 16, vehicle: str | None = None,
                 params: str | None = None, overwrite: bool = False, progress=None,
                 method: str | None = None, track: str | None = None, processes: str | int = PROCESSES) -> dict:
    """The whole command as a stream: read, estimate, detect, write and score as the data
    come (memory does not grow with the recording); returns the summary (also written to
    summary.json). Where the stream cannot give exactly what the whole-recording run
    gives (``BagStream.inexact``, ``Inexact``, a sample rate the first seconds misjudge)
    or the bag is refused, the bag is read whole (``run_estimate_whole``): the same
    result, in memory that grows with the recording.

    ``processes``: 1, 2 (the outputs in a second process, ``split.py``: the same bytes) or
    'auto' (``split.processes_for``: 2 on a long recording where >= 2 cores are free to use)."""
    from .split import OutputsProcessDied, processes_for
    out_dir = output_folder(out, overwrite)
    args = (bag, modes, vehicle, params, method, track)
    duration_s = _metadata_duration_s(Path(bag)) if processes == "auto" else None   # only 'auto' needs it
    n_proc = processes_for(processes, duration_s)
    try:
        return _run_stream(out_dir, *args, progress=progress, processes=n_proc)
    except (OutputsProcessDied, KeyboardInterrupt):
        _clear(out_dir)                                  # nothing half-written is left
        raise
    except Exception as exc:  # noqa: BLE001 - a refused or odd bag: the whole reading decides (and says why)
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    _clear(out_dir)
    return run_estimate_whole(out_dir, *args, progress=progress, read=f"whole ({why})")


OUTPUT_FILES = ("profile.csv", "defects.csv", "quality.csv", "truth.csv", "truth_defects.csv", "summary.json")


def _clear(out_dir: Path) -> None:
    """What a stream that gave up had written."""
    import shutil
    for f in OUTPUT_FILES:
        (out_dir / f).unlink(missing_ok=True)
    if (out_dir / "estimate_bag").is_dir():
        shutil.rmtree(out_dir / "estimate_bag")
    for d in out_dir.glob(".estimate_bag.*.partial"):   # a writer that was killed (io/bags.py BagWriter)
        shutil.rmtree(d, ignore_errors=True)


def _run_stream(out_dir: Path, bag, modes, vehicle, params, method, track, progress=None, processes: int = 1
                ) -> dict:
    """``run_estimate`` over a ``BagStream``; raises (``Inexact`` or the bag's error) where it
    cannot give the whole run's result: as soon as a batch shows it (the first reason found
    in file order), else at the end (the sample rate, the steps back, the bag's own errors).
    ``processes`` 2: the outputs in a second process (``split.py``), forked first, before the
    bag and the model are in memory (its copy of this process is the smaller)."""
    args = (out_dir, bag, modes, vehicle, params, method, track, progress)
    if processes != 2:
        return _stream(*args)
    from .split import OutputsProcess
    second = OutputsProcess(EstimateOutputs)
    try:
        return _stream(*args, second=second)
    finally:
        second.abort()                                   # (done already where it finished)


def _stream(out_dir: Path, bag, modes, vehicle, params, method, track, progress=None, second=None) -> dict:
    t0 = time.perf_counter()
    stream = BagStream(bag)
    batches = stream.batches()
    head: list[StreamBatch] = []
    for b in batches:                                   # up to the first samples: the sample rate
        head.append(b)
        if b.stamps_ns.size >= 2:
            break
    first = next((b.stamps_ns for b in head if b.stamps_ns.size >= 2), None)
    if first is None:
        raise Inexact("fewer than 2 axle-box samples")
    fs = float(1e9 / np.median(np.diff(first)))
    notes: list[str] = []
    cfg, veh, est, info, t_build = _prepare(bag, modes, vehicle, params, method, track, fs,
                                            head[-1].accel.shape[1], notes)
    outs_args = (out_dir, veh.half_gauge_m, cfg, m.TRUTH_PROFILE_TOPIC in stream.raw.topics or stream.raw.truncated)
    outs = EstimateOutputs(*outs_args) if second is None else second.start(*outs_args)
    try:
        feed = StreamFeed(est, fs, head[-1].accel.shape[1], outs.add)
        for b in itertools.chain(head, batches):
            outs.add_truth(b.truth_x_m, b.truth_left_m, b.truth_right_m)
            feed.add(b.stamps_ns, b.accel, b.odom_stamps_ns, b.odom_chainage_m, b.odom_speed_mps, b.odom_cov_m2)
            if stream.inexact or outs.inexact:           # a fact no later batch undoes: stop reading now
                raise Inexact((stream.inexact + outs.inexact)[0])
            if progress is not None:
                progress(stream.raw.bytes_done, max(stream.raw.file_size, 1))
        feed.finish()
        outs.drain()
        why = stream.inexact + outs.inexact
        if stream.fs_Hz() != fs:
            why.append(f"the sample rate is {stream.fs_Hz()!r} Hz, not {fs!r} as the first seconds said")
        if why:
            raise Inexact(why[0])
        t_run = time.perf_counter() - t0 - t_build
        run_in = RunInput.of_stream(stream)
        run_in.notes = run_in.notes + notes
        prof, truth_part = outs.finish(est, run_in)
    except BaseException:
        outs.abort()
        raise
    if progress is not None:
        progress(stream.raw.file_size, stream.raw.file_size)
    return _summary(out_dir, bag, run_in, est, info, params, cfg, veh, prof, outs.defects, outs.quality,
                    t_build, t_run, truth_part, "stream", rss_others_MB=getattr(outs, "peak_rss_MB", 0.0),
                    processes=1 if second is None else 2)


def run_estimate_whole(out_dir: Path, bag: str, modes: int | None = 16, vehicle: str | None = None,
                       params: str | None = None, method: str | None = None, track: str | None = None,
                       progress=None, read: str = "whole") -> dict:
    """The command over the bag read whole (``load_recording``): the reference of the stream."""
    rec = load_recording(bag)
    t0 = time.perf_counter()
    cfg, veh, est, info, t_build = _prepare(bag, modes, vehicle, params, method, track, rec.fs_Hz,
                                            rec.accel.shape[1], rec.notes)
    blocks = feed_recording(rec, est, progress=progress)
    t_run = time.perf_counter() - t0 - t_build
    prof = ProfileBlock.concat(blocks)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_profile_csv(out_dir / "profile.csv", prof)
    write_defects_csv(out_dir / "defects.csv", prof.defects)
    write_quality_csv(out_dir / "quality.csv", prof.quality)
    if rec.has_truth and prof.x_m.size:
        write_truth_csv(out_dir / "truth.csv", prof.x_m, rec)
    write_estimate_bag(out_dir / "estimate_bag", blocks, veh.half_gauge_m)
    facts = ProfileFacts(int(prof.x_m.size), int((~prof.valid_mask).sum()),
                         (float(prof.x_m[0]), float(prof.x_m[-1])) if prof.x_m.size else None)
    truth_part = {}
    if rec.has_truth and prof.x_m.size > 100:
        try:
            truth_part["scores"] = score_recording(rec, prof)
        except ValueError as exc:
            truth_part["scores"] = {"error": str(exc)}
        truth_part["defect_scores"] = score_defects(prof.defects, rec.truth_defects, facts.ends,
                                                    cfg.detector.margin_m)
        truth_part["track_quality_truth"] = quality_of(prof.x_m, rec.truth_at("left", prof.x_m),
                                                       rec.truth_at("right", prof.x_m), cfg.dx_m,
                                                       cfg.quality.segment_m or QualityConfig.segment_m)
    return _summary(out_dir, bag, RunInput.of_recording(rec), est, info, params, cfg, veh, facts, prof.defects,
                    prof.quality, t_build, t_run, truth_part, read)


def _summary(out_dir: Path, bag, run_in: RunInput, est, info, params, cfg, veh, prof: ProfileFacts,
             defects: list[dict], quality: list[dict], t_build: float, t_run: float, truth_part: dict,
             read: str, rss_others_MB: float = 0.0, processes: int = 1) -> dict:
    """summary.json (docs/interfaces.md), written and returned."""
    faults = _faults(est)
    notes = run_in.notes + poor_data_notes(run_in.fs_Hz, prof.points) + fault_notes(faults, run_in.fs_Hz)
    lost_s = None
    if run_in.truncated:
        meta_s = _metadata_duration_s(Path(bag))
        lost_s = None if meta_s is None else max(0.0, meta_s - run_in.duration_s)
    summary = {
        "train_track_monitor": __version__, "python": platform.python_version(), "numpy": np.__version__,
        "bag": str(bag), "input": run_in.input_form, "duration_s": run_in.duration_s, "fs_Hz": run_in.fs_Hz,
        "samples": run_in.samples, "input_faults": faults,
        "estimator": info, "params_file": params, "notes": notes,
        "truncated": run_in.truncated, "seconds_lost": lost_s, "damaged": run_in.damaged,
        "profile_points": prof.points,
        "profile_points_invalid": prof.invalid,   # while the filter settled after a (re)start
        "chainage_m": list(prof.ends) if prof.ends else None,
        "timing": {"build_s": t_build, "estimate_s": t_run, "cores": _cores(),
                   # data seconds per wall second: > 1 is faster than real time (docs/interfaces.md)
                   "real_time_factor": run_in.duration_s / max(t_run, 1e-9),
                   "read": read,                        # the bag as a stream, or whole (and why)
                   "processes": processes,              # 2: the outputs in a second process (split.py)
                   # the peak resident set of each process, added (the second's from its rusage)
                   "peak_rss_MB": peak_rss_MB() + rss_others_MB},
        "defects": defects,
        "track_quality": quality,
        "nis_mean": _nis(est),
        "run": _run_facts(run_in, prof, veh, cfg, getattr(est, "detector", None)),
        "chainage": est.chain.summary() if est.chain is not None else None,
        "sensor_health": est.health.report() if est.health is not None else None,
        **truth_part,
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True, default=_json))
    return summary


class EstimateOutputs:
    """profile.csv, quality.csv, defects.csv and the estimate bag as the profile becomes
    final (only the defect and quality lists are kept, as the summary lists them); with
    ground truth also truth.csv (the truth on the estimate's grid, once the truth read
    has passed it), the scores (``evaluation/streaming_scores.RailScore`` per rail) and the
    truth's quality index. ``inexact`` says where this cannot be the whole run's result
    (then the caller reads the bag whole)."""

    def __init__(self, out_dir: Path, half_gauge_m: float, cfg, truth: bool = True):
        """``truth``: the bag declares a truth topic (profile points wait for it)."""
        from ..evaluation.streaming_scores import RailScore
        self.dir, self.cfg = out_dir, cfg
        out_dir.mkdir(parents=True, exist_ok=True)
        self._profile = CsvOut(out_dir / "profile.csv", *PROFILE_CSV)
        self._bag = _BagOut(out_dir / "estimate_bag", half_gauge_m)
        self.defects: list[dict] = []
        self.quality: list[dict] = []
        self.points = self.invalid = 0
        self.ends: list[float] | None = None
        self.inexact: list[str] = []
        self._monotone = True
        # ground truth, joined to the profile once the truth read has passed it
        self._truth_x = self._truth_l = self._truth_r = np.zeros(0)
        self._truth_seen = False
        self._expect_truth, self._given_up = truth, False
        self._waiting: list[ProfileBlock] = []
        self._to_score: list[tuple] = []
        self._to_score_n = 0
        self._truth_csv = None
        self.scores = {"left": RailScore(), "right": RailScore()}
        self.truth_quality = QualityIndex(cfg.dx_m, cfg.quality.segment_m or QualityConfig.segment_m)

    # ------------------------------------------------------------- profile
    def add(self, blocks: list[ProfileBlock]) -> None:
        for b in blocks:
            self._bag.add(b)
            if b.x_m.size:
                self._profile.add(profile_rows(b))
                self.points += b.x_m.size
                self.invalid += int((~b.valid_mask).sum())
                if self._monotone and (self.ends is not None and not b.x_m[0] > self.ends[1]
                                       or np.any(np.diff(b.x_m) <= 0)):
                    self._monotone = False
                    self.inexact.append("the profile's chainage does not increase")
                first = float(b.x_m[0]) if self.ends is None else self.ends[0]
                self.ends = [first, float(b.x_m[-1])]
                self._waiting.append(b)
            self.defects += b.defects
            self.quality += b.quality
        self._join(final=False)

    # --------------------------------------------------------------- truth
    def add_truth(self, x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray) -> None:
        if not x_m.size:
            return
        self._truth_seen = True
        self._truth_x = np.r_[self._truth_x, x_m]
        self._truth_l = np.r_[self._truth_l, left_m]
        self._truth_r = np.r_[self._truth_r, right_m]
        self._join(final=False)

    def _join(self, final: bool) -> None:
        """Profile points the truth read covers (all at the end): truth.csv, scores, the truth's quality."""
        if not self._truth_seen:
            if final or not self._expect_truth or sum(b.x_m.size for b in self._waiting) > MAX_WAITING:
                self._given_up = self._given_up or bool(self._waiting) and not final
                self._waiting = []                       # no truth (yet): none is held for it
            return
        if self._given_up:
            self.inexact.append("the truth came after the profile")
            return
        while self._waiting and (final or self._waiting[0].x_m[-1] <= self._truth_x[-1]):
            b = self._waiting.pop(0)
            if b.x_m[0] < self._truth_x[0] and self._truth_dropped:
                self.inexact.append("the profile went back behind the truth kept")
            tl = np.interp(b.x_m, self._truth_x, self._truth_l)
            tr = np.interp(b.x_m, self._truth_x, self._truth_r)
            if self._truth_csv is None:
                self._truth_csv = CsvOut(self.dir / "truth.csv", *TRUTH_CSV)
            self._truth_csv.add(np.column_stack([b.x_m, tl, tr]))
            self._to_score.append((b.x_m, b.left_m, b.right_m, b.valid_mask, tl, tr))
            self._to_score_n += b.x_m.size
        if self._to_score and (final or self._to_score_n >= SCORE_BATCH_POINTS):
            x, left, right, valid, tl, tr = (np.concatenate(c) for c in zip(*self._to_score))
            self._to_score, self._to_score_n = [], 0
            self.scores["left"].add(x, left, tl, valid)     # band filters cost per call: long batches
            self.scores["right"].add(x, right, tr, valid)
            self.truth_quality.add(x, tl, tr)
        if sum(b.x_m.size for b in self._waiting) > MAX_WAITING:
            self.inexact.append("the profile ran too far ahead of the truth")
            self._waiting = []
        # truth no later profile point needs: all but the pair bracketing the oldest waiting point
        nxt = self._waiting[0].x_m[0] if self._waiting else (self.ends[1] if self.ends else -np.inf)
        drop = max(0, int(np.searchsorted(self._truth_x, nxt)) - 2)
        if drop > 65536:
            self._truth_x, self._truth_l, self._truth_r = (a[drop:] for a in (self._truth_x, self._truth_l,
                                                                              self._truth_r))
            self._truth_dropped = True

    _truth_dropped = False

    def finish(self, est: StreamingEstimator, run_in: RunInput) -> tuple[ProfileFacts, dict]:
        """Close the files: defects.csv and quality.csv, truth_defects.csv; the
        summary's truth part (scores, defect matching, truth quality)."""
        self._join(final=True)
        self._profile.close()
        self._bag.bw.close()
        write_defects_csv(self.dir / "defects.csv", self.defects)
        write_quality_csv(self.dir / "quality.csv", self.quality)
        facts = ProfileFacts(self.points, self.invalid, tuple(self.ends) if self.ends else None)
        out: dict = {}
        if self._truth_csv is None:
            return facts, out
        self._truth_csv.close()
        write_truth_defects(self.dir / "truth.csv", run_in.truth_defects)
        if self.points > 100:
            try:
                out["scores"] = {rail: sc.result() for rail, sc in self.scores.items()}
            except ValueError as exc:
                out["scores"] = {"error": str(exc)}
            out["defect_scores"] = score_defects(self.defects, run_in.truth_defects, facts.ends,
                                                 self.cfg.detector.margin_m)
            self.truth_quality.finish()
            out["track_quality_truth"] = self.truth_quality.segments
        return facts, out

    def drain(self) -> None:
        """All that was added is done (``split.OutputsProcess`` waits for its second process here)."""

    def abort(self) -> None:
        self._profile.abort()
        if self._truth_csv is not None:
            self._truth_csv.abort()
        self._bag.bw.abort()


MAX_WAITING = 250_000          # profile points held for the truth to catch up (10 km at 0.04 m)
SCORE_BATCH_POINTS = 50_000    # joined points scored together (2 km at 0.04 m)


def _nis(est: StreamingEstimator) -> float | None:
    """The filter's mean normalised innovation squared per channel (docs/evaluation.md); None without one."""
    nis = getattr(est.filter, "nis", None)
    return float(nis) if nis is not None and np.isfinite(nis) else None


def _faults(est: StreamingEstimator) -> dict:
    """What the input conditioning did (the same counters the node publishes)."""
    cond = getattr(est, "conditioner", None)
    if cond is None:
        return {}
    c = cond.count
    g = est.odometry_gate.count
    return {"rows_nonfinite": c.nonfinite, "values_saturated": c.saturated, "values_silenced": c.silenced,
            "samples_interpolated": cond.repair.interpolated, "holes_filled": c.gaps, "long_gaps": c.long_gaps,
            "filter_restarts": est.restarts, "rows_with_a_dead_channel": est.samples_skipped,
            "samples_duplicated": c.duplicated, "samples_out_of_order": c.out_of_order,
            "samples_future": c.future, "stamp_resyncs": c.resyncs, "stamp_jumps": c.jumps,
            "odom_nonfinite": g.nonfinite, "odom_implausible_speed": g.implausible_speed, "odom_stale": g.stale,
            "odom_outliers": g.jumps, "relocalisations": est.relocalisations, "chainage_gaps": est.chainage_gaps,
            "standstill_restarts": est.standstill_restarts,
            **{f"samples_unmapped_{k}": v for k, v in est.unmapped.items()}}


def poor_data_notes(fs_Hz: float, points: int) -> list[str]:
    """Where the data cannot give a meaningful profile, say so."""
    notes = []
    fs = MODEL["fs_Hz"]
    if not fs.low <= fs_Hz <= fs.high:
        notes.append(f"the data are too poor: sampled at {fs_Hz:.3g} Hz, outside the {fs.low:g}-{fs.high:g} Hz "
                     f"the estimator is made for (the node refuses it); the profile is not meaningful")
    if not points:
        notes.append("no profile: the data are too short, too slow or too sparse for a single final point")
    return notes


def fault_notes(faults: dict, fs_Hz: float) -> list[str]:
    """One line per kind of fault that was dropped or worked around (what the node counts)."""
    f = faults
    notes = []
    if f.get("samples_duplicated") or f.get("samples_out_of_order"):
        notes.append(f"{f['samples_duplicated']} duplicated and {f['samples_out_of_order']} out-of-order "
                     f"axle-box samples dropped")
    if f.get("samples_future"):
        notes.append(f"{f['samples_future']} axle-box samples stamped too far ahead dropped")
    if f.get("stamp_jumps"):
        notes.append(f"axle-box stamps jumped ahead {f['stamp_jumps']} time(s), confirmed by the stream: "
                     f"a long gap each, the filter restarts")
    if f.get("stamp_resyncs"):
        notes.append(f"axle-box stamps stepped back {f['stamp_resyncs']} time(s): resynchronised, filter restarted")
    odom = {k: f.get(f"odom_{k}", 0) for k in ("nonfinite", "implausible_speed", "stale", "outliers")}
    if any(odom.values()):
        notes.append("odometry dropped: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in odom.items() if v))
    if f.get("relocalisations"):
        notes.append(f"odometry moved {f['relocalisations']} time(s) (a confirmed chainage jump, clock step or "
                     f"source restart): the profile restarts at each")
    if f.get("standstill_restarts"):
        notes.append(f"motion resumed {f['standstill_restarts']} time(s) after a standstill or reversal: "
                     f"the filter restarts there")
    for kind, what in (("slow", "below the minimum speed (standstill)"), ("reversing", "reversing"),
                       ("before_odometry", "before the odometry"),
                       ("waited_too_long", "waiting too long for odometry")):
        n = f.get(f"samples_unmapped_{kind}", 0)
        if n:
            notes.append(f"{n} samples ({n / fs_Hz:.1f} s) {what}: not mapped to the profile")
    return notes


def _json(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o).__name__)


def _cores() -> int:
    import os
    return os.cpu_count() or 1


def _metadata_duration_s(path: Path) -> float | None:
    try:
        from ..io.yamlio import load_yaml
        info = load_yaml((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return info["duration"]["nanoseconds"] * 1e-9
    except (OSError, ValueError, KeyError, TypeError):   # no or odd metadata: the loss is unknown
        return None


def _run_facts(run_in: RunInput, prof: ProfileFacts, veh, cfg, detector=None) -> dict:
    """What the report needs to say what was run: dates, train, speeds, direction, the
    chainage judged, the detection thresholds and the severity limits."""
    import datetime as dt
    utc = dt.timezone.utc
    d = cfg.detector
    ends = run_in.odom_ends
    return {"estimated_utc": dt.datetime.now(utc).isoformat(timespec="seconds"),
            "recorded_utc": dt.datetime.fromtimestamp(run_in.first_ns * 1e-9, utc).isoformat(timespec="seconds")
            if run_in.first_ns is not None else None,
            "train": next((n.split(":", 1)[1].strip() for n in run_in.notes if n.lower().startswith("train:")),
                          None),
            "vehicle": veh.name, "wheel_radius_m": veh.wheel_radius_m,
            "wheelbase_span_m": float(veh.wheel_delay_m.max()),
            "speed_kmh": [3.6 * v for v in run_in.speed_range] if run_in.speed_range else None,
            "direction": ("increasing chainage" if ends[1] >= ends[0] else "decreasing chainage") if ends else None,
            "odometry_chainage_m": list(ends) if ends else None,
            "truth_chainage_m": list(run_in.truth_ends) if run_in.truth_ends else None,
            "judged_chainage_m": [prof.ends[0] + d.margin_m, prof.ends[1] - d.margin_m] if prof.ends else None,
            "detector": {"threshold": d.threshold, "min_amplitude_mm": d.min_amplitude_mm, "margin_m": d.margin_m,
                         "dx_m": cfg.dx_m, "squats_resolved": cfg.dx_m * 4 <= 0.08},
            "limits": (detector.limits if detector is not None else load_limits(d.limits_file or None)).as_dict()}
