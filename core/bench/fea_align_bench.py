"""How well the FEA alignment (core/fea/fea_align.py) places a canopy on a synthetic take's
reconstructed clouds, and whether an injected normal offset of the FEA surface is reported.

    main_bench(argv: list[str]) -> int       (argparse inside; prints the table)
    measure(root, ...) -> dict               the same figures as data

Truth: a take made by core/synth/uplook.make_uplook_take (truth/truth.toml, truth/motion.csv).
The canopy of slot k is dgb_canopy.canopy_mesh at that slot's breathing scale, placed by
R_wv Rvec(swing) Rz(twist) about the line confluence (checked against truth/canopy/k.ply).
--fea truth compares each frame set with its own true canopy (in the canopy frame: an FEA time
series that matches the take exactly; the alignment error is then well defined); --fea FILE
with one mesh in the canopy frame (e.g. the DGB canopy at scale 1: it differs from the breathing
canopy by up to +-3 % in radius, so its "true" placement, the confluence frame, is only
nominal). --fea is required and the pivot defaults to the vent track's, as `fea` runs: the
truth-assisted inputs (--fea truth, --pivot truth) are chosen by name, and the table's header
labels them TRUTH-ASSISTED. Per frame set and option set (align axis / icp with pool, axial anchor, cloud kind)
it runs fea_job.align_frames, the code `fea` runs, and reports:

    axis error      angle between the aligned FEA axis and the true canopy axis (deg)
    vent error      distance of the aligned FEA vent from its true position (m)
    offset          the fit's offset (measured minus FEA, along the normals) with sigma, and the
                    same with the FEA surface moved by --offset along its vertex normals; the
                    difference should read -offset
    mean signed     the plain mean signed distance of all points (the comparison.csv column)
                    for both surfaces
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..footage.take_paths import TakePaths
from .arguments import point


def _frames(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        if ":" in part:
            a, b = part.split(":")[:2]
            step = int(part.split(":")[2]) if part.count(":") == 2 else 1
            out.extend(range(int(a), int(b) + 1, step))
        elif part:
            out.append(int(part))
    return sorted(set(out))


class Truth:
    """The true canopy of each slot of a synthetic uplook take."""

    def __init__(self, root: Path):
        from ..synth import dgb_canopy as dgb
        from ..synth.uplook import vehicle_to_world

        path = root / "truth" / "truth.toml"
        if not path.is_file():
            raise InputError("not a synthetic take (no truth/truth.toml)", path=path,
                             fix="use a take made by `chutescope synth uplook`")
        self.truth = tomllib.loads(path.read_text())
        self.confluence = np.asarray(self.truth["parachute"]["confluence_world"], float)
        self.motion = {int(r["frame"]): r for r in csv.DictReader(open(root / "truth" / "motion.csv"))}
        self.R_wv, _ = vehicle_to_world()
        self.dims, self.shape = dgb.DGBDimensions(), dgb.InflatedShape()
        self._dgb = dgb
        self.root = root

    def transform(self, k: int) -> np.ndarray:
        from ..geometry.rotation import rot_z, rotation_from_rodrigues

        r = self.motion[k]
        R = self.R_wv @ rotation_from_rodrigues(np.radians([float(r["swing_x_deg"]), float(r["swing_y_deg"]), 0.0])) \
            @ rot_z(np.radians(float(r["twist_deg"])))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, self.confluence
        return T

    def canopy(self, k: int, check: bool = False):
        """(SurfaceMesh in the canopy frame, vent z) of slot k."""
        from ..meshes.fea_mesh import SurfaceMesh

        cm = self._dgb.canopy_mesh(self.dims, self.shape, float(self.motion[k]["breathing_scale"]))
        mesh = SurfaceMesh(vertices=cm.vertices.astype(float), triangles=cm.triangles.astype(np.int64))
        if check:
            import open3d as o3d

            ply = self.root / "truth" / "canopy" / f"{k:06d}.ply"
            if ply.is_file():
                v = np.asarray(o3d.io.read_triangle_mesh(str(ply)).vertices)
                T = self.transform(k)
                w = mesh.vertices @ T[:3, :3].T + T[:3, 3]
                if v.shape != w.shape or np.abs(v - w).max() > 1e-3:
                    raise InputError("the take's true canopy is not the default DGB canopy this bench rebuilds",
                                     path=ply, fix="use a take made by `chutescope synth uplook` with the defaults")
        return mesh, float(cm.profile["vent_z"])


def _inflate(mesh, offset):
    from ..meshes.fea_mesh import SurfaceMesh

    return SurfaceMesh(vertices=mesh.vertices + offset * mesh.vertex_normals(), triangles=mesh.triangles)


def measure(root, *, frames, fea, pivot=None, units="m", offset=0.05, options=None, kind="triplet",
            align_kind=None) -> dict:
    """Figures per option set: {name: {"frames": {k: {...}}, "summary": {...}}}."""
    from ..reconstruction.cloud_store import frame_file, read_frame_clouds
    from ..fea.fea_compare import SurfaceQuery, transform_points
    from ..fea.fea_job import points_and_covariances, align_frames, reconstruction_rig
    from ..meshes.fea_mesh import read_fea_mesh
    from ..tracking.track_job import read_vent_track

    root = Path(root)
    truth = Truth(root)
    track, track_pivot = read_vent_track(TakePaths.of(root).analysis)
    if track is None:
        raise InputError("the take has no vent track", path=TakePaths.of(root).tracks,
                         fix=f"run `bin/chutescope track {root} --target vent`")
    vents = {int(k): track.xyz_smooth[i] for i, k in enumerate(track.frame)}
    if pivot is None:
        if track_pivot is None:
            raise InputError("the vent track has no pivot", path=TakePaths.of(root).tracks,
                             fix="give --pivot X,Y,Z (the line confluence) or --pivot truth")
        piv, pivot_source = np.asarray(track_pivot, float), "tracked (the vent track's pivot, as `fea` uses it)"
    elif isinstance(pivot, str) and pivot == "truth":
        piv, pivot_source = truth.confluence, "TRUTH-ASSISTED: the true line confluence"
    else:
        piv, pivot_source = np.asarray(pivot, float), "given"
    rig, rig_source = reconstruction_rig(root)
    clouds = TakePaths.of(root).clouds
    frames = [k for k in frames if frame_file(clouds, k).is_file() and k in truth.motion]
    from ..fea.fea_job import POOL

    reach = max([POOL if o.get("pool", "auto") == "auto" else int(o["pool"]) for o in (options or {}).values()] + [0])
    targets = list(frames)
    frames = sorted({j for k in targets for j in range(k - reach, k + reach + 1)
                     if frame_file(clouds, j).is_file() and j in truth.motion})
    if fea == "truth":
        meshes = {k: truth.canopy(k, check=(i == 0)) for i, k in enumerate(frames)}
    else:
        m = read_fea_mesh(fea, units=units)
        meshes = {k: (m, None) for k in frames}
    order = sorted(frames)
    index = {k: i for i, k in enumerate(order)}
    mesh_list = [meshes[k][0] for k in order]
    compared, fit_pts = {}, {}
    for k in order:
        fc = read_frame_clouds(frame_file(clouds, k))
        x = fc.clouds[kind].xyz
        compared[k] = x[np.all(np.isfinite(x), axis=1)]
        ak = align_kind or kind
        fit_pts[k] = points_and_covariances(fc, ("triplet", "pairwise") if ak == "both" else (ak,), rig)
        if len(compared[k]) == 0:
            compared.pop(k)
            fit_pts.pop(k)
    order = [k for k in order if k in compared]
    results = {}
    for name, opt in (options or {"icp": {"align": "icp"}}).items():
        per = {}
        for off in (0.0, offset):
            ms = [m if off == 0 else _inflate(m, off) for m in mesh_list]
            t0 = time.time()
            # each frame's axis step uses its own mesh's axis and vent (mesh_axis); a pooled fit
            # works in the canonical frame of its middle frame's mesh
            als, failed, _ = align_frames({k: fit_pts[k] for k in order}, vents, piv, ms,
                                          mesh_of=lambda k: index[k], window_fit=False, targets=targets,
                                          **{key: v for key, v in opt.items() if key != "align"},
                                          align=opt.get("align", "icp"))
            seconds = time.time() - t0
            for k in [k for k in order if k in targets]:
                row = per.setdefault(k, {})
                if k in failed:
                    row.setdefault("failed", {})[off] = failed[k]
                    continue
                al = als[k]
                T = al.transform
                Tt = truth.transform(k)
                a_fit = T[:3, :3] @ al.fea_axis
                a_fit = a_fit / np.linalg.norm(a_fit)    # a fitted size scales it
                a_true = Tt[:3, :3] @ np.array([0.0, 0.0, 1.0])
                v_fit = transform_points(T, al.fea_vent)
                v_true = transform_points(Tt, al.fea_vent)
                d, _ = SurfaceQuery(ms[index[k]], T).signed_distance(compared[k])
                fit = al.fit or {}
                o = fit.get("fitted", {}).get("offset", {})
                row[off] = {"axis_deg": float(np.degrees(np.arccos(np.clip(a_fit @ a_true, -1, 1)))),
                            "vent_m": float(np.linalg.norm(v_fit - v_true)),
                            "vent_axial_m": float((v_fit - v_true) @ a_true),
                            "offset_m": o.get("value"), "offset_sigma_m": o.get("sigma"),
                            "weighted_mean_m": fit.get("frame", {}).get("weighted_mean_signed_m"),
                            "mean_signed_m": float(np.mean(d)), "dofs": fit.get("dofs_fitted"),
                            "axial_sigma_m": fit.get("fitted", {}).get("axial", {}).get("sigma")}
            per.setdefault("_seconds", {})[off] = seconds
        seconds = per.pop("_seconds")
        results[name] = {"frames": per, "summary": _summary(per, offset), "seconds": seconds}
    return {"frames": [k for k in order if k in targets], "pivot": piv.tolist(), "pivot_source": pivot_source,
            "fea_source": ("TRUTH-ASSISTED: each frame set's own true canopy" if fea == "truth" else f"the mesh {fea}"),
            "weights": rig_source, "results": results}


def _summary(per: dict, offset: float) -> dict:
    ok = [r for r in per.values() if 0.0 in r and offset in r]
    if not ok:
        return {"n": 0, "failed": len(per)}
    g = lambda key, o=0.0: np.array([np.nan if r[o][key] is None else r[o][key] for r in ok], float)
    ang, vent = g("axis_deg"), g("vent_m")
    d_off = g("offset_m", offset) - g("offset_m")
    d_mean = g("mean_signed_m", offset) - g("mean_signed_m")
    out = {"n": len(ok), "failed": len(per) - len(ok),
           "axis_deg_median": float(np.median(ang)), "axis_deg_max": float(np.max(ang)),
           "vent_m_median": float(np.median(vent)), "vent_m_p90": float(np.percentile(vent, 90)),
           "vent_m_max": float(np.max(vent)),
           "within_2cm_0p1deg": float(np.mean((vent <= 0.02) & (ang <= 0.1))),
           "mean_signed_m_median": float(np.median(g("mean_signed_m"))),
           "mean_signed_injected_m_median": float(np.median(g("mean_signed_m", offset))),
           "mean_signed_delta_m_median": float(np.median(d_mean))}
    if np.isfinite(d_off).any():
        fin = np.isfinite(d_off)
        out.update({"offset_m_median": float(np.nanmedian(g("offset_m"))),
                    "offset_injected_m_median": float(np.nanmedian(g("offset_m", offset))),
                    "offset_delta_m_median": float(np.median(d_off[fin])),
                    "offset_delta_m_min": float(np.min(d_off[fin])), "offset_delta_m_max": float(np.max(d_off[fin])),
                    "offset_delta_within_1cm": float(np.mean(np.abs(d_off[fin] + offset) <= 0.01)),
                    "offset_injected_within_1cm": float(np.mean(np.abs(g("offset_m", offset)[fin] + offset) <= 0.01)),
                    "offset_sigma_m_median": float(np.nanmedian(g("offset_sigma_m")))})
    return out


OPTION_SETS = {
    "axis": {"align": "axis"},
    "icp-pool0": {"align": "icp", "pool": 0},
    "icp-pool2": {"align": "icp", "pool": 2},
    "icp-pool5": {"align": "icp", "pool": 5},
    "icp-auto": {"align": "icp", "pool": "auto"},
    "icp-pool8": {"align": "icp", "pool": 8},
    "icp-pool5-vent": {"align": "icp", "pool": 5, "axial": "vent"},
    "icp-pool5-skirt": {"align": "icp", "pool": 5, "axial": "skirt"},
    "icp-pool5-twisthold": {"align": "icp", "pool": 5, "twist": "hold"},
    "icp-pool5-free": {"align": "icp", "pool": 5, "hold": ()},
}


def main_bench(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="chutescope bench fea-align", description=__doc__.split("\n\n")[0])
    ap.add_argument("take", help="a synthetic uplook take with clouds and a vent track")
    ap.add_argument("--frames", default="0:99", help="frame sets, e.g. 0:99 or 0:99:5 or 3,7 (default 0:99)")
    ap.add_argument("--pivot", type=point(3, keyword="truth"), help="x,y,z of the axis pivot, or 'truth' (the true line confluence: a "
                                    "truth-assisted figure); default: the vent track's pivot, as `fea` uses it")
    ap.add_argument("--fea", required=True, help="a mesh file in the canopy frame (as `fea --mesh` reads it), or "
                                                 "'truth' (each frame set's own true canopy: a truth-assisted figure)")
    ap.add_argument("--units", default="m")
    ap.add_argument("--offset", type=float, default=0.05, help="injected normal offset of the FEA surface (m)")
    ap.add_argument("--options", default="axis,icp-pool0,icp-pool5,icp-pool5-vent",
                    help="option sets: " + ", ".join(OPTION_SETS))
    ap.add_argument("--kind", default="triplet", choices=("triplet", "pairwise"))
    ap.add_argument("--align-kind", default=None, choices=("triplet", "pairwise", "both"))
    ap.add_argument("--per-frame", action="store_true", help="print every frame set")
    a = ap.parse_args(argv)
    try:
        opts = {n: OPTION_SETS[n] for n in a.options.split(",")}
    except KeyError as e:
        print(f"unknown option set {e}; choose from {', '.join(OPTION_SETS)}", file=sys.stderr)
        return 2
    m = measure(Path(a.take), frames=_frames(a.frames), pivot=a.pivot, fea=a.fea, units=a.units, offset=a.offset,
                options=opts, kind=a.kind, align_kind=a.align_kind)
    print(f"{len(m['frames'])} frame sets, weights: {m['weights']}, injected offset {a.offset:+.3f} m\n"
          f"pivot {np.round(m['pivot'], 4).tolist()}: {m['pivot_source']}\nFEA: {m['fea_source']}")
    print(f"{'option set':22s} {'n':>3s} {'fail':>4s} {'axis° med/max':>15s} {'vent cm med/p90/max':>21s} "
          f"{'ok':>5s} {'offset cm':>10s} {'inj cm':>7s} {'Δ cm (min..max)':>22s} {'Δ≤1cm':>6s} "
          f"{'σ cm':>5s} {'mean Δ cm':>9s} {'s':>5s}")
    for name, r in m["results"].items():
        s = r["summary"]
        if not s["n"]:
            print(f"{name:22s}   0 {s['failed']:4d}  (every frame failed)")
            continue
        off = (f"{100 * s['offset_m_median']:+10.2f} {100 * s['offset_injected_m_median']:+7.2f} "
               f"{100 * s['offset_delta_m_median']:+7.2f} "
               f"({100 * s['offset_delta_m_min']:+.2f}..{100 * s['offset_delta_m_max']:+.2f}) "
               f"{100 * s['offset_delta_within_1cm']:5.0f}% {100 * s['offset_sigma_m_median']:5.2f}"
               if "offset_m_median" in s else f"{'-':>10s} {'-':>7s} {'-':>22s} {'-':>6s} {'-':>5s}")
        print(f"{name:22s} {s['n']:3d} {s['failed']:4d} {s['axis_deg_median']:7.3f}/{s['axis_deg_max']:.3f} "
              f"{100 * s['vent_m_median']:7.1f}/{100 * s['vent_m_p90']:.1f}/{100 * s['vent_m_max']:.1f} "
              f"{100 * s['within_2cm_0p1deg']:4.0f}% {off} {100 * s['mean_signed_delta_m_median']:+9.2f} "
              f"{sum(r['seconds'].values()):5.0f}s")
        if a.per_frame:
            for k, row in r["frames"].items():
                if 0.0 not in row or a.offset not in row:
                    print(f"    {k:4d} failed: {row.get('failed')}")
                    continue
                p, q = row[0.0], row[a.offset]
                o = "" if p["offset_m"] is None else (
                    f" offset {100 * p['offset_m']:+.2f}±{100 * p['offset_sigma_m']:.2f} inj {100 * q['offset_m']:+.2f}")
                print(f"    {k:4d} axis {p['axis_deg']:.3f}° vent {100 * p['vent_m']:.1f} cm "
                      f"(axial {100 * p['vent_axial_m']:+.1f}){o} mean {100 * p['mean_signed_m']:+.1f} -> "
                      f"{100 * q['mean_signed_m']:+.1f} dofs {p['dofs']}")
    return 0


if __name__ == "__main__":
    sys.exit(main_bench())
