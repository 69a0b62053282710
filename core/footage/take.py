"""The take on disk: `take.toml`, its cameras' frame sources, time base and analysis folder.

Schema (format "chutescope-take/1"); paths are relative to the take folder unless absolute:

    format = "chutescope-take/1"
    [take]
    name = "drop-07"
    fps = 1000.0                      # common time base (optional when timestamps or videos tell it)
    calibration = "calibration.toml"
    calibration_format = "anipose"    # optional: anipose | opencv | colmap | caliscope
    calibration_units = "m"           # unit of the calibration's translations
    [[camera]]                        # one per camera, named as in the calibration
    name = "cam1"
    source = "footage/cam1"           # video file, image folder or glob
    timestamps = "footage/cam1.csv"   # optional: frame,time_s
    offset_s = 0.0                    # optional constant time offset
    bit_depth = 12                    # optional: significant bits of the samples (12-bit data in 16-bit PNG)
    flat_field = { gray = [...], white = [...] }   # optional flat-field card images
    gimbal = "footage/cam1_gimbal.csv"  # optional: azimuth/elevation per frame (core.footage.gimbal)
    [ground_truth]                    # optional (synthetic takes)
    path = "truth/truth.toml"
    [calibration_footage]             # optional: target-board footage for rig calibration
    board = "calibration/board.toml"
    path = "calibration"              # one sub-folder or video per camera, named after it
    sources = { cam1 = "..." }        # or per camera; either may be given
    timestamps = { cam1 = "..." }     # optional, to pair the cameras' frames by time
    [payload_camera]                  # optional: a camera on the payload looking up at the canopy
    camera = "up"
    trailing_distance_m = 8.0         # camera to canopy along its axis (riser + suspension length)
    [fea]                             # optional: the FEA canopy mesh `run` compares the clouds with
    mesh = "fea/canopy.k"             # LS-DYNA deck, VTU, or any mesh meshio reads
    units = "mm"                      # the mesh's length unit: m, mm or in
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from ..geometry.camera import PointedRig, Rig
from ..errors import ChuteScopeError, InputError
from .frames import FrameSource, open_source
from .take_paths import TakePaths
from .timebase import TimeBase, build_time_base, read_timestamps

FORMAT = "chutescope-take/1"
TAKE_FILE = "take.toml"


@dataclass
class CameraEntry:
    name: str
    source: Path
    timestamps: Path | None = None
    offset_s: float = 0.0
    flat_field: dict[str, list[Path]] = field(default_factory=dict)
    bit_depth: int | None = None
    gimbal: Path | None = None


@dataclass
class PayloadCamera:
    """The payload's upward camera: which camera it is and how far the canopy trails it."""
    camera: str
    trailing_distance_m: float | None = None


@dataclass
class FeaEntry:
    """The FEA canopy mesh named in take.toml."""
    mesh: Path
    units: str = "m"


