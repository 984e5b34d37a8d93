"""Job kinds for tests that misbehave in a real Celery worker, which imports
this module (``start_worker(include=...)``).

Each run appends its attempt number to ``runs`` in the job's work directory
and writes its process id to ``pid``, so a test sees how often it ran and
whether its process is gone.
"""

from __future__ import annotations

import os
import signal
import time

from annotation.services import jobs

DIES = "test_dies"
HANGS = "test_hangs"


def _record(job) -> None:
    job.work_dir.mkdir(parents=True, exist_ok=True)
    with open(job.work_dir / "runs", "a") as runs:
        runs.write(f"{job.attempts}\n")
    (job.work_dir / "pid").write_text(str(os.getpid()))


@jobs.runner(DIES)
def run_dies(job, report):
    """Kills its own worker process halfway, on every attempt."""
    report(1, 2, "about to die", force=True)
    _record(job)
    os.kill(os.getpid(), signal.SIGKILL)


@jobs.runner(HANGS)
def run_hangs(job, report):
    """Reports once, then never again and never returns (its heartbeat
    thread beats on)."""
    report(0, 1, "hanging", force=True)
    _record(job)
    while True:
        time.sleep(0.1)
