"""Every job and video ends: attempts are capped, a hung job is failed and its
process terminated, a cancel ends a hung job, each queue has a time limit, a
video is rendered by one delivery only and comes back from a dead render.

The worker tests start a real Celery worker on the embedded broker; it imports
tests/annotation/worker_runners.py, whose job kinds kill their own worker or
hang.
"""

from __future__ import annotations

import time
from datetime import timedelta

import pytest
from django.conf import settings as django_settings
from django.db import connection
from django.urls import reverse
from django.utils import timezone

from annotation import tasks
from annotation.models import Job, Video
from annotation.services import jobs as job_services
from annotation.services import videos as video_services
from tests.annotation.factories import make_study
from tests.annotation.worker_runners import DIES, HANGS
from tests.servers import start_worker, stop_worker

# The worker's limits: a killed run is claimed again within a second or two,
# a run told to stop gets a second.
FAST_WORKER = {
    "ALIGNDIFF_JOB_HEARTBEAT_S": "0.2",
    "ALIGNDIFF_JOB_STALE_AFTER_S": "1.5",
    "ALIGNDIFF_JOB_STOP_GRACE_S": "1",
}


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}")


def _drain_queues() -> None:
    """Take every message off the embedded broker's queues (earlier tests')."""
    from celery import current_app

    with current_app.connection_for_read() as conn:
        for queue in ("train", "render", "default"):
            while conn.default_channel.basic_get(queue=queue, no_ack=True):
                pass


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.fixture
def worker(tmp_path):
    """Starts a worker (with FAST_WORKER and `env`) on the embedded broker,
    whose queues are emptied of earlier tests' messages first."""
    procs = []
    log = tmp_path / "worker.log"
    _drain_queues()

    def start(**env):
        proc = start_worker(
            broker_url="filesystem://",
            var_dir=str(django_settings.VAR_DIR),
            sqlite_path=str(connection.settings_dict["NAME"]),
            log=log,
            name="jobs-end",
            extra_env={**FAST_WORKER, **env},
            include="tests.annotation.worker_runners",
        )
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        stop_worker(proc, kill=True)
    if log.exists():
        print(log.read_text(errors="replace")[-4000:])


def _runs(job: Job) -> list[int]:
    runs = job.work_dir / "runs"
    return [int(line) for line in runs.read_text().split()] if runs.exists() else []


def _started_pid(job: Job) -> int:
    pid = job.work_dir / "pid"
    _wait(pid.is_file, 120, f"job {job.pk} to start")
    return int(pid.read_text())


# --- a real worker -----------------------------------------------------------


@pytest.mark.slow
@pytest.mark.django_db(transaction=True)
def test_a_job_that_kills_its_worker_ends_failed_instead_of_looping(
    worker, admin_client
):
    job = Job.objects.create(kind=DIES, config={})
    tasks.run_job.delay(job.pk)
    worker()
    # Today's limit is 3 attempts; a fourth run would be the loop.
    _wait(
        lambda: (j := Job.objects.get(pk=job.pk)).finished or j.attempts > 3,
        120,
        "the job to end",
    )
    job.refresh_from_db()
    assert job.status == Job.Status.FAILED, job.log
    assert job.attempts == 3 and _runs(job) == [1, 2, 3]
    reason = "its worker died 3 times (last at 50%: about to die)"
    assert job.error == reason
    assert reason in admin_client.get(job.get_absolute_url()).content.decode()


@pytest.mark.slow
@pytest.mark.django_db(transaction=True)
def test_a_job_whose_worker_is_killed_again_and_again_ends_failed(worker, settings):
    """kill -9 of the whole worker (a machine dies): the embedded broker loses
    the message, the sweep queues the job again, until its attempts are used
    up."""
    settings.ALIGNDIFF_JOB_STALE_AFTER_S = float(
        FAST_WORKER["ALIGNDIFF_JOB_STALE_AFTER_S"]
    )
    job = Job.objects.create(kind=HANGS, config={})
    tasks.run_job.delay(job.pk)
    for attempt in (1, 2, 3):
        proc = worker()
        _wait(lambda n=attempt: len(_runs(job)) == n, 120, f"run {attempt}")
        stop_worker(proc, kill=True)
        swept = _wait(
            lambda: (s := job_services.lost_work_requeue())["jobs"] + s["ended"],
            60,
            "the sweep to notice the dead worker",
        )
        assert swept == [job.pk]
        job.refresh_from_db()
        if attempt < 3:
            assert job.status == Job.Status.QUEUED
    assert job.status == Job.Status.FAILED and job.attempts == 3
    assert job.error == "its worker died 3 times (last at 0%: hanging)"
    assert _runs(job) == [1, 2, 3]


