"""Import a D4RL- or Minari-style HDF5 file as a behaviour dataset."""

from __future__ import annotations

from pathlib import Path

from django.conf import settings
from django.core.management.base import BaseCommand, CommandError


class Command(BaseCommand):
    help = (
        "Convert a D4RL-style or Minari-style HDF5 file into this project's "
        "dataset layout and register it so studies can use it."
    )

    def add_arguments(self, parser):
        parser.add_argument("src", type=Path)
        parser.add_argument(
            "--env", required=True, choices=["walker", "hopper", "humanoid"]
        )
        parser.add_argument("--name", required=True, help="dataset name (a slug)")

    def handle(self, *args, src, env, name, **options):
        from django.utils.text import slugify

        from annotation import services
        from annotation.models import BehaviourDataset
        from learning.datasets import DatasetError, import_dataset

        if slugify(name) != name:
            raise CommandError(
                f"--name must be a slug (letters, digits, -, _), got {name!r}"
            )
        if BehaviourDataset.objects.filter(name=name).exists():
            raise CommandError(f"a dataset named {name!r} exists already")
        # Checked before the file is opened. h5py never unpickles, and the
        # import reads only numeric arrays of the expected keys and widths.
        if not src.is_file():
            raise CommandError(f"{src}: no such file")
        limit = settings.ALIGNDIFF_MAX_UPLOAD_BYTES
        size = src.stat().st_size
        if size > limit:
            raise CommandError(
                f"{src}: {size} bytes is more than the limit of {limit} bytes "
                "(setting ALIGNDIFF_MAX_UPLOAD_BYTES)"
            )
        dst = Path(settings.DATASETS_ROOT) / f"{name}.h5"
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            data = import_dataset(src, dst, env=env)
        except DatasetError as exc:
            raise CommandError(str(exc)) from exc
        dataset = services.dataset_register_file(
            name=name, env=env, path=dst.name, data=data
        )
        self.stdout.write(
            self.style.SUCCESS(
                f"imported {data.n_steps} steps in {dataset.episodes_total} "
                f"episodes as {name}"
            )
        )
