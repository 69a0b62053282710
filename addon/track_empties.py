"""3D tracks as animated empties in the take's collection, and hand guidance: clip tracks of
the same name in two or more cameras triangulated into an empty "track:<name>".

Each empty is keyed at the frames where the track has a point (rejected frames stay unkeyed)
with the custom properties `reproj_px` and `n_views` keyed beside its location. The per-frame
status is stored on the object compactly (the distinct statuses once, one small int per
frame), so the panel reads the current frame's status without touching the track file.
"""
from __future__ import annotations

import hashlib
import re
from pathlib import Path

import bpy
import numpy as np

from ..core.tracking.track_files import Track3D, write_track_csv
from ..core.tracking.track_triangulation import TrackTriangulation, triangulate_track
from .animation import fcurve_of, key_track
from .clip_tracks import clip_track_observations
from .scene_builder import COLLECTION_PREFIX

ROLE = "track"
HAND_PREFIX = "track:"
KIND_RAW, KIND_SMOOTH = "raw", "smooth"
NO_ROW = -1  # status code of a frame the track file has no row for


def _take_collection(scene, take) -> bpy.types.Collection:
    name = COLLECTION_PREFIX + take.name
    coll = bpy.data.collections.get(name)
    if coll is None:
        coll = bpy.data.collections.new(name)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def scene_track_objects(scene, kind: str | None = KIND_RAW) -> list[bpy.types.Object]:
    """The track empties in the scene (raw ones by default), vent first, then by name."""
    found = [o for o in scene.objects if o.get("chutescope_role") == ROLE
             and (kind is None or o.get("chutescope_track_kind") == kind)]
    return sorted(found, key=lambda o: (o.get("chutescope_track", "").startswith(HAND_PREFIX),
                                        o.get("chutescope_track", "")))


def _find(coll, name: str, kind: str):
    for obj in coll.objects:
        if (obj.get("chutescope_role") == ROLE and obj.get("chutescope_track") == name
                and obj.get("chutescope_track_kind") == kind):
            return obj
    return None


def _remove(obj) -> None:
    action = obj.animation_data.action if obj.animation_data else None
    bpy.data.objects.remove(obj, do_unlink=True)
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)


def _display_size(take, xyz: np.ndarray) -> float:
    """3% of the track's median distance to camera 1: visible at any test scale."""
    good = xyz[np.all(np.isfinite(xyz), axis=1)]
    if not len(good):
        return 0.1
    return float(max(0.03 * np.median(np.linalg.norm(good - take.rig[0].center, axis=1)), 1e-3))


def _store_status(obj, frames: np.ndarray, status: list[str]) -> None:
    names = sorted(set(status))
    lookup = {s: i for i, s in enumerate(names)}
    first = int(frames.min()) if len(frames) else 0
    codes = np.full(int(frames.max()) - first + 1 if len(frames) else 0, NO_ROW, np.int32)
    codes[frames - first] = [lookup[s] for s in status]
    obj["chutescope_status_names"] = "\n".join(names)
    obj["chutescope_status_first"] = first
    obj["chutescope_status_codes"] = codes.tolist()


def track_status_at(obj, frame: int) -> str | None:
    """The track's status at a scene frame, None where it has no row."""
    codes = obj.get("chutescope_status_codes")
    if codes is None:
        return None
    i = frame - int(obj.get("chutescope_status_first", 0))
    if not 0 <= i < len(codes) or codes[i] == NO_ROW:
        return None
    return obj["chutescope_status_names"].split("\n")[codes[i]]


def track_values_at(obj, frame: int) -> dict:
    """status at the frame and, where it has a point, xyz, reproj_px and n_views (the keyed
    values, evaluated exactly at the frame rather than read from the animated object)."""
    out = {"status": track_status_at(obj, frame)}
    if out["status"] != "ok":
        return out
    curves = [fcurve_of(obj, "location", i) for i in range(3)]
    if all(c is not None for c in curves):
        out["xyz"] = tuple(c.evaluate(frame) for c in curves)
    for prop in ("reproj_px", "n_views"):
        curve = fcurve_of(obj, f'["{prop}"]')
        if curve is not None:
            out[prop] = curve.evaluate(frame)
    return out


