"""The synthetic ASPIRE uplook take: geometry as in the paper, truth consistent with the
footage, drops, flat cards, pose drift, determinism and the refusal to overwrite."""
import csv
import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.geometry.rig_io import load_rig
from chutescope.core.synth import uplook
from chutescope.core.synth.uplook import make_uplook_take

CI = dict(width=160, height=100, n_frames=6, fps=250.0, seed=0, drops_per_camera=2)
D0 = 21.35


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "take"
    path = make_uplook_take(root, **CI)
    assert path == root / "take.toml"
    return root


def rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def truth(take):
    return tomllib.loads((take / "truth" / "truth.toml").read_text())


def files_under(root: Path, sub: str) -> dict:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted((root / sub).rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_differs(take, tmp_path):
    again = make_uplook_take(tmp_path / "again", **CI).parent
    ref = files_under(take, "footage")
    assert len(ref) == 3 * (CI["n_frames"] - CI["drops_per_camera"]) + 3
    assert files_under(again, "footage") == ref
    for sub in ("flat", "truth"):
        assert files_under(again, sub) == files_under(take, sub)
    assert (again / "calibration.toml").read_bytes() == (take / "calibration.toml").read_bytes()
    other = make_uplook_take(tmp_path / "other", **{**CI, "seed": 1}).parent
    png = "footage/cam1/000000.png"
    assert files_under(other, "footage")[png] != ref[png]
    assert (other / "calibration.toml").read_bytes() != (take / "calibration.toml").read_bytes()


def test_rig_matches_the_paper(take):
    rig = load_rig(take / "truth" / "cameras_true.toml")
    assert rig.names == ["cam1", "cam2", "cam3"]
    assert np.allclose(rig["cam1"].R, np.eye(3)) and np.allclose(rig["cam1"].t, 0)
    centres = np.array([c.center for c in rig])
    for i, j in ((0, 1), (1, 2), (0, 2)):
        assert abs(np.linalg.norm(centres[i] - centres[j]) - 0.514) < 0.002
    ring_centre = centres.mean(0)
    assert np.allclose(np.linalg.norm(centres - ring_centre, axis=1), 0.296, atol=1e-9)
    for cam in rig:
        h, v = cam.fov_deg()
        assert abs(h - 47.8) < 0.1 and abs(v - 31.5) < 0.1
        assert cam.fx != pytest.approx(cam.fy, rel=1e-3)          # 3840:2400 aspect, not square pixels
        assert cam.size == (CI["width"], CI["height"])
        off = np.array([cam.cx - (cam.width - 1) / 2, cam.cy - (cam.height - 1) / 2])
        assert 0.2 < np.abs(off).max() < 3.0                    # a few pixels (at 480) off centre, scaled
        assert -0.06 < cam.dist[0] < -0.04
    # all three look up the same axis, toed in to cross it near 45 m
    axes = np.array([c.optical_axis for c in rig])
    mid = axes.mean(0) / np.linalg.norm(axes.mean(0))
    for p, d in zip(centres, axes):
        assert 0.1 < np.degrees(np.arccos(d @ mid)) < 0.6          # toe-in atan(0.296 / 45) = 0.38 deg
        # closest approach of the optical axis to the rig axis (ring_centre + s * mid)
        w0 = p - ring_centre
        b = d @ mid
        s_rig = ((w0 @ mid) - b * (w0 @ d)) / (1 - b * b)
        s_cam = (b * (w0 @ mid) - (w0 @ d)) / (1 - b * b)
        gap = np.linalg.norm(w0 + s_cam * d - s_rig * mid)
        assert gap < 0.01 and 40 < s_rig < 50


def test_canopy_matches_the_paper(take):
    t = truth(take)
    chute = t["parachute"]
    assert chute["gores"] == 80 and chute["nominal_diameter"] == D0
    assert chute["vent_diameter"] == 1.50 and chute["disk_diameter"] == 15.44
    assert chute["gap_height"] == 0.90 and chute["band_height"] == 2.60
    assert chute["suspension_line_length"] == 36.47 and chute["riser_length"] == 7.06
    assert chute["bridle_length"] == 1.35
    # skirt about 45 m up (bridle + riser + lines = 44.9 m), the vent a few metres beyond
    assert 42 < chute["skirt_height_m"] < 46 and 48 < chute["vent_distance_m"] < 53
    import open3d as o3d

    rig = load_rig(take / "truth" / "cameras_true.toml")
    R, origin = rig.rig_frame()
    mesh = o3d.io.read_triangle_mesh(str(take / "truth" / "canopy" / "000000.ply"))
    V = (np.asarray(mesh.vertices) - origin) @ R.T
    assert len(np.asarray(mesh.triangles)) > 5000
    assert 43 < V[:, 2].mean() < 50 and V[:, 2].min() > 40
    # projected diameter ~0.65 D0 (breathing +-3 %), the vent hole excluded from the union only
    area = rows(take / "truth" / "area.csv")
    assert [int(r["frame"]) for r in area] == list(range(CI["n_frames"]))
    for r in area:
        a, a_vent = float(r["area_m2"]), float(r["area_with_vent_m2"])
        assert abs(math.sqrt(4 * a / math.pi) / D0 - 0.65) < 0.035
        assert 0.8 < a - a_vent < 2.0                 # the inflated vent, ~pi * 0.66^2 m^2
    # 80 gores: the outline (union of the projected triangles) bulges 80 times around
    import shapely

    union = shapely.union_all(shapely.polygons(V[:, :2][np.asarray(mesh.triangles)]))
    outline = max(getattr(union, "geoms", [union]), key=lambda g: g.area).exterior
    xy = np.asarray(outline.coords)[:-1]
    assert math.pi * (math.sqrt(4 * float(area[0]["area_m2"]) / math.pi) / 2) ** 2 == pytest.approx(
        shapely.Polygon(outline).area, rel=1e-6)
    rel = xy - np.asarray(shapely.Polygon(outline).centroid.coords[0])
    ang, rad = np.arctan2(rel[:, 1], rel[:, 0]), np.hypot(rel[:, 0], rel[:, 1])
    order = np.argsort(ang)
    grid = np.linspace(-np.pi, np.pi, 2048, endpoint=False)
    rim = np.interp(grid, ang[order], rad[order], period=2 * np.pi)
    spectrum = np.abs(np.fft.rfft(rim - rim.mean()))
    assert 10 + int(np.argmax(spectrum[10:500])) == 80


def test_vent_truth_projects_onto_the_vent_hole(take):
    rig = load_rig(take / "truth" / "cameras_true.toml")
    vent = {int(r["frame"]): np.array([float(r[k]) for k in "xyz"]) for r in rows(take / "truth" / "vent.csv")}
    assert sorted(vent) == list(range(CI["n_frames"]))
    bright, total = 0, 0
    for r in rows(take / "truth" / "recorded.csv"):
        cam = rig[r["camera"]]
        img = cv2.imread(str(take / "footage" / r["camera"] / f"{int(r['frame']):06d}.png"), cv2.IMREAD_UNCHANGED)
        img = img.astype(float)
        X = vent[int(r["slot"])]
        uv = cam.project(X[None])[0]
        assert 0 <= uv[0] <= cam.width - 1 and 0 <= uv[1] <= cam.height - 1
        r_px = 0.66 * cam.fx / np.linalg.norm(X - cam.center)     # inflated vent radius in pixels
        yy, xx = np.mgrid[: cam.height, : cam.width]
        d = np.hypot(xx - uv[0], yy - uv[1])
        fabric = np.median(img[(d > 2 * r_px) & (d < 3 * r_px)])
        sky = np.median(img[:8])
        assert fabric < 0.6 * sky                       # dark canopy fabric around the vent
        centre = img[int(round(uv[1])), int(round(uv[0]))]
        bright += centre > 1.5 * fabric
        total += 1
    assert bright >= 0.75 * total


def test_footage_is_rendered_through_the_true_cameras(take):
    """The canopy silhouette in the footage matches the truth mesh cast through the TRUE
    cameras, and clearly better than through the drifted calibration."""
    import open3d as o3d

    true = load_rig(take / "truth" / "cameras_true.toml")
    believed = load_rig(take / "calibration.toml")
    for r in rows(take / "truth" / "recorded.csv"):
        k = int(r["slot"])
        legacy = o3d.io.read_triangle_mesh(str(take / "truth" / "canopy" / f"{k:06d}.ply"))
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(legacy))
        img = cv2.imread(str(take / "footage" / r["camera"] / f"{int(r['frame']):06d}.png"), cv2.IMREAD_UNCHANGED)
        flat = img / np.load(take / "truth" / "gain" / f"{r['camera']}.npy")
        dark = flat < 0.75 * np.median(flat[:8])
        iou = []
        for rig in (true, believed):
            cam = rig[r["camera"]]
            uv = np.stack(np.meshgrid(np.arange(cam.width), np.arange(cam.height)), -1).astype(float)
            d = cam.unproject(uv)
            rays = np.concatenate([np.broadcast_to(cam.center, d.shape), d], -1).reshape(-1, 6)
            hit = np.isfinite(scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy())
            hit = hit.reshape(cam.height, cam.width)
            ys, xs = np.nonzero(hit)
            box = (slice(ys.min() - 3, ys.max() + 4), slice(xs.min() - 3, xs.max() + 4))
            iou.append((hit[box] & dark[box]).sum() / (hit[box] | dark[box]).sum())
        assert iou[0] > 0.92, (r["camera"], k, iou)
        if r["camera"] != "cam1":
            assert iou[0] > iou[1] + 0.02, (r["camera"], k, iou)