@dataclass
class Take:
    root: Path
    name: str
    calibration: Path
    cameras: list[CameraEntry]
    fps: float | None = None
    calibration_format: str | None = None
    calibration_units: str = "m"
    ground_truth: Path | None = None
    calibration_board: Path | None = None
    calibration_sources: dict[str, Path] = field(default_factory=dict)
    calibration_timestamps: dict[str, Path] = field(default_factory=dict)
    payload_camera: PayloadCamera | None = None
    fea: FeaEntry | None = None

    @property
    def file(self) -> Path:
        return self.root / TAKE_FILE

    @property
    def analysis_dir(self) -> Path:
        return self.paths.analysis

    @property
    def paths(self) -> TakePaths:
        """The folders and files of the take's results (core.footage.take_paths)."""
        return TakePaths.of(self.root)

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> CameraEntry:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise InputError(f"the take has no camera {name!r} (cameras: {', '.join(self.camera_names)})",
                         path=self.file)

    @cached_property
    def rig(self) -> Rig:
        """The calibration, with cameras in the take's order."""
        from ..geometry.rig_io import load_rig

        rig = load_rig(self.calibration, format=self.calibration_format, units=self.calibration_units)
        check_names_match(rig, self.camera_names, self.calibration)
        return rig.ordered(self.camera_names, source=str(self.calibration))

    def rig_in_use(self, rig_file: str | Path | None = None) -> tuple[Rig, str]:
        """(rig in the take's camera order, its file): `rig_file` where one is given and is not the
        calibration itself (a pose-corrected or a user's rig, in metres), the calibration otherwise.
        Every stage that reads a result asks here which cameras made it."""
        from ..geometry.rig_io import load_rig

        if rig_file is None or Path(rig_file).resolve() == Path(self.calibration).resolve():
            return self.rig, str(self.calibration)
        path = Path(rig_file)
        pose_rig = self.paths.pose_rig
        rig = load_rig(path, format="anipose" if pose_rig.is_file() and path.resolve() == pose_rig.resolve() else None)
        missing = [n for n in self.camera_names if n not in rig.names]
        if missing:
            raise InputError(f"the rig file has no cameras {', '.join(missing)}", path=path,
                             fix="give a calibration of the take's cameras")
        return rig.ordered(self.camera_names, source=str(path)), str(path)

    def clouds_rig_file(self) -> Path | None:
        """The rig file the take's last reconstruction triangulated with (reconstruct_run.json),
        or None when it named none that still exists."""
        import json

        run = self.paths.reconstruct_run
        if not run.is_file():
            return None
        try:
            rig_file = json.loads(run.read_text()).get("rig")
        except (OSError, ValueError):
            return None
        return Path(rig_file) if rig_file and Path(rig_file).is_file() else None

    @cached_property
    def sources(self) -> dict[str, FrameSource]:
        return {c.name: open_source(c.source, camera=c.name, bit_depth=c.bit_depth) for c in self.cameras}

    @cached_property
    def time_base(self) -> TimeBase:
        stamps = {c.name: read_timestamps(c.timestamps, c.name) for c in self.cameras if c.timestamps}
        return build_time_base(
            self.camera_names, [len(self.sources[n]) for n in self.camera_names], fps=self.fps,
            timestamps=stamps, offsets_s={c.name: c.offset_s for c in self.cameras},
            source_fps={n: s.fps for n, s in self.sources.items()},
            timestamp_files={c.name: str(c.timestamps) for c in self.cameras if c.timestamps})

    @cached_property
    def gimbals(self) -> dict:
        """name -> core.footage.gimbal.GimbalHistory for every camera with a gimbal file."""
        from .gimbal import read_gimbal_csv

        return {c.name: read_gimbal_csv(c.gimbal, c.name) for c in self.cameras if c.gimbal}

    def pointed_cameras(self, k: int) -> PointedRig:
        """Frame set k's cameras: the calibrated camera turned to its gimbal's recorded pointing
        (the calibrated one where it has no gimbal), None where the camera has no frame in the
        set or its gimbal file no row for that frame."""
        fs = self.time_base.frame_set(k)
        out = {}
        for cam in self.rig:
            recorded = fs.frames[cam.name]
            history = self.gimbals.get(cam.name)
            if recorded is None:
                out[cam.name] = None
            elif history is None:
                out[cam.name] = cam
            else:
                out[cam.name] = history.camera_at(cam, recorded)
        return out

    def read_frame(self, name: str, index: int, *, flat_field: bool = False):
        """Recorded frame `index` of camera `name` for analysis: native samples, or with
        flat_field the frame divided by the camera's stored gain map (float32, same scale).
        Every analysis step reads through here, so the correction is one switch per step."""
        if not flat_field:
            return self.sources[name].read(index)
        from .flat_field import corrected_frame

        return corrected_frame(self, name, index)

    def read_frame_set(self, k: int, *, flat_field: bool = False, map=map) -> tuple[dict, dict]:
        """The frames of frame set k that could be read (camera -> image) and, for each camera
        without one, why: its time-base status (e.g. DROPPED) or "unreadable: ...". One corrupt
        frame leaves its camera out of the set, not the set out of the run. `map` may be an
        executor's, to decode the cameras in parallel."""
        fs = self.time_base.frame_set(k)

        def one(name):
            index = fs.frames[name]
            if index is None:
                return name, None, fs.status[name]
            try:
                return name, self.read_frame(name, index, flat_field=flat_field), None
            except ChuteScopeError as e:
                return name, None, f"unreadable: {e}"
            except Exception as e:  # a decoder failing on a corrupt frame: the others still count
                return name, None, f"unreadable: {type(e).__name__}: {e}"

        images, missing = {}, {}
        for name, image, why in map(one, list(fs.frames)):
            if image is None:
                missing[name] = why
            else:
                images[name] = image
        return images, missing

    def validate(self) -> None:
        """Open everything once and check that it agrees; raise InputError on the first problem."""
        rig = self.rig
        for cam in rig:
            src = self.sources[cam.name]
            if src.size != cam.size:
                raise InputError(f"frames are {src.width}x{src.height} but the calibration says "
                                 f"{cam.width}x{cam.height}", path=src.path, camera=cam.name,
                                 fix="use the calibration made for this footage (or the footage at full resolution)")
        for entry in self.cameras:
            for kind, files in entry.flat_field.items():
                for f in files:
                    if not Path(f).is_file():
                        raise InputError(f"flat-field {kind} card image does not exist", path=f, camera=entry.name,
                                         fix="fix the flat_field paths in take.toml")
        _ = self.time_base


