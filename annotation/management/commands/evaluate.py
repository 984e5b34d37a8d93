"""Train AlignDiff and the baselines on a study's dataset and evaluate them."""

from __future__ import annotations

from django.core.management.base import BaseCommand, CommandError

from learning.common.options import read_value, split_assignments
from learning.evaluation.algorithms import ALGORITHM_NAMES, BUDGETS
from learning.evaluation.seeds import SEED_SETS


class Command(BaseCommand):
    help = (
        "Train the chosen algorithms on a study's dataset (labels from an "
        "attribute model, or a new one trained on synthetic script labels), run "
        "the matching, switching and covering evaluation and store the table and "
        "plots on the study's results page. Runs here with a progress bar, or "
        "with --celery as a job on the workers. A re-run of an interrupted job "
        "(--resume JOB) continues from its checkpoints."
    )

    def add_arguments(self, parser):
        parser.add_argument("--study", type=int, help="the study (its dataset)")
        parser.add_argument("--resume", type=int, metavar="JOB", help="resume a job")
        parser.add_argument(
            "--algorithms",
            nargs="+",
            default=list(ALGORITHM_NAMES),
            choices=ALGORITHM_NAMES,
        )
        parser.add_argument(
            "--preset", default="cpu-demo", choices=["cpu-demo", "paper"]
        )
        parser.add_argument(
            "--model", type=int, help="attribute model version id (default: new)"
        )
        parser.add_argument(
            "--labels", type=int, default=3200, help="synthetic labels for a new ASM"
        )
        parser.add_argument("--seeds", type=int, default=3, help="evaluation seeds")
        parser.add_argument(
            "--seed-set",
            default="reporting",
            choices=SEED_SETS,
            help="reporting seeds (100 and up) for reported figures, tuning seeds "
            "(0 and up) for choosing settings",
        )
        parser.add_argument(
            "--final",
            action="store_true",
            help="with --reuse-models: allow reporting seeds (the one final run; "
            "screening other settings belongs on tuning seeds)",
        )
        parser.add_argument("--trials", type=int, default=64, help="trials per seed")
        parser.add_argument(
            "--steps",
            nargs="*",
            default=[],
            metavar="NAME=STEPS",
            help="training steps per algorithm, e.g. AlignDiff=20000 GC=5000",
        )
        parser.add_argument(
            "--option",
            nargs="*",
            default=[],
            metavar="NAME.FIELD=VALUE",
            help="other training settings per algorithm, e.g. TDL.reward_steps=500",
        )
        parser.add_argument(
            "--budget",
            default="steps",
            choices=BUDGETS,
            help="baselines train their presets' steps, or at least as long as "
            "AlignDiff trains (equal: the fair comparison; --steps NAME=N still wins)",
        )
        parser.add_argument(
            "--asm-steps", type=int, help="training steps of a new attribute model"
        )
        parser.add_argument(
            "--trial-steps", type=int, help="steps per trial (default: per env)"
        )
        parser.add_argument(
            "--planner",
            nargs="*",
            default=[],
            metavar="FIELD=VALUE",
            help="AlignDiff planner settings for the evaluation, e.g. n_candidates=64",
        )
        parser.add_argument(
            "--reuse-models",
            type=int,
            metavar="JOB",
            help="evaluate the attribute model and trained algorithms of finished "
            "evaluation job JOB (same dataset and training settings) instead of "
            "training them again, e.g. with other --planner settings",
        )
        parser.add_argument("--no-switching", action="store_true")
        parser.add_argument("--no-covering", action="store_true")
        parser.add_argument("--celery", action="store_true", help="queue it instead")
        parser.add_argument(
            "--robustness",
            action="store_true",
            help="then train and evaluate AlignDiff on the robustness variants "
            "(20%%/50%% random trajectories; 500/2,000/10,000 labels)",
        )

    def handle(self, *args, **options):
        from annotation import services
        from annotation.models import Job, Study
        from learning.evaluation.experiment import ExperimentSpec
        from learning.evaluation.seeds import evaluation_seeds

        if options["resume"]:
            job = Job.objects.filter(
                pk=options["resume"], kind=Job.Kind.EVALUATE
            ).first()
            if job is None:
                raise CommandError(f"no evaluation job {options['resume']}")
            if job.finished:
                Job.objects.filter(pk=job.pk).update(
                    status=Job.Status.QUEUED, cancel_requested=False
                )
        else:
            if options["study"] is None:
                raise CommandError("give --study ID (or --resume JOB)")
            study = Study.objects.filter(pk=options["study"]).first()
            if study is None:
                raise CommandError(f"no study with id {options['study']}")
            try:
                seeds = evaluation_seeds(options["seeds"], options["seed_set"])
            except ValueError as error:
                raise CommandError(f"--seeds: {error}") from error
            spec = {
                "algorithms": options["algorithms"],
                "preset": options["preset"],
                "labels": options["labels"],
                "seeds": seeds,
                "n_trials": options["trials"],
                "train_steps": _pairs(options["steps"], int, "--steps"),
                "planner": _pairs(options["planner"], read_value, "--planner"),
                "switching": not options["no_switching"],
                "train_options": _options(options["option"]),
                "asm_steps": options["asm_steps"],
                "budget": options["budget"],
                "trial_steps": options["trial_steps"],
            }
            if options["no_covering"]:
                spec["covering"] = []
            try:
                ExperimentSpec.from_dict(spec)
            except (TypeError, ValueError) as error:
                raise CommandError(str(error)) from error
            config = {"spec": spec, "model": options["model"]}
            if options["reuse_models"] is not None:
                try:  # checked here too, so a mismatch creates no job
                    services.evaluation.models_source(
                        study=study,
                        job_id=options["reuse_models"],
                        model=options["model"],
                        spec=spec,
                        final=options["final"],
                    )
                except services.ServiceError as error:
                    raise CommandError(str(error)) from error
                config["models_from"] = options["reuse_models"]
            if options["celery"] and options["robustness"]:
                raise CommandError("--robustness runs here; leave out --celery")
            estimate = services.evaluate_estimate(
                study=study, spec=spec, trains=options["reuse_models"] is None
            )
            self.stdout.write(
                f"Estimated duration: {estimate['text']} on 2 CPU cores"
                + (" (without the robustness runs)" if options["robustness"] else "")
            )
            if options["celery"]:
                job = services.job_create(
                    kind=Job.Kind.EVALUATE, study=study, config=config, created_by=None
                )
                self.stdout.write(f"queued evaluation job {job.pk}")
                return
            job = Job.objects.create(kind=Job.Kind.EVALUATE, study=study, config=config)
        job = services.job_run_with_bar(job=job)
        if job.status != Job.Status.DONE:
            raise CommandError(f"job {job.pk} {job.status}: {job.error}")
        self.stdout.write(self.style.SUCCESS(f"evaluation job {job.pk} done"))
        table = job.work_dir / "table.md"
        if table.exists():
            self.stdout.write(table.read_text())
        if options["robustness"]:
            self._robustness(job)

    def _robustness(self, job):
        import json
        import shutil

        from learning.evaluation.experiment import ExperimentSpec
        from learning.evaluation.robustness import run_robustness

        results = json.loads((job.work_dir / "results.json").read_text())
        spec = ExperimentSpec.from_dict(job.config.get("spec", {}))
        rows = run_robustness(
            job.study.dataset.file_path,
            job.work_dir / "robustness",
            spec,
            base_results=results,
            progress=True,
        )
        # The results page shows the plot from the run folder.
        shutil.copy2(
            job.work_dir / "robustness" / "robustness.png",
            job.work_dir / "robustness.png",
        )
        self.stdout.write("| Setting | Area (attribute model) | Area (scripts) |")
        self.stdout.write("|---|---|---|")
        for row in rows:
            self.stdout.write(
                f"| {row['setting']} | {row['asm']:.3f} ± {row['asm_std']:.3f} "
                f"| {row['script']:.3f} ± {row['script_std']:.3f} |"
            )


def _options(items):
    """``["TDL.reward_steps=500"]`` -> ``{"TDL": {"reward_steps": 500}}``."""
    values: dict[str, dict] = {}
    for key, value in _pairs(items, read_value, "--option").items():
        name, sep, field = key.partition(".")
        if not sep or not field:
            raise CommandError(f"--option takes NAME.FIELD=VALUE, got {key!r}")
        values.setdefault(name, {})[field] = value
    return values


def _pairs(items, convert, option):
    try:
        texts = split_assignments(items, option)
    except ValueError as error:
        raise CommandError(str(error)) from None
    values = {}
    for name, value in texts.items():
        try:
            values[name] = convert(value)
        except ValueError as error:
            raise CommandError(f"{option} {name}={value!r}: {error}") from error
    return values
