"""``train-track-monitor report DIR``: figures (PNG) and a defect list from an ``estimate`` folder.

Reads profile.csv, defects.csv, quality.csv, summary.json and, where the bag
held ground truth, truth.csv and truth_defects.csv; an l_curve.json in DIR
(or given with --tune) adds the L-curve. Writes into DIR/report/:

- profile_left.png, profile_right.png: the rail by chainage, estimate and
  truth, detected defects (red: ERROR, orange: WARN) and true ones (rings),
  and a 40 m close-up as in the chapter's Figs. 11.2–11.5;
- psd.png: one-sided PSDs of estimate and truth per rail, by wavelength,
  with the German spectrum (low disturbance) for reference;
- defects.png: a close-up of every detected defect (up to 24), fit and truth;
- quality.png: the D1 standard deviation per 200 m segment and rail;
- scores.png: the band-score table (corr, nrmse) when truth was present;
- l_curve.png: the L-curve of tune, when found;
- report.md: what was run, the scores, the defect list for a work crew.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

RAILS = ("left", "right")


class ReportError(ValueError):
    """An output folder the report cannot read."""


def _read_csv(path: Path) -> np.ndarray | None:
    if not path.is_file():
        return None
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    return np.atleast_1d(data)


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})
    return plt


def load(dir_: Path) -> dict:
    d = Path(dir_)
    if not (d / "profile.csv").is_file() or not (d / "summary.json").is_file():
        raise ReportError(f"{d} is not an estimate output folder (no profile.csv / summary.json)")
    prof = np.loadtxt(d / "profile.csv", delimiter=",", skiprows=1, ndmin=2)
    if prof.shape[0] < 10:
        raise ReportError(f"{d}/profile.csv holds {prof.shape[0]} points: too few to draw")
    try:
        summary = json.loads((d / "summary.json").read_text())
    except json.JSONDecodeError as exc:
        raise ReportError(f"{d}/summary.json is not JSON ({exc})") from exc
    truth = np.loadtxt(d / "truth.csv", delimiter=",", skiprows=1, ndmin=2) if (d / "truth.csv").is_file() else None
    levels = {(round(float(d["chainage_m"]), 3), d["rail"]): d.get("level", "WARN")
              for d in summary.get("defects") or []}
    return {"x": prof[:, 0], "left": prof[:, 1], "right": prof[:, 2], "summary": summary, "truth": truth,
            "levels": levels,
            "defects": _read_csv(d / "defects.csv"), "truth_defects": _read_csv(d / "truth_defects.csv"),
            "quality": _read_csv(d / "quality.csv")}


def _is_error(r: dict, row) -> bool:
    """The defect's level as the estimator set it (summary.json), by chainage and rail."""
    return r["levels"].get((round(float(row["chainage_m"]), 3), str(row["rail"])), "WARN") == "ERROR"


def _defect_marks(ax, defects, rail, y, truth: bool, r: dict | None = None):
    if defects is None or defects.size == 0:
        return
    sel = defects[defects["rail"] == rail]
    if truth:
        ax.plot(sel["chainage_m"], np.full(sel.size, y), "o", mfc="none", mec="k", ms=8, label="true defect")
    else:
        err = np.array([_is_error(r, row) for row in sel], dtype=bool)
        for alarm, colour, name in ((False, "orange", "detected (WARN)"), (True, "red", "detected (ERROR)")):
            s = sel[err == alarm]
            if s.size:
                ax.plot(s["chainage_m"], np.full(s.size, y), "v", color=colour, ms=7, label=name)


SHOWN_M = 70.0   # profiles are drawn high-passed at the D2 band's upper wavelength


