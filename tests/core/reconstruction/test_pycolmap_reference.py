"""The pycolmap reference pipeline (core/bench/pycolmap_reference.py) on one frame set of the
synthetic ASPIRE uplook take, with the TRUE cameras: enough points, on the true canopy,
unbiased along the viewing rays, sub-pixel reprojection; clear errors for bad input.

Depth precision of this rig at 640x400: z^2 / (f b) = 45^2 / (768 * 0.513) ~ 5 m per pixel
of disparity, so SIFT's ~0.1-0.3 px gives points within ~1 m of the canopy, not cm. The
signed error along camera 1's rays is the sharp check: a half-pixel slip in the pixel
convention biases it by 5-9 m."""
import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")
o3d = pytest.importorskip("open3d")

from chutescope.core.bench.pycolmap_reference import run_pycolmap_reference  # noqa: E402
from chutescope.core.errors import InputError  # noqa: E402
from chutescope.core.geometry.rig_io import load_rig  # noqa: E402
from chutescope.core.synth.uplook import make_uplook_take  # noqa: E402
from chutescope.core.footage.take import load_take  # noqa: E402

# 8-bit conversion: the canopy is dark (~250-2000 DN of 4095) under a bright sky (~3100 DN).
# Stretching [0.04, 0.54] of full scale to [0, 255] (sky saturates) gave the most points
# (388 on frame set 0, against 311 for the plain frame / full_scale * 255 and 349 for gamma 0.5).
STRETCH_LO, STRETCH_SPAN = 0.04, 0.5


@pytest.fixture(scope="module")
def take_dir(tmp_path_factory):
    path = make_uplook_take(tmp_path_factory.mktemp("synth") / "t", width=640, height=400, n_frames=3,
                            drops_per_camera=0, flat_cards=1)
    return path.parent


@pytest.fixture(scope="module")
def true_rig(take_dir):
    return load_rig(take_dir / "truth" / "cameras_true.toml", format="anipose")


@pytest.fixture(autouse=True)
def quiet_colmap():
    before = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2  # COLMAP's INFO log floods -s output
    yield
    pycolmap.logging.minloglevel = before


def frame_set_images(take, k: int) -> dict:
    images = {}
    for name, index in take.time_base.frame_set(k).frames.items():
        src = take.sources[name]
        f = src.read(index) / src.full_scale
        images[name] = np.clip((f - STRETCH_LO) / STRETCH_SPAN * 255 + 0.5, 0, 255).astype(np.uint8)
    return images


def canopy_scene(take_dir, k: int):
    mesh = o3d.io.read_triangle_mesh(str(take_dir / "truth" / "canopy" / f"{k:06d}.ply"))
    assert len(mesh.triangles) > 0
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def test_reference_on_synthetic_frame_sets(take_dir, true_rig, tmp_path):
    take = load_take(take_dir)
    assert take.camera_names == true_rig.names
    for k in (0, 1):  # two calls in one process, each in its own workdir
        images = frame_set_images(take, k)
        r = run_pycolmap_reference(images, true_rig, tmp_path / f"set{k}")
        n = r["n_points"]
        X = r["points_xyz"]
        assert X.shape == (n, 3) and r["track_length"].shape == (n,) and r["reproj_px"].shape == (n,)
        assert set(r["n_features"]) == set(true_rig.names)
        assert set(r["n_matches"]) == {("cam1", "cam2"), ("cam1", "cam3"), ("cam2", "cam3")}
        assert all(v > 0 for v in r["n_matches"].values())
        assert (r["track_length"] >= 2).all()
        assert set(r["timings"]) == {"features", "matching", "triangulation", "total"}
        assert r["timings"]["total"] >= r["timings"]["features"] + r["timings"]["matching"] \
            + r["timings"]["triangulation"]
        for sub in ("images", "database.db", "sparse"):
            assert (tmp_path / f"set{k}" / sub).exists()

        scene = canopy_scene(take_dir, k)
        dist = scene.compute_distance(o3d.core.Tensor(X.astype(np.float32))).numpy()
        # signed error along camera 1's rays: point range minus the surface's range
        c1 = true_rig["cam1"].center
        rng = np.linalg.norm(X - c1, axis=1)
        rays = np.hstack([np.repeat(c1[None], n, 0), (X - c1) / rng[:, None]]).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        along = (rng - hit)[np.isfinite(hit)]

        t = r["timings"]
        print(f"\nframe set {k}: timings features {t['features']:.3f} s, matching {t['matching']:.3f} s, "
              f"triangulation {t['triangulation']:.3f} s, total {t['total']:.3f} s")
        print(f"  features {r['n_features']}")
        print(f"  verified matches {r['n_matches']}")
        print(f"  points {n}, track lengths {dict(zip(*np.unique(r['track_length'], return_counts=True)))}, "
              f"median range {np.median(rng):.2f} m")
        print(f"  reprojection (our Camera.project) median {np.median(r['reproj_px']):.3f} px, "
              f"p90 {np.percentile(r['reproj_px'], 90):.3f} px, max {r['reproj_px'].max():.3f} px")
        print(f"  distance to true canopy median {np.median(dist):.3f} m, p90 {np.percentile(dist, 90):.3f} m; "
              f"along camera 1's rays median {np.median(along):+.3f} m, "
              f"MAD {np.median(np.abs(along - np.median(along))):.3f} m ({along.size} rays hit)")

        assert n >= 200
        assert 40 < np.median(rng) < 55
        assert np.median(r["reproj_px"]) < 0.5
        assert np.median(dist) < 1.2
        assert along.size > 0.7 * n
        assert abs(np.median(along)) < 0.5


def test_bad_input_is_refused(take_dir, true_rig, tmp_path):
    take = load_take(take_dir)
    images = frame_set_images(take, 0)
    missing = {k: v for k, v in images.items() if k != "cam3"}
    with pytest.raises(InputError, match="no image for camera"):
        run_pycolmap_reference(missing, true_rig, tmp_path / "a")
    with pytest.raises(InputError, match="does not have"):
        run_pycolmap_reference({**images, "cam9": images["cam1"]}, true_rig, tmp_path / "b")
    with pytest.raises(InputError, match="calibration is for 640x400"):
        run_pycolmap_reference({**images, "cam2": images["cam2"][:, :320]}, true_rig, tmp_path / "c")
    with pytest.raises(InputError, match="8-bit greyscale"):
        run_pycolmap_reference({**images, "cam2": images["cam2"].astype(np.uint16)}, true_rig, tmp_path / "d")
    with pytest.raises(InputError, match="8-bit greyscale"):
        run_pycolmap_reference({**images, "cam2": np.dstack([images["cam2"]] * 3)}, true_rig, tmp_path / "e")
    (tmp_path / "f").mkdir()
    (tmp_path / "f" / "database.db").write_bytes(b"")
    with pytest.raises(InputError, match="earlier run"):
        run_pycolmap_reference(images, true_rig, tmp_path / "f")
    with pytest.raises(InputError, match="max_features"):
        run_pycolmap_reference(images, true_rig, tmp_path / "g", max_features=0)
    for sub in "abcdeg":  # refused before anything was written
        assert not (tmp_path / sub / "database.db").exists()
