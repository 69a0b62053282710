"""Accuracy of a synthetic uplook take's products (core/products/products_job.py) against its truth:

    products_accuracy(take_root, products_dir) -> dict

* area: area_m2, area_smooth_m2, area_silhouette_m2 and the hull's area_hull_m2 against truth/area.csv (the exact projected area
  of the true mesh onto the same plane), per cent, per frame and summarised;
* tilt: tilt_deg against truth/motion.csv tilt_deg (canopy axis vs the projection axis);
* velocity: each method's per-point field (products/velocity/*.npz) against the true velocity
  of the fabric point nearest each point (core/synth/surface_truth.py), the in-plane part for
  in-plane fields; with the vent velocity subtracted, against the true motion relative to the
  true vent, and beside it the raw speeds, so the share the subtraction removes is visible;
  every point the method gave a velocity is scored (lines and gross depth errors included), and
  the points within 0.5 m of the true surface again as a second row ("near_surface");
* skirt: the diameter against the mean diameter of the true skirt ring about the true axis.

Frame set k is matched to truth slot round(time_s * fps) (equal to k without dropped frames).
"""
from __future__ import annotations

import csv
import tomllib
from pathlib import Path

import numpy as np


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(text: str) -> float:
    return float(text) if text not in ("", None) else float("nan")


def _slots(root: Path) -> tuple[float, int]:
    truth = tomllib.loads((root / "truth" / "truth.toml").read_text())
    return float(truth["parameters"]["fps"]), int(truth["parameters"]["n_frames"])


def _slot(time_s: float, fps: float) -> int:
    return int(round(time_s * fps))


def _percent_stats(errors: np.ndarray, within: float) -> dict:
    e = errors[np.isfinite(errors)]
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "mean_percent": float(e.mean()), "std_percent": float(e.std()),
            "max_abs_percent": float(np.abs(e).max()), f"within_{within:g}_percent": float((np.abs(e) <= within).mean())}


def area_accuracy(root: Path, products: Path) -> dict:
    fps, n_slots = _slots(root)
    true = {int(r["frame"]): float(r["area_m2"]) for r in _rows(root / "truth" / "area.csv")}
    frames, est, hull, smooth, sil = [], [], [], [], []
    for r in _rows(products / "area.csv"):
        s = _slot(float(r["time_s"]), fps)
        if s in true:
            frames.append(int(r["frame"]))
            est.append(100 * (_num(r["area_m2"]) / true[s] - 1))
            hull.append(100 * (_num(r["area_hull_m2"]) / true[s] - 1))
            smooth.append(100 * (_num(r.get("area_smooth_m2", "")) / true[s] - 1))
            sil.append(100 * (_num(r.get("area_silhouette_m2", "")) / true[s] - 1))
    est, hull, smooth, sil = np.array(est), np.array(hull), np.array(smooth), np.array(sil)
    worst = [int(frames[i]) for i in np.argsort(-np.nan_to_num(np.abs(est), nan=-1))[:5]] if frames else []
    return {"estimate": _percent_stats(est, 2.0), "hull": _percent_stats(hull, 2.0),
            "smoothed": _percent_stats(smooth, 2.0), "silhouette": _percent_stats(sil, 2.0),
            "worst_frames": worst, "per_frame_error_percent": dict(zip(map(str, frames), np.round(est, 3).tolist()))}


def tilt_accuracy(root: Path, products: Path) -> dict:
    fps, _ = _slots(root)
    true = {int(r["frame"]): float(r["tilt_deg"]) for r in _rows(root / "truth" / "motion.csv")}
    err = []
    for r in _rows(products / "tilt.csv"):
        s = _slot(float(r["time_s"]), fps)
        if s in true:
            err.append(_num(r["tilt_deg"]) - true[s])
    e = np.array(err)
    e = e[np.isfinite(e)]
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "rms_deg": float(np.sqrt(np.mean(e ** 2))), "mean_deg": float(e.mean()),
            "max_abs_deg": float(np.abs(e).max()), "within_0.2_deg": float((np.abs(e) <= 0.2).mean())}


NEAR_SURFACE_M = 0.5   # the second row's subset: points on the canopy (not lines, not gross depth errors)


