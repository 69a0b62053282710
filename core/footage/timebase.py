"""The take's time base: per-camera frame times, resequencing, synchronized frame sets.

Each camera's recorded frames get a time: from its timestamp file (e.g. GPS stamps), or
index / fps when it has none, plus a constant per-camera offset. Resequencing places every
recorded frame in its slot on the camera's own frame grid, which reveals dropped frames
(slots with no recorded frame). A synchronized frame set k is, per camera, the recorded frame
nearest the common time T_k = t0 + k / fps; a camera whose nearest frame is not within half a
period of the others' is marked missing for that set, never replaced by a neighbour.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError

OK = "ok"
DROPPED = "dropped"          # inside the camera's recording, but no frame near this time
NOT_RECORDING = "not_recording"  # before the camera's first or after its last frame
OUT_OF_SYNC = "out_of_sync"  # has a frame near T_k, but not within half a period of the others'


def read_timestamps(path: str | Path, camera: str | None = None) -> np.ndarray:
    """Read a `frame,time_s` CSV (frame = 0-based recorded index). Returns times in index order."""
    path = Path(path)
    if not path.is_file():
        raise InputError("timestamp file does not exist", path=path, camera=camera,
                         fix="check the --timestamps path or remove it to use index / fps")
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"timestamp file cannot be read: {exc}", path=path, camera=camera) from exc
    rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
    header = [c.strip() for c in rows[0]] if rows else []
    if header[:3] == ["sync_index", "cam_id", "frame_time"]:
        rows = [["frame", "time_s"]] + _caliscope_rows(rows, path, camera)
    elif header[:2] != ["frame", "time_s"]:
        raise InputError("first line must be the header 'frame,time_s' (or Caliscope's "
                         "'sync_index,cam_id,frame_time')", path=path, camera=camera,
                         fix="write one row per recorded frame: 0-based frame index, time in seconds")
    frames, times = [], []
    for line_no, row in enumerate(rows[1:], start=2):
        try:
            frames.append(int(row[0]))
            times.append(float(row[1]))
        except (ValueError, IndexError):
            raise InputError(f"line {line_no} is not 'frame,time_s': {','.join(row)!r}", path=path,
                             camera=camera, fix="every row needs an integer frame and a time in seconds")
    frames_a = np.array(frames)
    times_a = np.array(times, dtype=float)
    if len(frames_a) == 0:
        raise InputError("timestamp file lists no frames", path=path, camera=camera)
    if not np.array_equal(frames_a, np.arange(len(frames_a))):
        bad = int(np.nonzero(frames_a != np.arange(len(frames_a)))[0][0])
        raise InputError(f"line {bad + 2}: frame {frames_a[bad]} where {bad} was expected; frames must be "
                         "0, 1, 2, ... in recording order", path=path, camera=camera, frame=int(frames_a[bad]),
                         fix="list every recorded frame once, in order")
    if not np.all(np.isfinite(times_a)):
        bad = int(np.nonzero(~np.isfinite(times_a))[0][0])
        raise InputError("time is not a finite number", path=path, camera=camera, frame=bad)
    steps = np.diff(times_a)
    if np.any(steps <= 0):
        bad = int(np.nonzero(steps <= 0)[0][0]) + 1
        raise InputError(f"timestamps are not increasing: frame {bad} at {times_a[bad]:.9f} s follows "
                         f"{times_a[bad - 1]:.9f} s", path=path, camera=camera, frame=bad,
                         fix="timestamps must increase strictly; check for a clock reset or a merged file")
    return times_a


def _caliscope_rows(rows: list[list[str]], path: Path, camera: str | None) -> list[list[str]]:
    """Caliscope's one file for all cameras: this camera's rows (cam_id = the number that ends
    its name, e.g. cam_2), in file order, as frame,time_s rows."""
    digits = "".join(ch for ch in reversed(camera or "") if ch.isdigit())[::-1]
    if not camera or not digits or not (camera or "").endswith(digits):
        raise InputError("a Caliscope timestamp file lists all cameras by cam_id; the camera name must end in "
                         "its id (e.g. cam_0)", path=path, camera=camera,
                         fix="name the camera after its Caliscope port, e.g. --source cam_0=...")
    mine = [r for r in rows[1:] if len(r) > 2 and r[1].strip() == str(int(digits))]
    if not mine:
        raise InputError(f"no rows with cam_id {int(digits)}", path=path, camera=camera,
                         fix="check the camera's id in the file")
    return [[str(i), r[2]] for i, r in enumerate(mine)]


@dataclass
class CameraTiming:
    """One camera's frames on its own grid."""

    name: str
    times_s: np.ndarray          # per recorded frame, offset applied
    slots: np.ndarray            # per recorded frame: its slot on the camera's grid
    dropped_slots: np.ndarray    # slots with no recorded frame
    jitter_s: np.ndarray         # per recorded frame: time minus its slot's nominal time
    offset_s: float = 0.0
    has_timestamps: bool = False

    @property
    def n_recorded(self) -> int:
        return len(self.times_s)


