"""Job runners: attribute strength model training and dataset relabelling."""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import shutil
import tempfile
from pathlib import Path

import numpy as np
from django.conf import settings
from django.db import IntegrityError, transaction
from django.db.models import Max

from ..models import BehaviourDataset, Job, ModelArtifact, Study
from .errors import ServiceError
from .feedback import feedback_training_pairs
from .jobs import ProgressReporter, job_log, runner

# Fewer labels than this cannot train and hold some out for accuracy.
MIN_TRAINING_LABELS = 20
HELD_OUT_SHARE = 0.2
CHECKPOINT_NAME = "asm.pt"


def _gold_truth(study: Study, pairs: dict[int, int], names) -> dict[int, np.ndarray]:
    """The script's labels of the study's gold pairs (``pairs``: pair id to
    item), +1 when the first segment is stronger (the model's convention)."""
    sign = {"left": 1, "equal": 0, "right": -1}  # "left" is the first segment
    truth = {}
    for pair_id, synthetic in study.pairs.filter(
        is_gold=True, pk__in=list(pairs)
    ).values_list("pk", "synthetic"):
        labels = (synthetic or {}).get("labels") or {}
        if all(labels.get(n) in sign for n in names):
            truth[pairs[pair_id]] = np.array(
                [sign[labels[n]] for n in names], dtype=np.int8
            )
    return truth


def study_feedback_pairs(
    *, study: Study, include_excluded: bool, aggregation: str = "all"
):
    """The study's label sets as training pairs (labels +1 = first stronger),
    combined per pair by ``aggregation`` (see learning.labels.aggregation)."""
    from learning.labels.aggregation import AGGREGATIONS, aggregate
    from learning.labels.pairs import FeedbackPairs

    from .. import export

    if aggregation not in AGGREGATIONS:
        raise ServiceError(
            f"unknown label aggregation {aggregation!r}; choose one of "
            f"{', '.join(AGGREGATIONS)}"
        )
    rows = export.feedback_rows(study=study, include_excluded=include_excluded)
    if len(rows) < MIN_TRAINING_LABELS:
        raise ServiceError(
            f"study {study.name} has {len(rows)} label sets; training needs at "
            f"least {MIN_TRAINING_LABELS}"
        )
    data = export.feedback_arrays(
        study=study, rows=rows, include_excluded=include_excluded
    )
    every = data.pairs()
    items_of: dict[int, int] = {}
    items = np.array([items_of.setdefault(r["pair_id"], len(items_of)) for r in rows])
    combined = aggregate(
        aggregation,
        items,
        data.participation_id,
        every.labels,
        gold=(
            _gold_truth(study, items_of, data.attributes)
            if aggregation == "dawid_skene"
            else None
        ),
    )
    keep = combined.rows
    return FeedbackPairs(
        obs1=every.obs1[keep],
        obs2=every.obs2[keep],
        labels=combined.labels,
        mask=np.ones_like(combined.labels, dtype=bool),
        attributes=every.attributes,
    )


def _check_attributes_known(env: str, attributes) -> None:
    from learning.data.attributes import ATTRIBUTES

    if env not in ATTRIBUTES:  # a foreign robot: its names are the file's
        return
    known = [a.name for a in ATTRIBUTES[env]]
    unknown = [a for a in attributes if a not in known]
    if unknown:
        raise ServiceError(
            f"labels for attributes the {env} dataset lacks: {', '.join(unknown)}"
        )


def _training_dataset(job: Job) -> BehaviourDataset:
    """The study's dataset, or (a job without a study) the one it names."""
    if job.study is not None:
        return job.study.dataset
    dataset = BehaviourDataset.objects.filter(pk=job.config.get("dataset")).first()
    if dataset is None:
        raise ServiceError(
            f"job {job.pk} has no study and no dataset {job.config.get('dataset')!r}"
        )
    return dataset


