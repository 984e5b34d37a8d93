"""The web app (config.wsgi) and the Celery app (config.celery) start with the
production settings unless told otherwise: with no DJANGO_SETTINGS_MODULE they
refuse to start without production's environment, and development is asked
for by name (DJANGO_SETTINGS_MODULE=config.settings.base)."""

import os
import secrets
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _env(tmp_path, **settings) -> dict:
    """This environment less every setting the app reads, plus ``settings``."""
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("DJANGO_", "DATABASE_URL", "CELERY_", "ALIGNDIFF_"))
    }
    return {**env, "ALIGNDIFF_VAR_DIR": str(tmp_path), **settings}


def _run(command: list[str], env: dict) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(
            command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{command} did not exit; it started and kept running: {exc}")


# gunicorn loads the application and exits: 0 when it loads.
GUNICORN = [
    sys.executable,
    "-m",
    "gunicorn",
    "--check-config",
    "config.wsgi:application",
]
# A Celery worker as `make serve` starts one (solo: no pool children).
WORKER = [
    *(sys.executable, "-m", "celery", "-A", "config", "worker", "-P", "solo"),
    *("-Q", "default", "--without-gossip", "--without-mingle", "-l", "info"),
]

# The Celery app as its tasks' callers see it: its configuration is Django's.
BROKER_URL = "from config.celery import app; print(app.conf.broker_url)"


def test_the_web_app_refuses_to_start_without_production_settings(tmp_path):
    result = _run(GUNICORN, _env(tmp_path))
    assert result.returncode != 0
    assert "DJANGO_SECRET_KEY must be set in production" in result.stderr


def test_the_celery_worker_refuses_to_start_without_production_settings(tmp_path):
    result = _run(WORKER, _env(tmp_path))
    assert result.returncode != 0
    assert "DJANGO_SECRET_KEY must be set in production" in result.stderr


def test_importing_the_apps_reads_the_production_settings(tmp_path):
    for probe in ("import config.wsgi", BROKER_URL):
        result = _run([sys.executable, "-c", probe], _env(tmp_path))
        assert result.returncode != 0, probe
        assert "DJANGO_SECRET_KEY must be set in production" in result.stderr, probe


def test_both_start_with_production_settings_when_they_are_given(tmp_path):
    env = _env(
        tmp_path,
        DJANGO_SECRET_KEY=secrets.token_urlsafe(50),
        DJANGO_ALLOWED_HOSTS="labels.example.org",
        # Never connected to: the check loads the app only.
        DATABASE_URL="postgres://aligndiff@db.example.org/aligndiff",
        CELERY_BROKER_URL="redis://broker.example.org:6379/0",
    )
    assert _run(GUNICORN, env).returncode == 0
    report = _run([sys.executable, "-c", BROKER_URL], env)
    assert report.stdout.strip() == "redis://broker.example.org:6379/0", report.stderr


def test_development_is_asked_for_by_name(tmp_path):
    env = _env(tmp_path, DJANGO_SETTINGS_MODULE="config.settings.base")
    web = _run(GUNICORN, env)
    assert web.returncode == 0, web.stderr
    celery = _run(
        [
            sys.executable,
            "-c",
            "from config.celery import app; from django.conf import settings;"
            "print(app.conf.broker_url, settings.DEBUG)",
        ],
        env,
    )
    assert celery.stdout.split() == ["filesystem://localhost//", "True"], celery.stderr
