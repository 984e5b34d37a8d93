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
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from config.servers import free_port, gunicorn, wait_for_http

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


def manage(env: dict[str, str], *args: str) -> str:
    """Run a manage.py command in a child with `env`; its output."""
    return _run_child(
        [sys.executable, "manage.py", *args], env=env, what=f"manage.py {args[0]}"
    )


def migrate(env: dict[str, str]) -> None:
    manage(env, "migrate", "--noinput", "-v", "0")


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


class WebServer:
    """The web app under gunicorn on a fixed loopback port, so it can be
    stopped (or killed) and started again at the same address."""

    def __init__(
        self,
        env: dict[str, str],
        *,
        workers: int,
        threads: int,
        app: str = "config.wsgi:application",
        keep_alive_s: int = 5,
        log_path: Path | None = None,
        ready_timeout_s: float = 60.0,
        port: int | None = None,
    ):
        self.port = port or free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.ready_timeout_s = ready_timeout_s
        self.process = gunicorn(
            env,
            port=self.port,
            workers=workers,
            threads=threads,
            app=app,
            keep_alive_s=keep_alive_s,
            log=log_path or Path(env["ALIGNDIFF_VAR_DIR"]) / "gunicorn.log",
        )

    def start(self) -> str:
        self.process.start()
        wait_for_http(
            self.base_url + "/healthz",
            process=self.process,
            timeout=self.ready_timeout_s,
        )
        return self.base_url

    def stop(self, *, kill: bool = False) -> None:
        self.process.stop(kill=kill, timeout=15)


@contextmanager
def wsgi_server(env: dict[str, str], **options) -> Iterator[str]:
    """Serve the app (see WebServer for the options) on a free loopback port;
    yield its base URL and stop it on exit."""
    server = WebServer(env, **options)
    try:
        yield server.start()
    finally:
        server.stop()
