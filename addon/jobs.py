"""Long work off Blender's main thread: each operator's job of the catalogue (core/jobs.py) runs in
its own process (core/runtime/job_process.py), polled by a modal operator on a timer; in background
mode (`blender -b`) the same job runs blocking in Blender's process, since timers never fire
there. Job processes still there when Blender closes are killed (their finished frames are kept)."""
import multiprocessing.util

from ..core.runtime.job_process import Cancelled, ProcessJob, terminate_running  # noqa: F401  (Cancelled: the operators')

_started: list = []


class Job(ProcessJob):
    def start(self) -> "Job":
        _started[:] = [job for job in _started if job.alive]
        _started.append(self)
        return super().start()


def _kill_job_processes():
    terminate_running(_started)


# a finalizer with an exit priority runs before multiprocessing's exit handler joins the
# (non-daemonic) job processes, which would wait for each job to end
multiprocessing.util.Finalize(None, _kill_job_processes, exitpriority=10)