def resequence(name: str, times_s: np.ndarray, period_s: float, source: str | None = None) -> CameraTiming:
    """Place each recorded frame in its slot of the camera's grid; gaps are dropped frames."""
    slots = np.rint((times_s - times_s[0]) / period_s).astype(np.int64)
    same = np.nonzero(np.diff(slots) == 0)[0]
    if same.size:
        i = int(same[0])
        raise InputError(f"frames {i} and {i + 1} ({times_s[i]:.9f} s, {times_s[i + 1]:.9f} s) fall in one "
                         f"frame slot of {period_s * 1e3:.6g} ms", path=source, camera=name, frame=i + 1,
                         fix="the take's fps is too low for these timestamps; give the recording rate with --fps")
    full = np.arange(slots[-1] + 1)
    dropped = np.setdiff1d(full, slots)
    # Fit the grid's phase over all frames so one late stamp does not shift the whole grid.
    phase = float(np.median(times_s - slots * period_s))
    jitter = times_s - (phase + slots * period_s)
    return CameraTiming(name=name, times_s=times_s, slots=slots, dropped_slots=dropped, jitter_s=jitter)


@dataclass
class FrameSet:
    index: int
    time_s: float
    frames: dict[str, int | None]
    residual_s: dict[str, float | None]
    status: dict[str, str]

    @property
    def complete(self) -> bool:
        return all(v is not None for v in self.frames.values())


@dataclass
class TimeBase:
    fps: float
    t0_s: float
    camera_names: list[str]
    timings: list[CameraTiming]
    frame_index: np.ndarray      # (n_cameras, n_sets) recorded frame index, -1 where missing
    residual_s: np.ndarray       # (n_cameras, n_sets) frame time minus T_k, NaN where missing
    status: np.ndarray           # (n_cameras, n_sets) OK / DROPPED / NOT_RECORDING / OUT_OF_SYNC
    fps_source: str = "given"
    notes: list[str] = field(default_factory=list)

    @property
    def period_s(self) -> float:
        return 1.0 / self.fps

    @property
    def n_sets(self) -> int:
        return self.frame_index.shape[1]

    @property
    def times_s(self) -> np.ndarray:
        return self.t0_s + np.arange(self.n_sets) / self.fps

    def frame_set(self, k: int) -> FrameSet:
        if not 0 <= k < self.n_sets:
            raise InputError(f"frame set {k} is outside 0..{self.n_sets - 1}", frame=k)
        frames, residual, status = {}, {}, {}
        for c, name in enumerate(self.camera_names):
            i = int(self.frame_index[c, k])
            frames[name] = i if i >= 0 else None
            residual[name] = float(self.residual_s[c, k]) if i >= 0 else None
            status[name] = str(self.status[c, k])
        return FrameSet(index=k, time_s=float(self.times_s[k]), frames=frames, residual_s=residual, status=status)

    def camera_row(self, name: str) -> int:
        return self.camera_names.index(name)

    def summary(self) -> dict:
        """Figures for reports and the panel: drops, sync residuals, completeness."""
        per_camera = []
        for c, timing in enumerate(self.timings):
            ok = self.status[c] == OK
            res = np.abs(self.residual_s[c][ok])
            per_camera.append({
                "name": timing.name,
                "recorded_frames": int(timing.n_recorded),
                "dropped_frames": int(timing.dropped_slots.size),
                "dropped_slots": [int(s) for s in timing.dropped_slots],
                "timestamps": bool(timing.has_timestamps),
                "offset_s": float(timing.offset_s),
                "max_jitter_s": float(np.abs(timing.jitter_s).max()) if timing.n_recorded else 0.0,
                "sets_ok": int(ok.sum()),
                "sets_missing": {s: int((self.status[c] == s).sum()) for s in (DROPPED, NOT_RECORDING, OUT_OF_SYNC)},
                "max_residual_s": float(res.max()) if res.size else None,
            })
        complete = int(np.all(self.status == OK, axis=0).sum())
        spread = []
        for k in range(self.n_sets):
            r = self.residual_s[:, k][self.status[:, k] == OK]
            if r.size > 1:
                spread.append(float(r.max() - r.min()))
        return {"fps": self.fps, "fps_source": self.fps_source, "t0_s": self.t0_s, "n_sets": self.n_sets,
                "complete_sets": complete, "max_spread_s": max(spread) if spread else 0.0,
                "cameras": per_camera, "notes": list(self.notes)}


def _choose_synchronized(residuals: np.ndarray, window: float) -> np.ndarray:
    """Largest subset of cameras whose frame times lie within `window` of each other
    (ties: the subset nearest the common time). residuals NaN = no candidate."""
    valid = np.nonzero(np.isfinite(residuals))[0]
    keep = np.zeros(residuals.shape, dtype=bool)
    if valid.size == 0:
        return keep
    order = valid[np.argsort(residuals[valid])]
    r = residuals[order]
    best, best_cost = (0, 0), np.inf
    j = 0
    for i in range(len(r)):
        while r[i] - r[j] > window + 1e-15:
            j += 1
        count = i - j + 1
        cost = np.abs(r[j:i + 1]).sum()
        if count > best[1] - best[0] + 1 or (count == best[1] - best[0] + 1 and cost < best_cost):
            best, best_cost = (j, i), cost
    keep[order[best[0]:best[1] + 1]] = True
    return keep


