"""Real servers for tests: Redis from Debian's packages, Celery workers, and
what any user of the machine sees of them (command lines, file modes)."""

from __future__ import annotations

import os
import re
import signal
import socket
import stat
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

from config.servers import (
    Postgres,
    Redis,
    _as_postgres,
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
    "command_lines",
    "file_mode",
    "redis_answers",
    "trust_cluster",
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


def command_lines() -> list[str]:
    """Every process's command line, as `ps -eo args` shows them to anyone."""
    lines = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                lines.append((entry / "cmdline").read_bytes().replace(b"\0", b" "))
            except OSError:  # gone meanwhile
                pass
    return [line.decode(errors="replace") for line in lines]


def file_mode(path: Path) -> int:
    """The permission bits of ``path``: 0o700, 0o600..."""
    return stat.S_IMODE(path.stat().st_mode)


def redis_answers(port: int, *commands: bytes) -> list[bytes]:
    """What a Redis server on ``port`` answers to each command, in one
    connection (one line each: PING, AUTH...)."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as client:
        answers = []
        for command in commands:
            client.sendall(command + b"\r\n")
            answers.append(client.recv(1024).strip())
        return answers


def trust_cluster(directory: Path, port: int) -> None:
    """A PostgreSQL cluster in ``directory`` as config.servers made them
    before they required passwords (initdb -A trust, open folders), with a
    database aligndiff holding a table ``kept`` of one row; stopped."""
    old = Postgres(directory, port, durable=False)
    bindir = old._bindir()
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o777)
    subprocess.run(
        _as_postgres(
            [str(bindir / "initdb"), "-D", str(old.data), "-A", "trust"]
            + ["-U", "postgres", "--no-sync"]
        ),
        check=True,
        stdout=subprocess.DEVNULL,
    )
    old.socket_dir.mkdir()
    os.chmod(old.socket_dir, 0o777)
    old._server_start(f"-p {port} -k {old.socket_dir} -c fsync=off")
    try:
        for database, sql in (
            ("postgres", "CREATE DATABASE aligndiff"),
            ("aligndiff", "CREATE TABLE kept (word text)"),
            ("aligndiff", "INSERT INTO kept VALUES ('still here')"),
        ):
            subprocess.run(
                _as_postgres(
                    [str(bindir / "psql"), *("-h", "127.0.0.1", "-p", str(port))]
                    + ["-U", "postgres", "-d", database, "-c", sql]
                ),
                check=True,
                capture_output=True,
            )
    finally:
        old.stop()


def wait_for_line(log: Path, pattern: str, process, timeout: float) -> str:
    """The first match of ``pattern`` in a process's log file, waiting for
    it; fails with the log if the process exits or the time runs out."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = re.search(pattern, log.read_text())
        if found:
            return found.group(0)
        assert process.poll() is None, log.read_text()
        time.sleep(0.5)
    raise AssertionError(f"no {pattern!r} in:\n{log.read_text()}")
