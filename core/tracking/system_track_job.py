"""The take-level canopy and payload tracking of ground gimbal cameras (paper 000, Sec. III).

    run_system_tracking(take, config=None, progress=None) -> summary

1. Every camera is scored on its own (core.tracking.two_object_scoring): segmentation and
   classification at a middle frame set, the darkest-spot tracker outward in both
   directions, re-detection when a centre nears its window edge, jumps or is lost; then the
   automatic outlier filter of the pixel histories (a flagged sample keeps its row with the
   status "outlier").
2. Per frame set, each camera's pixel position and its gimbal's recorded pointing give a
   bearing; the bearings are triangulated robustly (core.tracking.tspi) into east-north-up positions.
3. The expected error of each position from the views' geometry: the pooled reprojection
   residual of the frame sets (pixel and pointing noise as they show in the data, no truth
   needed) through the projection Jacobians.

Files, under TAKE/analysis/tracks/ (core.tracking.track_files): canopy.csv, payload.csv (the vent
CSV's columns, world frame = the take's east-north-up), canopy_2d.csv, payload_2d.csv
(score = the darkest-spot peak contrast, gray levels) and system_summary.json (options,
statuses per camera, and the accuracy against truth on synthetic takes).
"""
from __future__ import annotations

import csv
import json
import math
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..options import check_option_keys
from ..footage.take import Take, require_take, write_atomic
from .track_files import Track2D, Track3D, write_track_2d_csv, write_track_csv
from .track_triangulation import OK, frame_status_text
from .trajectory import robust_local_fit
from .tspi import position_sigma_m, triangulate_bearings
from . import two_object_scoring as tos
from .sky_model import sky_contrast_gray
from .hints import GUIDED, MANUAL, Hint, read_hints_csv

BODIES = ("canopy", "payload")
GOOD_2D = ("ok", "redetected", GUIDED, MANUAL)
AUTOMATIC = ("ok", "redetected")       # what the outlier filter may flag (a person's marker stands)
OUTLIER = "outlier"
NO_FRAME = "no frame"


@dataclass
class SystemTrackConfig:
    middle: int | None = None                 # frame set to start from; None: the middle one
    max_reproj_px: float = 3.0                # a view missing its triangulated point by more is dropped
    canopy_gate_fraction: float = 0.1         # ... for the canopy at least this fraction of the canopy-payload
                                              # distance in the image: an extended body's centre (silhouette or
                                              # darkest spot) moves with the view by a share of its size
    smooth_window_s: float = 1.0              # x_smooth..: robust local cubic over this window
    outlier_filter: bool = True
    body_contrast: str = "sky"                # sky: bodies as their difference from a fitted sky (colour and
                                              # brightness, core.tracking.sky_model); dark: the gray frame as
                                              # it is (the paper's: bodies darker than the sky)
    scoring: dict = field(default_factory=dict)   # core.tracking.two_object_scoring.ScoringConfig options
    hints: str | None = None                  # CSV of hand markers (core.tracking.hints): canopy, payload

    @classmethod
    def from_dict(cls, d: dict | None) -> "SystemTrackConfig":
        d = check_option_keys(cls, d, "tracking")
        if d.get("body_contrast", "sky") not in BODY_CONTRASTS:
            raise InputError(f"body_contrast {d['body_contrast']!r} is not one of {', '.join(BODY_CONTRASTS)}",
                             fix="sky: bodies differ from the sky in colour or brightness; dark: darker than it")
        return cls(**d)


Config = SystemTrackConfig
BODY_CONTRASTS = ("sky", "dark")


def _gray_reader(take: Take, name: str, body_contrast: str = "sky"):
    """(read_gray, unreadable): read_gray(k) for frame set k of camera `name` gives the 8-bit
    image the scoring works on (body_contrast "dark": the gray frame; "sky": its difference
    from the fitted sky, sky_model.sky_contrast_gray), None where it has no frame or the frame
    cannot be read (then unreadable[k] says why)."""
    import cv2

    row = take.time_base.camera_row(name)
    index = take.time_base.frame_index[row]
    unreadable: dict[int, str] = {}

    def read(k: int):
        i = int(index[k])
        if i < 0:
            return None
        try:
            img = take.read_frame(name, i)
        except Exception as exc:   # a corrupt frame is one missing frame, not the end of the run
            unreadable[k] = f"{type(exc).__name__}: {exc}"
            return None
        if img.dtype != np.uint8:
            full = float((1 << take.camera(name).bit_depth) - 1) if take.camera(name).bit_depth else \
                float(np.iinfo(img.dtype).max if img.dtype.kind in "ui" else 1.0)
            img = np.clip(img.astype(np.float32) * (255.0 / full), 0, 255).astype(np.uint8)
        if body_contrast == "sky":
            return sky_contrast_gray(img)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return img
    return read, unreadable


