"""Faults under load: is every label kept once and every job finished?

Starts the production layout on this machine with real servers (PostgreSQL
and Redis from Debian's packages, gunicorn with config.settings.production,
one Celery worker per queue — render, train, default — and Celery beat), then:

* a render study (a small generated Walker dataset whose pair videos really
  render) and a training job (the attribute model on synthetic labels) are
  queued: these are the jobs;
* the simulated annotators of benchmarks/annotate_load.py label a second
  study for `--seconds`; a label set whose request fails (connection refused,
  reset, or a 5xx) is sent again with the same submit token, as the annotate
  page does;
* meanwhile, once each: the web process is killed (SIGKILL, a crash) and
  started again; the render worker is killed while it renders a video and
  the train worker while it trains (SIGKILL to the whole process group, as
  when a machine dies), each started again two seconds later;
* with `--broker-outage-s S`, Redis is also stopped for S seconds (labels keep
  being accepted; a job is created meanwhile) and started again;
* then it waits until every job is done (or `--timeout`) and reads the
  database back.

labels_sent counts the label sets the annotators sent (a resend of the same
set counts once), labels_stored the submitted label sets in the database;
lost is sent but not stored as sent (or stored only in part); duplicated is
as in annotate_load (labels beyond one per assignment and attribute, a pair
twice for one worker, pairs beyond their quota). jobs_total counts the videos
and training jobs queued, jobs_done those that finished (video ready, job
done).

Ends with one JSON line on stdout (progress goes to stderr):
labels_sent, labels_stored, lost, duplicated, jobs_total, jobs_done, then
faults (when each was done, seconds into the labelling), broker_outage,
job_attempts, secret_in_logs (whether the secret key or a server's password
shows in any process's log), errors (requests that failed, most of them then sent again), workers,
seconds, database.

    .venv/bin/python benchmarks/faults.py [--workers 50 --seconds 60]
    .venv/bin/python benchmarks/faults.py --broker-outage-s 10
"""

from __future__ import annotations

import argparse
import http.client
import json
import math
import secrets
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import annotate_load  # noqa: E402
from benchmarks._server import WebServer, app_env, django_call, manage  # noqa: E402
from config.servers import (  # noqa: E402
    Postgres,
    Process,
    Redis,
    celery_beat,
    celery_worker,
    free_port,
)

FAULTS = ("web", "render", "train")
RESTART_DELAY_S = 2.0
# How long a label set is sent again before the annotator gives up on it.
RESEND_FOR_S = 90.0
# Short limits, so a killed worker's work comes back within the run (in
# production they are minutes, see config/settings/base.py).
FAST_RECOVERY = {
    "CELERY_VISIBILITY_TIMEOUT": "20",
    "ALIGNDIFF_JOB_HEARTBEAT_S": "1",
    "ALIGNDIFF_JOB_STALE_AFTER_S": "8",
    "ALIGNDIFF_SWEEP_EVERY_S": "4",
    "ALIGNDIFF_TORCH_THREADS": "1",
}


_T0 = time.monotonic()


def _log(text: str) -> None:
    print(f"[faults {time.monotonic() - _T0:6.1f}] {text}", file=sys.stderr, flush=True)


# --- in the Django child (see benchmarks/_server.py) ------------------------


def jobs_setup(
    *, render_pairs: int, train_steps: int, synthetic_labels: int, shards: str
) -> dict:
    """A generated Walker dataset, a study whose pair videos are queued for
    rendering, and a training job on synthetic labels (queued)."""
    from annotation import services
    from annotation.models import Job, Video

    tag = secrets.token_hex(3)
    dataset = services.dataset_create_generated(
        name=f"faults-{tag}", env="walker", steps=600, episode_steps=300
    )
    if shards:
        shutil.copytree(shards, dataset.shard_dir, dirs_exist_ok=True)
    else:
        services.dataset_generate_shards_locally(
            dataset=dataset, indices=range(dataset.episodes_total), workers=1
        )
    services.dataset_merge(dataset=dataset, force=True)
    study = services.study_create(
        name=f"Renders {tag}", dataset=dataset, n_pairs=render_pairs, gold_rate=0
    )
    videos = list(Video.objects.filter(dataset=dataset).values_list("pk", flat=True))
    job = services.job_create(
        kind=Job.Kind.TRAIN_ASM,
        study=study,
        created_by=None,
        config=_train_config(train_steps, synthetic_labels),
    )
    return {
        "videos": videos,
        "jobs": [job.pk],
        "study": study.pk,
        "checkpoint": str(job.work_dir / "asm.pt"),
    }


