"""Train the attribute strength model from the command line, as a job."""

from __future__ import annotations

from django.core.management.base import BaseCommand, CommandError


class Command(BaseCommand):
    help = (
        "Train an attribute strength model on a study's labels (--study ID) or on "
        "synthetic script labels of a study's dataset (--synthetic), here and now, "
        "with a progress bar. The run is recorded as a job and publishes a model "
        "version, exactly as the admin page's button does."
    )

    def add_arguments(self, parser):
        source = parser.add_mutually_exclusive_group(required=True)
        source.add_argument("--study", type=int, help="train on this study's labels")
        source.add_argument(
            "--synthetic",
            metavar="STUDY",
            type=int,
            help="train on synthetic labels of this study's dataset",
        )
        source.add_argument(
            "--feedback",
            metavar="NAME",
            help="train on imported feedback (import_feedback) of --dataset",
        )
        parser.add_argument(
            "--dataset", help="the dataset whose imported feedback --feedback names"
        )
        parser.add_argument("--labels", type=int, default=3200, help="synthetic labels")
        parser.add_argument(
            "--preset", default="cpu-demo", choices=["cpu-demo", "paper"]
        )
        parser.add_argument(
            "--steps", type=int, help="gradient steps (default: preset's)"
        )
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument(
            "--include-excluded",
            action="store_true",
            help="keep excluded workers' labels",
        )

    def handle(
        self,
        *args,
        study,
        synthetic,
        feedback,
        dataset,
        labels,
        preset,
        steps,
        seed,
        include_excluded,
        **options,
    ):
        from annotation import services
        from annotation.models import BehaviourDataset, Job, Study

        if feedback:
            if not dataset:
                raise CommandError("--feedback needs --dataset (whose feedback)")
            stored = BehaviourDataset.objects.filter(name=dataset).first()
            if stored is None:
                raise CommandError(f"no dataset named {dataset!r}")
            try:  # refused before a job is recorded
                services.imported_feedback_path(dataset=stored, name=feedback)
            except services.ServiceError as exc:
                raise CommandError(str(exc)) from exc
            row = None
            source = "imported"
        else:
            if dataset:
                raise CommandError("--dataset goes with --feedback only")
            study_id = study or synthetic
            row = Study.objects.filter(pk=study_id).first()
            if row is None:
                raise CommandError(f"no study with id {study_id}")
            source = "synthetic" if synthetic else "study"
        config = {
            "source": source,
            "synthetic_labels": labels,
            "preset": preset,
            "exclude_flagged": not include_excluded,
            "seed": seed,
        }
        if steps:
            config["steps"] = steps
        if feedback:
            config.update(feedback=feedback, dataset=stored.pk)
        estimate = services.train_asm_estimate(preset=preset, steps=steps)
        self.stdout.write(f"Estimated duration: {estimate['text']} on 2 CPU cores")
        job = Job.objects.create(kind=Job.Kind.TRAIN_ASM, study=row, config=config)
        job = services.job_run_with_bar(job=job)
        if job.status != Job.Status.DONE:
            raise CommandError(f"job {job.pk} {job.status}: {job.error}")
        accuracy = job.metrics.get("held_out_accuracy") or {}
        self.stdout.write(
            self.style.SUCCESS(f"published {job.artifact} (job {job.pk})")
        )
        for name, value in accuracy.items():
            if value is not None:
                self.stdout.write(f"  held-out accuracy {name}: {value:.3f}")
