"""Rig calibration formats: lossless round trips, the conventions of each format, and the
errors a user gets for bad files (each an InputError naming the file)."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.geometry.camera import Camera, Rig
from chutescope.core.errors import InputError
from chutescope.core.geometry.rotation import quaternion_from_rotation, rodrigues_from_rotation, rotation_from_quaternion, rotation_from_rodrigues
from chutescope.core.geometry.rig_io import load_rig, save_rig

CALISCOPE = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "caliscope_4cam"
TOL = 1e-9


def rotation(rvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))[0]


@pytest.fixture
def rig3() -> Rig:
    """Three cameras: off-centre principal points, fx != fy, 5- and 8-coefficient distortion,
    and rotations at the awkward angles (tiny, near pi, generic)."""
    rng = np.random.default_rng(7)
    rvecs = [np.array([3e-7, -1e-7, 2e-7]),                    # cv2.Rodrigues would round this to 0
             np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5]) * (math.pi - 1e-7),
             rng.normal(size=3)]
    cams = []
    for i, (nd, rv) in enumerate(zip((5, 8, 5), rvecs)):
        K = np.array([[1400 + rng.uniform(-100, 100), 0.0, 960 + rng.uniform(40, 90)],
                      [0.0, 1420 + rng.uniform(-100, 100) + 17.3, 540 - rng.uniform(30, 70)],
                      [0.0, 0.0, 1.0]])
        dist = rng.normal(size=nd) * 0.05
        cams.append(Camera(f"cam{i + 1}", 1920, 1080, K, dist, rotation(rv), rng.normal(size=3) * 2))
    return Rig(cams)


def assert_same_rig(a: Rig, b: Rig, same_dist_length: bool = True):
    assert b.names == a.names
    for ca, cb in zip(a, b):
        assert cb.size == ca.size
        np.testing.assert_allclose(cb.K, ca.K, rtol=0, atol=TOL)
        np.testing.assert_allclose(cb.dist8, ca.dist8, rtol=0, atol=TOL)
        if same_dist_length:
            assert cb.dist.size == ca.dist.size
        np.testing.assert_allclose(cb.R, ca.R, rtol=0, atol=TOL)
        np.testing.assert_allclose(cb.t, ca.t, rtol=0, atol=TOL)


# ---- round trips ---------------------------------------------------------------------------
@pytest.mark.parametrize("fmt,name", [("anipose", "calibration.toml"), ("opencv", "rig.yaml"),
                                      ("opencv", "rig.xml"), ("colmap", "model")])
@pytest.mark.parametrize("explicit", [False, True])
def test_round_trip_is_lossless(tmp_path, rig3, fmt, name, explicit):
    out = save_rig(rig3, tmp_path / name, format=fmt if explicit else None)
    assert out.exists()
    back = load_rig(out, format=fmt if explicit else None)
    # COLMAP stores k1..k6 as 4 (OPENCV) or 8 (FULL_OPENCV) numbers; the values still match.
    assert_same_rig(rig3, back, same_dist_length=(fmt != "colmap"))
    assert back.source is not None


def test_round_trip_is_bit_exact_for_toml_and_filestorage(tmp_path, rig3):
    """tomli_w writes repr(float) and FileStorage writes %.17g: K, dist and t come back bit for bit."""
    for name in ("a.toml", "b.yaml", "c.xml"):
        back = load_rig(save_rig(rig3, tmp_path / name))
        for ca, cb in zip(rig3, back):
            assert np.array_equal(ca.K, cb.K) and np.array_equal(ca.dist, cb.dist) and np.array_equal(ca.t, cb.t)


def test_cv2_rodrigues_would_not_be_lossless(rig3):
    """Why the rotation conversion is our own: cv2 rounds a 3.7e-7 rad rotation to zero."""
    R = rig3[0].R
    assert np.allclose(cv2.Rodrigues(R)[0].ravel(), 0.0, atol=0)       # OpenCV's shortcut
    np.testing.assert_allclose(rotation_from_rodrigues(rodrigues_from_rotation(R)), R, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rodrigues_from_rotation(R), [3e-7, -1e-7, 2e-7], rtol=1e-9, atol=0)


def test_anipose_writes_metadata_and_rodrigues(tmp_path, rig3):
    import tomllib

    out = save_rig(rig3, tmp_path / "calibration.toml")
    data = tomllib.loads(out.read_text())
    assert data["metadata"] == {"adjusted": False, "error": 0.0, "units": "m"}
    assert [data[f"cam_{i}"]["name"] for i in range(3)] == rig3.names
    assert data["cam_1"]["size"] == [1920, 1080] and isinstance(data["cam_1"]["size"][0], int)
    assert len(data["cam_1"]["distortions"]) == 8
    np.testing.assert_allclose(rotation(data["cam_2"]["rotation"]), rig3[2].R, atol=1e-12)


def test_opencv_writes_per_camera_layout(tmp_path, rig3):
    out = save_rig(rig3, tmp_path / "rig.yml")
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    names = fs.getNode("camera_names")
    assert [names.at(i).string() for i in range(names.size())] == rig3.names
    node = fs.getNode("cam2")
    np.testing.assert_array_equal(node.getNode("K").mat(), rig3[1].K)
    assert node.getNode("D").mat().shape == (1, 8)
    assert node.getNode("T").mat().shape == (3, 1)
    size = node.getNode("image_size")
    assert [int(size.at(i).real()) for i in range(2)] == [1920, 1080]
    fs.release()


# ---- rotation conversions ------------------------------------------------------------------
def test_rodrigues_matches_opencv_and_known_values():
    rng = np.random.default_rng(3)
    for _ in range(200):
        rv = rng.normal(size=3) * rng.uniform(0.01, 1.0)
        np.testing.assert_allclose(rotation_from_rodrigues(rv), rotation(rv), rtol=0, atol=1e-14)
        if np.linalg.norm(rv) < math.pi:
            np.testing.assert_allclose(rodrigues_from_rotation(rotation(rv)), rv, rtol=0, atol=1e-12)
    Rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_from_rodrigues([0, 0, math.pi / 2]), Rz90, atol=1e-15)
    np.testing.assert_allclose(rodrigues_from_rotation(Rz90), [0, 0, math.pi / 2], atol=1e-15)
    np.testing.assert_array_equal(rotation_from_rodrigues([0, 0, 0]), np.eye(3))
    assert np.all(np.isnan(rotation_from_rodrigues([np.nan, 0, 0])))


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, 0.7, 3.0, math.pi - 1e-9, math.pi])
def test_rotation_round_trips_at_every_angle(angle):
    rng = np.random.default_rng(11)
    for _ in range(50):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = rotation_from_rodrigues(axis * angle)
        assert abs(np.linalg.det(R) - 1) < 1e-12
        np.testing.assert_allclose(rotation_from_rodrigues(rodrigues_from_rotation(R)), R, rtol=0, atol=1e-14)
        np.testing.assert_allclose(rotation_from_quaternion(*quaternion_from_rotation(R)), R, rtol=0, atol=1e-14)
        assert np.linalg.norm(rodrigues_from_rotation(R)) == pytest.approx(angle, abs=1e-9)


def test_quaternion_convention_is_colmaps():
    """COLMAP's (QW, QX, QY, QZ): 90 degrees about z is (cos 45, 0, 0, sin 45)."""
    q = quaternion_from_rotation(np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]))
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)], atol=1e-15)