def _shown(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Zero-phase high-pass at SHOWN_M: acceleration-only estimates are blind to longer waves."""
    from scipy import signal
    dx = float(np.median(np.diff(x)))
    sos = signal.butter(2, 1.0 / SHOWN_M, btype="highpass", fs=1.0 / dx, output="sos")
    return signal.sosfiltfilt(sos, z)


def _truth_on(r: dict, rail: str) -> np.ndarray:
    return np.interp(r["x"], r["truth"][:, 0], r["truth"][:, 1 + RAILS.index(rail)])


def plot_profile(r: dict, rail: str, path: Path) -> None:
    plt = _plt()
    x, z = r["x"], _shown(r["x"], r[rail]) * 1e3
    zt = _shown(x, _truth_on(r, rail)) * 1e3 if r["truth"] is not None else None
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6.5), gridspec_kw={"height_ratios": [1.3, 1]})
    if zt is not None:
        a1.plot(x, zt, color="0.45", lw=0.7, label="truth")
    a1.plot(x, z, color="C0", lw=0.7, label="estimate (fused, 4 wheels)")
    y = np.nanmin(z) - 0.15 * np.ptp(z)
    _defect_marks(a1, r["truth_defects"], rail, y, truth=True)
    _defect_marks(a1, r["defects"], rail, y, truth=False, r=r)
    a1.set(title=f"{rail} rail: vertical roughness by chainage (both high-passed at {SHOWN_M:.0f} m)",
           xlabel="chainage (m)", ylabel="roughness (mm)")
    a1.legend(loc="upper right", fontsize=8, ncol=4)
    # a 40 m close-up in the middle (around the strongest defect if there is one)
    mid = x[x.size // 2]
    d = r["defects"]
    if d is not None and d.size and np.any(d["rail"] == rail):
        sel = d[d["rail"] == rail]
        mid = float(sel["chainage_m"][np.argmax(np.abs(sel["amplitude_mm"]))])
    w = (x >= mid - 20) & (x <= mid + 20)
    if zt is not None:
        a2.plot(x[w], zt[w], color="0.45", lw=1.2, label="truth")
    a2.plot(x[w], z[w], "C0--", lw=1.2, label="estimate")
    a2.set(title=f"close-up {mid - 20:.0f}–{mid + 20:.0f} m", xlabel="chainage (m)", ylabel="roughness (mm)")
    a2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _psd(z: np.ndarray, dx: float) -> tuple[np.ndarray, np.ndarray]:
    from scipy import signal
    f, p = signal.welch(z - z.mean(), fs=1.0 / dx, nperseg=min(z.size, int(2 ** np.ceil(np.log2(100 / dx)))))
    return f[1:], p[1:] / (2 * np.pi)        # cycles/m → PSD per rad/m


def plot_psd(r: dict, path: Path) -> None:
    from ..rail.roughness import german_psd
    plt = _plt()
    x = r["x"]
    dx = float(np.median(np.diff(x)))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, rail in zip(axes, RAILS):
        f, p = _psd(r[rail], dx)
        if r["truth"] is not None:
            ft, pt = _psd(_truth_on(r, rail), dx)
            ax.loglog(1 / ft, pt, color="0.45", lw=1.0, label="truth")
        ax.loglog(1 / f, p, "C0", lw=0.9, label="estimate")
        lam = np.geomspace(1, 120, 100)
        ax.loglog(lam, german_psd(2 * np.pi / lam, "low"), "k:", lw=1, label="German spectrum (low)")
        for lo, hi, name in ((3, 25, "D1"), (1, 3, "short"), (25, 70, "D2")):
            ax.axvspan(lo, hi, alpha=0.06, color={"D1": "g", "short": "b", "D2": "r"}[name])
            ax.text(np.sqrt(lo * hi), 1e-12, name, ha="center", fontsize=8)
        ax.set(title=f"{rail} rail: one-sided PSD", xlabel="wavelength (m)", ylabel="PSD (m²/(rad/m))",
               xlim=(0.15, 150))
        ax.invert_xaxis()
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_defects(r: dict, path: Path, max_panels: int = 24) -> int:
    plt = _plt()
    d = r["defects"]
    n = 0 if d is None else min(d.size, max_panels)
    cols = min(4, max(n, 1))
    rows = max(1, int(np.ceil(n / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.5 * rows), squeeze=False)
    shown = {rail: _shown(r["x"], r[rail]) for rail in RAILS}
    shown_truth = {rail: _shown(r["x"], _truth_on(r, rail)) for rail in RAILS} if r["truth"] is not None else {}
    for k, ax in enumerate(axes.ravel()):
        if k >= n:
            ax.axis("off")
            continue
        dd = d[k]
        c, rail = float(dd["chainage_m"]), str(dd["rail"])
        w = (r["x"] >= c - 3) & (r["x"] <= c + 3)
        if r["truth"] is not None:
            ax.plot(r["x"][w] - c, shown_truth[rail][w] * 1e3, color="0.45", lw=1.2)
        ax.plot(r["x"][w] - c, shown[rail][w] * 1e3, "C0", lw=1)
        ax.set_title(f"{rail} {c:.2f} m: {dd['kind']} {dd['amplitude_mm']:.2f} mm / {dd['length_m']:.2f} m",
                     fontsize=8, color="red" if _is_error(r, dd) else "darkorange")
        ax.set_xlabel("m from centre", fontsize=7)
        ax.set_ylabel("mm", fontsize=7)
    if n == 0:
        axes[0, 0].text(0.5, 0.5, "no defects detected", ha="center", va="center", transform=axes[0, 0].transAxes)
    fig.suptitle("detected defects (blue: estimate, grey: truth)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return n


def segment_note(coverage: float, complete: bool) -> str:
    """'' for a complete segment; 'partial (73 %)' where data covered only part of it; 'edge' where the
    segment was covered but not the 100 m beyond an end that the zero-phase D1 band-pass needs."""
    if complete:
        return ""
    if coverage < 0.995:
        return f"partial ({100 * coverage:.0f} %)"
    return "edge (< 100 m margin)"


def plot_quality(r: dict, path: Path) -> None:
    plt = _plt()
    q = r["quality"]
    truth_q = r["summary"].get("track_quality_truth") or []
    fig, ax = plt.subplots(figsize=(10, 3.8))
    if q is None or q.size == 0:
        ax.text(0.5, 0.5, "no complete 200 m segment in this run", ha="center", va="center", transform=ax.transAxes)
    else:
        centre = 0.5 * (q["start_m"] + q["end_m"])
        wdt = 0.35 * (q["end_m"] - q["start_m"])
        for k, rail in enumerate(RAILS):
            ax.bar(centre + (k - 0.5) * wdt, q[f"{rail}_sd_mm"], wdt, label=f"{rail} (estimate)",
                   color=("C0", "C1")[k], alpha=0.85)
            if truth_q:
                ax.plot(centre + (k - 0.5) * wdt, [t[f"{rail}_sd_mm"] for t in truth_q][:q.size], "k_", ms=14,
                        label="truth" if k == 0 else None)
        ax.set_xticks(centre, [f"{a:.0f}–{b:.0f}" + (f"\n{segment_note(v, c)}" if not c else "")
                               for a, b, v, c in zip(q["start_m"], q["end_m"], q["coverage"], q["complete"])],
                      fontsize=7)
    ax.set(title="track quality: standard deviation of the longitudinal level, D1 (3–25 m), per 200 m",
           xlabel="segment (m)", ylabel="σ (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_scores(r: dict, path: Path) -> bool:
    sc = r["summary"].get("scores")
    if not sc or "left" not in sc:
        return False
    plt = _plt()
    rows = []
    for rail in RAILS:
        for band in ("D1", "short", "D2"):
            b = sc[rail][band]
            rows.append([rail, band, f"{b['corr']:.5f}", f"{b['nrmse']:.4f}", f"{b['rms_true_mm']:.3f}"])
    fig, ax = plt.subplots(figsize=(7, 2.6))
    ax.axis("off")
    t = ax.table(cellText=rows, colLabels=["rail", "band", "corr", "nrmse", "rms true (mm)"], loc="center")
    t.scale(1, 1.3)
    ds = r["summary"].get("defect_scores") or {}
    if ds:
        ax.set_title(f"scores (evaluation.md); defects: recall {ds.get('recall')}, precision "
                     f"{ds.get('precision')}, false alarms/km {ds.get('false_alarms_per_km', 0):.2f}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def plot_lcurve(tune_json: Path, path: Path) -> bool:
    if not tune_json.is_file():
        return False
    from ..estimation.tuning import LCurve, plot_l_curve
    d = json.loads(tune_json.read_text())
    lc = LCurve(np.array(d["Qv"]), np.array(d["residual_mps2"]), np.array(d["input_norm_N"]),
                np.array([np.nan if v is None else v for v in d["curvature"]], dtype=float),
                int(np.argmin(np.abs(np.array(d["Qv"]) - d["Qv_best"]))), d.get("rule", "corner"))
    plot_l_curve(lc, path)
    return True


def write_report(dir_: str | Path, tune: str | Path | None = None) -> list[Path]:
    """All figures and report.md into DIR/report; returns the files written."""
    d = Path(dir_)
    r = load(d)
    out = d / "report"
    out.mkdir(exist_ok=True)
    files = []
    for rail in RAILS:
        plot_profile(r, rail, out / f"profile_{rail}.png")
        files.append(out / f"profile_{rail}.png")
    plot_psd(r, out / "psd.png")
    n_def = plot_defects(r, out / "defects.png")
    plot_quality(r, out / "quality.png")
    files += [out / "psd.png", out / "defects.png", out / "quality.png"]
    if plot_scores(r, out / "scores.png"):
        files.append(out / "scores.png")
    tune_json = Path(tune) / "l_curve.json" if tune else d / "l_curve.json"
    if plot_lcurve(tune_json, out / "l_curve.png"):
        files.append(out / "l_curve.png")
    files.append(_markdown(r, out, files, n_def))
    return files


def _markdown(r: dict, out: Path, files: list[Path], n_def: int) -> Path:
    s = r["summary"]
    lines = [f"# Rail roughness report: {s.get('bag')}", "",
             f"{s.get('duration_s', 0):.1f} s of {s.get('input')} input at {s.get('fs_Hz', 0):g} Hz; "
             f"estimator: {s.get('estimator', {}).get('model')}; chainage "
             f"{s['chainage_m'][0]:.1f}–{s['chainage_m'][1]:.1f} m." if s.get("chainage_m") else "", ""]
    d = r["defects"]
    lines += ["## Defects (for the work crew)", ""]
    if d is None or d.size == 0:
        lines += ["None detected.", ""]
    else:
        lines += ["| chainage (m) | rail | kind | depth (mm) | length (m) | score | action |",
                  "|---|---|---|---|---|---|---|"]
        for row in np.sort(d, order="chainage_m"):
            act = "inspect (ERROR)" if _is_error(r, row) else "monitor (WARN)"
            lines.append(f"| {row['chainage_m']:.2f} | {row['rail']} | {row['kind']} | {row['amplitude_mm']:.2f} | "
                         f"{row['length_m']:.2f} | {row['score']:.1f} | {act} |")
        lines.append("")
    q = r["quality"]
    if q is not None and q.size:
        lines += ["## Track quality (σ of the D1 band per 200 m)", "",
                  "| segment (m) | left (mm) | right (mm) | complete |", "|---|---|---|---|"]
        lines += [f"| {a:.0f}–{b:.0f} | {lft:.3f} | {rgt:.3f} | {'yes' if c else 'no: ' + segment_note(v, c)} |"
                  for a, b, lft, rgt, v, c in zip(q["start_m"], q["end_m"], q["left_sd_mm"], q["right_sd_mm"],
                                                  q["coverage"], q["complete"])]
        lines += ["", "A segment is complete when the data cover it and 100 m beyond each end (the zero-phase "
                  "D1 band-pass needs them); 'edge' segments are covered but lack a margin, 'partial' ones are "
                  "only partly covered; the estimate's worst-segment line counts complete ones only "
                  "(docs/evaluation.md).", ""]
    lines += ["## Figures", ""] + [f"![{f.stem}]({f.name})" for f in files]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
