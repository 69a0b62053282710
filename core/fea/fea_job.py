"""`chutescope fea TAKE --mesh FILE`: the measured canopy against an FEA canopy surface.

    run_fea(take, mesh_path, *, units="m", align="icp", frames=None, window=None,
            kind="triplet", pivot=None, fea_axis=None, fea_vent=None, pool="auto",
            hold="auto", axial="fit", twist="auto", align_kind=None) -> summary dict
    align_frames(clouds, vents, pivot, meshes, ...) -> (per-frame alignments, failed, window fit)

Reads the mesh (core/meshes/fea_mesh.py), and per frame set with a cloud (TAKE/analysis/clouds):
aligns the FEA surface to the measured points (core/fea/fea_align.py; "none": the mesh as given, in
the take's world frame; "axis": its vent and axis onto the smoothed vent and the canopy axis
pivot -> vent of TAKE/analysis/tracks/vent.csv; "icp": axis, then the weighted robust surface
fit, scale held) and takes the signed distance of every measured point to it (positive on the
side the FEA normals point to: outward, away from the cameras, for a canopy). The pivot is
`pivot`, else vent_summary.json's tilt_pivot, else the world origin (camera 1).

The surface fit ("icp") of frame set k pools the frame sets within +-pool of it that have a
cloud and a smoothed vent (pool="auto", the default: frame set k alone, and +-POOL only where
alone its axial position is determined worse than POOL_ABOVE_AXIAL_SIGMA_M) (each with its own axis step; fea_align.align_window) and weights
each point by its triangulation covariance: from the rig the clouds were reconstructed with
(reconstruct_run.json's rig, else the take's calibration) and each point's cameras and
reprojection residual (fea_align.cloud_covariances); without a rig (a hand-built take), by
the line of sight and triangulation angle (fea_align.line_of_sight_covariances). hold / axial /
twist choose the fitted degrees of freedom (fea_align.fit_surface); align_kind the cloud the
fit uses ("triplet", "pairwise" or "both"; default: `kind`, the compared cloud).

Writes TAKE/analysis/fea/:
    comparison.csv   frame,n_points,mean_signed_m,std_m,rms_m,p05_m,p50_m,p95_m (all compared points)
    alignment.json   per frame: the transform (FEA -> world, 4x4), each step's residual and
                     change, and the fit (fitted / held DOFs with sigma, weighted robust mean
                     signed distance, inliers); the mesh file, units, options, frames used, window
                     statistics, the pooled fit over all compared frames ("window_fit"), and the
                     FEA - measured differences of diameter, depth and projected area
    fit.csv          frame,n_fit_points,n_inliers,offset_m,offset_sigma_m,weighted_mean_signed_m,
                     weighted_mean_sigma_m,axial_m,axial_sigma_m,twist_deg,twist_sigma_deg,dofs_fitted,
                     scale,scale_sigma (scale: the FEA surface's fitted size factor about its vent
                     with --fit-scale, 1 held; scale_sigma of its logarithm)
                     (align icp only)
    histogram.png    signed distances of the window
A frame the alignment refuses (mesh far from the cloud, fit not determined) stops the run with
InputError when it is the only one; otherwise it is listed in alignment.json["failed"] and left
out. `window` = (first, last) frame set (inclusive) restricts the frames; `frames` lists them.
"""
from __future__ import annotations

import csv
import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..reconstruction.cloud_store import finished_frames, frame_file, read_frame_clouds
from ..errors import InputError
from ..options import JobOptions
from ..footage.take import Take
from .fea_align import (align_mesh, align_window, brief_report, check_near, cloud_covariances, initial_alignment,
                        line_of_sight_covariances, residuals, transform_change)
from .surface_fit import FitFrame
from .fea_compare import STAT_COLUMNS, SurfaceQuery, canopy_extent, distance_histogram, distance_stats, transform_points
from ..meshes.fea_mesh import read_fea_mesh
from ..tracking.track_job import read_vent_track
from ..footage.take_paths import TakePaths

COLUMNS = ("frame",) + STAT_COLUMNS
FIT_COLUMNS = ("frame", "n_fit_points", "n_inliers", "offset_m", "offset_sigma_m", "weighted_mean_signed_m",
               "weighted_mean_sigma_m", "axial_m", "axial_sigma_m", "twist_deg", "twist_sigma_deg", "dofs_fitted",
               "scale", "scale_sigma")
