"""Multi-view tracks from pairwise matches, with the paper's cycle-consistency check.

Paper 001, Sec. IV.C: three pairwise matches form a triplet only if following them 1->2->3->1
leads back to the same feature. For N cameras the same test reads: in the graph whose nodes
are (camera, feature) and whose edges are the pairwise matches, a connected component holding
two features of one camera is inconsistent and rejected whole; in a consistent component, a
view confirmed by a single match (a dead end, no cycle through it) is pruned repeatedly; what
remains with three or more views is a cycle-consistent track. For three cameras this is
exactly the paper's triplet. The inconsistent components are returned too: core.reconstruction.track_resolution
keeps the one track of such a component that a single point explains.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .matching import PairMatches


@dataclass
class Tracks:
    """features[t, c]: feature index of track t in camera c, -1 where the camera has none."""

    features: np.ndarray
    rejected: dict[str, int] = field(default_factory=dict)
    inconsistent: list[np.ndarray] = field(default_factory=list)   # per rejected component: (m, 2) camera, feature

    def __len__(self) -> int:
        return len(self.features)

    @property
    def n_views(self) -> np.ndarray:
        return (self.features >= 0).sum(axis=1)


def track_values(F: np.ndarray, per_view: list[np.ndarray]) -> np.ndarray:
    """(n, V, d): per_view[v] (m_v, d), one row per feature of camera v, at the tracks' features
    F (n, V) of feature indices; NaN where a view does not see the track."""
    out = np.full((len(F), len(per_view), per_view[0].shape[1]), np.nan)
    for v, values in enumerate(per_view):
        s = F[:, v] >= 0
        out[s, v] = values[F[s, v]]
    return out


def _in_triangles(u: np.ndarray, v: np.ndarray, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """The edges (u, v) that close a cycle of three matches (the paper's triplet test). With
    four or more cameras a false match elsewhere joins true points' components into one that
    holds two features of a camera, and the whole component would be lost; a false match rarely
    closes a triangle. With three cameras the 2-core below is the same test."""
    A = coo_matrix((np.ones(len(u)), (u, v)), shape=(n_nodes, n_nodes)).tocsr()
    A = ((A + A.T) > 0).astype(np.int32)
    common = A @ A                                     # paths of two matches between the ends
    keep = np.asarray(common[u, v]).ravel() > 0
    return u[keep], v[keep]


def build_tracks(pairs: list[PairMatches], n_features: list[int], min_views: int = 3) -> Tracks:
    n_cam = len(n_features)
    offsets = np.concatenate([[0], np.cumsum(n_features)]).astype(np.int64)
    n_nodes = int(offsets[-1])
    rejected = {"inconsistent": 0, "no_cycle": 0}
    if n_nodes == 0 or not any(len(p) for p in pairs):
        return Tracks(np.zeros((0, n_cam), dtype=np.int64), rejected)
    u = np.concatenate([offsets[p.i] + p.idx_i for p in pairs]).astype(np.int64)
    v = np.concatenate([offsets[p.j] + p.idx_j for p in pairs]).astype(np.int64)
    edge = np.unique(np.minimum(u, v) * n_nodes + np.maximum(u, v))   # one edge per matched pair of features
    u, v = edge // n_nodes, edge % n_nodes
    if n_cam > 3:
        u, v = _in_triangles(u, v, n_nodes)
        if len(u) == 0:
            return Tracks(np.zeros((0, n_cam), dtype=np.int64), rejected)
    graph = coo_matrix((np.ones(len(u)), (u, v)), shape=(n_nodes, n_nodes)).tocsr()
    _, label = connected_components(graph, directed=False)
    used = np.zeros(n_nodes, bool)
    used[u] = True
    used[v] = True
    nodes = np.nonzero(used)[0]
    camera_of = np.searchsorted(offsets, nodes, side="right") - 1
    order = np.argsort(label[nodes], kind="stable")
    nodes, camera_of = nodes[order], camera_of[order]
    comp = label[nodes]
    first = np.r_[True, comp[1:] != comp[:-1]]
    group = np.cumsum(first) - 1                       # component of each node, 0.. in label order
    size = np.bincount(group)
    # distinct cameras per component: a component holding two features of one camera is inconsistent
    pair_key = np.unique(group * n_cam + camera_of)
    n_distinct = np.bincount(pair_key // n_cam, minlength=len(size))
    candidate = size >= min_views                      # a two-view component is a pairwise match
    consistent = candidate & (n_distinct == size)
    bad = candidate & ~consistent
    rejected["inconsistent"] = int(bad.sum())
    in_bad = bad[group]
    cuts = np.flatnonzero(first[in_bad])[1:]
    inconsistent = np.split(np.column_stack([camera_of[in_bad], nodes[in_bad] - offsets[camera_of[in_bad]]]), cuts) \
        if in_bad.any() else []

    # in the consistent components, views confirmed by a single match are pruned repeatedly (the
    # 2-core); every edge of a node lies inside its component, so this runs on all of them at once
    alive = np.zeros(n_nodes, bool)
    alive[nodes[consistent[group]]] = True
    while True:
        both = alive[u] & alive[v]
        degree = np.bincount(u[both], minlength=n_nodes) + np.bincount(v[both], minlength=n_nodes)
        dead = alive & (degree < 2)
        if not dead.any():
            break
        alive &= ~dead
    kept = np.bincount(group, weights=alive[nodes], minlength=len(size)).astype(int)
    track = consistent & (kept >= min_views)
    rejected["no_cycle"] = int((consistent & ~track).sum())
    row_of = np.cumsum(track) - 1
    sel = alive[nodes] & track[group]
    feats = np.full((int(track.sum()), n_cam), -1, dtype=np.int64)
    feats[row_of[group[sel]], camera_of[sel]] = nodes[sel] - offsets[camera_of[sel]]
    return Tracks(feats, rejected, inconsistent)
