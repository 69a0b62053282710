"""Vent tracking: the sub-pixel disk measurement, robust multi-view triangulation, distance
smoothing, and the take-level job against the synthetic truth (issue 5).

Figures the take-level tests hold (640x400 takes, true rig, so that calibration drift does
not mix in): with no suspension lines crossing the hole, 2D RMS <= 0.1 px per camera and 3D
depth / lateral RMS within 1.5x of what the rig geometry allows at the measured 2D error;
with the lines (6-14 cross the hole in most views), fewer than 15 % of frame sets rejected
and the distance-smoothed trajectory better than the raw one in depth.
"""
import csv
import shutil

import cv2
import numpy as np
import pytest

from chutescope.cli.main import main as cli_main
from chutescope.core.tracking import vent_tracker as vt
from chutescope.core.errors import InputError
from chutescope.core.synth.uplook import aspire_rig, make_uplook_take
from chutescope.core.synth.vent_truth import vent_track_accuracy
from chutescope.core.tracking.track_files import TRACK_2D_COLUMNS, TRACK_COLUMNS, read_track_2d_csv, read_track_csv
from chutescope.core.tracking.track_job import TrackConfig, run_tracking
from chutescope.core.tracking.track_triangulation import triangulate_track
from chutescope.core.tracking.trajectory import distance_smoothed
from chutescope.core.footage.take import load_take


def _disk_image(centre, radius, size=(120, 160), lines=(), seed=0, ss=8):
    """A bright disk on darker texture, supersampled (exact coverage to 1/ss^2), with noise;
    `lines`: (angle_deg, offset_px) dark lines 0.3 px wide crossing the image."""
    rng = np.random.default_rng(seed)
    H, W = size
    y, x = (np.mgrid[0:H * ss, 0:W * ss] + 0.5) / ss - 0.5
    inside = np.hypot(x - centre[0], y - centre[1]) <= radius
    img = np.where(inside, 0.85, 0.3).astype(np.float64)
    for ang, off in lines:
        n = np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
        d = (x - centre[0]) * n[0] + (y - centre[1]) * n[1] - off
        img = np.where(np.abs(d) < 0.15, 0.1, img)
    img = img.reshape(H, ss, W, ss).mean(axis=(1, 3))
    img *= 1 + 0.03 * cv2.GaussianBlur(rng.normal(0, 1, (H, W)), (0, 0), 3)   # fabric texture
    return (img * 3900 + rng.normal(0, 6, (H, W))).astype(np.float32)


def test_disk_centre_is_sub_pixel_and_unbiased():
    rng = np.random.default_rng(1)
    errs = []
    for i in range(40):
        c = np.array([80.0, 60.0]) + rng.uniform(-0.5, 0.5, 2)
        r = rng.uniform(8, 14)
        img = _disk_image(c, r, seed=i)
        p = vt.measure(img, c + rng.uniform(-2, 2, 2), r * 0.95, half=6)
        errs.append(p.uv - c)
    errs = np.array(errs)
    assert np.sqrt((errs ** 2).sum(1).mean()) < 0.08   # the issue asks 0.1 px; measured 0.052
    assert np.all(np.abs(errs.mean(0)) < 0.02)


def test_thin_lines_across_the_hole_barely_move_the_centre_but_lower_the_score():
    c, r = np.array([80.3, 59.6]), 12.0
    clear = vt.measure(_disk_image(c, r), c + 1.0, r, half=6)
    lines = [(10, -7.0), (15, -3.5), (20, 0.5), (25, 4.0), (30, 8.0)]
    crossed = vt.measure(_disk_image(c, r, lines=lines), c + 1.0, r, half=6)
    assert np.hypot(*(crossed.uv - c)) < 0.15
    assert crossed.score < clear.score - 0.02


