"""core/runtime/frame_runner: inline, process pool and Dask runs agree; failures and dead workers are
recorded and the run goes on; an interrupted run resumes without recomputing finished frames."""
import io
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import psutil
import pytest

from chutescope.core.reconstruction.cloud_store import Cloud, FrameClouds, failed_frames, finished_frames, read_failure, read_frame_clouds, write_failure, write_frame_clouds
from chutescope.core.errors import ChuteScopeError, InputError
from chutescope.core.runtime.frame_runner import WORKER_DIED, ConsoleProgress, RunSummary, run_frames

ROOT = Path(__file__).resolve().parents[3]
# Spawned workers unpickle the toy tasks below as tests.core.runtime.test_frame_runner: make that
# importable in them also when pytest is started as `pytest` (sys.path then lacks the checkout).
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))


# --- toy tasks (module level, so that worker processes can unpickle them) ---------------------

def _append(log: str | None, frame: int) -> None:
    if log:
        with open(log, "a") as f:      # one short O_APPEND write per line: whole lines only
            f.write(f"{frame}\n")


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    tmp.write_text(text)
    os.replace(tmp, path)


@dataclass(frozen=True)
class WriteFrame:
    """Writes out_dir/frame_NNNNNN.txt with content that depends on the frame only."""

    out_dir: str
    log: str | None = None
    delay: float = 0.0
    fail_on: tuple = ()
    exit_on: tuple = ()

    def __call__(self, frame: int) -> dict:
        _append(self.log, frame)
        if self.delay:
            time.sleep(self.delay)
        if frame in self.fail_on:
            raise InputError("no markers found", camera="cam2", frame=frame, fix="check the exposure")
        if frame in self.exit_on:
            os._exit(1)                 # like a segfault in a C library: no exception, no cleanup
        value = sum((frame * 7919 + k) % 104729 for k in range(1000))
        _atomic_write_text(Path(self.out_dir) / f"frame_{frame:06d}.txt", f"{frame} {value}\n")
        return {"frame": frame, "value": value}


@dataclass(frozen=True)
class CloudFrame:
    """Writes a small cloud_store frame file, like the reconstruction of a frame set."""

    clouds_dir: str
    log: str | None = None
    delay: float = 0.0

    def __call__(self, frame: int) -> dict:
        _append(self.log, frame)
        if self.delay:
            time.sleep(self.delay)
        rng = np.random.default_rng(frame)
        n = 20 + frame % 7
        cloud = Cloud(xyz=rng.normal(size=(n, 3)), reproj_px=rng.random(n), n_views=np.full(n, 3),
                      cameras=np.full(n, 7), intensity=rng.random(n), depth_m=rng.random(n) * 10,
                      angle_deg=rng.random(n) * 30)
        write_frame_clouds(self.clouds_dir, FrameClouds(frame, {"pairwise": cloud, "triplet": cloud.subset(
            np.arange(n) % 2 == 0)}, {"points": n}))
        return {"points": n}


def _outputs(d: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(d.glob("frame_*.txt"))}


def _log(path: Path) -> list[int]:
    return [int(x) for x in path.read_text().split()] if path.exists() else []


# --- the same outputs whatever runs the frames -----------------------------------------------

@pytest.fixture(scope="module")
def dask_scheduler():
    distributed = pytest.importorskip("distributed")
    # in-process workers (fast to start) behind a real TCP scheduler, so that the task and
    # its results go through the same serialization as on a cluster
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=":0") as cluster:
        yield cluster.scheduler_address


def test_inline_pool_and_dask_agree(tmp_path, dask_scheduler):
    frames = list(range(12))
    runs = {"inline": {"workers": 1}, "pool": {"workers": 2}, "dask": {"scheduler": dask_scheduler}}
    outputs, summaries = {}, {}
    for name, how in runs.items():
        out = tmp_path / name
        out.mkdir()
        t0 = time.monotonic()
        summaries[name] = run_frames(WriteFrame(str(out)), frames, **how)
        print(f"\n{name}: {len(frames)} frames in {time.monotonic() - t0:.2f} s")
        outputs[name] = _outputs(out)
    assert len(outputs["inline"]) == 12
    assert outputs["pool"] == outputs["inline"] and outputs["dask"] == outputs["inline"]
    for s in summaries.values():
        assert isinstance(s, RunSummary)
        assert (s.total, s.done, s.skipped, s.failed) == (12, 12, 0, [])
        assert s.results == summaries["inline"].results
        assert s.rate > 0


