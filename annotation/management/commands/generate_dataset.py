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
            "--planner",
            nargs="*",
            default=[],
            metavar="NAME=VALUE",
            help="MPC settings over the environment's preset, e.g. n_samples=128 "
            "temperature=0.05 (names: those of learning.data.behaviours.PlannerConfig)",
        )
        parser.add_argument(
            "--cost",
            nargs="*",
            default=[],
            metavar="NAME=VALUE",
            help="cost weights over the environment's, e.g. w_upright=10 (names: "
            "the numbers of learning.data.behaviours.WalkerCost, HopperCost, "
            "HumanoidCost)",
        )
        parser.add_argument(
            "--action-noise",
            type=float,
            default=0.0,
            help="std of Gaussian noise added to every executed action while "
            "the controller's own action is recorded (DART); 0: none",
        )
        parser.add_argument(
            "--mode-steps",
            type=int,
            default=0,
            help="switch each episode to another behaviour mode every this many "
            "steps; 0: one mode per episode",
        )
        parser.add_argument(
            "--celery",
            action="store_true",
            help="queue the episodes as Celery tasks instead of running them here",
        )
        parser.add_argument(
            "--register",
            action="store_true",
            help="once written, register the file as a ready dataset named after "
            "it (the stem of --out), so studies can use it",
        )

    def handle(
        self,
        *args,
        env,
        steps,
        out,
        workers,
        seed,
        episode_steps,
        celery,
        planner,
        cost,
        action_noise,
        mode_steps,
        register,
        **options,
    ):
        if steps < episode_steps:
            raise CommandError(
                f"--steps must be at least --episode-steps ({episode_steps})"
            )
        if workers < 1:
            raise CommandError("--workers must be at least 1")
        if not 0.0 <= action_noise <= 1.0:
            raise CommandError(f"--action-noise must lie in [0, 1], got {action_noise}")
        if mode_steps < 0:
            raise CommandError(f"--mode-steps must be >= 0, got {mode_steps}")
        config = self._planner(env, planner)
        weights = self._cost(env, cost)
        out = out.resolve()
        if register and celery:
            raise CommandError(
                "--register is for local generation; --celery registers the "
                "dataset itself"
            )
        if register:
            self._check_name(out)
        if celery:
            if config is not None or mode_steps or weights:
                raise CommandError(
                    "--planner, --cost and --mode-steps are not supported with --celery "
                    "(its episodes are planned from the dataset's record, which "
                    "holds the preset); generate locally with --workers"
                )
            self._queue(
                env=env,
                steps=steps,
                out=out,
                seed=seed,
                episode_steps=episode_steps,
                action_noise=action_noise,
            )
            return
        from learning.data.generate import generate_dataset
        from learning.evaluation.durations import describe, generation_seconds

        seconds = generation_seconds(env=env, steps=steps, workers=workers)
        if seconds is not None and config is None and not weights:
            self.stdout.write(
                f"Estimated duration: {describe(seconds)} on this machine's kind "
                f"(2 CPU cores) with {workers} worker(s)"
            )
        generate_dataset(
            env,
            total_steps=steps,
            out_path=out,
            workers=workers,
            seed=seed,
            episode_steps=episode_steps,
            progress=True,
            planner=config,
            action_noise=action_noise,
            mode_steps=mode_steps,
            cost=weights,
        )
        self.stdout.write(self.style.SUCCESS(f"wrote {out}"))
        if register:
            self._register(env, out, seed)

    def _check_name(self, out):
        """Refuse, before anything runs, a name that is no slug or is taken."""
        from django.db import DatabaseError
        from django.utils.text import slugify

        from annotation.models import BehaviourDataset

        name = out.stem
        if slugify(name) != name:
            raise CommandError(
                f"--register names the dataset after --out; {name!r} is not a slug "
                "(letters, digits, -, _)"
            )
        try:
            taken = BehaviourDataset.objects.filter(name=name).exists()
        except DatabaseError as error:  # no tables yet: nothing generated either
            raise CommandError(
                f"--register needs the site's database, which is not set up ({error}): "
                "run manage.py migrate (or make demo) first"
            ) from error
        if taken:
            raise CommandError(f"--register: a dataset named {name!r} exists already")

    def _register(self, env, out, seed):
        from annotation import services
        from learning.data.datasets import load_dataset

        # An absolute path is kept as it is under DATASETS_ROOT's join.
        dataset = services.dataset_register_file(
            name=out.stem,
            env=env,
            path=str(out),
            data=load_dataset(out, env=env),
            seed=seed,
        )
        self.stdout.write(f"registered dataset {dataset.name} (id {dataset.pk})")

    def _planner(self, env, options):
        """The preset with ``NAME=VALUE`` options applied (None: no options)."""
        if not options:
            return None
        from learning.common.options import split_assignments
        from learning.data.behaviours import PLANNER_PRESETS

        try:
            values = split_assignments(options, "--planner")
        except ValueError as error:
            raise CommandError(str(error)) from None
        try:
            return PLANNER_PRESETS[env].with_options(values)
        except ValueError as error:
            raise CommandError(f"--planner: {error}") from None

    def _cost(self, env, options):
        """``NAME=VALUE`` cost weights as numbers ({} without options)."""
        if not options:
            return {}
        from learning.common.options import split_assignments
        from learning.data.behaviours import cost_weights

        try:
            values = split_assignments(options, "--cost")
        except ValueError as error:
            raise CommandError(str(error)) from None
        try:
            return cost_weights(env, values)
        except ValueError as error:
            raise CommandError(f"--cost: {error}") from None

    def _queue(self, *, env, steps, out, seed, episode_steps, action_noise):
        from django.db import transaction

        from annotation import services
        from annotation.models import BehaviourDataset

        name = out.stem
        with transaction.atomic():
            dataset = BehaviourDataset.objects.filter(name=name).first()
            if dataset is not None and float(
                dataset.metadata.get("action_noise", 0.0)
            ) != float(action_noise):
                raise CommandError(
                    f"dataset {name} is generated with action noise "
                    f"{dataset.metadata.get('action_noise', 0.0)}, not {action_noise}; "
                    "choose another --out"
                )
            if dataset is None:
                dataset = services.dataset_create_generated(
                    name=name,
                    env=env,
                    steps=steps,
                    seed=seed,
                    episode_steps=episode_steps,
                    action_noise=action_noise,
                )
                # An absolute path is kept as it is under DATASETS_ROOT's join.
                dataset.path = str(out)
                dataset.save(update_fields=["path"])
            queued = services.dataset_enqueue_missing_shards(dataset=dataset)
        self.stdout.write(
            f"dataset {dataset.name}: {queued} of {dataset.episodes_total} episodes "
            f"queued; progress: {dataset.shard_dir}"
        )
