"""A real Redis server and real Celery worker processes."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from django.conf import settings
from django.db import connection

from annotation import services
from annotation.models import Job, ModelArtifact, Video
from tests.servers import redis_server, start_worker, stop_worker

pytestmark = [pytest.mark.redis, pytest.mark.slow]


@pytest.fixture
def redis_url(tmp_path):
    with redis_server(tmp_path) as url:
        yield url


@pytest.fixture
def client_app(redis_url):
    from celery import Celery

    # Not the current app: the project's shared tasks must keep using the
    # project's app (and its embedded broker) in the other tests.
    return Celery(
        "test-client", broker=redis_url, backend=redis_url, set_as_current=False
    )


def _worker(redis_url, tmp_path, name, **env):
    return start_worker(
        broker_url=redis_url,
        var_dir=str(settings.VAR_DIR),
        sqlite_path=str(connection.settings_dict["NAME"]),
        log=tmp_path / f"{name}.log",
        name=name,
        extra_env=env,
    )


@pytest.mark.django_db(transaction=True)
def test_a_worker_on_redis_renders_a_pair_video(
    tiny_dataset, redis_url, client_app, tmp_path
):
    study = services.study_create(
        name="redis", dataset=tiny_dataset, n_pairs=1, gold_rate=0
    )
    video = study.pairs.get().video
    worker = _worker(redis_url, tmp_path, "render")
    try:
        client_app.send_task(
            "annotation.tasks.render_video", args=[video.pk], queue="render"
        )
        # Tasks store no results: the row says how the render went.
        _wait(
            lambda: (
                Video.objects.get(pk=video.pk).status
                in (Video.Status.READY, Video.Status.FAILED)
            ),
            180,
            "the video to render",
        )
    finally:
        stop_worker(worker)
        print((tmp_path / "render.log").read_text()[-3000:])
    video.refresh_from_db()
    assert video.status == Video.Status.READY, video.error
    assert video.render_attempts == 1
    file = Path(settings.MEDIA_ROOT) / video.file
    assert file.stat().st_size > 1000
    with open(file, "rb") as handle:
        assert handle.read(12)[4:8] == b"ftyp"


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.django_db(transaction=True)
def test_a_training_job_survives_its_worker_being_killed(
    tiny_dataset, redis_url, client_app, tmp_path
):
    """Kill -9 the worker mid-training; the redelivered task resumes from the checkpoint."""
    study = services.study_create(
        name="kill", dataset=tiny_dataset, n_pairs=1, gold_rate=0
    )
    job = Job.objects.create(
        kind=Job.Kind.TRAIN_ASM,
        study=study,
        config={
            "source": "synthetic",
            "synthetic_labels": 150,
            "preset": "cpu-demo",
            "steps": 150,
            "seed": 3,
        },
    )
    # A short visibility timeout: Redis hands an unacknowledged task to
    # another worker this many seconds after its worker vanished.
    first = _worker(redis_url, tmp_path, "first", CELERY_VISIBILITY_TIMEOUT="6")
    client_app.conf.broker_transport_options = {"visibility_timeout": 6}
    client_app.send_task("annotation.tasks.run_job", args=[job.pk], queue="train")
    checkpoint = job.work_dir / "asm.pt"
    try:
        _wait(lambda: checkpoint.is_file(), 240, "a first checkpoint")
        stop_worker(first, kill=True)
        job.refresh_from_db()
        assert job.status == Job.Status.RUNNING and job.progress < 1
        second = _worker(redis_url, tmp_path, "second", CELERY_VISIBILITY_TIMEOUT="6")
        try:
            _wait(lambda: Job.objects.get(pk=job.pk).finished, 300, "the job to finish")
        finally:
            stop_worker(second)
    finally:
        stop_worker(first, kill=True)
        for name in ("first", "second"):
            log = tmp_path / f"{name}.log"
            if log.exists():
                print(name, log.read_text()[-2000:])
    job.refresh_from_db()
    assert job.status == Job.Status.DONE, job.error + job.log
    assert job.attempts == 2
    assert "resumed from the checkpoint at step" in job.log
    assert ModelArtifact.objects.filter(kind="asm").count() == 1
