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
        "dataset (the same plan), --work keeps the run folder to resume."
    )

    def add_arguments(self, parser):
        parser.add_argument("--dataset", type=Path, help="the demo dataset, if made")
        parser.add_argument("--work", type=Path, help="run folder (default: temp)")
        parser.add_argument("--out", type=Path, help="default: annotation/demo_files")
        parser.add_argument("--workers", type=int, default=2)

    def handle(self, *args, dataset, work, out, workers, **options):
        import torch

        from annotation.demo_files import DEMO_FILES, build_demo_files

        torch.set_num_threads(max(workers, 1))
        work = work or Path(tempfile.mkdtemp(prefix="demo-files-"))
        self.stdout.write(f"run folder: {work}")
        try:
            manifest = build_demo_files(
                out=out or DEMO_FILES, work=work, dataset=dataset, workers=workers
            )
        except ValueError as error:
            raise CommandError(str(error)) from error
        summary = {
            "bytes": manifest["bytes"],
            "seconds": manifest["seconds"],
            "dataset_sha256": manifest["dataset"]["sha256"],
        }
        self.stdout.write(json.dumps(summary))
