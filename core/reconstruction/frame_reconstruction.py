"""Reconstruction of one synchronized frame set into the paper's two clouds (Sec. IV.C):
features in every camera -> epipolar-guided pairwise matches for every camera pair ->
cycles' missing sides closed (core.reconstruction.cycle_closing) -> cycle-consistent tracks, and the
best-fitting track of each inconsistent component that one point explains (core.reconstruction.track_resolution)
-> triangulation -> cleaning, each rejection counted by reason.

    pairwise: every pairwise match, triangulated from its two views (coverage)
    triplet:  every track of three or more views (accuracy)
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from itertools import combinations

import numpy as np

from ..geometry.camera import Rig
from .cloud_accuracy import matching_noise_px
from .cloud_store import Cloud, FrameClouds
from .cycle_closing import closing_matches
from .features import Features, SiftOptions, detect_sift
from .matching import MatchOptions, PairMatches, match_pair, normalized
from .track_resolution import resolve_inconsistent
from .feature_tracks import build_tracks, track_values
from ..geometry.triangulation import depth_in_views, max_ray_angle_deg, reprojection_px, rms_px, triangulate


NOISE_MIN_TRIPLETS = 20   # fewer paper triplets than this measure no matching noise


@dataclass
class CleanOptions:
    max_reproj_px: float = 0.5     # the paper's backprojection limit
    min_angle_deg: float = 0.05    # rays closer to parallel than this give no depth
    depth_range_m: tuple[float, float] | None = None   # None: the matching's depth range


@dataclass
class ReconstructOptions:
    sift: SiftOptions = field(default_factory=SiftOptions)
    match: MatchOptions = field(default_factory=MatchOptions)
    clean: CleanOptions = field(default_factory=CleanOptions)

    def as_dict(self) -> dict:
        d = asdict(self)
        # off: left out, so that clouds and pose corrections stored before the fields existed
        # keep matching their stamps
        if not d["sift"]["thin_line_contrast"]:
            del d["sift"]["thin_line_contrast"]
        for name in ("close_cycles", "resolve_inconsistent"):
            if not d["match"][name]:
                del d["match"][name]
        if d["match"]["track_ratio"] <= d["match"]["ratio"]:
            del d["match"]["track_ratio"]
        return d

    @classmethod
    def from_dict(cls, d: dict | None) -> "ReconstructOptions":
        d = d or {}
        match = dict(d.get("match", {}))
        # fields left out when off (as_dict): a stored dict without them was computed with them off
        match.setdefault("close_cycles", False)
        match.setdefault("resolve_inconsistent", False)
        match.setdefault("track_ratio", match.get("ratio", MatchOptions.ratio))
        if "depth_range_m" in match:
            match["depth_range_m"] = tuple(match["depth_range_m"])
        clean = dict(d.get("clean", {}))
        if clean.get("depth_range_m") is not None:
            clean["depth_range_m"] = tuple(clean["depth_range_m"])
        return cls(SiftOptions(**d.get("sift", {})), MatchOptions(**match), CleanOptions(**clean))


@dataclass
class FrameFeatures:
    features: list[Features]
    normalized: list[np.ndarray]


def frame_features(images: dict[str, np.ndarray], full_scales: dict[str, float], rig: Rig,
                   sift: SiftOptions, masks: dict[str, np.ndarray] | None = None) -> FrameFeatures:
    feats, norms = [], []
    for cam in rig:
        f = detect_sift(images[cam.name], full_scales[cam.name], cam.name, sift,
                        None if masks is None else masks.get(cam.name))
        feats.append(f)
        norms.append(normalized(cam, f.xy))
    return FrameFeatures(feats, norms)


def match_all_pairs(ff: FrameFeatures, rig: Rig, options: MatchOptions, gate_px: float | None = None,
                    views: list[int] | None = None, ratio: float | None = None) -> list[PairMatches]:
    views = list(range(len(rig))) if views is None else views
    return [match_pair(rig[i], rig[j], i, j, ff.features[i], ff.features[j], ff.normalized[i], ff.normalized[j],
                       options, gate_px, ratio) for i, j in combinations(views, 2)]


def _cloud(X: np.ndarray, uv: np.ndarray, inten: np.ndarray, cams, camera_bits: np.ndarray,
           clean: CleanOptions, depth_range) -> tuple[Cloud, dict]:
    """Quality figures of triangulated points and the cleaning, counted by reason."""
    seen = np.all(np.isfinite(uv), axis=2)
    rms = rms_px(reprojection_px(X, uv, cams), seen)
    depth = depth_in_views(X, cams) if len(X) else np.zeros((0, len(cams)))
    angle = max_ray_angle_deg(X, seen, cams) if len(X) else np.zeros(0)
    lo, hi = clean.depth_range_m or depth_range
    reasons = {}
    bad = ~np.all(np.isfinite(X), axis=1)
    reasons["not_triangulated"] = int(bad.sum())
    behind = ~bad & np.any(seen & ~(depth > 0), axis=1)
    reasons["behind_camera"] = int(behind.sum())
    bad |= behind
    out_of_range = ~bad & ((depth[:, 0] < lo) | (depth[:, 0] > hi)) if len(X) else np.zeros(0, bool)
    reasons["depth_range"] = int(out_of_range.sum())
    bad |= out_of_range
    small_angle = ~bad & (angle < clean.min_angle_deg)
    reasons["triangulation_angle"] = int(small_angle.sum())
    bad |= small_angle
    high = ~bad & ~(rms <= clean.max_reproj_px)
    reasons["reprojection_error"] = int(high.sum())
    bad |= high
    keep = ~bad
    cam0 = cams[0]
    cloud = Cloud(xyz=X[keep], reproj_px=rms[keep], n_views=seen[keep].sum(axis=1), cameras=camera_bits[keep],
                  intensity=inten[keep], depth_m=cam0.world_to_camera(X[keep])[:, 2] if keep.any() else np.zeros(0),
                  angle_deg=angle[keep])
    return cloud, {"triangulated": int(len(X)), "kept": int(keep.sum()), "rejected": reasons}, keep


def reconstruct_frame_set(images: dict[str, np.ndarray], full_scales: dict[str, float], rig: Rig,
                          options: ReconstructOptions | None = None, masks=None) -> FrameClouds:
    """Both clouds of one frame set. `images` may lack cameras (dropped frames): the others
    are used. Returns FrameClouds with frame=-1 (the caller sets it) and the stage figures."""
    opt = options or ReconstructOptions()
    present = [c for c, cam in enumerate(rig) if cam.name in images]
    sub = Rig([rig[c] for c in present])
    timing = {}
    t0 = time.perf_counter()
    ff = frame_features({n: images[n] for n in sub.names}, full_scales, sub, opt.sift, masks)
    timing["features_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # the tracks' sides pass the looser track_ratio (their cycle check and the geometry of three
    # views are what reject false matches); the pairwise matches, the ratio
    sides = match_all_pairs(ff, sub, opt.match, ratio=max(opt.match.ratio, opt.match.track_ratio))
    pairs = [p.passing(opt.match.ratio) for p in sides]
    timing["matching_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if len(sub) >= 3 and opt.match.close_cycles:
        sides = sides + closing_matches(sides, ff.features, ff.normalized, list(sub), opt.match)
    tracks = build_tracks(sides, [len(f) for f in ff.features]) if len(sub) >= 3 else None
    n_resolved = 0
    if tracks is not None and opt.match.resolve_inconsistent and tracks.inconsistent:
        extra = resolve_inconsistent(tracks.inconsistent, sides, ff.features, ff.normalized, list(sub),
                                     opt.clean.max_reproj_px)
        n_resolved = len(extra)
        tracks.features = np.vstack([tracks.features, extra])
        tracks.rejected["inconsistent"] -= n_resolved
    timing["triplets_s"] = time.perf_counter() - t0
    V = len(sub)
    n_cam = len(rig)

    t0 = time.perf_counter()
    # pairwise: one two-view point per match of every pair
    uv_p, xn_p, inten_p, bits_p = [], [], [], []
    for p in pairs:
        n = len(p)
        uv = np.full((n, V, 2), np.nan)
        xn = np.full((n, V, 2), np.nan)
        uv[:, p.i] = ff.features[p.i].xy[p.idx_i]
        uv[:, p.j] = ff.features[p.j].xy[p.idx_j]
        xn[:, p.i] = ff.normalized[p.i][p.idx_i]
        xn[:, p.j] = ff.normalized[p.j][p.idx_j]
        uv_p.append(uv)
        xn_p.append(xn)
        inten_p.append(0.5 * (ff.features[p.i].intensity[p.idx_i] + ff.features[p.j].intensity[p.idx_j]))
        bits_p.append(np.full(n, (1 << present[p.i]) | (1 << present[p.j]), dtype=np.uint32))
    cat = (lambda a, shape: np.concatenate(a) if a else np.zeros(shape))
    uv_p, xn_p = cat(uv_p, (0, V, 2)), cat(xn_p, (0, V, 2))
    inten_p, bits_p = cat(inten_p, (0,)), cat(bits_p, (0,)).astype(np.uint32)
    X_p = triangulate(xn_p, list(sub))

    # triplet: cycle-consistent tracks
    if tracks is not None and len(tracks):
        F = tracks.features
        seen = F >= 0
        uv_t = track_values(F, [f.xy for f in ff.features])
        xn_t = track_values(F, ff.normalized)
        inten_t = np.zeros(len(F))
        for v in range(V):
            s = seen[:, v]
            inten_t[s] += ff.features[v].intensity[F[s, v]]
        inten_t /= seen.sum(axis=1)
        bits_t = (seen * (1 << np.array(present, dtype=np.int64))[None, :]).sum(axis=1).astype(np.uint32)
    else:
        uv_t = xn_t = np.zeros((0, V, 2))
        inten_t, bits_t = np.zeros(0), np.zeros(0, np.uint32)
    X_t = triangulate(xn_t, list(sub))
    timing["triangulation_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    cams = list(sub)
    pw, pw_stats, _ = _cloud(X_p, uv_p, inten_p, cams, bits_p, opt.clean, opt.match.depth_range_m)
    tr, tr_stats, tr_keep = _cloud(X_t, uv_t, inten_t, cams, bits_t, opt.clean, opt.match.depth_range_m)
    timing["cleaning_s"] = time.perf_counter() - t0
    n_matches = {f"{sub[p.i].name}-{sub[p.j].name}": len(p) for p in pairs}
    in_tracks = 0
    strict = np.zeros(0, bool)   # tracks every side of which is a pairwise match (the paper's triplets)
    if tracks is not None and len(tracks):
        F = tracks.features
        strict = np.ones(len(F), bool)
        for p in pairs:   # pairwise matches both of whose features lie in one track
            both = (F[:, p.i] >= 0) & (F[:, p.j] >= 0)
            n_j = len(ff.features[p.j])
            match_keys = p.idx_i.astype(np.int64) * n_j + p.idx_j
            track_keys = F[both, p.i] * n_j + F[both, p.j]
            in_tracks += int(np.isin(match_keys, track_keys).sum())
            strict[both] &= np.isin(track_keys, match_keys)
    # the matching noise from the paper's triplets only: closed and looser sides carry
    # correspondences a little off, which the noise-driven estimates (area SIMEX) must not take in
    strict_kept = strict[tr_keep] if len(strict) else np.zeros(0, bool)
    noise = matching_noise_px(tr.reproj_px[strict_kept].astype(float) ** 2 * tr.n_views[strict_kept],
                              tr.n_views[strict_kept].astype(int)) if strict_kept.sum() >= NOISE_MIN_TRIPLETS else None
    meta = {
        "cameras_used": sub.names,
        "cameras_missing": [cam.name for cam in rig if cam.name not in images],
        "n_features": {f.camera: len(f) for f in ff.features},
        "n_matches": n_matches,
        "n_tracks": 0 if tracks is None else len(tracks),
        "tracks_rejected": {} if tracks is None else tracks.rejected,
        "tracks_from_inconsistent": n_resolved,
        "track_sides": int(sum(len(p) for p in sides)),
        "pairwise_matches_in_tracks": in_tracks,
        "share_of_pairwise_in_triplets": in_tracks / max(1, sum(n_matches.values())),
        "matching_noise_px": noise, "matching_noise_triplets": int(strict_kept.sum()),
        "pairwise": pw_stats,
        "triplet": tr_stats,
        "timing_s": timing,
        "n_cameras_rig": n_cam,
    }
    return FrameClouds(frame=-1, clouds={"pairwise": pw, "triplet": tr}, meta=meta)


def finest_octave_tracks(tracks: np.ndarray, features: list[Features], limit_px: float) -> np.ndarray:
    """Mask of the tracks (n, V) of feature indices (-1 = not seen) whose keypoints in every view
    that sees them are smaller than limit_px."""
    fine = np.ones(len(tracks), bool)
    for v, f in enumerate(features):
        seen = tracks[:, v] >= 0
        fine[seen] &= f.size[tracks[seen, v]] < limit_px
    return fine