@pytest.mark.slow
@pytest.mark.django_db(transaction=True)
def test_a_hung_job_is_failed_by_the_sweep_and_its_process_terminated(worker, settings):
    settings.ALIGNDIFF_JOB_NO_PROGRESS_S = 2
    job = Job.objects.create(kind=HANGS, config={})
    tasks.run_job.delay(job.pk)
    worker()
    pid = _started_pid(job)
    # Its heartbeat thread keeps the job from looking stale meanwhile.
    ended = _wait(
        lambda: job_services.lost_work_requeue()["ended"], 60, "the sweep to end it"
    )
    assert ended == [job.pk]
    job.refresh_from_db()
    assert job.status == Job.Status.FAILED
    assert job.error == (
        "it made no progress for over 2 s (last at 0%: hanging); "
        "its process was terminated"
    )
    _wait(lambda: not _alive(pid), 60, f"the hung process {pid} to end")
    assert _runs(job) == [1]


@pytest.mark.slow
@pytest.mark.django_db(transaction=True)
def test_cancelling_a_hung_job_ends_it_and_its_process(worker, admin_client):
    job = Job.objects.create(kind=HANGS, config={})
    tasks.run_job.delay(job.pk)
    worker()
    pid = _started_pid(job)
    admin_client.post(reverse("job_cancel", args=[job.pk]))
    _wait(lambda: Job.objects.get(pk=job.pk).finished, 60, "the cancel to end it")
    job.refresh_from_db()
    assert job.status == Job.Status.CANCELLED
    assert "its runner did not stop within 1 s of the cancel" in job.log
    _wait(lambda: not _alive(pid), 60, f"the hung process {pid} to end")
    assert _runs(job) == [1]


@pytest.mark.slow
@pytest.mark.django_db(transaction=True)
def test_a_job_past_the_train_queues_time_limit_ends_failed(worker):
    job = Job.objects.create(kind=HANGS, config={})
    # A task's limits travel with its message (the sender's settings, which
    # are the worker's in production: here both say 4 s).
    tasks.run_job.apply_async(args=[job.pk], time_limit=4, soft_time_limit=3.6)
    worker(ALIGNDIFF_TIME_LIMIT_TRAIN_S="4")
    _started_pid(job)
    _wait(lambda: Job.objects.get(pk=job.pk).finished, 60, "the time limit")
    job.refresh_from_db()
    assert job.status == Job.Status.FAILED
    assert job.error == "it ran past the train queue's time limit of 4 s"


# --- the services ------------------------------------------------------------


@pytest.fixture
def runner():
    calls = []

    def run(job, report):
        calls.append(job.attempts)
        return {}

    job_services.RUNNERS["test_counts"] = run
    yield calls
    del job_services.RUNNERS["test_counts"]


@pytest.mark.django_db(transaction=True)
def test_a_cancelled_run_that_does_not_stop_is_ended_by_its_heartbeat(settings):
    """In-process (the command line): the job ends; the process is left alone."""
    settings.ALIGNDIFF_JOB_HEARTBEAT_S = 0.1
    settings.ALIGNDIFF_JOB_STOP_GRACE_S = 0.3
    seen = []

    def deaf(job, report):
        report(0, 1, "working", force=True)
        job_services.job_cancel(job=job)
        # No progress report (where the cancel would be noticed) for a while.
        _wait(
            lambda: Job.objects.get(pk=job.pk).finished,
            30,
            "the heartbeat thread to end the job",
        )
        seen.append(Job.objects.get(pk=job.pk).status)
        report(1, 1, "done after all", force=True)
        return {}

    job_services.RUNNERS["test_deaf"] = deaf
    try:
        job = job_services.job_run(job=Job.objects.create(kind="test_deaf"))
    finally:
        del job_services.RUNNERS["test_deaf"]
    assert seen == [Job.Status.CANCELLED]
    assert job.status == Job.Status.CANCELLED and job.metrics == {}
    assert "its runner did not stop within 0.3 s of the cancel\n" in job.log