def job_add(*, study: int, train_steps: int, synthetic_labels: int) -> int:
    """Another training job (made while the broker is away)."""
    from annotation import services
    from annotation.models import Job, Study

    return services.job_create(
        kind=Job.Kind.TRAIN_ASM,
        study=Study.objects.get(pk=study),
        created_by=None,
        config=_train_config(train_steps, synthetic_labels),
    ).pk


def _train_config(steps: int, labels: int) -> dict:
    return {
        "source": "synthetic",
        "synthetic_labels": labels,
        "preset": "cpu-demo",
        "steps": steps,
        "seed": 3,
    }


def jobs_report(*, videos: list[int], jobs: list[int]) -> dict:
    from annotation.models import Job, Video

    return {
        "videos": {
            str(pk): [status, error[-300:]]
            for pk, status, error in Video.objects.filter(pk__in=videos).values_list(
                "pk", "status", "error"
            )
        },
        "jobs": {
            str(j.pk): [j.status, j.attempts, j.error[-300:], j.log[-1500:]]
            for j in Job.objects.filter(pk__in=jobs)
        },
    }


# --- the annotators ----------------------------------------------------------


class Sent:
    """Every label set any annotator sent: (assignment, token) -> labels."""

    def __init__(self):
        self.lock = threading.Lock()
        self.label_sets: dict[tuple[int, str], dict] = {}
        self.tally: annotate_load.Tally | None = None


class ResendingBrowser(annotate_load.Browser):
    """An annotator that sends a label set again, same token, until the
    server says it is stored (a failed connection or a 5xx), as the page does."""

    def __init__(self, host, port, tally, *, sent: Sent, give_up_at: float):
        super().__init__(host, port, tally)
        self.sent, self.give_up_at = sent, give_up_at
        with sent.lock:
            sent.tally = tally

    def submit(self, code: str, body: bytes):
        request = json.loads(body)
        with self.sent.lock:
            self.sent.label_sets[(request["assignment"], request["submit_token"])] = (
                request["labels"]
            )
        pause = 0.5
        while True:
            try:
                status, payload, ms = super().submit(code, body)
            except (OSError, http.client.HTTPException):
                if time.monotonic() > self.give_up_at:
                    raise
                self.tally.error("resent after a failed connection")
            else:
                if status < 500 or time.monotonic() > self.give_up_at:
                    return status, payload, ms
                self.tally.error(f"resent after {status}")
            time.sleep(pause)
            pause = min(pause * 1.5, 3.0)


# --- the faults --------------------------------------------------------------


