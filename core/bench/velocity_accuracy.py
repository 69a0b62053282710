"""Accuracy of the canopy-velocity methods (core/products/canopy_velocity.py) on a synthetic take whose
clouds have been reconstructed:

    python -m chutescope.core.bench.velocity_accuracy TAKE [--start K] [--pairs N] [options]
    main(argv) -> int     (prints the table; --json writes the figures)

For each frame pair k -> k+1 (frame sets, mapped to truth slots by their times):

 * KLT: the prethresholded frame-k cloud projected into --camera and tracked into frame k+1.
   Truth: the velocity of the fabric point that camera sees at each starting pixel (ray cast
   on the true mesh, core/synth/surface_truth.py). Also against the "line-of-sight
   consistent" truth, the true velocity minus the component KLT cannot see, solved the way
   klt_velocity does (zero along the optical axis): their difference is the cost of not
   knowing the out-of-plane motion, the rest is tracking and depth error.
 * CPD 2D (in the X-Y plane of the rig frame) and CPD 3D: cloud k registered onto cloud k+1.
   Truth: the velocity of the fabric point nearest each source point.

Only points within --surface-tol of the true canopy are scored (the others lie on lines,
hardware or are stray). Errors are in-plane (rig X-Y) unless labelled 3D. Subtracting one
vent velocity from estimate and truth alike leaves the error unchanged, so "raw" and "vent
subtracted" differ only in the signal the error is compared with: the RMS true in-plane
speed, and the RMS true in-plane speed relative to the true vent (the local motion: swing
about the confluence at a shorter lever, twist, breathing). With --vent-track, a measured
vent velocity (canopy_velocity.vent_velocity of that smoothed track at each pair's mid-time)
is subtracted from the estimates instead, and their error is taken against the true local
motion: that adds the vent track's velocity error.

Prethreshold (the paper's "points prethresholded by distance"): points whose camera-1 depth
lies within --depth-mad robust deviations (1.4826 MAD) of the frame's median.
"""
from __future__ import annotations

import argparse
import json
import sys
import math
import time
import tomllib
from pathlib import Path

import numpy as np

from ..products.canopy_velocity import cpd_velocity, klt_velocity, vent_velocity
from ..reconstruction.cloud_store import frame_file, read_frame_clouds
from ..errors import InputError
from ..geometry.rig_io import load_rig
from ..synth.surface_truth import surface_point_seen, true_surface_velocity, true_vent_velocity
from ..footage.take import load_take
from ..tracking.track_files import read_track_csv

METHODS = ("klt", "klt_los", "cpd2d", "cpd3d", "cpd3d_3d")
LABELS = {"klt": "KLT", "klt_los": "KLT vs line-of-sight truth", "cpd2d": "CPD 2D", "cpd3d": "CPD 3D (X-Y)",
          "cpd3d_3d": "CPD 3D (3D error)"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="chutescope bench velocity",
                                description="Canopy velocity (KLT, CPD 2D/3D) against the truth of a synthetic take.")
    p.add_argument("take", type=Path, help="synthetic take folder with analysis/clouds")
    p.add_argument("--start", type=int, default=0, help="first frame set k (default 0)")
    p.add_argument("--pairs", type=int, default=10, help="consecutive pairs k -> k+1 (default 10)")
    p.add_argument("--camera", default=None, help="camera for KLT (default: the first)")
    p.add_argument("--cloud", choices=("pairwise", "triplet"), default="pairwise")
    p.add_argument("--depth-mad", type=float, default=3.0, help="prethreshold half-width in robust sigmas")
    p.add_argument("--surface-tol", type=float, default=float("inf"),
                   help="score only the points within this distance of the true surface (m; default: every point)")
    p.add_argument("--max-points", type=int, default=2000, help="CPD source points")
    p.add_argument("--beta", type=float, help="CPD kernel width (default: cpd_velocity's)")
    p.add_argument("--lam", type=float, help="CPD regularization weight (default: cpd_velocity's)")
    p.add_argument("--w", type=float, help="CPD outlier weight (default: cpd_velocity's)")
    p.add_argument("--vent-track", type=Path,
                   help="a vent track file (TAKE/analysis/tracks/vent.csv) whose smoothed track gives a measured "
                        "vent velocity (vent_velocity at each pair's mid-time) to subtract as well")
    p.add_argument("--per-pair", action="store_true", help="also print one line per pair and method")
    p.add_argument("--json", type=Path, help="write the figures here as JSON")
    return p


