"""Rig calibration on real footage nobody here recorded (shared/data), against the references
that came with it."""
import json
from pathlib import Path

import numpy as np
import pytest

from chutescope.core.calibration.calibration_job import run_calibration
from chutescope.core.geometry.rotation import rot_x, rot_y, rot_z

ROOT = Path(__file__).resolve().parents[3]
DATA = ROOT.parent / "shared" / "data"
GOLD = {  # shared/data/dice_sim_dots/sim_dot_cal_gold.xml
    "left": dict(fx=6673.3159, fy=6669.3027, cx=872.1577, cy=579.955),
    "right": dict(fx=6607.61, fy=6602.85, cx=917.973, cy=531.635),
    "T_mm": np.array([122.2488, 1.84888, 17.62463]), "angles_deg": (0.13068954, -19.0676936, 0.281404038),
}


def _needs(path):
    if not path.exists():
        pytest.skip(f"shared data {path} is absent")


@pytest.mark.slow
def test_dice_dot_target_matches_the_gold_calibration(tmp_path):
    d = DATA / "dice_sim_dots"
    _needs(d)
    res = run_calibration(tmp_path, ROOT / "tests" / "data" / "dice_board.toml",
                          {"left": str(d / "dot_*_0.jpeg"), "right": str(d / "dot_*_1.jpeg")}, workers=2)
    rep = res.report
    assert all(c["frames_with_board"] == 21 for c in rep["cameras"])  # every view, markers fixing the grid
    for cam in res.rig:
        g = GOLD[cam.name]
        f_err = max(abs(cam.fx / g["fx"] - 1), abs(cam.fy / g["fy"] - 1))
        pp_err = max(abs(cam.cx - g["cx"]), abs(cam.cy - g["cy"]))
        print(f"\n{cam.name}: focal {100 * f_err:.3f} % from gold, principal point {pp_err:.2f} px")
        assert f_err < 0.003 and pp_err < 3.0
    right = res.rig["right"]
    a, b, c = np.radians(GOLD["angles_deg"])
    R_gold = rot_z(c) @ rot_y(b) @ rot_x(a)  # DICe's ALPHA BETA GAMMA about x, y, z
    angle = np.degrees(np.arccos(np.clip((np.trace(R_gold @ right.R.T) - 1) / 2, -1, 1)))
    baseline_err = np.linalg.norm(right.t) * 1000 / np.linalg.norm(GOLD["T_mm"]) - 1
    print(f"baseline {100 * baseline_err:.3f} % from gold, relative rotation {angle:.4f} deg from gold, "
          f"RMS {rep['rms_px']:.3f} px")
    assert abs(baseline_err) < 0.005 and angle < 0.05


@pytest.mark.slow
def test_caliscope_four_free_running_cameras(tmp_path):
    d = DATA / "caliscope_4cam"
    _needs(d)
    ext = d / "calibration" / "extrinsic"
    names = [f"cam_{i}" for i in range(4)]
    res = run_calibration(tmp_path, ROOT / "tests" / "data" / "caliscope_charuco.toml",
                          {n: str(ext / f"{n}.mp4") for n in names},
                          timestamps={n: str(ext / "timestamps.csv") for n in names}, fps=6.0, workers=2)
    rep = res.report
    assert rep["pairing"]["paired_by"] == "timestamps"
    assert (tmp_path / "calibration.toml").is_file() and json.loads((tmp_path / "report.json").read_text())["rms_px"]
    # the board's 5.4 cm squares, from its corners triangulated with the calibrated rig
    det = json.loads((tmp_path / "detections.json").read_text())
    from chutescope.core.calibration.boards.spec import load_board

    board = load_board(ROOT / "tests" / "data" / "caliscope_charuco.toml")
    from chutescope.core.calibration.calibration_job import pair_frames

    placement, _ = pair_frames(names, [48] * 4, {n: str(ext / "timestamps.csv") for n in names}, 6.0)
    views = {}
    for n in names:
        for i, v in det[n].items():
            if v["ids"] is not None:
                views.setdefault(placement[(n, int(i))], []).append((n, v))
    spacing = []
    for p, seen in views.items():
        if len(seen) < 2:
            continue
        common = set.intersection(*[set(v["ids"]) for _, v in seen])
        X = {}
        for pid in common:
            rows = []
            for n, v in seen:
                cam = res.rig[n]
                uv = np.array(v["points"])[v["ids"].index(pid)]
                xy = cam.undistort_normalized(cam.pixels_to_normalized(uv[None]))[0]
                P = np.hstack([cam.R, cam.t[:, None]])
                rows += [xy[0] * P[2] - P[0], xy[1] * P[2] - P[1]]
            Xh = np.linalg.svd(np.array(rows))[2][-1]
            X[pid] = Xh[:3] / Xh[3]
        cols = board.columns - 1
        spacing += [np.linalg.norm(X[j + 1] - X[j]) for j in X if j + 1 in X and (j + 1) % cols]
    square = float(np.median(spacing))
    print(f"\nsquare from triangulated corners: {1000 * square:.2f} mm (board: 54.0 mm) over {len(spacing)} pairs")
    assert len(spacing) > 50 and abs(square / 0.054 - 1) < 0.005
    reference = {"cam_0": 0.19, "cam_1": 0.469, "cam_2": 0.656, "cam_3": 0.276}  # camera_array.toml `error`
    import cv2

    for cam in rep["cameras"]:
        # Caliscope's `error` is cv2.calibrateCamera's RMS over its own (intrinsic) footage; the same
        # estimator over this footage's detections, every view and every point, printed beside ours
        views = [v for v in det[cam["name"]].values() if v["ids"] is not None and len(v["ids"]) >= 4]
        K0 = np.array([[1280.0, 0, 639.5], [0, 1280.0, 359.5], [0, 0, 1]])
        plain = cv2.calibrateCamera([board.object_points()[v["ids"]].astype(np.float32) for v in views],
                                    [np.array(v["points"], np.float32) for v in views], (1280, 720), K0, np.zeros(5),
                                    flags=cv2.CALIB_USE_INTRINSIC_GUESS)[0]
        print(f"{cam['name']}: joint-fit RMS {cam['rms_px']:.3f} px, intrinsic-only {cam['intrinsic_rms_px']:.3f} px "
              f"(Caliscope's own: {reference[cam['name']]} px; its estimator on this footage: {plain:.3f} px), "
              f"{cam['views_used']} views")
        assert cam["views_used"] >= 20 and cam["rms_px"] < 1.0
        # each view with its own board pose fits at least as well as the rig-constrained joint fit
        assert cam["intrinsic_rms_px"] <= cam["rms_px"] + 1e-9
        assert cam["intrinsic_rms_px"] <= reference[cam["name"]]