def test_dropped_frames_are_invisible_but_in_the_timestamps(take):
    fps, n = CI["fps"], CI["n_frames"]
    dropped = {}
    for r in rows(take / "truth" / "dropped.csv"):
        dropped.setdefault(r["camera"], []).append(int(r["slot"]))
        assert float(r["time_s"]) == pytest.approx(int(r["slot"]) / fps, abs=1e-12)
    assert sorted(dropped) == ["cam1", "cam2", "cam3"]
    sets = [tuple(sorted(v)) for v in dropped.values()]
    assert len(set(sets)) == 3                               # a different set per camera
    for name, slots in dropped.items():
        assert len(slots) == CI["drops_per_camera"] and 0 not in slots and n - 1 not in slots
        pngs = sorted((take / "footage" / name).glob("*.png"))
        assert [p.name for p in pngs] == [f"{i:06d}.png" for i in range(n - len(slots))]
        stamps = rows(take / "footage" / f"{name}_timestamps.csv")
        assert list(stamps[0]) == ["frame", "time_s"]
        assert [int(s["frame"]) for s in stamps] == list(range(len(pngs)))
        t = np.array([float(s["time_s"]) for s in stamps])
        gaps = np.round(np.diff(t) * fps).astype(int)
        assert sorted(set(gaps.tolist())) == [1, 2] and (gaps == 2).sum() == len(slots)
        assert np.all(np.abs(np.diff(t) * fps - gaps) < 3e-3)   # jitter of microseconds
        slots_seen = np.round(t * fps).astype(int)
        assert sorted(set(range(n)) - set(slots_seen.tolist())) == sorted(slots)
        assert np.all(np.abs(t - slots_seen / fps) <= 5e-6) and np.any(t != slots_seen / fps)


