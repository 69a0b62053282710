"""The products job end to end on a short synthetic take (1280x800, the size the README's
figures are measured at, 10 frame sets, one dropped frame per camera): reconstruct with the
true rig (pose correction is the reconstruction issue's), track the vent, then
`run_products`; the files keep the issue's names and columns, and the figures are checked
against the take's truth with the bounds the 100-frame measurement of the README supports."""
import csv
import json
import math
import shutil
import tomllib

import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.products.products_job import AREA_COLUMNS, ProductsConfig, run_products
from chutescope.core.synth.uplook import make_uplook_take
from chutescope.core.footage.take import load_take


def _confluence(root):
    truth = tomllib.loads((root / "truth" / "truth.toml").read_text())

    def find(d):
        for k, v in d.items():
            if k == "confluence_world":
                return v
            if isinstance(v, dict) and (r := find(v)) is not None:
                return r

    return find(truth)


@pytest.fixture(scope="module")
def analysed_take(tmp_path_factory):
    from chutescope.core.reconstruction.reconstruct_job import ReconstructConfig, run_reconstruction
    from chutescope.core.tracking.track_job import TrackConfig, run_tracking

    root = make_uplook_take(tmp_path_factory.mktemp("products") / "take", width=1280, height=800,
                            n_frames=10, drops_per_camera=1).parent
    shutil.copy(root / "truth" / "cameras_true.toml", root / "calibration.toml")
    run_reconstruction(load_take(root), workers=1, config=ReconstructConfig(pose_correction=False))
    run_tracking(load_take(root), config=TrackConfig(pose="off"))
    return root


@pytest.fixture(scope="module")
def products(analysed_take, tmp_path_factory):
    series = tmp_path_factory.mktemp("series") / "load.csv"
    series.write_text("time_s,load_kN\n" + "".join(f"{t:.4f},{100 + 50 * t:.3f}\n" for t in np.arange(0, 0.05, 0.002)))
    summary = run_products(load_take(analysed_take), ProductsConfig(pivot=_confluence(analysed_take), series={"load": str(series)}))
    return analysed_take, summary


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_files_keep_the_issue_names_and_columns(products):
    root, summary = products
    out = root / "analysis" / "products"
    with open(out / "area.csv") as f:
        header = f.readline().strip().split(",")
    assert header[:5] == ["frame", "time_s", "area_m2", "area_hull_m2", "sigma_m2"]
    assert header == AREA_COLUMNS
    for name in ("tilt.csv", "velocity_klt.csv", "velocity_cpd.csv", "skirt.csv", "profile.csv", "series/load.csv",
                 "products_summary.json"):
        assert (out / name).is_file(), name
    assert (root / "analysis" / "report.html").is_file()
    assert len(_rows(out / "area.csv")) == len(summary["frames"]) == 10
    assert summary["plots"], "no plot was written"
    assert json.loads((out / "products_summary.json").read_text())["truth"]["area"]["estimate"]["n"] == 10


def test_area_and_tilt_against_truth(products):
    _, summary = products
    truth = summary["truth"]
    # per frame set: sd 1.1 %, max 3.2 % over 100 sets (README); the smoothed series within 2 %
    area = truth["area"]
    assert area["estimate"]["max_abs_percent"] < 4.0 and abs(area["estimate"]["mean_percent"]) < 1.2
    assert area["smoothed"]["max_abs_percent"] < 2.0
    # the silhouettes at the cloud's level: sd 0.30 %, max 0.99 % over 100 sets (README); here
    # the level is the median of only 10 frame sets' cloud areas (mean -1.1 %, max 1.7 %)
    assert area["silhouette"]["n"] == 10 and area["silhouette"]["max_abs_percent"] < 2.0
    assert area["silhouette"]["std_percent"] < 0.6 * area["estimate"]["std_percent"]
    assert area["hull"]["mean_percent"] > area["estimate"]["mean_percent"] + 1.5
    # tilt about the line confluence from the smoothed vent
    assert truth["tilt"]["n"] >= 10 and truth["tilt"]["max_abs_deg"] < 0.2


def test_every_frame_has_a_value_or_a_reason(products):
    root, _ = products
    for name, value in (("area.csv", "area_m2"), ("skirt.csv", "diameter_m")):
        for r in _rows(root / "analysis" / "products" / name):
            if r["status"] == "ok":
                assert math.isfinite(float(r[value])), (name, r)
            else:
                assert r[value] == "" and len(r["status"]) > 5, (name, r)


