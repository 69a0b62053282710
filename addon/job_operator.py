"""What every ChuteScope operator that runs a core job shares: the poll on the scene's take,
the progress callback handed to the core, the error text shown to the user, and the modal
loop that polls the worker thread (addon/jobs.py) on a timer — or runs the job blocking
under `blender -b`, where timers never fire."""
from __future__ import annotations

import time

import bpy

from ..core.errors import ChuteScopeError
from .take_cache import scene_take


def error_text(exc: BaseException) -> str:
    """A core error as it reads (it names the file, camera and frame), anything else with its type."""
    return str(exc) if isinstance(exc, ChuteScopeError) else f"{type(exc).__name__}: {exc}"


def take_unavailable(context) -> str | None:
    """Why no take-level operator can run now, or None."""
    if not context.scene.chutescope.take_path:
        return "Import a take first"
    try:
        scene_take(context.scene)
    except ChuteScopeError as exc:
        return str(exc)
    return None


def fail(operator, state, msg: str, prefix: str = "") -> set:
    """Record a failure on the step's state (the panel shows it) and report it."""
    state.status, state.message = "failed", msg
    operator.report({"ERROR"}, prefix + msg)
    return {"CANCELLED"}


def job_failed(operator, state, job, action: str) -> set | None:
    """The operator's result when the job did not succeed (cancelled, the core unavailable,
    or an error; `action` names the step in the message), None when it did."""
    from .jobs import Cancelled

    if isinstance(job.error, Cancelled):
        state.status, state.message = "cancelled", "Cancelled"
        operator.report({"WARNING"}, state.message)
        return {"CANCELLED"}
    if isinstance(job.error, ImportError):
        return fail(operator, state, f"{action} is not available: {job.error}")
    if job.error is not None:
        return fail(operator, state, error_text(job.error), f"{action} failed: ")
    return None


