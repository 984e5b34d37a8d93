"""Can the labelling API take a crowd at once without losing or doubling labels?

Sets up a fresh app (a temporary var dir, migrations, a Walker study whose
pair videos are marked rendered, enough pairs that nobody runs out), serves
it with gunicorn as in production, and lets simulated annotators loose on it
over loopback. Each one joins with the study code over HTTP (its own session
and CSRF cookie), consents, reads the instructions, then loops for the run's
length: POST a label set about once a second (a person takes ten seconds or
more, so this is a crowd ten times the size), taking the next pair from the
submit's answer as the page does (GET api/next at the start and whenever an
answer brings none). About one
submit in twenty is double-clicked: the same request, same submit token, sent
again on a second connection a few milliseconds later.

Afterwards the database is read back:

* lost: label sets a client was told were stored (2xx, "stored") that are not
  in the database as sent, or are only partly there;
* duplicated: labels beyond one per (assignment, attribute), a worker holding
  a pair twice, or non-gold pairs labelled beyond their quota (the excess).

Ends with one JSON line on stdout (progress goes to stderr): workers, seconds,
requests (every HTTP request the annotators sent, joining included),
submits (submit requests, double clicks included), next_requests (GET
api/next), p50_ms and p99_ms of the
submit requests as the clients timed them, lost, duplicated, errors (count
per unexpected status, "connection" for transport failures), database, and
the gunicorn layout.

    .venv/bin/python benchmarks/annotate_load.py [--workers 50 --seconds 60]
    DATABASE_URL=postgres://... .venv/bin/python benchmarks/annotate_load.py
"""

from __future__ import annotations

import argparse
import http.client
import json
import math
import os
import random
import resource
import secrets
import sys
import tempfile
import threading
import time
import urllib.parse
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from http.cookies import SimpleCookie
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._server import (  # noqa: E402
    app_env,
    database_vendor,
    django_call,
    migrate,
    wsgi_server,
)
from config.servers import web_layout  # noqa: E402

CHOICES = ("left", "equal", "right")
REQUEST_TIMEOUT_S = 30.0
# Overlap pairs (quota 3) make the quota check bite; gold pairs have none.
OVERLAP_SHARE = 0.1
GOLD_PAIRS = 20
GOLD_RATE = 0.05


# --- in the Django child (see benchmarks/_server.py) ------------------------


def study_setup(*, workers: int, labels_per_worker: int) -> dict:
    """A Walker study with rendered-looking pairs for `workers` annotators."""
    from django.db import transaction

    from annotation import services
    from annotation.models import BehaviourDataset, Pair, Study, Video

    tag = secrets.token_hex(4)
    n_pairs = workers * labels_per_worker
    n_overlap = int(n_pairs * OVERLAP_SHARE)
    with transaction.atomic():
        dataset = BehaviourDataset.objects.create(
            name=f"load-{tag}",
            env="walker",
            path=f"load-{tag}.h5",
            status=BehaviourDataset.Status.READY,
            steps_target=200 * (n_pairs + GOLD_PAIRS),
            episodes_total=1,
            episodes_merged=1,
            steps_merged=200 * (n_pairs + GOLD_PAIRS),
        )
        study = Study.objects.create(
            name=f"Load test {tag}",
            env="walker",
            dataset=dataset,
            attributes=services.default_attributes("walker"),
            n_pairs=n_pairs,
            labels_per_worker=labels_per_worker,
            gold_rate=GOLD_RATE,
        )
        # As tests/annotation/factories.make_study, but in bulk.
        videos = Video.objects.bulk_create(
            Video(
                key=f"{tag}-{i:06d}-{side}",
                kind=Video.Kind.PAIR,
                dataset=dataset,
                source_hash="x",
                segments=[[200 * i, 100], [200 * i + 100, 100]][:: 1 - 2 * s],
                width=320,
                height=240,
                status=Video.Status.READY,
                file=f"videos/{tag}-{i}-{side}.mp4",
            )
            for i in range(n_pairs + GOLD_PAIRS)
            for s, side in enumerate("ab")
        )
        Pair.objects.bulk_create(
            Pair(
                study=study,
                index=i,
                first_start=200 * i,
                second_start=200 * i + 100,
                video=videos[2 * i],
                video_swapped=videos[2 * i + 1],
                quota=3 if i < n_overlap else 1,
                is_gold=i >= n_pairs,
            )
            for i in range(n_pairs + GOLD_PAIRS)
        )
    return {"study": study.pk, "code": study.code, "pairs": n_pairs + GOLD_PAIRS}


