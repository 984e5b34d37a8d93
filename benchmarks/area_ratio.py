"""AlignDiff's MAE area against the best baseline's, with a paired bootstrap.

Reads a finished ``evaluate`` run (its ``results.json`` and ``trials/``) and,
for each judge, prints every algorithm's area, the ratio of AlignDiff's area
to the best baseline's and that ratio's 95% interval over trials resampled
with replacement, and the two algorithms' mean error per attribute over the
trials that ask for it. Trials are paired: every algorithm of a seed runs the
same initial states, targets and masks, so one resample draws the same trials
for both. The last line is one JSON object.

``--against OTHER`` also sets the run's AlignDiff beside another run's on
the same seeds and trials (another planner setting on the same trained
models, ``evaluate --reuse-models``): their area ratio, its paired interval
and the share of resamples where this run's is the larger, which says
whether a setting's gain is more than the planner's noise.

    python benchmarks/area_ratio.py var/media/jobs/<job> [--target 1.3]
    python benchmarks/area_ratio.py var/media/jobs/<job> --against var/media/jobs/<other>
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")  # learning imports MuJoCo, as manage.py

from learning.evaluation.trials import mae_area  # noqa: E402

ALGORITHM = "AlignDiff"


def load_trials(run: Path, algorithm: str, seeds: list[int]) -> dict:
    """One algorithm's per-trial MAEs per judge and its targets, seeds joined."""
    maes: dict[str, list] = {}
    exhibited: dict[str, list] = {}
    targets, masks = [], []
    for seed in seeds:
        path = run / "trials" / f"{algorithm}-seed{seed}.json"
        if not path.exists():
            raise ValueError(f"{path} is missing: is the run finished?")
        record = json.loads(path.read_text())
        for judge, values in record["maes"].items():
            maes.setdefault(judge, []).extend(values)
        for judge, values in record.get("exhibited", {}).items():
            exhibited.setdefault(judge, []).extend(values)
        targets.extend(record["targets"])
        masks.extend(record["masks"])
    return {
        "maes": {judge: np.asarray(v, dtype=float) for judge, v in maes.items()},
        "exhibited": {
            judge: np.asarray(v, dtype=float) for judge, v in exhibited.items()
        },
        "targets": np.asarray(targets, dtype=float),
        "masks": np.asarray(masks, dtype=bool),
    }


def attribute_errors(trials: dict, judge: str, attributes: list[str]) -> dict:
    """Mean |exhibited - target| per attribute over the trials that mask it in."""
    exhibited = trials["exhibited"].get(judge)
    if exhibited is None or exhibited.shape != trials["targets"].shape:
        return {}
    errors = np.abs(exhibited - trials["targets"])
    figures = {}
    for i, name in enumerate(attributes):
        chosen = trials["masks"][:, i] & np.isfinite(errors[:, i])
        if chosen.any():
            figures[name] = round(float(errors[chosen, i].mean()), 3)
    return figures


def _results(run: Path) -> dict:
    results_path = run / "results.json"
    if not results_path.exists():
        raise ValueError(f"{results_path} is missing: is {run} an evaluate run?")
    return json.loads(results_path.read_text())


def _paired(ours: dict, other: dict) -> bool:
    return (
        ours["targets"].shape == other["targets"].shape
        and np.allclose(ours["targets"], other["targets"])
        and np.array_equal(ours["masks"], other["masks"])
    )


def _ratios(mine, theirs, thresholds, draws) -> np.ndarray:
    """The area ratio of every bootstrap resample (rows of ``draws``)."""
    return np.array(
        [mae_area(mine[i], thresholds) / mae_area(theirs[i], thresholds) for i in draws]
    )


