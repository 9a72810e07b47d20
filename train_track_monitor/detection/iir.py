"""The few ``scipy.signal`` filters the estimator runs, without importing ``scipy.signal``.

``import scipy.signal`` takes ~0.5 s of CPU and ~45 MB (scipy 1.17 imports
scipy.stats, scipy.interpolate and parses hundreds of docstrings with it):
half of ``estimate``'s start-up on a short bag, paid by every run that band-
passes anything. What the estimator needs of it is small:

- ``butter(..., output="sos")``: the digital Butterworth low-, high- or band-
  pass as second-order sections, designed as scipy designs it (analog
  prototype, pre-warped band edges, bilinear transform, scipy's "nearest"
  pole-zero pairing with the poles nearest the unit circle last), in numpy;
  equal to ``scipy.signal.butter`` to round-off (a test);
- ``sosfilt`` / ``sosfilt_zi``: scipy's own compiled second-order-section
  kernel (``scipy.signal._sosfilt``), loaded as an extension module without
  running ``scipy/signal/__init__``, so the samples are filtered bit for bit
  as ``scipy.signal.sosfilt`` filters them (a test); where that module is not
  found (another scipy layout) the public ``scipy.signal.sosfilt`` is used;
- ``lfilter`` for filters of order ≤ 2 (as one section), ``welch`` with the
  defaults used here (Hann, half overlap, constant detrend, density).

Anything else: ``scipy.signal`` itself (the tuning, calibration, reports and
the simulator import it where they run).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

_KERNEL = None


def kernel():
    """scipy's ``_sosfilt(sos, x, zi)`` (in place on C-contiguous x: signals × samples, zi: signals × sections × 2)."""
    global _KERNEL
    if _KERNEL is None:
        try:
            import importlib.machinery
            import importlib.util
            import sys
            from pathlib import Path

            import scipy
            name = "scipy.signal._sosfilt"
            mod = sys.modules.get(name)
            if mod is None:
                folder = Path(scipy.__file__).parent / "signal"
                path = next(str(folder / f"_sosfilt{s}") for s in importlib.machinery.EXTENSION_SUFFIXES
                            if (folder / f"_sosfilt{s}").is_file())
                loader = importlib.machinery.ExtensionFileLoader(name, path)
                spec = importlib.util.spec_from_file_location(name, path, loader=loader)
                mod = importlib.util.module_from_spec(spec)
                loader.exec_module(mod)
            _KERNEL = mod._sosfilt
        except (ImportError, StopIteration, AttributeError, OSError):   # another layout: the public path
            from scipy.signal import sosfilt as public
            _KERNEL = _fallback(public)
    return _KERNEL


def _fallback(public):
    def run(sos, x, zi):                               # same contract as the kernel: in place
        y, zf = public(sos, x, axis=-1, zi=np.moveaxis(zi, 1, 0))
        x[...] = y
        zi[...] = np.moveaxis(zf, 0, 1)
    return run


