"""The take-level vent tracking job (paper 001, Sec. V.A).

    run_tracking(take, target="vent", start=None, config=None, progress=None) -> summary

1. Acquisition at the start frame set: disk-template candidates in every camera, the
   combination that triangulates consistently (and with one template radius per camera)
   kept. The template radius comes from the user (px, or vent diameter and range through
   the calibration), from a hint position per camera ("one click"), or from the search.
2. Tracking forward to the end and backward to the first frame set. Each camera searches a
   window around a prediction: its own last positions while it keeps the vent, else the
   projection of the 3D track extrapolated at constant velocity (another camera's view
   brings a lost one back). A whole-image acquisition runs again when the 3D track has
   been lost for `reacquire_after` frame sets.
3. Per frame set the views that pass the score test are triangulated robustly
   (core.tracking.track_triangulation); the distance-smoothed trajectory and the tilt follow.

Files, under TAKE/analysis/tracks/ (core.tracking.track_files): vent.csv, vent_2d.csv, vent_tilt.csv
and vent_summary.json (options, rig, template radii, rejection counts per camera and reason).
"""
from __future__ import annotations

import itertools
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..geometry.camera import Rig
from ..errors import InputError
from ..options import check_option_keys
from ..footage.take import Take, require_take, write_atomic
from .track_files import Track2D, Track3D, write_track_2d_csv, write_track_csv
from .track_triangulation import OK, frame_status_text, triangulate_track
from .trajectory import distance_smoothed, tilt_deg
from . import vent_tracker as vt

TARGETS = ("vent",)
# per-view reasons written in vent_2d.csv
LOW_SCORE = "low score"
NOT_FOUND = "not found"
NOT_TRACKED = "not tracked"


@dataclass
class TrackConfig:
    vent_radius_px: float | None = None      # template radius in every camera; None: found
    vent_diameter_m: float | None = None     # with range_m: the radius per camera from its focal length
    range_m: float | None = None
    hints: dict = field(default_factory=dict)  # camera -> [u, v] of the vent at the start frame set
    min_score: float = 0.5                   # normalized correlation below this rejects the view
    max_reproj_px: float = 1.0               # a view missing its triangulated point by more is dropped
    search_px: float = 0.0                   # half search window; 0: a third of the radius + 4 px
    reacquire_after: int = 10                # frame sets without a 3D point before a whole-image search
    flat_field: str = "auto"                 # auto: when the take has gain maps; on; off
    rig: str | None = None                   # calibration file to use; None: see pose
    pose: str = "auto"                       # auto: the reconstruction's pose-corrected rig if present; off
    smooth_order: int = 3
    smooth_window_s: float | None = None     # None: one polynomial over the track (the paper's)
    pivot: list | None = None                # tilt measured about this world point; None: the confluence
    confluence: bool = True                  # pivot None: find the lines' confluence (else the rig origin)
    start: int | None = None                 # frame set to acquire the vent in; None: found

    @classmethod
    def from_dict(cls, d: dict | None) -> "TrackConfig":
        d = check_option_keys(cls, d, "tracking")
        return cls(**d)


Config = TrackConfig


def run(take: Take, config: TrackConfig | None = None, progress=None) -> dict:
    """The job catalogue's entry (core.jobs): track the vent from config.start."""
    config = config or TrackConfig()
    return run_tracking(take, target="vent", start=config.start, config=config, progress=progress)


def read_vent_track(analysis_dir: str | Path) -> tuple[Track3D | None, list | None]:
    """What later steps use of a finished vent tracking: the track (tracks/vent.csv) and the
    pivot its tilt was measured about (vent_summary.json); None for what is not there."""
    from .track_files import read_track_csv

    tracks = Path(analysis_dir) / "tracks"
    track = read_track_csv(tracks / "vent.csv") if (tracks / "vent.csv").is_file() else None
    summary = tracks / "vent_summary.json"
    pivot = json.loads(summary.read_text()).get("tilt_pivot") if summary.is_file() else None
    return track, pivot


def _status_text(s: str) -> str:
    return s.lower().replace("_", " ")


def _choose_rig(take: Take, config: TrackConfig) -> tuple[Rig, str]:
    if config.rig:
        return take.rig_in_use(config.rig)
    if config.pose == "auto" and take.paths.pose_rig.is_file():
        return take.rig_in_use(take.paths.pose_rig)
    return take.rig_in_use()


