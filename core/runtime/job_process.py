"""A long job in its own process, with progress, cancellation and its result or error sent
back: what Blender's UI runs its jobs in, so that no computation, not even one holding the
GIL in a C extension, can stall the window.

    job = ProcessJob(run_reconstruction, "/take", frames=None, on_progress=tracker).start()
    ...  job.poll() on a timer: progress calls reach on_progress; job.finished; job.result / job.error
    job.cancel(): the job's next progress call raises Cancelled in the job (it stops where
    it is, keeping what it finished); one that does not call back within KILL_AFTER_S is killed.

The job function and its arguments are pickled in this process and unpickled in the child
after core/runtime/worker_bootstrap.py has loaded the package there under this process's name for it.
The child dies with this process."""
from __future__ import annotations

import multiprocessing
import os
import pickle
import queue as queue_module
import time
import traceback

from .worker_bootstrap import PACKAGE, bootstrap_code, main_script_hidden

KILL_AFTER_S = 10.0   # a cancelled job that has not stopped by then is terminated


class Cancelled(Exception):
    """Raised inside a job's progress callback when the user cancelled."""


class JobProcessDied(RuntimeError):
    pass


def _plain(values):
    """What of a progress call crosses to the UI: numbers and words (summaries stay behind)."""
    return [v for v in values if isinstance(v, (bool, int, float, str)) or v is None]


def _child(payload: bytes, messages, cancel, parent_pid: int) -> None:
    from .frame_runner import worker_init

    worker_init(parent_pid)

    def progress(*args, **kwargs):
        if cancel.is_set():
            raise Cancelled()
        messages.put(("progress", _plain(args), {k: v for k, v in kwargs.items() if _plain([v])}))

    try:
        fn, args, kwargs = pickle.loads(payload)
        value = fn(*args, progress=progress, **kwargs)
        messages.put(("result", pickle.dumps(value)))
    except BaseException as exc:  # sent back whole when it pickles, as text otherwise
        try:
            blob = pickle.dumps(exc)
            pickle.loads(blob)
        except Exception:
            blob = pickle.dumps(RuntimeError(f"{type(exc).__name__}: {exc}"))
        messages.put(("error", blob, traceback.format_exc()))


class ProcessJob:
    def __init__(self, fn, *args, on_progress=None, **kwargs):
        self._payload = pickle.dumps((fn, args, kwargs))
        self.on_progress = on_progress
        self.result = None
        self.error: BaseException | None = None
        self.remote_traceback = ""
        self.done_units = 0
        self.started = None
        self._proc = None
        self._ended = False
        self._cancelled_at = None

    def start(self) -> "ProcessJob":
        ctx = multiprocessing.get_context("spawn")
        self._messages, self._cancel = ctx.Queue(), ctx.Event()
        code = bootstrap_code(f"from {PACKAGE}.core.runtime.job_process import _child; "
                              "_child(payload, messages, cancel, parent_pid)")
        env = {"payload": self._payload, "messages": self._messages, "cancel": self._cancel,
               "parent_pid": os.getpid()}
        # exec is importable in any interpreter, unlike this package under Blender's name for it
        self._proc = ctx.Process(target=exec, args=(code, env), name="chutescope-job", daemon=False)
        self.started = time.monotonic()
        with main_script_hidden():
            self._proc.start()
        return self

    def poll(self) -> None:
        """Deliver the progress the job sent, and notice its end (call it on every tick)."""
        if self._ended or self._proc is None:
            return
        alive = self._proc.is_alive()   # read first: what it sent before it ended is in the pipe
        while not self._ended:
            try:
                message = self._messages.get_nowait()
            except (queue_module.Empty, EOFError, OSError):   # nothing more, or a half-written last message
                break
            self._handle(message)
        if self._ended:
            return
        if not alive:
            self.error = Cancelled() if self._cancelled_at is not None else JobProcessDied(
                f"the job's process ended without a result (exit code {self._proc.exitcode}); "
                "Blender's console output says why")
            self._finish()
        elif self._cancelled_at is not None and time.monotonic() - self._cancelled_at > KILL_AFTER_S:
            self.terminate()
            self.error = Cancelled()

    def _handle(self, message) -> None:
        kind = message[0]
        if kind == "progress":
            self.done_units += 1
            if self.on_progress is not None:
                self.on_progress(*message[1], **message[2])
        elif kind == "result":
            self.result = pickle.loads(message[1])
            self._finish()
        else:
            self.error, self.remote_traceback = pickle.loads(message[1]), message[2]
            self._finish()

    def _finish(self) -> None:
        # no join here (it would block the UI while the child tears down): the process is
        # reaped by is_alive() later, and killed at exit if it is still there
        self._ended = True
        self._messages.close()

    def terminate(self) -> None:
        """Kill the job's process now (what it finished is kept: its files are written whole)."""
        if self._proc is not None and self._proc.is_alive():
            self._proc.kill()
            self._proc.join(2)
        if not self._ended and self._proc is not None:
            self.error = self.error or Cancelled()
            self._finish()

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def cancel(self) -> None:
        if self._cancelled_at is None:
            self._cancelled_at = time.monotonic()
        if self._proc is not None and not self._ended:
            self._cancel.set()

    @property
    def cancelling(self) -> bool:
        return self._cancelled_at is not None and not self._ended

    @property
    def finished(self) -> bool:
        """The job has ended (poll() notices it)."""
        return self._ended or self._proc is None

    def run_blocking(self) -> "ProcessJob":
        """The same job in this process (background Blender, tests)."""
        self.started = time.monotonic()

        def progress(*args, **kwargs):
            self.done_units += 1
            if self._cancelled_at is not None:
                raise Cancelled()
            if self.on_progress is not None:
                self.on_progress(*args, **kwargs)

        fn, args, kwargs = pickle.loads(self._payload)
        try:
            with main_script_hidden():   # the job's worker pools start inside
                self.result = fn(*args, progress=progress, **kwargs)
        except BaseException as exc:  # reported by the caller, never lost
            self.error = exc
        self._ended = True
        return self


def terminate_running(jobs) -> None:
    """Kill the processes of these jobs that are still there (the application is closing)."""
    for job in jobs:
        job.terminate()
