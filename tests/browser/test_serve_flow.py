"""`make serve` (config/serve.py): the production layout on one machine, used
from Chromium over plain HTTP on loopback (where browsers take the Secure-only
cookies of the production settings)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import urllib.request
from pathlib import Path

import pytest

from config.servers import Postgres, free_port
from tests.servers import wait_for_line

pytestmark = [pytest.mark.browser, pytest.mark.redis, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def serve_dir():
    # Under /tmp: as root, PostgreSQL runs as its own user and must pass
    # through the folder (serve lets it); pytest's folders are root's only.
    path = Path(tempfile.mkdtemp(prefix="aligndiff-serve-"))
    yield path
    if (path / "postgres" / "data" / "postmaster.pid").exists():
        Postgres(path / "postgres", 0).stop()  # serve did not get to stop it
    shutil.rmtree(path, ignore_errors=True)


@pytest.mark.timeout(300)
def test_serve_runs_the_layout_and_stops_it_whole(page, screenshot, serve_dir):
    port = free_port()
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("DJANGO_", "DATABASE_URL", "CELERY_", "ALIGNDIFF_"))
    }
    env.update(
        ALIGNDIFF_SERVE_DIR=str(serve_dir),
        PORT=str(port),
        ALIGNDIFF_PG_PORT=str(free_port()),
        ALIGNDIFF_REDIS_PORT=str(free_port()),
        ALIGNDIFF_RENDER_CONCURRENCY="1",
    )
    log = serve_dir / "serve.out"
    with open(log, "wb") as out:
        serve = subprocess.Popen(
            [sys.executable, "-m", "config.serve"],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        wait_for_line(log, r"\[serve\] http://127\.0\.0\.1:\d+/", serve, 240)
        base = f"http://127.0.0.1:{port}"
        with urllib.request.urlopen(base + "/healthz", timeout=10) as response:
            health = json.load(response)
        assert health["database"] == {"ok": True, "detail": "postgresql"}
        assert health["broker"] == {"ok": True, "detail": "redis"}

        # The admin logs in with the password only the owner can read.
        password_file = serve_dir / "admin-password"
        assert password_file.stat().st_mode & 0o077 == 0
        password = password_file.read_text().strip()
        page.goto(base + "/accounts/login/")
        page.fill("input[name=username]", "admin")
        page.fill("input[name=password]", password)
        page.press("input[name=password]", "Enter")
        page.wait_for_url(base + "/")
        cookies = {c["name"]: c for c in page.context.cookies()}
        assert cookies["sessionid"]["secure"] and cookies["sessionid"]["httpOnly"]
        screenshot("home")
        css = page.eval_on_selector("link[rel=stylesheet]", "link => link.href")
        assert re.search(r"/static/css/\w+\.[0-9a-f]{12}\.css$", css), css
        assert page.request.get(css).status == 200
        assert password not in log.read_text()
    finally:
        serve.send_signal(signal.SIGTERM)
        try:
            serve.wait(timeout=60)
        finally:
            if serve.poll() is None:
                os.killpg(serve.pid, signal.SIGKILL)
    assert "[serve] stopped" in log.read_text()
    # Nothing it started is left listening.
    for name in ("PORT", "ALIGNDIFF_PG_PORT", "ALIGNDIFF_REDIS_PORT"):
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(("127.0.0.1", int(env[name])), timeout=2)
