"""The processes of the production layout, started on one machine.

PostgreSQL and Redis from Debian's packages (installed when missing), gunicorn
for the web app, Celery workers per queue and Celery beat. `make serve`
(config/serve.py), the tests that need real servers (tests/servers.py) and the
fault benchmark (benchmarks/faults.py) all start them through these classes.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_apt_updated = False


def ensure_debian_package(package: str, binary: str) -> str:
    """Return the path of ``binary``, installing ``package`` with apt if needed
    (as root, or through ``sudo -n`` otherwise)."""
    global _apt_updated
    found = shutil.which(binary) or (binary if os.path.exists(binary) else None)
    if found:
        return found
    sudo = [] if os.geteuid() == 0 else ["sudo", "-n"]
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    if not _apt_updated:
        subprocess.run([*sudo, "apt-get", "update", "-qq"], check=True, env=env)
        _apt_updated = True
    subprocess.run(
        [*sudo, "apt-get", "install", "-y", "-qq", "--no-install-recommends", package],
        check=True,
        env=env,
    )
    found = shutil.which(binary) or (binary if os.path.exists(binary) else None)
    if not found:
        raise RuntimeError(f"installed {package} but {binary} is still missing")
    return found


def web_layout() -> tuple[int, int]:
    """gunicorn's (processes, threads) for this machine: one single-threaded
    process per core, plus one. The threads of one process share its GIL and
    queue behind each other; benchmarks/annotate_load.py, 50 annotators on 2
    cores (SQLite): 2 processes x 4 threads p99 208 ms, 4 x 2 102 ms,
    4 x 1 75 ms, 3 x 1 61 ms."""
    return (os.cpu_count() or 1) + 1, 1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


class Process:
    """A child in a process group of its own, so it is stopped or killed whole
    (a Celery worker with its pool, gunicorn with its workers)."""

    def __init__(
        self, name: str, command: list[str], *, env: dict, log: Path, cwd=REPO
    ):
        self.name, self.command, self.env, self.log = name, command, env, log
        self.cwd = cwd
        self.popen: subprocess.Popen | None = None

    def start(self) -> Process:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "ab") as log:
            self.popen = subprocess.Popen(
                self.command,
                cwd=self.cwd,
                env=self.env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        return self

    @property
    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def stop(self, *, kill: bool = False, timeout: float = 20.0) -> None:
        """SIGTERM (a warm shutdown) or SIGKILL (a crash) to the whole group."""
        if not self.running:
            return
        os.killpg(self.popen.pid, signal.SIGKILL if kill else signal.SIGTERM)
        try:
            self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait(timeout=10)

    def log_tail(self, chars: int = 3000) -> str:
        try:
            return self.log.read_text(errors="replace")[-chars:]
        except OSError:
            return "(no log)"


def _as_postgres(command: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: run its tools as the postgres user."""
    return (
        ["runuser", "-u", "postgres", "--", *command] if os.geteuid() == 0 else command
    )


