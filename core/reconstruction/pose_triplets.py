"""The tracks of one complete frame set that pose correction fits (paper 001, Sec. IV.C).

The rig's rotations are not trusted yet, so the epipolar gate must allow the in-flight drift
(`pose_search_deg`: 1 deg is 77 px at 3840x2400). Over every keypoint that gate gives tens of
millions of candidates per pair at 4K (20 s per pair). So the matching goes coarse to fine:
the POSE_COARSE_FEATURES largest keypoints of each camera (few, and distinctive) are matched
with the wide gate, the frame set's rotations are corrected from their tracks, and then every
keypoint is matched in that corrected rig with the clouds' gate plus POSE_FINE_MARGIN_DEG. The
coarse correction only places the gate; the triplets' coordinates are the keypoints' own, so
the flight's correction (core.reconstruction.pose_correction over every set's triplets) does not see it. When
the coarse tracks are too few to correct the set (a camera in fewer than 30 of them, or fewer than
pose correction's 30 per camera beyond the first), or the correction leaves more than half the
margin as RMS, every keypoint is matched with the wide gate.
"""
from __future__ import annotations

import math

import numpy as np

from ..geometry.camera import Rig
from ..errors import InputError
from .pose_correction import correct_poses
from .frame_reconstruction import FrameFeatures, ReconstructOptions, finest_octave_tracks, frame_features, match_all_pairs
from .sift_options import finest_octave_size_px
from .feature_tracks import build_tracks, track_values

POSE_COARSE_FEATURES = 1500    # largest keypoints per camera in the coarse pass
# the fine gate's margin over the clouds' gate: room for the coarse correction's error off the
# epipolar lines (its along-line, depth part no gate sees); margins of 0.05 and 0.1 deg gave the
# same flight correction on the 40-set 1280x800 take (0.020 and 0.019 deg per axis at most)
POSE_FINE_MARGIN_DEG = 0.1
POSE_COARSE_MIN_TRACKS_PER_CAMERA = 30   # coarse tracks (3+ views) every camera must see for a correction


def coarse_rig(ff: FrameFeatures, rig: Rig, options: ReconstructOptions, gate_px: float) -> tuple[Rig | None, dict]:
    """The frame set's rig corrected from the tracks of its largest keypoints, matched with the
    wide gate; None when they are too few. Also the figures of the step."""
    keep = []
    for f, x in zip(ff.features, ff.normalized):
        ok = np.flatnonzero(np.all(np.isfinite(x), axis=1))   # (where undistortion fails: no match anyway)
        keep.append(np.sort(ok[np.argsort(-f.size[ok], kind="stable")[:POSE_COARSE_FEATURES]]))
    sub = FrameFeatures([f.subset(k) for f, k in zip(ff.features, keep)], [x[k] for x, k in zip(ff.normalized, keep)])
    F = build_tracks(match_all_pairs(sub, rig, options.match, gate_px=gate_px), [len(f) for f in sub.features]).features
    F = F[(F >= 0).sum(axis=1) >= 3]
    per_camera = (F >= 0).sum(axis=0)
    figures = {"tracks": len(F), "tracks_per_camera": {c.name: int(n) for c, n in zip(rig, per_camera)}}
    if len(F) == 0 or per_camera.min() < POSE_COARSE_MIN_TRACKS_PER_CAMERA:
        return None, dict(figures, used=False, reason=f"a camera sees fewer than {POSE_COARSE_MIN_TRACKS_PER_CAMERA} "
                                                      "of the coarse tracks")
    try:
        pc = correct_poses(track_values(F, sub.normalized), rig)
    except InputError as e:
        return None, dict(figures, used=False, reason=str(e))
    figures.update(rms_before_px=pc.rms_before_px, rms_after_px=pc.rms_after_px)
    # the fine gate holds the matches only if the coarse rig is good to well within its margin
    margin_px = math.tan(math.radians(POSE_FINE_MARGIN_DEG)) * min(min(c.fx, c.fy) for c in rig)
    if not pc.converged or not pc.rms_after_px <= margin_px / 2:
        return None, dict(figures, used=False, reason=f"the coarse correction left {pc.rms_after_px:.2f} px RMS "
                                                      f"(converged: {pc.converged}; the fine gate's margin is "
                                                      f"{margin_px:.1f} px)")
    return pc.rig, dict(figures, used=True)


def frame_triplets(images: dict[str, np.ndarray], full_scales: dict[str, float], rig: Rig,
                   options: ReconstructOptions, gate_px: float, masks=None,
                   coarse_to_fine: bool = True) -> tuple[np.ndarray, np.ndarray, dict]:
    """Undistorted normalized coordinates (n, V, 2) of the cycle-consistent tracks of one
    complete frame set, matched within `gate_px` of the calibrated rig's epipolar lines (coarse
    to fine, or at once with coarse_to_fine False): the input of pose correction; and the mask
    (n,) of the tracks whose keypoints all come from SIFT's finest octave (coarser ones average
    the image over regions that straddle depth edges, which biases the weakly determined
    combination of the angles)."""
    ff = frame_features(images, full_scales, rig, options.sift, masks)
    match_rig, gate, coarse = rig, gate_px, {"used": False, "reason": "off"}
    if coarse_to_fine:
        set_rig, coarse = coarse_rig(ff, rig, options, gate_px)
        if set_rig is not None:
            fine = options.match.gate_px + math.tan(math.radians(POSE_FINE_MARGIN_DEG)) * max(
                max(c.fx, c.fy) for c in rig)
            match_rig, gate = set_rig, min(gate_px, fine)
    pairs = match_all_pairs(ff, match_rig, options.match, gate_px=gate)
    tracks = build_tracks(pairs, [len(f) for f in ff.features])
    F = tracks.features
    finest = finest_octave_tracks(F, ff.features, finest_octave_size_px(options.sift))
    stats = {"n_features": {f.camera: len(f) for f in ff.features},
             "n_matches": {f"{rig[p.i].name}-{rig[p.j].name}": len(p) for p in pairs},
             "n_tracks": len(F), "n_tracks_finest_octave": int(finest.sum()), "tracks_rejected": tracks.rejected,
             "gate_px": float(gate), "coarse": coarse}
    return track_values(F, ff.normalized), finest, stats