def test_acquisition_finds_the_hole_not_texture_specks():
    c, r = np.array([101.4, 70.2]), 11.0
    img = _disk_image(c, r, size=(160, 220))
    for sx, sy in ((30, 30), (180, 40), (40, 130)):   # small bright specks, better correlated at small radii
        cv2.circle(img, (sx, sy), 3, float(img.max()), -1)
    found = vt.acquire(img)
    assert found and np.hypot(*(found[0].uv - c)) < 0.5 and abs(found[0].radius - r) < 1.5


def test_triangulation_drops_the_wrong_view_and_says_why():
    rig = aspire_rig(1280, 800)
    rng = np.random.default_rng(0)
    X = np.array([0.5, -0.3, 50.0]) + rng.normal(0, 2, (50, 3))
    uv = np.stack([c.project(X) for c in rig], 1) + rng.normal(0, 0.05, (50, 3, 2))
    uv[5, 1] += 10                      # a mistracked view among three: dropped, the point kept
    uv[6, 0] = np.nan                   # two views left: fine
    uv[7, :2] = np.nan                  # one view: no point
    uv[8, 0] += 5
    uv[8, 1] = np.nan                   # two views that disagree: no majority, no point
    t = triangulate_track(rig, uv, max_reproj_px=0.5)
    assert t.status[5] == "ok" and t.view_status[5, 1] == "reprojection" and t.n_views[5] == 2
    assert t.status[6] == "ok" and t.view_status[6, 0] == "no observation"
    assert t.status[7] == "one view" and np.all(np.isnan(t.xyz[7]))
    assert t.status[8] == "views disagree" and np.all(np.isnan(t.xyz[8]))
    good = t.ok
    assert good.sum() == 48
    assert np.median(np.linalg.norm(t.xyz[good] - X[good], axis=1)) < 0.5


def test_distance_smoothing_removes_depth_noise_and_transients():
    rng = np.random.default_rng(2)
    t = np.arange(400) / 250
    origin = np.zeros(3)
    direction = np.stack([0.05 * np.sin(3 * t), 0.03 * np.cos(2 * t), np.ones_like(t)], 1)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    r = 50 + 0.8 * t - 0.3 * t ** 2
    truth = direction * r[:, None]
    noisy = direction * (r + rng.normal(0, 0.4, len(t)))[:, None]
    noisy[100:110] = direction[100:110] * (r[100:110] + 4.0)[:, None]   # an occlusion transient
    noisy[50] = np.nan
    smooth, r_fit = distance_smoothed(t, noisy, origin)
    ok = np.isfinite(noisy[:, 0])
    assert np.isnan(smooth[50]).all()
    err_raw = np.linalg.norm(noisy[ok] - truth[ok], axis=1)
    err_smooth = np.linalg.norm(smooth[ok] - truth[ok], axis=1)
    assert np.sqrt(np.mean(err_smooth ** 2)) < 0.2 * np.sqrt(np.mean(err_raw ** 2))
    # the angles are kept exactly
    cosang = np.einsum("ij,ij->i", smooth[ok], noisy[ok]) / np.linalg.norm(smooth[ok], axis=1) / \
        np.linalg.norm(noisy[ok], axis=1)
    assert np.all(cosang > 1 - 1e-12)


# ---- take-level ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clear_take(tmp_path_factory):
    """No suspension lines: the vent is unoccluded in every view."""
    return make_uplook_take(tmp_path_factory.mktemp("vent") / "clear", width=640, height=400, n_frames=12,
                            suspension_lines=False).parent


@pytest.fixture(scope="module")
def lined_take(tmp_path_factory):
    return make_uplook_take(tmp_path_factory.mktemp("vent") / "lined", width=640, height=400, n_frames=40).parent


def _true_rig(take):
    return str(take / "truth" / "cameras_true.toml")