POOL = 5                  # frame sets either side pooled into each frame's surface fit
# pool="auto": a frame set is fitted alone, and pooled with +-POOL only when that fit leaves
# its axial position less determined than this. Pooling shares one correction of the frames'
# axis steps, whose axial errors (the smoothed vent's depth) differ frame to frame: measured on
# the synthetic takes it helps where the cloud is sparse (1280x800: alone 4.6 cm median,
# sigma ~5 cm; pooled +-5 1.7 cm) and hurts where it is denser (1920x1200: alone 1.5 cm,
# sigma ~2 cm; pooled 5.0 cm; 3840x2400: alone 0.8 cm, sigma 0.4 cm; pooled +-2 8.4 cm)
POOL_ABOVE_AXIAL_SIGMA_M = 0.03
ALIGN_KINDS = ("triplet", "pairwise", "both")


def take_root(take) -> Path:
    """The FEA stage reads only TAKE/analysis (clouds, vent track): a Take, or the folder of one
    without take.toml (clouds made elsewhere) both serve."""
    from ..footage.take import Take
    return Path(take.root) if isinstance(take, Take) else Path(take)


def csv_number(x) -> str:
    return "" if x is None or not np.isfinite(x) else f"{x:.6g}"


def histogram_png(path: Path, d: np.ndarray, title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    counts, edges = distance_histogram(d)
    fig = Figure(figsize=(6, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    ax.bar(1e3 * edges[:-1], counts, width=1e3 * np.diff(edges), align="edge")
    ax.axvline(1e3 * float(np.mean(d)), color="k", lw=1, label=f"mean {1e3 * np.mean(d):.1f} mm")
    ax.set_xlabel("signed distance to the FEA surface (mm, + outward)")
    ax.set_ylabel("points")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)


def reconstruction_rig(take):
    """(rig in the take's camera order, its file) the clouds were triangulated with, or
    (None, why) when it cannot be had (a folder without take.toml, no calibration). `take`: a
    Take, or a take's folder (read here)."""
    from ..footage.take import Take, load_take

    if not isinstance(take, Take):
        try:
            take = load_take(take)
        except (InputError, OSError) as e:
            return None, f"no take.toml ({getattr(e, 'what', e)})"
    try:
        return take.rig_in_use(take.clouds_rig_file())
    except (InputError, OSError, KeyError, ValueError) as e:
        return None, f"calibration not readable ({getattr(e, 'what', e)})"


def points_and_covariances(fc, kinds, rig):
    xyz, cov = [], []
    for kind in kinds:
        c = fc.clouds[kind]
        ok = np.all(np.isfinite(c.xyz), axis=1)
        c = c.subset(ok)
        if len(c) == 0:
            continue
        xyz.append(c.xyz)
        if rig is not None:
            cov.append(cloud_covariances(c.xyz, c.cameras, c.reproj_px, rig))
        else:
            cov.append(line_of_sight_covariances(c.xyz, c.reproj_px, c.angle_deg))
    if not xyz:
        return np.zeros((0, 3)), np.zeros((0, 3, 3))
    return np.concatenate(xyz), np.concatenate(cov)


def _fit_row(k, fit: dict) -> list:
    f, fr = fit.get("fitted", {}), fit.get("frame", {})
    def val(name, deg=False):
        x = f.get(name, fit.get("held", {}).get(name, {})).get("value")
        return None if x is None else (np.degrees(x) if deg else x)
    def sig(name, deg=False):
        x = f.get(name, {}).get("sigma")
        return None if x is None else (np.degrees(x) if deg else x)
    return [k, fr.get("n_points"), fr.get("n_inliers"), csv_number(val("offset")), csv_number(sig("offset")),
            csv_number(fr.get("weighted_mean_signed_m")), csv_number(fr.get("weighted_mean_sigma_m")),
            csv_number(val("axial")), csv_number(sig("axial")), csv_number(val("twist", True)), csv_number(sig("twist", True)),
            " ".join(fit.get("dofs_fitted", [])),
            csv_number(None if val("log_scale") is None else float(np.exp(val("log_scale")))), csv_number(sig("log_scale"))]


def align_frames(points: dict, vents: dict | None, pivot, meshes, *, mesh_of=None, align: str = "icp",
                 pool: int | str = "auto", hold="auto", axial: str = "fit", twist: str = "auto", fea_axis=None,
                 fea_vent=None, window_fit: bool = True, targets=None, fit_scale: bool = False, path=None,
                 progress=None):
    """(alignments {frame: Alignment}, failed {frame: why}, window fit info or None).

    points: {frame: (xyz (n, 3) world, covariances (n, 3, 3) or None)} the points each frame's
    alignment uses; vents: {frame: smoothed vent} (None for align "none"); pivot: the axis pivot;
    meshes: the FEA surface(s), mesh_of(frame) -> index (default 0). For "icp" each frame's
    surface fit pools the frames within +-pool (fea_align.align_window); pool="auto" fits each
    frame alone and pools +-POOL only where that leaves the axial position undetermined
    (POOL_ABOVE_AXIAL_SIGMA_M); the window fit pools all aligned frames. targets: the frames to
    align (default all; the others only pool)."""
    mesh_of = mesh_of or (lambda k: 0)
    piv = np.asarray(pivot, float)
    alignments, failed, starts = {}, {}, {}
    for k in sorted(points):
        xyz, _ = points[k]
        mesh = meshes[mesh_of(k)]
        vent = axis = None
        if align != "none":
            v = vents.get(k) if vents is not None else None
            if v is None or not np.all(np.isfinite(v)):
                failed[k] = "no smoothed vent position"
                continue
            vent, axis = np.asarray(v, float), np.asarray(v, float) - piv
        if len(xyz) == 0:
            failed[k] = "no measured points"
            continue
        try:
            if align == "icp":
                out, T = initial_alignment(mesh, xyz, "icp", vent, axis, fea_axis, fea_vent, None, path)
                starts[k] = (out, T)
            else:
                alignments[k] = align_mesh(mesh, xyz, mode=align, vent_w=vent, axis_w=axis, fea_axis=fea_axis,
                                           fea_vent=fea_vent, path=path)
        except InputError as e:
            failed[k] = e.what
    if align != "icp":
        return alignments, failed, None
    keys = sorted(starts)
    wanted = keys if targets is None else [k for k in keys if k in set(targets)]

    def fit_frames(ks):
        return [FitFrame(points=points[j][0], covariances=points[j][1], T_init=starts[j][1], frame=j,
                         mesh=mesh_of(j)) for j in ks]

    any_start = next(iter(starts.values()))[0] if starts else None
    auto = pool == "auto"
    for i, k in enumerate(wanted):
        out, T_axis = starts[k]
        fit_window = functools.partial(align_window, meshes, fea_axis=out.fea_axis, fea_vent=out.fea_vent,
                                       hold=hold, axial=axial, twist=twist, ref_frame=k, fit_scale=fit_scale,
                                       path=path)
        try:
            if auto:
                ks, result = [k], None
                try:
                    result = fit_window(fit_frames(ks))
                except InputError:       # undetermined alone (too few points): pooled below
                    pass
                fitted = result[1].get("fitted", {}) if result is not None else {}
                if result is None or ("axial" in fitted and fitted["axial"]["sigma"] > POOL_ABOVE_AXIAL_SIGMA_M):
                    pooled_ks = [j for j in keys if abs(j - k) <= POOL]
                    if len(pooled_ks) > 1:
                        try:
                            result, ks = fit_window(fit_frames(pooled_ks)), pooled_ks
                        except InputError:
                            if result is None:
                                raise
                            # the lone fit passed its own checks: keep it
                if result is None:
                    raise InputError(f"frame set {k}: the surface fit is not determined by its points alone and "
                                     "has no neighbours to pool", path=path, fix="reconstruct more frame sets")
                transforms, info = result
            else:
                ks = [j for j in keys if abs(j - k) <= pool]
                transforms, info = fit_window(fit_frames(ks))
            T = transforms[k]
            xyz = points[k][0]
            res = residuals(xyz, meshes[mesh_of(k)], T)
            check_near(res, out.fea_diameter_m, "ICP", path)
        except InputError as e:
            failed[k] = e.what
            continue
        fit = {**brief_report(info), "frame": next(p for p in info["per_frame"] if p["frame"] == k),
               "pooled_frames": ks}
        out.steps.append({"step": "icp", "transform": T.tolist(), "residual": res,
                          "change": transform_change(T_axis, T, out.fea_vent), "fit": fit})
        out.fit = fit
        out.transform = T
        alignments[k] = out
        if progress:
            progress(i + 1, len(wanted), frame=k)
    wfit = None
    done = sorted(alignments)
    if window_fit and len(done) > 1 and any_start is not None:
        try:
            transforms, info = align_window(meshes, fit_frames(done), fea_axis=any_start.fea_axis,
                                            fea_vent=any_start.fea_vent, hold=hold, axial=axial, twist=twist,
                                            fit_scale=fit_scale, path=path)
            wfit = {**brief_report(info), "per_frame": info["per_frame"],
                    "transforms": {str(k): T.tolist() for k, T in transforms.items()}}
        except InputError as e:
            wfit = {"failed": e.what}
    return alignments, failed, wfit


def run_fea(take, mesh_path, *, units: str = "m", align: str = "icp", frames=None, window=None,
            kind: str = "triplet", pivot=None, fea_axis=None, fea_vent=None, progress=None, pool: int | str = "auto",
            hold="auto", axial: str = "fit", twist: str = "auto", align_kind: str | None = None,
            fit_scale: bool = False) -> dict:
    t_start = time.time()
    root = take_root(take)
    paths = TakePaths.of(root)
    clouds_dir = paths.clouds
    if align not in ("none", "axis", "icp"):
        raise InputError(f"unknown --align {align!r}", fix="choose none, axis or icp")
    align_kind = kind if align_kind is None else align_kind
    if align_kind not in ALIGN_KINDS:
        raise InputError(f"unknown cloud {align_kind!r} for the alignment", fix="choose " + ", ".join(ALIGN_KINDS))
    if pool != "auto" and (isinstance(pool, bool) or not isinstance(pool, (int, np.integer)) or pool < 0):
        raise InputError(f"pool = {pool!r} must be auto or a whole number of frame sets >= 0",
                         fix="give auto (the default) or e.g. 5")
    mesh = read_fea_mesh(mesh_path, units=units)
    done = set(finished_frames(clouds_dir)) if clouds_dir.is_dir() else set()
    if not done:
        raise InputError("the take has no point clouds", path=clouds_dir,
                         fix=f"run `bin/chutescope reconstruct {root}` first")
    wanted = sorted(done) if frames is None else sorted(int(k) for k in frames)
    if window is not None:
        lo, hi = int(window[0]), int(window[1])
        wanted = [k for k in wanted if lo <= k <= hi]
    use = [k for k in wanted if k in done]
    if not use:
        raise InputError("none of the requested frame sets has a cloud", path=clouds_dir,
                         fix="reconstruct those frames, or choose frames that have clouds")
    track, track_pivot = read_vent_track(paths.analysis)
    vents = {int(k): track.xyz_smooth[i] for i, k in enumerate(track.frame)} if track is not None else None
    if align != "none" and vents is None:
        raise InputError("--align axis/icp needs the vent track", path=paths.tracks / "vent.csv",
                         fix=f"run `bin/chutescope track {root} --target vent`, or use --align none")
    piv = np.asarray(pivot if pivot is not None else (track_pivot if track_pivot is not None else [0, 0, 0]), float)
    rig, rig_source = reconstruction_rig(take) if align == "icp" else (None, "not used")
    fit_kinds = ("triplet", "pairwise") if align_kind == "both" else (align_kind,)

    compared, fit_points = {}, {}
    for k in use:
        fc = read_frame_clouds(frame_file(clouds_dir, k))
        xyz = fc.clouds[kind].xyz
        compared[k] = xyz[np.all(np.isfinite(xyz), axis=1)]
        if align == "icp":
            fit_points[k] = points_and_covariances(fc, fit_kinds, rig)
        else:
            fit_points[k] = (compared[k], None)
    alignments, failed, wfit = align_frames(fit_points, vents, piv, [mesh], align=align, pool=pool, hold=hold,
                                            axial=axial, twist=twist, fea_axis=fea_axis, fea_vent=fea_vent,
                                            fit_scale=fit_scale, path=mesh_path,
                                            progress=progress if align == "icp" else None)
    if len(use) == 1 and use[0] in failed:
        k = use[0]
        raise InputError(failed[k], path=mesh_path, frame=k,
                         fix="check --units and the mesh, and that the vent is tracked")

    rows, per_frame, pooled, extents, fit_rows = [], {}, [], [], []
    for k in sorted(alignments):
        al = alignments[k]
        xyz = compared[k]
        q = SurfaceQuery(mesh, al.transform)
        d, _ = q.signed_distance(xyz)
        st = distance_stats(d)
        rows.append([k] + [st[c] for c in STAT_COLUMNS])
        pooled.append(d)
        # diameter, depth, projected area about the aligned FEA axis (both from the same frame)
        T = al.transform
        a_w = T[:3, :3] @ al.fea_axis
        v_w = transform_points(T, al.fea_vent)
        fe, me = canopy_extent(q.vertices, v_w, a_w), canopy_extent(xyz, v_w, a_w)
        extents.append({key: fe[key] - me[key] for key in fe})
        per_frame[k] = {**al.as_dict(), "stats": st, "fea_extent": fe, "measured_extent": me}
        if al.fit is not None:
            fit_rows.append(_fit_row(k, al.fit))
        if progress and align != "icp":
            progress(len(rows), len(alignments), frame=k)
    if not rows:
        raise InputError(f"no frame could be compared ({'; '.join(f'{k}: {w}' for k, w in failed.items())})",
                         path=mesh_path, fix="check --units and the mesh, and that the vent is tracked")

    out = paths.fea
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "comparison.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r[0], r[1]] + [csv_number(x) for x in r[2:]])
    if fit_rows:
        with open(out / "fit.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(FIT_COLUMNS)
            w.writerows(fit_rows)
    alld = np.concatenate(pooled)
    window_stats = distance_stats(alld)
    diff = {f"fea_minus_measured_{key}": float(np.median([e[key] for e in extents])) for key in extents[0]}
    summary = {"mesh": str(mesh_path), "units": units, "align": align, "kind": kind,
               "pivot": piv.tolist(), "frames": [r[0] for r in rows], "failed": {str(k): v for k, v in failed.items()},
               "missing": [k for k in wanted if k not in done], "window": window_stats,
               "extent_differences_median": diff, "mesh_info": mesh.info,
               "sign": "positive on the side the FEA face normals point to (outward for a canopy)",
               "transform": "FEA coordinates (metres) -> take world frame (camera 1)",
               "options": {"pool": pool if pool == "auto" else int(pool), "hold": hold if isinstance(hold, str) else list(hold),
                           "axial": axial, "twist": twist, "align_kind": align_kind, "fit_scale": bool(fit_scale),
                           "weights": ("triangulation covariances from " + str(rig_source)) if rig is not None
                           else ("line of sight and triangulation angle (" + str(rig_source) + ")")
                           if align == "icp" else None},
               "window_fit": wfit,
               "per_frame": {str(k): v for k, v in per_frame.items()}, "seconds": time.time() - t_start}
    (out / "alignment.json").write_text(json.dumps(summary, indent=1, default=str))
    histogram_png(out / "histogram.png", alld,
                   f"{Path(mesh_path).name}: {len(rows)} frame(s), align {align}")
    summary["comparison_csv"] = str(out / "comparison.csv")
    return summary


@dataclass
class Config(JobOptions):
    """The job catalogue's options (core.jobs). mesh None: the take.toml's [fea] mesh."""
    what = "FEA"
    mesh: str | None = None
    units: str | None = None               # None: the take.toml's [fea] units, else m
    align: str = "icp"
    frames: list | None = None
    pivot: list | None = None
    pool: int | str = "auto"
    axial: str = "fit"
    fit_scale: bool = False
    align_kind: str | None = None


def run(take: Take, config: Config | None = None, progress=None) -> dict:
    config = config or Config()
    mesh, units = config.mesh, config.units
    if mesh is None:
        if take.fea is None:
            raise InputError("no FEA mesh to compare with", path=take.file,
                             fix="pass --mesh FILE, or name one in take.toml: [fea] mesh = \"canopy.k\"")
        mesh, units = str(take.fea.mesh), units or take.fea.units
    return run_fea(take, mesh, units=units or "m", align=config.align, frames=config.frames, pivot=config.pivot,
                   pool=config.pool, axial=config.axial, fit_scale=config.fit_scale, align_kind=config.align_kind,
                   progress=progress)
