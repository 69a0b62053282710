"""2D tracks in the take's movie clips, in and out of the OpenCV pixel convention.

Frames: a marker's `frame` is a clip frame, clip frame 1 being the clip's first image at
scene frame `clip.frame_start` (Blender's BKE_movieclip_remap_scene_to_clip_frame):

    marker.frame = scene_frame − clip.frame_start + 1

`clip.frame_offset` only shifts which file is read for a clip frame; the tracking data stays
put, so it takes no part. The scene builder starts each clip at its first frame set, and scene
frame k is frame set k, so marker.frame − 1 + frame_start is the frame set.

Coordinates: marker.co (plus the track's offset) is normalized over the whole frame, origin at
the bottom-left corner, y up; OpenCV's pixel centres sit at integers, y down:

    u = x·W − 0.5        v = (1 − y)·H − 0.5

(the same half pixel and flip as the scene's cameras: the Follow Track constraint puts an
object on the camera ray of a marker through exactly this mapping; tests/blender/test_tracking.py).
Positions are the distorted footage positions, as in the 2D track files.
"""
from __future__ import annotations

import bpy
import numpy as np

from .scene_builder import take_cameras


def take_clips(scene: bpy.types.Scene) -> dict[str, bpy.types.MovieClip]:
    """The movie clip behind each of the take's cameras, by camera name."""
    clips = {}
    for name, obj in take_cameras(scene).items():
        for bg in obj.data.background_images:
            if bg.source == "MOVIE_CLIP" and bg.clip is not None:
                clips[name] = bg.clip
                break
    return clips


def scene_to_clip_frame(clip: bpy.types.MovieClip, scene_frame):
    return np.asarray(scene_frame) - clip.frame_start + 1


def clip_to_scene_frame(clip: bpy.types.MovieClip, clip_frame):
    return np.asarray(clip_frame) + clip.frame_start - 1


def normalized_to_pixels(xy: np.ndarray, width: int, height: int) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    return np.stack([xy[..., 0] * width - 0.5, (1.0 - xy[..., 1]) * height - 0.5], axis=-1)