def _radii(take: Take, rig: Rig, config: TrackConfig) -> dict[str, float] | None:
    if config.vent_radius_px:
        if not config.vent_radius_px > 1.5:
            raise InputError(f"vent radius {config.vent_radius_px} px is too small to track",
                             fix="give the vent's radius in pixels (> 1.5), or leave it out to search")
        return {c.name: float(config.vent_radius_px) for c in rig}
    if config.vent_diameter_m or config.range_m:
        if not (config.vent_diameter_m and config.range_m and config.vent_diameter_m > 0 and config.range_m > 0):
            raise InputError("the vent's size needs both its diameter and its range (metres, > 0)",
                             fix="give --vent-diameter and --range together, or --vent-radius-px")
        return {c.name: math.sqrt(c.fx * c.fy) * config.vent_diameter_m / 2 / config.range_m for c in rig}
    return None


class _Frames:
    """Reads a frame set's images, the cameras decoded in parallel (decoders release the GIL),
    as float32; a missing camera's reason in the words of the track files."""

    def __init__(self, take: Take, flat_field: bool, pool: ThreadPoolExecutor):
        self.take, self.flat_field, self.pool = take, flat_field, pool

    def read(self, k: int) -> tuple[dict, dict]:
        images, missing = self.take.read_frame_set(k, flat_field=self.flat_field, map=self.pool.map)
        return ({n: np.asarray(img, np.float32) for n, img in images.items()},
                {n: why if why.startswith("unreadable") else _status_text(why) for n, why in missing.items()})


def _acquire(rig: Rig, images: dict, radii: dict | None, hints: dict, gate_px: float,
             polarities=(1.0, -1.0)) -> tuple[dict, float]:
    """Per camera (uv, radius) of the vent at one frame set, and its polarity (+1: a bright
    hole in darker fabric, -1: a dark hole in brighter fabric): candidates of both polarities
    in each image, the combination of two or more views of one polarity that triangulates
    within the gate with the most views and the highest total score. ({}, 0) when none does."""
    best, best_key, best_sign = {}, None, 0.0
    names = [c.name for c in rig]
    for sign in polarities:
        cands = {}
        for cam in rig:
            img = images.get(cam.name)
            if img is None:
                continue
            r_list = None if radii is None else list(radii[cam.name] * np.array([0.85, 1.0, 1.15]))
            signed = img if sign > 0 else -img
            found = vt.acquire_near(signed, hints[cam.name], r_list) if cam.name in hints else \
                vt.acquire(signed, r_list)
            cands[cam.name] = found[:5]
        options = [[None] + cands.get(n, []) for n in names]
        for combo in itertools.product(*options):
            views = [i for i, p in enumerate(combo) if p is not None]
            if len(views) < 2:
                continue
            rs = [combo[i].radius for i in views]
            if max(rs) > 1.25 * min(rs):
                continue
            uv = np.full((1, len(names), 2), np.nan)
            for i in views:
                uv[0, i] = combo[i].uv
            tri = triangulate_track(rig, uv, max_reproj_px=gate_px)
            if tri.status[0] != OK or tri.n_views[0] < len(views):
                continue
            key = (len(views), sum(combo[i].score for i in views))
            if best_key is None or key > best_key:
                best_key, best_sign = key, sign
                best = {names[i]: (combo[i].uv, combo[i].radius) for i in views}
    return best, best_sign


