"""The job catalogue (core.jobs): which steps a take's kind calls for, the one door every job
goes through (a Take and checked options), and the pipeline `bin/chutescope run` runs."""
import pytest

from chutescope.core import jobs
from chutescope.core.errors import InputError
from chutescope.core.footage.take import load_take
from chutescope.core.synth.payload_camera import make_payload_camera_take
from chutescope.core.synth.uplook import make_uplook_take


@pytest.fixture(scope="module")
def payload_take(tmp_path_factory):
    return load_take(make_payload_camera_take(tmp_path_factory.mktemp("jobs") / "up", width=120, height=80,
                                              n_frames=3))


@pytest.fixture(scope="module")
def uplook_take(tmp_path_factory):
    return load_take(make_uplook_take(tmp_path_factory.mktemp("jobs") / "uplook", width=160, height=100, n_frames=4,
                                     drops_per_camera=0))


def test_each_kind_of_take_gets_its_steps(payload_take, uplook_take, tmp_path):
    assert jobs.take_kind(uplook_take) == jobs.UPLOOK
    assert jobs.pipeline_steps(uplook_take) == ["reconstruct", "track-vent", "canopy-products", "report"]
    assert jobs.take_kind(payload_take) == jobs.PAYLOAD_CAMERA
    assert jobs.pipeline_steps(payload_take) == ["track-canopy-relative", "canopy-relative-products", "report"]
    # a [fea] mesh named in take.toml puts the FEA comparison before the report
    text = uplook_take.file.read_text() + '\n[fea]\nmesh = "canopy.k"\nunits = "mm"\n'
    (tmp_path / "take.toml").write_text(text.replace('calibration = "', f'calibration = "{uplook_take.root}/'))
    with_fea = load_take(tmp_path)
    assert with_fea.fea.mesh == tmp_path / "canopy.k" and with_fea.fea.units == "mm"
    assert jobs.pipeline_steps(with_fea)[-2:] == ["fea", "report"]


def test_every_job_is_named_and_loads(payload_take):
    for name, spec in jobs.JOBS.items():
        config_class, run = spec.entry()
        assert callable(run) and hasattr(config_class, "from_dict"), name
        assert isinstance(jobs.job_config(name, {}), config_class)


def test_run_job_takes_a_take_and_refuses_unknown_options(payload_take):
    with pytest.raises(TypeError, match="takes a Take"):
        jobs.run_job("report", str(payload_take.root))
    with pytest.raises(InputError, match="unknown canopy-relative options: trailing"):
        jobs.run_job("track-canopy-relative", payload_take, {"trailing": 7.0})
    with pytest.raises(InputError, match="no job 'vent'"):
        jobs.run_job("vent", payload_take)


def test_the_pipeline_runs_in_order_resumes_and_names_its_steps(payload_take):
    calls, seen = [], []
    with pytest.raises(InputError, match="--until 'reconstruct' is not a step for this payload camera take"):
        jobs.run_pipeline(payload_take, until="reconstruct")
    with pytest.raises(InputError, match="comes after"):
        jobs.run_pipeline(payload_take, start="report", until="track-canopy-relative")
    out = jobs.run_pipeline(payload_take, until="track-canopy-relative",
                            progress=lambda done, total, **kw: calls.append((done, total, kw)),
                            on_step=lambda name, summary: seen.append(name))
    assert seen == list(out) == ["track-canopy-relative"]
    tracks = payload_take.paths.tracks
    assert (tracks / "canopy_relative.csv").is_file() and not payload_take.paths.report.is_file()
    # one progress shape: (done, total) and keywords, the step's name as the stage
    assert calls and all(kw["stage"].startswith("track-canopy-relative") and set(kw) == {"stage", "frame", "failed"}
                         for _, _, kw in calls)
    assert calls[-1][:2] == (3, 3)
    out = jobs.run_pipeline(payload_take, start="canopy-relative-products")
    assert list(out) == ["canopy-relative-products", "report"]
    assert all(p.endswith(".png") for p in out["canopy-relative-products"]["plots"])
    assert payload_take.paths.report.is_file() and out["report"]["report"] == str(payload_take.paths.report)


def test_products_on_a_payload_camera_take_makes_its_plots_and_the_report(payload_take):
    jobs.run_job("track-canopy-relative", payload_take)
    out = jobs.run_job("products", payload_take)
    assert out["system"] is None and out["canopy"] is None     # no ground tracks, no clouds
    assert out["canopy_relative"]["plots"] and out["report"] == str(payload_take.paths.report)


