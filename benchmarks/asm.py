"""How accurate is the attribute strength model on synthetic Walker labels, and
how many labels does active pair selection save?

1. Dataset: ``--dataset PATH``, else a 50,000-step Walker dataset generated
   once with `learning.data.generate` and cached at ``--cache`` (default
   ``/tmp/asm-bench/walker.h5``).
2. Pairs of 100-step segments drawn uniformly and labelled by the attribute
   scripts (`learning.labels.synthetic_labels`): a fixed held-out set (1,000 pairs)
   and a pool of 4,000; the training sets are the pool's first 800 / 1,600 /
   3,200 pairs (nested, as in the paper's appendix ablation).
3. One ensemble per training set (``--preset``, seed 0), scored on the
   held-out pairs at the end of training (``accuracy``) and at its best
   evaluation during training (``accuracy_best``, the paper's protocol).
4. labels_to_90: from a seed set of 50 pool pairs, rounds add 50 labels
   either uniformly at random or by ensemble disagreement
   (`learning.labels.active`, on speed and torso height), retraining from scratch
   each round, until the held-out accuracy at the end of training is >= 0.90
   on both speed and torso height; the median label count over
   ``--repeats`` seeds for each mode (null if it reached ``--max-labels``
   first), with every run's count in labels_to_90_runs.

Ends with one JSON line: accuracy, accuracy_best (fractions per training size
and attribute), train_seconds, labels_to_90 (+ _runs), label_curves, preset,
dataset and run details. About 20 minutes on 2 shared cores (1 torch thread).

    .venv/bin/python benchmarks/asm.py [--dataset var/datasets/walker-demo.h5]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learning.data.datasets import BehaviourData, load_dataset  # noqa: E402
from learning.labels.active import select_active_pairs  # noqa: E402
from learning.labels.pairs import FeedbackPairs  # noqa: E402
from learning.labels.synthetic_labels import label_segment_pairs, sample_segment_pairs  # noqa: E402
from learning.models.asm import ASM_PRESETS, observation_stats  # noqa: E402
from learning.models.train_asm import train_asm

SIZES = (800, 1600, 3200)
SCRIPTED = ("speed", "torso_height", "stride", "leg_preference")
TARGET_ATTRIBUTES = ("speed", "torso_height")
TARGET = 0.90


def dataset(args: argparse.Namespace) -> tuple[BehaviourData, str]:
    if args.dataset:
        return load_dataset(args.dataset, env="walker"), str(args.dataset)
    cache = Path(args.cache)
    if not cache.exists():
        from learning.data.generate import generate_dataset

        cache.parent.mkdir(parents=True, exist_ok=True)
        print(
            f"generating {args.steps} Walker steps into {cache} (cached)",
            file=sys.stderr,
        )
        generate_dataset("walker", total_steps=args.steps, out_path=cache, workers=2)
    return load_dataset(cache, env="walker"), str(cache)


def scripted_accuracy(accuracy: dict | None) -> dict[str, float | None]:
    accuracy = accuracy or {}
    return {name: accuracy.get(name) for name in SCRIPTED}


def reached(accuracy: dict) -> bool:
    return all((accuracy.get(name) or 0.0) >= TARGET for name in TARGET_ATTRIBUTES)


def median_count(counts: list[int | None]) -> float | None:
    """Median label count; a run that never reached the target counts as
    more than any other, and a median that falls on such a run is None."""
    if not counts:
        return None
    ordered = sorted(counts, key=lambda c: math.inf if c is None else c)
    middle = len(ordered) // 2
    if len(ordered) % 2:
        return ordered[middle]
    low, high = ordered[middle - 1], ordered[middle]
    return None if low is None or high is None else (low + high) / 2


def labels_to_target(
    mode: str,
    pool: FeedbackPairs,
    held_out: FeedbackPairs,
    stats: tuple[np.ndarray, np.ndarray],
    args: argparse.Namespace,
    seed: int,
) -> tuple[int | None, list[list]]:
    """Grow a labelled set round by round until the target accuracy is met.

    ``seed`` fixes the seed set, the uniform draws and the ensemble's seed,
    so both modes of one repeat start from the same labels and weights.
    """
    config = ASM_PRESETS[args.preset]
    rng = np.random.default_rng(seed + 17)
    order = rng.permutation(len(pool))
    labelled = np.zeros(len(pool), dtype=bool)
    labelled[order[: args.seed_labels]] = True
    curve: list[list] = []
    bar = tqdm(
        desc=f"labels to 90% ({mode}, seed {seed})", unit="round", file=sys.stderr
    )
    while True:
        asm = train_asm(
            config,
            obs_mean=stats[0],
            obs_std=stats[1],
            pairs=pool.subset(np.flatnonzero(labelled)),
            held_out=held_out,
            seed=seed,
            progress=False,
        )
        accuracy = asm.metrics["held_out_accuracy"]
        count = int(labelled.sum())
        curve.append([count, *(accuracy[name] for name in TARGET_ATTRIBUTES)])
        bar.update(1)
        bar.set_postfix(
            labels=count, **{n[:6]: f"{accuracy[n]:.3f}" for n in TARGET_ATTRIBUTES}
        )
        if reached(accuracy):
            bar.close()
            return count, curve
        remaining = np.flatnonzero(~labelled)
        if len(remaining) == 0 or count >= args.max_labels:
            bar.close()
            return None, curve
        step = min(args.round_labels, len(remaining))
        if mode == "uniform":
            new = rng.choice(remaining, size=step, replace=False)
        else:
            new = select_active_pairs(
                asm,
                pool.obs1,
                pool.obs2,
                step,
                attributes=TARGET_ATTRIBUTES,
                exclude=labelled,
            ).indices
        labelled[new] = True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--dataset", help="Walker behaviour dataset (default: generate)"
    )
    parser.add_argument("--cache", default="/tmp/asm-bench/walker.h5")
    parser.add_argument("--steps", type=int, default=50_000, help="steps to generate")
    parser.add_argument("--preset", default="cpu-demo", choices=sorted(ASM_PRESETS))
    parser.add_argument("--held-out", type=int, default=1000)
    parser.add_argument("--pool", type=int, default=4000)
    parser.add_argument("--seed-labels", type=int, default=50)
    parser.add_argument("--round-labels", type=int, default=50)
    parser.add_argument("--max-labels", type=int, default=1600)
    parser.add_argument(
        "--repeats", type=int, default=3, help="labels_to_90 runs (seeds) per mode"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--out", default="/tmp/asm-bench/runs", help="checkpoints and curves"
    )
    parser.add_argument("--skip-active", action="store_true", help="no labels_to_90")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (1: a shared 2-core machine runs far faster)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    started = time.perf_counter()
    data, dataset_name = dataset(args)
    stats = observation_stats(data.observations)
    held_out = label_segment_pairs(
        data, sample_segment_pairs(data, args.held_out, seed=args.seed + 1)
    )
    pool = label_segment_pairs(
        data, sample_segment_pairs(data, args.pool, seed=args.seed + 2)
    )

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    accuracy, accuracy_best, train_seconds = {}, {}, {}
    for size in SIZES:
        checkpoint = out / f"{args.preset}-{size}.pt"
        asm = train_asm(
            ASM_PRESETS[args.preset],
            obs_mean=stats[0],
            obs_std=stats[1],
            pairs=pool.subset(np.arange(size)),
            held_out=held_out,
            seed=args.seed,
            checkpoint_path=checkpoint,
            resume=False,
        )
        accuracy[str(size)] = scripted_accuracy(asm.metrics["held_out_accuracy"])
        accuracy_best[str(size)] = scripted_accuracy(
            asm.metrics["best_held_out_accuracy"]
        )
        train_seconds[str(size)] = round(asm.metrics["train_seconds"], 1)
        print(f"{size} labels: {accuracy[str(size)]}", file=sys.stderr)

    runs: dict[str, list[int | None]] = {"uniform": [], "active": []}
    curves: dict[str, list] = {"uniform": [], "active": []}
    if not args.skip_active:
        for repeat in range(args.repeats):
            for mode in ("uniform", "active"):
                count, curve = labels_to_target(
                    mode, pool, held_out, stats, args, seed=args.seed + repeat
                )
                runs[mode].append(count)
                curves[mode].append(curve)
                print(
                    f"seed {args.seed + repeat} {mode}: {count} labels", file=sys.stderr
                )
    labels_to_90 = {mode: median_count(counts) for mode, counts in runs.items()}

    decided = (held_out.labels != 0) & held_out.mask
    result = {
        "accuracy": accuracy,
        "accuracy_best": accuracy_best,
        "train_seconds": train_seconds,
        "labels_to_90": labels_to_90,  # median over the repeats
        "labels_to_90_runs": runs,  # one count per repeat (null: not reached)
        "label_curves": curves,  # per repeat: [labels, speed, torso_height] per round
        "preset": args.preset,
        "dataset": dataset_name,
        "dataset_steps": data.n_steps,
        "held_out_pairs": len(held_out),
        "held_out_decided": {
            name: int(decided[:, i].sum())
            for i, name in enumerate(held_out.attributes)
            if name in SCRIPTED
        },
        "seed": args.seed,
        "torch_threads": torch.get_num_threads(),
        "total_seconds": round(time.perf_counter() - started, 1),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
