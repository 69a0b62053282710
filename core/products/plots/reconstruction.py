"""The reconstruction's statistics per frame set (points, reprojection) and their plot."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import finish_axes, new_figure, plot_line, save_figure


def reconstruction_stats(clouds_dir: str | Path) -> list[dict]:
    """Per frame set on disk (finished or failed), in frame order: frame, time_s, status
    ('ok' or the failure reason), points kept per kind, median reprojection error per kind,
    cameras used, and the meta's counts."""
    from ...reconstruction.cloud_store import failed_file, failed_frames, finished_frames, frame_file, read_failure, read_frame_clouds

    d = Path(clouds_dir)
    out = []
    for k in finished_frames(d):
        try:
            fc = read_frame_clouds(frame_file(d, k))
        except Exception as e:
            out.append({"frame": k, "time_s": None, "status": f"unreadable: {e}"})
            continue
        meta = fc.meta
        row = {"frame": k, "time_s": meta.get("time_s"), "status": "ok",
               "cameras_used": meta.get("cameras_used") or [], "n_tracks": meta.get("n_tracks"),
               "n_features": meta.get("n_features") or {}, "n_matches": meta.get("n_matches") or {}}
        for kind in ("pairwise", "triplet"):
            c = fc.clouds[kind]
            row[f"{kind}_points"] = len(c)
            row[f"{kind}_reproj_px"] = float(np.median(c.reproj_px)) if len(c) else None
            row[f"{kind}_triangulated"] = (meta.get(kind) or {}).get("triangulated")
        out.append(row)
    done = {r["frame"] for r in out}
    for k in failed_frames(d):
        if k in done:
            continue
        try:
            reason = str(read_failure(failed_file(d, k)).get("reason", "failed"))
        except Exception as e:
            reason = f"failed (record unreadable: {e})"
        out.append({"frame": k, "time_s": None, "status": reason})
    return sorted(out, key=lambda r: r["frame"])


def plot_reconstruction_stats(clouds_dir: str | Path, out_png: str | Path, stats: list[dict] | None = None) \
        -> Path | None:
    """Points per frame set (pairwise and triplet clouds) and their median reprojection
    error, failed frame sets marked; None (nothing written) when there is no cloud."""
    stats = reconstruction_stats(clouds_dir) if stats is None else stats
    ok = [r for r in stats if r.get("status") == "ok"]
    if not ok:
        return None
    use_time = all(r.get("time_s") is not None for r in ok)
    xs = lambda rows: np.array([r["time_s"] if use_time else r["frame"] for r in rows], float)  # noqa: E731
    x = xs(ok)
    fig = new_figure(10, 5.4)
    ax, ax2 = fig.subplots(2, 1, sharex=True)
    for kind, colour in (("pairwise", "C0"), ("triplet", "C1")):
        plot_line(ax, x, [r[f"{kind}_points"] for r in ok], ".-", color=colour, ms=3, label=f"{kind} cloud")
        plot_line(ax2, x, [np.nan if r[f"{kind}_reproj_px"] is None else r[f"{kind}_reproj_px"] for r in ok], ".-",
              color=colour, ms=3, label=f"{kind} cloud")
    failed = [r for r in stats if r.get("status") != "ok"]
    if failed:
        if use_time:     # failed frames have no time: place them between their neighbours' times
            f_ok = np.array([r["frame"] for r in ok], float)
            fx = np.interp([r["frame"] for r in failed], f_ok, x)
        else:
            fx = np.array([r["frame"] for r in failed], float)
        ax.plot(fx, np.zeros(len(fx)), "v", color="C3", ms=7, label=f"failed ({len(failed)})")
    finish_axes(ax, "", "points kept (–)")
    ax.set_ylim(bottom=0)
    ax.set_title("Reconstruction per frame set")
    finish_axes(ax2, "time (s)" if use_time else "frame set (–)", "median reprojection (px)")
    ax2.set_ylim(bottom=0)
    return save_figure(fig, Path(out_png))
