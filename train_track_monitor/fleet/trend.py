"""Change detection and trends over the runs of a line.

Segments. For every 200 m segment and rail, the quality index (D1 standard
deviation, mm) of the runs that covered it completely is fitted by a straight
line in time (ordinary least squares). The fit gives the index over time with
the 95 % confidence band of its mean, the worsening rate (mm/year, and
relative to the fitted value at the first run), and — where the rate is
positive — the date it reaches the alert limit, with an interval: the dates
the upper and lower confidence bands reach it. A segment is *worsening* when
the lower 95 % bound of its relative rate exceeds ``worsening_rate_per_year``
(a set rate, not mere significance: a segment with a new weld in it may
change by a significant 0.5 % a year, which is no tamping job).

A straight line is the justified model here: the runs span months, over
which the growth of the D1 standard deviation is well described as linear
(EN 13848-6 degradation models are linear or exponential with small rates;
over a few months the two do not differ within the scatter), and its
confidence band is exact under independent Gaussian scatter.

Defects. Detections of all runs are grouped by rail and aligned chainage
(within ``cluster_tol_m``). For each group, every run that covered its
chainage either saw it (a depth) or did not. A group is

- *gone* (repaired) when it was seen in ≥ ``min_seen`` runs and then missed
  by the last ≥ ``min_missed`` covering runs in a row;
- *new* when missed by the first ≥ ``min_missed`` covering runs and seen by
  all of at least ``min_seen`` later ones;
- *growing* when its depth's slope (mm/month, linear fit over the runs that
  saw it) has a lower 95 % bound above ``growth_mm_per_month``; with a
  forecast of the date it reaches ``alarm_mm``;
- *stable* otherwise (*intermittent* when seen by fewer than half the runs
  that covered it: low confidence).

Depth over time. The detector's depth comes out of a whitened matched filter
whose whitening is fitted around the defect, so it under-reads a deep defect
by 10–20 % and by an amount that varies from run to run. For the growth
rate, each run's depth is measured again at the group's chainage by least
squares on the run's (aligned) profile: the shape of the group's kind and
median length plus a quadratic background over ±(λ/2 + 1 m). That fit is
linear in the depth, and the rail's own roughness under the window is the
same in every run, so it biases the depth by a constant and not the rate.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..detection.limits import load_limits
from ..rail.roughness import Defect

DAY_NS = 86_400 * 10 ** 9
DAYS_PER_MONTH = 365.25 / 12


@dataclass(frozen=True)
class TrendConfig:
    worsening_rate_per_year: float = 0.10      # relative growth of a segment's index that is flagged
    alert_sd_mm: float = 1.5                   # D1 SD alert limit; EN 13848-5 sets it by speed class: set per line
    growth_mm_per_month: float = 0.02          # defect depth growth that is flagged
    alarm_mm: float = load_limits().defects_mm["weld"][1]   # a weld's intervention depth (config/limits.yaml)
    cluster_tol_m: float = 1.0                 # detections of one defect across runs
    cover_margin_m: float = 10.0               # a run covers x when x is this far inside its range
    min_seen: int = 2
    min_missed: int = 2
    min_runs: int = 4                          # runs a segment trend needs
    min_span_days: float = 30.0
    horizon_years: float = 30.0                # forecasts further out are reported as "beyond"
    confidence: float = 0.95


@dataclass(frozen=True)
class LinearTrend:
    """y = a + b·(t − t̄) fitted by OLS; t in days."""

    a: float
    b: float
    tbar: float
    sxx: float
    s: float                                   # residual standard deviation
    n: int
    tcrit: float

    @classmethod
    def fit(cls, t: np.ndarray, y: np.ndarray, confidence: float = 0.95) -> "LinearTrend":
        t, y = np.asarray(t, float), np.asarray(y, float)
        tbar = float(t.mean())
        sxx = float(np.sum((t - tbar) ** 2))
        b = float(np.sum((t - tbar) * (y - y.mean())) / sxx) if sxx > 0 else 0.0
        a = float(y.mean())
        res = y - (a + b * (t - tbar))
        dof = max(t.size - 2, 1)
        s = float(np.sqrt(np.sum(res ** 2) / dof))
        return cls(a, b, tbar, sxx, s, int(t.size), float(stats.t.ppf(0.5 + confidence / 2, dof)))

    def value(self, t) -> np.ndarray:
        return self.a + self.b * (np.asarray(t, float) - self.tbar)

    def band(self, t) -> tuple[np.ndarray, np.ndarray]:
        """The confidence band of the fitted mean at times t."""
        t = np.asarray(t, float)
        h = self.tcrit * self.s * np.sqrt(1 / self.n + (t - self.tbar) ** 2 / max(self.sxx, 1e-300))
        v = self.value(t)
        return v - h, v + h

    @property
    def slope_ci(self) -> tuple[float, float]:
        se = self.s / np.sqrt(self.sxx) if self.sxx > 0 else np.inf
        return self.b - self.tcrit * se, self.b + self.tcrit * se

    def reaches(self, limit: float, t_now: float, horizon_days: float) -> tuple[float, float, float] | None:
        """(expected, earliest, latest) day the mean reaches ``limit`` (earliest: upper band, latest:
        lower band; inf where beyond the horizon); None when it is not rising."""
        if self.b <= 0:
            return None
        if self.value(t_now) >= limit:
            return t_now, t_now, t_now
        t = t_now + np.linspace(0.0, horizon_days, 20001)
        lo, hi = self.band(t)
        expected = float((limit - self.a) / self.b + self.tbar)

        def first(arr):
            k = np.flatnonzero(arr >= limit)
            return float(t[k[0]]) if k.size else float("inf")
        return (expected if expected <= t[-1] else float("inf")), first(hi), first(lo)


def segment_trends(rows: list[dict], cfg: TrendConfig = TrendConfig()) -> tuple[list[dict], list[dict]]:
    """Trends of the quality index. ``rows``: dicts with start_m, end_m, day (since the line's first
    run), run_id, left_sd_mm, right_sd_mm (complete segments only). Returns (one row per segment and
    rail, the index over time with its band: one row per segment, rail and run)."""
    by_seg: dict[tuple[float, float], list[dict]] = {}
    for r in rows:
        by_seg.setdefault((r["start_m"], r["end_m"]), []).append(r)
    trends, series = [], []
    for (a, b), rs in sorted(by_seg.items()):
        rs = sorted(rs, key=lambda r: r["day"])
        t = np.array([r["day"] for r in rs])
        for rail in ("left", "right"):
            y = np.array([r[f"{rail}_sd_mm"] for r in rs])
            row = {"start_m": a, "end_m": b, "rail": rail, "runs": len(rs), "first_day": float(t[0]),
                   "last_day": float(t[-1]), "sd_mm_last": float(y[-1])}
            if len(rs) < cfg.min_runs or np.ptp(t) < cfg.min_span_days:
                trends.append({**row, "status": "too few runs"})
                continue
            fit = LinearTrend.fit(t, y, cfg.confidence)
            lo, hi = fit.slope_ci
            base = float(fit.value(t[0]))
            yr = 365.25
            rel = (fit.b * yr / base, lo * yr / base, hi * yr / base)
            now = float(fit.value(t[-1]))
            status = "over alert limit" if now >= cfg.alert_sd_mm else \
                "worsening" if rel[1] > cfg.worsening_rate_per_year else "stable"
            fc = fit.reaches(cfg.alert_sd_mm, float(t[-1]), cfg.horizon_years * yr)
            trends.append({**row, "status": status, "sd_mm_fit_now": now, "sd_mm_fit_first": base,
                           "rate_mm_per_year": fit.b * yr, "rate_ci_lo_mm_per_year": lo * yr,
                           "rate_ci_hi_mm_per_year": hi * yr, "rel_rate_per_year": rel[0],
                           "rel_rate_ci_lo_per_year": rel[1], "rel_rate_ci_hi_per_year": rel[2],
                           "alert_day": fc[0] if fc else float("inf"),
                           "alert_day_earliest": fc[1] if fc else float("inf"),
                           "alert_day_latest": fc[2] if fc else float("inf"), "scatter_mm": fit.s})
            band_lo, band_hi = fit.band(t)
            series += [{"start_m": a, "end_m": b, "rail": rail, "run_id": r["run_id"], "day": float(tt),
                        "sd_mm": float(yy), "fit_mm": float(fit.value(tt)), "ci_lo_mm": float(bl),
                        "ci_hi_mm": float(bh)}
                       for r, tt, yy, bl, bh in zip(rs, t, y, band_lo, band_hi)]
    return trends, series


def cluster_defects(rows: list[dict], tol_m: float) -> list[list[dict]]:
    """Detections (dicts with rail, chainage_m, ...) grouped per rail: a gap > tol starts a new group,
    and one run contributes at most one detection (the deepest) to a group."""
    out = []
    for rail in sorted({r["rail"] for r in rows}):
        rs = sorted((r for r in rows if r["rail"] == rail), key=lambda r: r["chainage_m"])
        group: list[dict] = []
        for r in rs:
            if group and r["chainage_m"] - group[-1]["chainage_m"] > tol_m:
                out.append(group)
                group = []
            group.append(r)
        if group:
            out.append(group)
    deduped = []
    for g in out:
        best: dict[str, dict] = {}
        for r in g:
            if r["run_id"] not in best or abs(r["amplitude_mm"]) > abs(best[r["run_id"]]["amplitude_mm"]):
                best[r["run_id"]] = r
        deduped.append(sorted(best.values(), key=lambda r: r["day"]))
    return deduped


def fit_depth_mm(x_m: np.ndarray, z_m: np.ndarray, x0_m: float, length_m: float, kind: str) -> float:
    """Depth (mm, positive = dip) of a defect of known kind, centre and length in a profile window:
    least squares on [1, u, u², shape] over ±(λ/2 + 1 m); NaN when the window is not covered."""
    half = length_m / 2 + 1.0
    w = np.abs(np.asarray(x_m) - x0_m) <= half
    if w.sum() < 20 or np.ptp(x_m[w]) < 1.8 * half:
        return float("nan")
    x, z = np.asarray(x_m)[w], np.asarray(z_m)[w]
    u = (x - x0_m) / half
    shape = Defect("dipped_joint" if kind == "dipped_joint" else "weld", "left", x0_m, 1.0, length_m)(x)
    A = np.column_stack([np.ones_like(u), u, u ** 2, shape])          # shape: the profile of a 1 mm dip, m
    coef, *_ = np.linalg.lstsq(A, z, rcond=None)
    return float(coef[3])


def defect_trends(detections: list[dict], runs: list[dict], cfg: TrendConfig = TrendConfig(),
                  profile_window=None) -> list[dict]:
    """One row per defect (group of detections). ``detections``: rail, chainage_m, kind, amplitude_mm,
    length_m, run_id, day; ``runs``: run_id, day, chainage_from_m, chainage_to_m (ok runs);
    ``profile_window(x_lo, x_hi, rail)``, if given: run_id → (chainage, profile) of every run there,
    for the depth refit (otherwise the detector's depths are used)."""
    out = []
    for g in cluster_defects(detections, cfg.cluster_tol_m):
        x = float(np.median([r["chainage_m"] for r in g]))
        seen = {r["run_id"]: r for r in g}
        covering = sorted((r for r in runs if r["chainage_from_m"] + cfg.cover_margin_m <= x
                           <= r["chainage_to_m"] - cfg.cover_margin_m), key=lambda r: r["day"])
        hits = [r["run_id"] in seen for r in covering]
        n_cov, n_seen = len(covering), len(g)
        kinds = [r["kind"] for r in g]
        row = {"chainage_m": x, "rail": g[0]["rail"], "kind": max(set(kinds), key=kinds.count),
               "length_m": float(np.median([r["length_m"] for r in g])), "runs_seen": n_seen,
               "runs_covering": n_cov, "first_seen_day": g[0]["day"], "last_seen_day": g[-1]["day"],
               "amplitude_mm_last": float(g[-1]["amplitude_mm"]),
               "amplitude_mm_max": float(max(abs(r["amplitude_mm"]) for r in g)),
               "growth_mm_per_month": float("nan"), "growth_ci_lo": float("nan"), "growth_ci_hi": float("nan"),
               "alarm_day": float("inf"), "alarm_day_earliest": float("inf"), "alarm_day_latest": float("inf"),
               "gone_after_day": float("nan"), "depth_source": "detector"}
        trailing_miss = len(hits) - (max(i for i, h in enumerate(hits) if h) + 1) if any(hits) else len(hits)
        leading_miss = next((i for i, h in enumerate(hits) if h), len(hits))
        if n_seen >= cfg.min_seen and trailing_miss >= cfg.min_missed:
            status = "gone"
            row["gone_after_day"] = float(covering[len(hits) - trailing_miss]["day"])
        elif leading_miss >= cfg.min_missed and all(hits[leading_miss:]) and n_seen >= cfg.min_seen:
            status = "new"
        else:
            status = "intermittent" if n_cov and n_seen < 0.5 * n_cov else "stable"
        if n_seen >= 3 and status in ("stable", "new") and np.ptp([r["day"] for r in g]) >= cfg.min_span_days:
            t = np.array([r["day"] for r in g])
            y = np.abs([r["amplitude_mm"] for r in g])
            if profile_window is not None:
                prof = profile_window(x - row["length_m"] / 2 - 1.5, x + row["length_m"] / 2 + 1.5, row["rail"])
                refit = np.array([fit_depth_mm(*prof[r["run_id"]], x, row["length_m"], row["kind"])
                                  if r["run_id"] in prof else np.nan for r in g])
                if np.isfinite(refit).sum() >= 3:
                    t, y = t[np.isfinite(refit)], np.abs(refit[np.isfinite(refit)])
                    row["depth_source"] = "profile refit"
            fit = LinearTrend.fit(t, y, cfg.confidence)
            lo, hi = fit.slope_ci
            row.update(growth_mm_per_month=fit.b * DAYS_PER_MONTH, growth_ci_lo=lo * DAYS_PER_MONTH,
                       growth_ci_hi=hi * DAYS_PER_MONTH, amplitude_mm_fit_now=float(fit.value(t[-1])))
            if lo * DAYS_PER_MONTH > cfg.growth_mm_per_month:
                status = "growing" if status == "stable" else "new, growing"
            fc = fit.reaches(cfg.alarm_mm, float(t[-1]), cfg.horizon_years * 365.25)
            if fc and status.endswith("growing"):
                row.update(alarm_day=fc[0], alarm_day_earliest=fc[1], alarm_day_latest=fc[2])
        row["status"] = status
        out.append(row)
    return out