class JobProgress:
    """The status line of a job's progress, whatever the job passes its callback: (done, total)
    or a message, with the rate and the time left once two counts are known."""

    def __init__(self):
        self.text = ""
        self.done = self.total = None
        self._first = None        # (time, done) of the first count: the rate excludes start-up

    def __call__(self, *args, **kwargs):
        numbers = [a for a in args if isinstance(a, (int, float)) and not isinstance(a, bool)]
        words = [a for a in args if isinstance(a, str)] + [str(v) for v in kwargs.values() if isinstance(v, str)]
        if len(numbers) >= 2:
            self._count(int(numbers[0]), int(numbers[1]))
        elif isinstance(kwargs.get("done"), int) and isinstance(kwargs.get("total"), int):
            self._count(kwargs["done"], kwargs["total"])
        if words:
            self.text = (self._count_text() + " " if self.done is not None else "") + words[0]

    def _count(self, done: int, total: int) -> None:
        if self._first is None or done < self._first[1]:
            self._first = (time.monotonic(), done)
        self.done, self.total = done, total
        self.text = self._count_text()

    def _count_text(self) -> str:
        text = f"{self.done}/{self.total} frames"
        t0, d0 = self._first
        elapsed, n = time.monotonic() - t0, self.done - d0
        if n > 0 and elapsed > 0:
            rate = n / elapsed
            text += f", {rate:.2g} frames/s, {_duration((self.total - self.done) / rate)} left"
        return text


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds} s" if seconds < 120 else f"{seconds // 60} min {seconds % 60:02d} s"


class TakeOperator:
    """Mixin: the operator needs an imported, readable take (greyed out with the reason)."""

    @classmethod
    def poll(cls, context):
        reason = take_unavailable(context)
        if reason:
            cls.poll_message_set(reason)
        return reason is None


# the job of each step now running (its state's path, e.g. "chutescope_reconstruction"),
# so that the panel's Cancel button reaches it
RUNNING_JOBS: dict[str, object] = {}
LAST_JOBS: dict[str, object] = {}    # the latest job of each step, running or not (for its figures)
TICK_S = 0.05   # the modal timer: frequent enough to see the UI's own stalls (goal < 100 ms)


class ModalJobOperator:
    """Mixin running a Job: start_job() from execute(); the subclass gives job_state(context)
    (its property group, with a `progress` string), job_label for the status bar, and
    finish_job(context, job), called once the job has ended (with its result or error); it
    may give on_tick(context), called on every timer tick while the job runs, to show the
    results so far. The longest gap between ticks is kept in scene.chutescope: what the user
    felt as a frozen UI."""

    job_label = "working"

    _job = None
    _timer = None
    _tracker = None
    _last_tick = None

    def job_state(self, context):
        raise NotImplementedError

    def finish_job(self, context, job):
        raise NotImplementedError

    def on_tick(self, context) -> bool:
        """Called on each tick while the job runs; True when it changed what the viewport shows."""
        return False

    def progress_text(self) -> str:
        text = self._tracker.text if self._tracker is not None else ""
        return text or f"{self._job.done_units} steps done"

    def start_job(self, context, job):
        step = self.job_state(context).path_from_id()
        running = RUNNING_JOBS.get(step)
        if running is not None and not running.finished:
            # two jobs of one step would write the same files; the running one keeps its state
            self.report({"ERROR"}, "This step is already running: wait for it, or cancel it first")
            return {"CANCELLED"}
        if bpy.app.background:
            return self.finish_job(context, job.run_blocking())
        self._job = job.start()
        RUNNING_JOBS[self.job_state(context).path_from_id()] = LAST_JOBS[self.job_state(context).path_from_id()] = job
        general = context.scene.chutescope
        general.job_label, general.job_ticks, general.job_max_tick_gap_ms = self.job_label, 0, 0.0
        general.job_max_handler_ms = 0.0
        wm = context.window_manager
        self._timer = wm.event_timer_add(TICK_S, window=context.window)
        self._last_tick = time.perf_counter()
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _record_tick(self, context) -> None:
        now = time.perf_counter()
        general = context.scene.chutescope
        general.job_ticks += 1
        general.job_max_tick_gap_ms = max(general.job_max_tick_gap_ms, 1000.0 * (now - self._last_tick))
        self._last_tick = now

    def modal(self, context, event):
        t0 = time.perf_counter()
        try:
            return self._modal(context, event)
        except Exception as exc:  # a bug here must not leave the step "running" forever
            self._job.cancel()
            self._end(context)
            return fail(self, self.job_state(context), error_text(exc), f"{self.job_label} stopped: ")
        finally:
            if event.type == "TIMER":
                general = context.scene.chutescope
                general.job_max_handler_ms = max(general.job_max_handler_ms, 1000.0 * (time.perf_counter() - t0))

    def _end(self, context) -> None:
        context.window_manager.event_timer_remove(self._timer)
        RUNNING_JOBS.pop(self.job_state(context).path_from_id(), None)
        context.workspace.status_text_set(None)

    def _modal(self, context, event):
        state = self.job_state(context)
        if event.type == "ESC" and event.value == "PRESS":
            self._job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        self._record_tick(context)
        progress = self.progress_text() + (" — cancelling" if self._job.cancelling else "")
        new_text = progress != state.progress
        if new_text:
            state.progress = progress
            context.workspace.status_text_set(f"ChuteScope: {self.job_label} — {progress} (Esc to cancel)")
        changed = self.on_tick(context) if not self._job.finished else False
        # redraw only what changed: the sidebar when the progress did, the viewport when the
        # results did (a redraw is the costliest thing the main thread does while a job runs)
        for area in context.screen.areas if context.screen else ():
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if (new_text and region.type == "UI") or (changed and region.type == "WINDOW"):
                        region.tag_redraw()
        if not self._job.finished:
            return {"PASS_THROUGH"}
        self._end(context)
        return self.finish_job(context, self._job)
