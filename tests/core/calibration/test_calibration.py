"""Joint rig calibration against ground truth (exact board projections + known noise)."""
import numpy as np
import pytest

from chutescope.core.calibration.boards.spec import board_from_dict
from chutescope.core.calibration.rig_calibration import Observation, calibrate_rig
from chutescope.core.errors import InputError
from chutescope.core.geometry.rotation import rotation_from_rodrigues
from chutescope.core.synth.uplook import aspire_rig

NOISE_PX = 0.3


def _observations(rig, n_dots, n_placements, *, noise=NOISE_PX, tilt=0.8, seed=1, distance=(3, 9),
                  fronto=False, min_points=30):
    board = board_from_dict({"type": "dots", "columns": n_dots, "rows": n_dots, "spacing_m": 2.6 / n_dots})
    P = board.object_points()
    P = P - P.mean(axis=0) * [1, 1, 0]
    rng = np.random.default_rng(seed)
    R_rig, origin = rig.rig_frame()
    obs = []
    for p in range(n_placements):
        d = rng.uniform(*distance)
        ang = rng.uniform(-0.35, 0.35, 2) * [1, 0.25 / 0.35]
        ray = np.array([np.tan(ang[0]), np.tan(ang[1]), 1.0])
        centre = origin + d * (R_rig.T @ (ray / np.linalg.norm(ray)))
        tilt_xy = np.zeros(2) if fronto else rng.uniform(-tilt, tilt, 2)
        R_board = R_rig.T @ rotation_from_rodrigues(np.r_[tilt_xy, rng.uniform(-np.pi, np.pi)])
        X = P @ R_board.T + centre
        for c, cam in enumerate(rig):
            uv = cam.project(X)
            ok = np.all(np.isfinite(uv), 1) & (uv[:, 0] > 2) & (uv[:, 0] < cam.width - 3) & (uv[:, 1] > 2) & \
                (uv[:, 1] < cam.height - 3)
            if ok.sum() >= min_points:
                obs.append(Observation(c, p, np.nonzero(ok)[0], uv[ok] + rng.normal(0, noise, (ok.sum(), 2)),
                                       label=f"placement {p}"))
    return obs, P


def _angle_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


@pytest.mark.slow
def test_recovers_the_aspire_rig_at_the_noise_floor():
    """4K ASPIRE cameras, 0.3 px detection noise, 300 placements of a 20x20 dot board."""
    truth = aspire_rig(3840, 2400, 0)
    obs, P = _observations(truth, 20, 300)
    result = calibrate_rig(truth.names, [c.size for c in truth], obs, P, model="k1k2p1p2k3")
    rep = result.report
    n_obs, n_par = 2 * (rep["n_points"] - rep["n_outliers"]), rep["n_parameters"]
    floor = NOISE_PX * np.sqrt(2) * np.sqrt(1 - n_par / n_obs)  # RMS point error the noise alone leaves
    print(f"\nRMS {rep['rms_px']:.4f} px vs noise floor {floor:.4f} px")
    assert abs(rep["rms_px"] / floor - 1) < 0.10
    for est, tru, cam_rep in zip(result.rig, truth, rep["cameras"]):
        f_err = max(abs(est.fx / tru.fx - 1), abs(est.fy / tru.fy - 1))
        pp_err = max(abs(est.cx - tru.cx), abs(est.cy - tru.cy))
        pos_err = np.linalg.norm((est.center - truth[0].center) - (tru.center - truth[0].center))
        ang_err = _angle_deg(est.R @ result.rig[0].R.T, tru.R @ truth[0].R.T)
        print(f"{est.name}: focal {100 * f_err:.4f} %, principal point {pp_err:.3f} px (std {cam_rep['std']['cx']:.3f}), "
              f"position {1000 * pos_err:.3f} mm, angle {ang_err:.4f} deg")
        assert f_err < 0.0005 and pp_err < 0.3 and pos_err < 0.001 and ang_err < 0.01
        # the reported uncertainties are honest: errors within 4 sigma
        assert abs(est.fx - tru.fx) < 4 * cam_rep["std"]["fx"] and abs(est.cx - tru.cx) < 4 * cam_rep["std"]["cx"]
    assert [r["distance_m"] for r in truth.relative_to_first()] == pytest.approx(
        [c["distance_to_cam1_m"] for c in rep["cameras"]], abs=0.001)


def test_paper_sized_data_and_what_it_can_determine():
    """The paper's amount of data (100 placements, 10x10 dots) at CI size: unbiased within the
    reported standard deviations, and gross outliers rejected."""
    truth = aspire_rig(960, 600, 0)
    obs, P = _observations(truth, 10, 100, seed=3)
    bad = obs[5]
    bad.image_points[:3] += 25.0  # three gross mismatches
    result = calibrate_rig(truth.names, [c.size for c in truth], obs, P, model="k1k2p1p2")
    rep = result.report
    assert rep["n_outliers"] >= 3
    entry = next(e for e in rep["images"] if e["camera"] == truth[bad.camera].name and e["placement"] == bad.placement)
    assert entry["outliers"] >= 3
    for est, tru, cam_rep in zip(result.rig, truth, rep["cameras"]):
        s = cam_rep["std"]
        assert abs(est.fx - tru.fx) < 4 * s["fx"] and abs(est.cy - tru.cy) < 4 * s["cy"]
        assert 0.5 < cam_rep["coverage"] <= 1.0 and cam_rep["views_used"] > 50
    assert rep["rms_px"] == pytest.approx(NOISE_PX * np.sqrt(2), rel=0.1)


def test_refuses_what_cannot_be_calibrated():
    truth = aspire_rig(480, 300, 0)
    obs, P = _observations(truth, 10, 20, seed=4)
    names, sizes = truth.names, [c.size for c in truth]
    with pytest.raises(InputError, match="never found") as info:
        calibrate_rig(names, sizes, [o for o in obs if o.camera != 2], P)
    assert "cam3" in str(info.value)
    few = [o for o in obs if o.camera != 1] + [o for o in obs if o.camera == 1][:2]
    with pytest.raises(InputError, match="only 2 image"):
        calibrate_rig(names, sizes, few, P)
    flat, _ = _observations(truth, 10, 20, seed=5, fronto=True)
    with pytest.raises(InputError, match="fronto-parallel"):
        calibrate_rig(names, sizes, flat, P)
    # camera 3 calibrated on its own placements only: no shared view, no pose
    apart = [o for o in obs if o.camera != 2] + [Observation(2, 1000 + o.placement, o.ids, o.image_points)
                                                 for o in obs if o.camera == 2]
    with pytest.raises(InputError, match="never saw the board at the same time"):
        calibrate_rig(names, sizes, apart, P)
    with pytest.raises(InputError, match="unknown distortion model"):
        calibrate_rig(names, sizes, obs, P, model="fisheye")


def test_names_the_parameters_the_data_cannot_determine():
    """Small boards far away and a rich model: the higher distortion terms are left undetermined,
    and the report says which."""
    truth = aspire_rig(480, 300, 0)
    obs, P = _observations(truth, 6, 40, seed=6, distance=(12, 16), min_points=30)
    rep = calibrate_rig(truth.names, [c.size for c in truth], obs, P, model="rational").report
    named = " ".join(rep["warnings"])
    assert "distortion k" in named and "not determined" in named
    assert not any("fx is poorly" in w for w in rep["warnings"])  # what the data do determine is not flagged