# ---- COLMAP against pycolmap ---------------------------------------------------------------
def test_colmap_model_reads_in_pycolmap_with_half_pixel_shift(tmp_path, rig3):
    pycolmap = pytest.importorskip("pycolmap")
    folder = save_rig(rig3, tmp_path / "model")
    assert (folder / "points3D.txt").is_file()
    rec = pycolmap.Reconstruction(str(folder))
    assert rec.num_images() == 3 and rec.num_cameras() == 3
    rng = np.random.default_rng(5)
    by_name = {img.name: img for img in rec.images.values()}
    assert sorted(by_name) == sorted(rig3.names)
    for cam in rig3:
        img = by_name[cam.name]
        pc = rec.cameras[img.camera_id]
        assert (pc.width, pc.height) == cam.size
        assert pc.model_name == ("FULL_OPENCV" if np.any(cam.dist8[4:]) else "OPENCV")
        assert pc.principal_point_x == pytest.approx(cam.cx + 0.5, abs=1e-12)
        assert pc.principal_point_y == pytest.approx(cam.cy + 0.5, abs=1e-12)
        M = img.cam_from_world().matrix()
        np.testing.assert_allclose(M[:, :3], cam.R, atol=1e-12)
        np.testing.assert_allclose(M[:, 3], cam.t, atol=1e-12)
        # Points in front of the camera, within about a third of the field of view.
        Xc = np.column_stack([rng.uniform(-0.3, 0.3, 20), rng.uniform(-0.2, 0.2, 20), rng.uniform(2, 8, 20)])
        Xc[:, :2] *= Xc[:, 2:]
        X = (Xc - cam.t) @ cam.R                                       # world points
        uv_colmap = pc.img_from_cam(img.cam_from_world() * X)
        np.testing.assert_allclose(cam.project(X), uv_colmap - 0.5, rtol=0, atol=1e-7)
        # and the shift is really there (not a convention that happens to cancel out)
        assert np.abs(cam.project(X) - uv_colmap).max() == pytest.approx(0.5, abs=1e-7)