def write_acquisition_diagnostics(folder: Path, images: dict, radii: dict | None, frame_set: int) -> list[Path]:
    """One picture per camera of what acquisition saw at `frame_set`: the frame (contrast
    stretched), the five best candidates of each polarity (bright hole: green, dark hole:
    magenta) with their radius and score, and the template of the radius searched (top left)."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, img in images.items():
        lo, hi = np.percentile(img, [0.5, 99.5])
        view = cv2.cvtColor(np.clip((img - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8),
                            cv2.COLOR_GRAY2BGR)
        r_list = None if radii is None else list(radii[name] * np.array([0.85, 1.0, 1.15]))
        for sign, colour in ((1.0, (80, 220, 80)), (-1.0, (220, 80, 220))):
            for rank, p in enumerate(vt.acquire(img if sign > 0 else -img, r_list)[:5]):
                c = tuple(int(round(v)) for v in p.uv)
                cv2.circle(view, c, max(int(round(p.radius)), 2), colour, 1, cv2.LINE_AA)
                cv2.putText(view, f"{'B' if sign > 0 else 'D'}{rank + 1} r{p.radius:.0f} {p.score:.2f}",
                            (c[0] + int(p.radius) + 2, c[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
        radius = radii[name] if radii is not None else 0.05 * min(img.shape)
        tpl, _ = vt.disk_template(radius)
        t8 = cv2.cvtColor((tpl * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
        h = min(t8.shape[0], view.shape[0] // 3, view.shape[1] // 3)
        view[:h, :h] = cv2.resize(t8, (h, h), interpolation=cv2.INTER_AREA)
        cv2.putText(view, f"{name} frame set {frame_set}: vent candidates (B bright, D dark hole), template r{radius:.1f}",
                    (4, view.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        path = folder / f"{name}.png"
        cv2.imwrite(str(path), view)
        written.append(path)
    return written


def _extrapolate(history: list[tuple[int, np.ndarray]], k: int) -> np.ndarray | None:
    if not history:
        return None
    if len(history) == 1:
        return history[-1][1]
    (k0, a), (k1, b) = history[-2], history[-1]
    return b + (b - a) * (k - k1) / (k1 - k0)


def run_tracking(take, *, target: str = "vent", start: int | None = None, config: TrackConfig | None = None,
                 progress=None) -> dict:
    """Track `target` through the take and write its files; returns the summary."""
    if target not in TARGETS:
        raise InputError(f"cannot track {target!r}", fix=f"choose --target from: {', '.join(TARGETS)}")
    from ..reconstruction.reconstruct_job import use_flat_field

    require_take(take, "run_tracking")
    config = config if isinstance(config, TrackConfig) else TrackConfig.from_dict(config)
    t_start = time.time()
    tb = take.time_base
    n, names = tb.n_sets, take.camera_names
    V = len(names)
    if start is not None and not 0 <= int(start) < n:
        raise InputError(f"start frame set {start} is outside the take's 0..{n - 1}", path=take.file,
                         fix="choose --start inside the take")
    for name in config.hints:
        take.camera(name)
    rig, rig_file = _choose_rig(take, config)
    radii = _radii(take, rig, config)
    flat_field = use_flat_field(take, config.flat_field)
    notes = []
    if rig_file == str(take.calibration) and config.pose == "auto" and V >= 3:
        notes.append("the take's calibration was used as it is (no pose-corrected rig yet): views may disagree "
                     "if the cameras moved in flight; run `chutescope reconstruct TAKE` first to correct the poses")

    uv = np.full((n, V, 2), np.nan)
    score = np.full((n, V), np.nan)
    reason = np.full((n, V), NOT_TRACKED, object)
    radius_used = {}
    out = take.paths.tracks

    with ThreadPoolExecutor(max_workers=V) as pool:
        frames = _Frames(take, flat_field, pool)
        # 1. start: the requested frame set, else the first complete ones, until acquired
        if start is not None:
            tries = [int(start)]
        else:
            complete = [k for k in range(n) if np.all(tb.frame_index[:, k] >= 0)] or list(range(n))
            step = max(1, len(complete) // 20)
            tries = complete[::step][:20]
        start_k, acquired = None, {}
        for k in tries:
            images, _ = frames.read(k)
            acquired, polarity = _acquire(rig, images, radii,
                                          {n_: config.hints[n_] for n_ in config.hints if k == tries[0]},
                                          config.max_reproj_px)
            if acquired:
                start_k = k
                break
        if start_k is None:
            summary = _write(take, out, tb, rig, uv, score, reason, config, rig_file, flat_field, {}, None,
                             notes + [f"the vent was not found at frame sets {tries[:5]}{'...' if len(tries) > 5 else ''}: "
                                      "give its size (--vent-radius-px, or --vent-diameter with --range) or a hint "
                                      "position, or a --start frame where it is clearly visible"], t_start,
                             failed=True)
            return _failed_with_pictures(summary, out, frames.read(tries[0])[0], radii, tries[0])
        for name, (_, r) in acquired.items():
            radius_used[name] = r
        # a camera that had no consistent candidate takes the others' radius scaled by focal length
        f_ref = {c.name: math.sqrt(c.fx * c.fy) for c in rig}
        ref = next(iter(acquired))
        for name in names:
            radius_used.setdefault(name, radius_used[ref] * f_ref[name] / f_ref[ref])

        def measure(name, img, centre, half):
            if img is None or centre is None or not np.all(np.isfinite(centre)):
                return None
            return vt.measure(img if polarity > 0 else -img, centre, radius_used[name], int(half))

        def track(order: list[int], seed: dict, seed_k: int):
            history: list[tuple[int, np.ndarray]] = []
            last2d = {name: [] for name in names}      # (k, uv) of the camera's own recent finds
            seed_uv = np.full((1, V, 2), np.nan)
            for name, (p, _) in seed.items():
                last2d[name].append((seed_k, np.asarray(p, float)))
                seed_uv[0, names.index(name)] = p
            tri0 = triangulate_track(rig, seed_uv, max_reproj_px=config.max_reproj_px)
            if tri0.status[0] == OK:
                history.append((seed_k, tri0.xyz[0]))
            lost_since = seed_k

            def remember(items: list, k: int, value) -> list:
                return ([it for it in items if it[0] != k] + [(k, value)])[-2:]
            done = 0
            for k in order:
                images, missing = frames.read(k)
                X_pred = _extrapolate(history, k)
                jobs = {}
                for c, cam in enumerate(rig):
                    name = cam.name
                    if name in missing:
                        reason[k, c] = missing[name]
                        continue
                    own = last2d[name]
                    if own and abs(k - own[-1][0]) <= 2:
                        centre = own[-1][1] if len(own) < 2 else \
                            own[-1][1] + (own[-1][1] - own[-2][1]) * (k - own[-1][0]) / (own[-1][0] - own[-2][0])
                        gap = abs(k - own[-1][0])
                    elif X_pred is not None:
                        centre = cam.project(X_pred[None])[0]
                        gap = abs(k - history[-1][0])
                    elif own:
                        centre, gap = own[-1][1], abs(k - own[-1][0])
                    else:
                        reason[k, c] = NOT_FOUND
                        continue
                    r = radius_used[name]
                    half = config.search_px or (r / 3 + 4)
                    half = min(half * (1 + 0.5 * max(gap - 1, 0)), 3 * r + 8)
                    jobs[c] = pool.submit(measure, name, images[name], centre, half)
                for c, job in jobs.items():
                    peak = job.result()
                    if peak is None or peak.at_edge:
                        reason[k, c] = NOT_FOUND
                        continue
                    score[k, c] = peak.score
                    if peak.score < config.min_score:
                        reason[k, c] = LOW_SCORE
                        continue
                    uv[k, c], reason[k, c] = peak.uv, OK
                tri = triangulate_track(rig, uv[k:k + 1], max_reproj_px=config.max_reproj_px,
                                        view_status=reason[k:k + 1])
                if tri.status[0] == OK:
                    history = remember(history, k, tri.xyz[0])
                    lost_since = k
                    for c, name in enumerate(names):
                        if tri.used[0, c]:
                            last2d[name] = remember(last2d[name], k, uv[k, c].copy())
                elif abs(k - lost_since) >= config.reacquire_after:
                    again, _ = _acquire(rig, images, {m: radius_used[m] for m in names}, {}, config.max_reproj_px,
                                        polarities=(polarity,))
                    if again:
                        for name, (p, _) in again.items():
                            last2d[name] = [(k, np.asarray(p, float))]
                        history, lost_since = [], k
                done += 1
                if progress is not None:
                    progress(done, len(order), frame=k)

        track(list(range(start_k, n)), acquired, start_k)
        if start_k > 0:     # backward from the start, seeded by the same acquisition
            track(list(range(start_k - 1, -1, -1)), acquired, start_k)
        tri = triangulate_track(rig, uv, max_reproj_px=config.max_reproj_px, view_status=reason)
        pivot = _tilt_pivot(take, rig, frames, config, notes, tri.xyz[tri.ok])
        summary = _write(take, out, tb, rig, uv, score, reason, config, rig_file, flat_field, radius_used, start_k,
                         notes, t_start, polarity=polarity, pivot=pivot, tri=tri)
        if summary["frames_ok"] == 0:   # what acquisition took for the vent was not one: say what it saw
            summary["notes"].append("no frame set gave a point")
            summary = _failed_with_pictures(summary, out, frames.read(start_k)[0], radii, start_k)
    return summary


def _failed_with_pictures(summary: dict, out: Path, images: dict, radii: dict | None, frame_set: int) -> dict:
    """The summary of a run that found no vent, failed, with the pictures of what acquisition
    saw at `frame_set` named in it (rewritten)."""
    pictures = write_acquisition_diagnostics(out / "vent_diagnostics", images, radii, frame_set)
    summary["status"], summary["diagnostics"] = "failed", [str(p) for p in pictures]
    summary["notes"].append(f"the candidates each camera offered at frame set {frame_set} are drawn in "
                            f"{', '.join(str(p) for p in pictures)}")
    write_atomic(out / "vent_summary.json", json.dumps(summary, indent=1, default=str))
    return summary


def _write(take, out: Path, tb, rig: Rig, uv, score, reason, config: TrackConfig, rig_file: str, flat_field: bool,
           radius_used: dict, start_k, notes: list, t_start: float, failed: bool = False,
           polarity: float = 0.0, pivot: dict | None = None, tri=None) -> dict:
    """tri: the track's triangulation of uv, where the caller has it already."""
    names = take.camera_names
    if tri is None:
        tri = triangulate_track(rig, uv, max_reproj_px=config.max_reproj_px, view_status=reason)
    R_rig, origin = rig.rig_frame()
    ok = tri.ok
    smooth, _ = distance_smoothed(tb.times_s, tri.xyz, origin, order=config.smooth_order,
                                  window_s=config.smooth_window_s)
    status = [frame_status_text(s, tri.view_status[i], names) for i, s in enumerate(tri.status)]
    track = Track3D(frame=np.arange(tb.n_sets), time_s=tb.times_s, xyz=tri.xyz, xyz_smooth=smooth,
                    reproj_px=tri.reproj_px, n_views=tri.n_views, status=status)
    out.mkdir(parents=True, exist_ok=True)
    write_track_csv(out / "vent.csv", track)
    tracks2d = []
    for c, name in enumerate(names):
        view_ok = tri.used[:, c]
        tracks2d.append(Track2D(camera=name, frame=np.arange(tb.n_sets), time_s=tb.times_s,
                                camera_frame=tb.frame_index[c].astype(int), uv=uv[:, c], score=score[:, c],
                                reproj_px=np.where(view_ok, tri.reproj_per_view[:, c], np.nan),
                                status=[str(s) for s in tri.view_status[:, c]]))
    write_track_2d_csv(out / "vent_2d.csv", tracks2d)
    pivot = pivot or _given_pivot(config, origin)
    pivot_xyz = np.asarray(pivot["xyz"], float)
    tilt, az = tilt_deg(tri.xyz, pivot_xyz, R_rig[2], R_rig[0])
    tilt_s, az_s = tilt_deg(smooth, pivot_xyz, R_rig[2], R_rig[0])
    lines = ["frame,time_s,tilt_deg,azimuth_deg,tilt_smooth_deg,azimuth_smooth_deg,status"]
    fmt = lambda v: "" if not np.isfinite(v) else f"{v:.5f}"  # noqa: E731
    for k in range(tb.n_sets):
        lines.append(f"{k},{tb.times_s[k]:.9f},{fmt(tilt[k])},{fmt(az[k])},{fmt(tilt_s[k])},{fmt(az_s[k])},"
                     f"{'ok' if ok[k] else 'no point'}")
    write_atomic(out / "vent_tilt.csv", "\n".join(lines) + "\n")
    if not failed and ok.sum() < 0.5 * tb.n_sets:
        notes = notes + [f"only {int(ok.sum())} of {tb.n_sets} frame sets gave a point: if the scores are low "
                         f"(median {', '.join(f'{n} {np.nanmedian(score[:, c]):.2f}' for c, n in enumerate(names) if np.isfinite(score[:, c]).any())}), "
                         "the template size may be wrong (--vent-radius-px, or --vent-diameter with --range), or "
                         "the start frame set poorly chosen (--start, --hint)"]
    counts = tri.rejection_counts()
    summary = {
        "target": "vent", "status": "failed" if failed else "done", "take": str(take.root),
        "files": {"track": str(out / "vent.csv"), "track_2d": str(out / "vent_2d.csv"),
                  "tilt": str(out / "vent_tilt.csv")},
        "frame_sets": int(tb.n_sets), "start_frame": start_k, "frames_ok": int(ok.sum()),
        "frames_rejected_fraction": float(1 - ok.sum() / max(tb.n_sets, 1)),
        "views_rejected_fraction": _view_rejection(tri, reason),
        "counts": counts, "template_radius_px": {k: float(v) for k, v in radius_used.items()},
        "vent_polarity": {1.0: "bright", -1.0: "dark"}.get(float(polarity)),   # the hole against the fabric
        "median_score": {n: float(np.nanmedian(score[:, c])) if np.isfinite(score[:, c]).any() else None
                         for c, n in enumerate(names)},
        "median_reproj_px": float(np.nanmedian(tri.reproj_px)) if ok.any() else None,
        "rig": rig_file, "flat_field": flat_field, "tilt_pivot": pivot_xyz.tolist(),
        "tilt_pivot_source": pivot["source"], "confluence": pivot.get("confluence"),
        "config": asdict(config), "notes": notes, "seconds": time.time() - t_start,
    }
    write_atomic(out / "vent_summary.json", json.dumps(summary, indent=1, default=str))
    return summary


