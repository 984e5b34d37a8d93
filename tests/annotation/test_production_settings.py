"""The production settings with their environment: `check --deploy`, refusals,
and static files served by WhiteNoise."""

import os
import re
import secrets
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _production_env(tmp_path, **extra) -> dict:
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("DJANGO_", "DATABASE_URL", "CELERY_", "ALIGNDIFF_"))
    }
    env.update(
        {
            "DJANGO_SETTINGS_MODULE": "config.settings.production",
            "DJANGO_SECRET_KEY": secrets.token_urlsafe(50),
            "DJANGO_ALLOWED_HOSTS": "labels.example.org",
            # Never connected to by these commands.
            "DATABASE_URL": "postgres://aligndiff@db.example.org/aligndiff",
            "CELERY_BROKER_URL": "redis://broker.example.org:6379/0",
            "ALIGNDIFF_VAR_DIR": str(tmp_path),
        }
    )
    env.update(extra)
    return {k: v for k, v in env.items() if v is not None}


def _manage(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "manage.py", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_check_deploy_reports_no_warning(tmp_path):
    result = _manage(
        _production_env(tmp_path), "check", "--deploy", "--fail-level", "WARNING"
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "no issues" in result.stdout


def test_production_refuses_to_start_without_its_settings(tmp_path):
    for name in (
        "DJANGO_SECRET_KEY",
        "DJANGO_ALLOWED_HOSTS",
        "DATABASE_URL",
        "CELERY_BROKER_URL",
    ):
        result = _manage(_production_env(tmp_path, **{name: None}), "check")
        assert result.returncode != 0
        assert f"{name} must be set in production" in result.stderr
    short = _manage(_production_env(tmp_path, DJANGO_SECRET_KEY="x" * 20), "check")
    assert "DJANGO_SECRET_KEY must be a long random string" in short.stderr
    local = _manage(
        _production_env(tmp_path, CELERY_BROKER_URL="filesystem://"), "check"
    )
    assert "CELERY_BROKER_URL must name a broker" in local.stderr


_STATIC_PROBE = """
import re
import django
django.setup()
from django.test import Client
client = Client(HTTP_HOST="labels.example.org")
page = client.get("/accounts/login/", secure=True)
assert page.status_code == 200, page.status_code
css = re.search(r'href="(/static/css/[^"]+\\.css)"', page.content.decode()).group(1)
plain = client.get(css, secure=True)
gzipped = client.get(css, secure=True, HTTP_ACCEPT_ENCODING="gzip")
cookies = "; ".join(m.output() for m in page.cookies.values())
print(css, plain.status_code, plain["Cache-Control"],
      gzipped.get("Content-Encoding"), cookies, sep="|")
"""


def test_static_files_are_served_hashed_compressed_and_cached(tmp_path):
    env = _production_env(tmp_path)
    collected = _manage(env, "collectstatic", "--noinput", "-v", "0")
    assert collected.returncode == 0, collected.stderr
    probe = subprocess.run(
        [sys.executable, "-c", _STATIC_PROBE],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert probe.returncode == 0, probe.stdout + probe.stderr
    path, status, cache, encoding, cookies = probe.stdout.strip().split("|")
    # A content hash in the name, so it can be cached for ever.
    assert re.fullmatch(r"/static/css/\w+\.[0-9a-f]{12}\.css", path), path
    assert status == "200"
    assert "max-age=315360000" in cache and "immutable" in cache
    assert encoding == "gzip"
    # The CSRF cookie the login page sets is HTTPS-only.
    assert "csrftoken=" in cookies and "Secure" in cookies