def results_check(*, study: int, acknowledged: list[list]) -> dict:
    """Compare what the clients were told was stored with what is stored."""
    from django.db.models import Count, F, Q

    from annotation.models import Assignment, Label, Pair, Study

    attributes = [a["name"] for a in Study.objects.get(pk=study).attributes]
    submitted = {
        a.pk: a
        for a in Assignment.objects.filter(
            participation__study_id=study, status=Assignment.Status.SUBMITTED
        ).prefetch_related("labels")
    }
    lost = 0
    for assignment_id, token, labels in acknowledged:
        stored = submitted.get(assignment_id)
        if (
            stored is None
            or stored.submit_token != token
            or {x.attribute: x.choice for x in stored.labels.all()} != labels
        ):
            lost += 1
    acknowledged_ids = {assignment_id for assignment_id, _, _ in acknowledged}
    partial = sum(
        1 for a in submitted.values() if len(a.labels.all()) != len(attributes)
    )

    labels = Label.objects.filter(assignment__participation__study_id=study)
    label_repeats = sum(
        row["n"] - 1
        for row in labels.values("assignment_id", "attribute")
        .annotate(n=Count("id"))
        .filter(n__gt=1)
    )
    pair_repeats = sum(
        row["n"] - 1
        for row in Assignment.objects.filter(participation__study_id=study)
        .values("participation_id", "pair_id")
        .annotate(n=Count("id"))
        .filter(n__gt=1)
    )
    beyond_quota = sum(
        p.n - p.quota
        for p in Pair.objects.filter(study_id=study, is_gold=False)
        .annotate(
            n=Count(
                "assignments",
                filter=Q(assignments__status=Assignment.Status.SUBMITTED),
            )
        )
        .filter(n__gt=F("quota"))
    )
    return {
        "lost": lost + partial,
        "duplicated": label_repeats + pair_repeats + beyond_quota,
        "stored_in_db": len(submitted),
        # Stored, but the client never heard so (its request failed or timed
        # out after the commit): not lost, the page would resend it.
        "unacknowledged": len(set(submitted) - acknowledged_ids),
        "detail": {
            "partial_label_sets": partial,
            "label_repeats": label_repeats,
            "pair_repeats": pair_repeats,
            "beyond_quota": beyond_quota,
        },
    }


# --- the simulated annotators -----------------------------------------------


class UnexpectedStatus(Exception):
    def __init__(self, what: str, status: int):
        super().__init__(f"{what} answered {status}")
        self.status = status