def test_take_loads_and_resequences(take):
    from chutescope.core.footage.take import load_take

    tk = load_take(take)
    tk.validate()
    assert tk.camera_names == ["cam1", "cam2", "cam3"] and tk.fps == CI["fps"]
    assert tk.ground_truth == take / "truth" / "truth.toml"
    assert all(len(c.flat_field["gray"]) == 4 and len(c.flat_field["white"]) == 4 for c in tk.cameras)
    tb = tk.time_base
    for r in rows(take / "truth" / "dropped.csv"):
        timing = tb.timings[tb.camera_row(r["camera"])]
        assert int(r["slot"]) in timing.dropped_slots.tolist()
    assert sum(len(t.dropped_slots) for t in tb.timings) == 3 * CI["drops_per_camera"]


def _smooth(img):
    """Least-squares fit of a 2D polynomial of degree 4 (the smooth part of a flat card)."""
    h, w = img.shape
    y, x = np.mgrid[:h, :w]
    x = (x / (w - 1)) * 2 - 1
    y = (y / (h - 1)) * 2 - 1
    A = np.stack([x ** i * y ** j for i in range(5) for j in range(5 - i)], -1).reshape(-1, 15)
    coef, *_ = np.linalg.lstsq(A, img.ravel(), rcond=None)
    return (A @ coef).reshape(h, w)


