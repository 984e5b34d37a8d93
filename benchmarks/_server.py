"""Run the app as in production for a benchmark: its own var dir, gunicorn.

The benchmark process itself never sets Django up. Everything that touches
the database (migrations, making test data, reading results back) runs in a
child process with the same environment as the server, so a benchmark can
be called from inside pytest (whose Django is configured for the test
database) without the two ever meeting.

    env = app_env(var_dir)
    migrate(env)
    study = django_call(Path(__file__), "my_setup", env=env, pairs=100)
    with wsgi_server(env, workers=2, threads=8) as base_url:
        ...

A function run with `django_call` lives in the benchmark's own file, imports
Django inside its body and returns something JSON can carry.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
SETTINGS = "config.settings.base"

# Variables that would point a child at another run's files or settings
# (pytest-django and config.settings.test set some of them).
_INHERITED = (
    "DJANGO_SETTINGS_MODULE",
    "ALIGNDIFF_VAR_DIR",
    "ALIGNDIFF_SQLITE_PATH",
    "ALIGNDIFF_MEDIA_ROOT",
    "ALIGNDIFF_DATASETS_ROOT",
    "CELERY_TASK_ALWAYS_EAGER",
)
_RESULT_MARK = "@@django_call@@ "
_BOOTSTRAP = f"""
import json, runpy, sys
sys.path.insert(0, {str(REPO)!r})
import django
django.setup()
path, name = sys.argv[1:3]
result = runpy.run_path(path)[name](**json.load(sys.stdin))
print({_RESULT_MARK!r} + json.dumps(result), flush=True)
"""


def app_env(var_dir: Path, **extra: str) -> dict[str, str]:
    """The environment of a production-like app whose files are in `var_dir`.

    DATABASE_URL passes through when set (PostgreSQL); otherwise the app uses
    SQLite in `var_dir`, as a fresh deployment would.
    """
    env = {k: v for k, v in os.environ.items() if k not in _INHERITED}
    env.update(
        DJANGO_SETTINGS_MODULE=SETTINGS,
        ALIGNDIFF_VAR_DIR=str(var_dir),
        DJANGO_DEBUG="0",
        PYTHONUNBUFFERED="1",
        **extra,
    )
    return env


def database_vendor(env: dict[str, str]) -> str:
    url = env.get("DATABASE_URL", "")
    if not url:
        return "sqlite"
    scheme = url.split(":", 1)[0]
    return "postgresql" if scheme.startswith("postgres") else scheme


def migrate(env: dict[str, str]) -> None:
    _run_child(
        [sys.executable, "manage.py", "migrate", "--noinput", "-v", "0"],
        env=env,
        what="manage.py migrate",
    )


def django_call(path: Path, name: str, /, *, env: dict[str, str], **kwargs) -> Any:
    """Call function `name` of the file at `path` in a child with Django set
    up from `env`; keyword arguments (on stdin) and the result travel as JSON."""
    out = _run_child(
        [sys.executable, "-c", _BOOTSTRAP, str(path), name],
        env=env,
        what=f"{Path(path).name}:{name}",
        stdin=json.dumps(kwargs),
    )
    for line in reversed(out.splitlines()):
        if line.startswith(_RESULT_MARK):
            return json.loads(line[len(_RESULT_MARK) :])
    raise RuntimeError(f"{name} printed no result; its output was:\n{out[-2000:]}")


def _run_child(
    cmd: list[str], *, env: dict[str, str], what: str, stdin: str = ""
) -> str:
    done = subprocess.run(
        cmd, cwd=REPO, env=env, input=stdin, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise RuntimeError(
            f"{what} failed with exit status {done.returncode}:\n"
            f"{(done.stdout + done.stderr)[-4000:]}"
        )
    return done.stdout


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def wsgi_server(
    env: dict[str, str],
    *,
    workers: int,
    threads: int,
    app: str = "config.wsgi:application",
    keep_alive_s: int = 5,
    log_path: Path | None = None,
    ready_timeout_s: float = 60.0,
) -> Iterator[str]:
    """Serve `app` (the production WSGI app unless told otherwise) with
    gunicorn's threaded workers on a free loopback port; yield its base URL
    and stop it on exit."""
    port = free_port()
    log_path = log_path or Path(env["ALIGNDIFF_VAR_DIR"]) / "gunicorn.log"
    cmd = [
        sys.executable,
        "-m",
        "gunicorn",
        app,
        "--bind",
        f"127.0.0.1:{port}",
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
        "--error-logfile",
        str(log_path),
    ]
    base_url = f"http://127.0.0.1:{port}"
    process = subprocess.Popen(
        cmd,
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        _wait_ready(process, base_url + "/healthz", ready_timeout_s, log_path)
        yield base_url
    finally:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)


def _wait_ready(
    process: subprocess.Popen, url: str, timeout_s: float, log_path: Path
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(
                f"gunicorn exited with status {process.returncode} before serving; "
                f"its log:\n{_tail(log_path)}"
            )
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.2)
    raise RuntimeError(
        f"gunicorn did not answer {url} within {timeout_s:.0f} s; "
        f"its log:\n{_tail(log_path)}"
    )


def _tail(path: Path, chars: int = 4000) -> str:
    try:
        return path.read_text(errors="replace")[-chars:]
    except OSError:
        return "(no log)"
