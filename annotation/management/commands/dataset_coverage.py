"""Print a dataset's speed and torso-height histograms; fail when short."""

from __future__ import annotations

from pathlib import Path

from django.core.management.base import BaseCommand, CommandError


class Command(BaseCommand):
    help = (
        "Histograms of mean forward speed and torso height over 100-step "
        "segments; exits non-zero when a bin of the target ranges is under 2%."
    )

    def add_arguments(self, parser):
        parser.add_argument("path", type=Path)
        parser.add_argument("--segment-length", type=int, default=100)

    def handle(self, *args, path, segment_length, **options):
        from learning.data.coverage import coverage_report
        from learning.data.datasets import DatasetError, load_dataset

        try:
            data = load_dataset(path)
        except DatasetError as exc:
            raise CommandError(str(exc)) from exc
        report = coverage_report(data, segment_length=segment_length)
        self.stdout.write(report.format())
        if not report.passed:
            raise CommandError("coverage target missed: " + "; ".join(report.failures))
        self.stdout.write(self.style.SUCCESS("coverage target met"))
