"""`make serve`: the production layout on one machine, to try it out.

    .venv/bin/python -m config.serve        # what `make serve` runs

Starts PostgreSQL and Redis from Debian's packages (installed when missing),
their data kept under var/serve/, then migrates, collects the static files
and runs, with config.settings.production:

* gunicorn on http://127.0.0.1:$PORT (8000), WhiteNoise serving static files;
* one Celery worker per queue (render, train, default), each with its own
  concurrency and GPUs (below);
* Celery beat, which sends the sweep that queues lost work again.

A process that exits is started again, as a supervisor would; Ctrl-C (or
SIGTERM) stops them all.

Nothing in it is open to the machine's other users. Its secrets are made on
the first start, each in a file of var/serve/ only its owner can read, and
are never printed nor put on a command line (which `ps` shows to everyone):
the Django secret key (secret-key), the PostgreSQL superuser's password
(postgres-password; scram-sha-256 over TCP and the socket alike, no
connection trusted), the Redis password (redis-password; Redis reads it from
its configuration file, redis/redis.conf) and the admin login's
(admin-password). The processes get them in their environment only
(DJANGO_SECRET_KEY, DATABASE_URL, CELERY_BROKER_URL; the admin password only
the command that makes the login). Every folder is its owner's only (0700;
run as root, var/serve/ itself is 0710 with group postgres: PostgreSQL then
runs as the postgres user, who must pass through it to its own folder), and
the umask is 077, so what is made in them is its owner's too (the secrets
and the logs 0600). A var/serve/ an earlier version made keeps its data: its
folders are closed, and its PostgreSQL cluster, made with trust
authentication, gets the password and a pg_hba.conf that requires it on the
next start (config.servers.Postgres).

Environment (all optional):

    PORT                          web port (8000)
    ALIGNDIFF_WEB_WORKERS         gunicorn processes (cores + 1), each with
    ALIGNDIFF_WEB_THREADS         this many threads (1; see servers.web_layout)
    ALIGNDIFF_<QUEUE>_CONCURRENCY worker processes for RENDER (2), TRAIN (1),
                                  DEFAULT (1)
    ALIGNDIFF_<QUEUE>_GPUS        CUDA_VISIBLE_DEVICES for that worker ("" for
                                  none; unset: all); a render worker renders
                                  on the first of them (MUJOCO_EGL_DEVICE_ID)
    ALIGNDIFF_SERVE_DIR           where the servers' data lives (var/serve)
    ALIGNDIFF_PG_PORT             PostgreSQL's loopback port (54329)
    ALIGNDIFF_REDIS_PORT          Redis's loopback port (63799)
    ALIGNDIFF_SERVE_DEMO=1        also build the demo study (`manage.py demo
                                  --build-only`; its logins are the demo's
                                  published ones, so for trying out only)

It serves plain HTTP on loopback (DJANGO_SECURE_SSL_REDIRECT=0); the cookies
stay Secure-only, which browsers accept from http://127.0.0.1 and
http://localhost. On a real host a TLS proxy goes in front (README,
"Production").
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

from config.servers import (
    REPO,
    Postgres,
    Process,
    Redis,
    celery_beat,
    celery_worker,
    gunicorn,
    wait_for_http,
    web_layout,
    write_private,
)

QUEUES = {"render": 2, "train": 1, "default": 1}
PG_PORT = 54329
REDIS_PORT = 63799


def _secret(path: Path, make=secrets.token_urlsafe) -> str:
    """A secret made once and kept in a file only its owner can read."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        write_private(path, make())
    os.chmod(path, 0o600)
    return path.read_text().strip()


def _worker_env(env: dict, queue: str) -> dict:
    env = dict(env)
    gpus = os.environ.get(f"ALIGNDIFF_{queue.upper()}_GPUS")
    if gpus is not None:
        env["CUDA_VISIBLE_DEVICES"] = gpus
        if queue == "render" and gpus.strip():
            env["MUJOCO_EGL_DEVICE_ID"] = gpus.split(",")[0].strip()
    return env


def layout(env: dict, serve_dir: Path, port: int) -> list[Process]:
    logs = serve_dir / "logs"
    web_workers, web_threads = (str(n) for n in web_layout())
    processes = [
        gunicorn(
            env,
            port=port,
            workers=int(os.environ.get("ALIGNDIFF_WEB_WORKERS", web_workers)),
            threads=int(os.environ.get("ALIGNDIFF_WEB_THREADS", web_threads)),
            log=logs / "web.log",
        )
    ]
    for queue, default in QUEUES.items():
        processes.append(
            celery_worker(
                _worker_env(env, queue),
                queues=queue,
                concurrency=int(
                    os.environ.get(f"ALIGNDIFF_{queue.upper()}_CONCURRENCY", default)
                ),
                name=queue,
                log=logs / f"{queue}.log",
            )
        )
    processes.append(celery_beat(env, log=logs / "beat.log"))
    return processes