def _publish_artifact(
    *,
    job: Job,
    work: Path,
    kind: str,
    env: str,
    metrics: dict,
    config: dict,
    data_hash: str,
) -> ModelArtifact:
    """Copy the finished run into a new model version, whole or not at all."""
    root = Path(settings.MEDIA_ROOT) / "models" / kind / env
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=root))
    for item in work.iterdir():
        if item.is_file() and not item.name.startswith("."):
            shutil.copy2(item, staging / item.name)
    for _ in range(5):
        version = (
            ModelArtifact.objects.filter(kind=kind, env=env).aggregate(
                v=Max("version")
            )["v"]
            or 0
        ) + 1
        # The folder name is unique even if a reset database reuses a number.
        target = root / f"v{version}-{secrets.token_hex(4)}"
        try:
            with transaction.atomic():
                artifact = ModelArtifact.objects.create(
                    kind=kind,
                    env=env,
                    version=version,
                    study=job.study,
                    path=str(target.relative_to(settings.MEDIA_ROOT)),
                    config=config,
                    metrics=metrics,
                    data_hash=data_hash,
                )
                staging.rename(target)
        except IntegrityError:
            continue  # another job took this version number first
        Job.objects.filter(pk=job.pk).update(artifact=artifact)
        return artifact
    shutil.rmtree(staging, ignore_errors=True)
    raise ServiceError("could not allocate a model version; try again")


