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
