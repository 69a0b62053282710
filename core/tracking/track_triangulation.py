"""Robust multi-view triangulation of one tracked body through time.

Each frame set gives the body's pixel position in some of the N cameras (NaN where a camera
has none). The point is triangulated from every view, then, while its worst view misses by
more than the gate and three or more views remain, the view whose removal leaves the
smallest error is dropped (an occluded or mistracked view, as a suspension line crossing
the vent in one camera). Two views that disagree beyond the gate leave no point: with two
rays there is no majority to say which is wrong. Every frame and every view keeps why it was
used or not, so nothing is dropped silently.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from ..geometry.camera import Rig
from ..geometry.triangulation import reprojection_px, triangulate

OK = "ok"
# per-view reasons
NO_OBSERVATION = "no observation"
REPROJECTION = "reprojection"
# per-frame reasons
ONE_VIEW = "one view"
NO_VIEWS = "no views"
VIEWS_DISAGREE = "views disagree"
BEHIND_CAMERA = "behind camera"


@dataclass
class TrackTriangulation:
    """The 3D track: per frame set the point (NaN where rejected) and its quality."""
    xyz: np.ndarray                # (n, 3) world frame, NaN where status != ok
    reproj_px: np.ndarray          # (n,) RMS reprojection error over the views used
    reproj_per_view: np.ndarray    # (n, V) each view's error against the final point (NaN: no view)
    used: np.ndarray               # (n, V) bool
    status: list[str]              # per frame: "ok" or why no point
    view_status: np.ndarray        # (n, V) object: "ok", "no observation", "reprojection", or given
    camera_names: list[str] = field(default_factory=list)

    @property
    def n_views(self) -> np.ndarray:
        return self.used.sum(axis=1)

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == OK for s in self.status], bool)

    def rejection_counts(self) -> dict:
        """Counts of each reason, per frame and per camera, for reports."""
        frames: dict[str, int] = {}
        for s in self.status:
            frames[s] = frames.get(s, 0) + 1
        per_camera = {}
        for v, name in enumerate(self.camera_names):
            counts: dict[str, int] = {}
            for s in self.view_status[:, v]:
                counts[str(s)] = counts.get(str(s), 0) + 1
            per_camera[name] = counts
        return {"frames": frames, "cameras": per_camera}


def _solve(rig_cams, uv: np.ndarray, use: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points from the views in `use` (n, V) and each view's reprojection error (n, V)."""
    masked = np.where(use[..., None], uv, np.nan)
    xn = np.full(masked.shape, np.nan)
    for v, cam in enumerate(rig_cams):
        seen = use[:, v]
        if seen.any():
            xn[seen, v] = cam.undistort_normalized(cam.pixels_to_normalized(masked[seen, v]))
    X = np.full((len(uv), 3), np.nan)
    enough = use.sum(axis=1) >= 2
    if enough.any():
        X[enough] = triangulate(xn[enough], rig_cams)
    err = reprojection_px(np.nan_to_num(X), uv, rig_cams)
    err[~enough] = np.nan
    return X, err


def _worst(use: np.ndarray, err: np.ndarray) -> np.ndarray:
    """Largest error among the used views (a used view without an error counts as infinite)."""
    return np.where(use, np.nan_to_num(err, nan=np.inf), -1.0).max(axis=1) if use.shape[1] else \
        np.full(len(use), -1.0)


def triangulate_track(rig: Rig, uv: np.ndarray, *, max_reproj_px: float = 1.0,
                      view_status: np.ndarray | None = None) -> TrackTriangulation:
    """Triangulate a track. uv (n, V, 2) pixels (OpenCV convention, distorted, as measured),
    NaN where a camera has no observation; view_status (n, V) optional reasons already given
    to views left out upstream (e.g. "low score"), kept where uv is NaN."""
    cams = list(rig)
    uv = np.asarray(uv, float)
    n, V = uv.shape[:2]
    if V != len(cams):
        raise ValueError(f"uv has {V} views, the rig {len(cams)} cameras")
    have = np.all(np.isfinite(uv), axis=2)
    vstat = np.empty((n, V), object)
    vstat[:] = OK
    given = np.asarray(view_status, object) if view_status is not None else None
    for v in range(V):
        miss = ~have[:, v]
        vstat[miss, v] = given[miss, v] if given is not None else NO_OBSERVATION
    if given is not None:  # an upstream reason for a view with coordinates means: do not use it
        flagged = have & (given != OK) & (given != None)  # noqa: E711 (object array)
        have = have & ~flagged
        vstat[flagged] = given[flagged]
    for v in range(V):
        empty = ~have[:, v] & (vstat[:, v] == OK)
        vstat[empty, v] = NO_OBSERVATION

    use = have.copy()
    X, err = _solve(cams, uv, use)
    # drop the worst view while the gate is missed and a majority remains
    for _ in range(max(0, V - 2)):
        bad = (_worst(use, err) > max_reproj_px) & (use.sum(axis=1) >= 3)
        if not bad.any():
            break
        rows = np.flatnonzero(bad)
        best_err = np.full(len(rows), np.inf)
        best_drop = np.full(len(rows), -1)
        for v in range(V):
            cand = use[rows].copy()
            can = cand[:, v].copy()
            if not can.any():
                continue
            cand[:, v] = False
            _, e = _solve(cams, uv[rows], cand)
            worst = _worst(cand, e)
            better = can & (worst < best_err)
            best_err[better] = worst[better]
            best_drop[better] = v
        for r, v in zip(rows, best_drop):
            if v >= 0:
                use[r, v] = False
                vstat[r, v] = REPROJECTION
        Xr, er = _solve(cams, uv[rows], use[rows])
        X[rows], err[rows] = Xr, er

    status = []
    k = use.sum(axis=1)
    worst = _worst(use, err)
    depth_ok = np.ones(n, bool)
    finite = np.all(np.isfinite(X), axis=1)
    for v, cam in enumerate(cams):
        z = cam.world_to_camera(np.nan_to_num(X))[:, 2]
        depth_ok &= ~use[:, v] | (z > 0)
    for i in range(n):
        if k[i] == 0:
            status.append(NO_VIEWS)
        elif k[i] == 1:
            status.append(ONE_VIEW)
        elif not finite[i] or not depth_ok[i]:
            status.append(BEHIND_CAMERA)
        elif worst[i] > max_reproj_px:
            status.append(VIEWS_DISAGREE)
        else:
            status.append(OK)
    ok = np.array([s == OK for s in status], bool)
    # a frame with no point: its views were not used for a point; say so where they were fine
    for i in np.flatnonzero(~ok):
        for v in range(V):
            if use[i, v]:
                vstat[i, v] = status[i]
    X[~ok] = np.nan
    sq = np.where(use, err, 0.0) ** 2
    rms = np.sqrt(sq.sum(axis=1) / np.maximum(use.sum(axis=1), 1))
    rms = np.where(ok, rms, np.nan)
    per_view = reprojection_px(np.nan_to_num(X), np.where(have[..., None], uv, np.nan), cams)
    per_view[~ok] = np.nan
    return TrackTriangulation(xyz=X, reproj_px=rms, reproj_per_view=per_view, used=use & ok[:, None],
                              status=status, view_status=vstat, camera_names=[c.name for c in cams])


def frame_status_text(status: str, view_status, names: list[str]) -> str:
    """A frame set's status for the track files: "ok", or the reason with each view's own, e.g.
    `one view (cam2: low score; cam3: dropped)`."""
    if status == OK:
        return OK
    why = [f"{n}: {s}" for n, s in zip(names, view_status) if s not in (OK, status)]
    return f"{status} ({'; '.join(why)})" if why else status