@dataclass
class Tally:
    """What all annotators saw, shared between their threads."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    requests: int = 0
    next_requests: int = (
        0  # GET api/next: at the start, and when an answer brought none
    )
    submits: int = 0
    double_clicks: int = 0
    submit_ms: list[float] = field(default_factory=list)
    errors: Counter = field(default_factory=Counter)
    # (assignment id, submit token) -> labels, for every "stored" answer.
    acknowledged: dict[tuple[int, str], dict] = field(default_factory=dict)

    def error(self, key: str) -> None:
        with self.lock:
            self.errors[key] += 1


def _expect(what: str, status: int, expected: int) -> None:
    if status != expected:
        raise UnexpectedStatus(what, status)


class Browser:
    """One annotator's HTTP client: a keep-alive connection and its cookies."""

    def __init__(self, host: str, port: int, tally: Tally, cookies=None):
        self.host, self.port, self.tally = host, port, tally
        self.cookies: dict[str, str] = dict(cookies or {})
        self._conn: http.client.HTTPConnection | None = None

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def request(
        self, method: str, path: str, body: bytes | None = None, headers=None
    ) -> tuple[int, bytes, float]:
        """Status, body and milliseconds; retries once when the server had
        closed an idle keep-alive connection (a browser does the same)."""
        headers = dict(headers or {})
        if self.cookies:
            headers["Cookie"] = "; ".join(f"{k}={v}" for k, v in self.cookies.items())
        started = time.perf_counter()
        for attempt in range(2):
            reused = self._conn is not None
            if self._conn is None:
                self._conn = http.client.HTTPConnection(
                    self.host, self.port, timeout=REQUEST_TIMEOUT_S
                )
            try:
                self._conn.request(method, path, body=body, headers=headers)
                response = self._conn.getresponse()
                data = response.read()
            except (
                http.client.RemoteDisconnected,
                ConnectionResetError,
                BrokenPipeError,
            ):
                self.close()
                if reused and attempt == 0:
                    continue
                raise
            except (OSError, http.client.HTTPException):
                self.close()
                raise
            break
        elapsed_ms = (time.perf_counter() - started) * 1000
        with self.tally.lock:
            self.tally.requests += 1
        for header in response.headers.get_all("Set-Cookie") or []:
            jar = SimpleCookie()
            jar.load(header)
            self.cookies.update({k: m.value for k, m in jar.items()})
        if response.getheader("Connection", "").lower() == "close":
            self.close()
        return response.status, data, elapsed_ms

    def form_post(self, path: str, fields: dict[str, str]) -> int:
        fields = {"csrfmiddlewaretoken": self.cookies.get("csrftoken", ""), **fields}
        status, _, _ = self.request(
            "POST",
            path,
            urllib.parse.urlencode(fields).encode(),
            {"Content-Type": "application/x-www-form-urlencoded"},
        )
        return status

    def join(self, code: str, params: dict[str, str] | None = None) -> None:
        """Enter with the study code (and the link's platform parameters),
        consent and read the instructions."""
        query = urllib.parse.urlencode({"code": code, **(params or {})})
        _expect("start page", self.request("GET", f"/join/?{query}")[0], 200)
        _expect("join", self.form_post("/join/", {"code": code, **(params or {})}), 302)
        _expect("consent page", self.request("GET", f"/s/{code}/consent/")[0], 200)
        consent = self.form_post(f"/s/{code}/consent/", {"agree": "yes"})
        _expect("consent", consent, 302)
        _expect("instructions", self.form_post(f"/s/{code}/instructions/", {}), 302)
        if "sessionid" not in self.cookies or "csrftoken" not in self.cookies:
            raise UnexpectedStatus("join without session or CSRF cookie", 0)

    def submit(self, code: str, body: bytes) -> tuple[int, dict, float]:
        status, data, ms = self.request(
            "POST",
            f"/s/{code}/api/submit",
            body,
            {
                "Content-Type": "application/json",
                "X-CSRFToken": self.cookies.get("csrftoken", ""),
            },
        )
        try:
            payload = json.loads(data)
        except ValueError:
            payload = {}
        return status, payload, ms


def _record_submit(
    tally: Tally, status: int, payload: dict, ms: float, key, labels
) -> None:
    with tally.lock:
        tally.submits += 1
        tally.submit_ms.append(ms)
        if status in (200, 201) and payload.get("stored"):
            tally.acknowledged[key] = labels
        else:
            tally.errors[f"submit {status}"] += 1


def _double_click(browser: Browser, code: str, body: bytes, key, labels, delay_s):
    """The second click: the same submit on a parallel connection."""
    second = Browser(browser.host, browser.port, browser.tally, browser.cookies)
    time.sleep(delay_s)
    try:
        status, payload, ms = second.submit(code, body)
    except (OSError, http.client.HTTPException):
        browser.tally.error("connection")
        return
    finally:
        second.close()
    _record_submit(browser.tally, status, payload, ms, key, labels)


