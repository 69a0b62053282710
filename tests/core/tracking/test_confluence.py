"""The suspension lines' confluence found from the footage (core/tracking/confluence.py): drawn
lines of either polarity, an image without lines, and the independently rendered
uplook_darksky take (Cycles; bright fabric against a dark sky, the confluence 9 m above the
ring on its axis: ../shared/data/rendered/README.md). The synthetic 1280x800 take's confluence
is held by tests/core/products/test_default_path.py through `run`."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.geometry.rig_io import load_rig
from chutescope.core.tracking.confluence import convergence_point, estimate_confluence

DARKSKY = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "rendered" / "uplook_darksky"


def _fan(point, *, bright_lines: bool, seed: int = 0, size=(800, 1280)) -> np.ndarray:
    """Lines from a disk's rim toward `point`, stopping short of it (as suspension lines stop at
    the riser), over a textured disk: a canopy seen from below."""
    rng = np.random.default_rng(seed)
    h, w = size
    img = np.full(size, 90.0 if bright_lines else 170.0, np.float32)
    cv2.circle(img, (int(point[0] + 40), int(point[1] - 30)), 300, 130.0, -1, cv2.LINE_AA)
    img += rng.normal(0, 4, size).astype(np.float32)
    shift = 4
    for a in np.linspace(0, 2 * np.pi, 64, endpoint=False):
        d = np.array([np.cos(a), np.sin(a)])
        p0, p1 = np.asarray(point) + 25 * d, np.asarray(point) + 300 * d
        cv2.line(img, tuple(int(round(v * 2 ** shift)) for v in p0), tuple(int(round(v * 2 ** shift)) for v in p1),
                 230.0 if bright_lines else 20.0, int(rng.integers(1, 3)), cv2.LINE_AA, shift)
    return img


@pytest.mark.parametrize("bright_lines", [False, True])
def test_drawn_lines_of_either_polarity_meet_at_their_point(bright_lines):
    point = np.array([611.3, 402.7])
    found, why = convergence_point(_fan(point, bright_lines=bright_lines))
    assert found is not None, why
    assert np.linalg.norm(found.uv - point) < 0.5, found
    assert found.n_lines >= 40 and found.dominance > 2


def test_no_lines_no_point():
    rng = np.random.default_rng(1)
    found, why = convergence_point(rng.normal(100, 10, (400, 640)).astype(np.float32))
    assert found is None and why


@pytest.fixture(scope="module")
def darksky():
    if not (DARKSKY / "calibration.toml").is_file():
        pytest.skip(f"{DARKSKY} is absent (the shared data folder beside the project)")
    rig = load_rig(DARKSKY / "calibration.toml")
    frames = [(k, {cam.name: cv2.imread(str(DARKSKY / cam.name / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED)
                   for cam in rig}) for k in range(8)]
    return rig, frames


def test_rendered_darksky_confluence_on_the_ring_axis(darksky):
    rig, frames = darksky
    est = estimate_confluence(rig, frames)
    assert est.frame_sets == list(range(8)), est.reasons
    # frame 0: the scene's confluence, 9 m above the ring on its axis
    x0 = est.per_frame[0]
    assert np.hypot(x0[0], x0[1]) < 0.03 and abs(x0[2] - 9.0) < 0.3, x0
    # the system swings: the frame sets' points drift by centimetres, and the median stays near the axis
    assert np.hypot(*est.xyz[:2]) < 0.06 and abs(est.xyz[2] - 9.0) < 0.3, est.xyz
    assert np.all(est.sigma_m[:2] < 0.05) and est.sigma_m[2] < 0.5, est.sigma_m
