"""Ground gimbal cameras on footage the project did not make (../shared/data/rendered/
ground_whitered: Cycles, a dome of white and red gores under a pale sky, a dark payload, three
gimbal cameras 0.8-1 km away that follow with lag and jitter). The take is written the way the
README's gimbal section says; the default commands then track both bodies and measure the swing."""
import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.footage.take import load_take
from chutescope.core.jobs import run_job

RENDERED = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "rendered" / "ground_whitered"
LEVEL_NORTH_MOUNT = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)   # the README's base pose


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    if not (RENDERED / "cameras.json").is_file():
        pytest.skip(f"{RENDERED} is absent (the shared data folder beside the project)")
    root = tmp_path_factory.mktemp("ground") / "take"
    root.mkdir()
    cams = json.loads((RENDERED / "cameras.json").read_text())
    rvec = cv2.Rodrigues(LEVEL_NORTH_MOUNT)[0].ravel().tolist()
    cal, toml = [], ['format = "chutescope-take/1"', "[take]", 'name = "ground_whitered"',
                     f'fps = {cams["frame_rate_hz"]}', 'calibration = "calibration.toml"']
    for i, c in enumerate(cams["cameras"]):
        t = (-LEVEL_NORTH_MOUNT @ np.array(c["position_enu_m"], float)).tolist()
        cal += [f"[cam_{i}]", f'name = "{c["name"]}"', f"size = {list(c['size'])}",
                f"matrix = {np.array(c['matrix'], float).tolist()}", f"distortions = {list(c['distortions'])}",
                f"rotation = {rvec}", f"translation = {t}", ""]
        toml += ["[[camera]]", f'name = "{c["name"]}"', f'source = "{RENDERED / c["name"]}"',
                 f'gimbal = "{RENDERED / ("gimbal_" + c["name"] + ".csv")}"']
    (root / "calibration.toml").write_text("\n".join(cal))
    (root / "take.toml").write_text("\n".join(toml) + "\n")
    return load_take(root), cams


def _truth():
    with open(RENDERED / "truth.csv", newline="") as fh:
        return {int(r["frame"]): r for r in csv.DictReader(fh)}


def _errors(track_csv: Path, body: str) -> np.ndarray:
    truth = _truth()
    out = []
    with open(track_csv, newline="") as fh:
        for r in csv.DictReader(fh):
            if r["x"]:
                t = truth[int(r["frame"])]
                out.append([float(r[a]) - float(t[f"{body}_{b}"]) for a, b in zip("xyz", "enu")])
    return np.array(out)


def test_both_bodies_tracked_and_the_swing_frequency_from_the_default_commands(take):
    take, cams = take
    s = run_job("track-system", take, {})
    n = s["frame_sets"]
    assert s["bodies"]["canopy"]["frames_ok"] >= 0.9 * n
    assert s["bodies"]["payload"]["frames_ok"] >= 0.9 * n
    payload = _errors(take.paths.tracks / "payload.csv", "payload")
    assert np.sqrt(np.mean(np.sum(payload ** 2, axis=1))) <= 0.3
    run_job("system-products", take, {})
    with open(take.paths.products / "swing_frequency.csv", newline="") as fh:
        rows = {r["source"]: r for r in csv.DictReader(fh)}
    assert abs(float(rows["tspi"]["frequency_hz"]) / cams["swing_frequency_hz"] - 1) <= 0.02


def test_the_silhouette_centre_tracks_the_striped_canopy_as_well(take):
    take, _ = take
    s = run_job("track-system", take, {"scoring": {"canopy_centre": "silhouette"}})
    assert s["bodies"]["canopy"]["frames_ok"] >= 0.9 * s["frame_sets"]
    canopy = _errors(take.paths.tracks / "canopy.csv", "canopy")
    # the truth's point is the dome surface's centroid; the silhouette's (the inside of the mouth
    # seen from below too) lies lower: a definition, the same in every frame set
    spread = canopy - np.median(canopy, axis=0)
    assert np.sqrt(np.mean(np.sum(spread ** 2, axis=1))) <= 1.0