def _score_all(take: Take, config: SystemTrackConfig, scoring: tos.ScoringConfig, progress) -> dict:
    n = take.time_base.n_sets
    names = take.camera_names
    middle = n // 2 if config.middle is None else int(config.middle)
    if not 0 <= middle < n:
        raise InputError(f"start frame set {middle} is outside 0..{n - 1}", fix="give --start within the take")
    done = {"n": 0}
    total = n * len(names)
    lock = threading.Lock()

    def one(name):
        raw_read, unreadable = _gray_reader(take, name, config.body_contrast)

        def read(k):
            # progress per frame read (a Blender job's Esc raises in here: it stops within a frame)
            with lock:      # one caller at a time: the counts reach the progress bar in order
                done["n"] += 1
                if progress is not None:
                    progress(done["n"], total)
            return raw_read(k)
        track = tos.score_camera(read, list(range(n)), middle=middle, config=scoring)
        for k, why in unreadable.items():
            for body in BODIES:
                getattr(track, f"{body}_status")[k] = f"unreadable: {why}"
        return name, track
    with ThreadPoolExecutor(max_workers=min(len(names), 2)) as pool:   # OpenCV releases the GIL
        return dict(pool.map(one, names))


def _scoring(config: SystemTrackConfig) -> tos.ScoringConfig:
    """The scoring options the job runs with: the config's, segmented by a threshold where the
    frame handed on is the difference from a fitted sky (its sky is level) unless it says otherwise."""
    scoring = tos.ScoringConfig.from_dict(config.scoring)
    if config.body_contrast == "sky" and "segment_by" not in config.scoring:
        scoring = replace(scoring, segment_by="difference")
    return scoring