def test_task_error_is_recorded_and_the_run_goes_on(tmp_path, dask_scheduler):
    for name, how in {"inline": {"workers": 1}, "pool": {"workers": 2}, "dask": {"scheduler": dask_scheduler}}.items():
        out = tmp_path / name
        out.mkdir()
        s = run_frames(WriteFrame(str(out), fail_on=(3,)), range(8), on_failure=partial(write_failure, out), **how)
        assert s.done == 7 and [f for f, _ in s.failed] == [3], name
        reason = s.failed[0][1]
        assert reason.startswith("InputError: ") and "frame 3: no markers found" in reason, reason
        assert sorted(_outputs(out)) == [f"frame_{f:06d}.txt" for f in range(8) if f != 3]
        assert failed_frames(out) == [3] and read_failure(out / "frame_000003.failed.json")["reason"] == reason


def test_dead_worker_is_recorded_and_the_run_goes_on(tmp_path):
    log = tmp_path / "log"
    t0 = time.monotonic()
    s = run_frames(WriteFrame(str(tmp_path), log=str(log), delay=0.05, exit_on=(5,)), range(16), workers=2)
    print(f"\npool with a dying worker: {time.monotonic() - t0:.2f} s")
    assert s.failed == [(5, WORKER_DIED)]
    assert s.done == 15 and sorted(s.results) == [f for f in range(16) if f != 5]
    assert sorted(_outputs(tmp_path)) == [f"frame_{f:06d}.txt" for f in range(16) if f != 5]
    assert _log(log).count(5) == 2          # once in the pool, once alone (where it was pinned down)


def test_workers_that_always_die_stop_the_run(tmp_path):
    with pytest.raises(ChuteScopeError, match="worker process died on each of the 3 frames"):
        run_frames(WriteFrame(str(tmp_path), exit_on=tuple(range(6))), range(6), workers=2)


# --- progress ---------------------------------------------------------------------------------

def test_progress_callback_counts(tmp_path):
    calls = []
    s = run_frames(WriteFrame(str(tmp_path), fail_on=(2,)), [0, 1, 2, 3, 4, 5, 3], workers=1,
                   is_done=lambda f: f == 0, progress=lambda *a, **k: calls.append(a + (k,)))
    assert (s.total, s.skipped, s.done, len(s.failed)) == (6, 1, 4, 1)
    assert calls[0] == (0, 5, {})
    assert [c[:2] + (c[2]["frame"],) for c in calls[1:]] == [(1, 5, 1), (2, 5, 2), (3, 5, 3), (4, 5, 4), (5, 5, 5)]
    assert calls[2][2]["failed"] and not calls[1][2]["failed"]
    assert "4 done, 1 skipped, 1 failed of 6" in s.describe()


def test_console_progress(tmp_path):
    buf = io.StringIO()
    with ConsoleProgress("reconstruct", enabled=True, file=buf) as bar:
        run_frames(WriteFrame(str(tmp_path), fail_on=(1,)), range(4), workers=1, progress=bar)
    text = buf.getvalue()
    assert "reconstruct" in text and "4/4" in text and "frame/s" in text and "failed=1" in text
    quiet = io.StringIO()             # not a terminal: silent unless asked
    run_frames(WriteFrame(str(tmp_path)), range(4), workers=1, progress=ConsoleProgress(file=quiet))
    assert quiet.getvalue() == ""


# --- interruption and resume ------------------------------------------------------------------

# the runner is a command started from a terminal: Ctrl-C raises KeyboardInterrupt in it. (A
# subprocess inherits an ignored SIGINT across exec, and by this point of a full test run
# something has left SIGINT ignored in pytest's own process.)
RUNNER = """
import json, signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path.append({root!r})
from functools import partial
from chutescope.core.reconstruction.cloud_store import finished_frames, write_failure
from chutescope.core.runtime.frame_runner import run_frames
from tests.core.runtime.test_frame_runner import CloudFrame
d, log, delay = sys.argv[1], sys.argv[2], float(sys.argv[3])
done = set(finished_frames(d))
s = run_frames(CloudFrame(d, log, delay), range(40), is_done=done.__contains__, workers=2,
               on_failure=partial(write_failure, d))
print(json.dumps(dict(done=s.done, skipped=s.skipped, failed=s.failed)))
"""


