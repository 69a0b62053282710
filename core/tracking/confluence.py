"""The suspension lines' confluence, found from the footage: the point the canopy swings about,
and the pivot of the tilt (paper 001: tilt of the canopy axis, line confluence -> vent).

    convergence_point(gray) -> Convergence | None          one image
    estimate_confluence(rig, frame_images) -> ConfluenceEstimate   over frame sets, triangulated

In an uplook camera the suspension lines run from the skirt to the confluence in front of the
canopy, so their images are straight segments whose lines pass through the confluence's image,
whichever side is bright (LSD finds edges of either polarity). Each segment of a line votes
for the points near its line, weighted by its length (a Gaussian of the perpendicular distance,
3 px); the strongest vote is the convergence, refined by the weighted least-squares point of the
lines that pass within 2 sigma of it. The gore seams converge at the vent and vote too, but fewer
and shorter segments reach it, so the vote must be clearly the strongest (DOMINANCE over any
peak farther than PEAK_SEPARATION_PX) or the image gives no point. Across cameras the points
are triangulated with the track triangulation (the same reprojection gate); across frame sets
the median is the estimate (the confluence hangs from the vehicle that carries the cameras, so
it stays nearly put in the rig frame), its sigma the geometry at the views' disagreement (at
least MIN_VIEW_SIGMA_PX) with the frame sets' scatter (MAD / sqrt(n)) added.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry.camera import Rig

MIN_SEGMENT_FRACTION = 10 / 1280     # segments shorter than this share of the image width do not vote
VOTE_SIGMA_PX = 3.0
GRID_STEP_PX = 4.0
DOMINANCE = 2.0                      # the best vote over the best one farther than PEAK_SEPARATION_PX
PEAK_SEPARATION_PX = 12.0
MIN_LINES = 12                       # lines through the refined point
MAX_FRAME_SETS = 6                  # sampled over the take
COARSE_PEAKS = 6                     # the coarse vote's peaks measured finely
MIN_VIEW_SIGMA_PX = 1.0              # the convergence points' error per axis, at least (measured 0.1-2.5 px)


@dataclass
class Convergence:
    uv: np.ndarray           # pixel (first pixel centre at 0, 0)
    n_lines: int
    dominance: float         # its vote over the next peak's


@dataclass
class ConfluenceEstimate:
    xyz: np.ndarray | None           # world
    sigma_m: np.ndarray | None       # per axis: the views' disagreement through the geometry, and the scatter
    frame_sets: list = field(default_factory=list)      # those that gave a point
    per_frame: dict = field(default_factory=dict)       # k -> xyz
    reasons: dict = field(default_factory=dict)         # k -> why no point
    view_sigma_px: float | None = None                  # the error per view the sigma assumes

    def as_dict(self) -> dict:
        return {"xyz": None if self.xyz is None else self.xyz.tolist(),
                "sigma_m": None if self.sigma_m is None else self.sigma_m.tolist(),
                "view_sigma_px": self.view_sigma_px, "frame_sets": self.frame_sets,
                "reasons": {str(k): v for k, v in self.reasons.items()}}


def _to_8bit(gray: np.ndarray) -> np.ndarray:
    """The image stretched between its 1st and 99.5th percentiles: LSD's gradients then mean the
    same whatever the sensor's scale or which side is bright."""
    g = np.asarray(gray, np.float32)
    if g.ndim == 3:
        g = g.mean(axis=2)
    finite = g[np.isfinite(g)]
    if finite.size == 0:
        return np.zeros(g.shape, np.uint8)
    lo, hi = np.percentile(finite, [1.0, 99.5])
    return (np.clip((g - lo) / max(hi - lo, 1e-12), 0, 1) * 255).astype(np.uint8)


def _lines(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) normalised lines (a, b, c), a u + b v + c = 0, and their segments' lengths."""
    g8 = _to_8bit(gray)
    # LSD first scales the image by `scale`; below 1280 px wide thin lines need it enlarged
    scale = float(np.clip(1280 / g8.shape[1], 0.8, 2.0))
    found = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD, scale).detect(g8)[0]
    if found is None:
        return np.zeros((0, 3)), np.zeros(0)
    seg = found.reshape(-1, 4).astype(float)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    keep = length >= MIN_SEGMENT_FRACTION * g8.shape[1]
    seg, length = seg[keep], length[keep]
    ones = np.ones((len(seg), 1))
    ln = np.cross(np.hstack([seg[:, :2], ones]), np.hstack([seg[:, 2:], ones]))
    ln /= np.linalg.norm(ln[:, :2], axis=1, keepdims=True)
    return ln, length


def _votes(points: np.ndarray, lines: np.ndarray, weights: np.ndarray, sigma_px: float) -> np.ndarray:
    votes = np.zeros(len(points))
    P = np.hstack([points, np.ones((len(points), 1))])
    for j in range(0, len(lines), 256):
        d = P @ lines[j:j + 256].T
        votes += (np.exp(-0.5 * (d / sigma_px) ** 2) * weights[j:j + 256]).sum(axis=1)
    return votes