def test_colmap_reads_a_model_written_by_pycolmap(tmp_path):
    """Our reader against COLMAP's own writer: frames.txt/rigs.txt present, names with folders,
    several models, quaternion order and the 0.5 px shift."""
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction()
    specs = [("SIMPLE_RADIAL", [800.0, 320.5, 240.5, -0.05]),
             ("PINHOLE", [810.0, 805.0, 330.25, 236.75]),
             ("OPENCV", [900.0, 880.0, 300.0, 250.0, -0.1, 0.02, 0.001, -0.002])]
    rng = np.random.default_rng(9)
    poses = {}
    for i, (model, params) in enumerate(specs, start=1):
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=640, height=480, params=params,
                                                        camera_id=i))
        R, t = rotation(rng.normal(size=3)), rng.normal(size=3)
        poses[f"view{i}"] = (R, t)
        img = pycolmap.Image(name=f"view{i}/frame_000{i}.png", camera_id=i, image_id=10 + i)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
    folder = tmp_path / "sparse"
    folder.mkdir()
    rec.write_text(str(folder))
    assert (folder / "frames.txt").exists()
    rig = load_rig(folder / "cameras.txt")           # a path to cameras.txt works too
    assert rig.names == ["view1", "view2", "view3"]
    assert rig["view1"].dist8[0] == -0.05 and rig["view1"].fx == rig["view1"].fy == 800.0
    assert rig["view2"].fx == 810.0 and rig["view2"].fy == 805.0 and not np.any(rig["view2"].dist8)
    assert rig["view1"].cx == 320.0 and rig["view2"].cy == 236.25
    X = np.array([[0.1, -0.2, 5.0], [0.4, 0.3, 3.0]])
    for cam in rig:
        R, t = poses[cam.name]
        np.testing.assert_allclose(cam.R, R, atol=1e-12)
        np.testing.assert_allclose(cam.t, t, atol=1e-12)
        img = next(im for im in rec.images.values() if im.name.startswith(cam.name + "/"))
        Xw = (X - t) @ R
        uv = rec.cameras[img.camera_id].img_from_cam(img.cam_from_world() * Xw)
        np.testing.assert_allclose(cam.project(Xw), uv - 0.5, atol=1e-7)


def test_colmap_image_names_give_camera_names(tmp_path):
    folder = tmp_path / "m"
    folder.mkdir()
    (folder / "cameras.txt").write_text("# c\n1 PINHOLE 100 80 90 91 50.5 40.5\n")
    (folder / "images.txt").write_text(
        "# header\n"
        "1 1 0 0 0 0 0 0 1 top/frame_0001.png\n\n"
        "2 1 0 0 0 0.5 0 0 1 side.jpg\n"
        "10.0 20.0 -1 11.0 21.0 3\n"
        "3 1 0 0 0 1.0 0 0 1 GoPro.A\n\n")
    rig = load_rig(folder)
    assert rig.names == ["top", "side", "GoPro.A"]
    assert rig["side"].t[0] == 0.5 and rig["GoPro.A"].t[0] == 1.0
    assert rig["top"].cx == 50.0 and rig["top"].cy == 40.0


# ---- Anipose / Pose2Sim --------------------------------------------------------------------
# Exactly as aniposelib's CameraGroup.dump writes it (the `toml` package: trailing commas).
ANIPOSE_TOML = """\
[cam_0]
name = "A"
size = [ 1920, 1080,]
matrix = [ [ 1502.125, 0.0, 973.5,], [ 0.0, 1498.75, 529.25,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.2145, 0.0512, 0.00125, -0.0005, 0.0,]
rotation = [ 0.0, 0.0, 0.0,]
translation = [ 0.0, 0.0, 0.0,]

[cam_1]
name = "B"
size = [ 1920, 1080,]
matrix = [ [ 1510.5, 0.0, 948.0,], [ 0.0, 1507.0, 551.5,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.2, 0.04, 0.0, 0.0, 0.01,]
rotation = [ 0.0123, -0.4567, 0.0089,]
translation = [ -812.5, 10.25, 140.0,]

[cam_2]
name = "C"
size = [ 1280, 720,]
matrix = [ [ 1000.0, 0.0, 650.0,], [ 0.0, 1001.0, 350.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ 0.1, -0.01, 0.0, 0.0, 0.0,]
rotation = [ 0.1, 0.2, -0.3,]
translation = [ 100.0, -50.0, 25.0,]

[metadata]
adjusted = false
error = 0.2873
"""


