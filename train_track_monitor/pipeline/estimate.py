"""``train-track-monitor estimate``: the streaming estimator over a bag, faster than real time.

Writes profile.csv, defects.csv, summary.json and an output bag of the
estimator's topics into DIR; scores the estimate when the bag holds truth.
"""
from __future__ import annotations

import itertools
import json
import platform
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..io import messages as m
from ..io.bags import BagWriter, qos
from .outputs import output_folder
from ..estimation.intake import InputConditioner, drive
from ..estimation.setup import build_estimator, load_params
from ..estimation.streaming import ProfileBlock, StreamingEstimator
from .recording import BagStream, Recording, StreamBatch, simulation_config
from ..detection.quality import QualityConfig, QualityIndex
from ..detection.limits import load_limits
from ..evaluation.defect_scoring import match_defects
from ..evaluation.streaming_scores import RailScore


def feed_recording(rec: Recording, est: StreamingEstimator, block: int = 500, progress=None) -> list[ProfileBlock]:
    """Drive the streaming estimator with a recording (all arrays at once); see ``feed_stream``."""
    out: list[ProfileBlock] = []
    batch = StreamBatch(rec.stamps_ns, rec.accel, rec.odom_stamps_ns, rec.odom_chainage_m, rec.odom_speed_mps,
                        *(np.zeros(0),) * 3)
    feed_stream([batch], est, out.extend, block, None if progress is None else
                (lambda done: progress(done, rec.stamps_ns.size)))
    return out


def feed_stream(batches, est: StreamingEstimator, sink, block: int = 500, progress=None,
                max_wait_samples: int = 60_000) -> None:
    """Drive the streaming estimator with ``StreamBatch``es: odometry and sample blocks
    in stamp order, as the node receives them, through the same ``InputConditioner``
    as the node (holes, NaN, saturation, dead channels); ``sink`` gets the
    ``ProfileBlock``s that carry anything, as they come.

    Samples go in blocks of ``block`` (boundaries counted from the first sample),
    each after the odometry up to its last stamp; a block waits until the odometry
    read has passed it (or ``max_wait_samples`` wait: odometry stopped), so the
    result does not depend on how the bag's messages were batched.
    """
    cond = InputConditioner.from_config(est_fs_Hz(est), len(est.delay), est.cfg.intake)
    est.conditioner = cond
    st_buf, a_buf = np.zeros(0, np.int64), np.zeros((0, len(est.delay)))
    odom = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    done = 0

    def emit(blocks: list[ProfileBlock]) -> None:
        kept = [b for b in blocks if b.x_m.size or b.defects or b.quality]
        if kept:
            sink(kept)

    def run_blocks(final: bool) -> None:
        nonlocal st_buf, a_buf, odom, done
        i = 0
        while st_buf.size - i >= block or (final and i < st_buf.size):
            j = min(st_buf.size, i + block)
            end = st_buf[j - 1]
            if not final and (not odom[0].size or odom[0][-1] <= end) and st_buf.size - i < max_wait_samples:
                break                                   # odometry up to this block may still come
            oj = int(np.searchsorted(odom[0], end, side="right"))
            if oj:
                emit(est.add_odometry_many(*(o[:oj] for o in odom)))
                odom = tuple(o[oj:] for o in odom)
            emit(drive(est, cond.add(st_buf[i:j], a_buf[i:j])))
            done += j - i
            i = j
            if progress is not None:
                progress(done)
        st_buf, a_buf = st_buf[i:], a_buf[i:]

    for b in batches:
        if b.odom_stamps_ns.size:
            odom = tuple(np.concatenate([o, n]) for o, n in
                         zip(odom, (b.odom_stamps_ns, b.odom_chainage_m, b.odom_speed_mps)))
        if b.stamps_ns.size:
            st_buf = np.concatenate([st_buf, b.stamps_ns])
            a_buf = np.vstack([a_buf, b.accel])
        run_blocks(final=False)
    run_blocks(final=True)
    emit(est.add_odometry_many(*odom))
    emit(drive(est, cond.finish()))
    emit(est.finish())


