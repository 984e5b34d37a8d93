"""Real servers for tests: Redis from Debian's packages, Celery workers."""

from __future__ import annotations

import os
import signal
import subprocess
from contextlib import contextmanager
from pathlib import Path

from config.servers import (
    Postgres,
    Redis,
    celery_worker_command,
    free_port,
    wait_for_port,
)

__all__ = [
    "free_port",
    "wait_for_port",
    "redis_server",
    "postgres_server",
    "start_worker",
    "stop_worker",
]

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def redis_server(directory: Path, *, durable: bool = False):
    """A Redis server on a free loopback port; yields its URL."""
    server = Redis(directory, free_port(), durable=durable).start()
    try:
        yield server.url
    finally:
        server.stop()


def start_worker(
    *,
    broker_url: str,
    var_dir: str,
    sqlite_path: str,
    log: Path,
    name: str,
    extra_env: dict | None = None,
    include: str = "",
) -> subprocess.Popen:
    """A Celery worker process (its own process group, so it can be killed
    whole); `include` names a module it imports too (test-only job kinds)."""
    env = {
        **os.environ,
        "DJANGO_SETTINGS_MODULE": "config.settings.test",
        "ALIGNDIFF_VAR_DIR": var_dir,
        "ALIGNDIFF_SQLITE_PATH": sqlite_path,
        "CELERY_BROKER_URL": broker_url,
        "MUJOCO_GL": "egl",
        **(extra_env or {}),
    }
    if not broker_url.startswith("filesystem"):
        env["CELERY_RESULT_BACKEND"] = broker_url
    command = celery_worker_command(
        queues="render,default,train", concurrency=1, name=name
    )
    if include:
        command += ["--include", include]
    return subprocess.Popen(
        command,
        cwd=ROOT,
        env=env,
        stdout=open(log, "ab"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def stop_worker(proc: subprocess.Popen, *, kill: bool = False) -> None:
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGKILL if kill else signal.SIGTERM)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


@contextmanager
def postgres_server():
    """A throwaway PostgreSQL cluster on a free loopback port; yields a URL.

    Its files live in a fresh directory under /tmp that the postgres user can
    reach (pytest's own temporary directories are private to root).
    """
    import shutil
    import tempfile

    directory = Path(tempfile.mkdtemp(prefix="aligndiff-pg-"))
    server = Postgres(directory, free_port(), durable=False)
    try:
        server.start()
        yield server.url
    finally:
        server.stop()
        shutil.rmtree(directory, ignore_errors=True)
