"""Time Walker dataset generation and check its coverage.

    .venv/bin/python benchmarks/generate.py --steps 50000 --workers 2

Generates into a temporary directory (removed afterwards unless --keep) and
ends with one JSON line of figures.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from learning.coverage import coverage_report  # noqa: E402
from learning.generate import generate_dataset  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--env", default="walker")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episode-steps", type=int, default=500)
    parser.add_argument("--keep", action="store_true", help="keep the dataset")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args()

    directory = Path(tempfile.mkdtemp(prefix="aligndiff-generate-"))
    out_path = directory / f"{args.env}.h5"
    try:
        started = time.perf_counter()
        data = generate_dataset(
            args.env,
            total_steps=args.steps,
            out_path=out_path,
            workers=args.workers,
            seed=args.seed,
            episode_steps=args.episode_steps,
            progress=not args.no_progress,
        )
        seconds = time.perf_counter() - started
        report = coverage_report(data)
        print(report.format(), file=sys.stderr)
        histograms = list(report.histograms.values())
        figures = {
            "env": args.env,
            "steps": data.n_steps,
            "workers": args.workers,
            "cpus": os.cpu_count(),
            "seconds": round(seconds, 1),
            "steps_per_s": round(data.n_steps / seconds, 1),
            "steps_per_s_per_worker": round(data.n_steps / seconds / args.workers, 1),
            "coverage_passed": report.passed,
            "n_segments": report.n_segments,
            "speed_bins": histograms[0].fractions.round(4).tolist(),
            "height_bins": histograms[1].fractions.round(4).tolist(),
            "out_path": str(out_path) if args.keep else None,
        }
        print(json.dumps(figures))
    finally:
        if not args.keep:
            shutil.rmtree(directory, ignore_errors=True)


if __name__ == "__main__":
    main()
