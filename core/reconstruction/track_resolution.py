"""Tracks from inconsistent components, chosen by the geometry of all their views.

The cycle check (core.reconstruction.feature_tracks) rejects a connected component that holds two features of one
camera, e.g. a1-b2-c3-a1'. Most such components are one surface point whose match graph picked
up a second feature nearby (a duplicate keypoint, a neighbouring blob of the weave): one of
a1 and a1' is the point's image, the other is not. COLMAP keeps such points because it builds
tracks from any two matches and filters them by reprojection; here the component's candidate
tracks (at most one feature per camera, connected by matches, three views or more, in front of
every camera) are triangulated together, and of those within the cleaning's RMS reprojection
limit the one with the most views, then the smallest error, is kept, provided that no other
candidate that fits nearly as well (RMS under AMBIGUITY_FACTOR times the best's) puts the point
elsewhere (its point reprojects into the best's views beyond the limit): then two different
surface points explain the component equally, and neither is kept.

A kept track may be a chain (a1-b2-c3 whose cycle closed on a1' instead), which in a consistent
component would be pruned as having no cycle: here the cycle is there, and the geometry of all
the views decides which of its two ends in one camera the point is.
"""
from __future__ import annotations

import itertools

import numpy as np

from ..geometry.camera import Camera
from .matching import PairMatches
from .feature_tracks import track_values
from ..geometry.triangulation import depth_in_views, reprojection_px, rms_px, triangulate

AMBIGUITY_FACTOR = 2.0        # a rival this close in RMS reprojection competes with the best
RMS_FLOOR_PX = 0.05           # below this, differences in RMS are matching noise
MAX_COMPONENT_FEATURES = 12   # larger components are left rejected (their candidates multiply)


def _candidates(components: list[np.ndarray], n_cam: int) -> tuple[np.ndarray, np.ndarray]:
    """Every choice of at most one feature per camera, three views or more, of each component
    ((m, 2) arrays of camera, feature); returns tracks (n, V) and the component of each."""
    rows, owner = [], []
    for c, comp in enumerate(components):
        if len(comp) > MAX_COMPONENT_FEATURES:
            continue
        per_cam = [comp[comp[:, 0] == v, 1].tolist() + [-1] for v in range(n_cam)]
        for choice in itertools.product(*per_cam):
            if sum(f >= 0 for f in choice) >= 3:
                rows.append(choice)
                owner.append(c)
    return np.array(rows, dtype=np.int64).reshape(-1, n_cam), np.array(owner, dtype=np.int64)


def _connected(F: np.ndarray, sides: list[PairMatches], n_features: list[int]) -> np.ndarray:
    """Mask of the candidate tracks whose views are connected by matches in `sides`."""
    n, V = F.shape
    adj = np.zeros((n, V, V), bool)
    for p in sides:
        both = (F[:, p.i] >= 0) & (F[:, p.j] >= 0)
        keys = p.idx_i.astype(np.int64) * n_features[p.j] + p.idx_j
        hit = np.zeros(n, bool)
        hit[both] = np.isin(F[both, p.i] * n_features[p.j] + F[both, p.j], keys)
        adj[hit, p.i, p.j] = adj[hit, p.j, p.i] = True
    seen = F >= 0
    first = np.argmax(seen, axis=1)
    reach = np.zeros((n, V), bool)
    reach[np.arange(n), first] = True
    for _ in range(V - 1):
        reach |= np.einsum("nv,nvw->nw", reach, adj) > 0
    return np.all(reach == seen, axis=1)


def resolve_inconsistent(components: list[np.ndarray], sides: list[PairMatches], features: list,
                         normalized: list[np.ndarray], cams: list[Camera], max_reproj_px: float) -> np.ndarray:
    """One track (feature index per camera, -1 = none) for each inconsistent component that a
    single surface point explains (module docstring); (n, V)."""
    V = len(cams)
    F, owner = _candidates(components, V)
    if len(F):
        keep = _connected(F, sides, [len(f) for f in features])
        F, owner = F[keep], owner[keep]
    if len(F) == 0:
        return np.zeros((0, V), dtype=np.int64)
    seen = F >= 0
    xn = track_values(F, normalized)
    uv = track_values(F, [f.xy for f in features])
    X = triangulate(xn, cams)
    in_front = np.all(~seen | (depth_in_views(X, cams) > 0), axis=1)
    rms = np.where(in_front, rms_px(reprojection_px(X, uv, cams), seen), np.inf)
    views = seen.sum(axis=1)
    # by component; within it the candidates within the limit first, most views first, then the best fit
    order = np.lexsort((rms, -views, rms > max_reproj_px, owner))
    owner_sorted = owner[order]
    starts = np.flatnonzero(np.r_[True, owner_sorted[1:] != owner_sorted[:-1]])
    ends = np.r_[starts[1:], len(order)]
    out = []
    for s, e in zip(starts, ends):
        best = order[s]
        if rms[best] > max_reproj_px:
            continue
        rivals = order[s + 1:e]
        rivals = rivals[rms[rivals] < AMBIGUITY_FACTOR * max(rms[best], RMS_FLOOR_PX)]
        if len(rivals):
            # a rival's point seen from the best track's views: elsewhere -> a second surface point
            seen_from_best = reprojection_px(X[rivals], np.broadcast_to(uv[best], (len(rivals), V, 2)).copy(), cams)
            if np.any(rms_px(seen_from_best, np.isfinite(seen_from_best)) > max_reproj_px):
                continue
        out.append(F[best])
    return np.array(out, dtype=np.int64).reshape(-1, V)