def require_take(take, caller: str) -> Take:
    """The jobs take a loaded Take (load_take(path) reads and checks one)."""
    if not isinstance(take, Take):
        raise TypeError(f"{caller} takes a Take (core.footage.take.load_take(path)), not {type(take).__name__}")
    return take


def check_names_match(rig: Rig, names: list[str], calibration: Path) -> None:
    missing = [n for n in names if n not in rig.names]
    if missing:
        raise InputError(f"the calibration has no camera named {', '.join(map(repr, missing))}; it has "
                         f"{', '.join(map(repr, rig.names))}", path=calibration,
                         fix="name each source after its camera in the calibration (NAME=PATH)")


def _resolve(root: Path, value: str | None) -> Path | None:
    if value is None:
        return None
    p = Path(os.path.expanduser(str(value)))
    return p if p.is_absolute() else root / p


def load_take(path: str | Path) -> Take:
    """Read a take from its folder or its take.toml. Raises InputError on a malformed file."""
    path = Path(path)
    file = path / TAKE_FILE if path.is_dir() else path
    if not file.is_file():
        raise InputError("no take.toml here", path=file,
                         fix="create one with `bin/chutescope take init DIR --calibration FILE --source NAME=PATH ...`")
    try:
        data = tomllib.loads(file.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"take.toml is not valid TOML: {exc}", path=file, fix="correct the line named") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"take.toml cannot be read: {exc}", path=file) from exc
    if data.get("format") != FORMAT:
        raise InputError(f"format is {data.get('format')!r}, expected {FORMAT!r}", path=file,
                         fix="this file was not written for this version of ChuteScope")
    root = file.parent
    info = data.get("take", {})
    if "calibration" not in info:
        raise InputError("[take] has no 'calibration'", path=file, fix="name the rig calibration file")
    cams = data.get("camera", [])
    if not cams:
        raise InputError("no [[camera]] entries", path=file, fix="give one [[camera]] per camera")
    entries = []
    for i, cam in enumerate(cams):
        if "name" not in cam or "source" not in cam:
            raise InputError(f"[[camera]] number {i + 1} needs 'name' and 'source'", path=file)
        flat = {kind: [_resolve(root, f) for f in (files if isinstance(files, list) else [files])]
                for kind, files in cam.get("flat_field", {}).items()}
        bit_depth = cam.get("bit_depth")
        if bit_depth is not None and (not isinstance(bit_depth, int) or not 1 <= bit_depth <= 16):
            raise InputError(f"camera {cam['name']!r}: bit_depth {bit_depth!r} must be an integer 1..16", path=file)
        entries.append(CameraEntry(name=str(cam["name"]), source=_resolve(root, cam["source"]),
                                   timestamps=_resolve(root, cam.get("timestamps")),
                                   offset_s=float(cam.get("offset_s", 0.0)), flat_field=flat, bit_depth=bit_depth,
                                   gimbal=_resolve(root, cam.get("gimbal"))))
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise InputError(f"camera names repeat: {names}", path=file, fix="give each camera its own name")
    fps = info.get("fps")
    gt = data.get("ground_truth", {}).get("path")
    board, cal_sources, cal_stamps = _calibration_footage(root, data.get("calibration_footage"), names, file)
    payload = _payload_camera(data.get("payload_camera"), names, file)
    return Take(root=root, name=str(info.get("name", root.name)), calibration=_resolve(root, info["calibration"]),
                cameras=entries, fps=None if fps is None else float(fps),
                calibration_format=info.get("calibration_format"),
                calibration_units=str(info.get("calibration_units", "m")), ground_truth=_resolve(root, gt),
                calibration_board=board, calibration_sources=cal_sources, calibration_timestamps=cal_stamps,
                payload_camera=payload, fea=_fea(data.get("fea"), root, file))


