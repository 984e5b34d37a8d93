"""From a noisy crowd to an attribute model: what do aggregation and exclusion
recover?

1. A fresh app (temporary var dir, migrations) holds a Walker study on a real
   behaviour dataset (``--dataset``, else one generated once and cached at
   ``--cache``): the app samples its pairs and computes their script values
   as for any study; the pair videos are marked rendered (nobody watches).
   The study asks for the scripted attributes only (speed, torso height,
   stride, leg preference), 120 label sets a worker, the study's default
   overlap (10% of pairs get three workers) and gold share (5%), as the
   paper's crowd did 120 labels a worker.
2. A simulated crowd labels it over HTTP, served by gunicorn as in
   production: each worker opens the study link, starts, consents, reads the
   instructions, and sends label sets through the API until its quota, as
   the page does. A worker answers from the pair's script values: for an
   attribute whose values differ by d (in units of the attribute's Equal
   threshold), it says Left with probability sigmoid((d - 1) / T), Right with
   sigmoid((-d - 1) / T), Equal otherwise: a Bradley-Terry choice with ties
   at temperature T. The kinds (``--mix``, shares summing to 1):
   careful (T = 0.3), careless (T = 1.5), spammer (uniform answers),
   equal (always Equal) and fast (uniform answers sent within a second of
   the pair, which the app flags as too fast). Default:
   careful 0.6, careless 0.2, spammer 0.1, equal 0.05, fast 0.05.
3. Training sets, each from the app's own services: the clean crowd (the
   same label sets, every one answered as a careful worker would), all
   labels, majority vote, Dawid-Skene; each also after the quality
   dashboard's exclusion (gold accuracy below 60% among workers with six or
   more gold judgements, the dashboard's defaults).
4. One attribute model per training set (``--preset``, seed 0), scored
   against the scripts on 1,000 held-out script-labelled pairs of the same
   dataset, at the end of training.

Spammer detection: the workers the exclusion removed against the spammers,
always-Equal and fast workers (careless ones give information and should
stay): precision and recall.

Ends with one JSON line: mix, workers, labels (label sets collected),
accuracy (per training set and attribute), ratio_to_clean (speed and torso
height of each training set over the clean crowd's), best and best_excluded
(the training set whose lower of the two ratios is highest, of all and of
those after the exclusion), training_labels, gold_pairs, spammer_detection,
train_seconds, seconds. About 15 minutes on 2 cores with a cached
dataset (generating the 50,000-step dataset adds about as much again).

    .venv/bin/python benchmarks/crowd.py [--workers 20 --mix careful=0.6,careless=0.2,spammer=0.1,equal=0.05,fast=0.05]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import random
import secrets
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._server import app_env, django_call, migrate, wsgi_server  # noqa: E402

SCRIPTED = ("speed", "torso_height", "stride", "leg_preference")
TARGETS = ("speed", "torso_height")
KINDS = ("careful", "careless", "spammer", "equal", "fast")
# The workers that give no information: the exclusion should find these.
UNINFORMATIVE = ("spammer", "equal", "fast")
TEMPERATURE = {"careful": 0.3, "careless": 1.5}
DEFAULT_MIX = {
    "careful": 0.6,
    "careless": 0.2,
    "spammer": 0.1,
    "equal": 0.05,
    "fast": 0.05,
}
# The quality dashboard's defaults (annotation/views/admin_pages.py).
MIN_GOLD_ACCURACY = 0.6
HELD_OUT = 1000
CHOICES = ("left", "equal", "right")


def parse_mix(text: str) -> dict[str, float]:
    mix = dict.fromkeys(KINDS, 0.0)
    for part in text.split(","):
        name, _, value = part.partition("=")
        if name.strip() not in mix:
            raise ValueError(
                f"--mix: unknown kind {name!r}; kinds are {', '.join(KINDS)}"
            )
        try:
            mix[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--mix: {name}={value!r} is not a share") from None
    if any(v < 0 for v in mix.values()) or not math.isclose(sum(mix.values()), 1.0):
        raise ValueError(f"--mix: shares must be >= 0 and sum to 1, got {mix}")
    return mix


def worker_kinds(mix: dict[str, float], n: int) -> list[str]:
    """``n`` kinds in the mix's proportions (largest remainders), in order."""
    exact = {k: mix[k] * n for k in KINDS}
    counts = {k: int(math.floor(v)) for k, v in exact.items()}
    for k in sorted(KINDS, key=lambda k: exact[k] - counts[k], reverse=True):
        if sum(counts.values()) >= n:
            break
        counts[k] += 1
    return [k for k in KINDS for _ in range(counts[k])]


