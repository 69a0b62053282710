"""The canopy data products of a take (paper Secs. V.B-V.C, VI), from its per-frame clouds
(`reconstruct`) and its vent track (`track --target vent`):

    run_products(take, config=None, progress=None) -> summary dict

Files, all under TAKE/analysis/products/ (CSV with a header; an empty cell is "no value"):

    area.csv          frame,time_s,area_m2,area_hull_m2,sigma_m2,area_tight_m2,sigma_mc_m2,
                      n_points,n_boundary,area_normalized,area_smooth_m2,status,area_silhouette_m2,
                      sigma_scale_m2
                      (core/products/projected_area.py; sigma_m2: the hull vertices' noise and the
                      rig's depth-scale uncertainty together, sigma_scale_m2 the latter alone (twice
                      the pose correction's depth-scale sigma times the area); area_smooth_m2: area_m2 through a robust local
                      quadratic in time over --area-smooth-window seconds: the per-frame errors
                      are independent frame to frame, the area is not; area_silhouette_m2: the
                      cameras' silhouettes at the cloud's level over --silhouette-window,
                      core/products/area_silhouette.py)
    tilt.csv          frame,time_s,tilt_deg,azimuth_deg            (smoothed vent about the pivot)
    velocity_klt.csv, velocity_cpd.csv
                      frame,time_s,n_points,median_speed_m_s,p95_speed_m_s,mean_vx_m_s,mean_vy_m_s,
                      median_speed_rel_m_s   (frame = k of the pair k -> k+1, for CPD k -> k +
                      --cpd-span; time_s its mid-time; the pair's mean velocity; rel: vent
                      velocity subtracted; vx, vy in the projection plane); per-point fields in
                      velocity/<method>_NNNNNN.npz (with dt_s and frame_b, the pair's second frame)
    skirt.csv         frame,time_s,diameter_m,mean_radius_m,height_m,rms_m,n_points,coverage,status;
                      contours in skirt/frame_NNNNNN.csv (x,y,z world, then u_CAM,v_CAM: the
                      contour reprojected into each camera, OpenCV pixels of the footage as
                      recorded); plots/skirt_overlay_CAM.png: the middle frame set's contour
                      over each camera's image
    profile.csv       r_m,z_m,density (z of the canopy per r bin over the window, density scaled
                      to 1 at each r bin's most probable z); profile_reference.csv (r,z) if given
                      (a CSV r,z, or the meridian of an FEA mesh about its own z axis)
    series/NAME.csv   the user's time series (time_s,value), e.g. the load
    products_summary.json, plots/*.png, and TAKE/analysis/report.html

Frames: the projection plane is the rig frame's (x, y), normal to the mean line of sight, as
in the paper; the canopy frame of the skirt and profile has its z along the canopy axis
(pivot -> smoothed vent). Every frame without a result says why in its status and in the
summary; no frame failing stops the others.
"""
from __future__ import annotations

import csv
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .area_silhouette import cloud_scaled_series
from ..geometry.camera import Rig
from ..reconstruction.cloud_store import FrameClouds, finished_frames, frame_file, read_frame_clouds
from ..errors import ChuteScopeError, InputError
from ..options import check_option_keys
from ..csv_table import write_csv as _write_csv
from ..footage.take import Take, require_take, write_atomic

AREA_COLUMNS = ["frame", "time_s", "area_m2", "area_hull_m2", "sigma_m2", "area_tight_m2", "sigma_mc_m2",
                "n_points", "n_boundary", "area_normalized", "area_smooth_m2", "status", "area_silhouette_m2",
                "sigma_scale_m2"]
TILT_COLUMNS = ["frame", "time_s", "tilt_deg", "azimuth_deg"]
VELOCITY_COLUMNS = ["frame", "time_s", "n_points", "median_speed_m_s", "p95_speed_m_s", "mean_vx_m_s", "mean_vy_m_s",
                    "median_speed_rel_m_s"]
SKIRT_COLUMNS = ["frame", "time_s", "diameter_m", "mean_radius_m", "height_m", "rms_m", "n_points", "coverage",
                 "status"]


