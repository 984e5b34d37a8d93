"""Rebuild the files the demo ships (`annotation.demo_files`)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from django.core.management.base import BaseCommand, CommandError


class Command(BaseCommand):
    help = (
        "Generate the demo's dataset, train and evaluate the demo planner on it "
        "(about 80 minutes on two cores) and write annotation/demo_files/ with its "
        "manifest. --dataset reuses an already generated copy of the demo's "
        "dataset (the same plan), --work keeps the run folder to resume. "
        "--starts-only rewrites only the start states the playground and the "
        "questionnaire begin from, keeping the shipped models (about two minutes)."
    )

    def add_arguments(self, parser):
        parser.add_argument("--dataset", type=Path, help="the demo dataset, if made")
        parser.add_argument("--work", type=Path, help="run folder (default: temp)")
        parser.add_argument("--out", type=Path, help="default: annotation/demo_files")
        parser.add_argument("--workers", type=int, default=2)
        parser.add_argument(
            "--starts-only",
            action="store_true",
            help="regenerate the start episodes alone; models and run stay",
        )

    def handle(self, *args, dataset, work, out, workers, starts_only, **options):
        import torch

        from annotation.demo_files import (
            DEMO_FILES,
            DemoFilesError,
            build_demo_files,
            build_demo_starts,
        )

        torch.set_num_threads(max(workers, 1))
        work = work or Path(tempfile.mkdtemp(prefix="demo-files-"))
        self.stdout.write(f"run folder: {work}")
        if starts_only and dataset is not None:
            raise CommandError("--starts-only generates its episodes; drop --dataset")
        try:
            if starts_only:
                manifest = build_demo_starts(
                    out=out or DEMO_FILES, work=work, workers=workers
                )
            else:
                manifest = build_demo_files(
                    out=out or DEMO_FILES, work=work, dataset=dataset, workers=workers
                )
        except (ValueError, DemoFilesError) as error:
            raise CommandError(str(error)) from error
        summary = {
            "bytes": manifest["bytes"],
            "seconds": manifest["seconds"],
            "dataset_sha256": manifest["dataset"]["sha256"],
            "start_episodes": manifest["dataset"]["start_episodes"],
        }
        self.stdout.write(json.dumps(summary))