def _candidates(lines, length, w, h, scale) -> list[tuple[np.ndarray, float]]:
    """The vote's peaks, strongest first: a coarse vote (16 px grid, 8 px wide) finds the places
    worth looking at, a fine one (every GRID_STEP_PX, VOTE_SIGMA_PX wide) around each of them
    measures its peak; the fine votes of different peaks compare like for like."""
    from scipy.ndimage import maximum_filter

    step, wide = 4 * GRID_STEP_PX * scale, 8.0 * scale
    gu, gv = np.meshgrid(np.arange(0, w, step), np.arange(0, h, step))
    coarse = _votes(np.column_stack([gu.ravel(), gv.ravel()]), lines, length, wide).reshape(gu.shape)
    peaks = np.argwhere((coarse == maximum_filter(coarse, size=3)) & (coarse > 0))
    peaks = peaks[np.argsort(coarse[tuple(peaks.T)])[::-1][:COARSE_PEAKS]]
    fine_step, sigma = GRID_STEP_PX * scale, VOTE_SIGMA_PX * scale
    offsets = np.arange(-1.5 * step, 1.5 * step + 1e-9, fine_step)
    out = []
    for r, c in peaks:
        ou, ov = np.meshgrid(gu[r, c] + offsets, gv[r, c] + offsets)
        pts = np.column_stack([ou.ravel(), ov.ravel()])
        votes = _votes(pts, lines, length, sigma)
        i = int(np.argmax(votes))
        out.append((pts[i], float(votes[i])))
    return sorted(out, key=lambda t: -t[1])


def convergence_point(gray: np.ndarray) -> tuple[Convergence | None, str]:
    """The point most straight segments of the image point at, or None with the reason."""
    lines, length = _lines(gray)
    if len(lines) < MIN_LINES:
        return None, f"{len(lines)} line segments"
    h, w = np.asarray(gray).shape[:2]
    scale = max(1.0, w / 1280)       # the vote's grids and width grow with the image: the same cost at 4K
    sigma = VOTE_SIGMA_PX * scale
    candidates = _candidates(lines, length, w, h, scale)
    best_uv, best_vote = candidates[0]
    others = [v for uv, v in candidates[1:] if np.linalg.norm(uv - best_uv) > PEAK_SEPARATION_PX * scale]
    runner_up = max(others, default=0.0)
    dominance = float(best_vote / runner_up) if runner_up > 0 else float("inf")
    if dominance < DOMINANCE:
        return None, f"no clear convergence (the strongest point {dominance:.1f}x the next)"
    uv = np.asarray(best_uv, float)
    for _ in range(5):       # weighted least squares on the lines through it
        d = lines @ np.append(uv, 1.0)
        near = np.abs(d) < 2 * sigma
        if near.sum() < MIN_LINES:
            return None, f"{int(near.sum())} lines through the convergence"
        A, b, wt = lines[near, :2], -lines[near, 2], length[near]
        N = (A * wt[:, None]).T @ A
        if np.linalg.cond(N) > 1e8:
            return None, "the lines through the convergence are parallel"
        uv_new = np.linalg.solve(N, (A * wt[:, None]).T @ b)
        moved = np.linalg.norm(uv_new - uv)
        uv = uv_new
        if moved < 1e-3:
            break
    return Convergence(uv=uv, n_lines=int(near.sum()), dominance=dominance), "ok"


def sampled_frame_sets(usable: list[int], n: int = MAX_FRAME_SETS) -> list[int]:
    """Up to n of the usable frame sets, spread over them."""
    if len(usable) <= n:
        return list(usable)
    return [usable[int(i)] for i in np.linspace(0, len(usable) - 1, n).round()]


def estimate_confluence(rig: Rig, frame_images, *, max_reproj_px: float = 2.0) -> ConfluenceEstimate:
    """frame_images: iterable of (k, {camera: image or None}). The confluence triangulated per
    frame set from two or more cameras' convergence points, and the median over frame sets."""
    from .track_triangulation import triangulate_track

    names = [c.name for c in rig]
    est = ConfluenceEstimate(xyz=None, sigma_m=None)
    residuals, seen = [], []
    for k, images in frame_images:
        uv = np.full((1, len(names), 2), np.nan)
        why = {}
        for c, name in enumerate(names):
            img = images.get(name)
            if img is None:
                why[name] = "no image"
                continue
            found, reason = convergence_point(img)
            if found is None:
                why[name] = reason
            else:
                uv[0, c] = found.uv
        if np.all(np.isfinite(uv[0]), axis=1).sum() < 2:
            est.reasons[k] = "; ".join(f"{n}: {w}" for n, w in why.items()) or "fewer than two views"
            continue
        tri = triangulate_track(rig, uv, max_reproj_px=max_reproj_px)
        if not tri.ok[0]:
            est.reasons[k] = f"the views disagree ({tri.status[0]})"
            continue
        est.per_frame[k] = tri.xyz[0]
        est.frame_sets.append(int(k))
        residuals.append(float(tri.reproj_px[0]))
        seen.append(tri.used[0])
    if est.per_frame:
        from ..reconstruction.cloud_accuracy import point_covariances

        X = np.array(list(est.per_frame.values()))
        est.xyz = np.median(X, axis=0)
        mad = 1.4826 * np.median(np.abs(X - est.xyz), axis=0)
        # the views' disagreement is mostly the same in every frame set (where a camera's lines
        # meet is shifted by the riser and the lines' width alike each time), so it does not
        # average out over frame sets: the geometry at that residual is a floor under the scatter
        sigma_px = max(float(np.median(residuals)), MIN_VIEW_SIGMA_PX)
        cov = point_covariances(est.xyz[None], np.array(seen).any(axis=0)[None], rig, sigma_px)[0]
        scatter = mad / np.sqrt(len(X)) if len(X) > 2 else np.zeros(3)
        est.sigma_m = np.sqrt(np.diag(cov) + scatter ** 2)
        est.view_sigma_px = sigma_px
    return est
