"""The processes of the production layout, started on one machine.

PostgreSQL and Redis from Debian's packages (installed when missing), gunicorn
for the web app, Celery workers per queue and Celery beat. `make serve`
(config/serve.py), the tests that need real servers (tests/servers.py) and the
fault benchmark (benchmarks/faults.py) all start them through these classes.

Both servers listen on loopback only and require a password (a fresh random
one unless given); their folders are their owner's only, and no secret is put
on a command line, where every user of the machine could read it (`ps`):
passwords travel in files only their owner can read, on stdin or in the
environment.
"""

from __future__ import annotations

import os
import pwd
import secrets
import shlex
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


def write_private(path: Path, text: str, *, owner: str | None = None) -> None:
    """Write ``text`` to ``path``, readable by its owner only (mode 0600; the
    user ``owner`` when given, otherwise this process's), through a temporary
    file renamed over it, so no reader ever sees half of it."""
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w") as handle:
            if owner is not None:
                entry = pwd.getpwnam(owner)
                os.fchown(handle.fileno(), entry.pw_uid, entry.pw_gid)
            handle.write(text)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def _as_postgres(command: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: run its tools as the postgres user."""
    return (
        ["runuser", "-u", "postgres", "--", *command] if os.geteuid() == 0 else command
    )


# Every connection, over TCP or the local socket, logs in with a password.
_PG_HBA = """\
# Written by config/servers.py: no connection is trusted without its password.
# TYPE  DATABASE     USER  ADDRESS        METHOD
local   all          all                  scram-sha-256
host    all          all   127.0.0.1/32   scram-sha-256
host    all          all   ::1/128        scram-sha-256
local   replication  all                  scram-sha-256
host    replication  all   127.0.0.1/32   scram-sha-256
host    replication  all   ::1/128        scram-sha-256
"""


class Postgres:
    """A PostgreSQL cluster in ``directory`` (created on first start) on a
    loopback port. Its superuser ``postgres`` logs in with ``password`` (a
    fresh random one when not given) by scram-sha-256, over TCP and over the
    local socket alike: no connection is trusted.

    ``directory`` belongs to the user the server runs as (the postgres user
    when this process is root, as PostgreSQL refuses to run as root; this
    process's user otherwise), mode 0700, like the data folder in it. As
    root, every folder above it must let the postgres user pass
    (`pass_through`).

    A cluster made before passwords were required (initdb -A trust) keeps its
    data: on its next start the password is set over the owner-only socket
    and pg_hba.conf is rewritten to require it (`_require_password`).

    ``durable=False`` turns fsync off, for throwaway test clusters.
    """

    def __init__(
        self,
        directory: Path,
        port: int,
        *,
        password: str | None = None,
        durable: bool = True,
    ):
        self.directory, self.port, self.durable = Path(directory), port, durable
        self.password = password or secrets.token_urlsafe(24)
        self.data = self.directory / "data"
        self.socket_dir = self.directory / "sock"
        self.log = self.directory / "postgres.log"

    @property
    def url(self) -> str:
        """DATABASE_URL, password included: for environments, never argv."""
        return f"postgres://postgres:{self.password}@127.0.0.1:{self.port}/aligndiff"

    @property
    def server_user(self) -> str | None:
        """The user the server runs as: postgres as root, else None (ours)."""
        return "postgres" if os.geteuid() == 0 else None

    def pass_through(self, folder: Path) -> None:
        """Make ``folder``, a parent of `directory`, its owner's only (mode
        0700) or, when the server runs as the postgres user, its owner's plus
        passing through (no listing, no reading) for the postgres group
        (0710), which the server needs to reach its files."""
        folder.mkdir(parents=True, exist_ok=True)
        if self.server_user is None:
            os.chmod(folder, 0o700)
            return
        self._bindir()  # the postgres user comes with the package
        os.chown(folder, -1, pwd.getpwnam(self.server_user).pw_gid)
        os.chmod(folder, 0o710)

    def _bindir(self) -> Path:
        ensure_debian_package("postgresql", "/usr/lib/postgresql")
        bins = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"))
        if not bins:
            raise RuntimeError("postgresql is installed but no initdb was found")
        return bins[-1].parent

    def _client_env(self) -> dict:
        return {**os.environ, "PGPASSWORD": self.password}

    def _private_folder(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        if self.server_user is not None:
            entry = pwd.getpwnam(self.server_user)
            os.chown(folder, entry.pw_uid, entry.pw_gid)
        os.chmod(folder, 0o700)

    def _check_reachable(self) -> None:
        if self.server_user is None:
            return
        reach = subprocess.run(
            _as_postgres(["test", "-w", str(self.directory)]), check=False
        )
        if reach.returncode != 0:
            raise RuntimeError(
                f"PostgreSQL runs as the {self.server_user} user, which cannot "
                f"reach {self.directory}: every folder above it must let that "
                "user pass (mode o+x, or group postgres with g+x: pass_through)"
            )

    def _pg_ctl(self, *args: str, check: bool = True) -> None:
        subprocess.run(
            _as_postgres([str(self._bindir() / "pg_ctl"), "-D", str(self.data), *args]),
            stdout=subprocess.DEVNULL,
            stderr=None if check else subprocess.DEVNULL,
            check=check,
        )

    def _server_start(self, options: str) -> None:
        self._pg_ctl("-l", str(self.log), "-w", "-o", options, "start")

    def _initdb(self, bindir: Path) -> None:
        # initdb reads the password from a file its user can open: one of
        # that user's, mode 0600, in the owner-only directory, gone after.
        password_file = self.directory / ".initdb-password"
        password_file.unlink(missing_ok=True)
        write_private(password_file, self.password, owner=self.server_user)
        try:
            subprocess.run(
                _as_postgres(
                    [
                        str(bindir / "initdb"),
                        *("-D", str(self.data), "-U", "postgres"),
                        "--auth=scram-sha-256",
                        f"--pwfile={password_file}",
                        *([] if self.durable else ["--no-sync"]),
                    ]
                ),
                check=True,
                stdout=subprocess.DEVNULL,
            )
        finally:
            password_file.unlink(missing_ok=True)

    def _trusts(self) -> bool:
        """Whether pg_hba.conf lets any connection in without a password."""
        for line in (self.data / "pg_hba.conf").read_text().splitlines():
            fields = line.split("#", 1)[0].split()
            if "trust" in fields:
                return True
        return False

    def _require_password(self, bindir: Path) -> None:
        """An existing cluster that trusted its connections keeps its data:
        started on its socket only (in a folder only the server's user can
        enter), its superuser gets the password (sent on stdin, never argv),
        and pg_hba.conf requires it from then on."""
        self._server_start(
            f"-p {self.port} -k {shlex.quote(str(self.socket_dir))} "
            "-c listen_addresses=''",
        )
        try:
            literal = self.password.replace("'", "''")
            subprocess.run(
                _as_postgres(
                    [
                        str(bindir / "psql"),
                        *("-h", str(self.socket_dir), "-p", str(self.port)),
                        *("-U", "postgres", "-d", "postgres"),
                        *("-v", "ON_ERROR_STOP=1", "-q", "-f", "-"),
                    ]
                ),
                input=f"ALTER ROLE postgres PASSWORD '{literal}';\n",
                text=True,
                env=self._client_env(),
                check=True,
                stdout=subprocess.DEVNULL,
            )
        finally:
            self._pg_ctl("-w", "-m", "fast", "stop")
        write_private(self.data / "pg_hba.conf", _PG_HBA, owner=self.server_user)

    def start(self) -> Postgres:
        bindir = self._bindir()
        self._private_folder(self.directory)
        self._private_folder(self.socket_dir)
        self._check_reachable()
        if not (self.data / "PG_VERSION").exists():
            self._initdb(bindir)
        elif self._trusts():
            self._require_password(bindir)
        options = (
            f"-p {self.port} -k {shlex.quote(str(self.socket_dir))} "
            "-c listen_addresses=127.0.0.1"
        )
        if not self.durable:
            options += " -c fsync=off"
        self._server_start(options)
        return self

    def _psql(self, *args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [
                str(self._bindir() / "psql"),
                *("-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres"),
                "-w",  # never prompt: the password comes from PGPASSWORD
                *args,
            ],
            capture_output=True,
            text=True,
            env=self._client_env(),
            check=False,
        )

    def create_database(self) -> None:
        """The database of `url`, unless it exists already."""
        exists = self._psql(
            "-d",
            "postgres",
            "-tAc",
            "SELECT 1 FROM pg_database WHERE datname = 'aligndiff'",
        )
        if exists.returncode != 0:
            raise RuntimeError(
                f"PostgreSQL in {self.directory} refused this password or "
                f"failed ({exists.stderr.strip()}); the password is the one the "
                "cluster was made with: restore it, or remove the data folder "
                f"{self.data} to start a fresh cluster"
            )
        if exists.stdout.strip():
            return
        created = self._psql("-d", "postgres", "-c", "CREATE DATABASE aligndiff")
        if created.returncode != 0:
            raise RuntimeError(
                f"could not create database aligndiff: {created.stderr.strip()}"
            )

    def stop(self) -> None:
        self._pg_ctl("-w", "-m", "fast", "stop", check=False)


def _redis_quoted(value: str) -> str:
    """A value for redis.conf, quoted as its parser reads it."""
    return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


class Redis:
    """A Redis server on a loopback port with its files in ``directory``
    (mode 0700). Clients log in with ``password`` (a fresh random one when
    not given; `url` carries it): the server reads it from its configuration
    file (mode 0600), not from its command line.

    ``durable=True`` keeps every write in an append-only file, so a restarted
    server still holds the queued messages.
    """

    def __init__(
        self,
        directory: Path,
        port: int,
        *,
        password: str | None = None,
        durable: bool = False,
    ):
        self.directory, self.port, self.durable = Path(directory), port, durable
        self.password = password or secrets.token_urlsafe(24)
        self.config_file = self.directory / "redis.conf"
        self.process: Process | None = None

    @property
    def url(self) -> str:
        """CELERY_BROKER_URL, password included: for environments, never argv."""
        return f"redis://:{self.password}@127.0.0.1:{self.port}/0"

    def _config(self) -> str:
        persistence = (
            ["appendonly yes", "appendfsync always"]
            if self.durable
            else ["appendonly no"]
        )
        return "\n".join(
            [
                "# Written by config/servers.py at every start.",
                "bind 127.0.0.1",
                f"port {self.port}",
                "protected-mode yes",
                f"dir {_redis_quoted(str(self.directory))}",
                f"requirepass {_redis_quoted(self.password)}",
                'save ""',
                *persistence,
                "",
            ]
        )

    def start(self) -> Redis:
        binary = ensure_debian_package("redis-server", "/usr/bin/redis-server")
        self.directory.mkdir(parents=True, exist_ok=True)
        os.chmod(self.directory, 0o700)
        write_private(self.config_file, self._config())
        self.process = Process(
            "redis",
            [binary, str(self.config_file)],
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