class Postgres:
    """A PostgreSQL cluster in ``directory`` (created on first start) on a
    loopback port, with trust authentication for local connections only.

    ``durable=False`` turns fsync off, for throwaway test clusters.
    """

    def __init__(self, directory: Path, port: int, *, durable: bool = True):
        self.directory, self.port, self.durable = Path(directory), port, durable
        self.data = self.directory / "data"
        self.socket_dir = self.directory / "sock"
        self.log = self.directory / "postgres.log"

    @property
    def url(self) -> str:
        return f"postgres://postgres@127.0.0.1:{self.port}/aligndiff"

    def _bindir(self) -> Path:
        ensure_debian_package("postgresql", "/usr/lib/postgresql")
        bins = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"))
        if not bins:
            raise RuntimeError("postgresql is installed but no initdb was found")
        return bins[-1].parent

    def start(self) -> Postgres:
        bindir = self._bindir()
        # The postgres user must reach the files (a root-only parent would
        # stop it), so the directory is open; the data folder is its own.
        self.directory.mkdir(parents=True, exist_ok=True)
        os.chmod(self.directory, 0o777)
        self.socket_dir.mkdir(exist_ok=True)
        os.chmod(self.socket_dir, 0o777)
        if not (self.data / "PG_VERSION").exists():
            subprocess.run(
                _as_postgres(
                    [
                        str(bindir / "initdb"),
                        "-D",
                        str(self.data),
                        "-A",
                        "trust",
                        "-U",
                        "postgres",
                        *([] if self.durable else ["--no-sync"]),
                    ]
                ),
                check=True,
                stdout=subprocess.DEVNULL,
            )
        options = f"-p {self.port} -k {self.socket_dir} -c listen_addresses=127.0.0.1"
        if not self.durable:
            options += " -c fsync=off"
        subprocess.run(
            _as_postgres(
                [
                    str(bindir / "pg_ctl"),
                    "-D",
                    str(self.data),
                    "-l",
                    str(self.log),
                    "-w",
                    "-o",
                    options,
                    "start",
                ]
            ),
            check=True,
            stdout=subprocess.DEVNULL,
        )
        return self

    def create_database(self) -> None:
        """The database of `url`, unless it exists already."""
        exists = subprocess.run(
            [
                str(self._bindir() / "psql"),
                *("-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres"),
                *("-tAc", "SELECT 1 FROM pg_database WHERE datname = 'aligndiff'"),
            ],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        if not exists:
            subprocess.run(
                [
                    str(self._bindir() / "createdb"),
                    *("-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres"),
                    "aligndiff",
                ],
                check=True,
            )

    def stop(self) -> None:
        subprocess.run(
            _as_postgres(
                [str(self._bindir() / "pg_ctl"), "-D", str(self.data), "-m", "fast"]
                + ["stop"]
            ),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            check=False,
        )


class Redis:
    """A Redis server on a loopback port with its files in ``directory``.

    ``durable=True`` keeps every write in an append-only file, so a restarted
    server still holds the queued messages.
    """

    def __init__(self, directory: Path, port: int, *, durable: bool = False):
        self.directory, self.port, self.durable = Path(directory), port, durable
        self.process: Process | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> Redis:
        binary = ensure_debian_package("redis-server", "/usr/bin/redis-server")
        self.directory.mkdir(parents=True, exist_ok=True)
        persistence = (
            ["--appendonly", "yes", "--appendfsync", "always", "--save", ""]
            if self.durable
            else ["--appendonly", "no", "--save", ""]
        )
        self.process = Process(
            "redis",
            [
                binary,
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--dir",
                str(self.directory),
                *persistence,
            ],
            env=dict(os.environ),
            log=self.directory / "redis.log",
        ).start()
        wait_for_port(self.port)
        return self

    def stop(self) -> None:
        if self.process is not None:
            self.process.stop()


def gunicorn(
    env: dict,
    *,
    port: int,
    workers: int,
    threads: int,
    log: Path,
    app: str = "config.wsgi:application",
    bind: str = "127.0.0.1",
    keep_alive_s: int = 5,
) -> Process:
    """The web process: gunicorn's threaded workers (not started yet)."""
    return Process(
        "web",
        [
            sys.executable,
            "-m",
            "gunicorn",
            app,
            "--bind",
            f"{bind}:{port}",
            "--worker-class",
            "gthread",
            "--workers",
            str(workers),
            "--threads",
            str(threads),
            "--keep-alive",
            str(keep_alive_s),
            "--timeout",
            "60",
            "--graceful-timeout",
            "10",
            "--log-level",
            "warning",
        ],
        env=env,
        log=log,
    )


def celery_worker_command(*, queues: str, concurrency: int, name: str) -> list[str]:
    """The command line of a Celery worker for ``queues`` (comma-separated)."""
    return [
        sys.executable,
        "-m",
        "celery",
        "-A",
        "config",
        "worker",
        "-Q",
        queues,
        "-c",
        str(concurrency),
        "-l",
        "info",
        "--without-gossip",
        "--without-mingle",
        "-n",
        f"{name}@%h",
    ]


def celery_worker(
    env: dict, *, queues: str, concurrency: int, name: str, log: Path
) -> Process:
    """A Celery worker for ``queues`` (comma-separated), not started yet."""
    return Process(
        name,
        celery_worker_command(queues=queues, concurrency=concurrency, name=name),
        env=env,
        log=log,
    )


def celery_beat(env: dict, *, log: Path) -> Process:
    """Celery beat: sends the periodic sweep (exactly one per deployment)."""
    return Process(
        "beat",
        [sys.executable, "-m", "celery", "-A", "config", "beat", "-l", "info"],
        env=env,
        log=log,
    )


def wait_for_http(url: str, *, process: Process, timeout: float = 60.0) -> None:
    """Until ``url`` answers 200; fails early when ``process`` exits."""
    import urllib.error
    import urllib.request

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not process.running:
            raise RuntimeError(
                f"{process.name} exited before serving; its log:\n{process.log_tail()}"
            )
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.2)
    raise RuntimeError(
        f"{process.name} did not answer {url} within {timeout:.0f} s; "
        f"its log:\n{process.log_tail()}"
    )