def answer(kind: str, first: float, second: float, threshold: float, rng) -> str:
    """Which of the two segments (first, second) a worker of ``kind`` says
    shows the attribute more strongly: "first", "equal" or "second"."""
    if kind in ("spammer", "fast"):
        return rng.choice(("first", "equal", "second"))
    if kind == "equal":
        return "equal"
    d = (first - second) / threshold
    t = TEMPERATURE[kind]
    p_first = 1 / (1 + math.exp(-(d - 1) / t))
    p_second = 1 / (1 + math.exp(-(-d - 1) / t))
    u = rng.random()
    return "first" if u < p_first else "second" if u < p_first + p_second else "equal"


def label_set(kind: str, synthetic: dict, thresholds: dict, rng) -> dict[str, str]:
    """A label set in segment order: attribute -> first / equal / second."""
    return {
        name: answer(
            kind,
            synthetic["first"][name],
            synthetic["second"][name],
            thresholds[name],
            rng,
        )
        for name in thresholds
    }


# --- in the Django child (see benchmarks/_server.py) ------------------------


def study_setup(
    *,
    dataset_path: str,
    workers: int,
    labels_per_worker: int,
    overlap: float,
    seed: int,
    n_pairs: int | None = None,
    gold_rate: float = 0.05,
) -> dict:
    """A Walker study on the dataset, its videos marked rendered; what the
    simulated workers need to answer (the pairs' script values by video)."""
    from annotation import services
    from annotation.models import Video
    from learning.data.attributes import get_attribute
    from learning.data.datasets import load_dataset

    data = load_dataset(dataset_path, env="walker")
    dataset = services.dataset_register_file(
        name=f"crowd-{secrets.token_hex(3)}", env="walker", path=dataset_path, data=data
    )
    attributes = [
        a for a in services.default_attributes("walker") if a["name"] in SCRIPTED
    ]
    # Enough pairs that nobody runs out: overlap pairs take three workers.
    n_pairs = n_pairs or workers * labels_per_worker + 50
    study = services.study_create(
        name="Simulated crowd",
        dataset=dataset,
        n_pairs=n_pairs,
        initial_pairs=n_pairs,
        attributes=attributes,
        labels_per_worker=labels_per_worker,
        overlap=overlap,
        gold_rate=gold_rate,
        seed=seed,
    )
    oracle = {}
    for pair in study.pairs.select_related("video", "video_swapped"):
        for video, swapped in ((pair.video, False), (pair.video_swapped, True)):
            Video.objects.filter(pk=video.pk).update(
                status=Video.Status.READY, file=f"videos/crowd-{video.pk}.mp4"
            )
            oracle[Video.url_of(f"videos/crowd-{video.pk}.mp4")] = {
                "synthetic": pair.synthetic,
                "swapped": swapped,
            }
    thresholds = {n: get_attribute("walker", n).threshold for n in SCRIPTED}
    return {
        "study": study.pk,
        "code": study.code,
        "pairs": study.pairs.count(),
        "oracle": oracle,
        "thresholds": thresholds,
    }


def training_sets(
    *, study: int, out_dir: str, kinds: dict[str, str], seed: int
) -> dict:
    """Every training set as an .npz file, and the exclusion's detection."""
    from annotation import export, services
    from annotation.models import Pair, Participation, Study
    from learning.data.attributes import get_attribute

    study = Study.objects.get(pk=study)
    out = Path(out_dir)
    files, sizes = {}, {}

    def save(name: str, pairs) -> None:
        path = out / f"{name}.npz"
        np.savez(
            path,
            obs1=pairs.obs1,
            obs2=pairs.obs2,
            labels=pairs.labels,
            attributes=np.array(pairs.attributes),
        )
        files[name], sizes[name] = str(path), len(pairs)

    # The clean crowd: the same label sets, each answered as a careful worker.
    everything = services.study_feedback_pairs(study=study, include_excluded=True)
    rows = export.feedback_rows(study=study, include_excluded=True)
    synthetic = dict(study.pairs.values_list("pk", "synthetic"))
    thresholds = {
        n: get_attribute("walker", n).threshold for n in everything.attributes
    }
    rng = random.Random(seed)
    sign = {"first": 1, "equal": 0, "second": -1}  # FeedbackPairs: +1 first stronger
    clean = np.array(
        [
            [
                sign[label_set("careful", synthetic[r["pair_id"]], thresholds, rng)[n]]
                for n in everything.attributes
            ]
            for r in rows
        ],
        dtype=np.int8,
    )
    save("clean_crowd", dataclasses.replace(everything, labels=clean))
    save("all_labels", everything)
    for aggregation in ("majority", "dawid_skene"):
        save(
            aggregation,
            services.study_feedback_pairs(
                study=study, include_excluded=True, aggregation=aggregation
            ),
        )
    excluded = services.workers_exclude_below(
        study=study, min_gold_accuracy=MIN_GOLD_ACCURACY
    )
    for aggregation in ("all", "majority", "dawid_skene"):
        name = "excluded" if aggregation == "all" else f"{aggregation}_excluded"
        save(
            name,
            services.study_feedback_pairs(
                study=study, include_excluded=False, aggregation=aggregation
            ),
        )
    pid_of = dict(
        Participation.objects.filter(study=study).values_list("pk", "prolific_pid")
    )
    removed = {pid_of[p.pk] for p in excluded}
    bad = {pid for pid, kind in kinds.items() if kind in UNINFORMATIVE}
    hit = len(removed & bad)
    gold_pairs = Pair.objects.filter(study=study, is_gold=True).count()
    return {
        "files": files,
        "sizes": sizes,
        "label_sets": len(rows),
        "gold_pairs": gold_pairs,
        "excluded": sorted(removed),
        "spammer_detection": {
            "precision": hit / len(removed) if removed else None,
            "recall": hit / len(bad) if bad else None,
            "excluded": len(removed),
            "uninformative": len(bad),
        },
    }


