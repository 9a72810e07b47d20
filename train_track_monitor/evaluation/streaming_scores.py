"""``scoring.score_profile`` over a profile that arrives in pieces, in bounded memory.

``estimate`` on an hour of data emits 3.75 million grid points per rail; the
whole-run arrays and their band-passed copies would be ~0.5 GB. ``RailScore``
gets the points (with the truth interpolated at them) as they become final
and keeps per band only running sums and a window of the filter:

- pieces, the 50 m dropped at both ends and the 64-point minimum as
  ``score_profile`` (a point is used once the profile is ``edge_m`` past it);
- the zero-phase band-pass (``filters.ZeroPhase``: odd extension, forward,
  backward) in windows: the forward pass runs on; the backward pass of a window
  starts ``overlap`` samples beyond its last output, where its start-up
  transient has decayed below 1e-16 of the signal (twice the decay length of
  the filter's slowest pole); the last window of a piece ends at the piece's
  true end, so it is exact;
- correlation, nrmse and rms from sums; the Welch PSD as the mean of the
  periodograms of the same segments ``scipy.signal.welch`` takes from the
  pooled band-passed samples.

- the worst 50 m window (``scoring.worst_window``) per band no longer than the
  window: each run of valid points is band-passed by the same windowed
  zero-phase stream and its windows are scored as their samples become final.

``score_profile`` removes each piece's mean before band-passing; the filter has
no gain at zero wavenumber, so the stream (which cannot know the mean ahead)
differs by the mean times round-off. The result equals ``score_profile`` to
round-off (a test: ≤ 1e-9).
"""
from __future__ import annotations

import math

import numpy as np

from ..detection import iir as signal   # scipy.signal's filters without importing it (start-up)

from ..detection.filters import BANDS_M, band_filter, median
from .scoring import EDGE_M, WINDOW_M, WINDOW_START_M, WINDOW_STEP_M, third_octave_bands

MIN_POINTS = 64                          # a piece with fewer kept points is not scored (score_profile)
WINDOW_OVERLAPS = 4                      # a backward window is this many overlaps long (the overlap is re-filtered)
MIN_WINDOW = 1 << 17
FORWARD_BATCH = 32_768                   # points gathered before they are band-passed
WINDOW_ROWS = 32                         # worst-window windows scored together (each row on its own)


class _ZeroPhaseStream:
    """``ZeroPhase`` of one growing piece: ``add`` samples, ``end`` at the piece's end;
    both return the band-passed samples that are final, in order."""

    def __init__(self, zp, overlap: int):
        self.zp, self.overlap = zp, overlap
        self.sos, self.zi, self.pad = zp.sos, zp.zi, zp.padlen
        self.chunk = max(WINDOW_OVERLAPS * overlap, MIN_WINDOW)
        self._zf = None                       # forward state
        self._parts: list[np.ndarray] = [np.zeros(0)]   # forward output not yet passed backward for good
        self._n = 0
        self._tail = np.zeros(0)              # the last pad + 1 raw samples (for the end's extension)
        self._skip = self.pad                 # head-extension outputs still to drop

    def add(self, z: np.ndarray) -> np.ndarray:
        """Samples of a piece (the first call has ≥ pad + 1 of them)."""
        if self._zf is None:
            ext = np.concatenate([2 * z[0] - z[self.pad:0:-1], z])
            self._zf = self.zi * ext[0]
        else:
            ext = z
        y, self._zf = signal.sosfilt(self.sos, ext, zi=self._zf)
        self._parts.append(y)
        self._n += y.size
        self._tail = z[-(self.pad + 1):] if z.size > self.pad else np.r_[self._tail, z][-(self.pad + 1):]
        if self._n < self.overlap + self.chunk:
            return np.zeros(0)
        y = self._joined()
        back, _ = signal.sosfilt(self.sos, y[::-1], zi=self.zi * y[-1])
        n_out = y.size - self.overlap
        self._parts, self._n = [y[n_out:]], self.overlap
        return self._trim(back[::-1][:n_out])

    def _joined(self) -> np.ndarray:
        y = np.concatenate(self._parts) if len(self._parts) > 1 else self._parts[0]
        self._parts = [y]
        return y

    def end(self) -> np.ndarray:
        t = self._tail
        ext = 2 * t[-1] - t[-2:-self.pad - 2:-1]
        y, _ = signal.sosfilt(self.sos, ext, zi=self._zf)
        y = np.concatenate([self._joined(), y])
        back, _ = signal.sosfilt(self.sos, y[::-1], zi=self.zi * y[-1])
        return self._trim(back[::-1][:y.size - self.pad])

    def _trim(self, out: np.ndarray) -> np.ndarray:
        k = min(self._skip, out.size)
        self._skip -= k
        return out[k:]