# The password comes in the environment: a command line is public.
_ADMIN = """
import os
from annotation.models import Role
from annotation.services import roles_ensure, user_create_with_role
from django.contrib.auth.models import User
roles_ensure()
if not User.objects.filter(username="admin").exists():
    user_create_with_role(
        username="admin",
        password=os.environ["ALIGNDIFF_ADMIN_PASSWORD"],
        role=Role.ADMIN,
    )
"""


def main() -> None:
    serve_dir = Path(
        os.environ.get("ALIGNDIFF_SERVE_DIR", REPO / "var" / "serve")
    ).resolve()
    # Its parents as any folder (as root, PostgreSQL's user passes through
    # them); every file and folder made from here on, by this process or a
    # child, is its owner's only.
    serve_dir.parent.mkdir(parents=True, exist_ok=True)
    os.umask(0o077)
    port = int(os.environ.get("PORT", "8000"))
    postgres = Postgres(
        serve_dir / "postgres",
        int(os.environ.get("ALIGNDIFF_PG_PORT", PG_PORT)),
        password=_secret(serve_dir / "postgres-password"),
    )
    redis = Redis(
        serve_dir / "redis",
        int(os.environ.get("ALIGNDIFF_REDIS_PORT", REDIS_PORT)),
        password=_secret(serve_dir / "redis-password"),
        durable=True,
    )
    # Folders an earlier version left open become their owner's only.
    postgres.pass_through(serve_dir)
    for folder in (serve_dir / "app", serve_dir / "logs"):
        folder.mkdir(exist_ok=True)
        os.chmod(folder, 0o700)
    print(f"[serve] PostgreSQL and Redis, data in {serve_dir}", flush=True)
    postgres.start()
    processes: list[Process] = []
    try:
        postgres.create_database()
        redis.start()
        env = {
            **os.environ,
            "DJANGO_SETTINGS_MODULE": "config.settings.production",
            "DJANGO_SECRET_KEY": _secret(
                serve_dir / "secret-key", lambda: secrets.token_urlsafe(50)
            ),
            "DJANGO_ALLOWED_HOSTS": "127.0.0.1,localhost",
            "DJANGO_SECURE_SSL_REDIRECT": "0",
            "DATABASE_URL": postgres.url,
            "CELERY_BROKER_URL": redis.url,
            "ALIGNDIFF_VAR_DIR": str(serve_dir / "app"),
            "PYTHONUNBUFFERED": "1",
        }
        for command in (["migrate", "--noinput"], ["collectstatic", "--noinput"]):
            subprocess.run(
                [sys.executable, "manage.py", *command, "-v", "0"],
                cwd=REPO,
                env=env,
                check=True,
            )
        subprocess.run(
            [sys.executable, "manage.py", "shell", "--no-imports", "-c", _ADMIN],
            cwd=REPO,
            env={
                **env,
                "ALIGNDIFF_ADMIN_PASSWORD": _secret(serve_dir / "admin-password"),
            },
            check=True,
        )
        if os.environ.get("ALIGNDIFF_SERVE_DEMO") == "1":
            subprocess.run(
                [sys.executable, "manage.py", "demo", "--build-only"],
                cwd=REPO,
                env=env,
                check=True,
            )
        processes = layout(env, serve_dir, port)
        for process in processes:
            process.start()
        wait_for_http(f"http://127.0.0.1:{port}/healthz", process=processes[0])
        print(
            f"[serve] http://127.0.0.1:{port}/  admin login: admin, password in "
            f"{serve_dir / 'admin-password'}; logs in {serve_dir / 'logs'}; "
            "Ctrl-C stops",
            flush=True,
        )
        _supervise(processes)
    finally:
        for process in processes:
            process.stop()
        redis.stop()
        postgres.stop()
        print("[serve] stopped", flush=True)


def _supervise(processes: list[Process]) -> None:
    """Start again whatever exits, until SIGINT or SIGTERM."""
    stopping = []

    def stop(signum, frame):
        stopping.append(signum)

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    while not stopping:
        for process in processes:
            if not process.running and not stopping:
                print(
                    f"[serve] {process.name} exited "
                    f"({process.popen.returncode}); starting it again",
                    flush=True,
                )
                time.sleep(1.0)
                process.start()
        time.sleep(0.5)


if __name__ == "__main__":
    main()