def _empty(coll, name: str, kind: str, display: str, size: float, source: str):
    obj = _find(coll, name, kind)
    if obj is None:
        obj = bpy.data.objects.new(name if kind == KIND_RAW else f"{name} smooth", None)
        obj.empty_display_type = display
        obj.empty_display_size = size
        coll.objects.link(obj)
    obj["chutescope_role"] = ROLE
    obj["chutescope_track"] = name
    obj["chutescope_track_kind"] = kind
    obj["chutescope_track_source"] = source
    return obj


def build_track_empties(scene, take, track: Track3D, name: str, *, source: str = "file") -> dict:
    """Empties "<name>" (xyz) and "<name> smooth" (xyz_smooth; none if never smoothed, and an
    earlier one removed) keyed from `track`; returns {"raw": obj, "smooth": obj or None}."""
    coll = _take_collection(scene, take)
    frames = np.asarray(track.frame, np.int64)
    props = {"reproj_px": np.asarray(track.reproj_px, float), "n_views": np.asarray(track.n_views, float)}
    size = _display_size(take, np.asarray(track.xyz, float))
    built = {}
    for kind, xyz, display in ((KIND_RAW, track.xyz, "PLAIN_AXES"), (KIND_SMOOTH, track.xyz_smooth, "SPHERE")):
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        if kind == KIND_SMOOTH and not np.isfinite(xyz).all(axis=1).any():
            old = _find(coll, name, kind)
            if old is not None:
                _remove(old)
            built[kind] = None
            continue
        obj = _empty(coll, name, kind, display, size if kind == KIND_RAW else size / 2, source)
        key_track(obj, frames, xyz, props, action_name=obj.name)
        _store_status(obj, frames, list(track.status))
        built[kind] = obj
    return built