def write_segmentation_diagnostics(take: Take, config: SystemTrackConfig, scoring: tos.ScoringConfig,
                                   folder: Path, k: int) -> list[Path]:
    """Per camera, frame set k as the scoring saw it (the image it works on) with the bodies
    segmentation found outlined and their areas."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name in take.camera_names:
        img = _gray_reader(take, name, config.body_contrast)[0](k)
        if img is None:
            continue
        bodies, _ = tos.segment_bodies(img, **scoring.segmentation())
        view = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        for b in bodies:
            cv2.drawContours(view, [b.contour], -1, (0, 0, 255), 1)
            cv2.putText(view, f"{b.area:.0f} px", tuple(int(v) for v in b.centroid), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (0, 0, 255), 1, cv2.LINE_AA)
        cv2.putText(view, f"{name} frame set {k}: {len(bodies)} bodies ({config.body_contrast})", (4, 14),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 255), 1, cv2.LINE_AA)
        path = folder / f"{name}.png"
        cv2.imwrite(str(path), view)
        written.append(path)
    return written


def _apply_hints(take: Take, config: SystemTrackConfig, scoring: tos.ScoringConfig, scored: dict,
                 hints: list[Hint]) -> None:
    """A locked marker is the body's position (MANUAL); an unlocked one, on a frame where the
    body was not measured, is where the body is sought again, in its usual window (GUIDED when
    it is found there)."""
    readers, distances = {}, {}
    for h in hints:
        track = scored[h.camera]
        status = getattr(track, f"{h.target}_status")
        uv = getattr(track, f"{h.target}_uv")
        if h.locked:
            uv[h.frame], status[h.frame] = h.uv, MANUAL
            continue
        if status[h.frame] in GOOD_2D:
            continue                 # measured: the marker only shows where to look
        if h.camera not in readers:
            readers[h.camera] = _gray_reader(take, h.camera, config.body_contrast)[0]
            d = np.linalg.norm(track.canopy_uv - track.payload_uv, axis=1)
            distances[h.camera] = float(np.nanmedian(d)) if np.isfinite(d).any() else None
        img = readers[h.camera](h.frame)
        if img is None:
            continue
        distance = distances[h.camera] or 0.25 * min(img.shape[:2])
        window = tos.body_window_px(h.target, distance, scoring)
        _, (found, q) = tos.measure_body(img, np.asarray(h.uv, float), window, h.target, scoring)
        if np.all(np.isfinite(found)) and q.contrast >= scoring.min_contrast and \
                np.linalg.norm(found - h.uv) <= 0.5 * window:
            uv[h.frame], status[h.frame] = found, GUIDED
            getattr(track, f"{h.target}_contrast")[h.frame] = q.contrast


def _image_distance_px(scored: dict, names: list[str]) -> np.ndarray:
    """(n,) per frame set the median over the cameras of the canopy-payload distance in the
    image, px (0 where no camera has both)."""
    d = np.stack([np.linalg.norm(scored[n].canopy_uv - scored[n].payload_uv, axis=1) for n in names], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)    # frame sets where no camera has both
        return np.nan_to_num(np.nanmedian(d, axis=1), nan=0.0)


def _steadied(cameras: list, name: str, uv: np.ndarray) -> np.ndarray:
    """A ground camera's pixel history as one fixed pointing would have seen it: each frame's
    pixel turned into its ray through that frame's pointed camera and projected through the
    camera's first pointing. A gimbal's lag and jitter move both bodies in the image together
    and would read as outliers; the bodies' own motion stays. The calibrated camera for every
    frame of a static camera (then nothing changes)."""
    cams = [rig.get(name) if rig else None for rig in cameras]
    ref = next((c for c in cams if c is not None), None)
    out = np.full_like(uv, np.nan)
    if ref is None:
        return out
    for k, cam in enumerate(cams):
        if cam is not None and np.all(np.isfinite(uv[k])):
            ray = cam.unproject(uv[k][None])[0]
            out[k] = ref.project((cam.center + 1e6 * ray)[None])[0]
    return out


def _flag_outliers(times: np.ndarray, track, body: str, steadied: dict) -> tuple[np.ndarray, list[str]]:
    """The body's pixel history with the filter's outliers set to NaN and marked "outlier":
    those that the filter (on the history and on its difference to the other body's) finds
    both in the pixel history and in the history as a fixed pointing would have seen it
    (steadied[body], from _steadied)."""
    other = "payload" if body == "canopy" else "canopy"
    uv = getattr(track, f"{body}_uv").copy()
    partner = getattr(track, f"{other}_uv").copy()
    status = list(getattr(track, f"{body}_status"))
    good = np.array([s in GOOD_2D for s in status]) & np.all(np.isfinite(uv), axis=1)
    partner_good = np.array([s in GOOD_2D for s in getattr(track, f"{other}_status")])
    partner[~partner_good] = np.nan
    if good.sum() >= 8:
        seen = np.where(good[:, None], uv, np.nan)
        # an outlier in both histories: the gimbal's own jitter moves the pixel history alone,
        # its encoder noise the steadied one alone, a tracking slip both
        mask = np.asarray(tos.filter_outliers(times, seen, partner_uv=partner), bool) & \
            np.asarray(tos.filter_outliers(times, np.where(good[:, None], steadied[body], np.nan),
                                           partner_uv=np.where(partner_good[:, None], steadied[other], np.nan)),
                       bool)
        for i in np.flatnonzero(mask & good):
            if status[i] in AUTOMATIC:
                status[i] = OUTLIER
                uv[i] = np.nan
    return uv, status


def run_system_tracking(take: Take, config: SystemTrackConfig | None = None, progress=None) -> dict:
    """Track canopy and payload in every camera, triangulate them, write the files."""
    require_take(take, "run_system_tracking")
    config = config or SystemTrackConfig()
    scoring = _scoring(config)
    started = time.time()
    take.validate()
    tb = take.time_base
    names = take.camera_names
    _ = take.gimbals   # read (and check) every gimbal file before the long work; static cameras have none
    hints = [] if not config.hints else read_hints_csv(
        take.root / config.hints, cameras=names, targets=BODIES, n_frames=tb.n_sets)
    scored = _score_all(take, config, scoring, progress)
    _apply_hints(take, config, scoring, scored, hints)
    n, V = tb.n_sets, len(names)
    times = tb.times_s
    cameras = [take.pointed_cameras(k) for k in range(n)]
    out = take.paths.tracks
    out.mkdir(parents=True, exist_ok=True)
    summary = {"target": "canopy,payload", "status": "done", "take": str(take.root), "options": asdict(config),
               "frame_sets": n, "cameras": names, "bodies": {}}
    results = {}
    # each camera's histories as one fixed pointing would have seen them, for the outlier filter
    steadied = {name: {body: _steadied(cameras, name, getattr(scored[name], f"{body}_uv")) for body in BODIES}
                for name in names} if config.outlier_filter else {}
    for body in BODIES:
        uv = np.full((n, V, 2), np.nan)
        vstat = np.empty((n, V), object)
        tracks2d = []
        for v, name in enumerate(names):
            body_uv, status = _flag_outliers(times, scored[name], body, steadied[name]) if config.outlier_filter else \
                (getattr(scored[name], f"{body}_uv"), list(getattr(scored[name], f"{body}_status")))
            for k in range(n):
                s = status[k]
                if s in GOOD_2D:
                    uv[k, v] = body_uv[k]
                    vstat[k, v] = OK
                else:
                    vstat[k, v] = s
            tracks2d.append((name, status, body_uv))
        gate = config.max_reproj_px if body != "canopy" else \
            np.maximum(config.max_reproj_px, config.canopy_gate_fraction * _image_distance_px(scored, names))
        tri = triangulate_bearings(cameras, names, uv, max_reproj_px=gate, view_status=vstat)
        sigma_px = _pooled_residual_px(tri)
        sigma = position_sigma_m(cameras, names, tri, sigma_px=sigma_px) if math.isfinite(sigma_px) else \
            np.full((n, 3), np.nan)
        smooth = np.column_stack([robust_local_fit(times, np.where(tri.ok, tri.xyz[:, i], np.nan),
                                                   config.smooth_window_s, 3) for i in range(3)])
        track = Track3D(frame=np.arange(n), time_s=times, xyz=tri.xyz, xyz_smooth=smooth, reproj_px=tri.reproj_px,
                        n_views=tri.n_views,
                        status=[frame_status_text(st, tri.view_status[k], names) for k, st in enumerate(tri.status)])
        write_track_csv(out / f"{body}.csv", track)
        write_track_2d_csv(out / f"{body}_2d.csv", [
            Track2D(camera=name, frame=np.arange(n), time_s=times, camera_frame=tb.frame_index[v],
                    uv=np.where(np.array([s in GOOD_2D for s in status])[:, None], body_uv, np.nan),
                    score=getattr(scored[name], f"{body}_contrast"), reproj_px=tri.reproj_per_view[:, v],
                    status=[s if s not in GOOD_2D or tri.view_status[k, v] == OK else str(tri.view_status[k, v])
                            for k, s in enumerate(status)])
            for v, (name, status, body_uv) in enumerate(tracks2d)])
        results[body] = (tri, sigma)
        summary["bodies"][body] = {
            "frames_ok": int(tri.ok.sum()), "rejections": tri.rejection_counts(),
            "pooled_reprojection_px": sigma_px,
            "expected_sigma_m": {"east": _median(sigma[:, 0]), "north": _median(sigma[:, 1]),
                                 "up": _median(sigma[:, 2])},
            "camera_status": {name: _counts(status) for name, status, _ in tracks2d},
        }
    summary["start_frames"] = {name: scored[name].start_frame for name in names}
    never = [name for name in names if scored[name].start_frame is None]
    if never:
        summary["never_classified"] = never
    if all(b["frames_ok"] == 0 for b in summary["bodies"].values()):
        summary["status"] = "failed"
        pictures = write_segmentation_diagnostics(take, config, scoring, out / "system_diagnostics", n // 2)
        summary["diagnostics"] = [str(p) for p in pictures]
        summary.setdefault("notes", []).append(
            f"no frame set gave a position: what segmentation found at frame set {n // 2} is drawn in "
            f"{', '.join(str(p) for p in pictures)}")
    truth = _truth_accuracy(take, scored, results, names)
    if truth is not None:
        summary["truth"] = truth
    summary["elapsed_s"] = round(time.time() - started, 3)
    write_atomic(out / "system_summary.json", json.dumps(summary, indent=2, default=_json_default))
    return summary


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    return str(o)


def _pooled_residual_px(tri) -> float:
    """Per-coordinate noise of the views used, from the triangulation residuals (2V − 3 dof)."""
    used = tri.used & np.isfinite(tri.reproj_per_view)
    ok = tri.ok & (used.sum(axis=1) >= 2)
    if not ok.any():
        return math.nan
    sq = np.where(used[ok], tri.reproj_per_view[ok] ** 2, 0.0).sum()
    dof = (2 * used[ok].sum(axis=1) - 3).sum()
    return float(math.sqrt(sq / dof)) if dof > 0 else math.nan


def _median(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else math.nan


def _counts(status: list[str]) -> dict:
    out: dict[str, int] = {}
    for s in status:
        out[s] = out.get(s, 0) + 1
    return out


def _rows(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([float(r[c]) if r[c] != "" else math.nan for r in rows]) for c in rows[0]}


def _truth_accuracy(take: Take, scored: dict, results: dict, names: list[str]) -> dict | None:
    """Classification, sub-pixel centre and 3D errors against a synthetic ground take's truth."""
    import tomllib

    if take.ground_truth is None or not Path(take.ground_truth).is_file():
        return None
    doc = tomllib.loads(Path(take.ground_truth).read_text())
    if doc.get("kind") != "ground":
        return None
    tdir = Path(take.ground_truth).parent
    system = _rows(tdir / "system.csv")
    out = {"cameras": {}, "bodies": {}}
    for name in names:
        px = tdir / f"pixels_{name}.csv"
        if not px.is_file():
            continue
        t = _rows(px)
        sc = scored[name]
        index = {int(f): i for i, f in enumerate(t["frame"])}
        both = [k for k in range(len(sc.frames)) if int(sc.frames[k]) in index
                and t["canopy_visible"][index[int(sc.frames[k])]] > 0 and t["payload_visible"][index[int(sc.frames[k])]] > 0]
        right = wrong = unmeasured = 0
        errs = {"canopy": [], "payload": []}
        for k in both:
            i = index[int(sc.frames[k])]
            truth_uv = {b: np.array([t[f"{b}_u"][i], t[f"{b}_v"][i]]) for b in BODIES}
            got = {b: getattr(sc, f"{b}_uv")[k] for b in BODIES}
            status = {b: getattr(sc, f"{b}_status")[k] for b in BODIES}
            if not all(s in GOOD_2D for s in status.values()) or not all(np.all(np.isfinite(g)) for g in got.values()):
                unmeasured += 1
                continue
            swapped = np.linalg.norm(got["canopy"] - truth_uv["payload"]) < np.linalg.norm(got["canopy"] - truth_uv["canopy"])
            if swapped:
                wrong += 1
                continue
            right += 1
            for b in BODIES:
                errs[b].append(np.linalg.norm(got[b] - truth_uv[b]))
        out["cameras"][name] = {
            "frames_both_visible": len(both), "classified_right": right, "classified_wrong": wrong,
            "not_measured": unmeasured,
            **{f"{b}_centre_error_px": _error_stats(np.array(errs[b])) for b in BODIES}}
    for body in BODIES:
        tri, sigma = results[body]
        true = np.column_stack([system[f"{body}_{a}"] for a in "xyz"])
        ok = tri.ok[: len(true)]
        err = tri.xyz[: len(true)][ok] - true[ok]
        out["bodies"][body] = {
            "frames": int(ok.sum()),
            "rms_m": {a: float(np.sqrt(np.mean(err[:, i] ** 2))) if len(err) else math.nan
                      for i, a in enumerate(("east", "north", "up"))},
            "expected_sigma_m": {a: _rms(sigma[: len(true)][ok][:, i]) for i, a in enumerate(("east", "north", "up"))},
            "max_m": float(np.max(np.linalg.norm(err, axis=1))) if len(err) else math.nan,
        }
    return out


def _rms(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v ** 2))) if len(v) else math.nan


def _error_stats(e: np.ndarray) -> dict:
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "rms": float(np.sqrt(np.mean(e ** 2))), "median": float(np.median(e)),
            "p95": float(np.percentile(e, 95)), "max": float(e.max())}


def run(take: Take, config: SystemTrackConfig | None = None, progress=None) -> dict:
    """The job catalogue's entry (core.jobs)."""
    return run_system_tracking(take, config=config, progress=progress)