def est_fs_Hz(est: StreamingEstimator) -> float:
    return 1.0 / est.model.dt


def csv_rows(row_fmt: str, arr: np.ndarray) -> str:
    """Rows of a numeric CSV in one formatting pass (what np.savetxt does row by row)."""
    return ((row_fmt + "\n") * arr.shape[0]) % tuple(arr.ravel()) if arr.size else ""


PROFILE_CSV = ("chainage_m,left_m,right_m,left_sigma_m,right_sigma_m", "%.6f,%.9e,%.9e,%.3e,%.3e")
TRUTH_CSV = ("chainage_m,left_m,right_m", "%.6f,%.9e,%.9e")
DEFECTS_HEADER = "chainage_m,rail,kind,amplitude_mm,length_m,score,level,confidence,alt_kind,resolved,fit,seen_mm"
QUALITY_HEADER = "start_m,end_m,left_sd_mm,right_sd_mm,coverage,complete"


def defect_line(d: dict) -> str:
    """One row of defects.csv (detection/defects.py's record; the truth's lack level, confidence, fit)."""
    return (f"{d['chainage_m']:.3f},{d['rail']},{d['kind']},{d['amplitude_mm']:.4f},{d['length_m']:.3f},"
            f"{d['score']:.3f},{d.get('level', '')},{d.get('confidence', 1.0):.3f},{d.get('alt_kind', '')},"
            f"{int(d.get('resolved', True))},{d.get('fit', 1.0):.3f},{d.get('seen_mm', d['amplitude_mm']):.4f}")


def quality_line(q: dict) -> str:
    return (f"{q['start_m']:.1f},{q['end_m']:.1f},{q['left_sd_mm']:.4f},{q['right_sd_mm']:.4f},"
            f"{q['coverage']:.3f},{int(q['complete'])}")


MAX_WAITING = 250_000          # profile points held for the truth to catch up (10 km at 0.04 m)