def test_run_command_prints_each_step(payload_take, capsys):
    from chutescope.cli.main import main

    assert main(["run", str(payload_take.root)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "payload camera take: track-canopy-relative -> canopy-relative-products -> report"
    assert lines[1].startswith("track-canopy-relative: ") and lines[-1] == f"report: {payload_take.paths.report}"
    rows = (payload_take.paths.tracks / "canopy_relative.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3      # the header and one row per frame set
    assert main(["run", str(payload_take.root), "--from", "nope"]) == 2


@pytest.fixture(scope="module")
def ground_take(tmp_path_factory):
    from chutescope.core.synth.ground_cameras import make_ground_take

    return load_take(make_ground_take(tmp_path_factory.mktemp("jobs") / "ground", width=64, height=48, duration_s=0.3))


def test_products_refuses_the_options_the_take_kind_has_no_use_for(payload_take, uplook_take, ground_take):
    """The canopy products' options apply to uplook takes, the system products' to ground gimbal
    camera takes; given for another kind, the job refuses them before any work (they were ignored
    without a word). report applies to every take."""
    with pytest.raises(InputError, match=r"canopy option 'pivot' applies to uplook camera takes \(") as info:
        jobs.run_job("products", ground_take, {"canopy": {"pivot": [0.0, 0.0, 30.0], "report": False}})
    assert f"{ground_take.root} is a ground gimbal camera take: its products (swing" in str(info.value)
    assert "TSPI" in str(info.value) and not ground_take.paths.products.exists()
    with pytest.raises(InputError, match=r"canopy option 'frames', canopy option 'silhouette' apply to uplook") as info:
        jobs.run_job("products", payload_take, {"canopy": {"frames": [0], "silhouette": False}})
    assert f"{payload_take.root} is a payload upward camera take: its products are the plots" in str(info.value)
    for take in (uplook_take, payload_take):
        with pytest.raises(InputError, match="system option 'wind' applies to ground gimbal camera takes") as info:
            jobs.run_job("products", take, {"system": {"wind": [1.0, 0.0]}})
        assert str(take.root) in str(info.value)
    assert "is an uplook camera take: its products come from its point clouds" in str(
        pytest.raises(InputError, jobs.check_products_options, uplook_take, system=["window_s"]).value)
    # where they apply, or report anywhere: no error
    jobs.check_products_options(uplook_take, canopy=["pivot", "frames", "report"])
    jobs.check_products_options(ground_take, canopy=["report"], system=["wind", "window_s", "wind_profile"])
    jobs.check_products_options(payload_take, canopy={"report": False})


def test_products_command_refuses_given_options_by_their_names_and_exits_2(ground_take, uplook_take, capsys):
    from chutescope.cli.main import main

    assert main(["products", str(ground_take.root), "--pivot", "0,0,30", "--no-silhouette", "--frames", "0:2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("chutescope: error: --pivot, --no-silhouette, --frames apply to uplook camera takes (")
    assert f"{ground_take.root} is a ground gimbal camera take" in err and "Traceback" not in err
    # given is given, also at the default value
    assert main(["products", str(ground_take.root), "--cpd-dims", "2"]) == 2
    assert "--cpd-dims applies to uplook camera takes" in capsys.readouterr().err
    assert main(["products", str(uplook_take.root), "--wind", "1,0", "--derivative-window", "2"]) == 2
    err = capsys.readouterr().err
    assert "--wind, --derivative-window apply to ground gimbal camera takes" in err
    assert f"{uplook_take.root} is an uplook camera take" in err
    assert not ground_take.paths.products.exists() and not uplook_take.paths.products.exists()


def test_products_command_passes_only_the_options_given(uplook_take, ground_take):
    """The products parser has no defaults: what is not given takes the job Config's default."""
    from chutescope.cli.commands.products import products_config
    from chutescope.cli.main import build_parser
    from chutescope.core.products.products_job import ProductsConfig
    from chutescope.core.products.system_products_job import SystemProductsConfig

    def config(*options):
        return products_config(build_parser().parse_args(["products", str(uplook_take.root), *options]), uplook_take)

    assert config() == {"canopy": {}, "system": {}}
    assert ProductsConfig.from_dict({}) == ProductsConfig() and SystemProductsConfig.from_dict({}) == SystemProductsConfig()
    got = config("--frames", "1:3", "--pivot", "0.5,-1,30", "--series", "load=l.csv", "--reference-profile", "p.csv",
                 "--reference-units", "mm", "--area-smooth-window", "0", "--silhouette-window", "0.2",
                 "--no-silhouette", "--profile-window", "0.1:0.5", "--profile-cloud", "pairwise",
                 "--velocity-points", "all", "--klt-camera", "cam2", "--cpd-dims", "3", "--cpd-span", "2",
                 "--no-velocity", "--no-report")
    assert got == {"canopy": {"frames": [1, 2], "pivot": [0.5, -1.0, 30.0], "series": {"load": "l.csv"},
                              "reference_profile": "p.csv", "reference_units": "mm", "area_smooth_window_s": 0.0,
                              "silhouette_window_s": 0.2, "silhouette": False, "profile_window_s": [0.1, 0.5],
                              "profile_cloud": "pairwise", "velocity_points": "all", "klt_camera": "cam2",
                              "cpd_dims": 3, "cpd_span": 2, "velocity": False, "report": False},
                   "system": {}}
    ProductsConfig.from_dict(got["canopy"])          # every key is the job's
    args = build_parser().parse_args(["products", str(ground_take.root), "--wind", "1,-0.5", "--wind-profile", "w.csv",
                                      "--derivative-window", "2", "--no-report"])
    got = products_config(args, ground_take)
    assert got == {"canopy": {"report": False}, "system": {"wind": [1.0, -0.5], "wind_profile": "w.csv", "window_s": 2.0}}
    SystemProductsConfig.from_dict(got["system"])