def _prethreshold(cloud, n_mad: float) -> np.ndarray:
    depth = cloud.depth_m.astype(float)
    med = np.median(depth)
    sigma = 1.4826 * np.median(np.abs(depth - med))
    return np.abs(depth - med) <= n_mad * sigma


def _los_consistent(v_true: np.ndarray, points: np.ndarray, camera) -> np.ndarray:
    """The true velocity as klt_velocity can see it: moved along each line of sight r until
    its component along the optical axis z is zero, v - (v.z / r.z) r."""
    r = points - camera.center
    z = camera.optical_axis
    return v_true - ((v_true @ z) / (r @ z))[:, None] * r


def _cpd_options(args) -> dict:
    return {name: getattr(args, name) for name in ("beta", "lam", "w") if getattr(args, name) is not None}


def _pair(args, take, true_rig, plane_R, fps: float, k: int, vent_track) -> dict:
    tb = take.time_base
    fs_a, fs_b = tb.frame_set(k), tb.frame_set(k + 1)
    slot = int(round(fs_a.time_s * fps))
    if int(round(fs_b.time_s * fps)) != slot + 1:
        raise InputError(f"frame sets {k} and {k + 1} are not consecutive slots", path=take.root, frame=k)
    dt = fs_b.time_s - fs_a.time_s
    clouds_dir = take.paths.clouds
    ca = read_frame_clouds(frame_file(clouds_dir, k)).clouds[args.cloud]
    cb = read_frame_clouds(frame_file(clouds_dir, k + 1)).clouds[args.cloud]
    keep_a = _prethreshold(ca, args.depth_mad)
    xa, xb = ca.xyz[keep_a], cb.xyz[_prethreshold(cb, args.depth_mad)]
    vent = true_vent_velocity(take.root, slot)
    out = {"frame": k, "slot": slot, "dt_s": dt, "n_a": len(xa), "n_b": len(xb),
           "vent_speed_xy_m_s": float(np.linalg.norm(plane_R[:2] @ vent))}
    vent_measured = None
    if vent_track is not None:
        vent_measured = vent_velocity(vent_track.time_s, vent_track.xyz_smooth, 0.5 * (fs_a.time_s + fs_b.time_s))
        out["vent_error_xy_m_s"] = float(np.linalg.norm(plane_R[:2] @ (vent_measured - vent)))

    def score(name, v_est, v_true, seconds, extra=None):
        axes = np.eye(3) if name == "cpd3d_3d" else plane_R[:2]     # rig X-Y components, or all three

        def sq(v):
            return np.sum((v @ axes.T) ** 2, axis=1).tolist()
        out[name] = {"n": len(v_est), "err_sq": sq(v_est - v_true), "true_sq": sq(v_true),
                     "residual_sq": sq(v_true - vent), "seconds": seconds, **(extra or {})}
        if vent_measured is not None:   # local motion measured (measured vent off) against the true local motion
            out[name]["err_vent_sq"] = sq((v_est - vent_measured) - (v_true - vent))

    name = args.camera or take.camera_names[0]
    imgs_a, _ = take.read_frame_set(k)
    imgs_b, _ = take.read_frame_set(k + 1)
    if name in imgs_a and name in imgs_b:
        t0 = time.perf_counter()
        # the points this camera observes: at any other, it would track whatever hides them
        observed = (ca.cameras[keep_a] >> take.camera_names.index(name)) & 1 == 1
        xk = xa[observed]
        vf = klt_velocity(imgs_a[name], imgs_b[name], xk, take.rig[name], dt)
        seconds = time.perf_counter() - t0
        cam_true = true_rig[name]
        # the fabric at the pixel tracked (projected through the calibration), seen by the true camera
        seen = surface_point_seen(take.root, slot, cam_true, take.rig[name].project(xk))
        ok = vf.valid & np.all(np.isfinite(seen), axis=1)
        v_true, _ = true_surface_velocity(take.root, slot, seen[ok])
        depth_true = cam_true.world_to_camera(seen[ok])[:, 2]
        depth_est = take.rig[name].world_to_camera(xk[ok])[:, 2]
        # tracking noise implied by the forward-backward error: a return error of two tracks,
        # per-axis sigma s sqrt(2), has median magnitude 1.1774 s sqrt(2); one track's 2D rms is s sqrt(2)
        fb_m_s = vf.stats["median_fb_error_px"] / 1.1774 * np.median(depth_true) / take.rig[name].fx / dt
        extra = {"rejected": vf.stats["rejected"], "median_fb_error_px": vf.stats["median_fb_error_px"],
                 "fb_implied_m_s": float(fb_m_s),
                 "median_rel_depth_error": float(np.median(np.abs(depth_est / depth_true - 1)))}
        score("klt", vf.velocity[ok], v_true, seconds, extra)
        score("klt_los", vf.velocity[ok], _los_consistent(v_true, seen[ok], cam_true), seconds)
    for dims in (2, 3):
        vf = cpd_velocity(xa, xb, dt, plane_R=plane_R, dims=dims, max_points=args.max_points,
                          **_cpd_options(args))
        v_true, dist = true_surface_velocity(take.root, slot, vf.positions)
        ok = dist <= args.surface_tol
        extra = {"iterations": vf.stats["iterations"], "converged": vf.stats["converged"],
                 "median_distance_to_surface_m": float(np.median(dist))}
        score(f"cpd{dims}d", vf.velocity[ok], v_true[ok], vf.stats["seconds"], extra)
        if dims == 3:
            score("cpd3d_3d", vf.velocity[ok], v_true[ok], vf.stats["seconds"])
    return out


