"""Run a per-frame task over many frames: inline, in a local process pool, or on a Dask cluster.

The task is a picklable callable `task(frame) -> dict` that writes its own result file (e.g.
cloud_store.write_frame_clouds) and returns a small summary. Because every frame's result is
its own file, written atomically, a run that is interrupted (Ctrl-C, a killed job, a power
cut) loses at most the frames that were in progress: the next run passes
`is_done=lambda f: f in set(cloud_store.finished_frames(d))` and skips what is finished.

    summary = run_frames(task, frames, is_done=..., on_failure=partial(write_failure, d),
                         progress=ConsoleProgress("reconstruct"))

Where the frames run:

- workers=1: inline in this process, one after another (debugging, profiling, and inside
  Blender, where the add-on should not start Python processes of its own).
- workers=N (default: the usable CPUs, at most one per frame): a ProcessPoolExecutor with the
  "spawn" start method. Spawned workers start as fresh interpreters, so they never inherit
  this process's threads and locks (OpenCV/OpenMP/BLAS thread pools, Dask's or a GUI's
  threads), which a fork can leave held forever in the child; it is also the one method that
  behaves the same on Linux, macOS and Windows. ("forkserver" is as safe but POSIX-only and
  gives the server a different sys.path unless modules are preloaded; the start-up cost that
  spawn adds, re-importing numpy/OpenCV per worker, is paid once per pool, not per frame.)
  At most 2*N frames are submitted at a time, so memory stays flat for any number of frames.
- scheduler="tcp://host:8786": a Dask cluster (dask.distributed, imported only then), with the
  same bounded window. The workers must see the same file system paths as this process.

A frame whose task raises is recorded through on_failure(frame, reason), and the run goes on.
A worker process that dies (os._exit, a segfault in a C library, the OOM killer) takes the
pool down with every frame it was holding; those frames are then run again one per process,
so that only the frame that really kills its worker is recorded, as "worker process died",
and a new pool carries on with the rest. Ctrl-C stops the workers at once (their unfinished
frames leave no file) and re-raises KeyboardInterrupt. Workers end themselves when this
process dies, so a killed run leaves no orphans that keep writing.
"""
from __future__ import annotations

import multiprocessing
import operator
import os
import pickle
import signal
import sys
import threading
import time
import uuid
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Callable, Iterable

from ..errors import ChuteScopeError
from .worker_bootstrap import PACKAGE, bootstrap_code

START_METHOD = "spawn"
WORKER_DIED = "worker process died"
WINDOW_PER_WORKER = 2          # frames in flight per worker (one running, one queued)
_MAX_DEATHS_WITHOUT_SUCCESS = 3

FrameTask = Callable[[int], dict]
Progress = Callable[[int, int, "int | None", "dict | None"], None]


@dataclass
class RunSummary:
    """What a run did. `done` counts frames computed successfully in this run; `skipped` those
    is_done reported finished; `failed` holds (frame, reason) sorted by frame."""

    total: int
    done: int
    skipped: int
    failed: list[tuple[int, str]]
    seconds: float
    results: dict[int, dict] = field(default_factory=dict)
    label: str = "frames"

    @property
    def rate(self) -> float:
        """Frames processed (done or failed) per second of this run."""
        processed = self.done + len(self.failed)
        return processed / self.seconds if self.seconds > 0 else 0.0

    def describe(self) -> str:
        text = f"{self.label}: {self.done} done, {self.skipped} skipped, {len(self.failed)} failed of {self.total}"
        return text + f" in {self.seconds:.1f} s ({self.rate:.2f}/s)"


