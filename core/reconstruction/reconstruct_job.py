"""The take-level reconstruction job: pose correction over the flight, then both clouds of
every frame set, written per frame under TAKE/analysis/clouds/ (see cloud_store).

    run_reconstruction(take, frames=None, workers=None, scheduler=None, config=None, progress=None)

Stages (paper 001, Sec. IV.C):
1. Pose correction, once per take (TAKE/analysis/pose_correction/): triplets of a sample of
   complete frame sets spread over the requested range, matched with an epipolar gate wide
   enough for the in-flight drift (`pose_search_deg`; coarse to fine by default,
   `pose_coarse_to_fine`, core.reconstruction.pose_triplets), a random sample of up to
   `max_triplets` of them, and the rotations of cameras 2..N refined (core.reconstruction.pose_correction).
   The corrected rig is written beside its report and used by every frame; a later run reuses
   it unless asked to redo it or unless what it was computed from changed (the calibration,
   the matching options, masks, flat field, pose_frames, pose_search_deg, fit_weak,
   finest_octave, suppress_lines, coarse_to_fine, max_triplets, seed: the report's `inputs`;
   `computed_again_because` names the change). By default only triplets whose keypoints all
   come from SIFT's finest octave take part (`pose_finest_octave`), found after painting over
   thin dark lines (`pose_suppress_lines`): the coarser keypoints, and keypoints that suspension
   lines cross, bias the free fit of the weak combination (README, "Reconstruction (measured)").
   From those triplets the weak combination is fitted when its 1-sigma is below
   FIT_WEAK_MAX_STD_DEG and held at the calibration otherwise (`fit_weak` None); True fits it,
   False holds it whenever it is 5x less determined than the next (the rule before).
2. Per frame set: features, pairwise matches with the tight gate, triplets, triangulation,
   cleaning (core.reconstruction.frame_reconstruction). Each frame is a pure function of (take, frame set, options,
   rig file), so it runs in a process pool or on a Dask cluster; a finished frame is skipped by
   the next run, a failed one is recorded with its reason and retried by the next run.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..geometry.camera import Rig
from .cloud_store import failed_frames, finished_frames, frame_file, read_frame_clouds, write_failure, write_frame_clouds
from ..errors import InputError
from ..options import check_option_keys
from .pose_triplets import frame_triplets
from .frame_reconstruction import ReconstructOptions, reconstruct_frame_set
from ..footage.take import Take, load_take, require_take, write_atomic

POSE_REPORT = "report.json"            # under take.paths.pose, beside take.paths.pose_rig
# black-hat contrast of the suspension lines painted over for pose correction (8-bit scale): on the
# synthetic take it finds 96 % of the lines' pixels darker than 300 of 4095 DN, 3.5 % of the image
POSE_THIN_LINE_CONTRAST = 0.055
# pose-correction inputs added after reports were first stored, with the value they had before
INPUTS_ADDED_OFF = {"finest_octave": False, "suppress_lines": False, "coarse_to_fine": False}


@dataclass
class ReconstructConfig:
    options: ReconstructOptions = field(default_factory=ReconstructOptions)
    pose_correction: bool = True
    redo_pose: bool = False
    pose_frames: int = 200             # complete frame sets sampled for pose correction: the weak combination's
                                       # 1-sigma shrinks as 1/sqrt(sets) (0.017 deg at 40 sets of 1280x800)
    pose_search_deg: float = 1.0       # drift the wide epipolar gate allows
    fit_weak: bool | None = None       # the least determined combination of angles: True fitted, False
                                       # held, None fitted when precise enough (see the module's notes)
    pose_finest_octave: bool = True    # pose triplets only from keypoints of SIFT's finest octave
    pose_suppress_lines: bool = True   # pose features on frames whose thin dark lines are painted over
    pose_coarse_to_fine: bool = True   # pose matching: the wide gate for the largest keypoints only (core.reconstruction.pose_triplets)
    max_triplets: int = 100_000
    seed: int = 0
    flat_field: str = "auto"           # auto: when the take has gain maps; on; off
    masks: dict[str, str] = field(default_factory=dict)   # camera -> region-of-interest image
    redo: bool = False                 # recompute frames that are already finished
    frames: list | str | None = None   # the job catalogue's run: 'A:B[:STEP]', indices, or None for all
    workers: int | None = None
    scheduler: str | None = None

    @classmethod
    def from_dict(cls, d: dict | None) -> "ReconstructConfig":
        d = check_option_keys(cls, d, "reconstruction")
        return cls(**dict(d, options=ReconstructOptions.from_dict(d.get("options"))))

    def options_dict(self) -> dict:
        return self.options.as_dict()

    def pose_options_dict(self) -> dict:
        """The options the pose correction's features are found with."""
        d = self.options.as_dict()
        for name in ("track_ratio", "close_cycles", "resolve_inconsistent"):   # the clouds' track building only
            d["match"].pop(name, None)
        if self.pose_suppress_lines and not d["sift"].get("thin_line_contrast"):
            d["sift"]["thin_line_contrast"] = POSE_THIN_LINE_CONTRAST
        return d


