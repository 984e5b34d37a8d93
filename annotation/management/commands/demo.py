"""Run the demo: build the demo study, then serve it with a Celery worker."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from django.conf import settings
from django.core.management import call_command
from django.core.management.base import BaseCommand

from annotation.demo import DemoSize


class Command(BaseCommand):
    help = (
        "Build the demo study and run the web server and a Celery worker until Ctrl-C."
    )

    def add_arguments(self, parser):
        parser.add_argument("--host", default=os.environ.get("HOST", "127.0.0.1"))
        parser.add_argument(
            "--port", type=int, default=int(os.environ.get("PORT", "8000"))
        )
        parser.add_argument(
            "--build-only", action="store_true", help="build the demo study and exit"
        )
        defaults = DemoSize()
        parser.add_argument("--steps", type=int, default=defaults.steps)
        parser.add_argument("--episode-steps", type=int, default=defaults.episode_steps)
        parser.add_argument(
            "--first-episodes", type=int, default=defaults.first_episodes
        )
        parser.add_argument("--pairs", type=int, default=defaults.n_pairs)
        parser.add_argument("--first-pairs", type=int, default=defaults.first_pairs)

    def handle(self, *args, host, port, build_only, **options):
        from annotation.demo import (
            demo_build,
            demo_planner_install,
            demo_questionnaire_ensure,
            demo_queue_rest,
            demo_users_ensure,
        )
        from annotation.demo_files import DemoFilesError
        from config.celery import app as celery_app
        from config.servers import celery_worker_command

        started = time.monotonic()
        call_command("migrate", interactive=False, verbosity=0)
        logins = demo_users_ensure()
        size = DemoSize(
            steps=options["steps"],
            episode_steps=options["episode_steps"],
            first_episodes=options["first_episodes"],
            n_pairs=options["pairs"],
            first_pairs=options["first_pairs"],
        )
        study = demo_build(size=size)
        try:
            planner = demo_planner_install(study=study)
            questionnaire = demo_questionnaire_ensure(
                study=study, planner=planner, size=size
            )
        except DemoFilesError as error:
            planner = questionnaire = None
            self.stderr.write(f"The demo planner is not installed: {error}")
        self.stdout.write(
            f"Demo study ready after {time.monotonic() - started:.0f} s "
            f"({study.pairs.filter(video__status='ready').count()} pair videos)."
        )
        if build_only:
            return
        try:
            celery_app.control.purge()
        except Exception as exc:  # an unreachable broker is reported by /healthz
            self.stderr.write(f"could not purge old broker messages: {exc}")
        queued = demo_queue_rest(study=study)

        logs = Path(settings.VAR_DIR) / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        env = {
            **os.environ,
            "DJANGO_SETTINGS_MODULE": os.environ.get(
                "DJANGO_SETTINGS_MODULE", "config.settings.base"
            ),
            "MUJOCO_GL": "egl",
        }
        base = Path(settings.BASE_DIR)
        worker = subprocess.Popen(
            celery_worker_command(
                queues="render,default,train", concurrency=2, name="demo"
            ),
            cwd=base,
            env=env,
            stdout=open(logs / "worker.log", "ab"),
            stderr=subprocess.STDOUT,
        )
        server = subprocess.Popen(
            [sys.executable, "manage.py", "runserver", f"{host}:{port}", "--noreload"],
            cwd=base,
            env=env,
            stdout=open(logs / "web.log", "ab"),
            stderr=subprocess.STDOUT,
        )
        url = f"http://{host}:{port}/"
        self.stdout.write(self.style.SUCCESS(f"\nAlignDiff Studio demo: {url}"))
        self.stdout.write(f"Study page: {url}studies/{study.pk}/")
        if planner is not None:
            self.stdout.write(
                f"Planner results and playground: {url}studies/{study.pk}/results/"
            )
        if questionnaire is not None:
            self.stdout.write(
                f"Questionnaire ({questionnaire.get_status_display().lower()}): on "
                f"the evaluator's home page; results at "
                f"{url}questionnaires/{questionnaire.pk}/results/"
            )
        self.stdout.write("Logins (username / password, role):")
        for username, password, role in logins:
            self.stdout.write(f"  {username} / {password}  ({role})")
        self.stdout.write(
            f"The worker generates {queued} more episodes and renders the rest of the "
            f"pair videos; progress is on the study page. Logs: {logs}/. Ctrl-C stops."
        )
        # `kill` (SIGTERM) stops the demo as cleanly as Ctrl-C does.
        signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
        try:
            while worker.poll() is None and server.poll() is None:
                time.sleep(1)
            self.stderr.write("a demo process stopped; see the logs")
        except KeyboardInterrupt:
            self.stdout.write("\nstopping ...")
        finally:
            # A second Ctrl-C or SIGTERM (`kill` of the process group sends
            # one to each process) waits for the shutdown below, which is
            # bounded, instead of breaking it off with a traceback.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            for proc in (server, worker):
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
            for proc in (server, worker):
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
            self.stdout.write("stopped")


def _raise_keyboard_interrupt(signum, frame):
    raise KeyboardInterrupt