class ConsoleProgress:
    """A tqdm line on stderr: frames done/total, frames/s and time left, and failures so far.

    Pass as `progress=`. It is silent when stderr is not a terminal (logs, CI) unless
    enabled=True, and always when enabled=False. It closes itself after the last frame; use
    it as a context manager (or call close()) to also close it after an interruption."""

    def __init__(self, label: str = "frames", *, enabled: bool | None = None, file=None, unit: str = "frame"):
        self.label = label
        self.file = file if file is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.file, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.unit = unit
        self.failed = 0
        self._bar = None

    def __call__(self, done: int, total: int, *, stage: str | None = None, frame: int | None = None,
                 failed: bool = False) -> None:
        if self._bar is None:
            from tqdm import tqdm
            self.failed = 0
            self._bar = tqdm(total=total, desc=self.label, unit=self.unit, file=self.file,
                             disable=not self.enabled, dynamic_ncols=True, smoothing=0.1)
        if failed:
            self.failed += 1
            self._bar.set_postfix(failed=self.failed, refresh=False)
        self._bar.update(done - self._bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def run_frames(task: FrameTask, frames: Iterable[int], *, is_done: Callable[[int], bool] | None = None,
               workers: int | None = None, scheduler: str | None = None, progress: Progress | None = None,
               on_failure: Callable[[int, str], object] | None = None, label: str = "frames") -> RunSummary:
    """Run task(frame) for every frame that is not done yet; see the module docstring.

    progress(done, total, frame=..., failed=...) is called once as progress(0, total) before the
    first frame and after every frame, where total counts the frames to run (skipped ones
    excluded), done those finished so far (successfully or not), and summary is None for a
    frame that failed. Frames run in the order given (is_done skips finished ones; repeated
    frames run once); progress reports them in the order they finish."""
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be a positive integer or None, not {workers!r}")
    t0 = time.monotonic()
    ordered = list(dict.fromkeys(operator.index(f) for f in frames))
    todo = [f for f in ordered if not (is_done and is_done(f))]
    tally = _Tally(len(todo), progress, on_failure, label)
    if todo:
        if progress is not None:
            progress(0, len(todo))
        if scheduler:
            _run_dask(task, todo, scheduler, workers, tally)
        elif workers == 1:
            _run_inline(task, todo, tally)
        else:
            _check_picklable(task)
            _run_pool(task, todo, min(workers or usable_cpus(), len(todo)), tally)
    return RunSummary(total=len(ordered), done=len(tally.results), skipped=len(ordered) - len(todo),
                      failed=sorted(tally.failed), seconds=time.monotonic() - t0,
                      results=dict(sorted(tally.results.items())), label=label)


# ---------------------------------------------------------------------------------------------

class _Tally:
    def __init__(self, total, progress, on_failure, label):
        self.total = total
        self.progress = progress
        self.on_failure = on_failure
        self.label = label
        self.results: dict[int, dict] = {}
        self.failed: list[tuple[int, str]] = []
        self.deaths = 0

    def record(self, frame: int, ok: bool, value) -> None:
        if ok:
            self.results[frame] = value
        else:
            self.failed.append((frame, value))
            if self.on_failure is not None:
                self.on_failure(frame, value)
        if self.progress is not None:
            self.progress(len(self.results) + len(self.failed), self.total, frame=frame, failed=not ok)

    def died(self, frame: int, detail: str = "") -> None:
        self.deaths += 1
        self.record(frame, False, WORKER_DIED + detail)
        if self.deaths >= _MAX_DEATHS_WITHOUT_SUCCESS and not self.results:
            raise ChuteScopeError(
                f"{self.label}: the worker process died on each of the {self.deaths} frames it was given, "
                "before any frame finished",
                fix="run with one worker (workers=1, --workers 1) to see the error in this process; this "
                    "also happens when a fresh Python cannot import the task (defined in a notebook or "
                    "__main__) or a script starts workers without `if __name__ == \"__main__\":`")


def _reason(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def usable_cpus() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0)) or 1
    return os.cpu_count() or 1


def _check_picklable(task) -> None:
    try:
        pickle.dumps(task)
    except Exception as e:
        raise TypeError(f"the frame task {task!r} cannot be sent to worker processes ({_reason(e)}); "
                        "use a module-level function, functools.partial of one, or workers=1") from e


def _run_inline(task, todo, tally: _Tally) -> None:
    for frame in todo:
        try:
            result = task(frame)
        except Exception as e:
            tally.record(frame, False, _reason(e))
        else:
            tally.record(frame, True, result)


# --- local process pool ----------------------------------------------------------------------

def worker_init(parent_pid: int) -> None:
    """In each worker: leave Ctrl-C to the parent (it stops the workers), and die with it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="watch-parent").start()


def _watch_parent(parent_pid: int) -> None:
    while True:                 # where PR_SET_PDEATHSIG is unavailable (macOS) or missed
        time.sleep(0.5)
        if os.getppid() != parent_pid:
            os._exit(1)


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of spawned workers that die with this process and load the package under this
    process's name for it (core/runtime/worker_bootstrap.py); for any core code that needs a pool."""
    # the initializer is exec (importable anywhere): it loads the package under this process's
    # name for it before any task is unpickled, then runs worker_init
    init = bootstrap_code(f"from {PACKAGE}.core.runtime.frame_runner import worker_init; worker_init({os.getpid()})")
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(START_METHOD),
                               initializer=exec, initargs=(init, {}))


def _outcome(fut):
    """(True, result) / (False, reason) / (None, None) when the pool broke under the frame.
    No try/except: a KeyboardInterrupt in this process must not count as a frame's failure."""
    exc = fut.exception()
    if exc is None:
        return True, fut.result()
    if isinstance(exc, BrokenProcessPool):
        return None, None
    return False, _reason(exc)


def _stop(pool: ProcessPoolExecutor, futures) -> None:
    """Stop now: cancel what has not started and terminate the workers (their frames are lost,
    which atomic result files make harmless)."""
    for fut in futures:
        fut.cancel()
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        if proc.is_alive():
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def _run_pool(task, todo, workers: int, tally: _Tally) -> None:
    pending = deque(todo)
    while pending:
        suspects = _pool_pass(task, pending, workers, tally)
        if suspects:
            _isolate(task, suspects, workers, tally)