def test_parses_aniposelib_file_exactly(tmp_path):
    p = tmp_path / "calibration.toml"
    p.write_text(ANIPOSE_TOML)
    rig = load_rig(p, units="mm")
    assert rig.names == ["A", "B", "C"]
    assert [c.size for c in rig] == [(1920, 1080), (1920, 1080), (1280, 720)]
    a, b, c = rig
    assert (a.fx, a.fy, a.cx, a.cy) == (1502.125, 1498.75, 973.5, 529.25)
    assert a.dist.tolist() == [-0.2145, 0.0512, 0.00125, -0.0005, 0.0]
    np.testing.assert_array_equal(a.R, np.eye(3))
    np.testing.assert_allclose(b.R, rotation([0.0123, -0.4567, 0.0089]), atol=1e-15)
    np.testing.assert_allclose(b.t, [-0.8125, 0.01025, 0.14], atol=1e-15)    # mm -> m
    assert c.dist8[1] == -0.01


def test_units_conversion(tmp_path):
    p = tmp_path / "calibration.toml"
    p.write_text(ANIPOSE_TOML)
    for units, factor in (("m", 1.0), ("cm", 0.01), ("mm", 0.001), ("in", 0.0254)):
        np.testing.assert_allclose(load_rig(p, units=units)["C"].t, np.array([100.0, -50.0, 25.0]) * factor,
                                   rtol=1e-15)
    with pytest.raises(InputError, match="furlong") as e:
        load_rig(p, units="furlong")
    assert "calibration.toml" in str(e.value)


def test_file_units_must_agree_with_argument(tmp_path, rig3):
    out = save_rig(rig3, tmp_path / "rig.toml")            # metadata units = "m"
    with pytest.raises(InputError) as e:
        load_rig(out, units="mm")
    assert "rig.toml" in str(e.value) and "units='m'" in str(e.value)


def test_tables_sorted_numerically(tmp_path):
    tables = []
    for i in (10, 2, 0, 1):
        tables.append(f'[cam_{i}]\nname = "n{i}"\nsize = [ 64, 48,]\n'
                      'matrix = [ [ 70.0, 0.0, 31.5,], [ 0.0, 70.0, 23.5,], [ 0.0, 0.0, 1.0,],]\n'
                      'distortions = [ 0.0, 0.0, 0.0, 0.0,]\nrotation = [ 0.0, 0.0, 0.0,]\n'
                      f'translation = [ {i}.0, 0.0, 0.0,]\n')
    p = tmp_path / "calibration.toml"
    p.write_text("\n".join(tables) + "\n[metadata]\nadjusted = false\nerror = 0.0\n")
    assert load_rig(p).names == ["n0", "n1", "n2", "n10"]


POSE2SIM_TOML = """\
[int_cam1_img]
name = "int_cam1_img"
size = [ 1088.0, 1920.0]
matrix = [ [ 1682.6, 0.0, 534.6], [ 0.0, 1686.3, 966.0], [ 0.0, 0.0, 1.0]]
distortions = [ -0.03, 0.1, -0.0009, 0.0002]
rotation = [ 1.6, 1.05, -0.9]
translation = [ 0.2, 1.0, 4.6]
fisheye = false

[int_cam2_img]
name = "int_cam2_img"
size = [ 1088.0, 1920.0]
matrix = [ [ 1690.0, 0.0, 540.0], [ 0.0, 1689.0, 950.0], [ 0.0, 0.0, 1.0]]
distortions = [ -0.02, 0.08, 0.0, 0.0]
rotation = [ 1.4, -1.0, 1.0]
translation = [ -0.3, 1.1, 4.4]
fisheye = false

[metadata]
adjusted = false
error = 0.0
"""


def test_parses_pose2sim_file(tmp_path):
    p = tmp_path / "Calib_scene.toml"
    p.write_text(POSE2SIM_TOML)
    rig = load_rig(p)
    assert rig.names == ["int_cam1_img", "int_cam2_img"]
    assert rig[0].size == (1088, 1920) and isinstance(rig[0].width, int)
    assert rig[0].dist.size == 4 and rig[0].dist[2] == -0.0009
    np.testing.assert_allclose(rig[1].R, rotation([1.4, -1.0, 1.0]), atol=1e-15)


def test_fisheye_is_refused(tmp_path):
    p = tmp_path / "Calib_fish.toml"
    p.write_text(POSE2SIM_TOML.replace("fisheye = false", "fisheye = true", 1))
    with pytest.raises(InputError, match="fisheye") as e:
        load_rig(p)
    assert "Calib_fish.toml" in str(e.value) and "int_cam1_img" in str(e.value)


