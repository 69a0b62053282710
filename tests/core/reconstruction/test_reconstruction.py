"""Reconstruction: triangulation, tracks, pose correction, per-frame clouds against truth,
the take-level job (resume, corrupt frames), PLY export and the command line."""
import json
import math
import shutil

import cv2
import numpy as np
import pytest

from chutescope.core.geometry.camera import Rig
from chutescope.core.reconstruction.cloud_accuracy import depth_noise_bound, matching_noise_px, on_surface_mask, ray_depth_error, surface_scene
from chutescope.core.reconstruction.cloud_store import finished_frames, frame_file, read_frame_clouds
from chutescope.core.reconstruction.matching import PairMatches, normalized
from chutescope.core.reconstruction.pose_correction import correct_poses, pitch_yaw_roll_deg
from chutescope.core.reconstruction.frame_reconstruction import ReconstructOptions, reconstruct_frame_set
from chutescope.core.geometry.rig_io import load_rig
from chutescope.core.geometry.rotation import rot_x, rot_y, rot_z
from chutescope.core.synth.uplook import aspire_rig, make_uplook_take
from chutescope.core.footage.take import load_take
from chutescope.core.reconstruction.feature_tracks import build_tracks
from chutescope.core.geometry.triangulation import reprojection_px, triangulate