# --------------------------------------------------------------------------- filtering
def sosfilt(sos: np.ndarray, x: np.ndarray, axis: int = -1, zi: np.ndarray | None = None):
    """``scipy.signal.sosfilt`` (float64): y, or (y, zf) when ``zi`` is given."""
    sos = np.asarray(sos, dtype=float)
    if sos.ndim != 2 or sos.shape[1] != 6 or not np.all(sos[:, 3] == 1):
        raise ValueError("sos must be shape (n_sections, 6) with sos[:, 3] == 1")
    n_sec = sos.shape[0]
    x = np.asarray(x)
    dtype = np.result_type(sos, x, *(() if zi is None else (np.asarray(zi),)))
    if dtype.char not in "fdgFDG":
        raise NotImplementedError(f"input type '{dtype}' not supported")
    axis = axis % x.ndim
    xm = np.moveaxis(x, axis, -1)
    shape = xm.shape
    work = np.array(xm.reshape(-1, shape[-1]), dtype, order="C")       # a copy: filtered in place
    zshape = (n_sec,) + shape[:-1] + (2,)                               # scipy's zi layout (axis last here)
    if zi is not None:
        z = np.moveaxis(np.asarray(zi, dtype), axis + 1, -1)
        if z.shape != zshape:
            raise ValueError(f"zi must have shape {zshape}, got {z.shape}")
        z = np.ascontiguousarray(np.moveaxis(z, 0, -2).reshape(-1, n_sec, 2))
    else:
        z = np.zeros((work.shape[0], n_sec, 2), dtype)
    kernel()(sos.astype(dtype, copy=False), work, z)
    y = np.moveaxis(work.reshape(shape), -1, axis)
    if zi is None:
        return y
    zf = np.moveaxis(z.reshape(shape[:-1] + (n_sec, 2)), -2, 0)
    return y, np.moveaxis(zf, -1, axis + 1)


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt_zi``: each section's state for a unit step's steady state (n_sections × 2)."""
    sos = np.asarray(sos, dtype=float)
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for s in range(sos.shape[0]):
        b, a = sos[s, :3], sos[s, 3:]
        zi[s] = scale * _lfilter_zi(b, a)
        scale *= b.sum() / a.sum()                  # the section's gain at DC
    return zi


def _lfilter_zi(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``scipy.signal.lfilter_zi`` of one section: zi = A zi + B solved (I − companion(a)ᵀ) zi = b[1:] − a[1:] b0."""
    if a[0] != 1.0:
        b, a = b / a[0], a / a[0]
    n = max(a.size, b.size)
    a = np.r_[a, np.zeros(n - a.size)]
    b = np.r_[b, np.zeros(n - b.size)]
    companion = np.zeros((n - 1, n - 1))
    companion[0] = -a[1:] / a[0]
    companion[np.arange(1, n - 1), np.arange(n - 2)] = 1.0
    return np.linalg.solve(np.eye(n - 1) - companion.T, b[1:] - a[1:] * b[0])


def lfilter(b, a, x: np.ndarray, zi=None):
    """``scipy.signal.lfilter`` along the last axis of 1-D ``x`` for a filter of order ≤ 2 (one section)."""
    b, a = np.atleast_1d(np.asarray(b, float)), np.atleast_1d(np.asarray(a, float))
    if b.size > 3 or a.size > 3:
        raise ValueError("lfilter here takes filters of order <= 2")
    b, a = b / a[0], a / a[0]
    sos = np.r_[b, np.zeros(3 - b.size), a, np.zeros(3 - a.size)][None, :]
    if zi is None:
        return sosfilt(sos, x)
    z = np.zeros(2)
    z[:np.size(zi)] = np.ravel(zi)
    y, zf = sosfilt(sos, x, zi=z[None, :])
    return y, zf[0, :max(a.size, b.size) - 1]


# ------------------------------------------------------------------------- design
def butter(order: int, Wn, btype: str = "low", fs: float | None = None, output: str = "sos") -> np.ndarray:
    """``scipy.signal.butter(order, Wn, btype, fs=fs, output="sos")``, digital, in numpy."""
    if output != "sos":
        raise ValueError("butter here gives second-order sections only")
    btype = {"low": "lowpass", "lowpass": "lowpass", "high": "highpass", "highpass": "highpass",
             "band": "bandpass", "bandpass": "bandpass", "bp": "bandpass", "pass": "bandpass"}.get(btype)
    if btype is None:
        raise ValueError("butter here designs low-, high- and band-pass filters")
    wn = np.atleast_1d(np.asarray(Wn, dtype=np.float64))
    if fs is not None:
        wn = wn / (fs / 2)
    if np.any(wn <= 0) or np.any(wn >= 1):
        raise ValueError(f"digital filter critical frequencies must be 0 < Wn < fs/2 (Wn = {Wn}, fs = {fs})")
    if (wn.size == 2) != (btype == "bandpass"):
        raise ValueError(f"a {btype} takes {'two' if btype == 'bandpass' else 'one'} critical frequency")
    if wn.size == 2 and not wn[0] < wn[1]:
        raise ValueError("Wn[0] must be less than Wn[1]")
    m = np.arange(-order + 1, order, 2, dtype=np.float64)
    p = -np.exp(1j * np.pi * m / (2 * order))                # analog prototype poles (buttap)
    z, k = np.zeros(0), 1.0
    warped = 2 * 2.0 * np.tan(np.pi * wn / 2.0)              # pre-warped edges (fs = 2)
    if btype == "lowpass":
        z, p, k = z, float(warped[0]) * p, k * float(warped[0]) ** p.size
    elif btype == "highpass":
        wo = float(warped[0])
        k = k * np.real(np.prod(-z) / np.prod(-p))
        z, p = np.r_[wo / z, np.zeros(p.size - z.size)], wo / p
    else:
        bw, wo = float(warped[1] - warped[0]), float(np.sqrt(warped[0] * warped[1]))
        degree = p.size - z.size
        zl, pl = (z * bw / 2).astype(complex), (p * bw / 2).astype(complex)
        z = np.concatenate((zl + np.sqrt(zl ** 2 - wo ** 2), zl - np.sqrt(zl ** 2 - wo ** 2), np.zeros(degree)))
        p = np.concatenate((pl + np.sqrt(pl ** 2 - wo ** 2), pl - np.sqrt(pl ** 2 - wo ** 2)))
        k = k * bw ** degree
    fs2 = 4.0                                                # bilinear transform at fs = 2
    degree = p.size - z.size
    k = k * np.real(np.prod(fs2 - z) / np.prod(fs2 - p))
    z = np.concatenate(((fs2 + z) / (fs2 - z), -np.ones(degree)))
    p = (fs2 + p) / (fs2 - p)
    return _zpk2sos(z, p, k)


