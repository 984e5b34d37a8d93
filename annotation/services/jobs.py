"""Jobs: long work started by admins, run by Celery, watched on a page.

A job runs in a Celery task that is acknowledged late: a worker killed in the
middle leaves the message to be delivered again (Redis restores it after its
visibility timeout), and the runner resumes from the checkpoint in the job's
work directory. On the embedded filesystem broker a killed worker's message
is gone, so a running job whose heartbeat stopped can be resumed by hand
(``job_resume``) or by ``manage.py demo`` at start.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from datetime import timedelta

from django.contrib.auth.models import User
from django.db import transaction
from django.db.models import F
from django.utils import timezone

from ..models import Job, Study
from .data import ServiceError

logger = logging.getLogger(__name__)

# Progress is written at most this often, so a fast loop does not hammer the
# database (the last report of a run is always written).
PROGRESS_EVERY_S = 1.0
STALE_AFTER = timedelta(minutes=3)
_MAX_LOG_CHARS = 200_000


class JobCancelled(Exception):
    """Raised inside a runner when an admin asked to cancel the job."""


def job_create(
    *, kind: str, study: Study | None, config: dict, created_by: User | None
) -> Job:
    from .. import tasks

    if kind not in Job.Kind.values:
        raise ServiceError(f"unknown job kind {kind!r}")
    job = Job.objects.create(
        kind=kind, study=study, config=config, created_by=created_by
    )
    transaction.on_commit(lambda: tasks.run_job.delay(job.pk))
    return job


def job_log(*, job: Job, line: str) -> None:
    stamp = timezone.now().strftime("%H:%M:%S")
    text = f"[{stamp}] {line}\n"
    job.log = (job.log + text)[-_MAX_LOG_CHARS:]
    Job.objects.filter(pk=job.pk).update(log=job.log)
    logger.info("job %s: %s", job.pk, line)


class ProgressReporter:
    """Callable for runners: report(done, total, text, metrics) and cancel check."""

    def __init__(self, job: Job):
        self.job = job
        self._last = 0.0

    def __call__(
        self,
        done: float,
        total: float,
        text: str = "",
        metrics: dict | None = None,
        *,
        force: bool = False,
    ) -> None:
        now = timezone.now().timestamp()
        if not force and now - self._last < PROGRESS_EVERY_S:
            return
        self._last = now
        share = min(max(done / total, 0.0), 1.0) if total else 0.0
        fields = {
            "progress": share,
            "progress_text": text[:200],
            "heartbeat_at": timezone.now(),
        }
        if metrics is not None:
            fields["metrics"] = metrics
        Job.objects.filter(pk=self.job.pk).update(**fields)
        if Job.objects.filter(pk=self.job.pk, cancel_requested=True).exists():
            raise JobCancelled()


def job_cancel(*, job: Job) -> Job:
    if job.finished:
        raise ServiceError(f"job {job.pk} has {job.status} already")
    Job.objects.filter(pk=job.pk).update(cancel_requested=True)
    # A queued job that never started is cancelled at once; a running one
    # stops at its next progress report.
    Job.objects.filter(pk=job.pk, status=Job.Status.QUEUED).update(
        status=Job.Status.CANCELLED, finished_at=timezone.now()
    )
    job.refresh_from_db()
    return job


def job_is_stale(*, job: Job) -> bool:
    if job.status != Job.Status.RUNNING:
        return False
    beat = job.heartbeat_at or job.started_at
    return beat is None or timezone.now() - beat > STALE_AFTER


def job_resume(*, job: Job) -> Job:
    """Queue a job again whose worker died (it resumes from its checkpoint)."""
    from .. import tasks

    if not (job.status == Job.Status.QUEUED or job_is_stale(job=job)):
        raise ServiceError(
            f"job {job.pk} is {job.status} and not stale; nothing to resume"
        )
    job_log(job=job, line="queued again to resume from the last checkpoint")
    transaction.on_commit(lambda: tasks.run_job.delay(job.pk))
    return job


RUNNERS: dict[str, Callable[[Job, ProgressReporter], dict]] = {}


def runner(kind: str):
    def register(function):
        RUNNERS[kind] = function
        return function

    return register


def job_run(*, job: Job, reporter: type[ProgressReporter] = ProgressReporter) -> Job:
    """Run (or resume) a job in this process. Called by the Celery task and by
    the command-line entry points (which pass a reporter that draws a bar)."""
    updated = Job.objects.filter(
        pk=job.pk,
        status__in=[Job.Status.QUEUED, Job.Status.RUNNING],
        cancel_requested=False,
    ).update(
        status=Job.Status.RUNNING,
        attempts=F("attempts") + 1,
        started_at=timezone.now(),
        heartbeat_at=timezone.now(),
    )
    job.refresh_from_db()
    if not updated:
        if job.cancel_requested and not job.finished:
            Job.objects.filter(pk=job.pk).update(
                status=Job.Status.CANCELLED, finished_at=timezone.now()
            )
            job.refresh_from_db()
        return job
    if job.attempts > 1:
        job_log(job=job, line=f"attempt {job.attempts}: resuming")
    run = RUNNERS.get(job.kind)
    report = reporter(job)
    try:
        if run is None:
            raise ServiceError(f"no runner for job kind {job.kind!r}")
        metrics = run(job, report)
    except JobCancelled:
        job_log(job=job, line="cancelled")
        Job.objects.filter(pk=job.pk).update(
            status=Job.Status.CANCELLED,
            progress_text="cancelled",
            finished_at=timezone.now(),
        )
    except Exception as exc:
        message = (
            f"{type(exc).__name__}: {exc}"
            if not isinstance(exc, ServiceError)
            else str(exc)
        )
        job_log(job=job, line=f"failed: {message}")
        Job.objects.filter(pk=job.pk).update(
            status=Job.Status.FAILED, error=message, finished_at=timezone.now()
        )
        logger.exception("job %s failed", job.pk)
    else:
        job.refresh_from_db()
        Job.objects.filter(pk=job.pk).update(
            status=Job.Status.DONE,
            progress=1.0,
            progress_text="finished",
            metrics=metrics,
            finished_at=timezone.now(),
        )
        job_log(job=job, line="done")
    job.refresh_from_db()
    return job