def test_bad_series_file_is_named_before_any_work(analysed_take, tmp_path):
    bad = tmp_path / "load.csv"
    bad.write_text("time_s,value\n0.0,1\nx,2\n")
    with pytest.raises(InputError) as e:
        run_products(load_take(analysed_take), ProductsConfig(series={"load": str(bad)}, velocity=False, report=False))
    assert "line 3" in str(e.value) and "load.csv" in str(e.value)


def test_take_without_clouds_says_what_to_run(tmp_path):
    root = tmp_path / "bare"
    src = make_uplook_take(tmp_path / "src", width=160, height=100, n_frames=3, drops_per_camera=0).parent
    shutil.copytree(src, root)
    with pytest.raises(InputError) as e:
        run_products(load_take(root))
    assert "reconstruct" in str(e.value)


def test_cpd_over_a_span_of_frame_sets_measures_the_mean_velocity(products, tmp_path):
    # consecutive clouds move ~3 cm against ~0.1 m of lateral noise (README); 5 frame sets apart
    # the motion is 5 times larger and the error against the truth's mean velocity over the
    # same span must fall well below the consecutive pairs'
    root, summary = products
    copy = tmp_path / "take"
    shutil.copytree(root, copy)
    spanned = run_products(load_take(copy), ProductsConfig(pivot=_confluence(copy), cpd_span=5, report=False))
    rows = _rows(copy / "analysis" / "products" / "velocity_cpd.csv")
    assert rows and all(int(r["frame"]) + 5 < 10 for r in rows)
    d = np.load(copy / "analysis" / "products" / "velocity" / f"cpd_{int(rows[0]['frame']):06d}.npz")
    assert int(d["frame_b"]) == int(rows[0]["frame"]) + 5
    one, five = summary["truth"]["velocity"]["cpd"], spanned["truth"]["velocity"]["cpd"]
    print(f"CPD RMS error: consecutive {one['rms_error_m_s']:.2f} m/s, 5 apart {five['rms_error_m_s']:.2f} m/s")
    assert five["pairs"] >= 3
    assert five["rms_error_m_s"] < 0.6 * one["rms_error_m_s"], (one, five)
    # KLT is not spanned: the same consecutive pairs in both runs
    assert spanned["truth"]["velocity"]["klt"]["pairs"] == summary["truth"]["velocity"]["klt"]["pairs"]
    # a later run without velocities keeps the files' span known (Blender keys the pairs by it)
    again = run_products(load_take(copy), ProductsConfig(pivot=_confluence(copy), velocity=False, silhouette=False, report=False))
    assert again["products"]["velocity_cpd"]["span"] == 5
    assert again["products"]["area"]["silhouette"] == {"computed": False, "window_s": 0.1, "frames_ok": 0,
                                                       "cloud_over_silhouette_median": {}, "failed": {}}


def test_cpd_span_and_silhouette_window_are_checked_before_any_work(analysed_take):
    with pytest.raises(InputError) as e:
        run_products(load_take(analysed_take), ProductsConfig(cpd_span=0, velocity=True, report=False))
    assert "CPD span" in str(e.value)
    with pytest.raises(InputError) as e:
        run_products(load_take(analysed_take), ProductsConfig(silhouette_window_s=float("nan"), report=False))
    assert "silhouette window" in str(e.value)


def test_the_area_sigma_carries_the_pose_corrections_depth_scale(analysed_take, tmp_path):
    # every lateral size scales with depth: the rig's depth-scale sigma (the pose correction's
    # least determined combination) goes into sigma_m2, twice over (area), where that rig made
    # the clouds; the calibration as given carries none that is known here
    import json
    import shutil

    from chutescope.core.products.products_job import depth_scale_sd

    root = tmp_path / "take"
    shutil.copytree(analysed_take, root, ignore=shutil.ignore_patterns("clouds", "products"))
    take = load_take(root)
    take.paths.pose.mkdir(parents=True, exist_ok=True)
    shutil.copy(take.calibration, take.paths.pose_rig)
    (take.paths.pose / "report.json").write_text(json.dumps({"weakest_combination": {"depth_scale_sd_percent": 5.0}}))
    assert depth_scale_sd(take, str(take.paths.pose_rig)) == pytest.approx(0.05)
    assert depth_scale_sd(take, str(take.calibration)) == 0.0


def test_sigma_scale_column_is_zero_with_the_calibration_as_given(products):
    root, _ = products
    ok = [r for r in _rows(root / "analysis" / "products" / "area.csv") if r["status"] == "ok"]
    assert ok and all(float(r["sigma_scale_m2"]) == 0.0 for r in ok)
