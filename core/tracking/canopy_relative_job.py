"""The take-level job of the payload's upward camera (paper 000, Sec. II): the canopy's
position relative to the payload and its twist, per frame set, by colour segmentation.

    run_canopy_relative(take, *, camera=None, trailing_distance_m=None, progress=None) -> summary

The camera is the take's [payload_camera] (or `camera`); the trailing distance (camera to
the canopy's panel plane, metres) the argument's, else the take's. Every frame set k reads
the camera's recorded frame through the time base; each frame is measured on its own
(core.tracking.canopy_colour.measure_frame), then the take-level check flags the frames whose panels
depart from their neighbours' (flag_inconsistent).

Files, under TAKE/analysis/tracks/:
  canopy_relative.csv          frame,time_s,u_px,v_px,dx_m,dy_m,twist_deg,status
                               (frame = frame set; empty cells where not measured)
  canopy_relative_summary.json counts by status, why each flagged frame set was flagged
                               (the first MAX_LISTED) and, where the take has a synthetic
                               truth (kind payload_camera), twist and centre errors over the
                               ok frames and how many of the truth's glare / occluded
                               frames were flagged.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import time
import tomllib
from collections import Counter, deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .canopy_colour import (DEFAULT_PANELS, OK, CanopyMeasurement, check_panels, flag_inconsistent,
                            manual_measurement, measure_frame, undistortion_maps, wrap_deg)
from .hints import GUIDED, MANUAL, read_hints_csv
from ..errors import ChuteScopeError, InputError
from ..options import JobOptions
from ..footage.take import Take, require_take, write_atomic

COLUMNS = ["frame", "time_s", "u_px", "v_px", "dx_m", "dy_m", "twist_deg", "status"]
TRACK_FILE = "canopy_relative.csv"
SUMMARY_FILE = "canopy_relative_summary.json"
TRUTH_KIND = "payload_camera"
MAX_LISTED = 200      # flagged frame sets listed with their reasons in the summary (the track has every status)


def _camera_and_distance(take: Take, camera: str | None, trailing_distance_m: float | None) -> tuple[str, float]:
    pc = take.payload_camera
    name = camera or (pc.camera if pc else None)
    if name is None:
        raise InputError("the take names no payload camera (no [payload_camera] table in take.toml)", path=take.file,
                         fix='add [payload_camera] with camera = "<the upward camera>" and trailing_distance_m, '
                             "or name the camera")
    take.camera(name)
    dist = trailing_distance_m if trailing_distance_m is not None else (pc.trailing_distance_m if pc else None)
    if dist is None:
        raise InputError("the trailing distance (payload camera to the canopy's panels, metres) is not known",
                         path=take.file, camera=name,
                         fix="pass it (--trailing-distance M) or set [payload_camera] trailing_distance_m in take.toml")
    if isinstance(dist, bool) or not isinstance(dist, (int, float)) or not math.isfinite(dist) or not dist > 0:
        raise InputError(f"the trailing distance must be a positive number of metres, got {dist!r}", camera=name,
                         fix="give the distance from the camera to the canopy's panel plane in metres")
    return name, float(dist)


def run_canopy_relative(take, *, camera: str | None = None, trailing_distance_m: float | None = None,
                        panels=DEFAULT_PANELS, hints: str | None = None, progress=None) -> dict:
    """Measure every frame set of the take's upward camera and write the track and summary;
    returns the summary. `panels`: the two panel colours (names or hues), the first the one
    the twist points to. progress(done, total, frame=frame_set, failed=...) after each frame set."""
    require_take(take, "run_canopy_relative")
    t_start = time.time()
    panels = check_panels(panels)
    name, D = _camera_and_distance(take, camera, trailing_distance_m)
    marks = [] if not hints else read_hints_csv(take.root / hints, cameras=[name], targets=panels,
                                                n_frames=take.time_base.n_sets)
    cam = take.rig[name]
    src = take.sources[name]
    if src.size != cam.size:
        raise InputError(f"frames are {src.width}x{src.height} but the calibration says {cam.width}x{cam.height}",
                         path=src.path, camera=name, fix="use the calibration made for this footage")
    tb = take.time_base
    n = tb.n_sets
    row = tb.camera_row(name)
    maps = undistortion_maps(cam)

    def measure(index: int, frame) -> CanopyMeasurement:
        try:
            return measure_frame(frame, maps, D, full_scale=src.full_scale, panels=panels)
        except InputError as e:   # e.g. grayscale footage: say which file
            raise InputError(e.what, path=src.describe(index), camera=name, frame=index, fix=e.fix) from e

    def read(k: int):
        """The recorded frame of set k, or the measurement that says why there is none."""
        index = int(tb.frame_index[row, k])
        if index < 0:
            return None, CanopyMeasurement(str(tb.status[row, k]).lower().replace("_", " "))
        try:
            return take.read_frame(name, index), None
        except ChuteScopeError as e:
            return None, CanopyMeasurement(f"unreadable: {e.what}")
        except Exception as e:  # a decoder failing on one corrupt frame: the others still count
            return None, CanopyMeasurement(f"unreadable: {type(e).__name__}: {e}")

    # frames are read here, in order (frame sources are not shared across threads), and
    # measured in a pool, a bounded number ahead
    workers = max(1, min(8, os.cpu_count() or 1))
    results: list[CanopyMeasurement | None] = [None] * n
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending: deque = deque()     # (k, future, or the measurement saying why there is no frame)

        def finish(done: int) -> None:
            k, fut, why = pending.popleft()
            results[k] = why if fut is None else fut.result()
            if progress is not None:
                progress(done, n, frame=k, failed=results[k].status != OK)

        done = 0
        for k in range(n):
            frame, why = read(k)
            pending.append((k, None if frame is None else pool.submit(measure, int(tb.frame_index[row, k]), frame),
                            why))
            while len(pending) > 2 * workers:
                done += 1
                finish(done)
        while pending:
            done += 1
            finish(done)
    results = flag_inconsistent(results)
    by_frame: dict[int, dict] = {}
    for h in marks:
        by_frame.setdefault(h.frame, {})[h.target] = h
    for k, marked in sorted(by_frame.items()):
        if all(p in marked and marked[p].locked for p in panels):      # the person measured it
            results[k] = manual_measurement(marked[panels[0]].uv, marked[panels[1]].uv, maps, D, MANUAL)
        elif not results[k].ok:
            frame, _ = read(k)
            if frame is not None:
                again = measure_frame(frame, maps, D, full_scale=src.full_scale, panels=panels,
                                      near={p: h.uv for p, h in marked.items()})
                if again.ok:
                    results[k] = replace(again, status=GUIDED)
    summary = _write(take, name, D, tb, results, t_start, panels)
    if summary["frames_measured"] == 0:   # nothing measured: fail, and show what the search saw
        k, frame = None, None
        for k in range(n // 2, n):          # the first readable frame from the middle on, read once
            frame = read(k)[0]
            if frame is not None:
                break
        if frame is not None:
            picture = write_panel_diagnostics(take.paths.tracks / "canopy_relative_diagnostics", frame,
                                              src.full_scale, panels, k)
            summary["diagnostics"] = [str(picture)]
            summary["notes"].append(f"no frame set was measured: the {panels[0]} and {panels[1]} panel search at "
                                    f"frame set {k} is drawn in {picture}")
        summary["status"] = "failed"
        write_atomic(take.paths.tracks / SUMMARY_FILE, json.dumps(summary, indent=1, default=str))
    return summary


def write_panel_diagnostics(folder: Path, frame, full_scale, panels, frame_set: int) -> Path:
    """The frame and, beside it, each panel colour's search image (the chroma along its hue
    less across it, stretched) with the body the threshold isolated outlined."""
    import cv2

    from .canopy_colour import hue_components, isolate_body, panel_hue_deg, rgb_from_frame, selective_grayscale, \
        threshold, contrast_stretch

    folder.mkdir(parents=True, exist_ok=True)
    rgb = rgb_from_frame(frame, full_scale)
    tiles = [np.clip(rgb[..., ::-1] * 255, 0, 255).astype(np.uint8)]
    for colour in panels:
        st = contrast_stretch(selective_grayscale(*hue_components(rgb, panel_hue_deg(colour))))
        tile = cv2.cvtColor((st.image * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
        body = isolate_body(threshold(st.image))
        if body is not None:
            contours, _ = cv2.findContours(body.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(tile, contours, -1, (0, 200, 255), 1)
        cv2.putText(tile, f"{colour}: peak {st.high:.2f}, contrast {st.contrast:.2f}", (4, 14),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 200, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    path = folder / f"frame_{frame_set:06d}.png"
    cv2.imwrite(str(path), np.hstack(tiles))
    return path


def _fmt(v, digits: int) -> str:
    return "" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _write(take: Take, name: str, D: float, tb, results: list[CanopyMeasurement], t_start: float,
           panels=DEFAULT_PANELS) -> dict:
    out = take.paths.tracks
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for k, m in enumerate(results):
        w.writerow([k, f"{tb.times_s[k]:.9f}", _fmt(m.u_px, 4), _fmt(m.v_px, 4), _fmt(m.dx_m, 6),
                    _fmt(m.dy_m, 6), _fmt(m.twist_deg, 4), m.status])
    write_atomic(out / TRACK_FILE, buf.getvalue())
    counts = Counter(m.status for m in results)
    flagged = [(k, m) for k, m in enumerate(results) if not m.measured]
    n_ok = counts.get(OK, 0)
    notes = []
    if n_ok < 0.5 * len(results):
        notes.append(f"only {n_ok} of {len(results)} frame sets were measured: check that the canopy's {panels[0]} and "
                     f"{panels[1]} panels are in view (other colours: --panels), and the statuses in the track")
    seconds = time.time() - t_start
    summary = {
        "target": "canopy-relative", "status": "done", "take": str(take.root), "camera": name,
        "trailing_distance_m": D,
        "files": {"track": str(out / TRACK_FILE), "summary": str(out / SUMMARY_FILE)},
        "frame_sets": len(results), "frames_ok": n_ok, "counts": dict(sorted(counts.items())),
        "frames_measured": sum(m.measured for m in results),
        "frames_rejoined": [k for k, m in enumerate(results)
                            if m.ok and any(p is not None and p.rejoined for p in (m.red, m.green))],
        "flagged": {str(k): f"{m.status}: {m.detail}" if m.detail else m.status for k, m in flagged[:MAX_LISTED]},
        "flagged_not_listed": max(len(flagged) - MAX_LISTED, 0),
        "panels": list(panels),
        "twist_convention": f"degrees in (-180, 180]: 0 with the {panels[0]} panel along camera +x from the "
                            f"{panels[1]} one, positive toward camera +y",
        "notes": notes, "seconds": seconds, "seconds_per_frame": seconds / max(len(results), 1),
    }
    truth = compare_with_truth(take, name, tb, results)
    if truth is not None:
        summary["truth"] = truth
    write_atomic(out / SUMMARY_FILE, json.dumps(summary, indent=1, default=str))
    return summary


def _stats(values: list[float]) -> dict:
    if not values:
        return {}
    a = np.abs(np.asarray(values, float))
    return {"rms": float(np.sqrt(np.mean(a ** 2))), "max": float(a.max()), "n": int(a.size)}


def compare_with_truth(take: Take, name: str, tb, results: list[CanopyMeasurement]) -> dict | None:
    """Errors against the take's synthetic truth (kind payload_camera), None without one."""
    if take.ground_truth is None or not Path(take.ground_truth).is_file():
        return None
    doc = tomllib.loads(Path(take.ground_truth).read_text())
    if doc.get("kind") != TRUTH_KIND:
        return None
    path = Path(take.ground_truth).parent / doc["files"]["canopy_relative"]["path"]
    with open(path, newline="") as fh:
        truth = {int(r["frame"]): r for r in csv.DictReader(fh)}
    row = tb.camera_row(name)
    twist, centre, disp = [], [], []
    flags = {"glare": [0, 0], "occluded": [0, 0]}   # truth frames, of them flagged
    clean = [0, 0]                                   # truth clean frames, of them flagged
    for k, m in enumerate(results):
        t = truth.get(int(tb.frame_index[row, k]))
        if t is None:
            continue
        marked = [f for f in flags if t[f] == "1"]
        for f in marked:
            flags[f][0] += 1
            flags[f][1] += not m.ok
        if not marked:
            clean[0] += 1
            clean[1] += not m.ok
        if m.ok:
            twist.append(wrap_deg(m.twist_deg - float(t["twist_deg"])))
            centre.append(math.hypot(m.u_px - float(t["u_px"]), m.v_px - float(t["v_px"])))
            disp.append(math.hypot(m.dx_m - float(t["dx_m"]), m.dy_m - float(t["dy_m"])))
    return {"truth": str(path), "twist_error_deg": _stats(twist), "centre_error_px": _stats(centre),
            "displacement_error_m": _stats(disp),
            "glare_frames": flags["glare"][0], "glare_flagged": flags["glare"][1],
            "occluded_frames": flags["occluded"][0], "occluded_flagged": flags["occluded"][1],
            "clean_frames": clean[0], "clean_flagged": clean[1]}


