"""A job survives its worker: claims, heartbeats, fencing and the sweep.

The services are called directly; the sweep's messages are read back from
the embedded broker's queues.
"""

from __future__ import annotations

import threading
from datetime import timedelta

import pytest
from django.utils import timezone

from annotation.models import Job, Video
from annotation.services import jobs as job_services
from tests.annotation.factories import make_study

SLOW_KIND = "test_wait"


@pytest.fixture
def fast_recovery(settings):
    settings.ALIGNDIFF_JOB_HEARTBEAT_S = 0.1
    settings.ALIGNDIFF_JOB_STALE_AFTER_S = 0.6
    return settings


@pytest.fixture
def runner():
    """A runner for a test-only job kind: reports, and does what the test says
    between two reports."""
    calls = []
    between = {"action": lambda job: None}

    def run(job, report):
        calls.append(job.attempts)
        report(0, 2, "first half")
        between["action"](job)
        report(1, 2, "second half", force=True)
        return {"ran": True}

    job_services.RUNNERS[SLOW_KIND] = run
    yield calls, between
    del job_services.RUNNERS[SLOW_KIND]


def _job(**fields) -> Job:
    return Job.objects.create(kind=SLOW_KIND, config={}, **fields)


def _messages(queue: str) -> list[tuple[str, list]]:
    """Take every message off a broker queue: (task name, args)."""
    from celery import current_app

    taken = []
    with current_app.connection_for_read() as conn:
        channel = conn.default_channel
        while (message := channel.basic_get(queue=queue, no_ack=True)) is not None:
            args, _, _ = message.decode()
            taken.append((message.headers["task"], args))
    return taken


@pytest.fixture
def empty_queues():
    for queue in ("train", "render", "default"):
        _messages(queue)


@pytest.mark.django_db(transaction=True)
def test_a_running_job_with_a_live_heartbeat_is_not_run_twice(fast_recovery, runner):
    calls, _ = runner
    job = _job(status=Job.Status.RUNNING, attempts=1, heartbeat_at=timezone.now())
    stop = threading.Event()

    def other_worker():  # still alive: it keeps stamping the heartbeat
        from django.db import connection

        while not stop.wait(0.1):
            Job.objects.filter(pk=job.pk).update(heartbeat_at=timezone.now())
        connection.close()

    beating = threading.Thread(target=other_worker)
    beating.start()
    try:
        result = job_services.job_run(job=job)  # a second delivery
    finally:
        stop.set()
        beating.join()
    assert calls == []  # it watched for the stale limit, then left it
    assert result.status == Job.Status.RUNNING and result.attempts == 1


def test_a_running_job_whose_heartbeat_stopped_is_claimed_and_finished(
    db, fast_recovery, runner
):
    calls, _ = runner
    job = _job(
        status=Job.Status.RUNNING,
        attempts=1,
        heartbeat_at=timezone.now() - timedelta(seconds=5),
    )
    result = job_services.job_run(job=job)
    assert calls == [2]
    assert result.status == Job.Status.DONE and result.attempts == 2
    assert "attempt 2: resuming" in result.log


@pytest.mark.django_db(transaction=True)
def test_a_run_whose_job_was_taken_over_stops_and_finishes_nothing(
    fast_recovery, runner
):
    calls, between = runner
    job = _job()

    def taken_over(job):
        # Another delivery claimed the job (this run looked dead to it).
        Job.objects.filter(pk=job.pk).update(attempts=job.attempts + 1)

    between["action"] = taken_over
    result = job_services.job_run(job=job)
    assert calls == [1]
    assert result.status == Job.Status.RUNNING  # left to the run that took it
    assert result.attempts == 2 and result.metrics == {}


@pytest.mark.django_db(transaction=True)
def test_the_heartbeat_thread_keeps_a_quiet_job_alive(fast_recovery, runner):
    calls, between = runner
    job = _job()
    seen = []

    def quiet(job):  # a long step without a report
        deadline = timezone.now() + timedelta(seconds=1.5)
        while timezone.now() < deadline:
            seen.append(Job.objects.get(pk=job.pk).heartbeat_at)
            threading.Event().wait(0.1)
        assert not job_services.job_is_stale(job=Job.objects.get(pk=job.pk))

    between["action"] = quiet
    result = job_services.job_run(job=job)
    assert result.status == Job.Status.DONE, result.error
    # Stamped again and again while the runner was silent for longer than
    # the stale limit.
    assert len(set(seen)) >= 5


def test_the_sweep_queues_stale_and_lost_work_again_once(
    db, fast_recovery, empty_queues
):
    old = timezone.now() - timedelta(seconds=30)
    stale = _job(status=Job.Status.RUNNING, attempts=1, heartbeat_at=old)
    alive = _job(status=Job.Status.RUNNING, attempts=1, heartbeat_at=timezone.now())
    lost = _job()
    Job.objects.filter(pk=lost.pk).update(created_at=old)
    fresh = _job()
    done = _job(status=Job.Status.DONE)
    Job.objects.filter(pk=done.pk).update(created_at=old)
    study = make_study(n_pairs=1, gold_rate=0)
    video = study.pairs.get().video
    Video.objects.filter(pk=video.pk).update(status=Video.Status.QUEUED, created_at=old)

    queued = job_services.lost_work_requeue()

    assert sorted(queued["jobs"]) == sorted([stale.pk, lost.pk])
    assert queued["videos"] == [video.pk]
    stale.refresh_from_db()
    assert stale.status == Job.Status.QUEUED
    assert "its worker stopped reporting" in stale.log
    assert sorted(_messages("train")) == sorted(
        [
            ("annotation.tasks.run_job", [stale.pk]),
            ("annotation.tasks.run_job", [lost.pk]),
        ]
    )
    assert _messages("render") == [("annotation.tasks.render_video", [video.pk])]
    alive.refresh_from_db()
    fresh.refresh_from_db()
    assert alive.status == Job.Status.RUNNING and fresh.status == Job.Status.QUEUED

    # Queued again a moment ago: the next sweep leaves them be.
    assert job_services.lost_work_requeue()["jobs"] == []


def test_the_sweep_waits_while_the_train_queue_holds_messages(
    db, fast_recovery, empty_queues
):
    from annotation import tasks

    lost = _job()
    Job.objects.filter(pk=lost.pk).update(
        created_at=timezone.now() - timedelta(seconds=30)
    )
    tasks.run_job.delay(lost.pk)  # its message is there after all
    assert job_services.lost_work_requeue()["jobs"] == []
    assert len(_messages("train")) == 1
