"""Import a feedback HDF5 file (ours, or the authors' released feedback)."""

from __future__ import annotations

from pathlib import Path

from django.core.management.base import BaseCommand, CommandError


class Command(BaseCommand):
    help = (
        "Check a pairwise feedback HDF5 file (this project's export, or the "
        "authors' {task}_{syn|hum}_{train|eval}.hdf5 with pref, obs1, obs2) and "
        "store it beside a behaviour dataset, so that train_asm --feedback NAME "
        "(or the study page) can train an attribute model on it."
    )

    def add_arguments(self, parser):
        parser.add_argument("src", type=Path)
        parser.add_argument(
            "--dataset", required=True, help="the behaviour dataset it labels"
        )
        parser.add_argument(
            "--attributes",
            help="names of pref's columns in order, comma-separated (needed when "
            "the file names none, as the authors' files do)",
        )
        parser.add_argument(
            "--name", help="name to store it under (a slug; default: the file's)"
        )

    def handle(self, *args, src, dataset, attributes, name, **options):
        from django.utils.text import slugify

        from annotation import services
        from annotation.models import BehaviourDataset

        row = BehaviourDataset.objects.filter(name=dataset).first()
        if row is None:
            raise CommandError(f"no dataset named {dataset!r}")
        name = name or slugify(src.stem)
        try:
            imported = services.feedback_import(
                dataset=row, src=src, name=name, attributes=attributes
            )
        except services.ServiceError as exc:
            raise CommandError(str(exc)) from exc
        self.stdout.write(
            self.style.SUCCESS(
                f"imported {imported.pairs} pairs of {imported.segment_length}-step "
                f"segments ({', '.join(imported.attributes)}) as {name} of "
                f"dataset {row.name}; train with: manage.py train_asm --feedback "
                f"{name} --dataset {row.name}"
            )
        )