def test_a_delivery_beyond_the_last_attempt_fails_the_job_with_the_reason(db, runner):
    job = Job.objects.create(
        kind="test_counts",
        config={},
        status=Job.Status.QUEUED,  # the sweep queued it again after a death
        attempts=3,
        progress=0.4,
        progress_text="step 4/10",
    )
    job = job_services.job_run(job=job)
    assert runner == []
    assert job.status == Job.Status.FAILED and job.attempts == 3
    assert job.error == "its worker died 3 times (last at 40%: step 4/10)"
    assert job.finished_at is not None


def test_the_attempt_limit_is_a_setting(db, runner, settings):
    settings.ALIGNDIFF_JOB_MAX_ATTEMPTS = 5
    job = Job.objects.create(kind="test_counts", config={}, attempts=3)
    assert job_services.job_run(job=job).status == Job.Status.DONE
    assert runner == [4]


def test_the_sweep_ends_stale_jobs_that_must_not_run_again(db, settings):
    settings.ALIGNDIFF_JOB_STALE_AFTER_S = 10
    settings.ALIGNDIFF_QUEUE_TIME_LIMITS_S = {
        **settings.ALIGNDIFF_QUEUE_TIME_LIMITS_S,
        "train": 30,
    }
    now = timezone.now()
    running = {
        "status": Job.Status.RUNNING,
        "heartbeat_at": now - timedelta(seconds=15),
    }
    recent = now - timedelta(seconds=20)
    used_up = Job.objects.create(
        kind="test_counts", attempts=3, started_at=recent, **running
    )
    cancelled = Job.objects.create(
        kind="test_counts",
        attempts=1,
        cancel_requested=True,
        started_at=recent,
        **running,
    )
    too_long = Job.objects.create(
        kind="test_counts",
        attempts=1,
        started_at=now - timedelta(seconds=60),
        **running,
    )

    swept = job_services.lost_work_requeue()

    assert swept["jobs"] == []
    assert sorted(swept["ended"]) == sorted([used_up.pk, cancelled.pk, too_long.pk])
    for job in (used_up, cancelled, too_long):
        job.refresh_from_db()
    assert used_up.status == Job.Status.FAILED
    assert used_up.error.startswith("its worker died 3 times")
    assert cancelled.status == Job.Status.CANCELLED
    assert too_long.status == Job.Status.FAILED
    assert too_long.error == "it ran past the train queue's time limit of 30 s"


def test_the_sweep_leaves_a_job_that_makes_progress(db, settings):
    settings.ALIGNDIFF_JOB_NO_PROGRESS_S = 30
    now = timezone.now()
    busy = Job.objects.create(
        kind="test_counts",
        status=Job.Status.RUNNING,
        attempts=1,
        started_at=now - timedelta(seconds=300),
        heartbeat_at=now,
        progress_at=now - timedelta(seconds=5),
    )
    assert job_services.lost_work_requeue()["ended"] == []
    busy.refresh_from_db()
    assert busy.status == Job.Status.RUNNING


def test_every_queue_has_a_hard_time_limit_and_no_task_stores_results():
    from celery import current_app

    limits = django_settings.ALIGNDIFF_QUEUE_TIME_LIMITS_S
    routes = django_settings.CELERY_TASK_ROUTES
    project_tasks = [n for n in current_app.tasks if n.startswith("annotation.")]
    assert "annotation.tasks.run_job" in project_tasks
    for name in project_tasks:
        task = current_app.tasks[name]
        queue = routes.get(name, {}).get("queue", "default")
        # A task without limits of its own has the worker's (the default's).
        hard = task.time_limit or current_app.conf.task_time_limit
        soft = task.soft_time_limit or current_app.conf.task_soft_time_limit
        assert hard == limits[queue], name
        assert 0 < soft < hard, name
        assert task.ignore_result, name
    assert set(limits) == {"render", "train", "default"}


# --- videos ------------------------------------------------------------------


def _video(**fields) -> Video:
    video = make_study(n_pairs=1, gold_rate=0).pairs.get().video
    Video.objects.filter(pk=video.pk).update(file="", **fields)
    video.refresh_from_db()
    return video