@dataclass
class ProductsConfig:
    frames: list | None = None              # frame sets; None: every frame set with a cloud
    pivot: list | None = None               # world point the canopy swings about (tilt, canopy axis)
    series: dict = field(default_factory=dict)      # name -> CSV path (time_s, value)
    reference_profile: str | None = None    # CSV r,z (metres), or an FEA canopy mesh, set against the profile
    reference_units: str = "m"              # of a reference mesh: m, mm or in
    profile_window_s: list | None = None    # [t0, t1]; None: the whole take
    profile_cloud: str = "triplet"          # the paper's profile uses the accurate triplet points
    velocity: bool = True
    velocity_points: str = "skirt"          # skirt | all: which canopy points get a velocity
    klt_camera: str | None = None           # None: the take's first camera
    cpd_dims: int = 2
    cpd_max_points: int = 2000
    cpd_span: int = 1                       # CPD between frame sets k and k + cpd_span
    area_smooth_window_s: float = 0.04      # robust local quadratic over this many seconds; 0: none
    silhouette: bool = True                 # area_silhouette_m2 (core/products/area_silhouette.py)
    silhouette_window_s: float = 0.1        # its level: the cloud's over this window
    report: bool = True

    @classmethod
    def from_dict(cls, d: dict | None) -> "ProductsConfig":
        return cls(**check_option_keys(cls, d, "products"))


Config = ProductsConfig


def run(take: Take, config: ProductsConfig | None = None, progress=None) -> dict:
    """The job catalogue's entry (core.jobs): the canopy products from the take's clouds."""
    return run_products(take, config, progress=progress)


def _clouds_rig(take: Take, clouds: FrameClouds) -> Rig:
    """The rig the cloud was triangulated with (its meta names it): covariances and
    reprojections must use the same cameras."""
    path = clouds.meta.get("rig")
    return take.rig_in_use(path if path and Path(path).is_file() else None)[0]


