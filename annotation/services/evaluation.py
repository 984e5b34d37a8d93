"""The evaluation job: train AlignDiff and the baselines, run the trials, publish.

The run folder is the job's work directory (`learning.evaluation.experiment` documents
its layout); the results page reads ``results.json`` and the PNGs from there.
A finished run publishes its AlignDiff planner as a model version (kind
``planner``) holding everything the playground needs: the diffusion checkpoint,
the attribute model and the strength labels it ranks with.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from django.conf import settings

from ..models import Job, ModelArtifact, Study
from .errors import ServiceError
from .jobs import ProgressReporter, job_log, runner
from .training import CHECKPOINT_NAME, _publish_artifact

PLANNER_FILES = ("diffusion.pt", "asm.pt", "strengths.h5", "bundle.json")
# AlignDiff's training on the form (ExperimentSpec fields): the preset's own,
# or the README's measured runs, cpu-demo only: 12,000 steps predicting v
# instead of the noise (about 42 minutes on 2 cores instead of about 8).
DIFFUSER_CHOICES = {
    "": {},
    "long": {
        "train_steps": {"AlignDiff": 12000},
        "train_options": {"AlignDiff": {"prediction": "v"}},
    },
}
RESULTS_NAME = "results.json"


def _asm_for(job: Job):
    from learning.models.asm import load_asm

    model_id = job.config.get("model")
    if not model_id:
        return None
    artifact = ModelArtifact.objects.filter(
        pk=model_id, kind=ModelArtifact.Kind.ASM
    ).first()
    if artifact is None:
        raise ServiceError(f"attribute model {model_id!r} does not exist")
    if artifact.env != job.study.env:
        raise ServiceError(
            f"model {artifact} is for {artifact.env}, the study's dataset is "
            f"{job.study.env}"
        )
    return load_asm(Path(settings.MEDIA_ROOT) / artifact.path / CHECKPOINT_NAME)


def models_source(
    *,
    study: Study,
    job_id: int,
    model: int | None,
    spec: dict | None = None,
    final: bool = False,
) -> Job:
    """The finished evaluation job whose trained models a new job on ``study``
    evaluates (config ``models_from``), or a ServiceError saying why not.

    With ``spec`` (the new job's ExperimentSpec fields), the source must also
    have trained what that spec would (`learning.evaluation.experiment.check_reusable`),
    and evaluating trained models again is screening: reporting seeds are
    refused unless ``final`` (`learning.evaluation.seeds`).
    """
    source = (
        Job.objects.filter(pk=job_id, kind=Job.Kind.EVALUATE)
        .select_related("study")
        .first()
    )
    if source is None:
        raise ServiceError(f"no evaluation job {job_id} to take trained models from")
    if source.study.dataset_id != study.dataset_id:
        raise ServiceError(
            f"evaluation job {job_id} trained on another dataset than study "
            f"{study.pk}'s"
        )
    if source.status != Job.Status.DONE:
        raise ServiceError(
            f"evaluation job {job_id} is {source.status}; only a finished job's "
            "models can be reused"
        )
    theirs, ours = source.config.get("model") or None, model or None
    if theirs != ours:

        def describe(value):
            return f"attribute model {value}" if value else "synthetic labels"

        raise ServiceError(
            f"evaluation job {job_id} was labelled by {describe(theirs)}, this "
            f"job asks for {describe(ours)}"
        )
    if spec is not None:
        from learning.evaluation.experiment import ExperimentSpec, check_reusable
        from learning.evaluation.seeds import check_screening_seeds

        try:
            check_reusable(
                source.work_dir,
                ExperimentSpec.from_dict(spec),
                study.dataset.file_path,
            )
            check_screening_seeds(spec.get("seeds", ()), final=final)
        except ValueError as error:
            raise ServiceError(str(error)) from error
    return source


def _planner_bundle(job: Job, results: dict) -> Path:
    """Stage the AlignDiff checkpoint, its ASM and labels in one flat folder."""
    from learning.evaluation.experiment import model_checkpoint

    work = job.work_dir
    bundle = work / "planner-bundle"
    shutil.rmtree(bundle, ignore_errors=True)
    bundle.mkdir()
    shutil.copy2(model_checkpoint(work, "AlignDiff"), bundle / "diffusion.pt")
    shutil.copy2(work / "asm" / "asm.pt", bundle / "asm.pt")
    shutil.copy2(work / "strengths.h5", bundle / "strengths.h5")
    idm = model_checkpoint(work, "AlignDiff").parent / "idm.pt"
    if idm.exists():  # the planner reads actions off an inverse dynamics model
        shutil.copy2(idm, bundle / "idm.pt")
    (bundle / "bundle.json").write_text(
        json.dumps(
            {
                "dataset": str(job.study.dataset.file_path),
                "env": job.study.env,
                "evaluation_job": job.pk,
                "planner": results.get("planner_settings", {}),
            },
            indent=2,
        )
    )
    for name in ("mae_curves.png", "table.md"):
        if (work / name).exists():
            shutil.copy2(work / name, bundle / name)
    return bundle


def planner_config(*, job: Job, spec: dict, results: dict) -> dict:
    """A published planner's config: its run's spec and job, its attributes
    and the ones it learnt (those with labels)."""
    attributes = results["attributes"]
    return {
        "spec": spec,
        "evaluation_job": job.pk,
        "attributes": attributes,
        "labelled": [
            name
            for name, known in zip(attributes, results["labelled"], strict=True)
            if known
        ],
    }


@runner(Job.Kind.EVALUATE)
def run_evaluate(job: Job, report: ProgressReporter) -> dict:
    import torch

    from learning.evaluation.experiment import ExperimentSpec, run_experiment

    torch.set_num_threads(int(os.environ.get("ALIGNDIFF_TORCH_THREADS", "1")))
    study: Study = job.study
    try:
        spec = ExperimentSpec.from_dict(job.config.get("spec", {}))
    except (TypeError, ValueError) as error:
        raise ServiceError(f"bad evaluation settings: {error}") from error
    asm = _asm_for(job)
    source = None
    if job.config.get("models_from"):
        source = models_source(
            study=study,
            job_id=job.config["models_from"],
            model=job.config.get("model"),
        )
    job.work_dir.mkdir(parents=True, exist_ok=True)
    job_log(
        job=job,
        line=(
            f"evaluating {', '.join(spec.algorithms)} ({spec.preset}) on "
            f"{study.dataset.name}; labels: "
            + ("the chosen attribute model" if asm else f"{spec.labels} synthetic")
            + (f"; trained models from evaluation job {source.pk}" if source else "")
        ),
    )

    def on_progress(share: float, text: str) -> bool:
        report(share * 1000, 1000, text)
        return True

    results = run_experiment(
        study.dataset.file_path,
        job.work_dir,
        spec,
        asm=asm,
        models_from=source.work_dir if source else None,
        progress=False,
        on_progress=on_progress,
    )
    report(1000, 1000, "publishing the planner", force=True)
    summary = {
        "table": results["table"],
        "seconds": results.get("seconds"),
    }
    if "AlignDiff" in spec.algorithms:
        bundle = _planner_bundle(job, results)
        artifact = _publish_artifact(
            job=job,
            work=bundle,
            kind=ModelArtifact.Kind.PLANNER,
            env=study.env,
            metrics=summary,
            config=planner_config(job=job, spec=spec.to_dict(), results=results),
            data_hash=results.get("dataset_sha256", ""),
        )
        shutil.rmtree(bundle, ignore_errors=True)
        job_log(job=job, line=f"planner {artifact} published")
        summary["artifact"] = str(artifact)
    return summary


def evaluation_results(*, job: Job) -> dict | None:
    """The stored results of a finished evaluation job (None before it ends)."""
    path = job.work_dir / RESULTS_NAME
    if job.kind != Job.Kind.EVALUATE or not path.exists():
        return None
    return json.loads(path.read_text())
