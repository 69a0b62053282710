"""Closing the third side of a cycle: the match of two features that are each matched to the
same feature of a third camera, where the pair's own matching found none.

The ratio test compares the best candidate along the whole epipolar segment with the second
best, so on repetitive fabric texture it rejects many true matches. When a feature of camera i
and one of camera j are both matched to one feature of camera k, the point is pinned down to
where two epipolar lines cross; what is left to check of the i-j side is that the two agree
with the calibrated i-j geometry (Sampson distance within the matching gate) and look alike
(descriptor distance within MatchOptions.max_descriptor_distance). Cycles closed this way form
tracks like any other (core.reconstruction.feature_tracks), and the cleaning's reprojection limit applies to them in
every view; they are not pairwise matches (the pairwise cloud and the match counts leave them out).
"""
from __future__ import annotations

import numpy as np

from .matching import MatchOptions, PairMatches, sampson_px


def _lookup(pairs: dict, a: int, b: int, n_a: int) -> np.ndarray:
    """Per feature of camera a: the feature of camera b it is matched to, -1 if none."""
    out = np.full(n_a, -1, dtype=np.int64)
    p = pairs.get((min(a, b), max(a, b)))
    if p is not None and len(p):
        src, dst = (p.idx_i, p.idx_j) if p.i == a else (p.idx_j, p.idx_i)
        out[src] = dst
    return out


def _one_to_one(a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Mask of the candidate pairs whose features appear in no other candidate pair."""
    _, ia, na = np.unique(a, return_inverse=True, return_counts=True)
    _, ic, nc = np.unique(c, return_inverse=True, return_counts=True)
    return (na[ia] == 1) & (nc[ic] == 1)


def closing_matches(pairs: list[PairMatches], features: list, normalized: list[np.ndarray], cameras: list,
                    options: MatchOptions, gate_px: float | None = None) -> list[PairMatches]:
    """Per camera pair (i, j) of `pairs`, the matches that close a cycle i-k-j through any third
    camera k; features already matched in the pair are left alone (a cycle through them is either
    closed already or inconsistent)."""
    gate = options.gate_px if gate_px is None else gate_px
    by_pair = {(min(p.i, p.j), max(p.i, p.j)): p for p in pairs}
    n = [len(x) for x in normalized]
    views = sorted({v for p in pairs for v in (p.i, p.j)})
    out = []
    for p in pairs:
        i, j = p.i, p.j
        taken_i = _lookup(by_pair, i, j, n[i]) >= 0
        taken_j = _lookup(by_pair, j, i, n[j]) >= 0
        cand_a, cand_c = [], []
        for k in views:
            if k in (i, j):
                continue
            ik, kj = _lookup(by_pair, i, k, n[i]), _lookup(by_pair, k, j, n[k])
            a = np.nonzero(ik >= 0)[0]
            c = kj[ik[a]]
            ok = c >= 0
            a, c = a[ok], c[ok]
            ok = ~taken_i[a] & ~taken_j[c]
            cand_a.append(a[ok])
            cand_c.append(c[ok])
        a = np.concatenate(cand_a) if cand_a else np.zeros(0, np.int64)
        c = np.concatenate(cand_c) if cand_c else np.zeros(0, np.int64)
        if len(a):
            key = np.unique(a * n[j] + c)          # the same closure through several cameras once
            a, c = key // n[j], key % n[j]
            keep = _one_to_one(a, c)
            a, c = a[keep], c[keep]
        if len(a):
            dist = np.sqrt(np.maximum(2.0 - 2.0 * np.einsum("ij,ij->i", features[i].descriptors[a],
                                                             features[j].descriptors[c]), 0.0))
            s = sampson_px(cameras[i], cameras[j], normalized[i][a], normalized[j][c])
            keep = (dist <= options.max_descriptor_distance) & (s <= gate)
            a, c, dist, s = a[keep], c[keep], dist[keep], s[keep]
        else:
            dist = s = np.zeros(0)
        out.append(PairMatches(i, j, a.astype(int), c.astype(int), dist, s))
    return out
