"""The path users run, held by tests: nothing from the truth goes in.

* A synthetic 1280x800 uplook take whose calibration carries its injected drift (0.32-0.38 deg)
  and whose take.toml names the canopy's design shape as the FEA mesh (`synth uplook --fea-mesh`),
  through `run` (pose correction, clouds, the vent, the products about the tracking's pivot, the
  FEA comparison, the report); then `bench accuracy`'s reading of the results against the
  truth, with the targets the README's default rows meet (docs/accuracy.md, headline).
* The independently rendered `uplook_darksky` take (Cycles, exact calibration given), through
  `take init`, `reconstruct` and `products`: its area against the rendered truth, and the stated
  sigma covering it.
The truth-assisted figures (true rig, true pivot) are held elsewhere (test_products.py)."""
import json
from pathlib import Path

import numpy as np
import pytest

from chutescope.core.bench import fea_align_bench, take_accuracy
from chutescope.core.footage.take import create_take, load_take
from chutescope.core.jobs import run_job, run_pipeline
from chutescope.core.synth.uplook import make_uplook_take

DARKSKY = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "rendered" / "uplook_darksky"


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    root = make_uplook_take(tmp_path_factory.mktemp("default") / "take", width=1280, height=800, n_frames=24,
                            drops_per_camera=1, fea_mesh=True).parent
    take = load_take(root)
    summaries = run_pipeline(take, configs={"reconstruct": {"workers": 2}})
    return root, summaries, take_accuracy.measure(root, cloud_step=4)


@pytest.mark.slow
def test_run_uses_nothing_from_the_truth_and_says_so(default_run):
    root, summaries, m = default_run
    assert list(summaries) == ["reconstruct", "track-vent", "canopy-products", "fea", "report"]
    assert m["inputs"]["rig"] == "default: the calibration as given, pose-corrected"
    assert m["inputs"]["pivot"] == "default: the tracking's pivot"
    # the tracking's pivot is the suspension lines' confluence, found in the footage
    assert m["inputs"]["pivot_tracking_source"].startswith("the suspension lines' confluence"), m["inputs"]
    vent = json.loads((root / "analysis" / "tracks" / "vent_summary.json").read_text())
    error, sigma = np.abs(m["inputs"]["pivot_error_m"]), np.asarray(vent["confluence"]["sigma_m"])
    assert np.all(error <= 3 * sigma) and np.hypot(*error[:2]) < 0.02, (error, sigma)
    print("\n" + take_accuracy.render(m))


@pytest.mark.slow
def test_default_pose_clouds_and_vent(default_run):
    _, _, m = default_run
    pose = m["pose"]
    # the drift is removed to within the weak combination's stated 3 sigma (README: 0.0084 deg at 1 sigma 0.0125)
    assert not pose["weak_held"] and pose["max_abs_deg"] <= 3 * pose["weak_sigma_deg"], pose
    assert pose["max_abs_deg"] < 0.06
    vent = m["vent"]
    raw = vent["points_3d"]["raw"]
    depth_m = 47.0                                     # the vent's range from the rig
    # every depth moves with the weak combination: the vent's mean depth error is the depth scale,
    # within 3 of its stated sigma (README's 100-frame take: -1.6 % at 1.5 %; 24 frame sets: ~3.6 %)
    assert abs(raw["depth_mean_m"]) <= 3 * pose["depth_scale_sd_percent"] / 100 * depth_m, (raw, pose)
    clouds = m["clouds"]
    # the clouds lie that far off the true canopy, and about half a metre more (README: 0.46 m)
    scale_m = abs(raw["depth_mean_m"])
    assert clouds["triplet"]["median_m"] < 0.5 + scale_m and clouds["triplet"]["points_per_set"] > 100, clouds
    assert clouds["pairwise"]["median_m"] < 0.7 + scale_m, clouds
    assert vent["frames_ok"] >= 0.9 * vent["frames"]
    for name, e in vent["views_2d"].items():
        assert e["rms_px"] < 0.35, (name, e)          # README: 0.21 / 0.25 / 0.14 px
    assert raw["lateral_rms_m"] < 3 * vent["bound"]["lateral_rms_m"], raw


