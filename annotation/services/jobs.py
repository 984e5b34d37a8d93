"""Jobs: long work started by admins, run by Celery, watched on a page.

The job row, not the broker, says what is left to do. A process running a
job stamps the row's heartbeat from a thread of its own every few seconds
(``ALIGNDIFF_JOB_HEARTBEAT_S``); a running job whose heartbeat is older than
``ALIGNDIFF_JOB_STALE_AFTER_S`` lost its worker. Then:

* the task is acknowledged late, so Redis hands the message of a killed worker
  to another one after its visibility timeout; that delivery claims the job
  once the heartbeat is stale and the runner resumes from the checkpoint in
  the job's work directory;
* ``lost_work_requeue`` (Celery beat runs it every ``ALIGNDIFF_SWEEP_EVERY_S``)
  queues stale jobs again, and queued jobs or videos whose message is gone
  (a failed enqueue while the broker was away, a broker that lost its data);
* an admin can resume a stale job by hand (``job_resume``).

A delivery claims a job with one conditional UPDATE, so two deliveries never
run it at once, and the claim's attempt number fences the older run: once
another delivery has claimed the job, the old run's heartbeat finds no row to
update and it stops at its next progress report.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from datetime import timedelta

from django.conf import settings
from django.contrib.auth.models import User
from django.db import connection, transaction
from django.db.models import F, Q
from django.db.models.functions import Coalesce
from django.utils import timezone

from ..models import Job, Study, Video
from .data import ServiceError

logger = logging.getLogger(__name__)

# Progress is written at most this often, so a fast loop does not hammer the
# database (the last report of a run is always written).
PROGRESS_EVERY_S = 1.0
_MAX_LOG_CHARS = 200_000


class JobCancelled(Exception):
    """Raised inside a runner when an admin asked to cancel the job."""


class JobTakenOver(Exception):
    """Raised inside a runner whose job another delivery has claimed since
    (this run's heartbeat stopped reaching the database for too long)."""


def _stale_after() -> timedelta:
    return timedelta(seconds=settings.ALIGNDIFF_JOB_STALE_AFTER_S)


def _enqueue(job_id: int) -> None:
    from .. import tasks

    tasks.run_job.delay(job_id)


def job_create(
    *, kind: str, study: Study | None, config: dict, created_by: User | None
) -> Job:
    from .. import tasks

    if kind not in Job.Kind.values:
        raise ServiceError(f"unknown job kind {kind!r}")
    job = Job.objects.create(
        kind=kind, study=study, config=config, created_by=created_by
    )
    # Robust: with the broker away the job is still created (and the request
    # answered); lost_work_requeue queues it once the broker is back.
    transaction.on_commit(lambda: tasks.run_job.delay(job.pk), robust=True)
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
        # Set by job_run's heartbeat when another delivery claimed the job.
        self.taken_over = threading.Event()

    def __call__(
        self,
        done: float,
        total: float,
        text: str = "",
        metrics: dict | None = None,
        *,
        force: bool = False,
    ) -> None:
        if self.taken_over.is_set():
            raise JobTakenOver()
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
        mine = Job.objects.filter(
            pk=self.job.pk, status=Job.Status.RUNNING, attempts=self.job.attempts
        )
        if not mine.update(**fields):
            raise JobTakenOver()
        if mine.filter(cancel_requested=True).exists():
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
    return beat is None or timezone.now() - beat > _stale_after()


def job_resume(*, job: Job) -> Job:
    """Queue a job again whose worker died (it resumes from its checkpoint)."""
    if not (job.status == Job.Status.QUEUED or job_is_stale(job=job)):
        raise ServiceError(
            f"job {job.pk} is {job.status} and not stale; nothing to resume"
        )
    job_log(job=job, line="queued again to resume from the last checkpoint")
    transaction.on_commit(lambda: _enqueue(job.pk))
    return job


def _queue_waiting(queue: str) -> int | None:
    """Messages waiting in a broker queue (not those a worker holds), or None
    when the broker cannot be asked."""
    from celery import current_app
    from kombu.exceptions import ChannelError

    try:
        with current_app.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=2)
            return conn.default_channel.queue_declare(
                queue=queue, passive=True
            ).message_count
    except ChannelError:  # not declared (yet, or since a broker restart): empty
        return 0
    except Exception as exc:
        logger.warning("cannot count queue %s: %s", queue, exc)
        return None


