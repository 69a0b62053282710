"""`chutescope bench accuracy TAKE`: a synthetic uplook take's results, as the commands left them
(`run TAKE`, or the steps one by one with any options), against the take's truth.

    main_bench(argv: list[str]) -> int       (argparse inside; prints the table)
    measure(take_root, *, cloud_step=5) -> dict

Nothing here changes or recomputes a result: it reads what is on disk and says which inputs
made it (the rig the clouds came from, the pivot the tilt was measured about), so a figure
measured after the default command is labelled `default` and one measured after the truth was
given in place of a default (the true rig as the calibration, `--pivot` at the truth's line
confluence) says so. Rows:

 * pose correction: each corrected angle against truth.toml [drift] (R_cal = D R_true), and the
   weak combination's stated 1 sigma;
 * clouds: every cloud_step-th frame set's pairwise and triplet points against that slot's true
   canopy (truth/canopy/K.ply): distance median, p95 and the share within 0.5 m, points per set;
 * vent: core/synth/vent_truth.vent_track_accuracy (2D per camera, 3D depth and lateral, the
   bound the rig geometry allows);
 * products: core/synth/products_truth.products_accuracy (area, tilt, velocities on all points
   and near the surface, skirt), and how often the stated sigma_m2 covers the area's error.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

from ..footage.take import load_take
from ..synth.surface_truth import read_truth


def _rig_label(take, rig_file: str | None) -> str:
    """default or truth-assisted, from the rig file a result says it was made with."""
    true_rig = take.root / "truth" / "cameras_true.toml"
    if rig_file is None:
        return "unknown (no summary)"
    path = Path(rig_file) if Path(rig_file).is_absolute() else take.root / rig_file
    if true_rig.is_file() and path.is_file() and path.read_bytes() == true_rig.read_bytes():
        return "truth-assisted: the true rig"
    if path.resolve() == take.paths.pose_rig.resolve():
        return "default: the calibration as given, pose-corrected"
    if path.resolve() == Path(take.calibration).resolve():
        return "default: the calibration as given (no pose correction)"
    return f"given: {rig_file}"


def _summary(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def inputs(take, truth: dict) -> dict:
    """Which inputs made the results, as each result's summary records them: default or
    truth-assisted, per result (the clouds, the vent track, the products)."""
    clouds_rig = _summary(take.paths.analysis / "reconstruct_run.json").get("rig")
    vent = _summary(take.paths.tracks / "vent_summary.json")
    products = _summary(take.paths.products / "products_summary.json")
    rigs = {"clouds": _rig_label(take, clouds_rig) if clouds_rig else None,
            "vent": _rig_label(take, vent.get("rig")) if vent else None,
            "products": _rig_label(take, products.get("rig")) if products else None}
    labels = {v for v in rigs.values() if v}
    rig = labels.pop() if len(labels) == 1 else "; ".join(f"{k}: {v}" for k, v in rigs.items() if v) or "no results"
    pivot = products.get("pivot")
    confluence = truth.get("parachute", {}).get("confluence_world")   # where uplook.py writes it
    source = vent.get("tilt_pivot_source")
    if pivot is None:
        pivot_label = "no products"
    elif confluence is not None and np.allclose(pivot, confluence, atol=1e-6):
        pivot_label = "truth-assisted: --pivot at the truth's line confluence"
    elif products.get("pivot_source", "").startswith("given"):
        pivot_label = "given by products --pivot"
    elif source and source.startswith("given"):
        pivot_label = "given by track --pivot"
    else:
        pivot_label = "default: the tracking's pivot"
    error = None if pivot is None or confluence is None else (np.asarray(pivot) - np.asarray(confluence)).tolist()
    return {"rig": rig, "rigs": rigs, "pivot": pivot_label, "pivot_xyz": pivot, "pivot_tracking_source": source,
            "pivot_error_m": error, "velocity": products.get("velocity_computed", True)}


def pose_errors(take, truth: dict) -> dict | None:
    from ..reconstruction.reconstruct_job import POSE_REPORT

    path = take.paths.pose / POSE_REPORT
    drift = truth.get("drift")
    if not path.is_file() or not drift:
        return None
    report = json.loads(path.read_text())
    err = [c[f"{a}_deg"] + drift[c["name"]][f"{a}_deg"] for c in report["corrections"]
           if c["name"] in drift for a in ("pitch", "yaw", "roll")]
    weak = report.get("weakest_combination") or {}
    return {"max_abs_deg": float(np.max(np.abs(err))) if err else None, "errors_deg": err,
            "weak_sigma_deg": weak.get("std_deg"), "weak_held": weak.get("held_at_calibration"),
            "depth_scale_sd_percent": weak.get("depth_scale_sd_percent"),
            "triplets": report.get("n_triplets_used"), "rms_px": (report.get("rms_before_px"), report.get("rms_after_px"))}


def cloud_errors(take, cloud_step: int) -> dict:
    from ..reconstruction.cloud_accuracy import distance_to_surface, surface_scene
    from ..reconstruction.cloud_store import frame_file, read_frame_clouds

    fps = take.time_base.fps
    dist, counts = {}, {}
    for k in range(0, take.time_base.n_sets, max(1, cloud_step)):
        f = frame_file(take.paths.clouds, k)
        slot = round(take.time_base.frame_set(k).time_s * fps)
        mesh = take.root / "truth" / "canopy" / f"{slot:06d}.ply"
        if not f.is_file() or not mesh.is_file():
            continue
        scene = surface_scene(mesh)
        for kind, cloud in read_frame_clouds(f).clouds.items():
            x = cloud.xyz[np.all(np.isfinite(cloud.xyz), axis=1)]
            dist.setdefault(kind, []).append(distance_to_surface(x, scene) if len(x) else np.zeros(0))
            counts.setdefault(kind, []).append(len(x))
    out = {}
    for kind, parts in dist.items():
        d = np.concatenate(parts)
        out[kind] = {"sets": len(parts), "points_per_set": float(np.mean(counts[kind])),
                     "median_m": float(np.median(d)) if len(d) else None,
                     "p95_m": float(np.percentile(d, 95)) if len(d) else None,
                     "within_0p5_m": float(np.mean(d <= 0.5)) if len(d) else None}
    return out


def area_sigma_coverage(take) -> dict | None:
    """|area error| / sigma_m2 per frame set: how often the stated 1 and 2 sigma cover it."""
    fps = take.time_base.fps
    truth_path, area_path = take.root / "truth" / "area.csv", take.paths.products / "area.csv"
    if not truth_path.is_file() or not area_path.is_file():
        return None
    true = {int(r["frame"]): float(r["area_m2"]) for r in csv.DictReader(open(truth_path))}
    z = []
    for r in csv.DictReader(open(area_path)):
        try:
            area, sigma = float(r["area_m2"]), float(r["sigma_m2"])
        except (KeyError, ValueError):
            continue
        slot = round(float(r["time_s"]) * fps)
        if slot in true and math.isfinite(area) and sigma > 0:
            z.append(abs(area - true[slot]) / sigma)
    if not z:
        return None
    z = np.array(z)
    return {"n": len(z), "within_1_sigma": float(np.mean(z <= 1)), "within_2_sigma": float(np.mean(z <= 2)),
            "median_ratio": float(np.median(z))}


def measure(take_root, *, cloud_step: int = 5) -> dict:
    from ..synth.products_truth import products_accuracy
    from ..synth.vent_truth import vent_track_accuracy

    take = load_take(take_root)
    truth = read_truth(take.root)
    out = {"take": str(take.root), "inputs": inputs(take, truth), "pose": pose_errors(take, truth),
           "clouds": cloud_errors(take, cloud_step) if take.paths.clouds.is_dir() else {}}
    out["vent"] = vent_track_accuracy(take.root) if (take.paths.tracks / "vent.csv").is_file() else None
    if (take.paths.products / "area.csv").is_file():
        out["products"] = products_accuracy(take.root, take.paths.products, velocity=out["inputs"]["velocity"])
        out["area_sigma"] = area_sigma_coverage(take)
    return out


def render(m: dict) -> str:
    f = lambda x, d=3: "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{d}f}"  # noqa: E731
    i = m["inputs"]
    pivot = i["pivot"] + (f" ({i['pivot_tracking_source']})" if i["pivot"].endswith("tracking's pivot") else "")
    if i.get("pivot_error_m") is not None:
        pivot += f"; minus the truth's line confluence: {np.round(i['pivot_error_m'], 4).tolist()} m"
    lines = [f"take {m['take']}", f"rig:   {i['rig']}", f"pivot: {pivot}", ""]
    p = m["pose"]
    if p:
        lines.append(f"pose correction: every angle within {f(p['max_abs_deg'], 4)} deg of the drift "
                     f"(weak combination 1 sigma {f(p['weak_sigma_deg'], 4)} deg = "
                     f"{f(p['depth_scale_sd_percent'], 2)} % of depth"
                     f"{', held at the calibration' if p['weak_held'] else ''}; {p['triplets']} triplets, "
                     f"RMS {f(p['rms_px'][0], 2)} -> {f(p['rms_px'][1], 3)} px)")
    for kind, c in m["clouds"].items():
        lines.append(f"{kind} cloud: {c['points_per_set']:.0f} points per set over {c['sets']} sets; distance to the "
                     f"true canopy median {f(c['median_m'])} m, p95 {f(c['p95_m'], 2)} m, within 0.5 m "
                     f"{100 * (c['within_0p5_m'] or 0):.0f} %")
    v = m.get("vent")
    if v:
        lines.append("vent 2D RMS: " + ", ".join(f"{n} {f(e['rms_px'])} px ({e['n']})" for n, e in v["views_2d"].items()))
        for label, e in v["points_3d"].items():
            if e["n"]:
                lines.append(f"vent 3D {label}: depth mean {e['depth_mean_m']:+.3f} m, RMS {f(e['depth_rms_m'])} m; "
                             f"lateral RMS {f(e['lateral_rms_m'], 4)} m ({e['n']} frame sets)")
        b = v["bound"]
        if b.get("depth_rms_m") is not None:
            lines.append(f"vent bound at {f(b['sigma_px_per_axis'])} px per axis: depth {f(b['depth_rms_m'])} m, "
                         f"lateral {f(b['lateral_rms_m'], 4)} m")
    t = m.get("products")
    if t:
        for key, label in (("estimate", "area_m2"), ("smoothed", "area_smooth_m2"), ("silhouette", "area_silhouette_m2"),
                           ("hull", "area_hull_m2")):
            e = t.get("area", {}).get(key, {})
            if e.get("n"):
                lines.append(f"{label}: mean {e['mean_percent']:+.2f} %, sd {e['std_percent']:.2f} %, max |error| "
                             f"{e['max_abs_percent']:.2f} %, within 2 %: {100 * e['within_2_percent']:.0f} % of {e['n']}")
        s = m.get("area_sigma")
        if s:
            lines.append(f"area error within sigma_m2: {100 * s['within_1_sigma']:.0f} % (1 sigma), "
                         f"{100 * s['within_2_sigma']:.0f} % (2 sigma) of {s['n']} frame sets")
        tl = t.get("tilt", {})
        if tl.get("n"):
            lines.append(f"tilt: RMS {f(tl['rms_deg'], 4)} deg, mean {tl['mean_deg']:+.4f}, max |error| "
                         f"{f(tl['max_abs_deg'], 4)} deg ({tl['n']} frame sets)")
        for method, e in t.get("velocity", {}).items():
            if not isinstance(e, dict):
                lines.append(f"velocity {method}: {e}")
                continue
            near = e.get("near_surface", {})
            if e.get("points"):
                lines.append(f"velocity {method}: RMS error {f(e['rms_error_m_s'])} m/s on all {e['points']} points, "
                             f"{f(near.get('rms_error_m_s'))} m/s on the {near.get('points', 0)} within "
                             f"{near.get('within_m', 0.5):g} m of the surface (true median speed "
                             f"{f(e['true_median_speed_m_s'])} m/s)")
        sk = t.get("skirt", {})
        if sk.get("n"):
            lines.append(f"skirt diameter: mean error {sk['diameter_mean_error_m']:+.3f} m, RMS "
                         f"{f(sk['diameter_rms_error_m'])} m ({sk['n']} frame sets)")
    return "\n".join(lines)


def main_bench(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="chutescope bench accuracy", description=__doc__.split("\n\n")[0])
    ap.add_argument("take", help="a synthetic uplook take after `run` (or its steps)")
    ap.add_argument("--cloud-step", type=int, default=5, help="score every N-th frame set's clouds (default 5)")
    ap.add_argument("--json", help="also write the figures to this file")
    a = ap.parse_args(argv)
    m = measure(a.take, cloud_step=a.cloud_step)
    print(render(m))
    if a.json:
        Path(a.json).write_text(json.dumps(m, indent=1, default=float))
    return 0
