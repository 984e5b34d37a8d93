import numpy as np
import pytest
from django.contrib.auth.models import User
from django.urls import reverse

from annotation import services
from annotation.models import Job, ModelArtifact, Role
from learning.data.datasets import load_dataset
from tests.annotation.factories import make_study


@pytest.fixture
def admin_client(client, db):
    user = services.user_create_with_role(
        username="boss", password="pw-boss-123", role=Role.ADMIN
    )
    client.force_login(user)
    return client


def _study(tiny_dataset, owner=None):
    return services.study_create(
        name="jobs", dataset=tiny_dataset, n_pairs=4, gold_rate=0, owner=owner
    )


def test_a_synthetic_training_job_publishes_a_model_version(
    tiny_dataset, django_capture_on_commit_callbacks
):
    study = _study(tiny_dataset)
    with django_capture_on_commit_callbacks() as queued:
        job = services.job_create(
            kind=Job.Kind.TRAIN_ASM,
            study=study,
            created_by=None,
            config={
                "source": "synthetic",
                "synthetic_labels": 120,
                "preset": "cpu-demo",
                "steps": 20,
                "seed": 1,
            },
        )
    assert len(queued) == 1  # run_job queued after commit
    job = services.job_run(job=job)
    assert job.status == Job.Status.DONE, job.error + job.log
    assert job.progress == 1.0
    artifact = ModelArtifact.objects.get()
    assert (artifact.kind, artifact.env, artifact.version) == ("asm", "walker", 1)
    assert job.artifact == artifact
    assert set(job.metrics["held_out_accuracy"]) >= {"speed", "torso_height"}
    from django.conf import settings

    folder = settings.MEDIA_ROOT / artifact.path
    assert (folder / "asm.pt").is_file() and (folder / "asm.curves.png").is_file()
    assert "published" in job.log

    # Active pair selection now draws the pairs this ensemble disputes most.
    from learning.labels.active import pair_disagreement
    from learning.models.asm import load_asm

    asm = load_asm(folder / "asm.pt")

    def disagreement(s):
        data = load_dataset(tiny_dataset.file_path)
        pairs = list(s.pairs.values_list("first_start", "second_start"))
        obs1 = np.stack([data.observations[a : a + 100] for a, _ in pairs])
        obs2 = np.stack([data.observations[b : b + 100] for _, b in pairs])
        return pair_disagreement(asm.pair_probabilities(obs1, obs2)).mean()

    uniform = services.study_create(
        name="u", dataset=tiny_dataset, n_pairs=3, gold_rate=0, seed=5
    )
    active = services.study_create(
        name="a",
        dataset=tiny_dataset,
        n_pairs=3,
        gold_rate=0,
        seed=5,
        pair_selection="active",
    )
    assert disagreement(active) > disagreement(uniform)

    # relabelling with that version writes strengths beside the dataset
    relabel = services.job_create(
        kind=Job.Kind.RELABEL,
        study=study,
        created_by=None,
        config={"model": artifact.pk},
    )
    relabel = services.job_run(job=relabel)
    assert relabel.status == Job.Status.DONE, relabel.error
    from learning.models.relabel import load_strengths, strengths_path

    labels = load_strengths(strengths_path(tiny_dataset.file_path))
    assert labels.normalised.min() >= 0 and labels.normalised.max() <= 1


def test_training_on_too_few_labels_fails_at_once_with_a_reason(tiny_dataset):
    study = _study(tiny_dataset)
    job = services.job_create(
        kind=Job.Kind.TRAIN_ASM,
        study=study,
        created_by=None,
        config={"source": "study", "preset": "cpu-demo"},
    )
    job = services.job_run(job=job)
    assert job.status == Job.Status.FAILED
    assert "has 0 label sets; training needs at least 20" in job.error
    assert not ModelArtifact.objects.exists()


def test_a_cancelled_job_stops_and_publishes_nothing(tiny_dataset):
    study = _study(tiny_dataset)
    job = services.job_create(
        kind=Job.Kind.TRAIN_ASM,
        study=study,
        created_by=None,
        config={
            "source": "synthetic",
            "synthetic_labels": 120,
            "steps": 2000,
            "seed": 1,
        },
    )
    services.job_cancel(job=job)  # queued: cancelled at once
    job.refresh_from_db()
    assert job.status == Job.Status.CANCELLED
    assert services.job_run(job=job).status == Job.Status.CANCELLED
    assert not ModelArtifact.objects.exists()


def test_job_pages_start_show_and_refuse(admin_client, tiny_dataset, client):
    study = _study(tiny_dataset, owner=User.objects.get(username="boss"))
    page = admin_client.get(study.get_absolute_url())
    assert b"Train attribute model" in page.content
    response = admin_client.post(
        reverse("job_train_asm", args=[study.pk]),
        {
            "source": "synthetic",
            "preset": "cpu-demo",
            "synthetic_labels": 200,
            "seed": 0,
            "steps": 10,
        },
    )
    job = Job.objects.get()
    assert response.status_code == 302 and response.url == job.get_absolute_url()
    status = admin_client.get(reverse("job_status", args=[job.pk])).json()
    assert status["status"] == "queued" and status["progress"] == 0
    assert b"job-progress" in admin_client.get(job.get_absolute_url()).content
    bad = admin_client.post(
        reverse("job_train_asm", args=[study.pk]),
        {"source": "nope", "preset": "x", "seed": -1},
    )
    assert bad.status_code == 400 and Job.objects.count() == 1
    assert b'data-field="source"' in bad.content
    admin_client.post(reverse("job_cancel", args=[job.pk]))
    job.refresh_from_db()
    assert job.status == Job.Status.CANCELLED


def test_train_asm_command_runs_a_job_and_refuses_bad_input(tiny_dataset, capsys):
    from django.core.management import call_command
    from django.core.management.base import CommandError

    study = _study(tiny_dataset)
    call_command(
        "train_asm", "--synthetic", str(study.pk), "--labels", "100", "--steps", "12"
    )
    out = capsys.readouterr().out
    assert "published asm walker v1" in out and "held-out accuracy speed" in out
    assert Job.objects.get().status == Job.Status.DONE
    with pytest.raises(CommandError, match="has 0 label sets"):
        call_command("train_asm", "--study", str(study.pk))
    with pytest.raises(CommandError, match="no study with id 999"):
        call_command("train_asm", "--study", "999")
    assert ModelArtifact.objects.count() == 1


@pytest.mark.django_db
def test_a_running_jobs_status_estimates_the_time_left():
    from datetime import timedelta

    from django.utils import timezone

    from annotation import selectors

    study = make_study()
    job = Job.objects.create(kind=Job.Kind.TRAIN_ASM, study=study, config={})
    now = timezone.now()
    assert selectors.job_remaining_s(job=job, now=now) is None  # queued
    job.status, job.started_at, job.progress = Job.Status.RUNNING, now, 0.01
    job.started_at = now - timedelta(seconds=100)
    assert selectors.job_remaining_s(job=job, now=now) is None  # too early to say
    job.progress = 0.25
    assert selectors.job_remaining_s(job=job, now=now) == pytest.approx(300.0)
    job.save()
    status = selectors.job_status(job=job)
    assert status["remaining_s"] > 0
