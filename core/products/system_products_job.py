"""The ground-camera system products (paper 000, Sec. IV) from the canopy and payload tracks.

    run_system_products(take, config=None) -> summary

Needs TAKE/analysis/tracks/canopy.csv and payload.csv (and their _2d.csv files for the
image-plane swing), written by `bin/chutescope track TAKE --target canopy,payload`.
Writes, under TAKE/analysis/products/:

    swing_image.csv      frame,time_s,<camera>_swing_deg ...   image-plane swing angle per camera
    swing_frequency.csv  source,frequency_hz,period_s,sigma_hz,amplitude,n_samples,n_filled,
                         duration_s,status   one row per camera and one for the 3D swing
                         ("tspi": the hodograph's principal component)
    system.csv           frame,time_s,distance_m,plumb_deg,plumb_azimuth_deg,hodograph_e_m,
                         hodograph_n_m,canopy_ve_m_s,canopy_vn_m_s,canopy_vu_m_s,payload_ve_m_s,
                         payload_vn_m_s,payload_vu_m_s,canopy_airspeed_m_s,payload_airspeed_m_s,
                         canopy_aoa_deg,payload_aoa_deg,status
    system_summary.json  options, wind used, frequencies, and accuracy against truth when the
                         take is synthetic (kind "ground")
    plots/system_*.png   (core.products.plots.system_plots)

Velocities come from a smoothing differentiator (a local cubic over `window_s`, by default
half the measured swing period); Δp, the distance, the plumb angle and the angle of attack's
axis use the positions as triangulated (their common pointing noise cancels in Δp); a frame whose canopy or payload has no position keeps its row, empty, with
the reason in `status`.
"""
from __future__ import annotations

import csv
import json
import math
import time
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..csv_table import write_csv
from ..errors import InputError
from ..options import check_option_keys
from .swing import dominant_frequency
from .system_motion import angle_of_attack_deg, angle_rms_deg, groundspeed, image_swing_deg, mean_wind, principal_swing, read_wind_profile, system_geometry, wind_at
from ..footage.take import Take, require_take, write_atomic
from ..tracking.track_files import read_track_2d_csv, read_track_csv

SYSTEM_COLUMNS = ["frame", "time_s", "distance_m", "plumb_deg", "plumb_azimuth_deg", "hodograph_e_m",
                  "hodograph_n_m", "canopy_ve_m_s", "canopy_vn_m_s", "canopy_vu_m_s", "payload_ve_m_s",
                  "payload_vn_m_s", "payload_vu_m_s", "canopy_airspeed_m_s", "payload_airspeed_m_s",
                  "canopy_aoa_deg", "payload_aoa_deg", "status"]
FREQUENCY_COLUMNS = ["source", "frequency_hz", "period_s", "sigma_hz", "amplitude", "n_samples", "n_filled",
                     "duration_s", "status"]


@dataclass
class SystemProductsConfig:
    window_s: float | None = None         # smoothing differentiator's window; None: half the swing period
    wind: list | None = None              # [VE, VN] m/s; None: the mean of canopy and payload groundspeed
    wind_profile: str | None = None       # CSV z_m,ve_mps,vn_mps instead of a constant wind
    f_min_hz: float | None = None         # swing frequency search band; None: 2 cycles over the record
    f_max_hz: float | None = 2.0
    plots: bool = True

    @classmethod
    def from_dict(cls, d: dict | None) -> "SystemProductsConfig":
        d = check_option_keys(cls, d, "system product")
        return cls(**d)


Config = SystemProductsConfig


def run(take: Take, config: SystemProductsConfig | None = None, progress=None) -> dict:
    """The job catalogue's entry (core.jobs): one step, reported when done."""
    summary = run_system_products(take, config)
    if progress is not None:
        progress(1, 1, stage="system products")
    return summary


SYSTEM_TRACK_FILES = ("canopy.csv", "payload.csv", "canopy_2d.csv", "payload_2d.csv")


