"""The status line of a running job: frames done, the rate of the current stage, time left."""
import pytest

pytest.importorskip("bpy")


def test_each_stage_has_its_own_rate(monkeypatch):
    from chutescope.addon import job_operator

    now = [0.0]
    monkeypatch.setattr(job_operator.time, "monotonic", lambda: now[0])
    progress = job_operator.JobProgress()
    progress(0, 5)
    now[0] = 100.0           # a slow first stage
    progress(5, 5)
    progress(0, 40)
    now[0] = 102.0           # then 4 frames in 2 s
    progress(4, 40)
    assert progress.text == "4/40 frames, 2 frames/s, 18 s left"


def test_the_stage_and_failures_are_shown():
    from chutescope.addon.job_operator import JobProgress

    progress = JobProgress()
    progress(1, 8, stage="area", frame=3)
    assert progress.text == "1/8 frames (area)"
    progress(2, 8, stage="area", frame=4, failed=True)
    assert progress.text.startswith("2/8 frames") and progress.text.endswith(", 1 failed (area)")