def _zpk2sos(z: np.ndarray, p: np.ndarray, k: float) -> np.ndarray:
    """``scipy.signal.zpk2sos`` with its default (digital) "nearest" pairing."""
    p = np.concatenate((p, np.zeros(max(z.size - p.size, 0))))
    z = np.concatenate((z, np.zeros(max(p.size - z.size, 0))))
    n_sections = (max(p.size, z.size) + 1) // 2
    if p.size % 2 == 1:
        p, z = np.r_[p, 0.0], np.r_[z, 0.0]
    z = np.concatenate(_cplxreal(z))
    p = np.concatenate(_cplxreal(p))

    def worst(v):                                            # nearest the unit circle
        return int(np.argmin(np.abs(1 - np.abs(v))))

    sos = np.zeros((n_sections, 6))
    for si in range(n_sections - 1, -1, -1):
        i = worst(p)
        p1 = p[i]
        p = np.delete(p, i)
        if np.isreal(p1) and np.isreal(p).sum() == 0:         # the last real pole
            j = _nearest(z, p1, "real")
            z1 = z[j]
            z = np.delete(z, j)
            sos[si] = _section([z1, 0], [p1, 0])
        elif (p.size + 1 == z.size and not np.isreal(p1) and np.isreal(p).sum() == 1
              and np.isreal(z).sum() == 1):                    # one real pole and zero left: a complex zero
            j = _nearest(z, p1, "complex")
            z1 = z[j]
            z = np.delete(z, j)
            sos[si] = _section([z1, z1.conj()], [p1, p1.conj()])
        else:
            if np.isreal(p1):
                reals = np.flatnonzero(np.isreal(p))
                j = reals[worst(p[reals])]
                p2 = p[j]
                p = np.delete(p, j)
            else:
                p2 = p1.conj()
            if z.size:
                j = _nearest(z, p1, "any")
                z1 = z[j]
                z = np.delete(z, j)
                if not np.isreal(z1):
                    sos[si] = _section([z1, z1.conj()], [p1, p2])
                elif z.size:
                    j = _nearest(z, p1, "real")
                    z2 = z[j]
                    z = np.delete(z, j)
                    sos[si] = _section([z1, z2], [p1, p2])
                else:
                    sos[si] = _section([z1], [p1, p2])
            else:
                sos[si] = _section([], [p1, p2])
    sos[0][:3] *= k
    return sos


def _nearest(fro: np.ndarray, to, which: str) -> int:
    order = np.argsort(np.abs(fro - to))
    if which == "any":
        return int(order[0])
    mask = np.isreal(fro[order])
    return int(order[np.flatnonzero(mask if which == "real" else ~mask)[0]])


