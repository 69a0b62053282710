"""Multi-view tracks from pairwise matches, with the paper's cycle-consistency check.

Paper 001, Sec. IV.C: three pairwise matches form a triplet only if following them 1->2->3->1
leads back to the same feature. For N cameras the same test reads: in the graph whose nodes
are (camera, feature) and whose edges are the pairwise matches, a connected component holding
two features of one camera is inconsistent and rejected whole; in a consistent component, a
view confirmed by a single match (a dead end, no cycle through it) is pruned repeatedly; what
remains with three or more views is a cycle-consistent track. For three cameras this is
exactly the paper's triplet.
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

    def __len__(self) -> int:
        return len(self.features)

    @property
    def n_views(self) -> np.ndarray:
        return (self.features >= 0).sum(axis=1)


def build_tracks(pairs: list[PairMatches], n_features: list[int], min_views: int = 3) -> Tracks:
    n_cam = len(n_features)
    offsets = np.concatenate([[0], np.cumsum(n_features)]).astype(np.int64)
    n_nodes = int(offsets[-1])
    rejected = {"inconsistent": 0, "no_cycle": 0}
    if n_nodes == 0 or not any(len(p) for p in pairs):
        return Tracks(np.zeros((0, n_cam), dtype=np.int64), rejected)
    u = np.concatenate([offsets[p.i] + p.idx_i for p in pairs])
    v = np.concatenate([offsets[p.j] + p.idx_j for p in pairs])
    graph = coo_matrix((np.ones(len(u)), (u, v)), shape=(n_nodes, n_nodes)).tocsr()
    _, label = connected_components(graph, directed=False)
    used = np.zeros(n_nodes, bool)
    used[u] = True
    used[v] = True
    nodes = np.nonzero(used)[0]
    camera_of = np.searchsorted(offsets, nodes, side="right") - 1
    comp = label[nodes]
    order = np.argsort(comp, kind="stable")
    nodes, camera_of, comp = nodes[order], camera_of[order], comp[order]
    starts = np.nonzero(np.r_[True, comp[1:] != comp[:-1]])[0]
    ends = np.r_[starts[1:], len(comp)]

    degree = np.zeros(n_nodes, dtype=np.int64)
    np.add.at(degree, u, 1)
    np.add.at(degree, v, 1)
    tracks = []
    sym = graph + graph.T
    for s, e in zip(starts, ends):
        cams = camera_of[s:e]
        if e - s < min_views:
            continue  # a two-view component is a pairwise match, not a candidate track
        if len(np.unique(cams)) != e - s:
            rejected["inconsistent"] += 1
            continue
        members = nodes[s:e]
        # every edge of a member lies inside its component, so the global degree is the track's
        keep = members if np.all(degree[members] >= 2) else _prune(sym, members)
        if len(keep) < min_views:
            rejected["no_cycle"] += 1
            continue
        row = np.full(n_cam, -1, dtype=np.int64)
        kc = np.searchsorted(offsets, keep, side="right") - 1
        row[kc] = keep - offsets[kc]
        tracks.append(row)
    feats = np.array(tracks, dtype=np.int64).reshape(-1, n_cam)
    return Tracks(feats, rejected)


def _prune(sym, members: np.ndarray) -> np.ndarray:
    """Remove views with fewer than two matches inside the track until none is left."""
    sub = sym[members][:, members].toarray() > 0
    alive = np.ones(len(members), bool)
    while True:
        deg = (sub & alive[None, :] & alive[:, None]).sum(axis=1)
        dead = alive & (deg < 2)
        if not dead.any():
            return members[alive]
        alive &= ~dead