def measure_against(
    run: Path, other: Path, *, resamples: int = 2000, seed: int = 0
) -> dict:
    """AlignDiff of ``run`` against AlignDiff of ``other`` on the same trials."""
    results, theirs_results = _results(run), _results(other)
    seeds = list(results["spec"]["seeds"])
    if list(theirs_results["spec"]["seeds"]) != seeds:
        raise ValueError(
            f"{other} ran seeds {theirs_results['spec']['seeds']}, {run} ran {seeds}"
        )
    thresholds = np.asarray(results["thresholds"], dtype=float)
    ours, theirs = (load_trials(r, ALGORITHM, seeds) for r in (run, other))
    if not _paired(ours, theirs):
        raise ValueError(f"{other}'s trials are not {run}'s: cannot pair")
    draws = np.random.default_rng(seed).integers(
        0, len(ours["targets"]), size=(resamples, len(ours["targets"]))
    )
    figures = {"other": str(other)}
    for judge in ours["maes"]:
        mine, their = ours["maes"][judge], theirs["maes"][judge]
        ratios = _ratios(mine, their, thresholds, draws)
        low, high = np.percentile(ratios, [2.5, 97.5])
        area, other_area = mae_area(mine, thresholds), mae_area(their, thresholds)
        figures[judge] = {
            "area": round(area, 4),
            "other_area": round(other_area, 4),
            "ratio": round(area / other_area, 3),
            "ratio_95": [round(float(low), 3), round(float(high), 3)],
            "share_above_one": round(float((ratios > 1).mean()), 3),
            "lower_mae_share": round(float((mine < their).mean()), 3),
        }
    return figures


def measure(run: Path, *, target: float = 1.3, resamples: int = 2000, seed: int = 0):
    """The figures for one finished run; ValueError names what is wrong with it."""
    results = _results(run)
    thresholds = np.asarray(results["thresholds"], dtype=float)
    seeds = list(results["spec"]["seeds"])
    algorithms = list(results["spec"]["algorithms"])
    attributes = list(results.get("attributes", []))
    if ALGORITHM not in algorithms or len(algorithms) < 2:
        raise ValueError(f"the run needs {ALGORITHM} and a baseline, has {algorithms}")
    trials = {name: load_trials(run, name, seeds) for name in algorithms}
    ours = trials[ALGORITHM]
    for name, other in trials.items():
        if not _paired(ours, other):
            raise ValueError(f"{name}'s trials are not {ALGORITHM}'s: cannot pair")
    rng = np.random.default_rng(seed)
    n = len(ours["targets"])
    draws = rng.integers(0, n, size=(resamples, n))
    figures = {"run": str(run), "trials": n, "target": target}
    for judge in ours["maes"]:
        areas = {
            name: round(mae_area(t["maes"][judge], thresholds), 4)
            for name, t in trials.items()
        }
        best = max((a, name) for name, a in areas.items() if name != ALGORITHM)[1]
        mine, theirs = ours["maes"][judge], trials[best]["maes"][judge]
        ratios = _ratios(mine, theirs, thresholds, draws)
        low, high = np.percentile(ratios, [2.5, 97.5])
        figures[judge] = {
            "areas": areas,
            "best_baseline": best,
            "ratio": round(areas[ALGORITHM] / areas[best], 3),
            "ratio_95": [round(float(low), 3), round(float(high), 3)],
            "share_at_target": round(float((ratios >= target).mean()), 3),
            "lower_mae_share": round(float((mine < theirs).mean()), 3),
            "attribute_mae": {
                name: errors
                for name in (ALGORITHM, best)
                if (errors := attribute_errors(trials[name], judge, attributes))
            },
        }
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="the evaluate run's folder")
    parser.add_argument("--target", type=float, default=1.3, help="ratio to test")
    parser.add_argument("--resamples", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--against", type=Path, help="another run on the same trials: AlignDiff vs its"
    )
    args = parser.parse_args()
    try:
        figures = measure(
            args.run, target=args.target, resamples=args.resamples, seed=args.seed
        )
        if args.against:
            figures["against"] = measure_against(
                args.run, args.against, resamples=args.resamples, seed=args.seed
            )
    except ValueError as error:
        raise SystemExit(str(error)) from None
    for key, value in figures.items():
        if isinstance(value, dict):
            print(key, value, flush=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
