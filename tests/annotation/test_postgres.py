"""The assignment and labelling tests again, on a real PostgreSQL server.

The row locking (SELECT ... FOR UPDATE SKIP LOCKED) was written for
PostgreSQL; this runs the concurrency and labelling tests on the database it
was written for. The server is installed (Debian's package) and started here.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.servers import postgres_server

pytestmark = [pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]


def test_labelling_and_concurrency_tests_pass_on_postgresql():
    with postgres_server() as url:
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "pytest",
                "-q",
                "-p",
                "no:cacheprovider",
                "tests/annotation/test_labelling.py",
                "tests/annotation/test_annotate_views.py",
                "tests/annotation/test_quality.py",
            ],
            cwd=ROOT,
            env={**os.environ, "DATABASE_URL": url},
            capture_output=True,
            text=True,
            timeout=600,
        )
    print(result.stdout[-5000:], result.stderr[-3000:])
    assert result.returncode == 0
    assert " passed" in result.stdout and "failed" not in result.stdout