Config = ReconstructConfig


def run(take: Take, config: ReconstructConfig | None = None, progress=None) -> dict:
    """The job catalogue's entry (core.jobs): pose correction, then the clouds of config.frames."""
    config = config or ReconstructConfig()
    return run_reconstruction(take, frames=config.frames, workers=config.workers, scheduler=config.scheduler,
                              config=config, progress=progress)


def parse_frames(spec: str | None, n_sets: int) -> list[int]:
    """'A:B[:STEP]' (B exclusive, either end may be empty) or 'K' -> frame-set indices."""
    if spec is None or spec == "":
        return list(range(n_sets))
    try:
        parts = [p.strip() for p in str(spec).split(":")]
        if len(parts) == 1:
            k = int(parts[0])
            sel = [k]
        elif len(parts) in (2, 3):
            a = int(parts[0]) if parts[0] else 0
            b = int(parts[1]) if parts[1] else n_sets
            step = int(parts[2]) if len(parts) == 3 and parts[2] else 1
            if step <= 0:
                raise ValueError
            sel = list(range(a, min(b, n_sets), step))
        else:
            raise ValueError
    except ValueError:
        raise InputError(f"frame range {spec!r} is not A:B[:STEP] or a single frame",
                         fix="e.g. --frames 0:500 or --frames 100:2000:10") from None
    bad = [k for k in sel if not 0 <= k < n_sets]
    if bad or not sel:
        raise InputError(f"frame range {spec!r} selects no frame sets of the take's 0..{n_sets - 1}",
                         fix="choose frames inside the take")
    return sel


# ---- per-process state (workers load the take once) -------------------------------------------
@functools.lru_cache(maxsize=4)
def _take(root: str) -> Take:
    return load_take(root)


@functools.lru_cache(maxsize=4)
def _rig(path: str, names: tuple[str, ...]) -> Rig:
    from ..geometry.rig_io import load_rig

    return load_rig(path, format="anipose").ordered(names, source=path)


@functools.lru_cache(maxsize=16)
def _mask(path: str) -> np.ndarray:
    import cv2

    m = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise InputError("region-of-interest mask is not a readable image", path=path,
                         fix="give a grey or black-and-white image of the camera's frame size (white = search)")
    return m


def use_flat_field(take: Take, mode: str) -> bool:
    if mode == "off":
        return False
    from ..footage.flat_field import flat_field_path

    have = all(flat_field_path(take, n).is_file() for n in take.camera_names)
    if mode == "on" and not have:
        raise InputError("flat-field correction was asked for but the take has no gain maps", path=take.file,
                         fix="run `bin/chutescope flatfield TAKE` first")
    return have


def read_set_images(take: Take, k: int, flat_field: bool) -> tuple[dict, dict, dict]:
    """Images of frame set k that could be read, their full scales, per camera why one is missing."""
    images, missing = take.read_frame_set(k, flat_field=flat_field)
    full = {n: take.sources[n].full_scale for n in images}
    return images, full, missing


def _masks(config_masks: dict) -> dict | None:
    return {n: _mask(p) for n, p in config_masks.items()} or None