class Layout:
    """The processes of the production layout, and the faults done to them."""

    def __init__(self, env: dict, var_dir: Path, *, server_workers, server_threads):
        self.env, self.var_dir = env, var_dir
        self.web = WebServer(
            env,
            workers=server_workers,
            threads=server_threads,
            log_path=var_dir / "logs" / "web.log",
        )
        self.workers: dict[str, Process] = {}
        self.generation = {queue: 0 for queue in ("render", "train", "default")}
        self.beat = celery_beat(env, log=var_dir / "logs" / "beat.log")

    def start_worker(self, queue: str) -> None:
        self.generation[queue] += 1
        name = f"{queue}{self.generation[queue]}"
        self.workers[queue] = celery_worker(
            self.env,
            queues=queue,
            concurrency=1,
            name=name,
            log=self.var_dir / "logs" / f"{name}.log",
        ).start()

    def kill_worker(self, queue: str) -> None:
        self.workers[queue].stop(kill=True)
        time.sleep(RESTART_DELAY_S)  # a supervisor's restart delay
        self.start_worker(queue)

    def start(self) -> None:
        """The web process, beat and the default worker; the render and train
        workers start with the labelling (start_worker), so the jobs run
        under the load."""
        self.start_worker("default")
        self.beat.start()
        self.web.start()

    def stop(self) -> None:
        self.web.stop()
        self.beat.stop()
        for worker in self.workers.values():
            worker.stop()

    def logs(self) -> str:
        folder = self.var_dir / "logs"
        return "\n".join(
            f"--- {path.name}\n{path.read_text(errors='replace')[-2500:]}"
            for path in sorted(folder.glob("*.log"))
        )


class Database:
    """Reads job states straight from PostgreSQL (this process has no Django)."""

    def __init__(self, url: str):
        import psycopg

        self.connection = psycopg.connect(url, autocommit=True)
        self.lock = threading.Lock()

    def statuses(self, table: str, ids: list[int]) -> list[str]:
        with self.lock:
            rows = self.connection.execute(
                f"SELECT status FROM annotation_{table} WHERE id = ANY(%s)", [ids]
            ).fetchall()
        return [status for (status,) in rows]

    def close(self) -> None:
        self.connection.close()


def inject_faults(
    layout: Layout,
    db: Database,
    jobs: dict,
    *,
    faults: set[str],
    web_at: float,
    started: float,
    deadline: float,
    done: dict,
) -> None:
    """Start the render and train workers, then do each fault in `faults`
    once: the web process at `web_at` seconds, the render worker while a video
    renders, the train worker while it trains (after its first checkpoint)."""
    checkpoint = Path(jobs["checkpoint"])
    time.sleep(max(0.0, started + 1.0 - time.monotonic()))  # annotators joined
    layout.start_worker("render")
    layout.start_worker("train")
    while time.monotonic() < deadline and not faults <= set(done):
        if "web" in faults and "web" not in done and _since(started) >= web_at:
            done["web"] = _since(started)
            _log(f"{done['web']:5.1f} s  killing the web process")
            layout.web.stop(kill=True)
            layout.web.start()
            _log(f"{_since(started):5.1f} s  the web process serves again")
        if (
            "render" in faults
            and "render" not in done
            and "rendering" in db.statuses("video", jobs["videos"])
        ):
            done["render"] = _since(started)
            _log(f"{done['render']:5.1f} s  killing the render worker mid-render")
            layout.kill_worker("render")
        if (
            "train" in faults
            and "train" not in done
            and checkpoint.is_file()
            and "running" in db.statuses("job", jobs["jobs"][:1])
        ):
            done["train"] = _since(started)
            _log(f"{done['train']:5.1f} s  killing the train worker mid-training")
            layout.kill_worker("train")
        time.sleep(0.2)


def _since(started: float) -> float:
    return round(time.monotonic() - started, 1)


def broker_outage(
    redis: Redis, seconds: float, *, add_job, sent: Sent, result: dict
) -> None:
    """Stop Redis for `seconds`, make a job meanwhile, start it again."""
    tally = sent.tally
    before = len(tally.acknowledged) if tally else 0
    _log(f"stopping the broker for {seconds:g} s")
    redis.stop()
    began = time.monotonic()
    maker = threading.Thread(
        target=lambda: result.update(job_made_meanwhile=add_job()), daemon=True
    )
    maker.start()
    time.sleep(seconds)
    result["labels_stored_meanwhile"] = len(tally.acknowledged) - before if tally else 0
    redis.start()
    result["seconds"] = round(time.monotonic() - began, 1)
    _log(f"broker back after {result['seconds']} s")
    maker.join()


