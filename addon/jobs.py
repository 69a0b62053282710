"""Long work off Blender's main thread: a core job in a worker thread that never touches bpy,
polled by a modal operator on a timer; in background mode (`blender -b`) the same job runs
blocking, since timers never fire there."""
from __future__ import annotations

import threading
import time


class Cancelled(Exception):
    """Raised inside a job's progress callback when the user cancelled."""


class Job:
    def __init__(self, fn, *args, **kwargs):
        self._fn, self._args, self._kwargs = fn, args, kwargs
        self.result = None
        self.error: BaseException | None = None
        self.done_units = 0
        self.started = None
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None

    def progress(self, units: int = 1) -> None:
        """Called by the job as it goes; stops it when cancelled."""
        self.done_units += units
        if self._cancel.is_set():
            raise Cancelled()

    def start(self) -> "Job":
        self.started = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def run_blocking(self) -> "Job":
        self.started = time.monotonic()
        self._run()
        return self

    def _run(self):
        try:
            self.result = self._fn(*self._args, progress=self.progress, **self._kwargs)
        except BaseException as exc:  # reported by the operator, never lost
            self.error = exc

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def finished(self) -> bool:
        return self._thread is None or not self._thread.is_alive()

    @property
    def rate(self) -> float:
        elapsed = time.monotonic() - (self.started or time.monotonic())
        return self.done_units / elapsed if elapsed > 0 else 0.0