def annotator_run(
    browser: Browser,
    *,
    code: str,
    start_at: float,
    stop_at: float,
    rng: random.Random,
    double_click_rate: float,
) -> None:
    """Label a pair about once a second until `stop_at`, as the page does:
    the next pair comes with each stored submit's answer; GET api/next only
    at the start and after a submit that brought none."""
    tally = browser.tally
    time.sleep(max(0.0, start_at - time.monotonic()))
    max_cycles = int((stop_at - start_at) / 0.5) + 2
    payload = None  # the next pair as the last submit's answer gave it
    for _ in range(max_cycles):
        cycle_start = time.monotonic()
        if cycle_start >= stop_at:
            break
        if payload is None:
            with tally.lock:
                tally.next_requests += 1
            try:
                status, data, _ = browser.request("GET", f"/s/{code}/api/next")
            except (OSError, http.client.HTTPException):
                tally.error("connection")
                time.sleep(1.0)
                continue
            if status != 200:
                tally.error(f"next {status}")
                time.sleep(1.0)
                continue
            payload = json.loads(data)
        assignment = payload["assignment"]
        payload = None
        if assignment is None:
            if payload["finished"]:
                break
            tally.error("next without a pair")
            time.sleep(1.0)
            continue
        labels = {a["name"]: rng.choice(CHOICES) for a in assignment["attributes"]}
        token = secrets.token_urlsafe(16)
        body = json.dumps(
            {
                "assignment": assignment["id"],
                "labels": labels,
                "submit_token": token,
                "time_on_task_ms": rng.randint(10_000, 20_000),
            }
        ).encode()
        key = (assignment["id"], token)
        time.sleep(rng.uniform(0.1, 0.4))  # watching and clicking
        second = None
        if rng.random() < double_click_rate:
            with tally.lock:
                tally.double_clicks += 1
            second = threading.Thread(
                target=_double_click,
                args=(browser, code, body, key, labels, rng.uniform(0.0, 0.03)),
                daemon=True,
            )
            second.start()
        try:
            status, answer, ms = browser.submit(code, body)
        except (OSError, http.client.HTTPException):
            tally.error("connection")
        else:
            _record_submit(tally, status, answer, ms, key, labels)
            payload = answer.get("next") if answer.get("stored") else None
        if second is not None:
            second.join(REQUEST_TIMEOUT_S + 1)
        time.sleep(max(0.0, cycle_start + rng.uniform(0.8, 1.2) - time.monotonic()))


def _percentile(values: list[float], q: float) -> float | None:
    """Nearest-rank percentile."""
    if not values:
        return None
    ordered = sorted(values)
    return round(ordered[max(0, math.ceil(q * len(ordered)) - 1)], 1)