def safe_file_stem(name: str) -> str:
    """A file name part for any track name; names that had to change get a short hash so that
    two names never share a file."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "track"
    if safe != name:
        safe += "-" + hashlib.sha1(name.encode()).hexdigest()[:6]
    return safe


def hand_track_file(take, name: str) -> Path:
    return take.paths.tracks / f"hand_{safe_file_stem(name)}.csv"


def _time_base_view_status(take, rig) -> np.ndarray:
    """(n_sets, V) the time base's word on each camera's frame: a marker on a set the camera
    dropped or recorded out of sync is not used."""
    tb = take.time_base
    return np.stack([tb.status[tb.camera_row(cam.name)] for cam in rig], axis=1).astype(object)


def triangulate_clip_tracks(scene, take, max_reproj_px: float = 1.0) -> dict[str, TrackTriangulation]:
    """Hand guidance: every clip track name with enabled markers in two or more cameras is
    triangulated frame by frame (robustly: a view that disagrees with the majority is
    dropped), written to TAKE/analysis/tracks/hand_<name>.csv (the rows from its first to its
    last marked frame) and shown as the empty "track:<name>". Returns per name the
    triangulation over every frame set (index = frame set). Empties of clip tracks that are
    gone are removed; their files stay."""
    rig = take.rig
    tb = take.time_base
    n = tb.n_sets
    observations = clip_track_observations(scene, rig, n)
    view_status = _time_base_view_status(take, rig)
    times = tb.times_s
    results = {}
    for name, uv in observations.items():
        seen = np.all(np.isfinite(uv), axis=2)
        if seen.any(axis=0).sum() < 2:
            continue
        tri = triangulate_track(rig, uv, max_reproj_px=max_reproj_px, view_status=view_status)
        rows = np.flatnonzero(seen.any(axis=1))
        sel = slice(int(rows[0]), int(rows[-1]) + 1)
        track = Track3D(frame=np.arange(n)[sel], time_s=times[sel], xyz=tri.xyz[sel],
                        xyz_smooth=np.full((sel.stop - sel.start, 3), np.nan), reproj_px=tri.reproj_px[sel],
                        n_views=tri.n_views[sel], status=tri.status[sel])
        write_track_csv(hand_track_file(take, name), track)
        build_track_empties(scene, take, track, HAND_PREFIX + name, source="clips")
        results[name] = tri
    for obj in scene_track_objects(scene, kind=None):
        track_name = obj.get("chutescope_track", "")
        if (obj.get("chutescope_track_source") == "clips"
                and track_name[len(HAND_PREFIX):] not in results):
            _remove(obj)
    return results


def build_relative_empty(scene, take, path) -> tuple[int, int]:
    """Empty "canopy relative" from tracks/canopy_relative.csv: located at the canopy centre in
    the world (trailing distance along the upward camera's axis), turned by the twist about it,
    with twist_deg, dx_m and dy_m keyed as properties. Returns (frames measured, frames)."""
    from ..core.tracking.canopy_relative_pose import read_canopy_relative, relative_pose_world
    from ..core.errors import InputError
    from .animation import key_pose

    import json

    # the camera and trailing distance the track was measured with (its summary), else the take's
    summary_file = Path(path).with_name("canopy_relative_summary.json")
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else {}
    pc = take.payload_camera
    camera = summary.get("camera") or (pc.camera if pc else None)
    distance = summary.get("trailing_distance_m") or (pc.trailing_distance_m if pc else None)
    if camera is None or distance is None:
        raise InputError("the canopy-relative track has no camera or trailing distance", path=summary_file,
                         fix="re-run `chutescope track TAKE --target canopy-relative`, or give [payload_camera] "
                             "camera and trailing_distance_m in take.toml")
    rel = read_canopy_relative(path)
    xyz, quat = relative_pose_world(take.rig[camera], rel, float(distance))
    coll = _take_collection(scene, take)
    name = "canopy relative"
    obj = _empty(coll, name, KIND_RAW, "ARROWS", 0.1 * float(distance), "file")
    ok = np.all(np.isfinite(xyz), axis=1)
    frames = np.asarray(rel.frame, float)
    props = {"twist_deg": (frames, rel.twist_deg), "dx_m": (frames, rel.dxy_m[:, 0]), "dy_m": (frames, rel.dxy_m[:, 1])}
    key_pose(obj, frames[ok], xyz[ok], quat[ok], props, action_name=obj.name)
    _store_status(obj, np.asarray(rel.frame, np.int64), list(rel.status))
    return int(ok.sum()), len(rel.frame)


VENT, BODIES, RELATIVE_FILE = "vent", ("canopy", "payload"), "canopy_relative.csv"


def import_take_tracks(scene, take, warn=print) -> list[str]:
    """Empties from TAKE/analysis/tracks: vent.csv (raw and smooth), canopy.csv and payload.csv,
    canopy_relative.csv and every hand_*.csv. Returns what was imported; warn(text) is told at
    once of what was not (a later bad file must not lose it). Raises InputError when there is
    no track file at all, or for a malformed one."""
    from ..core.errors import ChuteScopeError, InputError
    from ..core.tracking.track_files import read_track_csv

    folder = take.paths.tracks
    vent_file = folder / f"{VENT}.csv"
    hand_files = sorted(folder.glob("hand_*.csv")) if folder.is_dir() else []
    body_files = [folder / f"{b}.csv" for b in BODIES if (folder / f"{b}.csv").is_file()]
    relative_file = folder / RELATIVE_FILE
    if not vent_file.is_file() and not hand_files and not body_files and not relative_file.is_file():
        raise InputError(f"no track files (vent.csv, canopy.csv and payload.csv, {RELATIVE_FILE} or hand_*.csv)",
                         path=folder, fix="press Track Vent, Track Canopy and Payload or Track Canopy from Payload "
                                          "(or run `chutescope track TAKE --target ...`)")
    done = []

    def ok(track) -> str:
        return f"{int(track.ok.sum())}/{len(track.frame)}"

    if vent_file.is_file():
        track = read_track_csv(vent_file)
        built = build_track_empties(scene, take, track, VENT)
        done.append(f"vent {ok(track)} frames" + ("" if built["smooth"] is not None else " (no smoothed track)"))
    elif not body_files and not relative_file.is_file():
        warn(f"file {vent_file}: no vent track yet")
    for path in body_files:
        track = read_track_csv(path)
        build_track_empties(scene, take, track, path.stem)
        done.append(f"{path.stem} {ok(track)} frames")
    if relative_file.is_file():
        try:
            n_ok, n = build_relative_empty(scene, take, relative_file)
            done.append(f"canopy relative {n_ok}/{n} frames")
        except ChuteScopeError as exc:   # the other tracks still come in
            warn(str(exc))
    for path in hand_files:
        track = read_track_csv(path)
        build_track_empties(scene, take, track, HAND_PREFIX + path.stem[len("hand_"):])
        done.append(f"{path.stem[len('hand_'):]} {ok(track)}")
    return done