def test_a_video_another_worker_renders_is_not_rendered_again(db):
    video = _video(
        status=Video.Status.RENDERING, claimed_at=timezone.now(), render_attempts=1
    )
    # A second delivery (the sweep's, or a redelivered message).
    result = video_services.video_render(video=video)
    assert result.status == Video.Status.RENDERING and result.file == ""
    assert result.render_attempts == 1 and result.error == ""


def test_the_sweep_sends_a_video_whose_render_died_back_or_fails_it(
    db, settings, empty_render_queue
):
    limit = settings.ALIGNDIFF_QUEUE_TIME_LIMITS_S["render"]
    dead = timezone.now() - timedelta(seconds=limit + 1)
    alive = timezone.now()
    lost = _video(status=Video.Status.RENDERING, claimed_at=dead, render_attempts=1)
    used_up = _video(status=Video.Status.RENDERING, claimed_at=dead, render_attempts=3)
    rendering = _video(
        status=Video.Status.RENDERING, claimed_at=alive, render_attempts=1
    )

    assert job_services.lost_work_requeue()["videos"] == [lost.pk]

    for video in (lost, used_up, rendering):
        video.refresh_from_db()
    assert lost.status == Video.Status.QUEUED and lost.render_attempts == 1
    assert used_up.status == Video.Status.FAILED
    assert used_up.error == "its render worker died 3 times"
    assert rendering.status == Video.Status.RENDERING
    assert empty_render_queue() == [lost.pk]
    # A page that shows the failed video does not queue it again.
    video_services.video_get_or_queue(
        key=used_up.key,
        kind=used_up.kind,
        dataset=used_up.dataset,
        source_hash=used_up.source_hash,
        segments=used_up.segments,
        width=used_up.width,
        height=used_up.height,
    )
    assert empty_render_queue() == []


@pytest.fixture
def empty_render_queue():
    """Empties the render queue; returns a function that takes its video ids."""
    from celery import current_app

    def take() -> list[int]:
        ids = []
        with current_app.connection_for_read() as conn:
            channel = conn.default_channel
            while message := channel.basic_get(queue="render", no_ack=True):
                ids.append(message.decode()[0][0])
        return ids

    take()
    return take


def test_a_video_whose_render_died_is_taken_over_and_rendered(tiny_dataset, settings):
    from annotation import services

    study = services.study_create(
        name="takeover", dataset=tiny_dataset, n_pairs=1, gold_rate=0
    )
    video = study.pairs.get().video
    limit = settings.ALIGNDIFF_QUEUE_TIME_LIMITS_S["render"]
    Video.objects.filter(pk=video.pk).update(
        status=Video.Status.RENDERING,
        claimed_at=timezone.now() - timedelta(seconds=limit + 1),
        render_attempts=1,
    )
    video = services.video_render(video=Video.objects.get(pk=video.pk))
    assert video.status == Video.Status.READY and video.file
    assert Video.objects.get(pk=video.pk).render_attempts == 2


@pytest.mark.django_db
def test_a_dataset_shard_whose_worker_keeps_dying_fails_its_dataset(
    tiny_shards, settings
):
    """Each delivery counts an attempt before it generates; a delivery that
    finds the shard's attempts used up fails the dataset instead of trying
    again (the earlier ones died without finishing)."""
    import shutil

    from annotation import services
    from annotation.models import BehaviourDataset

    settings.ALIGNDIFF_JOB_MAX_ATTEMPTS = 3
    row = services.dataset_create_generated(
        name="dying", env="walker", steps=600, episode_steps=300
    )
    for _ in range(3):  # three deliveries whose worker died mid-shard
        assert services.dataset_shard_claim(dataset=row, index=0)
    assert tasks.generate_dataset_shard(row.pk, 0) == ""  # the fourth: refused
    row.refresh_from_db()
    assert row.status == BehaviourDataset.Status.FAILED
    assert "episode 0" in row.error and "3 times" in row.error
    assert 0 not in services.dataset_shards_done(dataset=row)
    # A finished shard is never counted (its redelivery costs nothing).
    row.shard_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(tiny_shards / "episode_00001.h5", row.shard_dir)
    for _ in range(5):
        assert services.dataset_shard_claim(dataset=row, index=1)