@dataclass
class Config(JobOptions):
    """The job catalogue's options (core.jobs): None takes the take's [payload_camera] values."""
    what = "canopy-relative"
    camera: str | None = None
    trailing_distance_m: float | None = None
    panels: tuple = DEFAULT_PANELS      # the two panel colours (names or hues in degrees)
    hints: str | None = None            # CSV of hand markers on the panels (core.tracking.hints)


def run(take: Take, config: Config | None = None, progress=None) -> dict:
    config = config or Config()
    return run_canopy_relative(take, camera=config.camera, trailing_distance_m=config.trailing_distance_m,
                               panels=config.panels, hints=config.hints, progress=progress)


@dataclass
class PlotsConfig(JobOptions):
    """The canopy-relative plots take no options."""
    what = "canopy-relative plot"


def run_plots(take: Take, config: PlotsConfig | None = None, progress=None) -> dict:
    """The canopy-relative track's plots under the products folder (the payload camera's products)."""
    from ..products.plots.system_plots import plot_canopy_relative

    track = take.paths.tracks / "canopy_relative.csv"
    if not track.is_file():
        raise InputError("no canopy-relative track", path=track,
                         fix="run `bin/chutescope track TAKE --target canopy-relative` first")
    return {"plots": [str(p) for p in plot_canopy_relative(track, take.paths.products)]}
