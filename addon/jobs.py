"""Long work off Blender's main thread: each operator's core job (core/job_entries.py) runs in
its own process (core/job_process.py), polled by a modal operator on a timer; in background
mode (`blender -b`) the same job runs blocking in Blender's process, since timers never fire
there. Jobs still running when Blender closes are killed (their finished frames are kept)."""
import atexit

from ..core.job_process import Cancelled, ProcessJob, terminate_running  # noqa: F401  (Cancelled: the operators')

_started: list = []


class Job(ProcessJob):
    def start(self) -> "Job":
        _started[:] = [job for job in _started if not job.finished]
        _started.append(self)
        return super().start()


@atexit.register
def _kill_running_jobs():
    # before multiprocessing's own exit handler, which would wait for them
    terminate_running(_started)