def _pool_pass(task, pending: deque, workers: int, tally: _Tally) -> list[int]:
    """Run pending frames in one pool until they are done or the pool breaks; then return the
    frames the broken pool held (not known good or bad yet)."""
    pool = process_pool(workers)
    inflight: dict = {}
    suspects: list[int] = []
    try:
        broken = False
        while not broken and (pending or inflight):
            while pending and len(inflight) < WINDOW_PER_WORKER * workers:
                try:
                    fut = pool.submit(task, pending[0])
                except BrokenProcessPool:
                    broken = True
                    break
                inflight[fut] = pending.popleft()
            if broken or not inflight:
                break
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in done:
                frame = inflight.pop(fut)
                ok, value = _outcome(fut)
                if ok is None:
                    broken = True
                    suspects.append(frame)
                else:
                    tally.record(frame, ok, value)
        if broken:
            pool.shutdown(wait=True)   # the pool has terminated its other workers; all futures are done
            for fut, frame in inflight.items():
                ok, value = _outcome(fut)
                if ok is None:
                    suspects.append(frame)
                else:
                    tally.record(frame, ok, value)
            inflight.clear()
    except BaseException:
        _stop(pool, inflight)
        raise
    pool.shutdown(wait=True)
    return sorted(suspects)


def _isolate(task, suspects: list[int], workers: int, tally: _Tally) -> None:
    """Run each suspect frame alone in a one-worker pool (up to `workers` such pools at once):
    a frame that breaks its pool here is the one that kills its worker."""
    queue = deque(suspects)
    lanes: list[ProcessPoolExecutor | None] = [None] * min(workers, len(queue))
    busy: dict = {}
    try:
        while queue or busy:
            used = {lane for lane, _ in busy.values()}
            for lane in range(len(lanes)):
                if queue and lane not in used:
                    if lanes[lane] is None:
                        lanes[lane] = process_pool(1)
                    frame = queue.popleft()
                    busy[lanes[lane].submit(task, frame)] = (lane, frame)
            done, _ = wait(busy, return_when=FIRST_COMPLETED)
            for fut in done:
                lane, frame = busy.pop(fut)
                ok, value = _outcome(fut)
                if ok is None:
                    lanes[lane].shutdown(wait=True)
                    lanes[lane] = None
                    tally.died(frame)
                else:
                    tally.record(frame, ok, value)
    except BaseException:
        for pool in lanes:
            if pool is not None:
                _stop(pool, [f for f, (lane, _) in busy.items() if lanes[lane] is pool])
        raise
    for pool in lanes:
        if pool is not None:
            pool.shutdown(wait=True)


# --- Dask ------------------------------------------------------------------------------------

def _run_dask(task, todo, scheduler: str, workers: int | None, tally: _Tally) -> None:
    try:
        from distributed import Client, KilledWorker, as_completed
    except ImportError as e:
        raise ChuteScopeError(f"running on a Dask cluster needs dask.distributed ({e})",
                              fix="install it: pip install 'dask[distributed]' (tools/setup.sh does)") from e
    try:
        client = Client(scheduler)
    except (OSError, TimeoutError) as e:
        raise ChuteScopeError(f"cannot connect to the Dask scheduler at {scheduler} ({_reason(e)})",
                              fix=f"start it (`dask scheduler`) and workers (`dask worker {scheduler}`), "
                                  "or check the address") from e
    pending = deque(todo)
    inflight: dict = {}
    run_id = uuid.uuid4().hex[:8]
    window = [0, 0.0]           # size, time of the last look at the cluster

    def window_size() -> int:
        if workers is not None:
            return WINDOW_PER_WORKER * workers
        if time.monotonic() - window[1] > 5.0:      # the cluster may grow or shrink
            threads = sum(client.nthreads().values())
            window[:] = [WINDOW_PER_WORKER * max(1, threads), time.monotonic()]
        return window[0]

    completed = as_completed()

    def top_up() -> None:
        size = window_size()
        while pending and len(inflight) < size:
            frame = pending.popleft()
            fut = client.submit(task, frame, pure=False, key=f"{tally.label}-{frame:06d}-{run_id}")
            inflight[fut] = frame
            completed.add(fut)

    try:
        top_up()
        for fut in completed:
            frame = inflight.pop(fut)
            if fut.cancelled():
                tally.record(frame, False, "cancelled by the Dask scheduler (workers or scheduler lost)")
            else:
                exc = fut.exception()
                if exc is None:
                    tally.record(frame, True, fut.result())
                elif isinstance(exc, KilledWorker):
                    tally.record(frame, False, f"{WORKER_DIED} (Dask gave up on the frame: {exc})")
                else:
                    tally.record(frame, False, _reason(exc))
            del fut
            top_up()
    except BaseException:
        if inflight:
            try:
                client.cancel(list(inflight), force=True)
            except Exception:
                pass
        raise
    finally:
        client.close()