class EstimateOutputs:
    """profile.csv, defects.csv, quality.csv and the estimate bag, written as the profile
    becomes final (nothing of the run is kept but the defect and quality lists); with
    ground truth also truth.csv (the truth on the estimate's grid), the scores
    (``evaluation/streaming_scores.RailScore``, per rail) and the truth's quality index.
    On an exception every file it started is removed."""

    def __init__(self, out_dir: Path, half_gauge_m: float, dx_m: float, quality_segment_m: float,
                 expect_truth: bool = False):
        self.dir = out_dir
        out_dir.mkdir(parents=True, exist_ok=True)
        self.half_gauge = half_gauge_m
        self.files = [out_dir / n for n in ("profile.csv", "defects.csv", "quality.csv")]
        self._profile, self._defects, self._quality = (open(f, "w") for f in self.files)
        self._profile.write(PROFILE_CSV[0] + "\n")
        self._defects.write(DEFECTS_HEADER + "\n")
        self._quality.write(QUALITY_HEADER + "\n")
        self._bag = BagWriter(out_dir / "estimate_bag", overwrite=True)
        self._bag.add_topic(m.PROFILE_TOPIC, m.POINTCLOUD2, qos(depth=100))
        self._bag.add_topic(m.DEFECTS_TOPIC, m.DIAGNOSTIC_ARRAY, qos(depth=100))
        self._last_stamp = 0
        self.defects: list[dict] = []
        self.quality: list[dict] = []
        self.points = 0
        self.first_x: float | None = None
        self.last_x: float | None = None
        # ground truth, joined to the profile once the truth read has passed it
        self._dx, self._seg = dx_m, quality_segment_m or QualityConfig.segment_m
        self.truth = False
        self._expect_truth = expect_truth               # the bag has a truth topic: hold the profile for it
        self._truth_x = self._truth_l = self._truth_r = np.zeros(0)
        self._waiting: list[ProfileBlock] = []
        self._truth_csv = None
        self.scores: dict[str, RailScore] = {}
        self.truth_quality: QualityIndex | None = None

    # ------------------------------------------------------------- profile
    def add(self, blocks: list[ProfileBlock]) -> None:
        for b in blocks:
            if b.x_m.size:
                arr = np.column_stack([b.x_m, b.left_m, b.right_m, b.left_sigma_m, b.right_sigma_m])
                self._profile.write(csv_rows(PROFILE_CSV[1], arr))
                self._last_stamp = st = int(b.final_stamp_ns.max())
                self._bag.write(m.PROFILE_TOPIC, st, m.encode_rails(st, b.x_m, b.left_m, b.right_m, self.half_gauge,
                                                                    b.left_sigma_m, b.right_sigma_m))
                self.points += b.x_m.size
                self.first_x = float(b.x_m[0]) if self.first_x is None else self.first_x
                self.last_x = float(b.x_m[-1])
                if self.truth or self._expect_truth:
                    self._waiting.append(b)
            if b.defects:
                self._bag.write(m.DEFECTS_TOPIC, self._last_stamp, m.encode_defects(self._last_stamp, b.defects))
                self._defects.write("".join(defect_line(d) + "\n" for d in b.defects))
                self.defects += b.defects
            if b.quality:
                self._quality.write("".join(quality_line(q) + "\n" for q in b.quality))
                self.quality += b.quality
        self._join(final=False)

    # --------------------------------------------------------------- truth
    def add_truth(self, x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray) -> None:
        if not x_m.size:
            return
        if not self.truth:
            self.truth = True
            self._truth_csv = open(self.dir / "truth.csv", "w")
            self.files.append(self.dir / "truth.csv")
            self._truth_csv.write(TRUTH_CSV[0] + "\n")
            self.scores = {"left": RailScore(), "right": RailScore()}
            self.truth_quality = QualityIndex(self._dx, self._seg)
        self._truth_x = np.r_[self._truth_x, x_m]
        self._truth_l = np.r_[self._truth_l, left_m]
        self._truth_r = np.r_[self._truth_r, right_m]
        self._join(final=False)

    def _join(self, final: bool) -> None:
        """Profile points the truth covers (all at the end, or when MAX_WAITING wait):
        truth.csv, scores, the truth's quality."""
        if not self.truth:
            if final or sum(b.x_m.size for b in self._waiting) > MAX_WAITING:
                self._waiting, self._expect_truth = [], False    # a truth topic without truth
            return
        while self._waiting and (final or self._waiting[0].x_m[-1] <= self._truth_x[-1]
                                 or sum(b.x_m.size for b in self._waiting) > MAX_WAITING):
            b = self._waiting.pop(0)
            tl = np.interp(b.x_m, self._truth_x, self._truth_l)
            tr = np.interp(b.x_m, self._truth_x, self._truth_r)
            self._truth_csv.write(csv_rows(TRUTH_CSV[1], np.column_stack([b.x_m, tl, tr])))
            self.scores["left"].add(b.x_m, b.left_m, tl)
            self.scores["right"].add(b.x_m, b.right_m, tr)
            self.truth_quality.add(b.x_m, tl, tr)
        # truth no later profile point needs: all but the pair bracketing the oldest waiting point
        nxt = self._waiting[0].x_m[0] if self._waiting else (self.last_x if self.last_x is not None else -np.inf)
        drop = max(0, int(np.searchsorted(self._truth_x, nxt)) - 2)
        if drop > 4096:
            self._truth_x, self._truth_l, self._truth_r = (a[drop:] for a in (self._truth_x, self._truth_l,
                                                                              self._truth_r))

    def finish(self, truth_defects: list[dict], margin_m: float) -> dict:
        """Close the files; the summary's truth part (scores, defect matching, truth quality)."""
        self._join(final=True)
        for f in (self._profile, self._defects, self._quality):
            f.close()
        self._bag.close()
        out: dict = {}
        if not self.truth:
            return out
        self._truth_csv.close()
        write_defects_csv(self.dir / "truth_defects.csv", [{**d, "score": 1.0} for d in truth_defects])
        if self.points > 100:
            try:
                out["scores"] = {rail: sc.result() for rail, sc in self.scores.items()}
            except ValueError as exc:
                out["scores"] = {"error": str(exc)}
            lo, hi = self.first_x + margin_m, self.last_x - margin_m
            truth = [d for d in truth_defects if lo <= d["chainage_m"] <= hi]
            res = match_defects(self.defects, truth, length_km=(hi - lo) / 1000)
            res.pop("pairs")
            out["defect_scores"] = res
            self.truth_quality.finish()
            out["track_quality_truth"] = self.truth_quality.segments
        return out

    def abort(self) -> None:
        for f in (self._profile, self._defects, self._quality, self._truth_csv):
            if f is not None:
                f.close()
        self._bag.abort()
        for f in self.files:
            f.unlink(missing_ok=True)


