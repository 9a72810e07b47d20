"""Rail roughness (German high-speed spectrum) and isolated defects (vehicle.md).

Profiles are functions of chainage x (m), vertical, positive up, in m.

The random background is sampled by the spectral representation method,

    r(x) = Σ_n √(2 S(Ω_n) ΔΩ) cos(Ω_n x + φ_n),

with Ω_n the mid-points of N equal bins over the wavelength band and φ_n
uniform on [0, 2π). Because the Ω_n are equally spaced, r(x) =
Re[e^{iΩ_0 x} P(x)] with P a trigonometric polynomial of period 2π/ΔΩ; P is
tabulated once by an inverse FFT on a fine grid (≤ 1/64 of the shortest
wavelength) and interpolated with cubic splines, which is continuous in x
and agrees with the direct sum to ~1e-9 of the RMS (tested), at a cost
independent of N.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline

# level: (A_v [m rad], Ω_c [rad/m], Ω_r [rad/m])
SPECTRA: dict[str, tuple[float, float, float]] = {
    "low": (4.032e-7, 0.8246, 0.0206),
    "high": (10.80e-7, 0.8246, 0.0206),
}
DEFAULT_BAND_M = (1.0, 120.0)
DEFECT_KINDS = ("weld", "dipped_joint", "squat")


def german_psd(omega_rad_per_m: np.ndarray, level: str = "low") -> np.ndarray:
    """One-sided PSD S(Ω) = A_v Ω_c² / ((Ω² + Ω_r²)(Ω² + Ω_c²)), m²/(rad/m)."""
    if level not in SPECTRA:
        raise ValueError(f"unknown spectrum {level!r} (low or high)")
    av, oc, orr = SPECTRA[level]
    w2 = np.asarray(omega_rad_per_m, dtype=float) ** 2
    return av * oc ** 2 / ((w2 + orr ** 2) * (w2 + oc ** 2))


def spectrum_variance(level: str, band_m: tuple[float, float] = DEFAULT_BAND_M, n: int = 200_000) -> float:
    """∫ S(Ω) dΩ over the wavelength band (m²): the profile's expected variance."""
    w = np.linspace(2 * np.pi / band_m[1], 2 * np.pi / band_m[0], n)
    return float(np.trapezoid(german_psd(w, level), w))


@dataclass
class RandomProfile:
    """One rail's random profile r(x), m, from the spectral representation."""

    omega_rad_per_m: np.ndarray
    amplitude_m: np.ndarray
    phase_rad: np.ndarray
    _spline: tuple | None = field(default=None, repr=False)

    @classmethod
    def sample(cls, rng: np.random.Generator, level: str = "low",
               band_m: tuple[float, float] = DEFAULT_BAND_M, n: int = 2048) -> "RandomProfile":
        if n < 2048:
            raise ValueError(f"at least 2048 frequencies, got {n}")
        lo, hi = 2 * np.pi / band_m[1], 2 * np.pi / band_m[0]
        d_omega = (hi - lo) / n
        omega = lo + (np.arange(n) + 0.5) * d_omega
        amp = np.sqrt(2 * german_psd(omega, level) * d_omega)
        return cls(omega, amp, rng.uniform(0, 2 * np.pi, n))

    def exact(self, x_m: np.ndarray) -> np.ndarray:
        """The direct sum (O(N) per point); for checks and short records."""
        x = np.asarray(x_m, dtype=float)
        out = np.zeros(x.shape)
        for start in range(0, self.omega_rad_per_m.size, 256):
            w = self.omega_rad_per_m[start:start + 256]
            out += np.cos(np.multiply.outer(x, w) + self.phase_rad[start:start + 256]) @ \
                self.amplitude_m[start:start + 256]
        return out

    def _table(self) -> tuple:
        if self._spline is None:
            w = self.omega_rad_per_m
            d_omega = w[1] - w[0]
            period = 2 * np.pi / d_omega
            h_target = 2 * np.pi / w[-1] / 64
            m = int(2 ** np.ceil(np.log2(period / h_target)))
            c = np.zeros(m, dtype=complex)
            c[:w.size] = self.amplitude_m * np.exp(1j * self.phase_rad)
            p = np.fft.ifft(c) * m                  # P(x_k) = Σ c_n e^{i n ΔΩ x_k}
            x = np.arange(m + 1) * (period / m)
            p = np.append(p, p[0])                   # closes the period for the spline
            self._spline = (w[0], period, CubicSpline(x, p, bc_type="periodic"))
        return self._spline

    def __call__(self, x_m: np.ndarray) -> np.ndarray:
        w0, period, spline = self._table()
        x = np.asarray(x_m, dtype=float)
        return np.real(np.exp(1j * w0 * x) * spline(np.mod(x, period)))


