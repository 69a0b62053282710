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


def test_batches_without_a_total_are_counted():
    from chutescope.addon.job_operator import JobProgress

    progress = JobProgress()
    progress(12)
    progress(8)
    assert progress.text == "20 frames done"