def has_system_tracks(take: Take) -> bool:
    """Whether the take has ground-camera tracks: any of their files (an incomplete set is an
    error run_system_products names, not a reason to skip the products silently)."""
    tracks = take.paths.tracks
    return any((tracks / f).is_file() for f in SYSTEM_TRACK_FILES)


def _truth(take: Take) -> tuple[dict, dict] | None:
    """(truth.toml, columns of truth/system.csv) of a synthetic ground take, else None."""
    if take.ground_truth is None or not Path(take.ground_truth).is_file():
        return None
    doc = tomllib.loads(Path(take.ground_truth).read_text())
    table = Path(take.ground_truth).parent / "system.csv"
    if doc.get("kind") != "ground" or not table.is_file():
        return None
    with table.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return doc, {c: np.array([float(r[c]) for r in rows]) for c in rows[0]}


def _swing_rows(tracks: Path, frames: np.ndarray, times: np.ndarray) -> tuple[list[str], np.ndarray]:
    """Per camera its image-plane swing angle (n, V) from the two 2D track files."""
    canopy = read_track_2d_csv(tracks / "canopy_2d.csv")
    payload = read_track_2d_csv(tracks / "payload_2d.csv")
    names = [n for n in canopy if n in payload]
    out = np.full((len(frames), len(names)), np.nan)
    index = {int(f): i for i, f in enumerate(frames)}
    for v, name in enumerate(names):
        c, p = canopy[name], payload[name]
        pmap = {int(f): i for i, f in enumerate(p.frame)}
        for i, f in enumerate(c.frame):
            j = pmap.get(int(f))
            if j is None or int(f) not in index:
                continue
            # measured in 2D (the file leaves u, v empty otherwise), whatever the 3D stage made of
            # the view: the image-plane swing needs no gimbal angles and no other camera
            if np.all(np.isfinite(c.uv[i])) and np.all(np.isfinite(p.uv[j])):
                out[index[int(f)], v] = image_swing_deg(c.uv[i], p.uv[j])
    return names, out