def _fea(table: dict | None, root: Path, file: Path) -> FeaEntry | None:
    """The [fea] table (see the module doc)."""
    if not table:
        return None
    if not isinstance(table, dict) or not isinstance(table.get("mesh"), str):
        raise InputError("[fea] needs mesh = \"FILE\" (the FEA canopy mesh)", path=file,
                         fix="name the mesh file, or remove the [fea] table")
    units = table.get("units", "m")
    if units not in ("m", "mm", "in"):
        raise InputError(f"[fea] units {units!r} must be m, mm or in", path=file)
    return FeaEntry(mesh=_resolve(root, table["mesh"]), units=units)


def _payload_camera(table: dict | None, names: list[str], file: Path) -> PayloadCamera | None:
    """The [payload_camera] table (see the module doc)."""
    if not table:
        return None
    name = str(table.get("camera", names[0] if len(names) == 1 else ""))
    if name not in names:
        raise InputError(f"[payload_camera] camera {name!r} is not one of the take's cameras ({', '.join(names)})",
                         path=file, fix="name the upward camera as in its [[camera]] entry")
    dist = table.get("trailing_distance_m")
    if dist is not None and (not isinstance(dist, (int, float)) or not dist > 0):
        raise InputError(f"[payload_camera] trailing_distance_m {dist!r} must be a positive number of metres",
                         path=file)
    return PayloadCamera(camera=name, trailing_distance_m=None if dist is None else float(dist))


def _calibration_footage(root: Path, table: dict | None, names: list[str], file: Path):
    """The [calibration_footage] table: board file and per-camera footage (see the module doc)."""
    if not table:
        return None, {}, {}
    if "board" not in table:
        raise InputError("[calibration_footage] needs 'board' (the BOARD.toml of the target)", path=file)
    sources = {n: _resolve(root, p) for n, p in table.get("sources", {}).items()}
    folder = _resolve(root, table.get("path"))
    if folder is not None:
        from .frames import VIDEO_SUFFIXES

        for n in names:
            if n in sources:
                continue
            candidates = [folder / n] + [folder / f"{n}{ext}" for ext in VIDEO_SUFFIXES]
            found = next((c for c in candidates if c.exists()), None)
            if found is not None:
                sources[n] = found
    unknown = [n for n in sources if n not in names]
    if unknown:
        raise InputError(f"[calibration_footage] names camera(s) {', '.join(map(repr, unknown))} the take does not "
                         "have", path=file)
    stamps = {n: _resolve(root, p) for n, p in table.get("timestamps", {}).items()}
    return _resolve(root, table["board"]), sources, stamps


def _relative(root: Path, path: Path) -> str:
    path = Path(path).resolve()
    try:
        return path.relative_to(root.resolve()).as_posix()
    except ValueError:
        return str(path)


