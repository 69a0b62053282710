"""Pairwise feature matching guided by the calibrated rig (paper 001, Sec. IV.C).

For a feature of camera i, its match in camera j can only lie on the segment of the epipolar
line between the projections of the feature's ray at the nearest and farthest depth the user
allows. Candidates are the features of j within `gate_px` of that segment, so repetitive
fabric texture elsewhere in the image never competes. They are found by a sweep over the
pair's rectified rows (features of j sorted by rectified y, a row band per feature of i, then
the exact distance test), or, where the baseline points near an optical axis and rectification
fails, by k-d tree queries along the segment; both give the same pairs (tests). Among the
candidates: Lowe's ratio test (in both directions), mutual best match, and a Sampson-distance
gate on the undistorted image coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.camera import Camera


@dataclass
class MatchOptions:
    ratio: float = 0.85                   # Lowe ratio on RootSIFT distances, among epipolar candidates
    track_ratio: float = 1.0              # the same for the sides of tracks (1: none, mutual best only): their
                                          # cycle check and the geometry of three views reject false matches
    max_descriptor_distance: float = 0.75  # a lone candidate must at least be this similar
    gate_px: float = 2.0                  # Sampson distance, pixels
    depth_range_m: tuple[float, float] = (5.0, 1000.0)  # along camera i's axis
    piece_px: float = 24.0                # epipolar segment pieces per k-d tree query
    close_cycles: bool = True             # the clouds' tracks: close a cycle's missing side (core.reconstruction.cycle_closing)
    resolve_inconsistent: bool = True     # the clouds' tracks: keep the best-fitting track of an inconsistent
                                          # component (core.reconstruction.track_resolution)


@dataclass
class PairMatches:
    i: int
    j: int
    idx_i: np.ndarray       # (n,) feature indices in camera i
    idx_j: np.ndarray
    distance: np.ndarray    # descriptor distance
    sampson_px: np.ndarray
    ratio: np.ndarray | None = None   # best / second-best distance, the larger of both directions (0: alone)

    def __len__(self) -> int:
        return len(self.idx_i)

    def passing(self, ratio: float) -> "PairMatches":
        """The matches whose ratio is below `ratio`."""
        keep = self.ratio < ratio
        return PairMatches(self.i, self.j, self.idx_i[keep], self.idx_j[keep], self.distance[keep],
                           self.sampson_px[keep], self.ratio[keep])


def normalized(cam: Camera, xy: np.ndarray) -> np.ndarray:
    """Distorted pixels -> undistorted normalized coordinates (NaN where the model does not invert)."""
    return cam.undistort_normalized(cam.pixels_to_normalized(xy))


def relative_pose(ci: Camera, cj: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with X_j = R X_i + t (camera frames)."""
    R = cj.R @ ci.R.T
    return R, cj.t - R @ ci.t


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def sampson_px(ci: Camera, cj: Camera, xn_i: np.ndarray, xn_j: np.ndarray) -> np.ndarray:
    """First-order geometric epipolar error of normalized correspondences, in pixels of the
    cameras' mean focal length (each image's error scaled by its own focal length)."""
    R, t = relative_pose(ci, cj)
    E = _skew(t) @ R
    fi, fj = 0.5 * (ci.fx + ci.fy), 0.5 * (cj.fx + cj.fy)
    a = np.column_stack([xn_i, np.ones(len(xn_i))])
    b = np.column_stack([xn_j, np.ones(len(xn_j))])
    Ea = a @ E.T          # epipolar lines in j
    Eb = b @ E            # epipolar lines in i
    num = np.einsum("ij,ij->i", b, Ea)
    den = (Ea[:, 0] ** 2 + Ea[:, 1] ** 2) * fj ** -2 + (Eb[:, 0] ** 2 + Eb[:, 1] ** 2) * fi ** -2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-300))