def write_defects_csv(path: Path, defects: list[dict]) -> None:
    path.write_text("\n".join([DEFECTS_HEADER] + [defect_line(d) for d in defects]) + "\n")


def write_quality_csv(path: Path, segments: list[dict]) -> None:
    path.write_text("\n".join([QUALITY_HEADER] + [quality_line(q) for q in segments]) + "\n")


def run_estimate(bag: str, out: str, modes: int | None = 16, vehicle: str | None = None,
                 params: str | None = None, overwrite: bool = False, progress=None,
                 method: str | None = None, track: str | None = None) -> dict:
    """The whole command as a stream (read, estimate, detect, write, score as the data
    comes: memory does not grow with the recording); returns the summary (also
    written to summary.json)."""
    out_dir = output_folder(out, overwrite)
    stream = BagStream(bag)
    cfg = load_params(params)
    if method is not None:
        cfg.method = method
    t0 = time.perf_counter()
    batches = stream.batches()
    head: list[StreamBatch] = []
    for b in batches:                                   # up to the first samples: the sample rate
        head.append(b)
        if b.stamps_ns.size >= 2:
            break
    first = next((b.stamps_ns for b in head if b.stamps_ns.size >= 2), None)
    if first is None:
        for _ in batches:                               # raises the reason (no samples, no topics)
            pass
    stream.fs_Hz = float(1e9 / np.median(np.diff(first)))
    t_read0 = time.perf_counter() - t0
    veh, est, info = build_estimator(vehicle, modes, stream.fs_Hz, cfg, track=track)
    given = simulation_config(bag).get("estimator_given") or {}
    if given.get("track") and not track:
        stream.notes.append(f"the bag's scenario gives the estimator the track {given['track']!r}; none was given "
                            f"(--track): estimated on a rigid track")
    if veh.sensor_names != list(m.CHANNELS):
        raise ValueError(f"vehicle {veh.source} has channels {veh.sensor_names}, the bag {list(m.CHANNELS)}")
    t_build = time.perf_counter() - t0 - t_read0
    outs = EstimateOutputs(out_dir, veh.half_gauge_m, cfg.dx_m, cfg.quality.segment_m,
                           expect_truth=m.TRUTH_PROFILE_TOPIC in stream.topics)
    try:
        seen = {"stamp": None, "v": [], "s": [], "truth": []}     # the run's facts for the report

        def batches_with_truth():
            for b in itertools.chain(head, batches):
                if seen["stamp"] is None and b.stamps_ns.size:
                    seen["stamp"] = int(b.stamps_ns[0])
                if b.odom_speed_mps.size:
                    seen["v"] += [float(b.odom_speed_mps.min()), float(b.odom_speed_mps.max())]
                    seen["s"] += [float(b.odom_chainage_m[0]), float(b.odom_chainage_m[-1])]
                if b.truth_x_m.size:
                    seen["truth"] += [float(b.truth_x_m[0]), float(b.truth_x_m[-1])]
                outs.add_truth(b.truth_x_m, b.truth_left_m, b.truth_right_m)
                yield b
        feed_stream(batches_with_truth(), est, outs.add,
                    progress=None if progress is None else (lambda _: progress(stream.bytes_read, stream.file_size)))
        truth_part = outs.finish(stream.truth_defects, cfg.detector.margin_m)
    except BaseException:
        outs.abort()
        raise
    if progress is not None:
        progress(stream.file_size, stream.file_size)
    t_run = time.perf_counter() - t0 - t_build
    lost_s = None
    if stream.truncated:
        meta_s = _metadata_duration_s(Path(bag))
        lost_s = None if meta_s is None else max(0.0, meta_s - stream.duration_s)
    summary = {
        "train_track_monitor": __version__, "python": platform.python_version(), "numpy": np.__version__,
        "bag": str(bag), "input": stream.input_form, "duration_s": stream.duration_s, "fs_Hz": stream.fs_Hz,
        "samples": stream.samples, "input_faults": _faults(est),
        "estimator": info, "params_file": params, "notes": stream.notes,
        "truncated": stream.truncated, "seconds_lost": lost_s,
        "profile_points": outs.points,
        "chainage_m": [outs.first_x, outs.last_x] if outs.points else None,
        "timing": {"build_s": t_build, "estimate_s": t_run, "cores": _cores(),
                   # data seconds per wall second: > 1 is faster than real time (docs/interfaces.md)
                   "real_time_factor": stream.duration_s / max(t_run, 1e-9)},
        "defects": outs.defects,
        "track_quality": outs.quality,
        "nis_mean": _nis(est),
        "run": _run_facts(seen, veh, cfg, outs, stream.notes),
        **truth_part,
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True, default=_json))
    return summary