def test_flat_cards_recover_the_gain_pattern(take):
    tk = tomllib.loads((take / "take.toml").read_text())
    for entry in tk["camera"]:
        name = entry["name"]
        truth_gain = np.load(take / "truth" / "gain" / f"{name}.npy").astype(float)
        assert truth_gain.shape == (CI["height"], CI["width"])
        fpn_true = truth_gain / _smooth(truth_gain)
        assert 0.015 < fpn_true.std() < 0.05                      # a few % fixed-pattern noise
        for kind, level in (("gray", 0.42), ("white", 0.82)):
            cards = [cv2.imread(str(take / f), cv2.IMREAD_UNCHANGED) for f in entry["flat_field"][kind]]
            assert len(cards) == 4 and all(c.dtype == np.uint16 and c.max() <= 4095 for c in cards)
            mean = np.mean(cards, axis=0)
            assert abs(np.median(mean) / (level * uplook.EXPOSURE_DN) - 1) < 0.1
            fpn = mean / _smooth(mean)
            r = np.corrcoef(fpn.ravel(), fpn_true.ravel())[0, 1]
            assert r > 0.9, (name, kind, r)
    # the footage carries the same pattern: the sky in camera 1's top-left corner, all frames
    frames = np.array([cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in
                       sorted((take / "footage" / "cam1").glob("*.png"))], dtype=float)
    top = frames[:, :30, :30].mean(0)
    g = np.load(take / "truth" / "gain" / "cam1.npy")[:30, :30].astype(float)
    hp = lambda a: (a - cv2.GaussianBlur(a, (0, 0), 3)).ravel()  # noqa: E731
    assert np.corrcoef(hp(top), hp(g))[0, 1] > 0.6


def test_calibration_has_the_pose_drift(take):
    believed = load_rig(take / "calibration.toml")
    true = load_rig(take / "truth" / "cameras_true.toml")
    assert believed.names == true.names
    drift = truth(take)["drift"]
    for b, t in zip(believed, true):
        assert np.allclose(b.K, t.K) and np.allclose(b.dist, t.dist) and b.size == t.size
        assert np.allclose(b.center, t.center, atol=1e-9)
        dR = b.R @ t.R.T
        angle = math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        if b.name == "cam1":
            assert angle < 1e-6 and np.allclose(b.R, np.eye(3)) and np.allclose(b.t, 0)
        else:
            assert 0.1 < angle < 0.7
            assert angle == pytest.approx(drift[b.name]["angle_deg"], abs=1e-6)
            for k in ("pitch_deg", "yaw_deg", "roll_deg"):
                assert 0.1 <= abs(drift[b.name][k]) <= 0.4


def test_refuses_a_non_empty_folder_and_writes_nothing(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(InputError, match="not empty"):
        make_uplook_take(out, **CI)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert (out / "notes.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        make_uplook_take(tmp_path / "file", **CI)
    with pytest.raises(InputError, match="do not fit"):
        make_uplook_take(tmp_path / "short", **{**CI, "n_frames": 4, "drops_per_camera": 2})
    assert not (tmp_path / "short").exists()


def test_an_empty_folder_is_used(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    path = make_uplook_take(out, width=64, height=40, n_frames=2, drops_per_camera=0, noise=False)
    assert path == out / "take.toml" and path.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]          # no temporary sibling left
    assert len(list((out / "footage" / "cam3").glob("*.png"))) == 2
    assert rows(out / "truth" / "dropped.csv") == []
    img = cv2.imread(str(out / "footage" / "cam1" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (40, 64) and img.dtype == np.uint16


def test_failure_leaves_nothing_behind(tmp_path, monkeypatch):
    calls = []

    def broken(path, img):
        calls.append(path)
        if len(calls) > 28:                      # the cards (24) went through, then footage fails
            raise OSError("disk full")
        return cv2.imwrite(str(path), img)

    monkeypatch.setattr(uplook, "_write_png", broken)
    with pytest.raises(OSError, match="disk full"):
        make_uplook_take(tmp_path / "take", **{**CI, "n_frames": 3, "drops_per_camera": 0})
    assert list(tmp_path.iterdir()) == []


def test_rig_matches_the_papers_table_4(take):
    """d12 = d13 = 0.514 m (0.296·√3 = 0.5127), θ12 = +60°, θ13 = −60° as in Table 4."""
    from chutescope.core.geometry.rig_io import load_rig

    rel = load_rig(take / "truth" / "cameras_true.toml").relative_to_first()
    assert [r["distance_m"] for r in rel[1:]] == pytest.approx([0.5127, 0.5127], abs=0.002)
    assert [r["angle_deg"] for r in rel[1:]] == pytest.approx([60.0, -60.0], abs=0.5)
