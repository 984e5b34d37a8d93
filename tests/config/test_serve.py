"""`make serve` (config/serve.py) keeps its layout to its owner: passwords on
PostgreSQL and Redis, owner-only folders and files, and no secret on any
process's command line."""

from __future__ import annotations

import http.client
import json
import os
import pwd
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import urllib.parse
from contextlib import contextmanager
from http.cookies import SimpleCookie
from pathlib import Path

import psycopg
import pytest

from config.servers import Postgres, free_port
from tests.servers import (
    command_lines,
    file_mode,
    redis_answers,
    trust_cluster,
    wait_for_line,
)

pytestmark = [pytest.mark.redis, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]
SECRETS = ("secret-key", "admin-password", "postgres-password", "redis-password")


@pytest.fixture
def serve_dir():
    """var/serve/ of a fresh checkout: var/ does not exist yet."""
    # Under /tmp and open like a checkout: as root, PostgreSQL runs as its
    # own user and must pass through every folder above its own (pytest's
    # folders are root's only).
    checkout = Path(tempfile.mkdtemp(prefix="aligndiff-serve-"))
    checkout.chmod(0o755)
    path = checkout / "var" / "serve"
    yield path
    if (path / "postgres" / "data" / "postmaster.pid").exists():
        Postgres(path / "postgres", 0).stop()  # serve did not get to stop it
    shutil.rmtree(checkout, ignore_errors=True)


@contextmanager
def serving(serve_dir: Path):
    """`python -m config.serve`, small, until it serves; yields its
    environment and output file, and stops it."""
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("DJANGO_", "DATABASE_URL", "CELERY_", "ALIGNDIFF_"))
    }
    env.update(
        ALIGNDIFF_SERVE_DIR=str(serve_dir),
        PORT=str(free_port()),
        ALIGNDIFF_PG_PORT=str(free_port()),
        ALIGNDIFF_REDIS_PORT=str(free_port()),
        ALIGNDIFF_WEB_WORKERS="1",
        ALIGNDIFF_RENDER_CONCURRENCY="1",
    )
    log = serve_dir.parent.parent / "serve.out"
    with open(log, "wb") as out:
        process = subprocess.Popen(
            [sys.executable, "-m", "config.serve"],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        wait_for_line(log, r"\[serve\] http://127\.0\.0\.1:\d+/", process, 300)
        yield env, log
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=60)
        finally:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
    assert "[serve] stopped" in log.read_text()


@pytest.fixture
def serve(serve_dir):
    with serving(serve_dir) as started:
        yield started


def _connect(env: dict, **credentials) -> psycopg.Connection:
    return psycopg.connect(
        host=credentials.pop("host", "127.0.0.1"),
        port=int(env["ALIGNDIFF_PG_PORT"]),
        user="postgres",
        dbname="aligndiff",
        **credentials,
    )


def _assert_closed(serve_dir: Path) -> None:
    """Folders their owner's only, files too."""
    if os.geteuid() == 0:
        # PostgreSQL runs as postgres, who may pass through, not list or read.
        assert file_mode(serve_dir) == 0o710
        assert serve_dir.stat().st_gid == pwd.getpwnam("postgres").pw_gid
    else:
        assert file_mode(serve_dir) == 0o700
    for folder in ("postgres", "postgres/data", "postgres/sock", "redis"):
        assert file_mode(serve_dir / folder) == 0o700, folder
    for folder in ("app", "app/staticfiles", "logs"):
        assert file_mode(serve_dir / folder) == 0o700, folder
    for name in (*SECRETS, "redis/redis.conf", "logs/web.log", "logs/train.log"):
        assert file_mode(serve_dir / name) == 0o600, name