def run_system_products(take: Take, config: SystemProductsConfig | None = None) -> dict:
    require_take(take, "run_system_products")
    config = config or SystemProductsConfig()
    started = time.time()
    tracks = take.paths.tracks
    missing = [f for f in SYSTEM_TRACK_FILES if not (tracks / f).is_file()]
    if missing:
        raise InputError(f"the take's canopy and payload tracks are missing {', '.join(missing)}", path=tracks,
                         fix=f"run `bin/chutescope track {take.root} --target canopy,payload` (again)")
    profile = read_wind_profile(config.wind_profile) if config.wind_profile else None
    if config.wind is not None and len(config.wind) != 2:
        raise InputError(f"wind {config.wind!r}: give two numbers VE,VN in m/s")
    canopy = read_track_csv(tracks / "canopy.csv")
    payload = read_track_csv(tracks / "payload.csv")
    if not np.array_equal(canopy.frame, payload.frame):
        raise InputError("canopy.csv and payload.csv list different frame sets", path=tracks,
                         fix="re-run the canopy,payload tracking so that both come from one run")
    t = canopy.time_s
    Pc = np.where(canopy.ok[:, None], canopy.xyz, np.nan)
    Pp = np.where(payload.ok[:, None], payload.xyz, np.nan)
    # the 3D swing first: its period sets the differentiator's window
    tspi_swing = dominant_frequency(t, principal_swing(Pc - Pp), f_min_hz=config.f_min_hz, f_max_hz=config.f_max_hz)
    window, window_why = _window(config, tspi_swing, t)
    Vc, Vp = groundspeed(t, Pc, window), groundspeed(t, Pp, window)
    if profile is not None:
        wind_c, wind_p, wind_text = wind_at(Pc[:, 2], profile), wind_at(Pp[:, 2], profile), "profile"
    else:
        w = np.array([*config.wind, 0.0]) if config.wind is not None else mean_wind(Vc, Vp)
        wind_c = wind_p = np.broadcast_to(w, Vc.shape)
        wind_text = "given" if config.wind is not None else "mean groundspeed of canopy and payload"
    Ac, Ap = Vc - wind_c, Vp - wind_p
    # Δp from the positions as measured: the pointing noise that dominates each position is
    # common to canopy and payload (same camera, same frame) and cancels in the difference,
    # while smoothing would cut the swing's peaks
    geo = system_geometry(Pc, Pp)
    aoa_c = angle_of_attack_deg(Pc, Pp, Ac)
    aoa_p = angle_of_attack_deg(Pc, Pp, Ap)

    out = take.paths.products
    rows = []
    for i, k in enumerate(canopy.frame):
        why = [f"canopy: {canopy.status[i]}"] if not canopy.ok[i] else []
        why += [f"payload: {payload.status[i]}"] if not payload.ok[i] else []
        values = [geo.distance_m[i], geo.plumb_deg[i], geo.plumb_azimuth_deg[i], geo.delta[i, 0], geo.delta[i, 1],
                  *Vc[i], *Vp[i], np.linalg.norm(Ac[i]), np.linalg.norm(Ap[i]), aoa_c[i], aoa_p[i]]
        if why:
            values = [math.nan] * len(values)
        status = "; ".join(why) if why else ("ok" if np.all(np.isfinite(values)) else "too few samples to smooth")
        rows.append([int(k), t[i], *values, status])
    files = {"system": str(write_csv(out / "system.csv", SYSTEM_COLUMNS, rows))}

    names, swing = _swing_rows(tracks, canopy.frame, t)
    files["swing_image"] = str(write_csv(out / "swing_image.csv", ["frame", "time_s"] + [f"{n}_swing_deg" for n in names],
                                         [[int(k), t[i], *swing[i]] for i, k in enumerate(canopy.frame)]))
    freqs = {n: dominant_frequency(t, swing[:, v], f_min_hz=config.f_min_hz, f_max_hz=config.f_max_hz)
             for v, n in enumerate(names)}
    freqs["tspi"] = tspi_swing
    files["swing_frequency"] = str(write_csv(out / "swing_frequency.csv", FREQUENCY_COLUMNS, [
        [name, f.frequency_hz, f.period_s, f.sigma_hz, f.amplitude, f.n_samples, f.n_filled, f.duration_s, f.status]
        for name, f in freqs.items()]))

    ok = np.array([r[-1] == "ok" for r in rows])
    summary = {
        "take": str(take.root), "options": asdict(config), "frame_sets": len(rows), "frames_ok": int(ok.sum()),
        "derivative_window_s": window, "derivative_window": window_why,
        "wind": {"source": wind_text, "ve_mps": float(np.nanmean(wind_c[:, 0])),
                 "vn_mps": float(np.nanmean(wind_c[:, 1]))},
        "swing_frequency": {n: f.as_dict() for n, f in freqs.items()},
        "distance_m": _stats(geo.distance_m[ok]), "plumb_deg": _stats(geo.plumb_deg[ok]),
        "files": files,
    }
    truth = _truth(take)
    if truth is not None:
        summary["truth"] = _accuracy(truth, canopy.frame, ok, geo, aoa_c, aoa_p, Vc, Vp, freqs)
    if config.plots:
        from .plots.system_plots import plot_system_products

        truth_columns = None
        if truth is not None:
            truth_columns = dict(truth[1])
            if _swing_frequency_of(truth[0]):
                truth_columns["swing_frequency_hz"] = _swing_frequency_of(truth[0])
        summary["plots"] = [str(p) for p in plot_system_products(out, truth_columns=truth_columns)]
    summary["elapsed_s"] = round(time.time() - started, 3)
    write_atomic(out / "system_summary.json", json.dumps(summary, indent=2, default=float))
    return summary


