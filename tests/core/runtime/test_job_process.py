"""A job in its own process (what Blender's UI runs jobs in): progress, result, errors, cancel,
and worker processes that load the package under the name the parent knows it by."""
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from chutescope.core.runtime.frame_runner import run_frames
from chutescope.core.jobs import run_job_at
from chutescope.core.runtime.job_process import Cancelled, ProcessJob
from chutescope.core.footage.timebase import blender_fps

ROOT = Path(__file__).resolve().parents[3]


def _wait(job, timeout=60.0):
    t0 = time.monotonic()
    while not job.finished:
        assert time.monotonic() - t0 < timeout, "the job never ended"
        time.sleep(0.02)
        job.poll()
    return job


def test_result_and_progress_come_back_from_the_job_process():
    seen = []
    job = _wait(ProcessJob(run_frames, blender_fps, [24, 25, 30], workers=1,
                           on_progress=lambda *a, **k: seen.append(a[:2])).start())
    assert job.error is None
    assert job.result.results == {24: (24, 1.0), 25: (25, 1.0), 30: (30, 1.0)}
    assert seen[0] == (0, 3) and seen[-1] == (3, 3)   # numbers cross; the per-frame summaries stay behind


def test_an_error_in_the_job_comes_back_with_its_message(tmp_path):
    job = _wait(ProcessJob(run_job_at, "track-canopy-relative", str(tmp_path / "nowhere" / "take.toml")).start())
    assert job.result is None and "nowhere" in str(job.error)
    assert job.remote_traceback  # for the console


def test_cancel_stops_the_job_at_its_next_progress_call():
    job = ProcessJob(run_frames, time.sleep, [5, 6, 7], workers=1).start()
    job.cancel()
    t0 = time.monotonic()
    _wait(job)
    assert isinstance(job.error, Cancelled) and time.monotonic() - t0 < 5.0


def test_terminate_kills_a_job_that_never_calls_back():
    job = ProcessJob(run_frames, time.sleep, [30], workers=1).start()   # one 30 s frame, no call back
    t0 = time.monotonic()
    while job.done_units == 0:        # it is in its frame now
        assert time.monotonic() - t0 < 30
        time.sleep(0.05)
        job.poll()
    job.terminate()
    assert job.finished and isinstance(job.error, Cancelled) and not job.alive


def test_the_same_job_runs_blocking_in_this_process():
    job = ProcessJob(run_frames, blender_fps, [24], workers=1).run_blocking()
    assert job.error is None and job.result.results == {24: (24, 1.0)}


@pytest.mark.slow
def test_workers_load_the_package_under_blenders_extension_name(tmp_path):
    """As an extension the package is bl_ext.<repo>.chutescope, which a fresh interpreter cannot
    import: worker pools and job processes must still run its functions."""
    script = tmp_path / "as_extension.py"
    script.write_text(textwrap.dedent(f"""
        import importlib.util, sys, time, types
        if __name__ == "__main__":
            for name in ("bl_ext", "bl_ext.test_repo"):
                sys.modules[name] = types.ModuleType(name); sys.modules[name].__path__ = []
            spec = importlib.util.spec_from_file_location("bl_ext.test_repo.chutescope", {str(ROOT / "__init__.py")!r},
                                                          submodule_search_locations=[{str(ROOT)!r}])
            sys.modules[spec.name] = importlib.util.module_from_spec(spec); spec.loader.exec_module(sys.modules[spec.name])
            from bl_ext.test_repo.chutescope.core.runtime.frame_runner import run_frames
            from bl_ext.test_repo.chutescope.core.runtime.job_process import ProcessJob
            from bl_ext.test_repo.chutescope.core.footage.timebase import blender_fps
            assert "chutescope" not in sys.modules
            pool = run_frames(blender_fps, [24, 25, 30], workers=2)
            job = ProcessJob(run_frames, blender_fps, [24, 25], workers=2).start()
            while not job.finished:
                time.sleep(0.05)
                job.poll()
            print("POOL", sorted(pool.results), pool.failed, "JOB", job.error, sorted(job.result.results))
    """))
    # -S: no site-packages .pth, so nothing imports the checkout as `chutescope` behind our back
    site = [p for p in sys.path if p.endswith("site-packages")]
    env = {"PYTHONPATH": ":".join(site)}
    out = subprocess.run([sys.executable, "-S", str(script)], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "POOL [24, 25, 30] [] JOB None [24, 25]" in out.stdout