def _squat_envelope(dip_m: np.ndarray, x_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Height of a wheel (radius R) rolling over a dip, minus R: the contact filter.

    h(x) = max_ξ [z(ξ) + √(R² − (x − ξ)²)] − R, on the (fine, uniform) grid x.
    """
    dx = x_m[1] - x_m[0]
    half = int(np.ceil(0.1 / dx))                   # ±0.1 m of wheel contour is ample
    off = np.arange(-half, half + 1) * dx
    circle = np.sqrt(np.maximum(radius_m ** 2 - off ** 2, 0.0)) - radius_m
    padded = np.pad(dip_m, half, mode="constant")
    windows = np.lib.stride_tricks.sliding_window_view(padded, off.size)
    return np.max(windows + circle[::-1], axis=1)


@dataclass
class Defect:
    """An isolated defect on one rail; its ground-truth record.

    kind: ``weld`` (cosine dip, or peak with ``amplitude_mm < 0`` meaning a
    raised weld), ``dipped_joint`` (V of total angle 2α), ``squat`` (short
    cosine dip seen through the wheel-centre envelope).
    chainage_m is the centre; amplitude_mm the depth (positive = dip);
    length_m the wavelength λ (weld, squat) or the V's total length.
    """

    kind: str
    rail: str
    chainage_m: float
    amplitude_mm: float
    length_m: float
    wheel_radius_m: float = 0.46
    _env: tuple | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.kind not in DEFECT_KINDS:
            raise ValueError(f"unknown defect kind {self.kind!r} ({', '.join(DEFECT_KINDS)})")
        if self.rail not in ("left", "right"):
            raise ValueError(f"rail must be left or right, got {self.rail!r}")
        if not self.length_m > 0:
            raise ValueError(f"defect length must be positive, got {self.length_m}")

    @property
    def angle_rad(self) -> float:
        """Dipped joint: the slope α of each side (total angle 2α)."""
        return 2 * self.amplitude_mm * 1e-3 / self.length_m

    def _raw(self, x_m: np.ndarray) -> np.ndarray:
        u = np.asarray(x_m, dtype=float) - (self.chainage_m - self.length_m / 2)
        inside = (u >= 0) & (u <= self.length_m)
        a = self.amplitude_mm * 1e-3
        if self.kind == "dipped_joint":
            shape = a * (1 - np.abs(2 * u / self.length_m - 1))
        else:
            shape = (a / 2) * (1 - np.cos(2 * np.pi * u / self.length_m))
        return -np.where(inside, shape, 0.0)

    def __call__(self, x_m: np.ndarray) -> np.ndarray:
        """Vertical profile offset (m) added to the rail at chainage x."""
        if self.kind != "squat":
            return self._raw(x_m)
        if self._env is None:
            xs = self.chainage_m + np.arange(-0.2, 0.2 + 1e-9, 1e-4)
            self._env = (xs, _squat_envelope(self._raw(xs), xs, self.wheel_radius_m))
        xs, env = self._env
        return np.interp(x_m, xs, env, left=0.0, right=0.0)

    def record(self) -> dict:
        return {"chainage_m": float(self.chainage_m), "rail": self.rail, "kind": self.kind,
                "amplitude_mm": float(self.amplitude_mm), "length_m": float(self.length_m)}


@dataclass
class Track:
    """Left and right rail profiles: random background plus defects."""

    left: RandomProfile
    right: RandomProfile
    defects: list[Defect] = field(default_factory=list)
    level: str = "low"
    band_m: tuple[float, float] = DEFAULT_BAND_M

    @classmethod
    def random(cls, seed: int, level: str = "low", band_m: tuple[float, float] = DEFAULT_BAND_M,
               n: int = 2048, defects: list[Defect] | None = None) -> "Track":
        rng = np.random.default_rng(seed)
        return cls(RandomProfile.sample(rng, level, band_m, n), RandomProfile.sample(rng, level, band_m, n),
                   list(defects or []), level, band_m)

    def background(self, rail: str, x_m: np.ndarray) -> np.ndarray:
        return (self.left if rail == "left" else self.right)(x_m)

    def __call__(self, rail: str, x_m: np.ndarray) -> np.ndarray:
        """Roughness r (m) of a rail ('left'/'right') at chainages x (m)."""
        out = self.background(rail, x_m)
        for d in self.defects:
            if d.rail == rail:
                out = out + d(x_m)
        return out


def random_welds(rng: np.random.Generator, n: int, x_range_m: tuple[float, float],
                 amplitude_mm: tuple[float, float] = (0.2, 0.8), length_m: tuple[float, float] = (0.5, 1.2),
                 min_spacing_m: float = 10.0) -> list[Defect]:
    """n weld dips at random chainages (≥ min_spacing apart), random rails, shapes."""
    lo, hi = x_range_m
    if n and (hi - lo) < n * min_spacing_m:
        raise ValueError(f"{n} defects need {n * min_spacing_m:.0f} m of track, the run has {hi - lo:.0f} m")
    # evenly spread slots with jitter keep the spacing without rejection loops
    slots = np.linspace(lo, hi, n + 1)
    out = []
    for i in range(n):
        span = slots[i + 1] - slots[i] - min_spacing_m
        x = slots[i] + min_spacing_m / 2 + rng.uniform(0, max(span, 0.0))
        out.append(Defect("weld", str(rng.choice(["left", "right"])), float(x),
                          float(rng.uniform(*amplitude_mm)), float(rng.uniform(*length_m))))
    return out