def _segments(ci: Camera, cj: Camera, xn_i: np.ndarray, depth_range) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per feature of i: ends of its ray's image in j (ideal pixels of j) and whether any part
    of the depth range lies in front of camera j."""
    R, t = relative_pose(ci, cj)
    d = np.column_stack([xn_i, np.ones(len(xn_i))]) @ R.T       # ray direction in j per unit depth in i
    z0, z1 = depth_range
    eps = 1e-6
    # depth in j must be positive: d_z z + t_z > 0
    dz = d[:, 2]
    lo = np.full(len(d), z0, dtype=float)
    hi = np.full(len(d), z1, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_zero = -t[2] / dz
    front_after = dz > 0
    lo = np.where(front_after, np.maximum(lo, z_zero + eps), lo)
    hi = np.where(~front_after & (dz < 0), np.minimum(hi, z_zero - eps), hi)
    valid = (hi > lo) & np.isfinite(lo) & np.isfinite(hi)

    def ends(z):
        p = d * z[:, None] + t
        return np.column_stack([p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]])

    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = ends(np.where(valid, lo, 1.0)), ends(np.where(valid, hi, 2.0))
    K = np.array([[cj.fx, cj.skew], [0.0, cj.fy]])
    c = np.array([cj.cx, cj.cy])
    return a @ K.T + c, b @ K.T + c, valid & np.all(np.isfinite(a), 1) & np.all(np.isfinite(b), 1)


def clip_segments(a: np.ndarray, b: np.ndarray, valid: np.ndarray, lo, hi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The segments a-b clipped to the box lo..hi (Liang-Barsky); a segment missing the box
    becomes invalid. Whatever the rig's geometry, a clipped segment is at most the box's
    diagonal long, so the search along it has bounded cost: a far depth seen past an epipole
    projects thousands of image widths away."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = b - a
    t0 = np.zeros(len(a))
    t1 = np.ones(len(a))
    keep = valid & np.all(np.isfinite(a), 1) & np.all(np.isfinite(b), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(2):
            for p, q in ((-d[:, axis], a[:, axis] - lo[axis]), (d[:, axis], hi[axis] - a[:, axis])):
                parallel = p == 0
                keep &= ~(parallel & (q < 0))
                r = q / p
                t0 = np.where(~parallel & (p < 0), np.maximum(t0, r), t0)
                t1 = np.where(~parallel & (p > 0), np.minimum(t1, r), t1)
    keep &= t0 <= t1
    t0, t1 = np.where(keep, t0, 0.0), np.where(keep, t1, 1.0)
    a_new = np.where(keep[:, None], a + t0[:, None] * d, a)
    b_new = np.where(keep[:, None], a + t1[:, None] * d, b)
    return a_new, b_new, keep


def _within_gate(pix_j: np.ndarray, a: np.ndarray, b: np.ndarray, ii: np.ndarray, jj: np.ndarray,
                 gate: float) -> tuple[np.ndarray, np.ndarray]:
    """The candidate pairs (sorted, once each) whose feature of j lies within `gate` of i's segment."""
    if len(ii) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    key = np.unique(ii.astype(np.int64) * len(pix_j) + jj)
    ii, jj = key // len(pix_j), key % len(pix_j)
    p = pix_j[jj] - a[ii]
    s = b[ii] - a[ii]
    u = np.clip(np.einsum("ij,ij->i", p, s) / np.maximum(np.einsum("ij,ij->i", s, s), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(p - u[:, None] * s, axis=1)
    keep = dist <= gate
    return ii[keep].astype(int), jj[keep].astype(int)


def _candidates(pix_j: np.ndarray, tree: cKDTree, a: np.ndarray, b: np.ndarray, valid: np.ndarray,
                gate: float, piece: float) -> tuple[np.ndarray, np.ndarray]:
    """All (feature of i, feature of j) pairs with j's feature within `gate` of i's segment:
    k-d tree queries along the segment (any rig geometry), KD_OWNER_CHUNK features of i at a
    time (a wide gate's hit lists are Python lists: memory)."""
    idx_all = np.nonzero(valid)[0]
    out_i, out_j = [], []
    for s in range(0, len(idx_all), KD_OWNER_CHUNK):   # ascending owners: the results concatenate sorted
        ci_, cj_ = _candidates_of(pix_j, tree, a, b, idx_all[s: s + KD_OWNER_CHUNK], gate, piece)
        out_i.append(ci_)
        out_j.append(cj_)
    if not out_i:
        return np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(out_i), np.concatenate(out_j)


def _candidates_of(pix_j: np.ndarray, tree: cKDTree, a: np.ndarray, b: np.ndarray, idx: np.ndarray,
                   gate: float, piece: float) -> tuple[np.ndarray, np.ndarray]:
    """_candidates for the features idx of i."""
    seg = b[idx] - a[idx]
    length = np.linalg.norm(seg, axis=1)
    n_piece = np.maximum(1, np.ceil(length / piece)).astype(int)
    owner = np.repeat(idx, n_piece)
    k = np.arange(len(owner)) - np.repeat(np.cumsum(n_piece) - n_piece, n_piece)
    frac = (k + 0.5) / np.repeat(n_piece, n_piece)
    centres = np.repeat(a[idx], n_piece, axis=0) + frac[:, None] * np.repeat(seg, n_piece, axis=0)
    radius = np.repeat(length / n_piece / 2 + gate, n_piece)
    hits = tree.query_ball_point(centres, radius, return_sorted=False)
    counts = np.fromiter((len(h) for h in hits), dtype=int, count=len(hits))
    if counts.sum() == 0:
        return np.zeros(0, int), np.zeros(0, int)
    ii = np.repeat(owner, counts)
    jj = np.concatenate([np.asarray(h, dtype=int) for h in hits if len(h)])
    return _within_gate(pix_j, a, b, ii, jj, gate)


# the baseline must be at least this far (degrees) from both optical axes for the rectified search:
# nearer, the epipoles come into view and rectification stretches the image without bound
RECTIFY_MIN_BASELINE_ANGLE_DEG = 45.0
RECTIFY_CHUNK = 4_000_000   # candidate pairs expanded at once (memory)
DESCRIPTOR_CHUNK = 500_000  # candidate pairs whose descriptors are gathered at once (2 x 256 MiB)
KD_OWNER_CHUNK = 4096       # features of i whose k-d tree candidates are found at once


def rectifying_rotations(ci: Camera, cj: Camera) -> tuple[np.ndarray, np.ndarray] | None:
    """Rotations (M_i, M_j) of camera i's and j's frames into one frame whose x axis is the
    baseline, so that corresponding rays have the same y/z there (epipolar lines are its rows);
    None when the baseline is within RECTIFY_MIN_BASELINE_ANGLE_DEG of either optical axis."""
    baseline = ci.R @ (cj.center - ci.center)          # in i's frame
    norm = np.linalg.norm(baseline)
    if not norm > 0:
        return None
    e1 = baseline / norm
    j_to_i = ci.R @ cj.R.T
    limit = np.cos(np.radians(RECTIFY_MIN_BASELINE_ANGLE_DEG))
    if abs(e1[2]) > limit or abs(e1 @ j_to_i[:, 2]) > limit:
        return None
    e2 = np.cross(np.array([0.0, 0.0, 1.0]) + j_to_i[:, 2], e1)
    if not np.linalg.norm(e2) > 1e-6:   # the axes' mean along the baseline, or opposed axes
        return None
    e2 /= np.linalg.norm(e2)
    M = np.stack([e1, e2, np.cross(e1, e2)])
    return M, M @ j_to_i


def _rectified(M: np.ndarray, xn: np.ndarray) -> np.ndarray:
    """Normalized coordinates -> rectified ones (NaN where the ray leaves the rectified frame's front)."""
    w = np.column_stack([xn, np.ones(len(xn))]) @ M.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = w[:, :2] / w[:, 2:3]
    out[~(w[:, 2] > 0.1 * np.linalg.norm(w, axis=1))] = np.nan
    return out


def _rectified_gain(M: np.ndarray, cam: Camera, xn: np.ndarray) -> float:
    """Largest factor by which the rectified coordinates of camera `cam` change per pixel of it
    (largest singular value of the map's Jacobian) at the given points (NaN where the map is
    undefined there)."""
    w = np.column_stack([xn, np.ones(len(xn))]) @ M.T
    d = np.empty((len(xn), 2, 2))
    for a in range(2):
        for k in range(2):
            d[:, a, k] = (M[a, k] * w[:, 2] - w[:, a] * M[2, k]) / w[:, 2] ** 2
    Kinv = np.linalg.inv(np.array([[cam.fx, cam.skew], [0.0, cam.fy]]))
    return float(np.nanmax(np.linalg.norm(d @ Kinv, ord=2, axis=(1, 2)))) if len(xn) else 0.0


def _candidates_rectified(ci: Camera, cj: Camera, rot: tuple[np.ndarray, np.ndarray], xn_i: np.ndarray,
                          xn_j: np.ndarray, ok_j: np.ndarray, pix_j: np.ndarray, a: np.ndarray, b: np.ndarray,
                          valid: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The same pairs as _candidates, found as the features of j in i's rectified row band (a
    sorted sweep, no per-feature queries): every feature within `gate` pixels of the segment is
    within gate x (the map's largest gain) of it in rectified coordinates, and the exact test
    follows. None when some point leaves the rectified frame (then _candidates is used)."""
    M_i, M_j = rot
    ri = _rectified(M_i, np.where(valid[:, None], xn_i, 0.0))
    rj = _rectified(M_j, np.where(ok_j[:, None], xn_j, 0.0))
    ends = [_rectified(M_j, cj.pixels_to_normalized(np.where(valid[:, None], e, 0.0))) for e in (a, b)]
    if np.isnan(ri[valid]).any() or np.isnan(rj[ok_j]).any() or any(np.isnan(e[valid]).any() for e in ends):
        return None
    idx_j = np.nonzero(ok_j)[0]
    # the map's gain over every place a feature and its nearest segment point can be (within the
    # gate of a feature): the features and a grid over the image grown by the gate
    u, v = np.meshgrid(np.linspace(-gate, cj.width + gate, 17), np.linspace(-gate, cj.height + gate, 17))
    places = np.vstack([xn_j[idx_j], cj.pixels_to_normalized(np.column_stack([u.ravel(), v.ravel()]))])
    if np.isnan(_rectified(M_j, places)).any():
        return None
    tol = 1.1 * gate * _rectified_gain(M_j, cj, places) + 1e-12
    order = idx_j[np.argsort(rj[idx_j, 1], kind="stable")]
    y_sorted = rj[order, 1]
    idx = np.nonzero(valid)[0]
    lo = np.searchsorted(y_sorted, ri[idx, 1] - tol, side="left")
    hi = np.searchsorted(y_sorted, ri[idx, 1] + tol, side="right")
    x_lo = np.minimum(ends[0][idx, 0], ends[1][idx, 0]) - tol
    x_hi = np.maximum(ends[0][idx, 0], ends[1][idx, 0]) + tol
    counts = hi - lo
    cum = np.cumsum(counts)
    out_i, out_j = [], []
    start = 0
    while start < len(idx):        # owners in chunks of about RECTIFY_CHUNK candidate pairs
        before = cum[start - 1] if start else 0
        end = max(int(np.searchsorted(cum, before + RECTIFY_CHUNK, side="right")), start + 1)
        c = counts[start:end]
        owner = np.repeat(np.arange(start, end), c)
        offset = np.arange(len(owner)) - np.repeat(np.cumsum(c) - c, c)
        jj = order[lo[owner] + offset]
        x = rj[jj, 0]
        keep = (x >= x_lo[owner]) & (x <= x_hi[owner])
        # the exact test per chunk: the band holds several times the pairs within the gate (memory);
        # the chunks' owners ascend, so their sorted results concatenate sorted
        ci_, cj_ = _within_gate(pix_j, a, b, idx[owner[keep]], jj[keep], gate)
        out_i.append(ci_)
        out_j.append(cj_)
        start = end
    ii = np.concatenate(out_i) if out_i else np.zeros(0, int)
    jj = np.concatenate(out_j) if out_j else np.zeros(0, int)
    return ii, jj


def _descriptor_distances(desc_i: np.ndarray, desc_j: np.ndarray, ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
    """Distances of the unit RootSIFT descriptors of the pairs (ii, jj), gathered in chunks:
    a wide gate at 4K gives tens of millions of candidates, whose gathered descriptors at once
    would take tens of GiB."""
    dist = np.empty(len(ii), dtype=np.result_type(desc_i.dtype, desc_j.dtype))
    for s in range(0, len(ii), DESCRIPTOR_CHUNK):
        e = s + DESCRIPTOR_CHUNK
        dot = np.einsum("ij,ij->i", desc_i[ii[s:e]], desc_j[jj[s:e]])
        dist[s:e] = np.sqrt(np.maximum(2.0 - 2.0 * dot, 0.0))
    return dist


def _best_two(owner: np.ndarray, dist: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per owner (0..n-1): index (into the pair list) of the best pair (of equal distances the
    first), best and second-best distance. One stable sort by owner, then minima per group."""
    best = np.full(n, -1, dtype=int)
    d1 = np.full(n, np.inf)
    d2 = np.full(n, np.inf)
    if len(owner) == 0:
        return best, d1, d2
    order = np.argsort(owner, kind="stable")
    o, d = owner[order], dist[order]
    first = np.r_[True, o[1:] != o[:-1]]
    starts = np.flatnonzero(first)
    group = np.cumsum(first) - 1
    low = np.minimum.reduceat(d, starts)
    at_low = np.flatnonzero(d == low[group])
    best_pos = at_low[np.r_[True, group[at_low][1:] != group[at_low][:-1]]]
    rest = d.copy()
    rest[best_pos] = np.inf
    best[o[starts]] = order[best_pos]
    d1[o[starts]] = low
    d2[o[starts]] = np.minimum.reduceat(rest, starts)
    return best, d1, d2


def match_pair(ci: Camera, cj: Camera, i: int, j: int, feat_i, feat_j, xn_i: np.ndarray, xn_j: np.ndarray,
               options: MatchOptions, gate_px: float | None = None, ratio: float | None = None) -> PairMatches:
    """Matches between two cameras' features (xn_*: their undistorted normalized coordinates);
    `ratio`: the ratio test's limit instead of options.ratio."""
    gate = options.gate_px if gate_px is None else gate_px
    limit = options.ratio if ratio is None else ratio
    empty = PairMatches(i, j, np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros(0), np.zeros(0))
    ok_i = np.all(np.isfinite(xn_i), 1)
    ok_j = np.all(np.isfinite(xn_j), 1)
    if ok_i.sum() == 0 or ok_j.sum() == 0:
        return empty
    pix_j = np.where(ok_j[:, None], cj.normalized_to_pixels(np.where(ok_j[:, None], xn_j, 0.0)), 1e12)
    a, b, valid = _segments(ci, cj, np.where(ok_i[:, None], xn_i, 0.0), options.depth_range_m)
    # only the part of a segment within the gate of some feature of j can give a candidate
    # (the nearest point of a segment to a feature lies within the gate of it): the box of j's
    # features grown by the gate holds every candidate
    box = pix_j[ok_j]
    a, b, valid = clip_segments(a, b, valid & ok_i, box.min(0) - gate - 1.0, box.max(0) + gate + 1.0)
    rot = rectifying_rotations(ci, cj)
    found = None if rot is None else _candidates_rectified(ci, cj, rot, xn_i, xn_j, ok_j, pix_j, a, b, valid, gate)
    ii, jj = found if found is not None else _candidates(pix_j, cKDTree(pix_j), a, b, valid, gate, options.piece_px)
    if len(ii) == 0:
        return empty
    dist = _descriptor_distances(feat_i.descriptors, feat_j.descriptors, ii, jj)
    best_i, d1_i, d2_i = _best_two(ii, dist, len(xn_i))
    best_j, d1_j, d2_j = _best_two(jj, dist, len(xn_j))
    pairs = best_i[best_i >= 0]
    mutual = best_j[jj[pairs]] == pairs
    pairs = pairs[mutual]
    a_idx, b_idx = ii[pairs], jj[pairs]
    d = dist[pairs]

    with np.errstate(divide="ignore", invalid="ignore"):
        # a lone candidate (no second one) has ratio 0; it must still be similar enough
        r = np.maximum(np.where(np.isfinite(d2_i[a_idx]), d1_i[a_idx] / d2_i[a_idx], 0.0),
                       np.where(np.isfinite(d2_j[b_idx]), d1_j[b_idx] / d2_j[b_idx], 0.0))
    keep = (r < limit) & (d <= options.max_descriptor_distance)
    a_idx, b_idx, d, r = a_idx[keep], b_idx[keep], d[keep], r[keep]
    s = sampson_px(ci, cj, xn_i[a_idx], xn_j[b_idx])
    keep = s <= gate
    return PairMatches(i, j, a_idx[keep], b_idx[keep], d[keep], s[keep], r[keep])