@pytest.mark.slow
def test_default_area_tilt_and_their_sigma(default_run):
    _, _, m = default_run
    area = m["products"]["area"]["estimate"]
    cover = m["area_sigma"]
    # README's default row: mean -3.27 % (the depth scale squared), its stated sigma 3 % covering
    # 95 % of the frame sets at 2 sigma; a shorter take has the wider sigma, never a narrower cover
    assert abs(area["mean_percent"]) < 8.0, area      # 24 frame sets: +5.6 % at a stated sigma of ~7 %
    assert cover["within_2_sigma"] >= 0.8, cover
    assert cover["within_1_sigma"] >= 0.3, cover
    tilt = m["products"]["tilt"]
    # about the tracking's pivot, the lines' confluence: the paper's 0.2 deg (README 0.012 deg)
    assert tilt["n"] >= 20 and tilt["rms_deg"] < 0.2, tilt


@pytest.mark.slow
def test_default_fea_comparison_and_alignment(default_run):
    root, summaries, m = default_run
    fea = summaries["fea"]
    assert (root / "analysis" / "fea" / "comparison.csv").is_file(), fea
    mesh = root / "fea" / "dgb_canopy.stl"
    r = fea_align_bench.measure(root, frames=range(0, 24, 3), fea=str(mesh), options={"axis": {"align": "axis"}})
    assert r["pivot_source"].startswith("tracked") and r["fea_source"] == f"the mesh {mesh}"
    s = r["results"]["axis"]["summary"]
    # README's default row: axis within 0.1 deg (about the tracked confluence), vent 87 cm (the depth
    # scale: the vent's depth error there was 0.76 m); the alignment adds no more than half a metre to it
    scale_m = abs(m["vent"]["points_3d"]["raw"]["depth_mean_m"])
    assert s["n"] >= 6 and s["axis_deg_median"] < 0.1 and s["vent_m_median"] < 0.5 + scale_m, (s, scale_m)
    with pytest.raises(TypeError):
        fea_align_bench.measure(root, frames=[0])    # --fea has no default: the truth is never taken unasked


@pytest.fixture(scope="module")
def darksky(tmp_path_factory):
    if not (DARKSKY / "calibration.toml").is_file():
        pytest.skip(f"{DARKSKY} is absent (the shared data folder beside the project)")
    root = tmp_path_factory.mktemp("darksky") / "take"
    take = create_take(root, calibration=DARKSKY / "calibration.toml",
                       sources={n: DARKSKY / n for n in ("cam1", "cam2", "cam3")}, fps=50.0)
    run_job("reconstruct", take, {"workers": 2})
    summary = run_job("canopy-products", load_take(root), {"velocity": False, "report": False})
    return load_take(root), summary


@pytest.mark.slow
def test_darksky_area_from_the_default_path_within_its_stated_sigma(darksky):
    import csv

    take, _ = darksky
    truth = {int(f["frame"]): f["projected_area_m2"] for f in json.loads((DARKSKY / "truth.json").read_text())["frames"]}
    with open(take.paths.products / "area.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["area_m2"] not in ("", "nan")]
    assert len(rows) >= 6, rows
    err = np.array([float(r["area_m2"]) / truth[int(r["frame"])] - 1 for r in rows])
    rel_sigma = np.array([float(r["sigma_m2"]) / float(r["area_m2"]) for r in rows])
    print(f"\ndarksky area error median {100 * np.median(err):+.1f} %, stated sigma median {100 * np.median(rel_sigma):.1f} %")
    # README: +7.1 % (median), sigma 14 % covering all 8; the 2 % target is not met there
    assert abs(np.median(err)) < 0.12
    assert np.mean(np.abs(err) <= 2 * rel_sigma) >= 0.85