def test_unoccluded_vent_meets_the_2d_target_and_the_geometry_bound(clear_take):
    s = run_tracking(load_take(clear_take), config=TrackConfig(rig=_true_rig(clear_take)))
    assert s["frames_ok"] == s["frame_sets"]
    a = vent_track_accuracy(clear_take)
    for name, e in a["views_2d"].items():
        assert e["n"] >= 10 and e["rms_px"] <= 0.1, (name, e)
    b, raw, smooth = a["bound"], a["points_3d"]["raw"], a["points_3d"]["smooth"]
    assert raw["lateral_rms_m"] <= 1.5 * b["lateral_rms_m"]
    assert raw["depth_rms_m"] <= 1.5 * b["depth_rms_m"]
    assert smooth["depth_rms_m"] < raw["depth_rms_m"]


def test_lines_crossing_the_hole_rejections_and_smoothing(lined_take):
    s = run_tracking(load_take(lined_take), config=TrackConfig(rig=_true_rig(lined_take)))
    a = vent_track_accuracy(lined_take)
    assert a["rejected_fraction"] < 0.15
    assert a["points_3d"]["smooth"]["depth_rms_m"] < a["points_3d"]["raw"]["depth_rms_m"]
    assert a["points_3d"]["raw"]["lateral_rms_m"] <= 2.0 * a["bound"]["lateral_rms_m"]
    # every rejection is counted per camera and reason; dropped frames are named
    counts = s["counts"]["cameras"]
    assert all(sum(c.values()) == s["frame_sets"] for c in counts.values())
    assert all(c.get("dropped", 0) == 2 for c in counts.values())
    out = lined_take / "analysis" / "tracks"
    with open(out / "vent.csv") as f:
        assert next(csv.reader(f)) == TRACK_COLUMNS
    with open(out / "vent_2d.csv") as f:
        assert next(csv.reader(f)) == TRACK_2D_COLUMNS
    tr = read_track_csv(out / "vent.csv")
    assert np.all(np.isfinite(tr.xyz[tr.ok])) and np.all(np.isnan(tr.xyz[~tr.ok]))
    assert np.all(np.isfinite(tr.xyz_smooth[tr.ok]))
    views = read_track_2d_csv(out / "vent_2d.csv")
    assert set(views) == {"cam1", "cam2", "cam3"} and all(len(v.frame) == s["frame_sets"] for v in views.values())


def test_start_in_the_middle_tracks_both_ways(lined_take):
    s = run_tracking(load_take(lined_take), start=20, config=TrackConfig(rig=_true_rig(lined_take)))
    assert s["start_frame"] == 20
    tr = read_track_csv(lined_take / "analysis" / "tracks" / "vent.csv")
    assert tr.ok[:20].sum() >= 15 and tr.ok[20:].sum() >= 15


def _blank(take, camera, frames, value=None):
    """Overwrite recorded frames of a camera with a flat image (the vent gone)."""
    for i in frames:
        path = take / "footage" / camera / f"{i:06d}.png"
        if not path.is_file():       # past the camera's last recorded frame
            continue
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(path), np.full_like(img, int(np.median(img)) if value is None else value))


@pytest.fixture
def broken_take(lined_take, tmp_path):
    dst = tmp_path / "take"
    shutil.copytree(lined_take, dst, ignore=shutil.ignore_patterns("analysis"))
    return dst


def test_vent_lost_for_many_frames_and_seen_by_one_camera(broken_take):
    # every camera loses the vent for frames 8..21; cameras 2 and 3 also for 26..31 (one view left)
    for cam in ("cam1", "cam2", "cam3"):
        _blank(broken_take, cam, range(8, 22))
    for cam in ("cam2", "cam3"):
        _blank(broken_take, cam, range(26, 32))
    run_tracking(load_take(broken_take), start=0, config=TrackConfig(rig=_true_rig(broken_take)))
    tr = read_track_csv(broken_take / "analysis" / "tracks" / "vent.csv")
    lost = [k for k in range(len(tr.frame)) if tr.status[k] != "ok"]
    assert len(lost) >= 12 and all(np.isnan(tr.xyz[k]).all() for k in lost)   # nothing invented
    assert tr.ok[30:].sum() >= 5                                                # re-acquired after the gap
    assert any(s.startswith("one view") for s in tr.status[24:34])
    assert all(("not found" in s) or ("low score" in s) or ("dropped" in s) or s == "ok" or "no views" in s
               or "one view" in s for s in tr.status)