def _canopy_points(n, seed=0):
    """Points on a 14 m disk 44-50 m up the rig's axis (camera 1's frame)."""
    rng = np.random.default_rng(seed)
    rig = aspire_rig(1280, 800)
    centre = np.mean([c.center for c in rig], axis=0)
    axis = np.mean([c.optical_axis for c in rig], axis=0)
    axis /= np.linalg.norm(axis)
    u = np.cross(axis, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    r = 7 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    h = rng.uniform(44, 50, n)
    return rig, centre + h[:, None] * axis + (r * np.cos(a))[:, None] * u + (r * np.sin(a))[:, None] * v


def test_triangulation_recovers_exact_points_with_distortion():
    rig, X = _canopy_points(500)
    uv = np.stack([c.project(X) for c in rig], axis=1)
    xn = np.stack([normalized(c, uv[:, i]) for i, c in enumerate(rig)], axis=1)
    Xt = triangulate(xn, list(rig))
    assert np.abs(Xt - X).max() < 1e-6
    assert np.nanmax(reprojection_px(Xt, uv, list(rig))) < 1e-6
    # two of three views, per point
    xn2 = xn.copy()
    xn2[::2, 2] = np.nan
    assert np.abs(triangulate(xn2, list(rig)) - X).max() < 1e-6


def _pm(i, j, a, b):
    a, b = np.array(a), np.array(b)
    return PairMatches(i, j, a, b, np.zeros(len(a)), np.zeros(len(a)))


def test_tracks_keep_only_closed_consistent_cycles():
    # feature 0: closed cycle 1->2->3->1; feature 1: chain without 3-1 link; feature 2: the
    # cycle leads back to another feature of camera 1 (inconsistent)
    pairs = [_pm(0, 1, [0, 1, 2], [0, 1, 2]), _pm(1, 2, [0, 1, 2], [0, 1, 2]), _pm(0, 2, [0, 3], [0, 2])]
    tracks = build_tracks(pairs, [4, 3, 3])
    assert tracks.features.tolist() == [[0, 0, 0]]
    assert tracks.rejected == {"inconsistent": 1, "no_cycle": 1}
    # four cameras: a view hanging on one match is pruned, the cycle of the other three kept
    pairs4 = [_pm(0, 1, [0], [0]), _pm(1, 2, [0], [0]), _pm(0, 2, [0], [0]), _pm(2, 3, [0], [0])]
    assert build_tracks(pairs4, [1, 1, 1, 1]).features.tolist() == [[0, 0, 0, -1]]


def test_rectified_candidate_search_finds_exactly_the_k_d_tree_search_pairs():
    from scipy.spatial import cKDTree

    from chutescope.core.reconstruction import matching as m

    rig, X = _canopy_points(3000, seed=7)
    rng = np.random.default_rng(2)
    ci, cj = rig[0], rig[1]
    # features of i on the canopy; of j the same points' projections plus as many strays
    xn_i = normalized(ci, ci.project(X))
    stray = np.column_stack([rng.uniform(0, cj.width, 3000), rng.uniform(0, cj.height, 3000)])
    xn_j = normalized(cj, np.vstack([cj.project(X) + rng.normal(0, 1.0, (3000, 2)), stray]))
    ok_j = np.all(np.isfinite(xn_j), 1)
    pix_j = np.where(ok_j[:, None], cj.normalized_to_pixels(np.where(ok_j[:, None], xn_j, 0.0)), 1e12)
    a, b, valid = m._segments(ci, cj, xn_i, (5.0, 1000.0))
    rot = m.rectifying_rotations(ci, cj)
    assert rot is not None
    # corresponding rays share their rectified row
    ri, rj = m._rectified(rot[0], xn_i), m._rectified(rot[1], normalized(cj, cj.project(X)))
    assert np.abs(ri[:, 1] - rj[:, 1]).max() < 1e-12
    for gate in (2.0, 30.0):
        kd = m._candidates(pix_j, cKDTree(pix_j), a, b, valid, gate, 24.0)
        rect = m._candidates_rectified(ci, cj, rot, xn_i, xn_j, ok_j, pix_j, a, b, valid, gate)
        assert len(kd[0]) > 3000 and all(np.array_equal(p, q) for p, q in zip(kd, rect))
    # a baseline along an optical axis (the epipole in view): no rectification, the k-d tree search
    ahead = cj.copy(t=-cj.R @ (ci.center + 0.5 * ci.optical_axis))
    assert m.rectifying_rotations(ci, ahead) is None


def test_matching_in_small_chunks_gives_the_same_matches(monkeypatch):
    # a wide gate at 4K gives tens of millions of candidates: the band sweep and the descriptor
    # distances work through them in chunks, which must not change a single match
    from types import SimpleNamespace

    from scipy.spatial import cKDTree

    from chutescope.core.reconstruction import matching as m

    rig, X = _canopy_points(3000, seed=8)
    rng = np.random.default_rng(3)
    ci, cj = rig[0], rig[1]
    uv_j = np.vstack([cj.project(X) + rng.normal(0, 0.3, (3000, 2)),
                      np.column_stack([rng.uniform(0, cj.width, 3000), rng.uniform(0, cj.height, 3000)])])
    desc = rng.normal(size=(6000, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    noisy = desc[:3000] + rng.normal(0, 0.02, (3000, 128)).astype(np.float32)
    feat_i = SimpleNamespace(descriptors=noisy / np.linalg.norm(noisy, axis=1, keepdims=True))
    feat_j = SimpleNamespace(descriptors=desc)
    xn_i, xn_j = normalized(ci, ci.project(X)), normalized(cj, uv_j)
    opts = m.MatchOptions()
    whole = m.match_pair(ci, cj, 0, 1, feat_i, feat_j, xn_i, xn_j, opts, gate_px=30.0)
    assert len(whole) > 2500
    pix_j = cj.normalized_to_pixels(xn_j)
    a, b, valid = m._segments(ci, cj, xn_i, opts.depth_range_m)
    kd_whole = m._candidates(pix_j, cKDTree(pix_j), a, b, valid, 30.0, opts.piece_px)
    monkeypatch.setattr(m, "RECTIFY_CHUNK", 5000)
    monkeypatch.setattr(m, "DESCRIPTOR_CHUNK", 777)
    monkeypatch.setattr(m, "KD_OWNER_CHUNK", 300)
    kd_chunked = m._candidates(pix_j, cKDTree(pix_j), a, b, valid, 30.0, opts.piece_px)
    assert len(kd_whole[0]) > 100_000 and all(np.array_equal(p, q) for p, q in zip(kd_whole, kd_chunked))
    chunked = m.match_pair(ci, cj, 0, 1, feat_i, feat_j, xn_i, xn_j, opts, gate_px=30.0)
    for name in ("idx_i", "idx_j", "distance", "sampson_px", "ratio"):
        assert np.array_equal(getattr(whole, name), getattr(chunked, name)), name


def test_closing_matches_close_only_geometrically_consistent_similar_cycles():
    from types import SimpleNamespace

    from chutescope.core.reconstruction.cycle_closing import closing_matches
    from chutescope.core.reconstruction.matching import MatchOptions

    rig, X = _canopy_points(6, seed=5)
    cams = list(rig)
    uv = [c.project(X) for c in cams]
    uv[2][3] = uv[2][0] + [9.0, 7.0]             # point 3's feature of camera 3 is off its epipolar lines
    rng = np.random.default_rng(1)
    desc = rng.random((6, 128))
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    descs = [desc.copy(), desc.copy(), desc.copy()]
    descs[2][4] = np.eye(128)[7]                  # point 4's feature of camera 3 does not look alike
    feats = [SimpleNamespace(descriptors=d, xy=u) for d, u in zip(descs, uv)]
    norms = [normalized(c, u) for c, u in zip(cams, uv)]
    everything = [0, 1, 2, 3, 4, 5]
    pairs = [_pm(0, 1, everything, everything), _pm(1, 2, everything, everything),
             _pm(0, 2, [5], [2])]                 # point 5 of camera 1 is matched to another feature of camera 3
    closing = closing_matches(pairs, feats, norms, cams, MatchOptions())
    by_pair = {(c.i, c.j): c for c in closing}
    assert by_pair[(0, 1)].idx_i.tolist() == [] and by_pair[(1, 2)].idx_i.tolist() == []
    # 0, 1 closed; 2 already taken on camera 3's side, 3 off the epipolar geometry, 4 unlike, 5 taken
    assert by_pair[(0, 2)].idx_i.tolist() == [0, 1] and by_pair[(0, 2)].idx_j.tolist() == [0, 1]
    tracks = build_tracks(pairs + closing, [6, 6, 6])
    assert sorted(tracks.features.tolist()) == [[0, 0, 0], [1, 1, 1]]


def _drifted(rig, deg):
    cams = [rig[0]]
    for cam, (p, y, r) in zip(list(rig)[1:], deg):
        R = rot_x(math.radians(p)) @ rot_y(math.radians(y)) @ rot_z(math.radians(r)) @ cam.R
        cams.append(cam.copy(R=R, t=-R @ cam.center))
    return Rig(cams)


def test_pose_correction_recovers_drift_and_reports_the_weak_combination():
    rig, X = _canopy_points(4000, seed=3)
    rng = np.random.default_rng(4)
    drift = [(0.12, -0.22, -0.28), (-0.20, -0.14, 0.21)]
    believed = _drifted(rig, drift)
    noise = 0.2
    xn = np.stack([normalized(c, c.project(X) + rng.normal(0, noise, (len(X), 2))) for c in rig], axis=1)
    free = correct_poses(xn, believed, hold_weak_ratio=None)
    held = correct_poses(xn, believed)   # the default holds the weak combination
    # ... unless asked to fit it when it is precise enough
    auto = correct_poses(xn, believed, fit_weak_max_std_deg=10 * free.weakest["std_deg"])
    assert not auto.weakest["held_at_calibration"] and auto.weakest["std_ratio_to_next"] > 5
    assert correct_poses(xn, believed, fit_weak_max_std_deg=0.5 * free.weakest["std_deg"]).weakest["held_at_calibration"]
    err_free = np.array([pitch_yaw_roll_deg(a.R @ b.R.T) for a, b in zip(list(free.rig)[1:], list(rig)[1:])]).ravel()
    err_held = np.array([pitch_yaw_roll_deg(a.R @ b.R.T) for a, b in zip(list(held.rig)[1:], list(rig)[1:])]).ravel()
    weak = np.array(list(held.weakest["direction"].values()))
    sd = held.weakest["std_deg"]
    print(f"\nfree fit error per axis {np.round(err_free, 4)} deg, weak 1-sigma {sd:.4f} deg "
          f"(depth scale {free.weakest['depth_scale_sd_percent']:.2f} %); held error {np.round(err_held, 4)}; "
          f"RMS {held.rms_before_px:.2f} -> {held.rms_after_px:.3f} px")
    # unbiased data: the free fit lands within 3 sigma of the weak combination and tight elsewhere
    assert not free.weakest["held_at_calibration"]
    assert abs(err_free @ weak) < 3 * sd
    assert np.abs(err_free - (err_free @ weak) * weak).max() < 0.005
    # held: everything but the weak combination is corrected; that one keeps the calibration's error
    assert held.weakest["held_at_calibration"]
    assert np.abs(err_held - (err_held @ weak) * weak).max() < 0.005
    truth_along = -np.array(drift).ravel() @ weak   # the part of the drift along the weak combination
    assert abs(err_held @ weak + truth_along) < 0.01
    assert held.rms_after_px < 1.2 * noise * math.sqrt(2)
    # the depth scale a 1-sigma step of the weak combination implies, against the depths moved by it
    step = np.radians(sd) * weak
    moved = _drifted(free.rig, [step[0:3] * 180 / np.pi, step[3:6] * 180 / np.pi])
    change = np.abs(triangulate(xn, list(moved)) @ rig[0].R.T + rig[0].t)[:, 2] / \
        np.abs(triangulate(xn, list(free.rig)) @ rig[0].R.T + rig[0].t)[:, 2] - 1
    assert free.weakest["depth_scale_sd_percent"] == pytest.approx(100 * np.median(np.abs(change)), rel=0.15)


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    path = make_uplook_take(tmp_path_factory.mktemp("rec") / "take", width=640, height=400, n_frames=8,
                            drops_per_camera=1, flat_cards=1)
    return path.parent


def _features(cam_name, xy):
    from chutescope.core.reconstruction.features import Features

    n = len(xy)
    return Features(cam_name, np.asarray(xy, float), np.zeros((n, 128), np.float32), np.ones(n, np.float32),
                    np.zeros(n, np.float32))


def test_inconsistent_components_keep_the_track_one_point_explains():
    from chutescope.core.reconstruction.track_resolution import resolve_inconsistent

    rig, X = _canopy_points(3, seed=4)
    cams = list(rig)
    axis0 = X[1] - cams[0].center
    Q = cams[0].center + 0.8 * axis0          # on camera 1's ray through X[1], 20 % nearer
    uv = [np.vstack([c.project(X), c.project(Q[None])]) for c in cams]   # rows: X0, X1, X2, Q
    # camera 1's features: X0, X0 shifted 30 px (a wrong second feature), X1, X2, X2 shifted 0.1 px
    xy0 = np.vstack([uv[0][0], uv[0][0] + [30.0, 0.0], uv[0][1], uv[0][2], uv[0][2] + [0.1, 0.0]])
    # cameras 2 and 3: X0, X1, Q, X2
    xy1, xy2 = uv[1][[0, 1, 3, 2]], uv[2][[0, 1, 3, 2]]
    feats = [_features(c.name, xy) for c, xy in zip(cams, (xy0, xy1, xy2))]
    norm = [normalized(c, f.xy) for c, f in zip(cams, feats)]
    pairs = [
        # X0: 1-2, 2-3, then 3 back to the wrong feature of camera 1
        # X1: camera 1's feature matched to X1 in camera 2 and to Q in camera 2, Q matched on to camera 3:
        #     two points explain it exactly, so neither is kept
        # X2: the cycle leads back to a feature 0.1 px away, the same point either way
        _pm(0, 1, [0, 2, 2, 3], [0, 1, 2, 3]),
        _pm(1, 2, [0, 1, 2, 3], [0, 1, 2, 3]),
        _pm(0, 2, [1, 4], [0, 3]),
    ]
    tracks = build_tracks(pairs, [len(f) for f in feats])
    assert len(tracks) == 0 and tracks.rejected["inconsistent"] == 3
    assert sorted(len(c) for c in tracks.inconsistent) == [4, 4, 5]
    kept = resolve_inconsistent(tracks.inconsistent, pairs, feats, norm, cams, max_reproj_px=0.5)
    assert sorted(kept.tolist()) == [[0, 0, 0], [3, 3, 3]]
    # X0 in cameras 2 and 3 leading to two wrong features of camera 1: no candidate fits, none is kept
    wrong = [_pm(0, 1, [1], [0]), _pm(1, 2, [0], [0]), _pm(0, 2, [2], [0])]
    comps = build_tracks(wrong, [len(f) for f in feats]).inconsistent
    assert len(comps) == 1
    assert resolve_inconsistent(comps, wrong, feats, norm, cams, max_reproj_px=0.5).shape == (0, 3)


def test_inconsistent_components_of_a_larger_rig_may_leave_a_camera_out():
    """Four cameras: X0's cycle through cameras 1-3 is closed, and a wrong second feature of camera
    1 drags camera 4 into the component (matched to camera 3 and camera 4). The kept track is the
    three views that one point explains, camera 4 left out; it is not forced to take a feature of
    every camera."""
    import dataclasses

    from chutescope.core.reconstruction.track_resolution import resolve_inconsistent

    rig, X = _canopy_points(1, seed=5)
    cams = list(rig) + [dataclasses.replace(rig[2], name="cam4", t=rig[2].t + np.array([1.5, 0.0, 0.0]))]
    uv = [c.project(X) for c in cams]
    xy = [np.vstack([uv[0], uv[0] + [25.0, 0.0]])] + [u for u in uv[1:3]] + [uv[3] + [0.0, 25.0]]
    feats = [_features(c.name, p) for c, p in zip(cams, xy)]
    norm = [normalized(c, f.xy) for c, f in zip(cams, feats)]
    pairs = [_pm(0, 1, [0], [0]), _pm(1, 2, [0], [0]), _pm(0, 2, [0, 1], [0, 0]), _pm(0, 3, [1], [0])]
    # with four or more cameras the matches that close no cycle of three are left out first:
    # the wrong feature's two matches go, and the track is the cycle itself
    built = build_tracks(pairs, [len(f) for f in feats])
    assert built.features.tolist() == [[0, 0, 0, -1]] and not built.inconsistent
    # the component as the graph of every match holds it: the geometry keeps the same track
    comps = [np.array([[0, 0], [0, 1], [1, 0], [2, 0], [3, 0]])]
    kept = resolve_inconsistent(comps, pairs, feats, norm, cams, max_reproj_px=0.5)
    assert kept.tolist() == [[0, 0, 0, -1]]


def test_matches_of_a_ring_of_cameras_that_close_no_triangle_are_left_out():
    # a 4-camera rig: point A seen by cameras 0-2 (a closed cycle), and a false match of
    # camera 3 joining A's feature of camera 0 to B's component (cameras 1, 3): without the
    # triangle test the component holds two features of camera 1 and A would be lost
    pairs = [_pm(0, 1, [0], [0]), _pm(1, 2, [0], [0]), _pm(0, 2, [0], [0]),     # A: closed
             _pm(1, 3, [1], [0]), _pm(2, 3, [1], [0]), _pm(1, 2, [1], [1]),     # B: closed (1, 2, 3)
             _pm(0, 3, [0], [0])]                                              # false: A's cam0 - B's cam3
    t = build_tracks(pairs, [1, 2, 2, 1])
    assert sorted(t.features.tolist()) == [[-1, 1, 1, 0], [0, 0, 0, -1]] and not t.inconsistent


def test_a_match_given_twice_confirms_a_view_once():
    """Matches are undirected: the same pair of features listed twice (or in both directions) is
    one match, so a chain stays a chain and its dead-end views are pruned."""
    pairs = [_pm(0, 1, [0], [0]), _pm(1, 0, [0], [0]), _pm(1, 2, [0], [0]), _pm(2, 1, [0], [0])]
    tracks = build_tracks(pairs, [1, 1, 1])
    assert len(tracks) == 0 and tracks.rejected == {"inconsistent": 0, "no_cycle": 1}


def test_clouds_on_the_true_surface_within_the_depth_noise_bound(small_take):
    take = load_take(small_take)
    true = load_rig(small_take / "truth" / "cameras_true.toml", format="anipose")
    true = Rig([true[n] for n in take.camera_names])
    full = {n: take.sources[n].full_scale for n in take.camera_names}
    tb = take.time_base
    errors, sigmas, coverage, matches, share, paper_noise = [], [], [], [], [], []
    pooled_sq, pooled_views = [], []
    for k in range(tb.n_sets):
        fs = tb.frame_set(k)
        if not fs.complete:
            continue
        slot = int(round(fs.time_s * tb.fps))
        result = reconstruct_frame_set({n: take.read_frame(n, i) for n, i in fs.frames.items()}, full, true)
        scene = surface_scene(small_take / "truth" / "canopy" / f"{slot:06d}.ply")
        tri = result.clouds["triplet"]
        on = on_surface_mask(tri.xyz, true, scene)
        errors.append(np.abs(ray_depth_error(tri.xyz[on], true, scene)))
        pooled_sq.append(3 * tri.reproj_px.astype(float) ** 2)
        pooled_views.append(tri.n_views.astype(int))
        sigmas.append((tri.xyz[on], np.ones((on.sum(), 3), bool)))
        matches.append(sum(result.meta["n_matches"].values()) / 3)
        paper_noise.append(result.meta["matching_noise_px"])
        share.append(result.meta["share_of_pairwise_in_triplets"])
        coverage.append(_coverage(result.clouds["pairwise"].xyz, true[0], scene))
    sigma_px = matching_noise_px(np.concatenate(pooled_sq), np.concatenate(pooled_views))
    X = np.concatenate([s[0] for s in sigmas])
    bound, _ = depth_noise_bound(X, np.ones((len(X), 3), bool), true, sigma_px)
    err = np.concatenate(errors)
    median, p95 = float(np.median(err)), float(np.percentile(err, 95))
    print(f"\n640x400, {len(errors)} frame sets: matching noise {sigma_px:.3f} px, depth bound (median) {bound:.3f} m; "
          f"triplet error along rays median {median:.3f} m ({median / bound:.2f}x), p95 {p95:.3f} m "
          f"({p95 / bound:.2f}x); pairwise coverage {np.min(coverage):.0%}..{np.max(coverage):.0%}; "
          f"matches per pair {np.mean(matches):.0f}; share of pairwise in triplets {np.mean(share):.0%}")
    assert len(errors) >= 3 and len(err) > 150
    # the paper's triplets (every side a pairwise match) fit tighter than the closed and looser ones
    assert all(n is not None for n in paper_noise) and np.median(paper_noise) < sigma_px
    assert median <= 1.5 * bound
    assert p95 <= 4 * bound
    assert min(coverage) >= 0.8


def test_track_sides_at_the_looser_ratio_hold_the_pairwise_matches(small_take):
    from chutescope.core.reconstruction.matching import MatchOptions
    from chutescope.core.reconstruction.frame_reconstruction import frame_features, match_all_pairs

    take = load_take(small_take)
    fs = next(take.time_base.frame_set(k) for k in range(take.time_base.n_sets) if take.time_base.frame_set(k).complete)
    images = {n: take.read_frame(n, i) for n, i in fs.frames.items()}
    ff = frame_features(images, {n: take.sources[n].full_scale for n in images}, take.rig, ReconstructOptions().sift)
    options = MatchOptions()
    strict = match_all_pairs(ff, take.rig, options)
    sides = match_all_pairs(ff, take.rig, options, ratio=options.track_ratio)
    for p, q in zip(strict, sides):
        assert len(q) > len(p) and np.all(p.ratio < options.ratio)
        kept = q.passing(options.ratio)
        assert np.array_equal(kept.idx_i, p.idx_i) and np.array_equal(kept.idx_j, p.idx_j)
        assert np.array_equal(kept.distance, p.distance)


def _coverage(X, cam, scene, cell_px=16):
    """Share of the canopy's cells in camera 1 (cells at least half canopy, as ray casting
    the true mesh shows) that hold a pairwise point."""
    import open3d as o3d

    h, w = cam.height, cam.width
    ys, xs = np.mgrid[cell_px // 4:h:cell_px // 2, cell_px // 4:w:cell_px // 2]
    uv = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    d = cam.unproject(uv)
    o = np.broadcast_to(cam.center, d.shape)
    hit = np.isfinite(scene.cast_rays(o3d.core.Tensor(np.hstack([o, d]).astype(np.float32)))["t_hit"].numpy())
    cell = (uv // cell_px).astype(int)
    n_cx = w // cell_px + 1
    cid = cell[:, 1] * n_cx + cell[:, 0]
    frac = np.bincount(cid, weights=hit, minlength=(h // cell_px + 1) * n_cx) / np.maximum(
        np.bincount(cid, minlength=(h // cell_px + 1) * n_cx), 1)
    canopy = frac >= 0.5
    p = cam.project(X)
    ok = np.all(np.isfinite(p), 1) & (p[:, 0] >= 0) & (p[:, 1] >= 0) & (p[:, 0] < w) & (p[:, 1] < h)
    pc = (p[ok] // cell_px).astype(int)
    occupied = np.zeros_like(canopy)
    occupied[pc[:, 1] * n_cx + pc[:, 0]] = True
    return float((occupied & canopy).sum() / max(canopy.sum(), 1))


def _arrays(root, k):
    fc = read_frame_clouds(frame_file(root / "analysis" / "clouds", k))
    return {f"{kind}.{a}": getattr(c, a) for kind, c in fc.clouds.items() for a in ("xyz", "reproj_px", "n_views")}


def test_pose_correction_is_computed_again_when_what_it_depends_on_changes(small_take, tmp_path):
    from chutescope.core.reconstruction.reconstruct_job import ReconstructConfig, run_reconstruction

    take_dir = tmp_path / "take"
    shutil.copytree(small_take, take_dir, symlinks=True)
    run = lambda **kw: run_reconstruction(load_take(take_dir), frames="0:3", workers=1,
                                          config=ReconstructConfig(**kw))["pose_correction"]
    assert run(pose_frames=3)["status"] == "computed"
    assert run(pose_frames=3)["status"] == "reused"
    again = run(pose_frames=2)
    assert again["status"] == "computed" and again["computed_again_because"] == ["pose_frames"]
    calibration = take_dir / "calibration.toml"
    calibration.write_text(calibration.read_text() + "\n# re-saved by another tool\n")
    again = run(pose_frames=2)
    assert again["status"] == "computed" and again["computed_again_because"] == ["calibration_sha"]
    default = run(pose_frames=2)
    assert default["status"] == "reused"
    assert default["finest_octave"] and default["suppress_lines"] and default["weak_rule"] == "auto"
    # 640x400, two frame sets: the finest octave's triplets cannot pin the weak combination down,
    # so it is held and every octave's triplets determine the rest
    assert 0 < default["triplets_finest_octave"] < default["triplets_all_octaves"] == default["n_triplets_available"]
    assert default["triplets_from"] == "all octaves" and any("every octave" in n for n in default["notes"])
    assert default["weakest_combination"]["held_at_calibration"]
    again = run(pose_frames=2, pose_finest_octave=False)
    assert again["status"] == "computed" and again["computed_again_because"] == ["finest_octave"]
    assert not again["finest_octave"] and again["triplets_from"] == "all octaves"
    again = run(pose_frames=2, pose_finest_octave=False, pose_suppress_lines=False)
    assert again["status"] == "computed" and again["computed_again_because"] == ["options_sha", "suppress_lines"]
    assert not again["suppress_lines"] and again["thin_line_contrast"] == 0
    old = dict(pose_frames=2, fit_weak=False, pose_finest_octave=False, pose_suppress_lines=False)
    again = run(**old)
    assert again["computed_again_because"] == ["fit_weak"] and again["weak_rule"] == "hold"
    assert again["coarse_to_fine"] and again["coarse_corrected_sets"] == 2
    old["pose_coarse_to_fine"] = False
    again = run(**old)
    assert again["computed_again_because"] == ["coarse_to_fine"] and again["coarse_corrected_sets"] == 0
    # a report stored before these inputs existed was computed with them off: it is reused by a
    # run with them off, computed again by one with the defaults
    report_file = take_dir / "analysis" / "pose_correction" / "report.json"
    stored = json.loads(report_file.read_text())
    for key in ("finest_octave", "suppress_lines", "coarse_to_fine"):
        del stored["inputs"][key]
    report_file.write_text(json.dumps(stored))
    assert run(**old)["status"] == "reused"
    assert run(pose_frames=2)["computed_again_because"] == ["coarse_to_fine", "finest_octave", "fit_weak",
                                                            "options_sha", "suppress_lines"]


def _first_complete_set(root):
    take = load_take(root)
    k = next(k for k in range(take.time_base.n_sets) if np.all(take.time_base.frame_index[:, k] >= 0))
    images, _ = take.read_frame_set(k, flat_field=False)
    return take, images, {n: take.sources[n].full_scale for n in images}


def _pose_matching(take):
    import math

    from chutescope.core.reconstruction.reconstruct_job import ReconstructConfig

    config = ReconstructConfig()
    options = ReconstructOptions.from_dict(config.pose_options_dict())
    return options, math.tan(math.radians(config.pose_search_deg)) * max(c.fx for c in take.rig) + options.match.gate_px


def test_pose_triplets_without_enough_coarse_tracks_are_matched_with_the_wide_gate(small_take):
    # 640x400: about 55 tracks per frame set, fewer than a correction of the set needs
    from chutescope.core.reconstruction.pose_triplets import frame_triplets

    take, images, full = _first_complete_set(small_take)
    options, wide = _pose_matching(take)
    xn_w, finest_w, stats_w = frame_triplets(images, full, take.rig, options, wide, coarse_to_fine=False)
    xn_c, finest_c, stats_c = frame_triplets(images, full, take.rig, options, wide)
    assert stats_w["coarse"] == {"used": False, "reason": "off"} and stats_w["gate_px"] == wide
    assert not stats_c["coarse"]["used"] and "triplets were found" in stats_c["coarse"]["reason"]
    assert stats_c["gate_px"] == wide and len(xn_w) > 0
    np.testing.assert_array_equal(xn_c, xn_w)
    np.testing.assert_array_equal(finest_c, finest_w)


def test_a_coarse_rig_needs_every_camera_in_its_tracks():
    # exact projections of canopy points, alike in every camera, the rig drifted 0.3 deg: the
    # coarse pass corrects the set; with one camera in only 10 of the tracks it gives no rig
    from chutescope.core.reconstruction.features import Features
    from chutescope.core.reconstruction.pose_triplets import coarse_rig
    from chutescope.core.reconstruction.frame_reconstruction import FrameFeatures

    rig, X = _canopy_points(400, seed=11)
    rng = np.random.default_rng(5)
    desc = rng.normal(size=(400, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    feats = [Features(c.name, c.project(X), desc, np.full(400, 4.0, np.float32), np.zeros(400, np.float32))
             for c in rig]
    drifted = _drifted(rig, [(0.3, -0.2, 0.1), (-0.2, 0.3, -0.1)])
    options = ReconstructOptions()
    ff = FrameFeatures(feats, [normalized(c, f.xy) for c, f in zip(rig, feats)])
    set_rig, info = coarse_rig(ff, drifted, options, gate_px=30.0)
    assert info["used"] and info["tracks"] > 300 and info["rms_after_px"] < 0.05 < 1 < info["rms_before_px"]
    for cam, fixed in zip(list(rig)[1:], list(set_rig)[1:]):
        assert np.degrees(np.arccos(np.clip((np.trace(cam.R @ fixed.R.T) - 1) / 2, -1, 1))) < 0.05
    few = [f if k < 2 else f.subset(np.arange(10)) for k, f in enumerate(feats)]
    ff_few = FrameFeatures(few, [normalized(c, f.xy) for c, f in zip(rig, few)])
    set_rig, info = coarse_rig(ff_few, drifted, options, gate_px=30.0)
    assert set_rig is None and not info["used"] and info["tracks_per_camera"]["cam3"] <= 10
    assert "fewer than 30" in info["reason"]


def test_pose_triplets_coarse_to_fine_find_the_wide_gates_tracks_with_a_narrow_gate(tmp_path):
    # 1280x800: the largest keypoints, matched with the wide gate, correct the frame set's
    # rotations enough that every keypoint can be matched with a narrow gate
    import math

    from chutescope.core.reconstruction.matching import sampson_px
    from chutescope.core.reconstruction.pose_triplets import POSE_FINE_MARGIN_DEG, coarse_rig, frame_triplets
    from chutescope.core.reconstruction.frame_reconstruction import frame_features

    root = make_uplook_take(tmp_path / "take", width=1280, height=800, n_frames=1, drops_per_camera=0,
                            flat_cards=1).parent
    take, images, full = _first_complete_set(root)
    true_rig = load_rig(root / "truth" / "cameras_true.toml")
    options, wide = _pose_matching(take)
    xn_w, finest_w, stats_w = frame_triplets(images, full, take.rig, options, wide, coarse_to_fine=False)
    xn_c, finest_c, stats_c = frame_triplets(images, full, take.rig, options, wide)
    assert stats_c["coarse"]["used"] and stats_c["coarse"]["rms_after_px"] < stats_c["coarse"]["rms_before_px"] / 3
    narrow = options.match.gate_px + math.tan(math.radians(POSE_FINE_MARGIN_DEG)) * max(c.fx for c in take.rig)
    assert stats_c["gate_px"] == pytest.approx(narrow) and narrow < wide / 5
    assert finest_c.sum() >= 0.9 * finest_w.sum() > 50 and len(xn_c) >= 0.9 * len(xn_w)
    # the drift (0.1-0.4 deg per axis) is 2-8 px off the calibration's epipolar lines here: the
    # narrow gate holds the true matches because the set's coarse rig has removed that part
    ff = frame_features(images, full, take.rig, options.sift)
    set_rig, info = coarse_rig(ff, take.rig, options, wide)
    assert info["used"] and info["tracks"] >= 60
    for i, j in ((0, 1), (0, 2), (1, 2)):
        assert np.median(sampson_px(true_rig[i], true_rig[j], xn_c[:, i], xn_c[:, j])) < 0.5
        assert np.median(sampson_px(set_rig[i], set_rig[j], xn_c[:, i], xn_c[:, j])) < 0.5
        assert np.median(sampson_px(take.rig[i], take.rig[j], xn_c[:, i], xn_c[:, j])) > 1.5


def test_pose_options_paint_lines_over_for_the_pose_features_only():
    from chutescope.core.reconstruction.reconstruct_job import POSE_THIN_LINE_CONTRAST, ReconstructConfig

    config = ReconstructConfig()   # on by default
    assert config.pose_options_dict()["sift"]["thin_line_contrast"] == POSE_THIN_LINE_CONTRAST
    assert "thin_line_contrast" not in config.options_dict()["sift"]   # the clouds' options and stamps
    assert "thin_line_contrast" not in ReconstructConfig(pose_suppress_lines=False).pose_options_dict()["sift"]
    # the clouds' track building: on by default, left out of the dict when off, and off when left out
    from chutescope.core.reconstruction.matching import MatchOptions
    from chutescope.core.reconstruction.frame_reconstruction import ReconstructOptions
    on = ReconstructOptions()
    assert ReconstructOptions.from_dict(on.as_dict()) == on
    off = ReconstructOptions(match=MatchOptions(close_cycles=False, track_ratio=0.85, resolve_inconsistent=False))
    track_building = {"close_cycles", "track_ratio", "resolve_inconsistent"}
    assert track_building <= set(on.as_dict()["match"])
    assert track_building.isdisjoint(off.as_dict()["match"])
    assert ReconstructOptions.from_dict(off.as_dict()) == off
    assert track_building.isdisjoint(config.pose_options_dict()["match"])   # frame_triplets


def test_finest_octave_tracks_checks_every_view_that_sees_the_track():
    from chutescope.core.reconstruction.features import Features
    from chutescope.core.reconstruction.frame_reconstruction import finest_octave_tracks

    def features(sizes):
        n = len(sizes)
        return Features("c", np.zeros((n, 2)), np.zeros((n, 128), np.float32), np.array(sizes, np.float32),
                        np.zeros(n, np.float32))

    feats = [features([2.0, 5.0]), features([3.0, 3.5, 3.7]), features([1.9, 8.0]), features([2.2])]
    tracks = np.array([[0, 0, 0, -1],     # all fine
                       [0, 1, 0, 0],      # all fine, four views
                       [1, 0, 0, -1],     # coarse in view 0
                       [0, 2, 0, -1],     # coarse in view 1 (3.7 >= 3.6)
                       [-1, 0, 1, 0],     # coarse in view 2
                       [-1, 1, 0, 0]])    # fine where seen
    np.testing.assert_array_equal(finest_octave_tracks(tracks, feats, 3.6), [True, True, False, False, False, True])


def test_sift_with_thin_line_contrast_finds_the_fabrics_keypoints_not_the_lines():
    """Lines across a texture add keypoints of their own (crossings, line on texture); painted
    over, the keypoints are the texture's own, as without the lines."""
    from scipy.spatial import cKDTree

    from chutescope.core.reconstruction.features import detect_sift
    from chutescope.core.reconstruction.sift_options import SiftOptions

    rng = np.random.default_rng(9)
    fabric = cv2.GaussianBlur(rng.random((300, 400)).astype(np.float32), (0, 0), 2.0)
    fabric = 1200 + 900 * (fabric - fabric.min()) / np.ptp(fabric)
    lined = fabric.copy()
    for k in range(1, 13):
        cv2.line(lined, (0, 20 * k), (399, 300 - 22 * k), 300.0, 1, cv2.LINE_AA)
    own = cKDTree(detect_sift(fabric, 4095.0, "c", SiftOptions()).xy)
    share = lambda opt: float(np.mean(own.query(detect_sift(lined, 4095.0, "c", opt).xy)[0] < 0.3))
    plain, painted = share(SiftOptions()), share(SiftOptions(thin_line_contrast=0.055))
    assert plain < 0.5 and painted > 0.8, (plain, painted)


def test_reconstruct_job_resumes_skips_and_records_gaps(small_take, tmp_path):
    from chutescope.core.reconstruction.reconstruct_job import ReconstructConfig, run_reconstruction

    take_dir = tmp_path / "take"
    shutil.copytree(small_take, take_dir, symlinks=True)
    config = ReconstructConfig(pose_frames=6)
    first = run_reconstruction(load_take(take_dir), frames="0:4", workers=1, config=config)
    assert first["frames_done"] + len(first["frames_failed"]) == 4
    assert first["pose_correction"]["status"] == "computed"
    done_before = finished_frames(take_dir / "analysis" / "clouds")
    second = run_reconstruction(load_take(take_dir), workers=2, config=config)
    assert second["pose_correction"]["status"] == "reused"
    assert second["frames_skipped"] == len(done_before)
    # the same frames computed in one go give identical files
    fresh = tmp_path / "fresh"
    shutil.copytree(small_take, fresh, symlinks=True)
    (fresh / "analysis").mkdir(exist_ok=True)
    shutil.copytree(take_dir / "analysis" / "pose_correction", fresh / "analysis" / "pose_correction")
    run_reconstruction(load_take(fresh), workers=1, config=config)
    for k in finished_frames(take_dir / "analysis" / "clouds"):
        a, b = _arrays(take_dir, k), _arrays(fresh, k)
        assert all(np.array_equal(a[key], b[key]) for key in a), k
    # a corrupt frame in one camera: that frame set is rebuilt from the other two and says why
    take = load_take(take_dir)
    # (not recorded frame 0: a source is opened by reading its first frame)
    k = next(k for k in range(take.time_base.n_sets) if take.time_base.frame_set(k).complete
             and take.time_base.frame_set(k).frames["cam2"] > 0 and take.time_base.frame_set(k).frames["cam3"] > 0)
    index = take.time_base.frame_set(k).frames["cam2"]
    victim = sorted((take_dir / "footage" / "cam2").iterdir())[index]
    victim.unlink()
    victim.write_bytes(b"not a png")
    third = run_reconstruction(load_take(take_dir), frames=f"{k}:{k + 1}", workers=1, config=ReconstructConfig(redo=True))
    meta = read_frame_clouds(frame_file(take_dir / "analysis" / "clouds", k)).meta
    assert third["frames_done"] == 1 and "cam2" in meta["cameras_not_used"]
    assert "unreadable" in meta["cameras_not_used"]["cam2"]
    assert meta["cameras_used"] == ["cam1", "cam3"]
    # a frame set with one usable camera is a recorded gap, not a crash
    for name in ("cam3",):
        idx = take.time_base.frame_set(k).frames[name]
        f = sorted((take_dir / "footage" / name).iterdir())[idx]
        f.unlink()
        f.write_bytes(b"")
    fourth = run_reconstruction(load_take(take_dir), frames=f"{k}:{k + 1}", workers=1, config=ReconstructConfig(redo=True))
    assert [f[0] for f in fourth["frames_failed"]] == [k]
    failed = json.loads((take_dir / "analysis" / "clouds" / f"frame_{k:06d}.failed.json").read_text())
    assert "two or more are needed" in failed["reason"]


def test_export_and_command_line(small_take, tmp_path, capsys):
    from chutescope.cli.main import main
    from chutescope.core.reconstruction.ply_export import read_cloud_ply

    take_dir = tmp_path / "take"
    shutil.copytree(small_take, take_dir, symlinks=True)
    assert main(["reconstruct", str(take_dir), "--frames", "0:3", "--workers", "1", "--no-pose-correction"]) == 0
    out = capsys.readouterr().out
    assert "pose correction off" in out and "reconstructed" in out
    assert main(["export", str(take_dir), "--clouds", str(tmp_path / "ply")]) == 0
    done = finished_frames(take_dir / "analysis" / "clouds")
    for k in done:
        for kind in ("pairwise", "triplet"):
            ply = read_cloud_ply(tmp_path / "ply" / f"frame_{k:06d}_{kind}.ply")
            cloud = read_frame_clouds(frame_file(take_dir / "analysis" / "clouds", k)).clouds[kind]
            assert np.array_equal(np.column_stack([ply["x"], ply["y"], ply["z"]]), cloud.xyz)
            assert np.array_equal(ply["reproj_px"], cloud.reproj_px) and np.array_equal(ply["n_views"], cloud.n_views)
    assert main(["reconstruct", str(take_dir), "--frames", "5:2"]) == 2
    assert "selects no frame sets" in capsys.readouterr().err


def test_finest_octave_size_limit_is_where_opencvs_next_octave_starts():
    """The size limit of `frame_triplets`' finest-octave mask separates OpenCV's
    octave -1 (the doubled image) from the coarser octaves, keypoint by keypoint."""
    from chutescope.core.reconstruction.features import to_8bit
    from chutescope.core.reconstruction.sift_options import SiftOptions, finest_octave_size_px

    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur(rng.random((240, 320)).astype(np.float32), (0, 0), 1.5)
    for o in (SiftOptions(), SiftOptions(sigma=1.2, octave_layers=4)):
        sift = cv2.SIFT_create(0, o.octave_layers, o.contrast_threshold, o.edge_threshold, o.sigma, True)
        keypoints = sift.detect(to_8bit(texture * 4095, 4095, o.gamma), None)
        octave = np.array([((k.octave & 255) ^ 128) - 128 for k in keypoints])   # signed low byte
        size = np.array([k.size for k in keypoints])
        assert (octave == -1).sum() > 100 and (octave >= 0).sum() > 20
        np.testing.assert_array_equal(size < finest_octave_size_px(o), octave == -1)


def test_thin_dark_lines_are_painted_over_and_the_rest_is_left_alone():
    from chutescope.core.reconstruction.features import suppress_thin_lines

    rng = np.random.default_rng(5)
    fabric = cv2.GaussianBlur(rng.random((200, 200)).astype(np.float32), (0, 0), 3.0)
    fabric = (80 + 60 * (fabric - fabric.min()) / np.ptp(fabric)).astype(np.uint8)
    lined = fabric.copy()
    cv2.line(lined, (10, 20), (190, 170), 20, 1, cv2.LINE_AA)   # a suspension line, 1 px, anti-aliased
    cleaned = suppress_thin_lines(lined, 0.055)
    on_line = np.abs(lined.astype(int) - fabric) > 20
    assert on_line.sum() > 150
    # the line's pixels come back to the fabric within a few levels (they were 40-100 darker)
    assert np.median(np.abs(cleaned[on_line].astype(int) - fabric[on_line])) <= 4
    # away from the line, nothing changes: the texture is too soft to be taken for a line
    far = cv2.dilate(on_line.astype(np.uint8), np.ones((7, 7), np.uint8)) == 0
    np.testing.assert_array_equal(cleaned[far], fabric[far])
    np.testing.assert_array_equal(suppress_thin_lines(fabric, 0.055), fabric)


@pytest.mark.slow
def test_pose_correction_from_finest_octave_keypoints_fits_the_weak_combination(tmp_path):
    """Rendered footage without suspension lines, 1280x800, 24 frame sets, drift injected into the
    calibration: with triplets from the finest octave only, the free fit of the weak combination
    recovers the drift to 0.02 deg per axis (the issue's target). The default rule fits it: its
    1-sigma is below FIT_WEAK_MAX_STD_DEG. (No lines in view: painting them over is turned off.)"""
    import tomllib

    from chutescope.core.reconstruction.reconstruct_job import ReconstructConfig, run_reconstruction

    root = make_uplook_take(tmp_path / "take", width=1280, height=800, n_frames=24, drops_per_camera=0,
                            suspension_lines=False).parent
    config = ReconstructConfig(pose_frames=24, pose_suppress_lines=False)
    result = run_reconstruction(load_take(root), frames="0:24", workers=2, config=config)
    report = json.loads((load_take(root).paths.pose / "report.json").read_text())
    assert result["pose_correction"]["status"] == "computed" and report["finest_octave"]
    drift = tomllib.loads((root / "truth" / "truth.toml").read_text())["drift"]
    err = np.array([c[f"{a}_deg"] + drift[c["name"]][f"{a}_deg"] for c in report["corrections"][1:]
                    for a in ("pitch", "yaw", "roll")])
    weak = report["weakest_combination"]
    print(f"\npose correction error per axis {np.round(err, 4)} deg; weak 1-sigma {weak['std_deg']:.4f} deg, "
          f"{report['n_triplets_used']} triplets")
    assert not weak["held_at_calibration"] and report["weak_rule"] == "auto"
    assert np.abs(err).max() < 0.02


@pytest.mark.slow
def test_pose_correction_on_the_rendered_take(tmp_path):
    """Rendered footage with suspension lines, 1280x800, 40 frame sets, flat-field corrected, drift
    injected into the calibration. Held at the calibration (--hold-weak-combination, every keypoint,
    lines not painted over: the rule before), every combination of the angles but the weak one is
    recovered and the drift's part along the weak one is left; by default the weak one is fitted
    from the finest-octave keypoints of frames with the lines painted over, unbiased."""
    import tomllib

    from chutescope.core.footage.flat_field import compute_flat_fields
    from chutescope.core.reconstruction.reconstruct_job import ReconstructConfig, run_reconstruction

    root = make_uplook_take(tmp_path / "take", width=1280, height=800, n_frames=40, drops_per_camera=0).parent
    compute_flat_fields(load_take(root))
    held_config = ReconstructConfig(fit_weak=False, pose_finest_octave=False, pose_suppress_lines=False,
                                    pose_coarse_to_fine=False)
    result = run_reconstruction(load_take(root), workers=2, config=held_config)
    report = json.loads((load_take(root).paths.pose / "report.json").read_text())
    assert result["pose_correction"]["status"] == "computed" and report["flat_field"]
    drift = tomllib.loads((root / "truth" / "truth.toml").read_text())["drift"]
    names = [c["name"] for c in report["corrections"][1:]]
    err = np.array([c[f"{a}_deg"] + drift[c["name"]][f"{a}_deg"] for c in report["corrections"][1:]
                    for a in ("pitch", "yaw", "roll")])
    weak = report["weakest_combination"]
    d = np.array(list(weak["direction"].values()))
    truth_along = -np.array([drift[n][f"{a}_deg"] for n in names for a in ("pitch", "yaw", "roll")]) @ d
    print(f"\npose correction error per axis {np.round(err, 4)} deg; along the weak combination {err @ d:+.4f} "
          f"(the drift's part along it {truth_along:+.4f}); weak 1-sigma {weak['std_deg']:.4f} deg = "
          f"{weak['depth_scale_sd_percent']:.2f} % of depth; the free fit would have moved it {weak['free_estimate_deg']:+.4f}")
    assert weak["held_at_calibration"]
    assert np.abs(err - (err @ d) * d).max() < 0.01          # the five determined combinations
    assert abs(err @ d + truth_along) < 0.005                 # held: the drift along it stays
    assert 0.3 < weak["depth_scale_sd_percent"] < 5.0

    # the defaults: fitted from finest-octave keypoints found after painting over the suspension
    # lines, the weak combination comes out unbiased within its 1-sigma (0.017 deg here: the
    # per-axis error is 0.019 deg on this take, 0.021 deg matched with the wide gate at once);
    # fitted from every keypoint it was 9 sigma off (the free estimate printed above)
    result = run_reconstruction(load_take(root), workers=2, config=ReconstructConfig())
    report = json.loads((load_take(root).paths.pose / "report.json").read_text())
    assert result["pose_correction"]["computed_again_because"] == ["coarse_to_fine", "finest_octave", "fit_weak",
                                                                   "options_sha", "suppress_lines"]
    err = np.array([c[f"{a}_deg"] + drift[c["name"]][f"{a}_deg"] for c in report["corrections"][1:]
                    for a in ("pitch", "yaw", "roll")])
    fitted = report["weakest_combination"]
    d = np.array(list(fitted["direction"].values()))
    print(f"by default (finest octave, lines painted over, fitted): error per axis "
          f"{np.round(err, 4)} deg, along the weak combination {err @ d:+.4f}, its 1-sigma {fitted['std_deg']:.4f} deg, "
          f"{report['n_triplets_used']} of {report['triplets_all_octaves']} triplets")
    assert not fitted["held_at_calibration"] and report["weak_rule"] == "auto"
    assert report["triplets_all_octaves"] > report["n_triplets_used"]
    assert abs(err @ d) < 3 * fitted["std_deg"]
    assert abs(weak["free_estimate_deg"] - truth_along) > abs(err @ d)   # the bias this removes
    assert np.abs(err - (err @ d) * d).max() < 0.01
    assert np.abs(err).max() < 0.03


def test_command_line_defaults_are_the_configs():
    """The CLI states its defaults without importing the core (fast --help): they must agree."""
    from chutescope.cli.main import build_parser
    from chutescope.core.reconstruction.reconstruct_job import ReconstructConfig

    args = build_parser().parse_args(["reconstruct", "T"])
    config = ReconstructConfig()
    assert args.pose_frames == config.pose_frames
    assert args.max_triplets == config.max_triplets
    assert args.pose_search_deg == config.pose_search_deg
    assert args.pose_finest_octave == config.pose_finest_octave
    assert args.pose_suppress_lines == config.pose_suppress_lines
    assert args.pose_coarse_to_fine == config.pose_coarse_to_fine


def _ring_rig(n: int = 16, radius: float = 0.67, size=(640, 480), f: float = 3300.0) -> Rig:
    """n cameras on a horizontal ring, each looking at the ring's centre (Middlebury's dino ring:
    baselines of every direction, some through the other cameras' fields of view)."""
    from chutescope.core.geometry.camera import Camera

    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        centre = radius * np.array([np.cos(a), np.sin(a), 0.1 * np.sin(3 * a)])
        z = -centre / np.linalg.norm(centre)
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        K = [[f, 0, size[0] / 2 - 0.5], [0, f, size[1] / 2 - 0.5], [0, 0, 1]]
        cams.append(Camera(f"cam{k + 1:02d}", size[0], size[1], K, R=R, t=-R @ centre))
    return Rig(cams)


def test_matching_on_a_ring_of_16_cameras_stays_bounded_in_memory():
    # with the default depth range (5-1000 m) and an object 0.67 m away, the rays' far ends seen
    # past an epipole project thousands of image widths away; unclipped, the k-d tree search
    # along them asked for 788 TiB on the real 16-camera ring
    import tracemalloc
    from types import SimpleNamespace

    from chutescope.core.reconstruction import matching as m

    rig = _ring_rig()
    rng = np.random.default_rng(5)
    X = rng.uniform(-0.05, 0.05, (500, 3))
    desc = rng.normal(size=(500, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    feats = [SimpleNamespace(descriptors=desc) for _ in rig]
    xn = [normalized(c, c.project(X)) for c in rig]
    for opts in (m.MatchOptions(), m.MatchOptions(depth_range_m=(0.4, 1.0))):
        tracemalloc.start()
        found = {}
        for i, j in [(i, j) for i in range(len(rig)) for j in range(i + 1, len(rig))]:
            found[i, j] = len(m.match_pair(rig[i], rig[j], i, j, feats[i], feats[j], xn[i], xn[j], opts))
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 200e6, f"{peak / 1e6:.0f} MB"
        if opts.depth_range_m == (0.4, 1.0):
            # the true matches (same point, same descriptor) are found in every pair that sees them
            assert min(found.values()) >= 450
        else:
            assert max(found.values()) == 0     # no point lies 5 m or farther


def test_clipped_segments_keep_every_candidate_of_the_unclipped_ones():
    from scipy.spatial import cKDTree

    from chutescope.core.reconstruction import matching as m

    rig = _ring_rig(n=6)
    rng = np.random.default_rng(9)
    ci, cj = rig[0], rig[2]
    X = rng.uniform(-0.05, 0.05, (400, 3))
    xn_i = normalized(ci, ci.project(X))
    pix_j = np.vstack([cj.project(X), np.column_stack([rng.uniform(0, 640, 400), rng.uniform(0, 480, 400)])])
    a, b, valid = m._segments(ci, cj, xn_i, (0.3, 1.5))
    gate = 3.0
    a2, b2, valid2 = m.clip_segments(a, b, valid, pix_j.min(0) - gate - 1, pix_j.max(0) + gate + 1)
    assert valid2.sum() > 0 and np.all(np.linalg.norm(b2 - a2, axis=1)[valid2] <= np.hypot(652, 492) + 1e-6)
    tree = cKDTree(pix_j)
    full = m._candidates(pix_j, tree, a, b, valid, gate, 24.0)
    clipped = m._candidates(pix_j, tree, a2, b2, valid2, gate, 24.0)
    assert len(full[0]) > 400 and all(np.array_equal(p, q) for p, q in zip(full, clipped))
    # a segment that misses the box is invalid; one inside it is unchanged
    a3, b3, v3 = m.clip_segments(np.array([[-50.0, -50], [10, 10]]), np.array([[-40.0, -10], [20, 30]]),
                                 np.array([True, True]), (0, 0), (100, 100))
    assert v3.tolist() == [False, True] and np.allclose(a3[1], [10, 10]) and np.allclose(b3[1], [20, 30])
