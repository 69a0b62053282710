"""bench features: the steps from plain SIFT to the reconstruction's extraction on one image."""
import numpy as np

from chutescope.core.bench.features_bench import measure
from chutescope.core.reconstruction.features import detect_sift


def test_steps_end_at_the_extraction_reconstruct_runs():
    rng = np.random.default_rng(0)
    import cv2
    texture = cv2.GaussianBlur(rng.uniform(0, 4095, (200, 320)).astype(np.float32), (0, 0), 2.0)
    frame = np.clip(texture, 0, 4095).astype(np.uint16)
    rows = measure(frame, 4095.0, repeat=1)
    names = [r["step"] for r in rows]
    assert names[0] == "plain SIFT" and names[-2] == "= detect_sift" and rows[0]["ratio"] == 1.0
    assert all(r["seconds"] > 0 for r in rows)
    # RootSIFT and the brightness change no keypoint: the last two steps find the same ones
    assert rows[-2]["keypoints"] == rows[-3]["keypoints"] == len(detect_sift(frame, 4095.0, "cam1")) > 0
    # the lower contrast threshold finds more keypoints than OpenCV's default
    assert rows[2]["keypoints"] > rows[1]["keypoints"]