# --- the crowd, over HTTP -----------------------------------------------------


@dataclass
class Worker:
    pid: str
    kind: str


def worker_run(
    base: str, code: str, worker: Worker, setup: dict, seed: int, tally
) -> int:
    """One simulated worker labels until its quota; label sets stored."""
    from benchmarks.annotate_load import Browser

    host, port = base.split("//")[1].split(":")
    browser = Browser(host, int(port), tally)
    rng = random.Random(f"{seed}-{worker.pid}")
    browser.join(code, {"PROLIFIC_PID": worker.pid})
    stored = 0
    status, data, _ = browser.request("GET", f"/s/{code}/api/next")
    payload = json.loads(data)
    while payload.get("assignment"):
        assignment = payload["assignment"]
        truth = setup["oracle"][assignment["video_url"]]
        by_segment = label_set(
            worker.kind, truth["synthetic"], setup["thresholds"], rng
        )
        # The video shows the first segment on the left unless it is swapped.
        screen = {
            "first": "right" if truth["swapped"] else "left",
            "second": "left" if truth["swapped"] else "right",
            "equal": "equal",
        }
        body = json.dumps(
            {
                "assignment": assignment["id"],
                "labels": {n: screen[v] for n, v in by_segment.items()},
                "submit_token": secrets.token_urlsafe(16),
                "time_on_task_ms": rng.randint(200, 900)
                if worker.kind == "fast"
                else rng.randint(6_000, 15_000),
            }
        ).encode()
        status, payload, _ = browser.submit(code, body)
        if status not in (200, 201):
            raise RuntimeError(f"{worker.pid}: submit {status} {payload}")
        stored += 1
        if payload.get("finished"):
            break
        payload = payload.get("next") or {}
    browser.close()
    return stored


