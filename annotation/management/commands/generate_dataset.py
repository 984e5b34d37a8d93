"""Generate a behaviour dataset with the MPC behaviour generator."""

from __future__ import annotations

from pathlib import Path

from django.core.management.base import BaseCommand, CommandError


class Command(BaseCommand):
    help = (
        "Generate diverse locomotion behaviour with model-predictive control and "
        "store it as HDF5. Locally with --workers processes, or, with --celery, as "
        "one Celery task per episode across the running workers (resumable)."
    )

    def add_arguments(self, parser):
        parser.add_argument(
            "--env", required=True, choices=["walker", "hopper", "humanoid"]
        )
        parser.add_argument("--steps", required=True, type=int)
        parser.add_argument("--out", required=True, type=Path)
        parser.add_argument("--workers", type=int, default=1)
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument("--episode-steps", type=int, default=500)
        parser.add_argument(
            "--celery",
            action="store_true",
            help="queue the episodes as Celery tasks instead of running them here",
        )

    def handle(
        self, *args, env, steps, out, workers, seed, episode_steps, celery, **options
    ):
        if steps < episode_steps:
            raise CommandError(
                f"--steps must be at least --episode-steps ({episode_steps})"
            )
        if workers < 1:
            raise CommandError("--workers must be at least 1")
        out = out.resolve()
        if celery:
            self._queue(
                env=env, steps=steps, out=out, seed=seed, episode_steps=episode_steps
            )
            return
        from learning.generate import generate_dataset

        generate_dataset(
            env,
            total_steps=steps,
            out_path=out,
            workers=workers,
            seed=seed,
            episode_steps=episode_steps,
            progress=True,
        )
        self.stdout.write(self.style.SUCCESS(f"wrote {out}"))

    def _queue(self, *, env, steps, out, seed, episode_steps):
        from django.db import transaction

        from annotation import services
        from annotation.models import BehaviourDataset

        name = out.stem
        with transaction.atomic():
            dataset = BehaviourDataset.objects.filter(name=name).first()
            if dataset is None:
                dataset = services.dataset_create_generated(
                    name=name,
                    env=env,
                    steps=steps,
                    seed=seed,
                    episode_steps=episode_steps,
                )
                # An absolute path is kept as it is under DATASETS_ROOT's join.
                dataset.path = str(out)
                dataset.save(update_fields=["path"])
            queued = services.dataset_enqueue_missing_shards(dataset=dataset)
        self.stdout.write(
            f"dataset {dataset.name}: {queued} of {dataset.episodes_total} episodes "
            f"queued; progress: {dataset.shard_dir}"
        )
