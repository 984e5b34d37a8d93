"""Import a D4RL-, Minari- or authors'-layout HDF5 file as a behaviour dataset."""

from __future__ import annotations

from pathlib import Path

from django.conf import settings
from django.core.management.base import BaseCommand, CommandError

# Every environment a dataset may be for (learning.data.datasets.dataset_envs).
ENVS = ("walker", "hopper", "humanoid", "gym-hopper", "gym-humanoid")


class Command(BaseCommand):
    help = (
        "Convert a D4RL-style, Minari-style or AlignDiff-authors HDF5 file "
        "(observations, actions, optional terminals, Walker's states, Humanoid's "
        "qpos/qvel) into this project's dataset layout and register it so "
        "studies can use it. The authors' Hopper and Humanoid are gym robots: "
        "import them with --env gym-hopper / gym-humanoid. --strengths adds the "
        "authors' relabelled strengths ({task}_{label}.hdf5) of the same file."
    )

    def add_arguments(self, parser):
        parser.add_argument("src", type=Path)
        parser.add_argument("--env", required=True, choices=ENVS)
        parser.add_argument("--name", required=True, help="dataset name (a slug)")
        parser.add_argument(
            "--episode-steps",
            type=int,
            help="episode length of an authors' file without terminals "
            "(default: theirs, 500 for Hopper and 1000 for the others)",
        )
        parser.add_argument(
            "--strengths",
            type=Path,
            help="the authors' attr_strength/attr_indices file for this dataset",
        )
        parser.add_argument(
            "--attributes",
            help="names of the strength file's columns, comma-separated",
        )
        parser.add_argument(
            "--horizon",
            type=int,
            help="window length of the strength file (default: 32 Walker, 100 else)",
        )

    def handle(
        self,
        *args,
        src,
        env,
        name,
        episode_steps,
        strengths,
        attributes,
        horizon,
        **options,
    ):
        from django.utils.text import slugify

        from annotation import services
        from annotation.models import BehaviourDataset
        from learning.data.datasets import DatasetError, import_dataset
        from learning.models.relabel import (
            load_authors_strengths,
            save_strengths,
            strengths_path,
        )

        strengths = None if strengths is None else Path(strengths)
        if slugify(name) != name:
            raise CommandError(
                f"--name must be a slug (letters, digits, -, _), got {name!r}"
            )
        if BehaviourDataset.objects.filter(name=name).exists():
            raise CommandError(f"a dataset named {name!r} exists already")
        names = [a.strip() for a in (attributes or "").split(",") if a.strip()]
        if strengths is not None and not names:
            raise CommandError("--strengths needs --attributes (the file names none)")
        # Checked before the file is opened. h5py never unpickles, and the
        # import reads only numeric arrays of the expected keys and widths.
        limit = settings.ALIGNDIFF_MAX_UPLOAD_BYTES
        for path in (src, strengths):
            if path is None:
                continue
            if not path.is_file():
                raise CommandError(f"{path}: no such file")
            size = path.stat().st_size
            if size > limit:
                raise CommandError(
                    f"{path}: {size} bytes is more than the limit of {limit} bytes "
                    "(setting ALIGNDIFF_MAX_UPLOAD_BYTES)"
                )
        dst = Path(settings.DATASETS_ROOT) / f"{name}.h5"
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            data = import_dataset(src, dst, env=env, episode_steps=episode_steps)
            labels = None
            if strengths is not None:
                labels = load_authors_strengths(
                    strengths, data, attributes=names, horizon=horizon
                )
        except (DatasetError, ValueError) as exc:
            dst.unlink(missing_ok=True)  # no dataset without its strengths
            raise CommandError(str(exc)) from exc
        if labels is not None:
            save_strengths(strengths_path(dst), labels)
        dataset = services.dataset_register_file(
            name=name, env=env, path=dst.name, data=data
        )
        self.stdout.write(
            self.style.SUCCESS(
                f"imported {data.n_steps} steps in {dataset.episodes_total} "
                f"episodes as {name}"
            )
        )
        if labels is not None:
            self.stdout.write(
                f"relabelled strengths of {len(labels)} windows "
                f"({', '.join(labels.attributes)}) stored in "
                f"{strengths_path(dst).name}"
            )
        if not data.renderable:
            self.stdout.write(
                self.style.WARNING(
                    f"{name} cannot be rendered (no videos, no scripted labels): "
                    f"{data.metadata.get('not_renderable', 'no joint states')}"
                )
            )