def _run_facts(seen: dict, veh, cfg, outs, notes: list[str]) -> dict:
    """What the report needs to say what was run: dates, train, speeds, direction, the
    chainage judged, the detection thresholds and the severity limits."""
    import datetime as dt
    utc = dt.timezone.utc
    d = cfg.detector
    v, s, tr = seen["v"], seen["s"], seen["truth"]
    return {"estimated_utc": dt.datetime.now(utc).isoformat(timespec="seconds"),
            "recorded_utc": dt.datetime.fromtimestamp(seen["stamp"] * 1e-9, utc).isoformat(timespec="seconds")
            if seen["stamp"] is not None else None,
            "train": next((n.split(":", 1)[1].strip() for n in notes if n.lower().startswith("train:")), None),
            "vehicle": veh.name, "wheel_radius_m": veh.wheel_radius_m,
            "wheelbase_span_m": float(veh.wheel_delay_m.max()),
            "speed_kmh": [3.6 * min(v), 3.6 * max(v)] if v else None,
            "direction": ("increasing chainage" if s[-1] >= s[0] else "decreasing chainage") if s else None,
            "odometry_chainage_m": [s[0], s[-1]] if s else None,
            "truth_chainage_m": [min(tr), max(tr)] if tr else None,
            "judged_chainage_m": [outs.first_x + d.margin_m, outs.last_x - d.margin_m] if outs.points else None,
            "detector": {"threshold": d.threshold, "min_amplitude_mm": d.min_amplitude_mm, "margin_m": d.margin_m,
                         "dx_m": cfg.dx_m, "squats_resolved": cfg.dx_m * 4 <= 0.08},
            "limits": load_limits(d.limits_file or None).as_dict()}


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
    return {"rows_nonfinite": c.nonfinite, "values_saturated": c.saturated, "values_silenced": c.silenced,
            "samples_interpolated": cond.repair.interpolated, "holes_filled": c.gaps, "long_gaps": c.long_gaps,
            "filter_restarts": est.restarts, "rows_with_a_dead_channel": est.samples_skipped}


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
