"""Plain-text reports printed by the commands (modal table, fidelity)."""
from __future__ import annotations

from ..model.modal import DEFAULT_BAND_HZ, default_modes, fidelity, reduce, real_modal_form, select_modes
from ..model.track import coupled_vehicle, load_track
from ..model.statespace import continuous_model
from ..model.vehicle import load_vehicle


def model_report(vehicle_path: str | None = None, n_modes: int | None = None, track_path: str | None = None) -> str:
    """The modal table of a vehicle (on a track), the kept modes and the reduced model's fidelity."""
    track = load_track(track_path) if track_path else None
    n_modes = n_modes or default_modes(track)
    veh = coupled_vehicle(load_vehicle(vehicle_path), track)
    full = continuous_model(veh)
    modal = real_modal_form(full, veh)
    keep = select_modes(modal, n_modes)
    kept = {g.index for g in keep}
    red = reduce(modal, keep)
    fid = fidelity(full, red)
    lines = [
        f"vehicle: {veh.name} ({veh.source})" + (
            f", track {track.source}: P2 resonance {track.p2_frequency_Hz(_unsprung_kg(veh)):.1f} Hz"
            if track else ""),
        f"{veh.n_dof} DOFs, {full.n_states} states, {len(modal.groups)} modes "
        f"({sum(g.kind == 'pair' for g in modal.groups)} complex pairs, "
        f"{sum(g.kind == 'real' for g in modal.groups)} real)",
        "",
        f"{'#':>3} {'f [Hz]':>8} {'zeta':>6} {'kind':<5} {'dominant':<18} {'vert.':>5} {'particip.':>10} kept",
    ]
    for g in modal.groups:
        lines.append(f"{g.index:>3} {g.frequency_Hz:8.2f} {g.damping_ratio:6.3f} {g.kind:<5} "
                     f"{g.dominant_body + ' ' + g.dominant_motion:<18} {g.vertical_fraction:5.2f} "
                     f"{g.participation:10.2e} {'yes' if g.index in kept else ''}")
    lines += [
        "",
        f"reduced model: {n_modes} modes by participation in p -> y, {red.n_states} states, "
        "residual static correction",
        f"fidelity p -> y over {DEFAULT_BAND_HZ[0]}-{DEFAULT_BAND_HZ[1]} Hz: "
        f"RMS relative error {fid['rms_rel_error']:.4f}, max {fid['max_rel_error']:.4f} "
        f"at {fid['f_at_max_Hz']:.2f} Hz",
    ]
    return "\n".join(lines)


def _unsprung_kg(veh) -> float:
    """Mass per wheel of the wheelsets (the P2 model's unsprung mass)."""
    ws = [b["mass_kg"] for b in veh.data["bodies"] if b["name"].startswith("ws")]
    return float(sum(ws) / veh.Wv.shape[1])