def pose_task(root: str, options: dict, gate_px_per_camera: list[float], flat_field: bool, masks: dict,
              coarse_to_fine: bool, k: int) -> dict:
    take = _take(root)
    images, full, missing = read_set_images(take, k, flat_field)
    if missing:
        raise InputError(f"frame set is incomplete ({', '.join(f'{n}: {m}' for n, m in missing.items())})", frame=k)
    rig = take.rig
    gate = float(max(gate_px_per_camera))
    xn, finest, stats = frame_triplets(images, full, rig, ReconstructOptions.from_dict(options), gate, _masks(masks),
                                       coarse_to_fine=coarse_to_fine)
    return {"frame": k, "xn": xn, "finest": finest, "stats": stats}


def frame_task(root: str, options: dict, rig_file: str | None, flat_field: bool, masks: dict, stamp: str,
               k: int) -> dict:
    take = _take(root)
    rig = _rig(rig_file, tuple(take.camera_names)) if rig_file else take.rig
    images, full, missing = read_set_images(take, k, flat_field)
    if len(images) < 2:
        raise InputError(f"only {len(images)} camera(s) have this frame set "
                         f"({', '.join(f'{n}: {m}' for n, m in missing.items())}); two or more are needed", frame=k)
    result = reconstruct_frame_set(images, full, rig, ReconstructOptions.from_dict(options), _masks(masks))
    fs = take.time_base.frame_set(k)
    result.frame = k
    result.meta.update({"time_s": fs.time_s, "camera_frames": fs.frames, "cameras_not_used": missing,
                        "flat_field": flat_field, "rig": rig_file or str(take.calibration), "stamp": stamp})
    write_frame_clouds(take.paths.clouds, result)
    return {"frame": k, "pairwise": len(result.clouds["pairwise"]), "triplet": len(result.clouds["triplet"]),
            "n_matches": result.meta["n_matches"], "timing_s": result.meta["timing_s"]}


