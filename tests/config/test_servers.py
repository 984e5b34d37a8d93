"""config/servers.py: PostgreSQL and Redis let nobody in without their
password, keep their folders to their owner and their secrets off command
lines; a cluster made with trust authentication keeps its data and requires
the password from its next start on."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import psycopg
import pytest

from config.servers import Postgres, Redis, free_port
from tests.servers import command_lines, file_mode, redis_answers, trust_cluster

pytestmark = [pytest.mark.slow]


def assert_on_no_command_line(*secrets: str) -> None:
    lines = command_lines()
    assert any("postgres" in line or "redis" in line for line in lines)
    for secret in secrets:
        assert not [line for line in lines if secret in line]


@pytest.fixture
def pg_directory():
    # Under /tmp: as root, PostgreSQL runs as the postgres user, who must
    # pass through the parent (pytest's temporary folders are root's only).
    path = Path(tempfile.mkdtemp(prefix="aligndiff-pg-"))
    yield path
    if (path / "data" / "postmaster.pid").exists():
        Postgres(path, 0).stop()
    shutil.rmtree(path, ignore_errors=True)


def _refused(**connection) -> str:
    with pytest.raises(psycopg.OperationalError) as refused:
        psycopg.connect(user="postgres", dbname="aligndiff", **connection).close()
    return str(refused.value)


def test_postgres_lets_nobody_in_without_the_password(pg_directory):
    server = Postgres(pg_directory, free_port(), durable=False)
    server.start()
    try:
        server.create_database()
        with psycopg.connect(server.url) as connection:
            assert connection.execute("SELECT 1").fetchone() == (1,)
        # Not over TCP, not over the socket, not with another password.
        assert "no password supplied" in _refused(host="127.0.0.1", port=server.port)
        assert "no password supplied" in _refused(
            host=str(server.socket_dir), port=server.port
        )
        assert "password authentication failed" in _refused(
            host="127.0.0.1", port=server.port, password="guessed"
        )
        hba = (server.data / "pg_hba.conf").read_text()
        methods = {
            line.split()[-1]
            for line in hba.splitlines()
            if line.strip() and not line.startswith("#")
        }
        assert methods == {"scram-sha-256"}
        assert_on_no_command_line(server.password)
    finally:
        server.stop()
    for folder in (server.directory, server.data, server.socket_dir):
        assert file_mode(folder) == 0o700, folder
    if os.geteuid() == 0:
        assert server.directory.stat().st_uid == server.data.stat().st_uid
    # initdb's password file is gone.
    assert sorted(p.name for p in server.directory.iterdir()) == [
        "data",
        "postgres.log",
        "sock",
    ]


def test_a_cluster_made_with_trust_keeps_its_data_and_requires_the_password(
    pg_directory,
):
    port = free_port()
    trust_cluster(pg_directory, port)
    server = Postgres(pg_directory, port, durable=False)
    server.start()
    try:
        server.create_database()
        with psycopg.connect(server.url) as connection:
            assert connection.execute("SELECT word FROM kept").fetchall() == [
                ("still here",)
            ]
        assert "no password supplied" in _refused(host="127.0.0.1", port=server.port)
        assert "no password supplied" in _refused(
            host=str(server.socket_dir), port=server.port
        )
        assert "trust" not in (server.data / "pg_hba.conf").read_text().split()
    finally:
        server.stop()
    assert file_mode(server.directory) == file_mode(server.socket_dir) == 0o700
    assert file_mode(server.data / "pg_hba.conf") == 0o600


@pytest.mark.redis
def test_redis_answers_only_after_auth(tmp_path):
    directory = tmp_path / "redis"
    server = Redis(directory, free_port(), durable=True).start()
    try:
        (refused,) = redis_answers(server.port, b"PING")
        assert refused.startswith(b"-NOAUTH"), refused
        wrong, still_refused = redis_answers(server.port, b"AUTH guessed", b"PING")
        assert wrong.startswith(b"-WRONGPASS") and still_refused.startswith(b"-NOAUTH")
        assert redis_answers(
            server.port, b"AUTH " + server.password.encode(), b"PING"
        ) == [b"+OK", b"+PONG"]
        assert server.url == f"redis://:{server.password}@127.0.0.1:{server.port}/0"
        assert_on_no_command_line(server.password)
    finally:
        server.stop()
    assert file_mode(directory) == 0o700
    assert file_mode(server.config_file) == 0o600