# ---- OpenCV stereo layout ------------------------------------------------------------------
def _write_stereo(path: Path, size_nodes: dict | None = None, rotation_vector: bool = False, names=None):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("M1", np.array([[700.5, 0, 321.25], [0, 702.0, 239.5], [0, 0, 1]]))
    fs.write("D1", np.array([[-0.1, 0.02, 0.001, 0.0005, -0.003]]))
    fs.write("M2", np.array([[705.0, 0, 318.0], [0, 704.5, 242.75], [0, 0, 1]]))
    fs.write("D2", np.array([[-0.12, 0.03, 0.0, 0.0, 0.0, 0.001, 0.002, 0.0003]]))
    R = rotation([0.01, -0.15, 0.02])
    fs.write("R", cv2.Rodrigues(R)[0] if rotation_vector else R)
    fs.write("T", np.array([[-0.12], [0.003], [0.001]]))
    for k, v in (size_nodes or {}).items():
        fs.write(k, v)
    if names:
        fs.startWriteStruct("camera_names", cv2.FILE_NODE_SEQ)
        for n in names:
            fs.write("", n)
        fs.endWriteStruct()
    fs.release()
    return R


@pytest.mark.parametrize("size_nodes", [{"imageSize": np.array([[640], [480]], dtype=np.int32)},
                                        {"image_size": np.array([640.0, 480.0])},
                                        {"image_width": 640, "image_height": 480}])
def test_opencv_stereo_layout(tmp_path, size_nodes):
    p = tmp_path / "stereo.yml"
    R = _write_stereo(p, size_nodes)
    rig = load_rig(p)
    assert rig.names == ["cam1", "cam2"]
    assert [c.size for c in rig] == [(640, 480), (640, 480)]
    np.testing.assert_array_equal(rig[0].R, np.eye(3))
    np.testing.assert_array_equal(rig[0].t, np.zeros(3))
    np.testing.assert_array_equal(rig[1].R, R)
    np.testing.assert_array_equal(rig[1].t, [-0.12, 0.003, 0.001])
    assert rig[0].cx == 321.25 and rig[1].dist.size == 8


def test_opencv_stereo_needs_an_image_size(tmp_path):
    p = tmp_path / "stereo.xml"
    R = _write_stereo(p, rotation_vector=True, names=["left", "right"])
    with pytest.raises(InputError, match="image size") as e:
        load_rig(p)
    assert "stereo.xml" in str(e.value) and "image_size=" in str(e.value)
    rig = load_rig(p, image_size=(1280, 720), units="cm")
    assert rig.names == ["left", "right"] and rig["right"].size == (1280, 720)
    np.testing.assert_allclose(rig["right"].R, R, atol=1e-15)
    np.testing.assert_allclose(rig["right"].t, [-0.0012, 0.00003, 0.00001], rtol=1e-12)


def test_opencv_reads_plain_yaml_without_header(tmp_path):
    p = tmp_path / "handwritten.yaml"
    p.write_text("camera_names: [ top ]\n"
                 "top:\n"
                 "  K: [[1000.0, 0.0, 640.5], [0.0, 1001.0, 360.25], [0.0, 0.0, 1.0]]\n"
                 "  D: [-0.1, 0.01, 0.0, 0.0]\n"
                 "  R: [0.0, 0.1, 0.0]\n"
                 "  T: [0.5, 0.0, 2.0]\n"
                 "  image_size: [1280, 720]\n")
    cam = load_rig(p)["top"]
    assert cam.size == (1280, 720) and cam.cx == 640.5 and cam.dist.size == 4
    np.testing.assert_allclose(cam.R, rotation([0.0, 0.1, 0.0]), atol=1e-15)


# ---- Caliscope -----------------------------------------------------------------------------
needs_caliscope = pytest.mark.skipif(not (CALISCOPE / "camera_array.toml").is_file(),
                                     reason=f"Caliscope sample not present at {CALISCOPE}")


@needs_caliscope
def test_caliscope_sample_loads_with_plausible_geometry():
    import tomllib

    path = CALISCOPE / "camera_array.toml"
    rig = load_rig(path)                                     # format inferred
    assert rig.names == ["cam_0", "cam_1", "cam_2", "cam_3"]
    assert all(c.size == (1280, 720) for c in rig)
    raw = tomllib.loads(path.read_text())["cameras"]
    # Taken as x_cam = R X + t: not transposed, not inverted.
    np.testing.assert_array_equal(rig["cam_2"].R, np.array(raw["2"]["rotation"]))
    np.testing.assert_array_equal(rig["cam_2"].t, np.array(raw["2"]["translation"]))
    assert rig["cam_0"].fx == 894.5288733178912
    # Camera 1 is Caliscope's anchor: at the origin, looking along +z.
    assert np.linalg.norm(rig["cam_1"].center) < 0.01 and rig["cam_1"].optical_axis[2] > 0.999
    centres = np.array([c.center for c in rig])
    gaps = [np.linalg.norm(centres[i] - centres[j]) for i in range(4) for j in range(i + 1, 4)]
    assert 0.3 < min(gaps) and max(gaps) < 3.0               # metres, a room-sized rig
    # All optical axes pass close to one point in front of every camera, which each sees.
    A, b = np.zeros((3, 3)), np.zeros(3)
    for c in rig:
        P = np.eye(3) - np.outer(c.optical_axis, c.optical_axis)
        A, b = A + P, b + P @ c.center
    X = np.linalg.solve(A, b)
    for c in rig:
        v = X - c.center
        depth = v @ c.optical_axis
        assert 0.3 < depth < 3.0
        assert np.linalg.norm(v - depth * c.optical_axis) < 0.25
        u, w = c.project(X[None])[0]
        assert 0 <= u < c.width and 0 <= w < c.height