def _log_in(port: int, password: str) -> http.client.HTTPResponse:
    """The login form, posted as a browser does (without following the
    redirect)."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    connection.request("GET", "/accounts/login/")
    page = connection.getresponse()
    body = page.read().decode()
    csrf = SimpleCookie(page.headers["Set-Cookie"])["csrftoken"].value
    token = re.search(r'name="csrfmiddlewaretoken" value="([^"]+)"', body).group(1)
    form = {"username": "admin", "password": password, "csrfmiddlewaretoken": token}
    connection.request(
        "POST",
        "/accounts/login/",
        body=urllib.parse.urlencode(form),
        headers={
            "Content-Type": "application/x-www-form-urlencoded",
            "Cookie": f"csrftoken={csrf}",
        },
    )
    answer = connection.getresponse()
    answer.read()
    connection.close()
    return answer


def test_serve_needs_passwords_keeps_to_its_owner_and_shows_no_secret(serve, serve_dir):
    env, log = serve
    secrets = {name: (serve_dir / name).read_text().strip() for name in SECRETS}
    assert all(len(secret) >= 32 for secret in secrets.values())

    # No secret on a command line, while every process of the layout runs.
    lines = command_lines()
    redis_port = int(env["ALIGNDIFF_REDIS_PORT"])
    for process in (
        "config.wsgi:application",
        "-A config worker -Q render",
        "-A config worker -Q train",
        "-A config worker -Q default",
        "-A config beat",
        f"redis-server 127.0.0.1:{redis_port}",  # its title replaces argv
        f"-D {serve_dir / 'postgres' / 'data'}",
    ):
        assert [line for line in lines if process in line], process
    logs = [log, *serve_dir.rglob("*.log")]
    assert {"web.log", "render.log", "beat.log", "redis.log", "postgres.log"} <= {
        path.name for path in logs
    }
    for name, secret in secrets.items():
        assert not [line for line in lines if secret in line], name
        for path in logs:
            assert secret not in path.read_text(errors="replace"), (name, path)

    # PostgreSQL: nobody in without the password, over TCP or its socket.
    for host in ("127.0.0.1", str(serve_dir / "postgres" / "sock")):
        with pytest.raises(psycopg.OperationalError, match="no password supplied"):
            _connect(env, host=host)
    with _connect(env, password=secrets["postgres-password"]) as connection:
        assert connection.execute("SELECT count(*) FROM auth_user").fetchone() == (1,)

    # Redis: nothing before AUTH.
    (refused,) = redis_answers(redis_port, b"PING")
    assert refused.startswith(b"-NOAUTH"), refused
    password = secrets["redis-password"].encode()
    assert redis_answers(redis_port, b"AUTH " + password, b"PING") == [b"+OK", b"+PONG"]

    # The layout reaches both with the passwords from its environment.
    port = int(env["PORT"])
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    connection.request("GET", "/healthz")
    health = json.load(connection.getresponse())
    assert health["database"] == {"ok": True, "detail": "postgresql"}
    assert health["broker"] == {"ok": True, "detail": "redis"}
    # The admin login was made with the password in its file.
    assert _log_in(port, "guessed").status == 200
    logged_in = _log_in(port, secrets["admin-password"])
    assert logged_in.status == 302 and logged_in.headers["Location"] == "/"

    _assert_closed(serve_dir)


def test_serve_carries_an_earlier_var_serve_over(serve_dir):
    """A var/serve/ as an earlier version left it: open folders, a PostgreSQL
    cluster that trusted every connection, the secret key and the admin
    password made then."""
    serve_dir.mkdir(parents=True)
    trust_cluster(serve_dir / "postgres", free_port())
    for folder in (serve_dir, serve_dir / "redis", serve_dir / "app"):
        folder.mkdir(exist_ok=True)
        folder.chmod(0o755)
    earlier = {"secret-key": "k" * 60, "admin-password": "earlier-admin-password"}
    for name, secret in earlier.items():
        (serve_dir / name).write_text(secret)
        (serve_dir / name).chmod(0o600)

    with serving(serve_dir) as (env, log):
        password = (serve_dir / "postgres-password").read_text().strip()
        with _connect(env, password=password) as connection:
            assert connection.execute("SELECT word FROM kept").fetchall() == [
                ("still here",)
            ]
        for host in ("127.0.0.1", str(serve_dir / "postgres" / "sock")):
            with pytest.raises(psycopg.OperationalError, match="no password"):
                _connect(env, host=host)
        logged_in = _log_in(int(env["PORT"]), earlier["admin-password"])
        assert logged_in.status == 302 and logged_in.headers["Location"] == "/"
    for name, secret in earlier.items():
        assert (serve_dir / name).read_text() == secret
    hba = (serve_dir / "postgres" / "data" / "pg_hba.conf").read_text()
    assert "trust" not in hba.split()
    _assert_closed(serve_dir)