def lost_work_requeue() -> dict:
    """Queue again the work that no message stands for any more.

    * running jobs whose heartbeat is stale: back to queued, queued again;
    * jobs queued longer than the stale limit while the train queue is empty
      (their message was never sent, or the broker lost it);
    * videos queued that long while the render queue is empty.

    A message that did exist after all only costs a delivery that finds its
    job claimed or its video rendered. Returns the ids queued, by kind.
    """
    from .. import tasks

    now = timezone.now()
    cutoff = now - _stale_after()
    stale = Job.objects.filter(
        Q(heartbeat_at__lt=cutoff) | Q(heartbeat_at__isnull=True),
        status=Job.Status.RUNNING,
    )
    # The heartbeat field of a queued job says when it was last queued, so a
    # job waiting behind others is queued again once per stale period at most.
    requeued = []
    for job in stale:
        if (
            Job.objects.filter(pk=job.pk, status=Job.Status.RUNNING)
            .filter(Q(heartbeat_at__lt=cutoff) | Q(heartbeat_at__isnull=True))
            .update(status=Job.Status.QUEUED, heartbeat_at=now)
        ):
            job_log(
                job=job,
                line="its worker stopped reporting; queued again to resume "
                "from the last checkpoint",
            )
            requeued.append(job.pk)
    if _queue_waiting("train") == 0:
        waiting = Job.objects.alias(
            last_queued=Coalesce("heartbeat_at", "created_at")
        ).filter(
            status=Job.Status.QUEUED, cancel_requested=False, last_queued__lt=cutoff
        )
        for pk in waiting.values_list("pk", flat=True):
            if Job.objects.filter(pk=pk, status=Job.Status.QUEUED).update(
                heartbeat_at=now
            ):
                requeued.append(pk)
    for pk in requeued:
        _enqueue(pk)
    videos = []
    if _queue_waiting("render") == 0:
        videos = list(
            Video.objects.filter(
                status=Video.Status.QUEUED, created_at__lt=cutoff
            ).values_list("pk", flat=True)
        )
        for pk in videos:
            tasks.render_video.delay(pk)
    if requeued or videos:
        logger.info("queued again: jobs %s, videos %s", requeued, videos)
    return {"jobs": requeued, "videos": videos}


RUNNERS: dict[str, Callable[[Job, ProgressReporter], dict]] = {}


def runner(kind: str):
    def register(function):
        RUNNERS[kind] = function
        return function

    return register


def _claim(job: Job) -> bool:
    """Take the job for this process: queued, or running with a stale
    heartbeat (its worker died). One conditional UPDATE, so of two deliveries
    at most one wins."""
    now = timezone.now()
    return bool(
        Job.objects.filter(pk=job.pk, cancel_requested=False)
        .filter(
            Q(status=Job.Status.QUEUED)
            | Q(status=Job.Status.RUNNING, heartbeat_at__lt=now - _stale_after())
            | Q(status=Job.Status.RUNNING, heartbeat_at__isnull=True)
        )
        .update(
            status=Job.Status.RUNNING,
            attempts=F("attempts") + 1,
            started_at=now,
            heartbeat_at=now,
        )
    )


def _claim_or_wait(job: Job) -> bool:
    """Claim the job; when another process is running it, watch it for up to
    the stale limit in case that process died (its message came back to us),
    then leave it to that process."""
    deadline = time.monotonic() + _stale_after().total_seconds() + 1
    while True:
        if _claim(job):
            return True
        job.refresh_from_db()
        if job.status != Job.Status.RUNNING or job.cancel_requested:
            return False
        if time.monotonic() > deadline:
            logger.info("job %s is running elsewhere; leaving it there", job.pk)
            return False
        time.sleep(min(1.0, settings.ALIGNDIFF_JOB_HEARTBEAT_S))


def _heartbeat(job: Job, report: ProgressReporter, stop: threading.Event) -> None:
    """Stamp the job's heartbeat until `stop`; tell the runner (through
    `report`) when another delivery has claimed the job."""
    try:
        while not stop.wait(settings.ALIGNDIFF_JOB_HEARTBEAT_S):
            try:
                mine = Job.objects.filter(
                    pk=job.pk, status=Job.Status.RUNNING, attempts=job.attempts
                ).update(heartbeat_at=timezone.now())
            except Exception as exc:  # the database away for a moment
                logger.warning("job %s: heartbeat failed: %s", job.pk, exc)
                continue
            if not mine:
                report.taken_over.set()
                return
    finally:
        connection.close()


def job_run(*, job: Job, reporter: type[ProgressReporter] = ProgressReporter) -> Job:
    """Run (or resume) a job in this process. Called by the Celery task and by
    the command-line entry points (which pass a reporter that draws a bar)."""
    claimed = _claim_or_wait(job)
    job.refresh_from_db()
    if not claimed:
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
    # The row as long as this run holds it (see JobTakenOver).
    mine = Job.objects.filter(pk=job.pk, attempts=job.attempts)
    stop_beating = threading.Event()
    # Inside the caller's transaction (a test's) the row is not committed and
    # another connection could only wait for it: no heartbeat thread then.
    beating = None
    if not transaction.get_connection().in_atomic_block:
        beating = threading.Thread(
            target=_heartbeat,
            args=(job, report, stop_beating),
            name=f"job-{job.pk}-heartbeat",
            daemon=True,
        )
        beating.start()
    try:
        try:
            if run is None:
                raise ServiceError(f"no runner for job kind {job.kind!r}")
            metrics = run(job, report)
        finally:
            stop_beating.set()
            if beating is not None:
                beating.join()
    except JobTakenOver:
        logger.warning("job %s: another delivery took it over; stopping", job.pk)
        job.refresh_from_db()
        return job
    except JobCancelled:
        job_log(job=job, line="cancelled")
        mine.update(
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
        mine.update(status=Job.Status.FAILED, error=message, finished_at=timezone.now())
        logger.exception("job %s failed", job.pk)
    else:
        mine.update(
            status=Job.Status.DONE,
            progress=1.0,
            progress_text="finished",
            metrics=metrics,
            finished_at=timezone.now(),
        )
        job_log(job=job, line="done")
    job.refresh_from_db()
    return job