class _Welch:
    """The mean periodogram of ``scipy.signal.welch`` (Hann, 50 % overlap, constant
    detrend) over a growing series, nperseg = min(nominal, total length)."""

    def __init__(self, fs: float, nperseg: int):
        self.fs, self.nper = fs, nperseg
        self.step = nperseg - nperseg // 2
        self._parts: list[np.ndarray] = []
        self._size = 0
        self._first = []                      # the series while shorter than one segment
        self._n = 0
        self._sum, self._count, self._f = None, 0, None

    def add(self, z: np.ndarray) -> None:
        if self._n < self.nper:
            self._first.append(z[:self.nper - self._n].copy())
        self._n += z.size
        self._parts.append(z)
        self._size += z.size
        if self._size >= 64 * self.nper:
            self._segments()

    def _segments(self) -> None:
        buf = np.concatenate(self._parts)
        k = (buf.size - self.nper) // self.step + 1 if buf.size >= self.nper else 0
        if k:
            f, p = signal.welch(buf[:self.nper + self.step * (k - 1)], fs=self.fs, nperseg=self.nper)
            self._f = f
            self._sum = p * k if self._sum is None else self._sum + p * k
            self._count += k
            buf = buf[self.step * k:]
        self._parts, self._size = [buf], buf.size

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        if self._n < self.nper:                 # shorter than a segment: one of its own length
            return signal.welch(np.concatenate(self._first), fs=self.fs, nperseg=self._n)
        self._segments()
        return self._f, self._sum / self._count


class _BandSums:
    """Sums for corr, nrmse and rms of one band over the pooled pieces."""

    def __init__(self, dx: float, band: tuple[float, float]):
        nominal = int(2 ** np.ceil(np.log2(4 * band[1] / dx)))
        self.we, self.wt = _Welch(1.0 / dx, nominal), _Welch(1.0 / dx, nominal)
        self.n = 0
        self.s = dict.fromkeys(("e", "t", "ee", "tt", "et", "dd"), 0.0)

    def add(self, e: np.ndarray, t: np.ndarray) -> None:
        if not e.size:
            return
        s = self.s
        s["e"] += float(e.sum())
        s["t"] += float(t.sum())
        s["ee"] += float(e @ e)
        s["tt"] += float(t @ t)
        s["et"] += float(e @ t)
        d = e - t
        s["dd"] += float(d @ d)
        self.n += e.size
        self.we.add(e)
        self.wt.add(t)

    def result(self, band: tuple[float, float]) -> dict:
        s, n = self.s, self.n
        cov = s["et"] - s["e"] * s["t"] / n
        var_e, var_t = s["ee"] - s["e"] ** 2 / n, s["tt"] - s["t"] ** 2 / n
        fe, pe = self.we.result()
        ft, pt = self.wt.result()
        lam, pe = third_octave_bands(fe, pe, band)
        _, pt = third_octave_bands(ft, pt, band)
        return {"corr": float(cov / math.sqrt(var_e * var_t)),
                "nrmse": float(math.sqrt(s["dd"] / n) / math.sqrt(s["tt"] / n)),
                "gain": float(math.sqrt(var_e / var_t)),
                "rms_true_mm": float(1e3 * math.sqrt(s["tt"] / n)),
                "psd_ratio_db": {f"{lc:.3g}": float(10 * np.log10(a / b)) for lc, a, b in zip(lam, pe, pt)}}