def _stamp(options: dict, rig_file: str | None, flat_field: bool, masks: dict) -> str:
    text = json.dumps({"options": options, "rig": Path(rig_file).read_text() if rig_file else None,
                       "flat_field": flat_field, "masks": masks}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _pose_inputs(take: Take, config: ReconstructConfig, options: dict, flat_field: bool) -> dict:
    """What the pose correction is a function of, besides the frame range (the correction is
    one per take: a later run over other frames reuses it). A stored report whose inputs
    differ is computed again. `options`: config.pose_options_dict(), those its features use."""
    digest = lambda data: hashlib.sha256(data).hexdigest()[:16]
    return {"calibration_sha": digest(Path(take.calibration).read_bytes()),
            "options_sha": digest(json.dumps(options, sort_keys=True, default=str).encode()),
            "masks": {n: str(p) for n, p in sorted(config.masks.items())},
            "pose_frames": int(config.pose_frames), "pose_search_deg": float(config.pose_search_deg),
            "fit_weak": config.fit_weak, "finest_octave": bool(config.pose_finest_octave),
            "suppress_lines": bool(config.pose_suppress_lines),
            "coarse_to_fine": bool(config.pose_coarse_to_fine),
            "max_triplets": int(config.max_triplets), "seed": int(config.seed),
            "flat_field": bool(flat_field)}


def _pose_stage(take: Take, frames: list[int], config: ReconstructConfig, flat_field: bool, workers, scheduler,
                progress) -> tuple[str | None, dict]:
    """Corrected rig file (or None) and the report."""
    from ..runtime.frame_runner import run_frames
    from .pose_correction import FIT_WEAK_MAX_STD_DEG, HOLD_WEAK_RATIO, correct_poses
    from ..geometry.rig_io import save_rig

    out = take.paths.pose
    rig_path, report_path = take.paths.pose_rig, out / POSE_REPORT
    if not config.pose_correction:
        return None, {"status": "off"}
    options = config.pose_options_dict()
    inputs = _pose_inputs(take, config, options, flat_field)
    changed = []
    if rig_path.is_file() and report_path.is_file() and not config.redo_pose:
        try:
            report = json.loads(report_path.read_text())
        except (OSError, ValueError):
            report = {}
        # a report from before the inputs were stored says nothing of them: computed again
        earlier = report.get("inputs") if isinstance(report.get("inputs"), dict) else {}
        if earlier:
            earlier = {**INPUTS_ADDED_OFF, **earlier}
        changed = sorted(k for k in inputs if earlier.get(k) != inputs[k])
        if not changed:
            return str(rig_path), dict(report, status="reused")
    if len(take.rig) < 3:
        return None, {"status": "skipped", "reason": "pose correction needs three or more cameras"}
    tb = take.time_base
    complete = [k for k in frames if bool(np.all(tb.frame_index[:, k] >= 0))]
    if not complete:
        return None, {"status": "skipped", "reason": "no complete frame set in the requested frames"}
    n = min(config.pose_frames, len(complete))
    pick = [complete[int(i)] for i in np.unique(np.linspace(0, len(complete) - 1, n).round().astype(int))]
    gates = [math.tan(math.radians(config.pose_search_deg)) * max(c.fx, c.fy) + config.options.match.gate_px
             for c in take.rig]
    task = functools.partial(pose_task, str(take.root), options, gates, flat_field, config.masks,
                             config.pose_coarse_to_fine)
    summary = run_frames(task, pick, workers=workers, scheduler=scheduler, progress=progress,
                         label="pose-correction frames")
    V = len(take.rig)
    done = [res for _, res in sorted(summary.results.items())]
    xn = np.concatenate([res["xn"] for res in done]) if done else np.zeros((0, V, 2))
    finest = np.concatenate([res["finest"] for res in done]) if done else np.zeros(0, bool)
    owners = np.concatenate([np.full(len(res["xn"]), res["frame"]) for res in done]) if done else None
    hold_ratio = None if config.fit_weak else HOLD_WEAK_RATIO
    solve = lambda use, fit_below, hold=hold_ratio: correct_poses(
        xn[use], take.rig, frames=None if owners is None else owners[use], max_triplets=config.max_triplets,
        seed=config.seed, hold_weak_ratio=hold, fit_weak_max_std_deg=fit_below)
    pc, notes, triplets_from = None, [], "all octaves"
    # (where the finest octave's triplets cannot fit the weak combination, it is held whatever
    # every octave's make of it, hold_ratio 1: their free fit of it is biased)
    if config.pose_finest_octave:
        # the free fit of the weak combination is trusted only from finest-octave triplets (the
        # module's notes); from every octave it is biased by 10 sigma or more
        try:
            pc = solve(finest, FIT_WEAK_MAX_STD_DEG if config.fit_weak is None else None)
            triplets_from = "finest octave"
        except InputError:
            notes.append(f"the finest octave gave too few triplets ({int(finest.sum())}): every octave's are used")
            hold_ratio = 1.0 if config.fit_weak is None else hold_ratio
        if pc is not None and config.fit_weak is None and pc.weakest.get("held_at_calibration"):
            # they do not pin the weak combination down: held, the rest is better determined by all
            notes.append(f"the finest octave's {int(finest.sum())} triplets determine the least determined "
                         f"combination only to {pc.weakest['std_deg']:.3f} deg (fitted below "
                         f"{FIT_WEAK_MAX_STD_DEG} deg): it is held, and every octave's {len(xn)} triplets are used")
            pc, triplets_from = None, "all octaves"
            hold_ratio = 1.0
    try:
        pc = pc or solve(np.ones(len(xn), bool), None, hold_ratio)
    except InputError as e:
        return None, {"status": "failed", "reason": str(e), "frames_failed": summary.failed}
    report = dict(pc.report(), frames=pick, frames_failed=[list(f) for f in summary.failed],
                  pose_search_deg=config.pose_search_deg, fit_weak=config.fit_weak,
                  weak_rule={True: "fit", False: "hold"}.get(config.fit_weak, "auto"),
                  fit_weak_max_std_deg=FIT_WEAK_MAX_STD_DEG, triplets_from=triplets_from,
                  finest_octave=config.pose_finest_octave, suppress_lines=config.pose_suppress_lines,
                  coarse_to_fine=config.pose_coarse_to_fine,
                  coarse_corrected_sets=sum(bool(res["stats"].get("coarse", {}).get("used")) for res in done),
                  thin_line_contrast=options["sift"].get("thin_line_contrast", 0.0),
                  triplets_all_octaves=len(xn), triplets_finest_octave=int(finest.sum()), flat_field=flat_field,
                  calibration=str(take.calibration), inputs=inputs)
    report["notes"] = notes + report["notes"]
    if changed:
        report["computed_again_because"] = changed
    out.mkdir(parents=True, exist_ok=True)
    save_rig(pc.rig, rig_path, format="anipose")
    write_atomic(report_path, json.dumps(report, indent=1))
    return str(rig_path), dict(report, status="computed")


def run_reconstruction(take, *, frames=None, workers=None, scheduler=None, config: ReconstructConfig | None = None,
                       progress=None) -> dict:
    """Reconstruct the take's frame sets (`frames`: 'A:B[:STEP]', a list of indices or None
    for all). Returns a summary; per-frame results are in take.paths.clouds."""
    from ..runtime.frame_runner import run_frames

    require_take(take, "run_reconstruction")
    config = config or ReconstructConfig()
    for cache in (_take, _rig, _mask):   # inline runs (workers=1) must see files as they are now
        cache.cache_clear()
    t_start = time.time()
    n_sets = take.time_base.n_sets
    sel = parse_frames(frames, n_sets) if frames is None or isinstance(frames, str) else \
        parse_frames(None, n_sets) if len(frames) == 0 else [int(k) for k in frames]
    bad = [k for k in sel if not 0 <= k < n_sets]
    if bad:
        raise InputError(f"frame sets {bad[:5]} are outside the take's 0..{n_sets - 1}", path=take.file)
    flat_field = use_flat_field(take, config.flat_field)
    for name, path in config.masks.items():
        take.camera(name)
        m = _mask(str(path))
        if (m.shape[1], m.shape[0]) != take.rig[name].size:
            raise InputError(f"mask is {m.shape[1]}x{m.shape[0]} but the camera's frames are "
                             f"{take.rig[name].width}x{take.rig[name].height}", path=path, camera=name,
                             fix="give a mask of the frame's size")
    rig_file, pose_report = _pose_stage(take, sel, config, flat_field, workers, scheduler, progress)
    options = config.options_dict()
    masks = {n: str(p) for n, p in config.masks.items()}
    stamp = _stamp(options, rig_file, flat_field, masks)
    out = take.paths.clouds
    out.mkdir(parents=True, exist_ok=True)

    def is_done(k: int) -> bool:
        if config.redo or not frame_file(out, k).is_file():
            return False
        try:
            return read_frame_clouds(frame_file(out, k)).meta.get("stamp") == stamp
        except InputError:
            return False

    def on_failure(k: int, reason: str) -> None:
        write_failure(out, k, reason, stamp=stamp)

    task = functools.partial(frame_task, str(take.root), options, rig_file, flat_field, masks, stamp)
    summary = run_frames(task, sel, is_done=is_done, workers=workers, scheduler=scheduler, progress=progress,
                         on_failure=on_failure, label="frame sets")
    result = {
        "take": str(take.root), "clouds_dir": str(out), "frames_requested": len(sel),
        "frames_done": summary.done, "frames_skipped": summary.skipped,
        "frames_failed": [[int(k), str(r)] for k, r in summary.failed],
        "seconds": time.time() - t_start, "rate_frames_per_s": summary.rate,
        "pose_correction": pose_report, "rig": rig_file or str(take.calibration), "flat_field": flat_field,
        "stamp": stamp, "config": {"options": options, **{k: v for k, v in asdict(config).items() if k not in ("options", "frames", "workers", "scheduler")}},
        "finished_frames_on_disk": len(finished_frames(out)), "failed_frames_on_disk": len(failed_frames(out)),
    }
    write_atomic(take.paths.reconstruct_run, json.dumps(result, indent=1, default=str))
    return result
