"""PNG plots of the ground-camera system products (paper 000, Figs. 12–17), in products/plots/:

    system_swing.png       image-plane swing angle per camera vs time (Fig. 13b)
    system_spectrum.png    each swing history's amplitude spectrum with its dominant frequency
    system_attitude.png    canopy–payload distance and plumb angle vs time (Fig. 14a)
    system_hodograph.png   horizontal projection of Δp (Fig. 14b)
    system_velocity.png    ENU groundspeed of canopy and payload (Fig. 15)
    system_aoa.png         spatial angle of attack of canopy and payload (Fig. 17)

Truth (synthetic takes) is drawn dashed where given. Every axis carries its unit.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .base import PLOTS_DIR, finish_axes, new_figure, save_figure


def _table(path: Path) -> dict[str, np.ndarray] | None:
    if not path.is_file():
        return None
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None

    def num(v):
        try:
            return float(v)
        except ValueError:
            return np.nan
    return {c: np.array([num(r[c]) for r in rows]) for c in rows[0] if c not in ("status", "source")} | \
        ({"source": [r["source"] for r in rows]} if "source" in rows[0] else {})


def plot_system_products(products_dir: str | Path, *, truth_columns: dict | None = None) -> list[Path]:
    out = Path(products_dir)
    plots = out / PLOTS_DIR
    plots.mkdir(parents=True, exist_ok=True)
    written = []
    swing = _table(out / "swing_image.csv")
    system = _table(out / "system.csv")
    freq = _table(out / "swing_frequency.csv")
    truth = truth_columns
    if swing is not None:
        cams = [c for c in swing if c.endswith("_swing_deg")]
        fig = new_figure(8, 3.5)
        ax = fig.add_subplot(111)
        for c in cams:
            ax.plot(swing["time_s"], swing[c], lw=0.8, label=c.removesuffix("_swing_deg"))
        finish_axes(ax, "time (s)", "image-plane swing (deg)")
        written.append(save_figure(fig, plots / "system_swing.png"))
        fig = new_figure(8, 3.5)
        ax = fig.add_subplot(111)
        t = swing["time_s"]
        dt = float(np.nanmedian(np.diff(t))) if len(t) > 1 else 1.0
        for c in cams:
            y = swing[c]
            good = np.isfinite(y)
            if good.sum() < 8:
                continue
            y = np.interp(t, t[good], y[good]) - np.nanmean(y)
            n_fft = 16 * len(y)
            spec = np.abs(np.fft.rfft(y * np.hanning(len(y)), n_fft)) * 2 / np.hanning(len(y)).sum()
            f = np.fft.rfftfreq(n_fft, dt)
            keep = f <= 2.0
            ax.plot(f[keep], spec[keep], lw=0.8, label=c.removesuffix("_swing_deg"))
        if freq is not None:
            for name, fr in zip(freq["source"], freq["frequency_hz"]):
                if np.isfinite(fr):
                    ax.axvline(fr, color="k", lw=0.5, ls=":")
        if truth is not None and "swing_frequency_hz" in truth:
            ax.axvline(truth["swing_frequency_hz"], color="r", lw=0.8, ls="--", label="truth")
        finish_axes(ax, "frequency (Hz)", "amplitude (deg)")
        written.append(save_figure(fig, plots / "system_spectrum.png"))
    if system is not None:
        t = system["time_s"]
        fig = new_figure(8, 5)
        ax1, ax2 = fig.add_subplot(211), fig.add_subplot(212)
        ax1.plot(t, system["distance_m"], lw=0.8, label="measured")
        ax2.plot(t, system["plumb_deg"], lw=0.8, label="measured")
        if truth is not None:
            d = np.column_stack([truth[f"canopy_{a}"] - truth[f"payload_{a}"] for a in "xyz"])
            ax1.plot(truth["time_s"], np.linalg.norm(d, axis=1), "r--", lw=0.8, label="truth")
            ax2.plot(truth["time_s"], np.degrees(np.arctan2(np.hypot(d[:, 0], d[:, 1]), d[:, 2])), "r--", lw=0.8,
                     label="truth")
        finish_axes(ax1, "time (s)", "canopy–payload distance (m)")
        finish_axes(ax2, "time (s)", "plumb angle θsp (deg)")
        written.append(save_figure(fig, plots / "system_attitude.png"))
        fig = new_figure(5, 5)
        ax = fig.add_subplot(111)
        ax.plot(system["hodograph_e_m"], system["hodograph_n_m"], lw=0.6)
        ax.set_aspect("equal", adjustable="datalim")
        finish_axes(ax, "Δp east (m)", "Δp north (m)", legend=False)
        written.append(save_figure(fig, plots / "system_hodograph.png"))
        fig = new_figure(8, 6)
        for i, (axis, label) in enumerate((("ve", "east"), ("vn", "north"), ("vu", "up"))):
            ax = fig.add_subplot(3, 1, i + 1)
            ax.plot(t, system[f"canopy_{axis}_m_s"], lw=0.8, label="canopy")
            ax.plot(t, system[f"payload_{axis}_m_s"], lw=0.8, label="payload")
            if truth is not None:
                ax.plot(truth["time_s"], truth[f"payload_v{'xyz'[i]}"], "r--", lw=0.6, label="payload truth")
            finish_axes(ax, "time (s)", f"V {label} (m/s)", legend=i == 0)
        written.append(save_figure(fig, plots / "system_velocity.png"))
        fig = new_figure(8, 3.5)
        ax = fig.add_subplot(111)
        ax.plot(t, system["canopy_aoa_deg"], lw=0.8, label="canopy")
        ax.plot(t, system["payload_aoa_deg"], lw=0.8, label="payload")
        finish_axes(ax, "time (s)", "spatial angle of attack αsp (deg)")
        written.append(save_figure(fig, plots / "system_aoa.png"))
    return written


def plot_canopy_relative(track_csv: str | Path, products_dir: str | Path) -> list[Path]:
    """canopy_relative.png: the payload camera's canopy twist and displacement vs time (paper
    000, Fig. 4), frames it could not measure marked along the bottom by their reason."""
    from ...tracking.canopy_relative_pose import read_canopy_relative

    rel = read_canopy_relative(track_csv)
    plots = Path(products_dir) / PLOTS_DIR
    fig = new_figure(8, 5)
    ax1, ax2 = fig.add_subplot(211), fig.add_subplot(212)
    ax1.plot(rel.time_s, rel.twist_deg, ".", ms=3, label="twist")
    reasons = sorted({s.split(":")[0] for s in rel.status if s != "ok"})
    for i, why in enumerate(reasons):
        m = np.array([s.split(":")[0] == why for s in rel.status])
        ax1.plot(rel.time_s[m], np.full(m.sum(), -175.0 + 10 * i), "|", ms=8, label=f"not measured: {why}")
    ax1.set_ylim(-185, 185)
    finish_axes(ax1, "time (s)", "canopy twist (deg)")
    ax2.plot(rel.time_s, 100 * rel.dxy_m[:, 0], lw=0.8, label="x (camera right)")
    ax2.plot(rel.time_s, 100 * rel.dxy_m[:, 1], lw=0.8, label="y (camera down)")
    finish_axes(ax2, "time (s)", "canopy displacement (cm)")
    return [save_figure(fig, plots / "canopy_relative.png")]