def read_series(name: str, path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A user time series: CSV with a header, first column time_s, second the value."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"series {name!r}: no such file", path=p, fix="give --series NAME=CSV with columns time_s,value")
    with open(p, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 3 or len(rows[0]) < 2:
        raise InputError(f"series {name!r} needs a header and at least 2 rows of time_s,value", path=p,
                         fix="write one row per sample: time in seconds, value")
    t, v = [], []
    for line, row in enumerate(rows[1:], start=2):
        try:
            t.append(float(row[0]))
            v.append(float(row[1]))
        except (ValueError, IndexError):
            raise InputError(f"series {name!r}, line {line}: {','.join(row)!r} is not two numbers", path=p,
                             fix="each row is time_s,value") from None
    t, v = np.array(t), np.array(v)
    if np.any(np.diff(t) <= 0):
        raise InputError(f"series {name!r}: time_s must increase row by row", path=p, fix="sort the rows by time")
    return t, v


class _Inputs:
    """What every product reads: the take, its time base, the clouds, the vent track."""

    def __init__(self, take: Take, config: ProductsConfig):
        from ..tracking.track_job import read_vent_track

        self.take = take
        self.clouds_dir = take.paths.clouds
        done = set(finished_frames(self.clouds_dir)) if self.clouds_dir.is_dir() else set()
        if not done:
            raise InputError("the take has no point clouds", path=self.clouds_dir,
                             fix=f"run `bin/chutescope reconstruct {take.root}` first")
        wanted = sorted(done) if config.frames is None else [int(k) for k in config.frames]
        self.missing = [k for k in wanted if k not in done]
        self.frames = [k for k in wanted if k in done]
        if not self.frames:
            raise InputError(f"none of the requested frame sets has a cloud ({len(self.missing)} requested)",
                             path=self.clouds_dir, fix="reconstruct those frames, or choose frames that have clouds")
        tb = take.time_base
        self.time_s = {k: float(tb.frame_set(k).time_s) for k in self.frames}
        self._cache: dict[int, FrameClouds] = {}
        self._skirt: dict[int, np.ndarray | None] = {}
        first = self.clouds(self.frames[0])
        self.rig = _clouds_rig(take, first)
        self.rig_file = str(self.rig.source or take.calibration)
        self.plane_R, self.plane_origin = self.rig.rig_frame()
        self.depth_scale_sd = depth_scale_sd(take, self.rig_file)
        self.vent, track_pivot = read_vent_track(take.analysis_dir)
        self.vent_row = {int(k): i for i, k in enumerate(self.vent.frame)} if self.vent else {}
        pivot = config.pivot if config.pivot is not None else track_pivot
        self.pivot = np.asarray(pivot, float) if pivot is not None else self.plane_origin.copy()
        self.pivot_given = config.pivot is not None
        self.pivot_source = "given (--pivot)" if self.pivot_given else _tracking_pivot_source(take)

    def clouds(self, k: int) -> FrameClouds:
        if k not in self._cache:
            if len(self._cache) > 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[k] = read_frame_clouds(frame_file(self.clouds_dir, k))
        return self._cache[k]

    def vent_smooth(self, k: int) -> np.ndarray | None:
        i = self.vent_row.get(k)
        if i is None:
            return None
        v = self.vent.xyz_smooth[i]
        return v if np.all(np.isfinite(v)) else None

    def canopy_frame(self, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(R, origin) of frame k's canopy frame (axis pivot -> smoothed vent), None without a vent."""
        from .skirt_contour import canopy_frame

        vent = self.vent_smooth(k)
        return None if vent is None else canopy_frame(vent, vent - self.pivot, viewpoint=self.plane_origin)

    def skirt_mask(self, k: int) -> np.ndarray | None:
        """Frame k's pairwise points on the skirt (kept: the skirt contour and the velocities
        both use it), None without a vent."""
        from .skirt_contour import select_skirt_points

        if k not in self._skirt:
            frame = self.canopy_frame(k)
            self._skirt[k] = None if frame is None else \
                select_skirt_points(self.clouds(k).clouds["pairwise"].xyz, *frame, viewpoint=self.plane_origin)
        return self._skirt[k]


# ---- products -----------------------------------------------------------------------------------
def _area(inp: _Inputs, config: ProductsConfig, progress) -> tuple[list[list], dict, tuple[dict, dict]]:
    from .projected_area import projected_area
    from ..tracking.trajectory import robust_local_fit

    rows, estimates = [], {}
    for i, k in enumerate(inp.frames):
        vent = inp.vent_smooth(k)
        vent_depth = float((vent - inp.plane_origin) @ inp.plane_R[2]) if vent is not None else None
        try:
            a = projected_area(inp.clouds(k), inp.rig, plane_R=inp.plane_R, origin=inp.plane_origin,
                               vent_depth_m=vent_depth, seed=k)
        except ChuteScopeError as e:
            from .projected_area import AreaEstimate

            a = AreaEstimate.failed(str(e))
        estimates[k] = a
        if progress:
            progress(i + 1, len(inp.frames), stage="area", frame=k)
    peak = max((a.area_m2 for a in estimates.values() if math.isfinite(a.area_m2)), default=float("nan"))
    frames = list(estimates)
    area = np.array([estimates[k].area_m2 for k in frames])
    if config.area_smooth_window_s and config.area_smooth_window_s > 0:
        smooth = robust_local_fit(np.array([inp.time_s[k] for k in frames]), area, config.area_smooth_window_s, 2)
    else:
        smooth = np.full(len(frames), np.nan)
    per_camera = _silhouette_areas(inp, estimates, progress) if config.silhouette else {}
    fused, sil_frames, sil_ratios = _silhouette_series(inp, frames, area, per_camera, config.silhouette_window_s)
    for k, a, a_smooth, a_sil in zip(frames, estimates.values(), smooth, fused):
        # the rig's depth scale moves every lateral size with it: the area by twice its share
        scale = 2.0 * inp.depth_scale_sd * a.area_m2
        a.sigma_m2 = math.hypot(a.sigma_m2, scale) if math.isfinite(scale) else a.sigma_m2
        rows.append([k, inp.time_s[k], a.area_m2, a.area_hull_m2, a.sigma_m2, a.area_tight_m2, a.sigma_mc_m2,
                     a.n_points, a.n_boundary, a.area_m2 / peak if math.isfinite(peak) else float("nan"),
                     a_smooth, a.status, a_sil, scale])
    return rows, estimates, (sil_frames, sil_ratios)


def _tracking_pivot_source(take: Take) -> str:
    """What the vent tracking measured its tilt about (vent_summary.json's tilt_pivot_source)."""
    path = take.paths.tracks / "vent_summary.json"
    if not path.is_file():
        return "no vent tracking"
    return json.loads(path.read_text()).get("tilt_pivot_source") or "the rig origin, or --pivot"


def depth_scale_sd(take: Take, rig_file: str) -> float:
    """The rig's depth-scale uncertainty (a fraction, 1-sigma) where the clouds were made with
    the pose-corrected rig: its report's least determined combination (held at the calibration
    or fitted, the data do not fix it better). 0 for the calibration as given (its own
    uncertainty is not known here)."""
    from ..reconstruction.reconstruct_job import POSE_REPORT

    report = take.paths.pose / POSE_REPORT
    if Path(rig_file).resolve() != take.paths.pose_rig.resolve() or not report.is_file():
        return 0.0
    try:
        weak = json.loads(report.read_text()).get("weakest_combination") or {}
    except (OSError, ValueError):
        return 0.0
    sd = weak.get("depth_scale_sd_percent")
    return float(sd) / 100.0 if isinstance(sd, (int, float)) and math.isfinite(sd) else 0.0


def _silhouette_areas(inp: _Inputs, estimates: dict, progress) -> dict:
    """{camera: {frame set: SilhouetteArea}} for the frame sets where the cloud gave an area."""
    from .area_silhouette import SilhouetteArea, silhouette_area

    out = {name: {} for name in inp.rig.names}
    todo = [k for k, a in estimates.items() if math.isfinite(a.area_m2)]
    for i, k in enumerate(todo):
        for name, index in inp.take.time_base.frame_set(k).frames.items():
            if index is None or name not in out:
                continue
            try:
                image = inp.take.read_frame(name, index)
            except Exception as e:       # a decoder's own error on a corrupt frame: that view only
                out[name][k] = SilhouetteArea(float("nan"), f"{name} frame {index} unreadable: {e}")
                continue
            out[name][k] = silhouette_area(image, inp.rig[name], estimates[k].kept_p, inp.plane_R, inp.plane_origin)
        if progress:
            progress(i + 1, len(todo), stage="silhouette", frame=k)
    return out


def _silhouette_series(inp: _Inputs, frames: list, cloud_area: np.ndarray, per_camera: dict,
                       window_s: float) -> tuple[np.ndarray, dict, dict]:
    """area_silhouette_m2 per frame set: each camera's silhouettes at the cloud's level over the
    window (each camera has its own perspective shortfall, so a camera missing from a frame set
    must not shift the level), then the median over the cameras. Also {frame set: (cameras
    used, why none)} and {camera: median cloud / silhouette ratio} for the summary."""
    if not per_camera:
        return np.full(len(frames), np.nan), {}, {}
    t = [inp.time_s[k] for k in frames]
    scaled = []
    for name, by_frame in per_camera.items():
        own = [by_frame[k].area_m2 if k in by_frame else np.nan for k in frames]
        scaled.append(cloud_scaled_series(t, own, cloud_area, window_s))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # frame sets without any camera
        fused = np.nanmedian(np.array(scaled), axis=0) if scaled else np.full(len(frames), np.nan)
    ratios = {}
    for name, by_frame in per_camera.items():
        with np.errstate(all="ignore"):
            ratio = np.array([cloud_area[i] / by_frame[k].area_m2 for i, k in enumerate(frames) if k in by_frame])
        if np.isfinite(ratio).any():
            ratios[name] = float(np.nanmedian(ratio))
    info = {}
    for i, k in enumerate(frames):
        used = [name for name, row in zip(per_camera, scaled) if np.isfinite(row[i])]
        why = "; ".join(by_frame[k].status for by_frame in per_camera.values()
                        if k in by_frame and by_frame[k].status != "ok")
        info[k] = (used, why if not used else "")
    return fused, info, ratios


def _tilt(inp: _Inputs) -> list[list]:
    from ..tracking.trajectory import tilt_deg

    rows = []
    for k in inp.frames:
        vent = inp.vent_smooth(k)
        if vent is None:
            rows.append([k, inp.time_s[k], float("nan"), float("nan")])
            continue
        tilt, az = tilt_deg(vent[None], inp.pivot, inp.plane_R[2], inp.plane_R[0])
        rows.append([k, inp.time_s[k], float(tilt[0]), float(az[0])])
    return rows


def _canopy_points(inp: _Inputs, k: int, which: str) -> tuple[np.ndarray, str]:
    """Points of frame k's pairwise cloud for the velocities: the skirt (paper: "prethresholded
    by distance") or all of it in front of the vent."""
    xyz = inp.clouds(k).clouds["pairwise"].xyz
    vent = inp.vent_smooth(k)
    if vent is None:
        return xyz[:0], "no smoothed vent position"
    depth = (xyz - inp.plane_origin) @ inp.plane_R[2]
    in_front = depth <= float((vent - inp.plane_origin) @ inp.plane_R[2]) + 0.5
    if which == "all":
        return xyz[in_front], "ok"
    return xyz[inp.skirt_mask(k) & in_front], "ok"


def _vent_velocity(inp: _Inputs, t: float) -> np.ndarray | None:
    """The smoothed vent's velocity at t, None where the track does not give one."""
    from .canopy_velocity import vent_velocity

    if inp.vent is None:
        return None
    try:
        v = vent_velocity(inp.vent.time_s, inp.vent.xyz_smooth, t)
    except ChuteScopeError:
        return None
    return v if np.all(np.isfinite(v)) else None


def _camera_image(take: Take, name: str, k: int) -> np.ndarray:
    index = take.time_base.frame_set(k).frames.get(name)
    if index is None:
        raise InputError(f"{name} has no frame in frame set {k} ({take.time_base.frame_set(k).status[name]})",
                         fix="KLT needs the camera in both frame sets of a pair: choose another --klt-camera")
    return take.read_frame(name, index)


def _velocity_row(k: int, t: float, field_raw, field_rel, R: np.ndarray) -> list:
    s = field_raw.summary()
    mean_v = np.asarray(s["mean_velocity_m_s"], float)
    rel = field_rel.summary()["median_speed_m_s"] if field_rel is not None else float("nan")
    return [k, t, s["n_valid"], s["median_speed_m_s"], s["p95_speed_m_s"], float(mean_v @ R[0]), float(mean_v @ R[1]),
            rel]


def _velocities(inp: _Inputs, config: ProductsConfig, out: Path, progress) -> tuple[dict, dict]:
    """KLT over each pair k -> k+1; CPD over k -> k + cpd_span (the clouds' lateral noise is
    the same whatever the span, the motion grows with it: the paper's "motion across 10s of
    frames"). Each row is at the pair's mid-time; its velocity is the pair's mean."""
    from .canopy_velocity import CPD_LAM_CONSECUTIVE, cpd_velocity, klt_velocity

    cam_name = config.klt_camera or inp.take.camera_names[0]
    if cam_name not in inp.rig.names:
        raise InputError(f"--klt-camera {cam_name!r} is not a camera of the take ({', '.join(inp.rig.names)})",
                         fix="name one of the take's cameras")
    camera = inp.rig[cam_name]
    span = {"klt": 1, "cpd": int(config.cpd_span)}
    rows = {"klt": [], "cpd": []}
    failures = {"klt": {}, "cpd": {}}
    have = set(inp.frames)
    starts = [k for k in inp.frames if any(k + n in have for n in span.values())]
    vdir = out / "velocity"
    vdir.mkdir(parents=True, exist_ok=True)
    for stale in vdir.glob("*.npz"):     # an earlier run's pair (another span) must not pass for this one's
        stale.unlink()
    images, points = {}, {}

    def canopy_points(j):
        if j not in points:
            points[j] = _canopy_points(inp, j, config.velocity_points)
        return points[j]

    for i, k in enumerate(starts):
        for j in [j for j in points if j < k]:      # frames before k start no more pairs
            del points[j]
        for method in ("klt", "cpd"):
            k_b = k + span[method]
            if k_b not in have:
                continue
            t0, t1 = inp.time_s[k], inp.time_s[k_b]
            dt, t_mid = t1 - t0, 0.5 * (t0 + t1)
            try:
                (pts_a, why_a), (pts_b, why_b) = canopy_points(k), canopy_points(k_b)
                if len(pts_a) < 10 or (method == "cpd" and len(pts_b) < 10):
                    raise InputError(f"too few canopy points (frame {k}: {len(pts_a)} {why_a}; "
                                     f"frame {k_b}: {len(pts_b)} {why_b})")
                if method == "klt":
                    images = {j: images[j] if j in images else _camera_image(inp.take, cam_name, j) for j in (k, k_b)}
                    f = klt_velocity(images[k], images[k_b], pts_a, camera, dt)
                else:
                    f = cpd_velocity(pts_a, pts_b, dt, plane_R=inp.plane_R, dims=config.cpd_dims,
                                     max_points=config.cpd_max_points, seed=k,
                                     lam=CPD_LAM_CONSECUTIVE / span["cpd"])
                v_vent = _vent_velocity(inp, t_mid)
                rel = f.subtract(v_vent) if v_vent is not None else None
                rows[method].append(_velocity_row(k, t_mid, f, rel, inp.plane_R))
                nan3 = np.full(3, np.nan)
                np.savez_compressed(
                    vdir / f"{method}_{k:06d}.npz", positions=f.positions, velocity=f.velocity, valid=f.valid,
                    velocity_rel=rel.velocity if rel is not None else np.full_like(f.velocity, np.nan),
                    vent_velocity=v_vent if v_vent is not None else nan3, dt_s=dt, frame_b=k_b,
                    plane_normal=f.plane_normal if f.plane_normal is not None else nan3)
            except ChuteScopeError as e:
                failures[method][k] = str(e)
                rows[method].append([k, t_mid, 0] + [float("nan")] * 5)
        if progress:
            progress(i + 1, len(starts), stage="velocity", frame=k)
    return rows, failures


def _earlier_velocity_entries(out: Path) -> dict:
    """The velocity entries of the products_summary.json a run without velocities replaces."""
    try:
        earlier = json.loads((out / "products_summary.json").read_text()).get("products", {})
        return {k: v for k, v in earlier.items() if k.startswith("velocity_") and isinstance(v, dict)}
    except (OSError, ValueError, AttributeError):
        return {}


def _skirt(inp: _Inputs, out: Path) -> tuple[list[list], dict]:
    from .skirt_contour import fit_skirt_contour

    sdir = out / "skirt"
    sdir.mkdir(parents=True, exist_ok=True)
    rows, contours = [], {}
    nan = float("nan")
    for k in inp.frames:
        frame = inp.canopy_frame(k)
        if frame is None:
            rows.append([k, inp.time_s[k], nan, nan, nan, nan, 0, nan, "no smoothed vent position"])
            continue
        xyz = inp.clouds(k).clouds["pairwise"].xyz
        try:
            c = fit_skirt_contour(xyz[inp.skirt_mask(k)], *frame, viewpoint=inp.plane_origin)
        except ChuteScopeError as e:
            rows.append([k, inp.time_s[k], nan, nan, nan, nan, 0, nan, str(e).splitlines()[0]])
            continue
        contours[k] = c
        pts = c.sample(180)
        uv = [cam.project(pts) for cam in inp.rig]   # the contour reprojected into every camera
        _write_csv(sdir / f"frame_{k:06d}.csv",
                   ["x", "y", "z"] + [f"{a}_{cam.name}" for cam in inp.rig for a in ("u", "v")],
                   np.hstack([pts] + uv).tolist())
        rows.append([k, inp.time_s[k], c.diameter_m, c.mean_radius_m, c.height_m, c.rms_m, c.n_points, c.coverage, "ok"])
    return rows, contours


def _skirt_overlays(inp: _Inputs, contours: dict, plots: Path, notes: list) -> list[str]:
    """The middle frame set's contour over each camera's image (paper Fig. 16)."""
    from .skirt_overlay import write_overlay

    if not contours:
        return []
    k = sorted(contours)[len(contours) // 2]
    images, missing = inp.take.read_frame_set(k)
    written = []
    for cam in inp.rig:
        if cam.name not in images:
            notes.append(f"skirt overlay: {cam.name} has no image in frame set {k} ({missing.get(cam.name)})")
            continue
        written.append(str(write_overlay(plots / f"skirt_overlay_{cam.name}.png", images[cam.name],
                                         inp.take.sources[cam.name].full_scale, cam, contours[k].sample(360),
                                         f"{cam.name}, frame set {k}: fitted skirt contour")))
    return written


def _profile(inp: _Inputs, config: ProductsConfig, out: Path) -> dict:
    from .canopy_profile import compare_profile, profile_pdf, profile_samples, read_reference_profile, reference_profile_from_mesh

    t0, t1 = config.profile_window_s or (-math.inf, math.inf)
    rs, zs, used = [], [], []
    for k in inp.frames:
        frame = inp.canopy_frame(k) if t0 <= inp.time_s[k] <= t1 else None
        if frame is None:
            continue
        r, z = profile_samples(inp.clouds(k).clouds[config.profile_cloud].xyz, *frame)
        keep = z <= 0.5   # in front of the vent (z < 0 toward the cameras)
        rs.append(r[keep])
        zs.append(z[keep])
        used.append(k)
    if not used:
        return {"status": "no frame in the window has a smoothed vent position", "frames": []}
    r, z = np.concatenate(rs), np.concatenate(zs)
    r_max = float(np.percentile(r, 99.5)) if len(r) else 1.0
    z_lo = float(np.percentile(z, 0.5)) if len(z) else -1.0
    r_edges = np.arange(0.0, r_max + 0.25, 0.25)
    z_edges = np.arange(math.floor(z_lo * 4) / 4 - 0.25, 0.75, 0.25)
    pdf = profile_pdf(r, z, r_edges, z_edges)
    peak = pdf.probability.max(axis=1, keepdims=True)
    density = np.divide(pdf.probability, peak, out=np.zeros_like(pdf.probability), where=peak > 0)
    rows = [[rc, zc, density[i, j]] for i, rc in enumerate(pdf.r_centres) for j, zc in enumerate(pdf.z_centres)]
    _write_csv(out / "profile.csv", ["r_m", "z_m", "density"], rows)
    result = {"status": "ok", "frames": [used[0], used[-1]], "n_frames": len(used), "n_samples": int(len(r)),
              "cloud": config.profile_cloud, "frame_of_reference": "canopy axis (pivot -> smoothed vent), z = 0 at the vent"}
    if config.reference_profile:
        ref = Path(config.reference_profile)
        ref_r, ref_z = read_reference_profile(ref) if ref.suffix.lower() == ".csv" else \
            reference_profile_from_mesh(ref, units=config.reference_units)
        _write_csv(out / "profile_reference.csv", ["r", "z"], np.stack([ref_r, ref_z], 1).tolist())
        keys = ("rms_m", "mean_m", "shape_rms_m", "n_bins")
        by_median = compare_profile(pdf, ref_r, ref_z, location="median")
        by_mode = compare_profile(pdf, ref_r, ref_z, location="mode")
        result["reference"] = {"file": str(config.reference_profile), "location": "median",
                               **{k: float(by_median[k]) for k in keys},
                               "mode": {k: float(by_mode[k]) for k in keys}}
    return result


def _series(config: ProductsConfig, out: Path) -> dict:
    written = {}
    for name, path in config.series.items():
        if not name.replace("_", "").replace("-", "").isalnum():
            raise InputError(f"series name {name!r}: use letters, digits, - and _", fix="e.g. --series load=load.csv")
        t, v = read_series(name, path)
        _write_csv(out / "series" / f"{name}.csv", ["time_s", "value"], np.stack([t, v], 1).tolist())
        written[name] = {"file": str(out / "series" / f"{name}.csv"), "source": str(path), "n": int(len(t))}
    return written


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return {"n": 0}
    return {"n": int(len(v)), "mean": float(v.mean()), "median": float(np.median(v)), "min": float(v.min()),
            "max": float(v.max())}


def run_products(take: Take, config: ProductsConfig | None = None, progress=None) -> dict:
    """Compute every product of the take and write the files of the module docstring."""
    require_take(take, "run_products")
    config = config or ProductsConfig()
    if config.velocity_points not in ("skirt", "all"):
        raise InputError(f"velocity points {config.velocity_points!r}: give skirt or all")
    if config.profile_cloud not in ("pairwise", "triplet"):
        raise InputError(f"profile cloud {config.profile_cloud!r}: give pairwise or triplet")
    if not (isinstance(config.silhouette_window_s, (int, float)) and math.isfinite(config.silhouette_window_s)
            and config.silhouette_window_s >= 0):
        raise InputError(f"silhouette window {config.silhouette_window_s!r}: give seconds >= 0",
                         fix="--silhouette-window 0.1 (0: each frame set's own cloud level)")
    if isinstance(config.cpd_span, bool) or not isinstance(config.cpd_span, int) or config.cpd_span < 1:
        raise InputError(f"CPD span {config.cpd_span!r}: give a whole number of frame sets >= 1",
                         fix="--cpd-span 1 registers consecutive clouds")
    started = time.time()
    inp = _Inputs(take, config)
    out = take.paths.products
    out.mkdir(parents=True, exist_ok=True)
    series = _series(config, out)      # bad series files fail before the long work
    notes = []
    if inp.missing:
        notes.append(f"{len(inp.missing)} requested frame sets have no cloud (first {inp.missing[0]}): "
                     "reconstruct them for their products")
    if inp.vent is None:
        notes.append("no vent track: tilt, skirt, profile and vent-subtracted velocities need "
                     f"`bin/chutescope track {take.root} --target vent`")
    if not inp.pivot_given:
        source = inp.pivot_source
        if not source.startswith("the suspension lines' confluence"):
            notes.append("tilt and the canopy axis are measured about "
                         + (f"the tracking's pivot ({source})" if inp.vent is not None else "the rig origin")
                         + f" {np.round(inp.pivot, 3).tolist()}; give --pivot X,Y,Z (the line confluence, world "
                           "frame) for the canopy's own tilt")
    files = {}
    area_rows, estimates, (silhouettes, silhouette_ratios) = _area(inp, config, progress)
    files["area"] = str(_write_csv(out / "area.csv", AREA_COLUMNS, area_rows))
    files["tilt"] = str(_write_csv(out / "tilt.csv", TILT_COLUMNS, _tilt(inp)))
    vel_failures, earlier_velocity = {}, {}
    if not config.velocity and any((out / f"velocity_{m}.csv").is_file() for m in ("klt", "cpd")):
        notes.append("velocities not computed in this run (--no-velocity): the velocity files are an earlier run's")
        earlier_velocity = _earlier_velocity_entries(out)    # their span stays known (Blender keys)
    if config.velocity:
        vel_rows, vel_failures = _velocities(inp, config, out, progress)
        for method, rows in vel_rows.items():
            files[f"velocity_{method}"] = str(_write_csv(out / f"velocity_{method}.csv", VELOCITY_COLUMNS, rows))
    skirt_rows, contours = _skirt(inp, out)
    overlays = _skirt_overlays(inp, contours, out / "plots", notes)
    files["skirt"] = str(_write_csv(out / "skirt.csv", SKIRT_COLUMNS, skirt_rows))
    profile = _profile(inp, config, out)
    if profile["status"] == "ok":
        files["profile"] = str(out / "profile.csv")
    area_ok = [k for k, a in estimates.items() if math.isfinite(a.area_m2)]
    summary = {
        "take": str(take.root), "frames": inp.frames, "rig": inp.rig_file,
        "pivot": inp.pivot.tolist(),
        "pivot_source": inp.pivot_source,
        "projection_frame": {"R": inp.plane_R.tolist(), "origin": inp.plane_origin.tolist(),
                                                          "about": "rig frame: rows x, y, line of sight (world)"},
        "products": {
            "area": {"file": files["area"], "frames_ok": len(area_ok),
                     "failed": {str(k): a.status for k, a in estimates.items() if not math.isfinite(a.area_m2)},
                     "area_m2": _stats(a.area_m2 for a in estimates.values()),
                     "hull_bias_removed_percent": _stats(100 * a.noise_bias_m2 / a.area_m2 for a in estimates.values()
                                                         if math.isfinite(a.area_m2)),
                     "sigma_m2": _stats(a.sigma_m2 for a in estimates.values()),
                     "sigma_mc_m2": _stats(a.sigma_mc_m2 for a in estimates.values()),
                     "silhouette": {"computed": config.silhouette, "window_s": config.silhouette_window_s,
                                    "frames_ok": sum(bool(used) for used, _ in silhouettes.values()),
                                    "cloud_over_silhouette_median": silhouette_ratios,
                                    "failed": {str(k): why or "no silhouette (no cloud area)"
                                               for k, (used, why) in silhouettes.items() if not used}}},
            "tilt": {"file": files["tilt"], "frames_ok": int(sum(inp.vent_smooth(k) is not None for k in inp.frames))},
            "skirt": {"file": files["skirt"], "frames_ok": sum(r[-1] == "ok" for r in skirt_rows),
                      "axis": inp.plane_R[2].tolist(),   # contours are drawn on the plane normal to it
                      "overlays": overlays,
                      "failed": {str(r[0]): r[-1] for r in skirt_rows if r[-1] != "ok"}},
            "profile": {"file": files.get("profile"), **profile},
            "series": series,
        },
        "notes": notes,
    }
    summary["products"].update(earlier_velocity)
    summary["velocity_computed"] = bool(config.velocity)    # False: the velocity files are an earlier run's
    for method, failed in vel_failures.items():
        summary["products"][f"velocity_{method}"] = {"file": files.get(f"velocity_{method}"),
                                                     "span": config.cpd_span if method == "cpd" else 1,
                                                     "frames_ok": sum(1 for r in vel_rows[method] if r[2] > 0),
                                                     "failed": {str(k): v for k, v in failed.items()}}
    truth_file = take.root / "truth" / "truth.toml"
    if truth_file.is_file() and "uplook" in truth_file.read_text():
        from ..synth.products_truth import products_accuracy

        summary["truth"] = products_accuracy(take.root, out, velocity=config.velocity)
    summary["seconds"] = time.time() - started
    write_atomic(out / "products_summary.json", json.dumps(summary, indent=1, default=float))
    summary["plots"] = _plots(out, take, notes)
    if config.report:
        summary["report"] = _report(take, notes)
    write_atomic(out / "products_summary.json", json.dumps(summary, indent=1, default=float))
    return summary


def _plots(out: Path, take: Take, notes: list) -> list[str]:
    from .plots.product_plots import plot_products

    try:
        truth = take.root / "truth" if (take.root / "truth" / "truth.toml").is_file() else None
        return [str(p) for p in plot_products(out, tracks_dir=take.paths.tracks, truth_dir=truth)]
    except Exception as e:   # a plot must never lose the products already written
        notes.append(f"plots not written: {type(e).__name__}: {e}")
        return []


def _report(take: Take, notes: list) -> str | None:
    from ..report.take_report import write_report

    try:
        return str(write_report(take.root, make_plots=False))   # the plots were just drawn
    except Exception as e:
        notes.append(f"report not written: {type(e).__name__}: {e}")
        return None