def _aggregate(pairs: list[dict]) -> dict:
    agg = {}
    for m in METHODS:
        rows = [p[m] for p in pairs if m in p]
        if not rows:
            continue
        err = np.concatenate([r["err_sq"] for r in rows])
        true = np.concatenate([r["true_sq"] for r in rows])
        res = np.concatenate([r["residual_sq"] for r in rows])
        agg[m] = {"pairs": len(rows), "n": int(len(err)), "rms_true_m_s": float(np.sqrt(true.mean())),
                  "rms_local_m_s": float(np.sqrt(res.mean())), "rms_err_m_s": float(np.sqrt(err.mean())),
                  "median_err_m_s": float(np.sqrt(np.median(err))),
                  "seconds_per_pair": float(np.mean([r["seconds"] for r in rows]))}
        if "err_vent_sq" in rows[0]:
            err_vent = np.concatenate([r["err_vent_sq"] for r in rows])
            agg[m]["rms_err_measured_vent_m_s"] = float(np.sqrt(err_vent.mean()))
    return agg


def render_table(report: dict) -> str:
    lines = [f"take {report['take']}  cloud {report['cloud']}  frames {report['start']}..{report['stop']}  "
             f"KLT camera {report['camera']}",
             f"true vent speed (rig X-Y): mean {report['vent_speed_mean_m_s']:.2f} m/s; prethreshold keeps "
             f"{report['mean_points']:.0f} points per frame; scored: "
             + ("every point" if report["surface_tol_m"] is None
                else f"the points within {report['surface_tol_m']:g} m of the true surface (--surface-tol)"),
             "",
             f"{'method':28s} {'pairs':>5s} {'points':>7s} {'true rms':>9s} {'local rms':>9s} {'err rms':>8s} "
             f"{'err med':>8s} {'err/true':>8s} {'err/local':>9s} {'s/pair':>7s}"]
    for m, a in report["methods"].items():
        lines.append(f"{LABELS[m]:28s} {a['pairs']:5d} {a['n']:7d} {a['rms_true_m_s']:9.3f} {a['rms_local_m_s']:9.3f} "
                     f"{a['rms_err_m_s']:8.3f} {a['median_err_m_s']:8.3f} {a['rms_err_m_s'] / a['rms_true_m_s']:8.3f} "
                     f"{a['rms_err_m_s'] / a['rms_local_m_s']:9.3f} {a['seconds_per_pair']:7.2f}")
    lines += ["", "m/s; true rms: true in-plane speed; local rms: true in-plane speed relative to the true vent; "
              "err med: median error magnitude",
              f"KLT: median forward-backward error {report['klt_fb_px']:.4f} px (implied tracking noise "
              f"{report['klt_fb_m_s']:.3f} m/s), median |depth error| {100 * report['klt_depth_rel']:.2f} % of depth; "
              f"rejected {report['klt_rejected']}",
              f"CPD options {report['cpd']} (the rest: cpd_velocity's defaults); median distance of the source "
              f"points to the true surface {report['cpd_dist_m']:.3f} m (= {report['cpd_dist_m'] / report['dt_s']:.0f} "
              "m/s per point over one frame)"]
    if report["vent_track"]:
        lines += ["", f"measured vent velocity (track {report['vent_track']}): in-plane error against the true vent "
                      f"rms {report['vent_error_rms_m_s']:.3f} m/s; local motion with it subtracted, error rms:"]
        lines += [f"  {LABELS[m]:28s} {a['rms_err_measured_vent_m_s']:8.3f}" for m, a in report["methods"].items()]
    return "\n".join(lines)