@needs_caliscope
@pytest.mark.slow
def test_caliscope_convention_reprojects_charuco_corners():
    """Independent check on real footage: ChArUco corners triangulated from camera pairs
    reproject to well under a pixel with x_cam = R X + t, and the board's 5.4 cm squares
    come out as 5.4 cm (metres)."""
    videos = CALISCOPE / "calibration" / "extrinsic"
    if not (videos / "cam_0.mp4").is_file():
        pytest.skip(f"Caliscope extrinsic videos not present in {videos}")
    rig = load_rig(CALISCOPE / "camera_array.toml")
    board = cv2.aruco.CharucoBoard((4, 5), 0.054, 0.054 * 0.75,
                                   cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_1000))
    detector = cv2.aruco.CharucoDetector(board)
    obs = {}
    for k, cam in enumerate(rig):
        cap = cv2.VideoCapture(str(videos / f"cam_{k}.mp4"))
        i = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if i % 3 == 0:
                # charuco.toml: inverted = true (white markers on black)
                corners, ids, _, _ = detector.detectBoard(255 - cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
                if ids is not None and len(ids) >= 4:
                    obs[(k, i)] = dict(zip(ids.ravel().tolist(), corners.reshape(-1, 2)))
            i += 1
        cap.release()
    errors, spacing = [], []
    for (k, i), o1 in obs.items():
        for m in range(k + 1, 4):
            o2 = obs.get((m, i))
            if o2 is None:
                continue
            ids = sorted(set(o1) & set(o2))
            if len(ids) < 3:
                continue
            c1, c2 = rig[k], rig[m]
            n1 = c1.pixels_to_normalized(c1.undistort_points(np.array([o1[j] for j in ids])))
            n2 = c2.pixels_to_normalized(c2.undistort_points(np.array([o2[j] for j in ids])))
            Xh = cv2.triangulatePoints(np.hstack([c1.R, c1.t[:, None]]), np.hstack([c2.R, c2.t[:, None]]),
                                       n1.T, n2.T)
            X = (Xh[:3] / Xh[3]).T
            for c, o in ((c1, o1), (c2, o2)):
                errors += list(np.linalg.norm(c.project(X) - np.array([o[j] for j in ids]), axis=1))
            pts = dict(zip(ids, X))
            spacing += [np.linalg.norm(pts[j + 1] - pts[j]) for j in ids if j + 1 in pts and (j + 1) % 3]
    assert len(errors) > 100, "too few ChArUco detections to judge"
    assert np.median(errors) < 1.0
    assert np.median(spacing) == pytest.approx(0.054, abs=0.002)


def test_caliscope_legacy_tables_with_rodrigues_rotation(tmp_path):
    p = tmp_path / "config.toml"
    p.write_text("[charuco]\ncolumns = 4\n\n"
                 "[cam_3]\nport = 3\nsize = [640, 480]\nerror = 0.3\n"
                 "matrix = [[600.0, 0.0, 320.5], [0.0, 601.0, 240.5], [0.0, 0.0, 1.0]]\n"
                 "distortions = [0.1, -0.2, 0.0, 0.0, 0.05]\n"
                 "rotation = [0.1, 0.2, 0.3]\ntranslation = [0.5, 0.0, 0.1]\n\n"
                 "[cam_1]\nport = 1\nsize = [640, 480]\nerror = 0.2\n"
                 "matrix = [[610.0, 0.0, 319.5], [0.0, 612.0, 239.5], [0.0, 0.0, 1.0]]\n"
                 "distortions = [0.1, -0.2, 0.0, 0.0, 0.05]\n"
                 "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation = [0.0, 0.0, 0.0]\n\n"
                 "[cam_2]\nport = 2\nignore = true\nsize = [640, 480]\n"
                 "matrix = [[610.0, 0.0, 319.5], [0.0, 612.0, 239.5], [0.0, 0.0, 1.0]]\n"
                 "distortions = [0.0, 0.0, 0.0, 0.0, 0.0]\n")
    rig = load_rig(p)
    assert rig.names == ["cam_1", "cam_3"]                   # by port; the ignored camera left out
    np.testing.assert_allclose(rig["cam_3"].R, rotation([0.1, 0.2, 0.3]), atol=1e-15)
    assert load_rig(p, format="caliscope").names == rig.names


# ---- errors --------------------------------------------------------------------------------
def _raises(path: Path, **kwargs) -> str:
    with pytest.raises(InputError) as e:
        load_rig(path, **kwargs)
    message = str(e.value)
    assert path.name in message, message
    assert " — " in message, "every error says what to do"
    return message


@pytest.mark.parametrize("name", ["calibration.toml", "rig.yaml", "rig.xml", "model_folder", "cameras.txt"])
def test_missing_file(tmp_path, name):
    assert "not found" in _raises(tmp_path / name)


def test_corrupt_toml_names_the_line(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text(ANIPOSE_TOML.replace('name = "C"', "name = C"))
    line = ANIPOSE_TOML.splitlines().index('name = "C"') + 1
    assert f"line {line}," in _raises(p)


def test_binary_toml(tmp_path):
    p = tmp_path / "binary.toml"
    p.write_bytes(b"\xff\xfe\x00\x01garbage")
    assert "not a text file" in _raises(p)


@pytest.mark.parametrize("name,text", [("bad.yaml", "%YAML:1.0\n---\nK: [1, 2\nfoo: {"),
                                       ("bad.xml", '<?xml version="1.0"?>\n<opencv_storage>\n<K>1 2'),
                                       ("empty.yml", "")])
def test_corrupt_filestorage(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    assert "FileStorage" in _raises(p)


def _anipose_variant(tmp_path, old, new, name="calibration.toml") -> Path:
    assert old in ANIPOSE_TOML
    p = tmp_path / name
    p.write_text(ANIPOSE_TOML.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old,new,expect", [
    ("translation = [ -812.5, 10.25, 140.0,]\n", "", "missing key 'translation'"),
    ("size = [ 1920, 1080,]\nmatrix = [ [ 1510.5", "matrix = [ [ 1510.5", "missing key 'size'"),
    ("[ 0.0, 1507.0, 551.5,], [ 0.0, 0.0, 1.0,],]", "[ 0.0, 1507.0, 551.5,],]", "3x3"),
    ("distortions = [ -0.2, 0.04, 0.0, 0.0, 0.01,]", "distortions = [ -0.2, 0.04, 0.0, 0.0, 0.01, 0.0]",
     "4 or 5 or 8"),
    ("rotation = [ 0.0123, -0.4567, 0.0089,]", "rotation = [ 0.0123, -0.4567,]", "'rotation' must hold 3"),
    ("rotation = [ 0.0123, -0.4567, 0.0089,]", 'rotation = [ 0.0123, "x", 0.0089,]', "non-number"),
    ("size = [ 1280, 720,]", "size = [ 1280.5, 720,]", "whole numbers"),
    ("translation = [ -812.5, 10.25, 140.0,]", "translation = [ nan, 10.25, 140.0,]", "NaN"),
    ("rotation = [ 0.0123, -0.4567, 0.0089,]", "rotation = [ 0.0123, inf, 0.0089,]", "NaN or infinity"),
    ("[ 1510.5, 0.0, 948.0,]", "[ -1510.5, 0.0, 948.0,]", "focal lengths"),
    ('name = "C"', 'name = "A"', "unique"),
])
def test_anipose_errors(tmp_path, old, new, expect):
    message = _raises(_anipose_variant(tmp_path, old, new))
    assert expect in message
    if expect != "unique":
        assert "'B'" in message or "'C'" in message             # names the camera


def test_toml_without_cameras(tmp_path):
    p = tmp_path / "other.toml"
    p.write_text("[project]\nname = 'x'\n")
    assert "no camera tables" in _raises(p)


def test_opencv_errors(tmp_path, rig3):
    p = save_rig(rig3, tmp_path / "rig.yaml")
    good = p.read_text()
    p.write_text(good.replace("   K: !!opencv-matrix", "   Kx: !!opencv-matrix", 1))
    msg = _raises(p)
    assert "cam1/K" in msg and "'cam1'" in msg
    p.write_text(good.replace("camera_names:\n   - cam1", "camera_names:\n   - camX", 1))
    assert "'camX'" in _raises(p)
    q = tmp_path / "unrelated.yaml"
    fs = cv2.FileStorage(str(q), cv2.FILE_STORAGE_WRITE)
    fs.write("foo", 1.0)
    fs.release()
    assert "neither a stereo" in _raises(q)
    s = tmp_path / "half_stereo.yml"
    fs = cv2.FileStorage(str(s), cv2.FILE_STORAGE_WRITE)
    for k in ("M1", "M2"):
        fs.write(k, np.eye(3))
    for k in ("D1", "D2"):
        fs.write(k, np.zeros((1, 5)))
    fs.release()
    assert "R, T" in _raises(s, image_size=(640, 480))


def _colmap_folder(tmp_path, cameras: str, images: str | None, name="model") -> Path:
    folder = tmp_path / name
    folder.mkdir()
    (folder / "cameras.txt").write_text(cameras)
    if images is not None:
        (folder / "images.txt").write_text(images)
    return folder


GOOD_CAMERAS = "1 OPENCV 640 480 500 505 320 240 0.1 0.01 0 0\n"


@pytest.mark.parametrize("cameras,images,expect", [
    ("1 OPENCV_FISHEYE 640 480 500 505 320 240 0.1 0.01 0 0\n", "1 1 0 0 0 0 0 0 1 a.png\n\n",
     "OPENCV_FISHEYE"),
    ("1 OPENCV 640 480 500 505 320 240 0.1\n", "1 1 0 0 0 0 0 0 1 a.png\n\n", "expected 8"),
    (GOOD_CAMERAS, "1 1 0 0 0 0 0 0 2 a.png\n\n", "CAMERA_ID 2"),
    (GOOD_CAMERAS, "1 1 0 0 0 0 0 0 1 a/f1.png\n\n2 1 0 0 0 1 0 0 1 a/f2.png\n\n", "one image per camera"),
    (GOOD_CAMERAS, "1 1 0 0 0 inf 0 0 1 a.png\n\n", "NaN or infinity"),
    (GOOD_CAMERAS, "1 1 0 0 x 0 0 0 1 a.png\n\n", "not a list of numbers"),
    (GOOD_CAMERAS, "# nothing\n", "no images"),
    (GOOD_CAMERAS, None, "lacks images.txt"),
])
def test_colmap_errors(tmp_path, cameras, images, expect):
    folder = _colmap_folder(tmp_path, cameras, images)
    with pytest.raises(InputError) as e:
        load_rig(folder, format="colmap")
    message = str(e.value)
    assert expect in message
    assert folder.name in message


def test_binary_colmap_folder(tmp_path):
    folder = tmp_path / "sparse0"
    folder.mkdir()
    (folder / "cameras.bin").write_bytes(b"\0")
    assert "model_converter" in _raises(folder)


def test_caliscope_errors(tmp_path):
    p = tmp_path / "camera_array.toml"
    p.write_text("[cameras.0]\ncam_id = 0\nsize = [640, 480]\n"
                 "matrix = [[600.0, 0.0, 320.5], [0.0, 601.0, 240.5], [0.0, 0.0, 1.0]]\n"
                 "distortions = [0.1, -0.2, 0.0, 0.0, 0.05]\n")
    message = _raises(p)
    assert "no extrinsics" in message and "'cam_0'" in message
    p.write_text(p.read_text() + "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]\n"
                                 "translation = [0.0, 0.0, 0.0]\n")
    assert "proper rotation" in _raises(p)


def test_bad_arguments(tmp_path, rig3):
    p = save_rig(rig3, tmp_path / "rig.toml")
    assert "unknown calibration format" in _raises(p, format="blender")
    assert "image_size" in _raises(p, image_size=(640,))
    with pytest.raises(InputError, match="read only") as e:
        save_rig(rig3, tmp_path / "out.toml", format="caliscope")
    assert "out.toml" in str(e.value)
    with pytest.raises(InputError, match="cannot tell") as e:
        load_rig(save_rig(rig3, tmp_path / "rig.yaml").rename(tmp_path / "rig.cal"))
    assert "rig.cal" in str(e.value)


def test_save_refuses_what_the_format_cannot_hold(tmp_path, rig3):
    skewed = Rig([rig3[0].copy(K=rig3[0].K + np.array([[0, 0.5, 0], [0, 0, 0], [0, 0, 0]]))])
    with pytest.raises(InputError, match="skew") as e:
        save_rig(skewed, tmp_path / "colmap_model")
    assert "colmap_model" in str(e.value)
    # (anipose keeps the skew)
    np.testing.assert_array_equal(load_rig(save_rig(skewed, tmp_path / "s.toml"))[0].K, skewed[0].K)
    spaced = Rig([rig3[0].copy(name="left camera")])
    with pytest.raises(InputError, match="node name") as e:
        save_rig(spaced, tmp_path / "rig.xml")
    assert "rig.xml" in str(e.value) and "'left camera'" in str(e.value)
    with pytest.raises(InputError, match="COLMAP image NAME"):
        save_rig(Rig([rig3[0].copy(name="a.png")]), tmp_path / "m2")
    bad = Rig([rig3[0].copy(t=np.array([np.nan, 0, 0]))], source="memory")
    with pytest.raises(InputError, match="NaN"):
        save_rig(bad, tmp_path / "nan.toml")
    assert not (tmp_path / "nan.toml").exists()