class RailScore:
    """``score_profile`` of one rail, fed with ``add(x, estimate, truth at x)`` in chainage order."""

    def __init__(self, bands: dict[str, tuple[float, float]] = BANDS_M, edge_m: float = EDGE_M):
        self.bands, self.edge = bands, edge_m
        self.dx: float | None = None
        self._sums: dict[str, _BandSums] = {}
        self.pieces, self.length_m = 0, 0.0
        self._piece = None
        self._held = None
        self._last_x: float | None = None
        self._worst: dict[str, WorstWindow] = {}

    def add(self, x: np.ndarray, est: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> None:
        x, est, truth = (np.asarray(v, float) for v in (x, est, truth))
        valid = np.ones(x.size, bool) if valid is None else np.asarray(valid, bool)
        if self._held is not None:                 # the grid step needs two points
            x, est, truth, valid = (np.r_[a, b] for a, b in zip(self._held, (x, est, truth, valid)))
            self._held = None
        if not x.size:
            return
        if self.dx is None:
            if x.size < 2:
                self._held = (x, est, truth, valid)
                return
            self.dx = median(np.diff(x))
            self._sums = {name: _BandSums(self.dx, band) for name, band in self.bands.items()}
            self._worst = {name: WorstWindow(self.dx, band) for name, band in self.bands.items()
                           if band[1] <= WINDOW_M}
        for w in self._worst.values():
            w.add(x, est, truth, valid)
        steps = np.diff(x, prepend=x[0] if self._last_x is None else self._last_x)
        cuts = set(np.flatnonzero(steps > 1.5 * self.dx).tolist())      # holes: a new piece
        bounds = sorted(cuts | {0, x.size})
        for a, b in zip(bounds[:-1], bounds[1:]):
            if a in cuts:
                self._end_piece()
            self._extend(x[a:b], est[a:b], truth[a:b])
        self._last_x = float(x[-1])

    def _extend(self, x, e, t) -> None:
        if not x.size:
            return
        if self._piece is None:
            self._piece = {"x0": float(x[0]), "x": np.zeros(0), "e": np.zeros(0), "t": np.zeros(0),
                           "kept": 0, "first": None, "last": None, "streams": None, "start": []}
        p = self._piece
        p["x"], p["e"], p["t"] = np.r_[p["x"], x], np.r_[p["e"], e], np.r_[p["t"], t]
        if p["x"].size >= FORWARD_BATCH:             # filter in long runs: sosfilt costs per call
            self._forward(final=False)

    def _forward(self, final: bool) -> None:
        """Pass on the points that are sure to be kept (the profile is edge_m past them)."""
        p = self._piece
        x = p["x"]
        if not x.size:
            return
        limit = x[-1] - self.edge
        n_safe = x.size if final else int(np.searchsorted(x, limit, side="right"))
        xs, es, ts = x[:n_safe], p["e"][:n_safe], p["t"][:n_safe]
        keep = (xs >= p["x0"] + self.edge) & (xs <= limit) & np.isfinite(es)
        p["x"], p["e"], p["t"] = x[n_safe:], p["e"][n_safe:], p["t"][n_safe:]
        if not keep.any():
            return
        xs, es, ts = xs[keep], es[keep], ts[keep]
        p["first"] = float(xs[0]) if p["first"] is None else p["first"]
        p["last"] = float(xs[-1])
        p["kept"] += xs.size
        if p["streams"] is None:                 # wait until the piece is sure to count
            p["start"].append((es, ts))
            if p["kept"] < MIN_POINTS:
                return
            es = np.concatenate([s[0] for s in p["start"]])
            ts = np.concatenate([s[1] for s in p["start"]])
            p["start"] = []
            p["streams"] = {name: (self._stream(band), self._stream(band)) for name, band in self.bands.items()}
        for name, (se, st) in p["streams"].items():
            self._sums[name].add(se.add(es), st.add(ts))

    def _stream(self, band) -> _ZeroPhaseStream:
        zp = band_filter(float(self.dx), (float(band[0]), float(band[1])))
        r = max(float(np.max(np.abs(np.roots(s[3:])))) for s in zp.sos)
        return _ZeroPhaseStream(zp, overlap=2 * int(np.ceil(-37.0 / np.log(r))))

    def _end_piece(self) -> None:
        p = self._piece
        if p is None:
            return
        self._forward(final=True)
        if p["streams"] is not None:
            for name, (se, st) in p["streams"].items():
                self._sums[name].add(se.end(), st.end())
            self.pieces += 1
            self.length_m += p["last"] - p["first"]
        self._piece = None

    def result(self) -> dict:
        """The scores (``score_profile``'s dict); ValueError when nothing could be scored."""
        self._end_piece()
        if not self.pieces:
            raise ValueError(f"too short to score: no stretch of 64 points after dropping {self.edge} m at each end")
        out: dict = {"length_m": float(self.length_m), "dx_m": self.dx, "pieces": self.pieces}
        for name, band in self.bands.items():
            out[name] = self._sums[name].result(band)
            out[name]["worst_window"] = self._worst[name].result() if name in self._worst else None
        return out


class WorstWindow:
    """``scoring.worst_window`` of one rail and band over points fed in chainage order: a
    stretch starts after a hole of more than 1.5 dx, its points from ``start_m`` after its
    start that are valid and finite are kept, and each run of kept points (no hole) of at
    least a window and 64 points is band-passed and scored window by window."""

    def __init__(self, dx: float, band: tuple[float, float], window_m: float = WINDOW_M,
                 step_m: float = WINDOW_STEP_M, start_m: float = WINDOW_START_M):
        self.dx, self.band, self.window_m, self.start_m = dx, (float(band[0]), float(band[1])), window_m, start_m
        self.n_win = int(round(window_m / dx))
        self.step = max(1, int(round(step_m / dx)))
        self.need = max(self.n_win, 64)
        self._stretch_x0 = np.nan
        self._last_x = -np.inf                       # last point (any)
        self._last_kept = -np.inf                    # last kept point
        self._run: dict | None = None
        self.worst: dict | None = None

    def add(self, x: np.ndarray, est: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> None:
        if not x.size:
            return
        new_stretch = (x - np.r_[self._last_x, x[:-1]]) > 1.5 * self.dx
        at = np.maximum.accumulate(np.where(new_stretch, np.arange(x.size), -1))
        x0 = np.where(at >= 0, x[np.maximum(at, 0)], self._stretch_x0)
        idx = np.flatnonzero(np.isfinite(est) & valid & (x >= x0 + self.start_m))
        if idx.size:
            xk = x[idx]
            cut = (xk - np.r_[self._last_kept, xk[:-1]]) > 1.5 * self.dx      # a hole: a new run
            bounds = np.r_[np.flatnonzero(cut), idx.size].tolist()
            if bounds[0] > 0:
                self._extend(idx[:bounds[0]], x, est, truth)
            for a, b in zip(bounds[:-1], bounds[1:]):
                self._end_run()
                self._extend(idx[a:b], x, est, truth)
            self._last_kept = float(xk[-1])
        self._stretch_x0 = float(x0[-1])
        self._last_x = float(x[-1])

    def _extend(self, sel: np.ndarray, x, e, t) -> None:
        if not sel.size:
            return
        r = self._run
        if r is None:
            r = self._run = {"raw": [], "n": 0, "zs": None}
        r["raw"].append((x[sel], e[sel], t[sel]))
        r["n"] += sel.size
        if r["zs"] is None and r["n"] >= self.need:
            zp = band_filter(float(self.dx), self.band)
            rad = max(float(np.max(np.abs(np.roots(s[3:])))) for s in zp.sos)
            overlap = 2 * int(np.ceil(-37.0 / np.log(rad)))
            r["zs"] = (_ZeroPhaseStream(zp, overlap), _ZeroPhaseStream(zp, overlap))
            r["xq"] = np.zeros(0)                        # raw chainages not yet band-passed
            r["buf"] = (np.zeros(0), np.zeros(0), np.zeros(0))
            r["i"] = 0
        if r["zs"] is not None:
            xs, es, ts = (np.concatenate([p[k] for p in r["raw"]]) for k in range(3))
            r["raw"] = []
            self._push(r, r["zs"][0].add(es), r["zs"][1].add(ts), xs)

    def _push(self, r: dict, eb: np.ndarray, tb: np.ndarray, x: np.ndarray) -> None:
        """Band-passed samples (final, in order) and the run's next raw chainages."""
        xq = np.r_[r["xq"], x]
        be, bt, bx = r["buf"]
        be, bt, bx = np.r_[be, eb], np.r_[bt, tb], np.r_[bx, xq[:eb.size]]
        r["xq"] = xq[eb.size:]
        i = r["i"]                                       # the next window's start in the buffer
        k = (be.size - self.n_win - i) // self.step + 1 if i + self.n_win <= be.size else 0
        if k > 0:                                        # every complete window at once
            starts = i + self.step * np.arange(k)
            last = i + self.step * (k - 1) + 1                           # the windows as views, not copies
            e = np.lib.stride_tricks.sliding_window_view(be, self.n_win)[i:last:self.step]
            t = np.lib.stride_tricks.sliding_window_view(bt, self.n_win)[i:last:self.step]
            corr = np.empty(k)
            for a in range(0, k, WINDOW_ROWS):                   # a few windows at a time: in cache
                ea, ta = e[a:a + WINDOW_ROWS], t[a:a + WINDOW_ROWS]
                de, dt = ea - ea.mean(axis=1, keepdims=True), ta - ta.mean(axis=1, keepdims=True)
                with np.errstate(divide="ignore", invalid="ignore"):
                    corr[a:a + WINDOW_ROWS] = np.clip((de * dt).sum(axis=1) / np.sqrt(
                        (de * de).sum(axis=1) * (dt * dt).sum(axis=1)), -1.0, 1.0)
            if self.worst is None:
                self._take(0, corr, e, t, bx, starts)
            lower = np.flatnonzero(corr < self.worst["corr"])           # the first lowest, as a loop would
            if lower.size:
                self._take(int(lower[np.argmin(corr[lower])]), corr, e, t, bx, starts)
            i += self.step * k
        drop = min(i, be.size)
        r["i"] = i - drop
        r["buf"] = (be[drop:], bt[drop:], bx[drop:])

    def _take(self, j: int, corr, e, t, bx, starts) -> None:
        self.worst = {"corr": float(corr[j]), "gain": float(e[j].std() / t[j].std()), "from_m": float(bx[starts[j]]),
                      "window_m": self.window_m}

    def _end_run(self) -> None:
        r, self._run = self._run, None
        if r is None or r["zs"] is None:
            return                                       # none, or too short to score
        self._push(r, r["zs"][0].end(), r["zs"][1].end(), np.zeros(0))

    def result(self) -> dict | None:
        self._end_run()
        return self.worst