CONFLUENCE_MAX_RANGE_FRACTION = 0.8   # the confluence hangs between the rig and the canopy


def _given_pivot(config: TrackConfig, origin: np.ndarray) -> dict:
    if config.pivot is not None:
        return {"xyz": np.asarray(config.pivot, float), "source": "given (--pivot)"}
    return {"xyz": origin, "source": "the rig origin"}


def _tilt_pivot(take, rig: Rig, frames: "_Frames", config: TrackConfig, notes: list, vent_xyz: np.ndarray) -> dict:
    """The point the tilt is measured about: --pivot, else the suspension lines' confluence found
    in the footage (core/tracking/confluence.py), else the rig origin (with the reason noted).
    A found point must lie between the rig and the canopy: clearly nearer than the tracked vent
    (vent_xyz, its triangulated points; the gore seams meet at the vent, and where the lines are
    faint the vent could win the vote)."""
    from .confluence import estimate_confluence, sampled_frame_sets

    _, origin = rig.rig_frame()
    if config.pivot is not None or not config.confluence:
        return _given_pivot(config, origin)

    def fallback(why: str, est=None) -> dict:
        notes.append(f"the suspension lines' confluence was not found ({why}): the tilt is about the rig origin; "
                     "give --pivot X,Y,Z (the line confluence, world frame)")
        return {"xyz": origin, "source": "the rig origin (no confluence found)",
                "confluence": None if est is None else est.as_dict()}

    tb = take.time_base
    seen = np.sum(tb.frame_index >= 0, axis=0)
    usable = [k for k in range(tb.n_sets) if seen[k] == len(take.camera_names)] or \
        [k for k in range(tb.n_sets) if seen[k] >= 2]
    if not usable:
        return fallback("no frame set has two cameras' frames")
    try:
        est = estimate_confluence(rig, ((k, frames.read(k)[0]) for k in sampled_frame_sets(usable)))
    except Exception as exc:      # a pivot is not worth the finished track: fall back, and say why
        return fallback(f"{type(exc).__name__}: {exc}")
    if est.xyz is None:
        return fallback("; ".join(f"frame set {k}: {why}" for k, why in list(est.reasons.items())[:3])
                        or "no frame set gave a point", est)
    if len(vent_xyz):
        vent_range = float(np.median(np.linalg.norm(vent_xyz - origin, axis=1)))
        found_range = float(np.linalg.norm(est.xyz - origin))
        if found_range > CONFLUENCE_MAX_RANGE_FRACTION * vent_range:
            return fallback(f"the lines meet {found_range:.1f} m away, not clearly nearer than the vent "
                            f"({vent_range:.1f} m): the gore seams' point, not the lines'", est)
    return {"xyz": est.xyz, "source": f"the suspension lines' confluence, found in {len(est.frame_sets)} frame sets",
            "confluence": est.as_dict()}


def _view_rejection(tri, reason) -> dict:
    """Per camera: the fraction of frame sets with a frame whose vent view was not used."""
    out = {}
    for c, name in enumerate(tri.camera_names):
        had = np.array([not (str(r).startswith(("dropped", "not recording", "out of sync"))) for r in reason[:, c]])
        out[name] = float(1 - tri.used[had, c].sum() / max(had.sum(), 1))
    return out