def wait_for_jobs(db: Database, jobs: dict, deadline: float) -> None:
    last = None
    while time.monotonic() < deadline:
        videos = db.statuses("video", jobs["videos"])
        runs = db.statuses("job", jobs["jobs"])
        now = (sorted(videos), sorted(runs))
        if now != last:
            _log(f"videos {', '.join(now[0])}; jobs {', '.join(now[1])}")
            last = now
        if all(s in ("ready", "failed") for s in videos) and all(
            s in ("done", "failed", "cancelled") for s in runs
        ):
            return
        time.sleep(1.0)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=50, help="simulated annotators")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--faults",
        default=",".join(FAULTS),
        help="comma-separated, of: web (restart the web process), render (kill "
        "the render worker mid-render), train (kill the train worker "
        "mid-training); empty for none",
    )
    parser.add_argument(
        "--broker-outage-s",
        type=float,
        default=0.0,
        help="stop Redis this long, at three quarters of the run (0: never)",
    )
    parser.add_argument("--render-pairs", type=int, default=4)
    parser.add_argument("--train-steps", type=int, default=150)
    parser.add_argument("--synthetic-labels", type=int, default=150)
    parser.add_argument(
        "--shards",
        default="",
        help="a folder of already generated Walker shards (600 steps, 300 per "
        "episode) instead of generating them",
    )
    parser.add_argument("--double-click-rate", type=float, default=0.05)
    parser.add_argument("--server-workers", type=int, default=2)
    parser.add_argument("--server-threads", type=int, default=4)
    parser.add_argument(
        "--timeout", type=float, default=900.0, help="seconds for the jobs to finish"
    )
    parser.add_argument(
        "--render-time-limit-s",
        type=float,
        default=120.0,
        help="the render queue's time limit: a render claimed longer ago than "
        "this lost its worker, and the sweep queues its video again then",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.render_time_limit_s <= 0:
        parser.error("--render-time-limit-s must be positive")
    faults = {f for f in args.faults.split(",") if f}
    if faults - set(FAULTS):
        parser.error(f"--faults: unknown {sorted(faults - set(FAULTS))}")

    var_dir = Path(tempfile.mkdtemp(prefix="aligndiff-faults-"))
    postgres = Postgres(
        Path(tempfile.mkdtemp(prefix="aligndiff-faults-pg-")), free_port()
    )
    redis = Redis(var_dir / "redis", free_port(), durable=True)
    layout = db = None
    try:
        _log("starting PostgreSQL and Redis")
        postgres.start()
        postgres.create_database()
        redis.start()
        env = app_env(
            var_dir,
            DATABASE_URL=postgres.url,
            CELERY_BROKER_URL=redis.url,
            DJANGO_SECRET_KEY=secrets.token_urlsafe(50),
            DJANGO_ALLOWED_HOSTS="127.0.0.1,localhost",
            # Plain HTTP on loopback; behind a proxy it is HTTPS.
            DJANGO_SECURE_SSL_REDIRECT="0",
            **FAST_RECOVERY,
            ALIGNDIFF_TIME_LIMIT_RENDER_S=str(args.render_time_limit_s),
        )
        env["DJANGO_SETTINGS_MODULE"] = "config.settings.production"
        _log("migrating, collecting static files, making the studies")
        manage(env, "migrate", "--noinput", "-v", "0")
        manage(env, "collectstatic", "--noinput", "-v", "0")
        labels_per_worker = math.ceil(args.seconds / 0.8) + 10
        study = django_call(
            Path(annotate_load.__file__),
            "study_setup",
            env=env,
            workers=args.workers,
            labels_per_worker=labels_per_worker,
        )
        jobs = django_call(
            Path(__file__),
            "jobs_setup",
            env=env,
            render_pairs=args.render_pairs,
            train_steps=args.train_steps,
            synthetic_labels=args.synthetic_labels,
            shards=args.shards,
        )
        _log(f"{len(jobs['videos'])} videos and a training job queued; starting")
        db = Database(postgres.url)
        layout = Layout(
            env,
            var_dir,
            server_workers=args.server_workers,
            server_threads=args.server_threads,
        )
        layout.start()
        _log("serving")

        sent = Sent()
        started = time.monotonic()
        give_up_at = started + args.seconds + RESEND_FOR_S
        done: dict = {}
        injector = threading.Thread(
            target=inject_faults,
            args=(layout, db, jobs),
            kwargs={
                "faults": faults,
                "web_at": args.seconds / 2,
                "started": started,
                "deadline": started + args.seconds + args.timeout,
                "done": done,
            },
            daemon=True,
        )
        injector.start()
        outage: dict = {}
        if args.broker_outage_s > 0:

            def add_job() -> int:
                pk = django_call(
                    Path(__file__),
                    "job_add",
                    env=env,
                    study=jobs["study"],
                    train_steps=args.train_steps // 3,
                    synthetic_labels=args.synthetic_labels,
                )
                jobs["jobs"].append(pk)
                return pk

            timer = threading.Timer(
                args.seconds * 0.75,
                broker_outage,
                args=(redis, args.broker_outage_s),
                kwargs={"add_job": add_job, "sent": sent, "result": outage},
            )
            timer.start()
        tally = annotate_load.load_run(
            layout.web.base_url,
            study["code"],
            workers=args.workers,
            seconds=args.seconds,
            double_click_rate=args.double_click_rate,
            seed=args.seed,
            browser=lambda host, port, tally: ResendingBrowser(
                host, port, tally, sent=sent, give_up_at=give_up_at
            ),
        )
        if args.broker_outage_s > 0:
            timer.join()
        _log("labelling over; waiting for the faults and the jobs")
        injector.join()
        wait_for_jobs(db, jobs, time.monotonic() + args.timeout)
        _log("jobs finished; reading the database back")
        check = django_call(
            Path(annotate_load.__file__),
            "results_check",
            env=env,
            study=study["study"],
            acknowledged=[[a, t, labels] for (a, t), labels in sent.label_sets.items()],
        )
        states = django_call(
            Path(__file__),
            "jobs_report",
            env=env,
            videos=jobs["videos"],
            jobs=jobs["jobs"],
        )
    except BaseException:
        if layout is not None:
            _log("logs:\n" + layout.logs())
        raise
    finally:
        if db is not None:
            db.close()
        if layout is not None:
            layout.stop()
        redis.stop()
        postgres.stop()
        shutil.rmtree(postgres.directory, ignore_errors=True)

    # Every process's log, whole: no secret may be in any of them.
    secret_in_logs = any(
        secret in path.read_text(errors="replace")
        for secret in (env["DJANGO_SECRET_KEY"], postgres.password, redis.password)
        for path in (var_dir / "logs").glob("*.log")
    )
    finished = [s for s, _ in states["videos"].values() if s == "ready"] + [
        s for s, *_ in states["jobs"].values() if s == "done"
    ]
    jobs_total = len(jobs["videos"]) + len(jobs["jobs"])
    if len(finished) < jobs_total:
        _log("unfinished jobs: " + json.dumps(states))
        _log("logs:\n" + layout.logs())
    shutil.rmtree(var_dir, ignore_errors=True)
    result = {
        "labels_sent": len(sent.label_sets),
        "labels_stored": check["stored_in_db"],
        "lost": check["lost"],
        "duplicated": check["duplicated"],
        "jobs_total": jobs_total,
        "jobs_done": len(finished),
        # When each fault was done, in seconds from the start of labelling.
        "faults": {name: done[name] for name in sorted(done)},
        "broker_outage": outage or None,
        "job_attempts": {pk: state[1] for pk, state in states["jobs"].items()},
        "secret_in_logs": secret_in_logs,
        "errors": dict(sorted(tally.errors.items())),
        "workers": args.workers,
        "seconds": int(args.seconds) if args.seconds.is_integer() else args.seconds,
        "database": "postgresql",
    }
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