def pixels_to_normalized(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    uv = np.asarray(uv, np.float64)
    return np.stack([(uv[..., 0] + 0.5) / width, 1.0 - (uv[..., 1] + 0.5) / height], axis=-1)


def _markers(track) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(clip frames, normalized positions with the track offset, muted) of every marker."""
    markers = track.markers
    n = len(markers)
    frames = np.zeros(n, np.int32)
    co = np.zeros(2 * n, np.float32)
    muted = np.zeros(n, bool)
    markers.foreach_get("frame", frames)
    markers.foreach_get("co", co)
    markers.foreach_get("mute", muted)
    return frames, co.reshape(n, 2).astype(np.float64) + np.asarray(track.offset, np.float64), muted


def clip_track_observations(scene: bpy.types.Scene, rig, n_frames: int) -> dict[str, np.ndarray]:
    """Per track name, (n_frames, V, 2) OpenCV pixel positions in the rig's camera order: the
    enabled markers of the tracks of that name in each camera's clip (the clip's camera
    tracking object), NaN where a camera has no enabled marker at that frame set."""
    out: dict[str, np.ndarray] = {}
    for v, cam, track, sets, uv in _enabled_markers(scene, rig, n_frames, size=lambda clip, cam: cam.size):
        out.setdefault(track.name, np.full((n_frames, len(rig), 2), np.nan))[sets, v] = uv
    return out


def _enabled_markers(scene, rig, n_frames: int, size):
    """Per camera of the rig with a clip and per track of that clip with enabled markers on
    frame sets 0..n_frames-1: (camera index, camera, track, frame sets, OpenCV pixels), the
    pixels over the footage size size(clip, camera) gives."""
    clips = take_clips(scene)
    for v, cam in enumerate(rig):
        clip = clips.get(cam.name)
        if clip is None:
            continue
        width, height = size(clip, cam)
        for track in clip.tracking.tracks:
            frames, co, muted = _markers(track)
            sets = clip_to_scene_frame(clip, frames)
            keep = ~muted & (sets >= 0) & (sets < n_frames)
            if keep.any():
                yield v, cam, track, sets[keep], normalized_to_pixels(co[keep], width, height)


def _write_track(clip: bpy.types.MovieClip, name: str, clip_frames: np.ndarray, xy: np.ndarray,
                 muted: np.ndarray) -> bpy.types.MovieTrackingTrack:
    """Set the markers of the clip track `name` to exactly these (the API has no way to remove
    a track, so an existing one is emptied and refilled, keeping its settings and colour)."""
    clip_frames, first = np.unique(clip_frames, return_index=True)
    xy, muted = xy[first], muted[first]
    track = clip.tracking.tracks.get(name)
    if track is None:
        track = clip.tracking.tracks.new(name=name, frame=int(clip_frames[0]))
    track.offset = (0.0, 0.0)
    markers = track.markers
    for f in clip_frames.tolist():
        markers.insert_frame(f)  # replaces a marker already at f
    wanted = set(clip_frames.tolist())
    stale = np.zeros(len(markers), np.int32)
    markers.foreach_get("frame", stale)
    for f in stale.tolist():
        if f not in wanted:
            markers.delete_frame(f)
    # Blender keeps markers sorted by frame: write in that order
    markers.foreach_set("co", xy.astype(np.float32).ravel())
    markers.foreach_set("mute", muted)
    markers.foreach_set("is_keyed", np.zeros(len(clip_frames), bool))  # tracked: a user's fix stands out as a key
    return track


def push_track_to_clips(scene: bpy.types.Scene, name: str, tracks_2d: dict) -> dict[str, bpy.types.MovieTrackingTrack]:
    """Write 2D tracks (camera name -> core Track2D) into the cameras' clips as the track `name`,
    replacing its markers, for checking and correcting in the Movie Clip Editor.

    What a user editing the track sees:
    - status "ok": an enabled marker at the tracked position;
    - coordinates but another status (a low score, a view the triangulation rejected): a
      disabled (muted) marker where the tracker put it, visible on the frame but not used; fix
      its position and enable it and Triangulate Clip Tracks uses it;
    - no coordinates: no marker; the first frame of each such gap gets a disabled marker (as
      Blender's own tracker ends a track), so the editor does not show the last position held
      through the gap as if it were tracked.
    Every pushed marker is "tracked", not keyframed: markers the user places or moves become
    keyframes and stand out. Cameras without a clip, and frames before a clip's first image,
    are skipped."""
    clips = take_clips(scene)
    written = {}
    for camera, tr in tracks_2d.items():
        clip = clips.get(camera)
        if clip is None:
            continue
        frames = np.asarray(tr.frame, np.int64)
        uv = np.asarray(tr.uv, np.float64).reshape(-1, 2)
        have = np.all(np.isfinite(uv), axis=1)
        if not have.any():
            continue
        order = np.argsort(frames, kind="stable")
        frames, uv, have = frames[order], uv[order], have[order]
        ok = np.array([tr.status[i] == "ok" for i in order], bool)
        tracked = frames[have]
        ends = np.flatnonzero(have)[~np.isin(tracked + 1, tracked)]  # last frame before each gap
        width, height = _footage_size(scene, camera, clip)
        all_frames = np.concatenate([tracked, frames[ends] + 1])
        all_xy = pixels_to_normalized(np.concatenate([uv[have], uv[ends]]), width, height)
        all_muted = np.concatenate([~ok[have], np.ones(len(ends), bool)])
        clip_frames = scene_to_clip_frame(clip, all_frames).astype(np.int64)
        inside = clip_frames >= 1  # no footage before the clip's first image (and no marker below frame 0)
        if inside.any():
            written[camera] = _write_track(clip, name, clip_frames[inside], all_xy[inside], all_muted[inside])
    return written


def _footage_size(scene, camera: str, clip) -> tuple[int, int]:
    """The footage's size in pixels: the calibration's (the scene builder records it on the
    camera object), else the clip's."""
    obj = take_cameras(scene).get(camera)
    size = obj.get("chutescope_size") if obj is not None else None
    if size is not None:
        return int(size[0]), int(size[1])
    return int(clip.size[0]), int(clip.size[1])


def clip_hints(scene, take, start):
    """The user's click: markers of a clip track named "vent" at the start frame (the first
    frame with one when the start is automatic) are the vent's positions there. Returns
    (hints {camera: [u, v]}, start)."""
    obs = clip_track_observations(scene, take.rig, take.time_base.n_sets).get("vent")
    if obs is None:
        return {}, start
    seen = np.all(np.isfinite(obs), axis=2)
    if start is None:
        frames = np.flatnonzero(seen.any(axis=1))
        if not len(frames):
            return {}, start
        start = int(frames[0])
    hints = {cam.name: obs[start, v].tolist() for v, cam in enumerate(take.rig) if seen[start, v]}
    return hints, start


def clip_marker_hints(scene, take, targets) -> list:
    """Hand markers for a tracking job (core.tracking.hints): the enabled markers of the clip
    tracks named after a target (canopy, payload; a panel colour), each a Hint at its frame set
    and camera, locked when the track is locked (Lock in the Movie Clip Editor: the marker is
    the measurement), else where to look."""
    from ..core.tracking.hints import Hint

    hints = []
    for _, cam, track, sets, uv in _enabled_markers(scene, take.rig, take.time_base.n_sets,
                                                    size=lambda clip, cam: _footage_size(scene, cam.name, clip)):
        if track.name in targets:
            hints += [Hint(int(k), cam.name, track.name, float(p[0]), float(p[1]), bool(track.lock))
                      for k, p in zip(sets, uv)]
    return hints


def hints_file_for(scene, take, targets, job: str) -> str | None:
    """The clips' hand markers for `job` written as its hints CSV under the take's tracks
    folder (the job reads them from there); None when there are none."""
    from ..core.tracking.hints import write_hints_csv

    hints = clip_marker_hints(scene, take, targets)
    if not hints:
        return None
    take.paths.tracks.mkdir(parents=True, exist_ok=True)
    return str(write_hints_csv(take.paths.tracks / f"hints_{job}.csv", hints))
