"""Camera model: agrees with OpenCV, inverts exactly, builds the paper's rig frame."""
import cv2
import numpy as np
import pytest

from chutescope.core.geometry.camera import Camera, Rig
from chutescope.core.errors import InputError

DISTORTIONS = [[-0.25, 0.08, 0.001, -0.0015, -0.01],
               [-0.25, 0.08, 0.001, -0.0015, -0.01, 0.05, -0.02, 0.01],
               [0.0, 0.0, 0.0, 0.0]]


def _camera(dist, rng=np.random.default_rng(3)):
    rvec = rng.normal(0, 0.4, 3)
    K = [[812.3, 0.0, 331.7], [0.0, 797.9, 251.2], [0.0, 0.0, 1.0]]
    return Camera("c", 640, 480, K, dist, cv2.Rodrigues(rvec)[0], rng.normal(0, 1, 3)), rvec


@pytest.mark.parametrize("dist", DISTORTIONS)
def test_projection_matches_cv2(dist):
    cam, rvec = _camera(dist)
    rng = np.random.default_rng(0)
    X = cam.unproject(np.stack([rng.uniform(0, 639, 500), rng.uniform(0, 479, 500)], -1), depth=rng.uniform(1, 50, 500))
    ours = cam.project(X)
    ref = cv2.projectPoints(X, rvec, cam.t, cam.K, np.asarray(dist, float))[0][:, 0]
    assert np.abs(ours - ref).max() < 1e-9


@pytest.mark.parametrize("dist", DISTORTIONS)
def test_undistort_points_and_unproject_invert_projection(dist):
    cam, _ = _camera(dist)
    uv = np.stack(np.meshgrid(np.linspace(0, 639, 33), np.linspace(0, 479, 25)), -1).reshape(-1, 2)
    xy = cam.undistort_normalized(cam.pixels_to_normalized(uv))
    back = cam.normalized_to_pixels(cam.distort_normalized(xy))
    assert np.abs(back - uv).max() < 1e-9
    ref = cv2.undistortPointsIter(uv[:, None], cam.K, cam.dist, None, cam.K,
                                  (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14))[:, 0]
    assert np.abs(cam.undistort_points(uv) - ref).max() < 1e-6
    rays = cam.unproject(uv)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    assert np.abs(cam.project(cam.center + 7.0 * rays) - uv).max() < 1e-8


def test_points_beyond_the_distortion_fold_are_nan_not_guessed():
    cam = Camera("c", 640, 480, [[300, 0, 320], [0, 300, 240], [0, 0, 1]], [-0.9, 0, 0, 0, 0])
    # r = 1/sqrt(3·0.9) is the fold of x(1 - 0.9 r²): distorted radii beyond its peak have no preimage
    uv = np.array([[320 + 300 * 0.5, 240.0], [320 + 300 * 0.3, 240.0]])
    xy = cam.undistort_normalized(cam.pixels_to_normalized(uv))
    assert np.isnan(xy[0]).all() and np.isfinite(xy[1]).all()


def test_undistort_image_recovers_the_pinhole_image():
    cam, _ = _camera(DISTORTIONS[0])
    pattern = lambda uv: 0.5 + 0.4 * np.sin(uv[..., 0] / 9.0) * np.cos(uv[..., 1] / 7.0)  # noqa: E731
    grid = np.stack(np.meshgrid(np.arange(640.0), np.arange(480.0)), -1)
    # what the distorted camera records: each pixel sees the pinhole image at its ideal position
    recorded = pattern(cam.undistort_points(grid.reshape(-1, 2)).reshape(grid.shape)).astype(np.float32)
    restored = cam.undistort_image(recorded, interpolation=cv2.INTER_CUBIC)
    inner = (slice(60, 420), slice(80, 560))
    assert np.abs(restored[inner] - pattern(grid)[inner]).max() < 0.01
    assert np.abs(recorded[inner] - pattern(grid)[inner]).max() > 0.3  # distortion really moved the image


def test_rig_frame_of_a_ring_rig():
    """Three cameras on a ring of radius 0.296 m at 120°, toed in: the rig frame is the ring's."""
    cams = []
    for i in range(3):
        a = np.radians(90 + 120 * i)
        c = 0.296 * np.array([np.cos(a), np.sin(a), 0.0])
        z = np.array([0, 0, 45.0]) - c
        z /= np.linalg.norm(z)
        x = np.cross([0, 1, 0], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        cams.append(Camera(f"cam{i + 1}", 100, 80, [[90, 0, 50], [0, 90, 40], [0, 0, 1]], np.zeros(5), R, -R @ c))
    rig = Rig(cams)
    R_rig, origin = rig.rig_frame()
    np.testing.assert_allclose(origin, 0, atol=1e-12)
    np.testing.assert_allclose(R_rig[2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(R_rig[0], [0, 1, 0], atol=1e-12)  # toward camera 1 at 90°
    X = np.random.default_rng(0).normal(size=(10, 3))
    np.testing.assert_allclose(rig.rig_to_world(rig.world_to_rig(X)), X, atol=1e-12)
    rel = rig.relative_to_first()
    assert rel[1]["distance_m"] == pytest.approx(0.296 * np.sqrt(3), abs=1e-9)


def test_invalid_cameras_are_refused():
    with pytest.raises(InputError, match="NaN"):
        Camera("a", 10, 10, [[np.nan, 0, 5], [0, 1, 5], [0, 0, 1]]).validate("cal.toml")
    with pytest.raises(InputError, match="not a proper rotation"):
        Camera("a", 10, 10, np.eye(3), R=np.diag([1, 1, -1.0])).validate("cal.toml")
    with pytest.raises(InputError, match="unique"):
        Rig([Camera("a", 10, 10, np.eye(3)), Camera("a", 10, 10, np.eye(3))])
