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

Every job ends:

* each claim counts an attempt; a job claimed ``ALIGNDIFF_JOB_MAX_ATTEMPTS``
  times that still did not finish had its worker die that often, and the next
  delivery (or the sweep) fails it with that reason instead of running it again;
* a job whose runner made no progress report for ``ALIGNDIFF_JOB_NO_PROGRESS_S``
  (it hangs, while its heartbeat thread beats on) is failed by the sweep,
  which terminates its Celery task;
* a run told to stop (cancelled, failed by the sweep, taken over) whose runner
  does not stop within ``ALIGNDIFF_JOB_STOP_GRACE_S`` has its process killed by
  its own heartbeat thread (in a Celery worker; see ``job_run``), so a cancel
  ends a hung job too;
* the train queue's hard time limit (``ALIGNDIFF_TIME_LIMIT_TRAIN_S``) bounds
  one attempt; its soft limit fails the job with that reason.

Videos follow the same rules (annotation/services/videos.py): a render claims
its video with one conditional UPDATE and counts an attempt, and the sweep
sends a video whose render lost its worker back to the queue, or fails it.
"""

from __future__ import annotations

import logging
import os
import signal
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
from .errors import ServiceError
from .videos import time_limit_reason, video_requeue_lost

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
            "progress_at": timezone.now(),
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


def _stale(now) -> Q:
    """Running, with a heartbeat older than the stale limit: its worker died."""
    cutoff = now - _stale_after()
    return Q(status=Job.Status.RUNNING) & (
        Q(heartbeat_at__lt=cutoff) | Q(heartbeat_at__isnull=True)
    )


def _last_seen_at(job: Job) -> str:
    text = f": {job.progress_text}" if job.progress_text else ""
    return f"last at {job.progress:.0%}{text}"


def _used_up(job: Job) -> str:
    """Why a job whose worker died on each allowed attempt ends ("" if it
    has attempts left)."""
    if job.attempts < settings.ALIGNDIFF_JOB_MAX_ATTEMPTS:
        return ""
    return f"its worker died {job.attempts} times ({_last_seen_at(job)})"


def _job_end(job: Job, *, status: str, reason: str, still: Q) -> bool:
    """End the job's current attempt with `status` if its row still matches
    `still` (one conditional UPDATE, fenced by the attempt number)."""
    fields = {"status": status, "finished_at": timezone.now()}
    if status == Job.Status.FAILED:
        fields["error"] = reason
    else:
        fields["progress_text"] = status
    if not Job.objects.filter(still, pk=job.pk, attempts=job.attempts).update(**fields):
        return False
    job_log(job=Job.objects.get(pk=job.pk), line=f"{status}: {reason}")
    logger.warning("job %s %s: %s", job.pk, status, reason)
    return True


def _fail_if_used_up(job: Job) -> bool:
    """Fail a job whose worker died on each of its allowed attempts (queued
    again by the sweep, or running with a stale heartbeat). True if it did."""
    job = Job.objects.get(pk=job.pk)
    reason = _used_up(job)
    if not reason or job.cancel_requested:
        return False
    return _job_end(
        job,
        status=Job.Status.FAILED,
        reason=reason,
        still=Q(status=Job.Status.QUEUED) | _stale(timezone.now()),
    )


def _task_terminate(job: Job) -> None:
    """Kill the process running the Celery task of the job's current attempt,
    wherever it runs; a redelivery of its message is then dropped."""
    if not job.task_id:
        return
    from celery import current_app

    try:
        current_app.control.revoke(job.task_id, terminate=True, signal="SIGKILL")
    except Exception as exc:  # the broker away: the heartbeat thread still can
        logger.warning("job %s: cannot terminate task %s: %s", job.pk, job.task_id, exc)


def _stale_job_ending(job: Job, now) -> tuple[str, str] | None:
    """(status, reason) for a stale job that must not run again, else None."""
    if job.cancel_requested:
        return Job.Status.CANCELLED, "its worker had stopped"
    limit = settings.ALIGNDIFF_QUEUE_TIME_LIMITS_S["train"]
    if job.started_at and (now - job.started_at).total_seconds() >= limit:
        return Job.Status.FAILED, time_limit_reason(queue="train")
    reason = _used_up(job)
    return (Job.Status.FAILED, reason) if reason else None


def lost_work_requeue() -> dict:
    """Queue again the work that no message stands for any more, and end the
    work that must not run again.

    * running jobs whose heartbeat is stale: back to queued, queued again;
      failed once their worker died on every allowed attempt or ran past the
      train queue's time limit, cancelled when that was asked;
    * running jobs with no progress report for ALIGNDIFF_JOB_NO_PROGRESS_S:
      failed, and their task terminated;
    * jobs queued longer than the stale limit while the train queue is empty
      (their message was never sent, or the broker lost it);
    * videos rendering for longer than the render queue's time limit (their
      worker died): back to queued, or failed once their attempts are used up;
    * videos queued longer than the stale limit while the render queue is
      empty.

    A message that did exist after all only costs a delivery that finds its
    job claimed or its video rendered. Returns the ids queued, and the ids of
    the jobs ended, by kind.
    """
    from .. import tasks

    now = timezone.now()
    cutoff = now - _stale_after()
    # The heartbeat field of a queued job says when it was last queued, so a
    # job waiting behind others is queued again once per stale period at most.
    requeued, ended = [], []
    for job in Job.objects.filter(_stale(now)):
        # Its process is dead, or hangs so hard that its heartbeat thread
        # stopped too; a redelivery of its message is dropped from now on.
        _task_terminate(job)
        ending = _stale_job_ending(job, now)
        if ending is not None:
            status, reason = ending
            if _job_end(job, status=status, reason=reason, still=_stale(now)):
                ended.append(job.pk)
        elif (
            Job.objects.filter(_stale(now), pk=job.pk, attempts=job.attempts)
            .filter(cancel_requested=False)
            .update(status=Job.Status.QUEUED, heartbeat_at=now)
        ):
            job_log(
                job=job,
                line="its worker stopped reporting; queued again to resume "
                "from the last checkpoint",
            )
            requeued.append(job.pk)
    silent_since = now - timedelta(seconds=settings.ALIGNDIFF_JOB_NO_PROGRESS_S)
    silent = Q(status=Job.Status.RUNNING) & (
        Q(progress_at__lt=silent_since)
        | Q(progress_at__isnull=True, started_at__lt=silent_since)
    )
    for job in Job.objects.filter(silent):
        reason = (
            f"it made no progress for over "
            f"{settings.ALIGNDIFF_JOB_NO_PROGRESS_S:g} s ({_last_seen_at(job)}); "
            "its process was terminated"
        )
        if _job_end(job, status=Job.Status.FAILED, reason=reason, still=silent):
            ended.append(job.pk)
            _task_terminate(job)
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
    videos = video_requeue_lost()
    if _queue_waiting("render") == 0:
        videos += list(
            Video.objects.filter(status=Video.Status.QUEUED, created_at__lt=cutoff)
            .exclude(pk__in=videos)
            .values_list("pk", flat=True)
        )
    for pk in videos:
        tasks.render_video.delay(pk)
    if requeued or videos or ended:
        logger.info(
            "queued again: jobs %s, videos %s; ended jobs %s", requeued, videos, ended
        )
    return {"jobs": requeued, "videos": videos, "ended": ended}


RUNNERS: dict[str, Callable[[Job, ProgressReporter], dict]] = {}


def runner(kind: str):
    def register(function):
        RUNNERS[kind] = function
        return function

    return register


def _claim(job: Job, *, task_id: str) -> bool:
    """Take the job for this process: queued, or running with a stale
    heartbeat (its worker died), with attempts left. One conditional UPDATE,
    so of two deliveries at most one wins."""
    now = timezone.now()
    return bool(
        Job.objects.filter(
            Q(status=Job.Status.QUEUED) | _stale(now),
            pk=job.pk,
            cancel_requested=False,
            attempts__lt=settings.ALIGNDIFF_JOB_MAX_ATTEMPTS,
        ).update(
            status=Job.Status.RUNNING,
            attempts=F("attempts") + 1,
            started_at=now,
            heartbeat_at=now,
            progress_at=now,
            task_id=task_id,
        )
    )


def _claim_or_wait(job: Job, *, task_id: str) -> bool:
    """Claim the job; when another process is running it, watch it for up to
    the stale limit in case that process died (its message came back to us),
    then leave it to that process. A job whose worker died on every allowed
    attempt is failed instead."""
    deadline = time.monotonic() + _stale_after().total_seconds() + 1
    while True:
        if _claim(job, task_id=task_id):
            return True
        if _fail_if_used_up(job):
            return False
        job.refresh_from_db()
        if job.status != Job.Status.RUNNING or job.cancel_requested:
            return False
        if time.monotonic() > deadline:
            logger.info("job %s is running elsewhere; leaving it there", job.pk)
            return False
        time.sleep(min(1.0, settings.ALIGNDIFF_JOB_HEARTBEAT_S))


def kill_this_process() -> None:
    """What the Celery task gives job_run to end a run that does not stop: its
    worker's main process sees the pool process die and delivers the message
    again, and that delivery finds the job ended (or running elsewhere)."""
    os.kill(os.getpid(), signal.SIGKILL)


def _stop_unresponsive_run(
    job: Job, *, cancelled: bool, terminate: Callable[[], None] | None
) -> None:
    grace = settings.ALIGNDIFF_JOB_STOP_GRACE_S
    if cancelled:
        _job_end(
            job,
            status=Job.Status.CANCELLED,
            reason=f"its runner did not stop within {grace:g} s of the cancel"
            + ("; its process was terminated" if terminate else ""),
            still=Q(status=Job.Status.RUNNING),
        )
    if terminate is None:
        logger.error(
            "job %s: told to stop %s s ago, its runner has not; stop this "
            "process by hand",
            job.pk,
            grace,
        )
        return
    logger.error(
        "job %s: told to stop %s s ago, its runner has not; terminating process %s",
        job.pk,
        grace,
        os.getpid(),
    )
    terminate()


def _heartbeat(
    job: Job,
    report: ProgressReporter,
    stop: threading.Event,
    terminate: Callable[[], None] | None,
) -> None:
    """Stamp the job's heartbeat until `stop`. When the run was told to stop
    (another delivery claimed the job, the sweep ended it, an admin cancelled
    it), tell the runner (through `report`, or its next progress report) and
    give it ALIGNDIFF_JOB_STOP_GRACE_S to stop; then end the attempt and
    `terminate` (the runner hangs)."""
    told_at = None
    try:
        while not stop.wait(settings.ALIGNDIFF_JOB_HEARTBEAT_S):
            try:
                mine = Job.objects.filter(
                    pk=job.pk, status=Job.Status.RUNNING, attempts=job.attempts
                )
                beating = mine.update(heartbeat_at=timezone.now())
                cancelled = (
                    bool(beating) and mine.filter(cancel_requested=True).exists()
                )
            except Exception as exc:  # the database away for a moment
                logger.warning("job %s: heartbeat failed: %s", job.pk, exc)
                continue
            if not beating:
                report.taken_over.set()
            elif not cancelled:
                continue
            told_at = told_at or time.monotonic()
            waited = time.monotonic() - told_at
            # `stop` set meanwhile: the runner did stop after all.
            if waited >= settings.ALIGNDIFF_JOB_STOP_GRACE_S and not stop.is_set():
                _stop_unresponsive_run(job, cancelled=cancelled, terminate=terminate)
                return
    finally:
        connection.close()


def job_run(
    *,
    job: Job,
    reporter: type[ProgressReporter] = ProgressReporter,
    task_id: str = "",
    terminate: Callable[[], None] | None = None,
) -> Job:
    """Run (or resume) a job in this process. Called by the Celery task (with
    its task id, and ``kill_this_process`` to end a run that hangs after it
    was told to stop) and by the command-line entry points (which pass a
    reporter that draws a bar)."""
    from celery.exceptions import SoftTimeLimitExceeded

    claimed = _claim_or_wait(job, task_id=task_id)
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
            args=(job, report, stop_beating, terminate),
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
        if isinstance(exc, SoftTimeLimitExceeded):
            message = time_limit_reason(queue="train")
        elif isinstance(exc, ServiceError):
            message = str(exc)
        else:
            message = f"{type(exc).__name__}: {exc}"
        job_log(job=job, line=f"failed: {message}")
        # Only while this attempt holds the job: the sweep may have ended it.
        mine.filter(status=Job.Status.RUNNING).update(
            status=Job.Status.FAILED, error=message, finished_at=timezone.now()
        )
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


def job_run_with_bar(*, job: Job, desc: str | None = None) -> Job:
    """`job_run` here, drawing its progress as a tqdm bar (the commands'
    entry point); the job's page shows the same progress meanwhile."""
    from tqdm import tqdm

    bar = tqdm(total=1000, unit="‰", desc=desc or f"{job.kind} job {job.pk}")

    class BarReporter(ProgressReporter):
        def __call__(self, done, total, text="", metrics=None, *, force=False):
            if total:
                bar.n = int(1000 * min(done / total, 1))
                bar.set_postfix_str(text[-80:], refresh=True)
            super().__call__(done, total, text, metrics, force=force)

    try:
        return job_run(job=job, reporter=BarReporter)
    finally:
        bar.close()