def velocity_accuracy(root: Path, products: Path) -> dict:
    """Per method: the errors of every point the method gave a velocity (the headline keys), and
    under "near_surface" the same for the points within NEAR_SURFACE_M of the true surface."""
    from .surface_truth import true_surface_velocity, true_vent_velocity

    fps, n_slots = _slots(root)
    out = {}
    for method in ("klt", "cpd"):
        table = products / f"velocity_{method}.csv"
        if not table.is_file():
            continue
        scored = {"all": _VelocityErrors(), "near_surface": _VelocityErrors()}
        for r in _rows(table):
            k = int(r["frame"])
            f = products / "velocity" / f"{method}_{k:06d}.npz"
            if not f.is_file():
                continue
            d = np.load(f)
            s = _slot(float(r["time_s"]) - 0.5 * float(d["dt_s"]), fps)
            span = max(1, round(float(d["dt_s"]) * fps))   # the pair's slots apart (CPD: --cpd-span)
            if s + span >= n_slots:
                continue
            ok = d["valid"] & np.all(np.isfinite(d["velocity"]), axis=1)
            if not ok.any():
                continue
            v_true, dist = true_surface_velocity(root, s, d["positions"][ok], dt_frames=span)
            normal = d["plane_normal"] if np.all(np.isfinite(d["plane_normal"])) else None
            v_true_in = _in_plane(v_true, normal)
            vent_true = (_in_plane(true_vent_velocity(root, s, dt_frames=span), normal)
                         if np.all(np.isfinite(d["vent_velocity"])) else None)
            for name, sel in (("all", np.ones(len(dist), bool)), ("near_surface", dist < NEAR_SURFACE_M)):
                scored[name].add(d["velocity"][ok][sel], v_true_in[sel],
                                 None if vent_true is None else d["velocity_rel"][ok][sel], vent_true)
        res = scored["all"].summary()
        if res["pairs"]:
            res["near_surface"] = dict(scored["near_surface"].summary(), within_m=NEAR_SURFACE_M)
        out[method] = res
    return out


class _VelocityErrors:
    """Error norms of one subset of points, pooled over the pairs."""

    def __init__(self):
        self.err, self.err_rel, self.speed_true, self.speed_rel_true, self.speed_rel, self.pairs = [], [], [], [], [], 0

    def add(self, v, v_true, rel, vent_true):
        self.pairs += 1
        self.err.append(np.linalg.norm(v - v_true, axis=1))
        self.speed_true.append(np.linalg.norm(v_true, axis=1))
        if vent_true is not None:
            self.err_rel.append(np.linalg.norm(rel - (v_true - vent_true), axis=1))
            self.speed_rel_true.append(np.linalg.norm(v_true - vent_true, axis=1))
            self.speed_rel.append(np.linalg.norm(rel, axis=1))

    def summary(self) -> dict:
        cat = np.concatenate
        e = cat(self.err) if self.err else np.zeros(0)
        if not self.pairs or not len(e):
            return {"pairs": self.pairs, "points": 0}
        res = {"pairs": self.pairs, "points": int(len(e)), "rms_error_m_s": float(np.sqrt(np.mean(e ** 2))),
               "median_error_m_s": float(np.median(e)), "true_median_speed_m_s": float(np.median(cat(self.speed_true)))}
        er = cat(self.err_rel) if self.err_rel else np.zeros(0)
        if len(er):
            res.update({"rel_rms_error_m_s": float(np.sqrt(np.mean(er ** 2))),
                        "rel_median_speed_m_s": float(np.median(cat(self.speed_rel))),
                        "rel_true_median_speed_m_s": float(np.median(cat(self.speed_rel_true)))})
        return res


def _in_plane(v: np.ndarray, normal: np.ndarray | None) -> np.ndarray:
    if normal is None:
        return v
    return v - (v @ normal)[..., None] * normal


def skirt_accuracy(root: Path, products: Path) -> dict:
    import open3d as o3d

    from . import dgb_canopy as dgb

    fps, _ = _slots(root)
    ring = dgb.canopy_mesh(dgb.DGBDimensions(), dgb.InflatedShape()).ring("skirt")
    motion = {int(r["frame"]): np.array([float(r[c]) for c in ("axis_x", "axis_y", "axis_z")])
              for r in _rows(root / "truth" / "motion.csv")}
    err = []
    for r in _rows(products / "skirt.csv"):
        if r["status"] != "ok":
            continue
        s = _slot(float(r["time_s"]), fps)
        ply = root / "truth" / "canopy" / f"{s:06d}.ply"
        if not ply.is_file() or s not in motion:
            continue
        v = np.asarray(o3d.io.read_triangle_mesh(str(ply)).vertices)[ring]
        axis = motion[s] / np.linalg.norm(motion[s])
        c = v.mean(axis=0)
        d = (v - c) - np.outer((v - c) @ axis, axis)
        err.append(float(r["diameter_m"]) - 2 * float(np.linalg.norm(d, axis=1).mean()))
    e = np.array(err)
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "diameter_rms_error_m": float(np.sqrt(np.mean(e ** 2))),
            "diameter_mean_error_m": float(e.mean()), "diameter_max_abs_error_m": float(np.abs(e).max())}


def products_accuracy(take_root: str | Path, products_dir: str | Path, *, velocity: bool = True) -> dict:
    """velocity=False: the run computed no velocities, so files of an earlier run are not judged."""
    root, products = Path(take_root), Path(products_dir)
    out = {}
    for name, fn, needs in (("area", area_accuracy, "area.csv"), ("tilt", tilt_accuracy, "tilt.csv"),
                            ("velocity", velocity_accuracy, None), ("skirt", skirt_accuracy, "skirt.csv")):
        if (needs and not (products / needs).is_file()) or (name == "velocity" and not velocity):
            continue
        try:
            out[name] = fn(root, products)
        except Exception as e:  # truth comparison must never lose the products themselves
            out[name] = {"error": f"{type(e).__name__}: {e}"}
    return out