def take_document(take: Take) -> dict:
    """The take.toml content for a Take (paths relative to its folder where inside it)."""
    info = {"name": take.name, "calibration": _relative(take.root, take.calibration),
            "calibration_units": take.calibration_units}
    if take.fps is not None:
        info["fps"] = float(take.fps)
    if take.calibration_format:
        info["calibration_format"] = take.calibration_format
    cams = []
    for c in take.cameras:
        entry = {"name": c.name, "source": _relative(take.root, c.source)}
        if c.timestamps:
            entry["timestamps"] = _relative(take.root, c.timestamps)
        if c.offset_s:
            entry["offset_s"] = float(c.offset_s)
        if c.bit_depth:
            entry["bit_depth"] = int(c.bit_depth)
        if c.flat_field:
            entry["flat_field"] = {k: [_relative(take.root, f) for f in v] for k, v in c.flat_field.items()}
        if c.gimbal:
            entry["gimbal"] = _relative(take.root, c.gimbal)
        cams.append(entry)
    doc = {"format": FORMAT, "take": info, "camera": cams}
    if take.ground_truth:
        doc["ground_truth"] = {"path": _relative(take.root, take.ground_truth)}
    if take.calibration_board:
        table = {"board": _relative(take.root, take.calibration_board),
                 "sources": {n: _relative(take.root, p) for n, p in take.calibration_sources.items()}}
        if take.calibration_timestamps:
            table["timestamps"] = {n: _relative(take.root, p) for n, p in take.calibration_timestamps.items()}
        doc["calibration_footage"] = table
    if take.payload_camera:
        table = {"camera": take.payload_camera.camera}
        if take.payload_camera.trailing_distance_m is not None:
            table["trailing_distance_m"] = take.payload_camera.trailing_distance_m
        doc["payload_camera"] = table
    if take.fea:
        doc["fea"] = {"mesh": _relative(take.root, take.fea.mesh), "units": take.fea.units}
    return doc


def write_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def create_take(take_dir: str | Path, *, calibration: str | Path, sources: dict[str, str | Path],
                timestamps: dict[str, str | Path] | None = None, fps: float | None = None,
                offsets_s: dict[str, float] | None = None, flat_fields: dict[str, dict[str, list]] | None = None,
                ground_truth: str | Path | None = None, name: str | None = None,
                calibration_format: str | None = None, calibration_units: str = "m",
                overwrite: bool = False) -> Take:
    """Create a take from existing files (nothing is copied). Everything is opened and checked
    first; take.toml is written only when all of it agrees."""
    root = Path(take_dir)
    if (root / TAKE_FILE).exists() and not overwrite:
        raise InputError("a take already exists here", path=root / TAKE_FILE,
                         fix="choose another folder, or pass --force to replace take.toml")
    if not sources:
        raise InputError("no frame sources given", fix="give one --source NAME=PATH per camera")
    timestamps = timestamps or {}
    offsets_s = offsets_s or {}
    flat_fields = flat_fields or {}
    for label, mapping in (("--timestamps", timestamps), ("--offset", offsets_s), ("flat field", flat_fields)):
        unknown = [n for n in mapping if n not in sources]
        if unknown:
            raise InputError(f"{label} names camera(s) {', '.join(map(repr, unknown))} that have no --source",
                             fix=f"use the camera names of the sources: {', '.join(sources)}")
    here = Path.cwd()
    absolute = lambda p: p if Path(p).is_absolute() else (here / p)  # noqa: E731
    take = Take(root=root, name=name or root.resolve().name, calibration=absolute(Path(calibration)),
                cameras=[CameraEntry(name=n, source=absolute(Path(p)),
                                     timestamps=absolute(Path(timestamps[n])) if n in timestamps else None,
                                     offset_s=float(offsets_s.get(n, 0.0)),
                                     flat_field={k: [absolute(Path(f)) for f in v]
                                                 for k, v in flat_fields.get(n, {}).items()})
                         for n, p in sources.items()],
                fps=fps, calibration_format=calibration_format, calibration_units=calibration_units,
                ground_truth=absolute(Path(ground_truth)) if ground_truth else None)
    take.validate()
    import tomli_w

    root.mkdir(parents=True, exist_ok=True)
    write_atomic(root / TAKE_FILE, tomli_w.dumps(take_document(take)))
    return load_take(root)