def build_time_base(camera_names: list[str], frame_counts: list[int], *, fps: float | None = None,
                    timestamps: dict[str, np.ndarray] | None = None, offsets_s: dict[str, float] | None = None,
                    source_fps: dict[str, float | None] | None = None,
                    timestamp_files: dict[str, str] | None = None) -> TimeBase:
    """Time base for cameras with `frame_counts` recorded frames each.

    fps: the common rate (the take's); if None it is estimated from the timestamps (median
    step of the first camera that has them) or taken from the videos' own rate."""
    timestamps = timestamps or {}
    offsets_s = offsets_s or {}
    source_fps = source_fps or {}
    timestamp_files = timestamp_files or {}
    notes = []
    fps_source = "given"
    if fps is None:
        for name in camera_names:
            if name in timestamps and len(timestamps[name]) > 1:
                fps = 1.0 / float(np.median(np.diff(timestamps[name])))
                fps_source = f"median timestamp step of {name}"
                break
    if fps is None:
        rates = [source_fps.get(n) for n in camera_names if source_fps.get(n)]
        if rates:
            fps = float(rates[0])
            fps_source = "video frame rate"
    if fps is None or not np.isfinite(fps) or fps <= 0:
        raise InputError("the frame rate is unknown: no timestamps, no video frame rate and no fps given",
                         fix="give the take's frame rate, e.g. --fps 1000")
    period = 1.0 / fps

    timings = []
    for name, count in zip(camera_names, frame_counts):
        offset = float(offsets_s.get(name, 0.0))
        if name in timestamps:
            t = np.asarray(timestamps[name], dtype=float)
            if len(t) != count:
                raise InputError(f"timestamp file lists {len(t)} frames but the source has {count}",
                                 path=timestamp_files.get(name), camera=name,
                                 fix="the timestamp file must have one row per recorded frame")
            timing = resequence(name, t + offset, period, timestamp_files.get(name))
            timing.has_timestamps = True
        else:
            own_fps = source_fps.get(name) or fps
            if abs(own_fps - fps) > 1e-6 * fps:
                notes.append(f"{name}: video rate {own_fps:g} fps differs from the take's {fps:g} fps; "
                             "frames are timed at the video rate")
            t = np.arange(count) / own_fps + offset
            timing = resequence(name, t, period)
        timing.offset_s = offset
        timings.append(timing)

    t0 = min(float(tm.times_s[0]) for tm in timings)
    t_end = max(float(tm.times_s[-1]) for tm in timings)
    # Grid phase: the median start phase of the cameras, so frame-locked cameras sit near zero residual.
    phases = np.array([(tm.times_s[0] - t0) % period for tm in timings])
    phase = float(np.angle(np.mean(np.exp(2j * np.pi * phases / period))) / (2 * np.pi) * period)
    t0 = t0 + phase
    if t0 - period / 2 > min(float(tm.times_s[0]) for tm in timings):
        t0 -= period
    n_sets = int(np.floor((t_end - t0) / period + 0.5)) + 1
    grid = t0 + np.arange(n_sets) * period

    n_cam = len(camera_names)
    frame_index = np.full((n_cam, n_sets), -1, dtype=np.int64)
    residual = np.full((n_cam, n_sets), np.nan)
    status = np.full((n_cam, n_sets), NOT_RECORDING, dtype=object)
    for c, tm in enumerate(timings):
        t = tm.times_s
        j = np.clip(np.searchsorted(t, grid), 1, len(t) - 1) if len(t) > 1 else np.zeros(n_sets, dtype=int)
        if len(t) > 1:
            nearer_left = np.abs(grid - t[j - 1]) <= np.abs(t[j] - grid)
            j = np.where(nearer_left, j - 1, j)
        r = t[j] - grid
        inside = (grid >= t[0] - period / 2) & (grid <= t[-1] + period / 2)
        close = np.abs(r) <= period / 2
        frame_index[c, close & inside] = j[close & inside]
        residual[c, close & inside] = r[close & inside]
        status[c, inside & ~close] = DROPPED
        status[c, close & inside] = OK

    # Pairwise: frames of one set must lie within half a period of each other.
    for k in range(n_sets):
        keep = _choose_synchronized(residual[:, k], period / 2)
        drop = np.isfinite(residual[:, k]) & ~keep
        frame_index[drop, k] = -1
        residual[drop, k] = np.nan
        status[drop, k] = OUT_OF_SYNC
    return TimeBase(fps=float(fps), t0_s=t0, camera_names=list(camera_names), timings=timings,
                    frame_index=frame_index, residual_s=residual, status=status.astype(str),
                    fps_source=fps_source, notes=notes)


def blender_fps(fps: float) -> tuple[int, float]:
    """Blender's (fps, fps_base) pair whose ratio is `fps` (Blender stores an integer fps)."""
    fps_int = max(1, int(np.ceil(fps - 1e-9)))
    return fps_int, fps_int / fps