def _start_runner(clouds: Path, log: Path, delay: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", RUNNER.format(root=str(ROOT)), str(clouds), str(log), str(delay)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_frames(proc: subprocess.Popen, clouds: Path, n: int, timeout: float = 20.0) -> None:
    t_end = time.monotonic() + timeout
    while len(finished_frames(clouds)) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < t_end, "the runner wrote no frames"
        time.sleep(0.02)


def _stop_runner(proc: subprocess.Popen, sig: int) -> tuple[list, float]:
    """Send sig to the runner. Return the processes it started that are still alive 5 s later,
    and the seconds until the runner and its pool workers were all gone (multiprocessing's own
    resource tracker, which leaves by itself once they are, is not timed)."""
    kids = psutil.Process(proc.pid).children(recursive=True)
    workers = [k for k in kids if "resource_tracker" not in " ".join(k.cmdline())]
    t0 = time.monotonic()
    proc.send_signal(sig)
    proc.wait(timeout=10)
    while any(k.is_running() and k.status() != psutil.STATUS_ZOMBIE for k in workers) and time.monotonic() - t0 < 5:
        time.sleep(0.01)
    seconds = time.monotonic() - t0
    _, alive = psutil.wait_procs(kids, timeout=5)
    return alive, seconds


def test_killed_run_resumes_without_recomputing(tmp_path):
    ref = tmp_path / "ref"
    run_frames(CloudFrame(str(ref)), range(40), workers=1)

    clouds, log1, log2 = tmp_path / "clouds", tmp_path / "log1", tmp_path / "log2"
    proc = _start_runner(clouds, log1, 0.15)
    _wait_for_frames(proc, clouds, 5)
    alive, _ = _stop_runner(proc, signal.SIGKILL)
    assert not alive, "worker processes outlived their killed parent"
    finished = set(finished_frames(clouds))
    assert 5 <= len(finished) < 40
    # a worker killed inside write_frame_clouds leaves its temporary .partial file, never a
    # frame file: finished_frames does not count it and the next run writes the frame
    leftover = {int(p.name[7:13]) for p in clouds.glob(".frame_*.partial")}
    assert not leftover & finished

    t0 = time.monotonic()
    s = run_frames(CloudFrame(str(clouds), str(log2)), range(40), is_done=finished.__contains__, workers=2)
    print(f"\nresume after SIGKILL: {len(finished)} frames were done, {s.done} run in {time.monotonic() - t0:.2f} s")
    assert (s.skipped, s.done, s.failed) == (len(finished), 40 - len(finished), [])
    assert sorted(_log(log2)) == sorted(set(range(40)) - finished)     # nothing finished was recomputed
    assert finished_frames(clouds) == list(range(40))
    for f in range(40):
        a, b = read_frame_clouds(clouds / f"frame_{f:06d}.npz"), read_frame_clouds(ref / f"frame_{f:06d}.npz")
        assert a.meta == b.meta
        for kind in ("pairwise", "triplet"):
            for name in ("xyz", "reproj_px", "n_views", "cameras", "intensity", "depth_m", "angle_deg"):
                np.testing.assert_array_equal(getattr(a.clouds[kind], name), getattr(b.clouds[kind], name))

    again = run_frames(CloudFrame(str(clouds), str(log2)), range(40),
                       is_done=set(finished_frames(clouds)).__contains__, workers=2)
    assert (again.skipped, again.done) == (40, 0)


def test_ctrl_c_stops_the_pool_promptly(tmp_path):
    clouds, log = tmp_path / "clouds", tmp_path / "log"
    proc = _start_runner(clouds, log, 0.4)
    _wait_for_frames(proc, clouds, 2)
    alive, seconds = _stop_runner(proc, signal.SIGINT)
    err = proc.stderr.read()
    print(f"\nCtrl-C: runner and workers gone {seconds:.2f} s after SIGINT")
    assert not alive and seconds < 1.0, seconds
    assert proc.returncode != 0 and "KeyboardInterrupt" in err
    finished = finished_frames(clouds)
    assert 2 <= len(finished) < 40
    for f in finished:
        read_frame_clouds(clouds / f"frame_{f:06d}.npz")