def crowd_label(
    base: str,
    code: str,
    workers: list[Worker],
    setup: dict,
    seed: int,
    concurrency: int = 8,
) -> int:
    from tqdm import tqdm

    from benchmarks.annotate_load import Tally

    tally = Tally()
    results: list[int] = []
    errors: list[BaseException] = []
    queue = list(workers)
    lock = threading.Lock()
    bar = tqdm(total=len(workers), desc="workers", unit="worker", file=sys.stderr)

    def loop() -> None:
        while True:
            with lock:
                if not queue or errors:
                    return
                worker = queue.pop(0)
            try:
                n = worker_run(base, code, worker, setup, seed, tally)
            except BaseException as exc:  # noqa: BLE001 - reported below
                with lock:
                    errors.append(exc)
                return
            with lock:
                results.append(n)
                bar.update(1)

    threads = [threading.Thread(target=loop) for _ in range(concurrency)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    bar.close()
    if errors:
        raise errors[0]
    return sum(results)


# --- training and scoring -----------------------------------------------------


def dataset(args) -> Path:
    """--dataset, else the attribute-model benchmark's cached Walker dataset
    (generated there once)."""
    from benchmarks.asm import dataset as asm_dataset

    return Path(asm_dataset(args)[1]).resolve()


def score(files: dict[str, str], dataset_path: Path, args) -> dict:

    import torch

    from learning.data.datasets import load_dataset
    from learning.labels.pairs import FeedbackPairs
    from learning.labels.synthetic_labels import synthetic_feedback
    from learning.models.asm import ASM_PRESETS, observation_stats
    from learning.models.train_asm import train_asm

    torch.set_num_threads(args.threads)
    data = load_dataset(dataset_path, env="walker")
    held_out = synthetic_feedback(
        data, HELD_OUT, length=100, seed=10_000 + args.seed, progress=False
    )
    keep = [held_out.attributes.index(n) for n in SCRIPTED]
    held_out = FeedbackPairs(
        obs1=held_out.obs1,
        obs2=held_out.obs2,
        labels=held_out.labels[:, keep],
        mask=held_out.mask[:, keep],
        attributes=SCRIPTED,
    )
    mean, std = observation_stats(data.observations)
    config = ASM_PRESETS[args.preset]
    if args.asm_steps:
        config = dataclasses.replace(config, steps=args.asm_steps)
    accuracy, seconds = {}, {}
    for name, path in files.items():
        saved = np.load(path)
        pairs = FeedbackPairs(
            obs1=saved["obs1"],
            obs2=saved["obs2"],
            labels=saved["labels"],
            mask=np.ones_like(saved["labels"], dtype=bool),
            attributes=tuple(str(a) for a in saved["attributes"]),
        )
        print(f"training on {name}: {len(pairs)} pairs", file=sys.stderr)
        started = time.perf_counter()
        asm = train_asm(
            config,
            obs_mean=mean,
            obs_std=std,
            pairs=pairs,
            held_out=held_out,
            seed=0,
            progress=True,
        )
        seconds[name] = round(time.perf_counter() - started, 1)
        accuracy[name] = {n: asm.metrics["held_out_accuracy"].get(n) for n in SCRIPTED}
    return {"accuracy": accuracy, "train_seconds": seconds}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=20)
    parser.add_argument("--labels-per-worker", type=int, default=120)
    parser.add_argument("--overlap", type=float, default=0.1)
    parser.add_argument(
        "--mix", default=",".join(f"{k}={v}" for k, v in DEFAULT_MIX.items())
    )
    parser.add_argument("--dataset", help="a Walker dataset file (else generated)")
    parser.add_argument("--cache", default="/tmp/asm-bench/walker.h5")
    parser.add_argument("--steps", type=int, default=50_000, help="steps to generate")
    parser.add_argument("--preset", default="cpu-demo")
    parser.add_argument(
        "--asm-steps", type=int, default=0, help="training steps (0: the preset's)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (one is fastest on 2 cores)",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        mix = parse_mix(args.mix)
    except ValueError as exc:
        parser.error(str(exc))
    if args.workers < 1 or args.labels_per_worker < 1:
        parser.error("--workers and --labels-per-worker must be at least 1")
    started = time.perf_counter()
    path = dataset(args)
    workers = [
        Worker(pid=f"{kind}-{i:03d}", kind=kind)
        for i, kind in enumerate(worker_kinds(mix, args.workers))
    ]
    with tempfile.TemporaryDirectory(prefix="aligndiff-crowd-") as var_dir:
        # The whole crowd comes from one address: no entry limit for it.
        env = app_env(Path(var_dir), ALIGNDIFF_JOIN_RATE="1000000/m")
        print("[crowd] migrating and making the study", file=sys.stderr)
        migrate(env)
        setup = django_call(
            Path(__file__),
            "study_setup",
            env=env,
            dataset_path=str(path),
            workers=args.workers,
            labels_per_worker=args.labels_per_worker,
            overlap=args.overlap,
            seed=args.seed,
        )
        with wsgi_server(env, workers=2, threads=1) as base_url:
            labels = crowd_label(base_url, setup["code"], workers, setup, args.seed)
        print(
            f"[crowd] {labels} label sets stored; building training sets",
            file=sys.stderr,
        )
        sets = django_call(
            Path(__file__),
            "training_sets",
            env=env,
            study=setup["study"],
            out_dir=var_dir,
            kinds={w.pid: w.kind for w in workers},
            seed=args.seed,
        )
        scored = score(sets["files"], path, args)
    clean = scored["accuracy"]["clean_crowd"]
    ratio = {
        name: {
            n: (acc[n] / clean[n]) if acc[n] is not None and clean[n] else None
            for n in TARGETS
        }
        for name, acc in scored["accuracy"].items()
    }
    recovered = {
        name: min(r.values())
        for name, r in ratio.items()
        if name != "clean_crowd" and None not in r.values()
    }

    def best_of(names) -> dict:
        names = [n for n in names if n in recovered]
        best = max(names, key=recovered.get) if names else None
        return {"training_set": best, "min_ratio_speed_torso": recovered.get(best)}

    result = {
        "mix": mix,
        "workers": args.workers,
        "labels": labels,
        "accuracy": scored["accuracy"],
        "ratio_to_clean": ratio,
        "best": best_of(recovered),
        "best_excluded": best_of(n for n in recovered if n.endswith("excluded")),
        "training_labels": sets["sizes"],
        "gold_pairs": sets["gold_pairs"],
        "spammer_detection": sets["spammer_detection"],
        "train_seconds": scored["train_seconds"],
        "preset": args.preset,
        "dataset": str(path),
        "seconds": round(time.perf_counter() - started, 1),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    main()