@runner(Job.Kind.TRAIN_ASM)
def run_train_asm(job: Job, report: ProgressReporter) -> dict:
    import torch

    from learning.data.datasets import load_dataset
    from learning.labels.synthetic_labels import split_feedback, synthetic_feedback
    from learning.models.asm import ASM_PRESETS, observation_stats
    from learning.models.train_asm import train_asm

    # Workers run several tasks on few cores: one thread each is much faster
    # than threads fighting over the cores (measured: 9 steps/s against 0.7).
    torch.set_num_threads(int(os.environ.get("ALIGNDIFF_TORCH_THREADS", "1")))
    study = job.study
    options = job.config
    preset = options.get("preset", "cpu-demo")
    if preset not in ASM_PRESETS:
        raise ServiceError(
            f"unknown preset {preset!r}; choose one of {sorted(ASM_PRESETS)}"
        )
    config = ASM_PRESETS[preset]
    if options.get("steps"):
        config = dataclasses.replace(config, steps=int(options["steps"]))
    seed = int(options.get("seed", 0))
    dataset = _training_dataset(job)
    env = dataset.env
    data = load_dataset(dataset.file_path, env=env)
    source = options.get("source", "study")
    if source not in ("study", "synthetic", "imported"):
        raise ServiceError(
            f"unknown label source {source!r}; use study, synthetic or imported"
        )
    if source != "imported" and study is None:
        raise ServiceError(f"{source} labels need a study; job {job.pk} has none")
    if source == "synthetic":
        n = int(options.get("synthetic_labels") or 3200)
        n_held = max(1, int(n * HELD_OUT_SHARE / (1 - HELD_OUT_SHARE)))
        job_log(
            job=job, line=f"labelling {n + n_held} synthetic pairs with the scripts"
        )
        pairs = synthetic_feedback(
            data, n + n_held, length=study.segment_length, seed=seed, progress=False
        )
    else:
        if source == "imported":
            name = str(options.get("feedback") or "")
            job_log(job=job, line=f"reading imported feedback {name}")
            pairs = feedback_training_pairs(dataset=dataset, name=name)
            if len(pairs) < MIN_TRAINING_LABELS:
                raise ServiceError(
                    f"imported feedback {name} has {len(pairs)} pairs; training "
                    f"needs at least {MIN_TRAINING_LABELS}"
                )
        else:
            pairs = study_feedback_pairs(
                study=study,
                include_excluded=not options.get("exclude_flagged", True),
                aggregation=options.get("aggregation") or "all",
            )
        _check_attributes_known(env, pairs.attributes)
        n_held = max(1, int(len(pairs) * HELD_OUT_SHARE))
    if pairs.obs_dim != data.observations.shape[1]:
        raise ServiceError(
            f"labels have {pairs.obs_dim}-wide observations, the dataset "
            f"{data.observations.shape[1]}"
        )
    train, held_out = split_feedback(pairs, n_held, seed=seed)
    job_log(
        job=job,
        line=f"training {preset} on {len(train)} pairs, {len(held_out)} held out",
    )
    mean, std = observation_stats(data.observations)
    job.work_dir.mkdir(parents=True, exist_ok=True)
    checkpoint = job.work_dir / CHECKPOINT_NAME

    latest: dict = {}

    def on_step(step: int, metrics: dict) -> bool:
        if not latest.get("_seen"):
            latest["_seen"] = True
            if step > 1:
                job_log(job=job, line=f"resumed from the checkpoint at step {step - 1}")
        if "held_out" in metrics:
            latest.update(metrics["held_out"]["accuracy"])
        text = f"step {step} of {config.steps}, loss {metrics['loss']:.3f}"
        accuracy = {k: v for k, v in latest.items() if not k.startswith("_")}
        shown = {k: v for k, v in accuracy.items() if v is not None}
        if shown:
            text += " · held-out " + ", ".join(f"{k} {v:.0%}" for k, v in shown.items())
        report(
            step,
            config.steps,
            text,
            metrics={"step": step, "held_out_accuracy": dict(latest)},
        )
        return True

    asm = train_asm(
        config,
        obs_mean=mean,
        obs_std=std,
        pairs=train,
        held_out=held_out,
        seed=seed,
        progress=False,
        on_step=on_step,
        checkpoint_path=checkpoint,
        checkpoint_every=max(config.steps // 10, 10),
        resume=True,
    )
    report(config.steps, config.steps, "publishing the model", force=True)
    metrics = {
        "held_out_accuracy": asm.metrics.get("held_out_accuracy"),
        "best_held_out_accuracy": asm.metrics.get("best_held_out_accuracy"),
        "train_labels": len(train),
        "held_out_labels": len(held_out),
        "train_seconds": asm.metrics.get("train_seconds"),
        "steps": asm.step,
        "source": source,
        "aggregation": (
            options.get("aggregation") or "all" if source == "study" else None
        ),
        "model_version": asm.version,
    }
    (job.work_dir / "job-metrics.json").write_text(json.dumps(metrics, indent=2))
    artifact = _publish_artifact(
        job=job,
        work=job.work_dir,
        kind=ModelArtifact.Kind.ASM,
        env=env,
        metrics=metrics,
        config={
            "preset": preset,
            **config.to_dict(),
            "seed": seed,
            "attributes": list(asm.attributes),
            "source": source,
            **({"feedback": options.get("feedback")} if source == "imported" else {}),
        },
        data_hash=pairs.fingerprint(),
    )
    job_log(job=job, line=f"model {artifact} published")
    metrics["artifact"] = str(artifact)
    return metrics


@runner(Job.Kind.RELABEL)
def run_relabel(job: Job, report: ProgressReporter) -> dict:
    from learning.models.asm import load_asm
    from learning.models.relabel import relabel_file

    study = job.study
    artifact = ModelArtifact.objects.filter(
        pk=job.config.get("model"), kind=ModelArtifact.Kind.ASM
    ).first()
    if artifact is None:
        raise ServiceError(
            f"attribute model {job.config.get('model')!r} does not exist"
        )
    if artifact.env != study.env:
        raise ServiceError(
            f"model {artifact} is for {artifact.env}, the study's dataset is {study.env}"
        )
    asm = load_asm(Path(settings.MEDIA_ROOT) / artifact.path / CHECKPOINT_NAME)
    report(0, 1, "relabelling windows", force=True)
    out = relabel_file(asm, study.dataset.file_path, progress=False)
    Job.objects.filter(pk=job.pk).update(artifact=artifact)
    job_log(job=job, line=f"strengths written to {out.name}")
    return {"strengths_file": str(out), "model": str(artifact)}
