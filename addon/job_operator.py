"""What every ChuteScope operator that runs a core job shares: the poll on the scene's take,
the progress status line, the error text shown to the user, and the modal loop that polls
the job's process (addon/jobs.py) on a timer — or runs the job blocking under `blender -b`,
where timers never fire."""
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
    """Record a failure on the step's state (the panel shows it; None: an action that is no step
    of its own, whose failure must not mark the step failed) and report it."""
    if state is not None:
        state.status, state.message = "failed", msg
    operator.report({"ERROR"}, prefix + msg)
    return {"CANCELLED"}


def run_step(operator, state, action: str, fn, *args, what: str | None = None, **kwargs) -> set:
    """fn(*args, **kwargs), the operator's result set, with the operators' one error handling: a
    core error reads as it is (it names the file, camera and frame), a missing part of the core
    says it is not available, anything else comes with its type and the action; the step's
    state says failed. Never a traceback pop-up: Blender keeps running."""
    try:
        return fn(*args, **kwargs)
    except ChuteScopeError as exc:
        return fail(operator, state, str(exc))
    except ImportError as exc:
        return fail(operator, state, f"{what or action} is not available: {exc}")
    except Exception as exc:
        return fail(operator, state, error_text(exc), f"{action} failed: ")


def job_failed(operator, state, job, action: str, cancelled: str = "Cancelled") -> set | None:
    """The operator's result when the job did not succeed (cancelled, with the message
    `cancelled`; the core unavailable; or an error: `action` names the step in the message),
    None when it did."""
    from .jobs import Cancelled

    if isinstance(job.error, Cancelled):
        state.status, state.message = "cancelled", cancelled
        operator.report({"WARNING"}, state.message)
        return {"CANCELLED"}
    if isinstance(job.error, ImportError):
        return fail(operator, state, f"{action} is not available: {job.error}")
    if job.error is not None:
        if getattr(job, "remote_traceback", ""):
            print(f"ChuteScope: {action} failed in its job process:\n{job.remote_traceback}")
        return fail(operator, state, error_text(job.error), f"{action} failed: ")
    return None


class JobProgress:
    """The status line of a job's progress (core.jobs' one shape: done, total, and the stage and
    frame set as keywords), with the rate and the time left once two counts are known."""

    def __init__(self):
        self.text = ""
        self.done = self.total = None
        self.failed = 0
        self._first = None        # (time, done) of the first count: the rate excludes start-up

    def __call__(self, done: int, total: int, *, stage: str | None = None, frame: int | None = None,
                 failed: bool = False):
        self.failed += bool(failed)
        self._count(int(done), int(total))
        if self.failed:
            self.text += f", {self.failed} failed"
        if stage:
            self.text += f" ({stage})"

    def _count(self, done: int, total: int) -> None:
        # a new stage (another total, or the count going back) starts its own rate
        if self._first is None or total != self.total or done < (self.done or 0):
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
    """Mixin: the operator needs an imported, readable take, and its step must not be running
    already (greyed out with the reason)."""

    @classmethod
    def poll(cls, context):
        reason = take_unavailable(context) or step_running(context, getattr(cls, "job_step", ""))
        if reason:
            cls.poll_message_set(reason)
        return reason is None


# the jobs now running, by (scene, step) (the step: its state's scene property, e.g.
# "chutescope_reconstruction"), so that the panel's Cancel button reaches its own scene's job
RUNNING_JOBS: dict[tuple[int, str], object] = {}
LAST_JOBS: dict[str, object] = {}    # the latest job of each step, running or not (for its figures)
TICK_S = 0.05   # the modal timer: frequent enough to see the UI's own stalls (goal < 100 ms)


def job_key(scene, step: str) -> tuple[int, str]:
    return scene.as_pointer(), step


def step_running(context, step: str) -> str | None:
    """Why the step cannot start now (its job is running in this scene), or None."""
    job = RUNNING_JOBS.get(job_key(context.scene, step)) if step else None
    if job is not None and not job.finished:
        return "This step is running: wait for it, or cancel it first"
    return None


def stop_all_jobs() -> None:
    """Kill every running job (the add-on is unregistered, or another file is loaded)."""
    for job in list(RUNNING_JOBS.values()):
        job.terminate()
    RUNNING_JOBS.clear()