def test_wrong_template_size_gives_statuses_not_positions(lined_take, tmp_path):
    dst = tmp_path / "take"
    shutil.copytree(lined_take, dst, ignore=shutil.ignore_patterns("analysis"))
    s = run_tracking(load_take(dst), config=TrackConfig(rig=_true_rig(dst), vent_radius_px=40.0))   # ~4x the vent
    tr = read_track_csv(dst / "analysis" / "tracks" / "vent.csv")
    assert np.all(np.isnan(tr.xyz[~tr.ok]))                      # nothing invented
    assert tr.ok.sum() < 0.5 * len(tr.frame)
    assert any("--vent-radius-px" in n for n in s["notes"])      # the summary says what to check
    views = read_track_2d_csv(dst / "analysis" / "tracks" / "vent_2d.csv")
    assert sum(v.status.count("low score") for v in views.values()) > 20


def test_vent_never_found_fails_cleanly(lined_take, tmp_path):
    dst = tmp_path / "take"
    shutil.copytree(lined_take, dst, ignore=shutil.ignore_patterns("analysis"))
    for cam in ("cam1", "cam2", "cam3"):
        _blank(dst, cam, range(0, 40), value=1000)
    code = cli_main(["track", str(dst), "--rig", _true_rig(dst)])
    assert code == 1
    tr = read_track_csv(dst / "analysis" / "tracks" / "vent.csv")
    assert not tr.ok.any() and np.all(np.isnan(tr.xyz))
    # one picture per camera of what acquisition saw, named in the summary's note
    import json
    s = json.loads((dst / "analysis" / "tracks" / "vent_summary.json").read_text())
    assert s["status"] == "failed" and len(s["diagnostics"]) == 3
    for path in s["diagnostics"]:
        img = cv2.imread(path)
        assert img is not None and img.shape[:2] == (400, 640) and path in s["notes"][-1]


def test_command_line(lined_take, capsys):
    assert cli_main(["track", str(lined_take), "--target", "vent", "--rig", _true_rig(lined_take)]) == 0
    out = capsys.readouterr().out
    assert "frame sets triangulated" in out and "against the synthetic truth" in out
    assert cli_main(["track", str(lined_take), "--start", "999"]) == 2
    with pytest.raises(InputError):
        TrackConfig.from_dict({"radius": 3})


def test_hint_and_size_from_the_lenses(lined_take):
    # the vent's 1.32 m inflated diameter at ~50 m, through each camera's focal length
    s = run_tracking(load_take(lined_take), config=TrackConfig(rig=_true_rig(lined_take), vent_diameter_m=1.32, range_m=50.0))
    assert s["frames_ok"] >= 34
    with pytest.raises(InputError):
        run_tracking(load_take(lined_take), config=TrackConfig(vent_diameter_m=1.3))
    # "one click": a position a few pixels off the vent in one camera at the start frame
    first = read_track_2d_csv(lined_take / "analysis" / "tracks" / "vent_2d.csv")["cam1"]
    k = int(np.flatnonzero([st == "ok" for st in first.status])[0])
    click = (first.uv[k] + [4.0, -3.0]).tolist()
    s = run_tracking(load_take(lined_take), start=k, config=TrackConfig(rig=_true_rig(lined_take), hints={"cam1": click}))
    assert s["start_frame"] == k and s["frames_ok"] >= 34


