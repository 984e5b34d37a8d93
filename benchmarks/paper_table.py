"""The paper's Table 1 from finished evaluation runs, one run per robot.

Reads each RUN's ``results.json`` (the work folder of ``manage.py
evaluate``) and prints, per robot and algorithm, the MAE area in our units and
the authors' (`learning.evaluation.trials.mae_area_authors`) under the
attribute-model judge, the same under the script judge, the share of trials
ended fallen and the training budget, beside the paper's figure; then, per
robot, AlignDiff's ratio to the best baseline under each judge and unit, and
the run's seed set (figures to report come from reporting seeds). Ends with
one JSON line:

    {"walker": {"AlignDiff": {"area_ours": ..., "area_authors": ...,
                "area_scripts": ..., "area_scripts_authors": ...,
                "fall_share": ..., "train_seconds": ..., "train_steps": ...,
                "paper": ...}, "GC": {...}, ...},
     "hopper": {...}, "humanoid": {...},
     "summary": {"walker": {"run": ..., "seed_set": ..., "seeds": [...],
                 "ratio_authors": ..., "ratio_scripts_authors": ..., ...}}}

    .venv/bin/python benchmarks/paper_table.py var/media/jobs/<walker job> var/media/jobs/<hopper job>
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learning.evaluation.paper import paper_area  # noqa: E402
from learning.evaluation.seeds import seed_set  # noqa: E402

ALGORITHM = "AlignDiff"
# result name -> the table row's mean field
AREAS = {
    "area_ours": "asm_mean",
    "area_authors": "asm_authors_mean",
    "area_scripts": "script_mean",
    "area_scripts_authors": "script_authors_mean",
}


def _rounded(value: float | None, digits: int = 4) -> float | None:
    return None if value is None else round(float(value), digits)


def load_run(folder: Path) -> dict:
    path = folder / "results.json"
    if not path.is_file():
        raise SystemExit(
            f"{path} is missing: give the folders of finished evaluation runs"
        )
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise SystemExit(f"{path} is not JSON: {error}") from None


def robot_table(results: dict, *, labels: str) -> dict[str, dict]:
    """algorithm -> its figures, from one run's results."""
    table = {}
    for row in results["table"]:
        name = row["algorithm"]
        paper = paper_area(results["env"], name, labels=labels)
        table[name] = {
            **{key: _rounded(row.get(field)) for key, field in AREAS.items()},
            "fall_share": _rounded(row.get("fallen_share")),
            "train_seconds": row.get("train_seconds"),
            "train_steps": row.get("train_steps"),
            "paper": None if paper is None else paper[0],
        }
    return table


def ratios(table: dict[str, dict]) -> dict[str, float | None]:
    """AlignDiff's area over the best baseline's, per area kind."""
    out: dict[str, float | None] = {}
    for key in AREAS:
        ours = table.get(ALGORITHM, {}).get(key)
        others = [
            row[key]
            for name, row in table.items()
            if name != ALGORITHM and row.get(key) is not None
        ]
        ratio_key = "ratio" + key.removeprefix("area")
        out[ratio_key] = (
            None
            if ours is None or not others or max(others) <= 0
            else round(ours / max(others), 3)
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN")
    parser.add_argument(
        "--labels",
        default="synthetic",
        choices=["synthetic", "human"],
        help="which of the paper's rows to put beside ours",
    )
    args = parser.parse_args()
    out: dict[str, dict] = {}
    summary: dict[str, dict] = {}
    for folder in args.runs:
        results = load_run(folder)
        env = results["env"]
        if env in out:
            raise SystemExit(
                f"two runs on {env}: {summary[env]['run']} and {folder}; give one per robot"
            )
        table = robot_table(results, labels=args.labels)
        out[env] = table
        seeds = results["spec"]["seeds"]
        summary[env] = {
            "run": str(folder),
            "seeds": seeds,
            "seed_set": results.get("seed_set") or seed_set(seeds),
            "trials_per_seed": results["spec"]["n_trials"],
            **ratios(table),
        }
        print(f"{env} ({summary[env]['seed_set']} seeds {seeds}):")
        for name, row in table.items():
            print(
                f"  {name:10s} ours {row['area_ours']}  authors' {row['area_authors']}"
                f"  scripts {row['area_scripts']} / {row['area_scripts_authors']}"
                f"  paper {row['paper']}  fallen {row['fall_share']}"
                f"  trained {row['train_seconds']} s, {row['train_steps']} steps"
            )
    print(json.dumps({**out, "summary": summary}))


if __name__ == "__main__":
    main()