def _window(config: SystemProductsConfig, swing, t: np.ndarray) -> tuple[float, str]:
    """The smoothing differentiator's window: given, else half the measured swing period (a
    local cubic over half a period follows the swing and averages the most noise; measured on
    the synthetic take, 0.35-0.6 of a period all keep the angle of attack within 0.5 deg RMS),
    else 1 s."""
    if config.window_s is not None:
        if not config.window_s > 0:
            raise InputError(f"derivative window {config.window_s!r} s must be positive")
        return float(config.window_s), "given"
    dt = float(np.nanmedian(np.diff(t))) if len(t) > 1 else 1.0
    if swing.status == "ok":
        return max(0.5 * swing.period_s, 6 * dt), f"half the 3D swing period {swing.period_s:.3f} s"
    return max(1.0, 6 * dt), f"1 s (no swing period: {swing.status})"


def _stats(v) -> dict:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"n": 0}
    return {"n": int(len(v)), "mean": float(v.mean()), "min": float(v.min()), "max": float(v.max()),
            "std": float(v.std())}


def _accuracy(truth, frames, ok, geo, aoa_c, aoa_p, Vc, Vp, freqs) -> dict:
    """Errors against a synthetic take's truth, over the frame sets with a product."""
    doc, col = truth
    index = {int(f): i for i, f in enumerate(col["frame"])}
    sel = [i for i, f in enumerate(frames) if ok[i] and int(f) in index]
    ti = [index[int(frames[i])] for i in sel]
    Pc = np.column_stack([col[f"canopy_{a}"] for a in "xyz"])[ti]
    Pp = np.column_stack([col[f"payload_{a}"] for a in "xyz"])[ti]
    Vc_t = np.column_stack([col[f"canopy_v{a}"] for a in "xyz"])[ti]
    Vp_t = np.column_stack([col[f"payload_v{a}"] for a in "xyz"])[ti]
    wind = np.array([*_wind_of(doc), 0.0])
    g = system_geometry(Pc, Pp)
    true_aoa_c = angle_of_attack_deg(Pc, Pp, Vc_t - wind)
    true_aoa_p = angle_of_attack_deg(Pc, Pp, Vp_t - wind)
    f_true = _swing_frequency_of(doc)
    return {
        "frames": len(sel),
        "plumb_rms_deg": angle_rms_deg(geo.plumb_deg[sel], g.plumb_deg),
        "canopy_aoa_rms_deg": angle_rms_deg(aoa_c[sel], true_aoa_c),
        "payload_aoa_rms_deg": angle_rms_deg(aoa_p[sel], true_aoa_p),
        "distance_rms_m": angle_rms_deg(geo.distance_m[sel], g.distance_m),
        "canopy_groundspeed_rms_m_s": float(np.sqrt(np.nanmean(np.sum((Vc[sel] - Vc_t) ** 2, axis=1)))),
        "payload_groundspeed_rms_m_s": float(np.sqrt(np.nanmean(np.sum((Vp[sel] - Vp_t) ** 2, axis=1)))),
        "swing_frequency_hz": f_true,
        "swing_frequency_error_percent": {n: 100 * (f.frequency_hz - f_true) / f_true
                                          for n, f in freqs.items() if f_true and math.isfinite(f.frequency_hz)},
        "wind": wind[:2].tolist(),
    }


def _wind_of(doc: dict) -> list[float]:
    w = doc.get("wind", {})
    return [float(w.get("east_m_s", w.get("ve_mps", 0.0))), float(w.get("north_m_s", w.get("vn_mps", 0.0)))]


def _swing_frequency_of(doc: dict) -> float | None:
    s = doc.get("swing", {})
    if "frequency_hz" in s:
        return float(s["frequency_hz"])
    if "period_s" in s:
        return 1.0 / float(s["period_s"])
    return None
