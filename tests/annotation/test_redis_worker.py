"""A real Redis server and a real Celery worker process render a video."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from django.conf import settings
from django.db import connection

from annotation import services
from annotation.models import Video
from tests.system import ensure_debian_package

pytestmark = [pytest.mark.redis, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_port(port: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


@pytest.fixture
def redis_url(tmp_path):
    binary = ensure_debian_package("redis-server", "/usr/bin/redis-server")
    port = _free_port()
    proc = subprocess.Popen(
        [
            binary,
            "--port",
            str(port),
            "--bind",
            "127.0.0.1",
            "--save",
            "",
            "--appendonly",
            "no",
            "--dir",
            str(tmp_path),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        _wait_for_port(port)
        yield f"redis://127.0.0.1:{port}/0"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.fixture
def celery_on_redis(redis_url, tmp_path):
    """A worker process on Redis, and a Celery client app that talks to it."""
    from celery import Celery

    client = Celery("test-client", broker=redis_url, backend=redis_url)
    env = {
        **os.environ,
        "DJANGO_SETTINGS_MODULE": "config.settings.test",
        "ALIGNDIFF_VAR_DIR": str(settings.VAR_DIR),
        "ALIGNDIFF_SQLITE_PATH": str(connection.settings_dict["NAME"]),
        "CELERY_BROKER_URL": redis_url,
        "CELERY_RESULT_BACKEND": redis_url,
        "MUJOCO_GL": "egl",
    }
    log = tmp_path / "worker.log"
    worker = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "celery",
            "-A",
            "config",
            "worker",
            "-Q",
            "render,default,train",
            "-c",
            "1",
            "-l",
            "info",
            "--without-gossip",
            "--without-mingle",
            "-n",
            f"test-{os.getpid()}@%h",
        ],
        cwd=ROOT,
        env=env,
        stdout=open(log, "wb"),
        stderr=subprocess.STDOUT,
    )
    try:
        yield client
    finally:
        worker.terminate()
        try:
            worker.wait(timeout=20)
        except subprocess.TimeoutExpired:
            worker.kill()
        print(log.read_text()[-3000:])


@pytest.mark.django_db(transaction=True)
def test_a_worker_on_redis_renders_a_pair_video(tiny_dataset, celery_on_redis):
    study = services.study_create(
        name="redis", dataset=tiny_dataset, n_pairs=1, gold_rate=0
    )
    video = study.pairs.get().video
    result = celery_on_redis.send_task(
        "annotation.tasks.render_video", args=[video.pk], queue="render"
    )
    relative = result.get(timeout=180)
    video.refresh_from_db()
    assert video.status == Video.Status.READY
    assert relative == video.file
    file = Path(settings.MEDIA_ROOT) / relative
    assert file.stat().st_size > 1000
    with open(file, "rb") as handle:
        assert handle.read(12)[4:8] == b"ftyp"