def test_a_dark_vent_in_bright_fabric_is_found_and_tracked_as_well(clear_take, tmp_path):
    # the same take with every frame negated (a stratospheric sky: bright fabric, dark hole):
    # acquisition finds the hole's polarity from the image, and the track is the bright one's
    dark = tmp_path / "dark"
    shutil.copytree(clear_take, dark)
    take = load_take(dark)
    n_images = 0
    for name in take.camera_names:
        for f in sorted(take.sources[name].path.iterdir()):
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if img is None:
                continue
            full = int(take.sources[name].full_scale)
            cv2.imwrite(str(f), (full - np.minimum(img, full)).astype(img.dtype))
            n_images += 1
    assert n_images >= 10 * len(take.camera_names)      # 12 frame sets, a few frames dropped
    bright = run_tracking(load_take(clear_take), config=TrackConfig(rig=_true_rig(clear_take)))
    s = run_tracking(load_take(dark), config=TrackConfig(rig=_true_rig(dark)))
    assert bright["vent_polarity"] == "bright" and s["vent_polarity"] == "dark"
    assert s["frames_ok"] == s["frame_sets"]
    a, b = read_track_csv(dark / "analysis" / "tracks" / "vent.csv"), \
        read_track_csv(clear_take / "analysis" / "tracks" / "vent.csv")
    assert np.nanmax(np.linalg.norm(a.xyz - b.xyz, axis=1)) < 0.05


def test_tilt_pivot_is_given_found_or_the_rig_origin_and_says_which(clear_take, monkeypatch):
    from chutescope.core.tracking import confluence

    take = load_take(clear_take)
    # no suspension lines in this take: no confluence, the rig origin, and the note says so
    s = run_tracking(take, config=TrackConfig(rig=_true_rig(clear_take)))
    assert s["tilt_pivot_source"] == "the rig origin (no confluence found)"
    assert any("confluence was not found" in n for n in s["notes"]), s["notes"]
    s = run_tracking(take, config=TrackConfig(rig=_true_rig(clear_take), pivot=[0.0, 0.2, 8.0]))
    assert s["tilt_pivot_source"] == "given (--pivot)" and s["tilt_pivot"] == [0.0, 0.2, 8.0]
    s = run_tracking(take, config=TrackConfig(rig=_true_rig(clear_take), confluence=False))
    assert s["tilt_pivot_source"] == "the rig origin" and s["confluence"] is None

    def found_at(xyz):
        def fake(rig, frames):
            list(frames)
            return confluence.ConfluenceEstimate(xyz=np.asarray(xyz, float), sigma_m=np.full(3, 0.01),
                                                 frame_sets=[0], per_frame={0: np.asarray(xyz, float)})
        return fake
    # a point as far as the vent is the gore seams', not the lines': refused
    monkeypatch.setattr(confluence, "estimate_confluence", found_at([0.0, 0.3, 47.0]))
    s = run_tracking(take, config=TrackConfig(rig=_true_rig(clear_take)))
    assert s["tilt_pivot_source"] == "the rig origin (no confluence found)"
    assert any("not clearly nearer than the vent" in n for n in s["notes"]), s["notes"]
    monkeypatch.setattr(confluence, "estimate_confluence", found_at([0.0, 0.24, 8.4]))
    s = run_tracking(take, config=TrackConfig(rig=_true_rig(clear_take)))
    assert s["tilt_pivot_source"].startswith("the suspension lines' confluence") and s["tilt_pivot"] == [0.0, 0.24, 8.4]
    # a failure in the search costs the pivot, never the finished track

    def broken(rig, frames):
        raise np.linalg.LinAlgError("singular")
    monkeypatch.setattr(confluence, "estimate_confluence", broken)
    s = run_tracking(take, config=TrackConfig(rig=_true_rig(clear_take)))
    assert s["frames_ok"] == s["frame_sets"] and s["tilt_pivot_source"] == "the rig origin (no confluence found)"
    assert any("LinAlgError" in n for n in s["notes"])
