"""Rules of the codebase that a test can hold."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_learning_and_rendering_never_import_django():
    pattern = re.compile(r"^\s*(from|import)\s+django\b", re.MULTILINE)
    offenders = [
        str(path.relative_to(ROOT))
        for package in ("learning", "rendering")
        for path in (ROOT / package).rglob("*.py")
        if pattern.search(path.read_text())
    ]
    assert offenders == []


def test_rendering_does_not_import_learning():
    pattern = re.compile(r"^\s*(from|import)\s+learning\b", re.MULTILINE)
    offenders = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "rendering").rglob("*.py")
        if pattern.search(p.read_text())
    ]
    assert offenders == []


# learning/'s folders in pipeline order (the package docstring's list).
LEARNING_STAGES = (
    "common",
    "data",
    "labels",
    "models",
    "baselines",
    "planning",
    "language",
    "evaluation",
)


def test_learning_imports_run_one_way_down_the_pipeline():
    pattern = re.compile(r"^\s*(?:from|import)\s+learning\.(\w+)", re.MULTILINE)
    folders = {p.name for p in (ROOT / "learning").iterdir() if p.is_dir()}
    assert folders - {"__pycache__"} == set(LEARNING_STAGES)
    upward = [
        f"{path.relative_to(ROOT)} imports learning.{there}"
        for path in (ROOT / "learning").rglob("*.py")
        if len(path.relative_to(ROOT / "learning").parts) > 1
        for there in pattern.findall(path.read_text())
        if LEARNING_STAGES.index(there)
        > LEARNING_STAGES.index(path.relative_to(ROOT / "learning").parts[0])
    ]
    assert upward == []


def test_ruff_finds_nothing():
    result = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "."],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout


def test_migrations_match_the_models():
    result = subprocess.run(
        [sys.executable, "manage.py", "makemigrations", "--check", "--dry-run"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={"DJANGO_SETTINGS_MODULE": "config.settings.test", "PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_suite_runs_on_its_own_settings_and_var_directory():
    """Whatever DJANGO_SETTINGS_MODULE the shell exports, the tests never
    touch the project's own var/ (its database, media and datasets)."""
    from django.conf import settings

    assert settings.SETTINGS_MODULE == "config.settings.test"
    assert Path(settings.VAR_DIR).name.startswith("aligndiff-test-")
    assert Path(settings.VAR_DIR) != ROOT / "var"