def _cpu_seconds() -> tuple[float, float]:
    """User + system seconds of this process and of its waited-for children
    (the gunicorn server, once stopped)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


def _progress(tally: Tally, started: float, stop: threading.Event) -> None:
    while not stop.wait(10.0):
        with tally.lock:
            recent = tally.submit_ms[-500:]
            line = (
                f"[annotate_load] {time.monotonic() - started:5.0f} s  "
                f"requests {tally.requests}  submits {tally.submits}  "
                f"p99 of last {len(recent)} {_percentile(recent, 0.99)} ms  "
                f"errors {sum(tally.errors.values())}"
            )
        print(line, file=sys.stderr, flush=True)


def load_run(
    base_url: str,
    code: str,
    *,
    workers: int,
    seconds: float,
    double_click_rate: float,
    seed: int,
    browser: type[Browser] | Callable[..., Browser] = Browser,
) -> Tally:
    """Join `workers` annotators, then run them for `seconds`. `browser` makes
    each annotator's client from (host, port, tally)."""
    parsed = urllib.parse.urlsplit(base_url)
    tally = Tally()
    browsers = [browser(parsed.hostname, parsed.port, tally) for _ in range(workers)]
    joined: list[Browser] = []

    def join(browser: Browser) -> None:
        try:
            browser.join(code)
        except UnexpectedStatus as exc:
            tally.error(f"join {exc.status}")
        except (OSError, http.client.HTTPException):
            tally.error("connection")
        else:
            with tally.lock:
                joined.append(browser)

    threads = [threading.Thread(target=join, args=(b,)) for b in browsers]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if not joined:
        raise RuntimeError(f"no annotator could join: {dict(tally.errors)}")

    print(
        f"[annotate_load] {len(joined)} annotators joined; running {seconds:g} s",
        file=sys.stderr,
        flush=True,
    )
    start = time.monotonic() + 0.1
    stop_at = start + seconds
    rng = random.Random(seed)
    threads = [
        threading.Thread(
            target=annotator_run,
            args=(browser,),
            kwargs={
                "code": code,
                # Spread the first requests over a second, as arrivals are.
                "start_at": start + i / len(joined),
                "stop_at": stop_at,
                "rng": random.Random(rng.random()),
                "double_click_rate": double_click_rate,
            },
        )
        for i, browser in enumerate(joined)
    ]
    stop_progress = threading.Event()
    progress = threading.Thread(
        target=_progress, args=(tally, start, stop_progress), daemon=True
    )
    progress.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop_progress.set()
    for browser in browsers:
        browser.close()
    return tally


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=50, help="simulated annotators")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--double-click-rate",
        type=float,
        default=0.05,
        help="share of submits sent twice with the same token",
    )
    workers, threads = web_layout()  # as make serve runs it
    parser.add_argument(
        "--server-workers",
        type=int,
        default=workers,
        help="gunicorn worker processes (default: make serve's, cores + 1)",
    )
    parser.add_argument(
        "--server-threads",
        type=int,
        default=threads,
        help="threads per gunicorn worker (default: make serve's, 1)",
    )
    parser.add_argument(
        "--app",
        default="config.wsgi:application",
        help="WSGI app to serve as module:callable, e.g. a timing wrapper "
        "around the production one (importable from the repository root or "
        "PYTHONPATH)",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.workers < 1 or args.seconds <= 0:
        parser.error("--workers must be at least 1 and --seconds positive")

    # Nobody may finish or run out of pairs: at most one submit per 0.8 s.
    labels_per_worker = math.ceil(args.seconds / 0.8) + 10
    with tempfile.TemporaryDirectory(prefix="aligndiff-load-") as var_dir:
        # The whole crowd comes from one address: no entry limit for it.
        env = app_env(Path(var_dir), ALIGNDIFF_JOIN_RATE="1000000/m")
        print("[annotate_load] migrating and making the study", file=sys.stderr)
        migrate(env)
        study = django_call(
            Path(__file__),
            "study_setup",
            env=env,
            workers=args.workers,
            labels_per_worker=labels_per_worker,
        )
        load_before = os.getloadavg()[0]
        usage_before = _cpu_seconds()
        with wsgi_server(
            env,
            workers=args.server_workers,
            threads=args.server_threads,
            app=args.app,
        ) as base_url:
            tally = load_run(
                base_url,
                study["code"],
                workers=args.workers,
                seconds=args.seconds,
                double_click_rate=args.double_click_rate,
                seed=args.seed,
            )
        usage_after = _cpu_seconds()
        client_cpu_s = usage_after[0] - usage_before[0]
        server_cpu_s = usage_after[1] - usage_before[1]
        acknowledged = [
            [assignment_id, token, labels]
            for (assignment_id, token), labels in tally.acknowledged.items()
        ]
        check = django_call(
            Path(__file__),
            "results_check",
            env=env,
            study=study["study"],
            acknowledged=acknowledged,
        )

    result = {
        "workers": args.workers,
        "seconds": int(args.seconds) if args.seconds.is_integer() else args.seconds,
        "requests": tally.requests,
        "submits": tally.submits,
        "next_requests": tally.next_requests,
        "p50_ms": _percentile(tally.submit_ms, 0.50),
        "p99_ms": _percentile(tally.submit_ms, 0.99),
        "lost": check["lost"],
        "duplicated": check["duplicated"],
        "errors": dict(sorted(tally.errors.items())),
        "database": database_vendor(env),
        "stored": len(tally.acknowledged),
        "double_clicks": tally.double_clicks,
        "unacknowledged": check["unacknowledged"],
        "check": check["detail"],
        "server": f"gunicorn gthread {args.server_workers}x{args.server_threads}",
        "pairs": study["pairs"],
        # The load generator shares the machine: what it and the server used,
        # and how busy the machine already was (other processes' share).
        "cpu_s": {"client": round(client_cpu_s, 1), "server": round(server_cpu_s, 1)},
        "load_before": round(load_before, 2),
    }
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