def _poly(roots) -> np.ndarray:
    r = np.atleast_1d(np.asarray(roots))
    if r.size == 0:
        return np.asarray(1.0)
    a = np.ones((1,), dtype=r.dtype)
    for root in r:
        a = np.convolve(a, np.stack((np.ones_like(root), -root)), mode="full")
    if np.iscomplexobj(a):
        rc = np.asarray(r, complex)
        if np.all(np.sort(rc.imag) == np.sort(np.conj(rc).imag)):
            a = np.real(a).copy()
    return a


def _section(z, p) -> np.ndarray:
    b, a = np.atleast_1d(_poly(z)), np.atleast_1d(_poly(p))
    s = np.zeros(6)
    s[3 - b.size:3] = np.real(b)
    s[6 - a.size:6] = np.real(a)
    return s


def _cplxreal(z: np.ndarray, tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """scipy's ``_cplxreal``: conjugate pairs as one (positive imaginary part, sorted), the reals sorted."""
    z = np.atleast_1d(z)
    if z.size == 0:
        return z, z
    tol = 100 * np.finfo((1.0 * z).dtype).eps if tol is None else tol
    z = z[np.lexsort((abs(z.imag), z.real))]
    real = abs(z.imag) <= tol * abs(z)
    zr = z[real].real
    if zr.size == z.size:
        return np.array([]), zr
    z = z[~real]
    zp, zn = z[z.imag > 0], z[z.imag < 0]
    if zp.size != zn.size:
        raise ValueError("a complex value with no matching conjugate")
    same_real = np.diff(zp.real) <= tol * abs(zp[:-1])
    diffs = np.diff(np.concatenate(([0], same_real, [0])))
    for start, stop in zip(np.flatnonzero(diffs > 0), np.flatnonzero(diffs < 0) + 1):
        for chunk in (zp[start:stop], zn[start:stop]):
            chunk[...] = chunk[np.lexsort([abs(chunk.imag)])]
    if any(abs(zp - zn.conj()) > tol * abs(zn)):
        raise ValueError("a complex value with no matching conjugate")
    return (zp + zn.conj()) / 2, zr


# ------------------------------------------------------------------------ spectrum
def welch(x: np.ndarray, fs: float = 1.0, nperseg: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.welch(x, fs, nperseg=nperseg)`` of 1-D x: Hann (periodic), half overlap,
    each segment's mean removed, one-sided density, the mean over segments."""
    x = np.asarray(x, dtype=float)
    nperseg = min(int(nperseg), x.size)
    step = nperseg - nperseg // 2
    win, energy = _hann(nperseg)
    n_seg = (x.size - nperseg) // step + 1
    segs = windows_of(x, nperseg, step)[:n_seg]
    total = np.zeros(nperseg // 2 + 1)
    batch = max(1, (1 << 18) // nperseg)                     # a few MB at a time, whatever the length
    for b in range(0, n_seg, batch):
        seg = segs[b:b + batch]
        seg = seg - seg.mean(axis=1, keepdims=True)
        spec = np.fft.rfft(seg * win, n=nperseg, axis=1)
        total += (np.conjugate(spec) * spec).real.sum(axis=0)
    p = total / n_seg / (fs * energy)
    if nperseg % 2:
        p[1:] *= 2
    else:
        p[1:-1] *= 2
    return np.fft.rfftfreq(nperseg, 1.0 / fs), p


def windows_of(x: np.ndarray, n: int, step: int = 1) -> np.ndarray:
    """``sliding_window_view(x, n)[::step]`` of 1-D x, read-only, without its argument checks
    (a third of its cost: the detector takes a thousand a minute of data)."""
    count = (x.size - n) // step + 1
    return np.lib.stride_tricks.as_strided(x, (max(count, 0), n), (step * x.strides[0], x.strides[0]),
                                           writeable=False)


@lru_cache(maxsize=16)
def _hann(nperseg: int) -> tuple[np.ndarray, float]:
    """``welch``'s periodic Hann window of nperseg (read-only) and its energy Σw², made once a
    length: the detector's whitener takes a spectrum of every window it fits."""
    win = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(nperseg) / nperseg) if nperseg > 1 else np.ones(1)
    win.flags.writeable = False
    return win, float((win * win).sum())