def run(args) -> dict:
    take = load_take(args.take)
    truth = tomllib.loads((take.root / "truth" / "truth.toml").read_text())
    fps = float(truth["parameters"]["fps"])
    true_rig = load_rig(take.root / "truth" / "cameras_true.toml")
    plane_R = take.rig.rig_frame()[0]
    vent_track = read_track_csv(args.vent_track) if args.vent_track else None
    pairs = []
    for k in range(args.start, args.start + args.pairs):
        pairs.append(_pair(args, take, true_rig, plane_R, fps, k, vent_track))
        if args.per_pair:
            p = pairs[-1]
            for m in METHODS:
                if m in p:
                    e = np.sqrt(np.mean(p[m]["err_sq"]))
                    print(f"k={p['frame']:4d} {LABELS[m]:28s} n={p[m]['n']:5d} err rms {e:7.3f} m/s "
                          f"(true rms {np.sqrt(np.mean(p[m]['true_sq'])):.3f})", flush=True)
    klt = [p["klt"] for p in pairs if "klt" in p]
    rejected = {r: sum(x["rejected"][r] for x in klt) for r in (klt[0]["rejected"] if klt else {})}
    return {"take": str(take.root), "cloud": args.cloud, "start": args.start, "stop": args.start + args.pairs,
            "camera": args.camera or take.camera_names[0], "surface_tol_m": args.surface_tol if math.isfinite(args.surface_tol) else None, "dt_s": float(np.mean([p["dt_s"] for p in pairs])),
            "vent_speed_mean_m_s": float(np.mean([p["vent_speed_xy_m_s"] for p in pairs])),
            "mean_points": float(np.mean([p["n_a"] for p in pairs])),
            "klt_fb_px": float(np.median([x["median_fb_error_px"] for x in klt])) if klt else float("nan"),
            "klt_fb_m_s": float(np.median([x["fb_implied_m_s"] for x in klt])) if klt else float("nan"),
            "klt_depth_rel": float(np.median([x["median_rel_depth_error"] for x in klt])) if klt else float("nan"),
            "klt_rejected": rejected,
            "cpd_dist_m": float(np.median([p["cpd3d"]["median_distance_to_surface_m"] for p in pairs])),
            "cpd": {**_cpd_options(args), "max_points": args.max_points},
            "vent_track": str(args.vent_track) if args.vent_track else None,
            "vent_error_rms_m_s": float(np.sqrt(np.mean([p["vent_error_xy_m_s"] ** 2 for p in pairs])))
            if vent_track is not None else None,
            "methods": _aggregate(pairs)}


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(list(argv))
    report = run(args)
    print(render_table(report), flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.json}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