class ModalJobOperator:
    """Mixin running a Job: start_job() from execute(); the subclass gives job_step (its
    state's scene property; the state has status, message and progress strings), job_label
    for the status bar, and finish_job(context, job), called once the job has ended (with its
    result or error); it may give on_tick(context), called on every timer tick while the job
    runs, to show the results so far. The longest gap between ticks is kept in
    scene.chutescope: what the user felt as a frozen UI."""

    job_label = "working"
    job_step = ""

    _job = None
    _timer = None
    _tracker = None
    _last_tick = None
    _key = None

    def job_state(self, context):
        return getattr(context.scene, self.job_step)

    def finish_job(self, context, job):
        raise NotImplementedError

    def on_tick(self, context) -> bool:
        """Called on each tick while the job runs; True when it changed what the viewport shows."""
        return False

    def progress_text(self) -> str:
        text = self._tracker.text if self._tracker is not None else ""
        return text or f"{self._job.done_units} steps done"

    def start_job(self, context, job):
        reason = step_running(context, self.job_step)
        if reason:  # two jobs of one step would write the same files; the running one keeps its state
            self.report({"ERROR"}, reason)
            return {"CANCELLED"}
        if bpy.app.background:
            return self.finish_job(context, job.run_blocking())
        try:
            self._job = job.start()
        except Exception as exc:  # no process could start (resources): say so, nothing runs
            return fail(self, self.job_state(context), error_text(exc), f"{self.job_label} could not start: ")
        self._key = job_key(context.scene, self.job_step)
        RUNNING_JOBS[self._key] = LAST_JOBS[self.job_step] = job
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
        except Exception as exc:  # a bug here must not leave the step "running", or its job unwatched
            self._job.terminate()
            self._end(context)
            return fail(self, self.job_state(context), error_text(exc), f"{self.job_label} stopped: ")
        finally:
            if event.type == "TIMER":
                general = context.scene.chutescope
                general.job_max_handler_ms = max(general.job_max_handler_ms, 1000.0 * (time.perf_counter() - t0))

    def cancel(self, context):
        """Blender drops the modal handler (another file loaded, the window closed): stop the job."""
        if self._job is not None:
            self._job.terminate()
        self._end(context)

    def _end(self, context) -> None:
        if self._timer is None:
            return
        context.window_manager.event_timer_remove(self._timer)
        self._timer = None
        RUNNING_JOBS.pop(self._key, None)
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def _modal(self, context, event):
        state = self.job_state(context)
        if event.type == "ESC" and event.value == "PRESS":
            self._job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        self._record_tick(context)
        self._job.poll()
        progress = self.progress_text() + (" — cancelling" if self._job.cancelling else "")
        new_text = progress != state.progress
        if new_text:
            state.progress = progress
            context.workspace.status_text_set(f"ChuteScope: {self.job_label} — {progress} (Esc to cancel)")
        changed = self._live_update(context) if not self._job.finished else False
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

    def _live_update(self, context) -> bool:
        """on_tick, which shows results early: a failure there turns it off, never the job."""
        try:
            return self.on_tick(context)
        except Exception as exc:
            self.report({"WARNING"}, f"the results so far cannot be shown ({error_text(exc)}); "
                                     "they will be when the job ends")
            self.on_tick = lambda context: False
            return False


class CoreJobOperator(ModalJobOperator):
    """Mixin: an operator that runs one job of the catalogue (core.jobs) on the scene's take. The
    subclass names the job (job_name) and its state (job_step), builds the job's config from
    its panel (job_config(context, take)) and shows the result (show_result(context, take,
    result) -> result set); before_start(context, take) may prepare a live display. Every error,
    in execute and when the job ends, goes through run_step."""

    job_name = ""
    job_what = None          # what "is not available" names when the core lacks a part (default: the label)
    job_cancelled = "Cancelled"

    def job_config(self, context, take):
        return {}

    def before_start(self, context, take) -> None:
        pass

    def show_result(self, context, take, result) -> set:
        raise NotImplementedError

    def execute(self, context):
        return run_step(self, self.job_state(context), self.bl_label, self._start, context, what=self.job_what)

    def _start(self, context) -> set:
        from ..core.jobs import run_job_at
        from .jobs import Job

        reason = step_running(context, self.job_step)
        if reason:  # the running job keeps its state and status line
            self.report({"ERROR"}, reason)
            return {"CANCELLED"}
        take = scene_take(context.scene)
        config = self.job_config(context, take)
        self._tracker = JobProgress()
        self.before_start(context, take)
        state = self.job_state(context)
        state.status, state.message, state.progress = "running", "", ""
        return self.start_job(context, Job(run_job_at, self.job_name, str(take.file), config,
                                           on_progress=self._tracker))

    def finish_job(self, context, job):
        state = self.job_state(context)
        state.progress = ""
        failed = job_failed(self, state, job, self.bl_label, self.job_cancelled)
        if failed is not None:
            return failed
        return run_step(self, state, self.bl_label, lambda: self.show_result(context, scene_take(context.scene),
                                                                              job.result))
