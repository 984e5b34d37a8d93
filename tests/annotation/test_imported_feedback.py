"""The authors' released files through the app: import_feedback (command and
study page), training on imported feedback, import_dataset of their layout,
and our HDF5 export read by a reader written from their layout alone."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from django.core.files.uploadedfile import SimpleUploadedFile
from django.core.management import CommandError, call_command
from django.test import Client
from django.urls import reverse

from annotation import export, selectors, services
from annotation.management.commands.import_dataset import ENVS
from annotation.models import BehaviourDataset, Job, ModelArtifact
from learning.data.datasets import dataset_envs, load_dataset
from learning.models.relabel import load_strengths, strengths_path
from tests.annotation.factories import make_admin
from tests.annotation.test_quality import make_fixed_study, write_behaviour_file
from tests.learning.test_authors_files import (
    write_authors_feedback,
    write_authors_strengths,
    write_authors_walker,
)


def read_authors_feedback(path):
    """What the authors' train_attr_func.py reads, and nothing else."""
    with h5py.File(path, "r") as f:
        return f["pref"][:], f["obs1"][:], f["obs2"][:]


@pytest.fixture
def study(db, tmp_path):
    study, _ = make_fixed_study()
    write_behaviour_file(study.dataset, tmp_path / "walker.h5")
    return study


def test_our_export_reads_back_through_a_reader_of_the_authors_layout(study, tmp_path):
    path = tmp_path / "export.h5"
    export.feedback_export(study=study, path=path, fmt="h5")
    pref, obs1, obs2 = read_authors_feedback(path)
    expected = export.feedback_arrays(
        study=study, rows=export.feedback_rows(study=study)
    )
    np.testing.assert_array_equal(pref, expected.pref)
    np.testing.assert_array_equal(obs1, expected.obs1)
    np.testing.assert_array_equal(obs2, expected.obs2)
    # Their target (pref + 1) / 2 is 0 where the first segment is stronger.
    speed = [r["label_speed"] for r in export.feedback_rows(study=study)]
    assert [(p + 1) / 2 for p in pref[:, 0]] == [
        {"first": 0.0, "equal": 0.5, "second": 1.0}[w] for w in speed
    ]


def test_the_authors_feedback_round_trips_through_import_train_and_the_stored_file(
    study, tmp_path, capsys
):
    src = tmp_path / "walker_hum_train.hdf5"
    pref, obs1, obs2 = write_authors_feedback(src, n=60)
    call_command(
        "import_feedback",
        str(src),
        dataset=study.dataset.name,
        attributes="speed,torso_height",
    )
    assert "imported 60 pairs" in capsys.readouterr().out
    (stored,) = selectors.imported_feedback_list(dataset=study.dataset)
    assert stored.name == "walker_hum_train" and stored.pairs == 60
    assert stored.attributes == ("speed", "torso_height")
    # The stored file is in the authors' layout too: the same three arrays.
    for got, want in zip(
        read_authors_feedback(stored.path), (pref, obs1, obs2), strict=True
    ):
        np.testing.assert_array_equal(got, want)

    call_command(
        "train_asm",
        feedback=stored.name,
        dataset=study.dataset.name,
        steps=20,
    )
    job = Job.objects.get(kind=Job.Kind.TRAIN_ASM)
    assert job.status == Job.Status.DONE and job.study is None
    assert job.metrics["source"] == "imported" and job.metrics["train_labels"] == 48
    artifact = job.artifact
    assert artifact.env == "walker" and artifact.config["feedback"] == stored.name
    assert artifact.config["attributes"] == ["speed", "torso_height"]

    # A later job of the study uses that model (relabelling, as evaluation does).
    relabel = services.job_create(
        kind=Job.Kind.RELABEL,
        study=study,
        config={"model": artifact.pk},
        created_by=None,
    )
    relabel = services.job_run(job=relabel)
    assert relabel.status == Job.Status.DONE, relabel.error
    labels = load_strengths(strengths_path(study.dataset.file_path))
    assert labels.attributes == ("speed", "torso_height")


@pytest.mark.parametrize(
    "options, message",
    [
        ({}, r"\[attributes\].*names no attributes"),
        ({"attributes": "speed"}, r"\[pref\].*2 attribute column"),
        ({"attributes": "speed,jump_height"}, "jump_height: not attributes of walker"),
        ({"obs_dim": 15, "attributes": "speed,stride"}, r"\[obs1\].*15 wide"),
        ({"corrupt": True, "attributes": "speed,stride"}, "corrupt or truncated"),
    ],
)
def test_import_feedback_refuses_bad_files_and_leaves_nothing(
    study, tmp_path, options, message
):
    src = tmp_path / "f.hdf5"
    write_authors_feedback(src, obs_dim=options.pop("obs_dim", 24))
    if options.pop("corrupt", False):
        src.write_bytes(src.read_bytes()[:1000])
    with pytest.raises(CommandError, match=message):
        call_command("import_feedback", str(src), dataset=study.dataset.name, **options)
    assert selectors.imported_feedback_list(dataset=study.dataset) == []
    folder = services.imported_feedback_dir(study.dataset)
    assert not folder.exists() or not list(folder.iterdir())


def test_train_asm_refuses_unknown_imported_feedback(study):
    with pytest.raises(CommandError, match="no imported feedback 'nope'"):
        call_command("train_asm", feedback="nope", dataset=study.dataset.name)
    with pytest.raises(CommandError, match="needs --dataset"):
        call_command("train_asm", feedback="nope")
    assert not Job.objects.exists()


def test_the_study_page_imports_feedback_and_trains_on_it(study, tmp_path):
    client = Client()
    client.force_login(make_admin("boss", owns=[study]))
    src = tmp_path / "walker_hum_train.hdf5"
    write_authors_feedback(src, n=30)
    url = reverse("study_feedback_import", args=[study.pk])

    refused = client.post(
        url,
        {
            "file": SimpleUploadedFile("walker_hum_train.hdf5", src.read_bytes()),
            "name": "authors-hum",
        },
    )
    assert refused.status_code == 400
    assert b"names no attributes" in refused.content
    assert b"walker_hum_train.hdf5 [attributes]" in refused.content  # not a tmp path

    response = client.post(
        url,
        {
            "file": SimpleUploadedFile("walker_hum_train.hdf5", src.read_bytes()),
            "attributes": "speed, torso_height",
            "name": "authors-hum",
        },
    )
    assert response.status_code == 302
    page = client.get(reverse("study_detail", args=[study.pk])).content.decode()
    assert "authors-hum" in page and "30 pairs" in page

    client.post(
        reverse("job_train_asm", args=[study.pk]),
        {"source": "imported", "preset": "cpu-demo", "steps": 10, "seed": 0},
    )
    assert not Job.objects.exists()  # no file chosen: refused
    response = client.post(
        reverse("job_train_asm", args=[study.pk]),
        {
            "source": "imported",
            "feedback": "authors-hum",
            "preset": "cpu-demo",
            "steps": 10,
            "seed": 0,
        },
    )
    job = Job.objects.get()
    assert response.status_code == 302 and job.config["feedback"] == "authors-hum"
    job = services.job_run(job=job)
    assert job.status == Job.Status.DONE, job.error
    assert ModelArtifact.objects.get().study == study


def test_import_dataset_reads_the_authors_walker_and_its_strengths(
    db, tmp_path, settings, capsys
):
    src = tmp_path / "walker.hdf5"
    obs, states = write_authors_walker(src, steps=30)
    strengths = tmp_path / "walker_hum.hdf5"
    write_authors_strengths(strengths, rows=3 * (10 - 4))
    call_command(
        "import_dataset",
        str(src),
        env="walker",
        name="authors-walker",
        episode_steps=10,
        strengths=str(strengths),
        attributes="speed,torso_height",
        horizon=4,
    )
    out = capsys.readouterr().out
    assert "imported 30 steps in 3 episodes" in out and "18 windows" in out
    dataset = BehaviourDataset.objects.get(name="authors-walker")
    data = load_dataset(dataset.file_path)
    np.testing.assert_array_equal(data.qpos, states[:, :9])
    labels = load_strengths(strengths_path(dataset.file_path))
    assert labels.attributes == ("speed", "torso_height") and len(labels) == 18


def test_import_dataset_says_when_a_file_cannot_be_rendered(db, tmp_path, capsys):
    src = tmp_path / "hopper.hdf5"
    rng = np.random.default_rng(0)
    with h5py.File(src, "w") as h5:
        h5["observations"] = rng.normal(size=(1000, 11))
        h5["actions"] = rng.normal(size=(1000, 3))
    with pytest.raises(CommandError, match="gym-hopper"):
        call_command("import_dataset", str(src), env="hopper", name="h")
    call_command("import_dataset", str(src), env="gym-hopper", name="h")
    assert "h cannot be rendered" in capsys.readouterr().out
    assert BehaviourDataset.objects.get(name="h").metadata["renderable"] is False


def test_a_strength_file_that_does_not_fit_leaves_no_dataset(db, tmp_path, settings):
    src = tmp_path / "walker.hdf5"
    write_authors_walker(src, steps=30)
    strengths = tmp_path / "walker_hum.hdf5"
    write_authors_strengths(strengths, rows=7)
    with pytest.raises(CommandError, match=r"\[attr_strength\].*7 rows"):
        call_command(
            "import_dataset",
            str(src),
            env="walker",
            name="w",
            episode_steps=10,
            strengths=str(strengths),
            attributes="speed,torso_height",
            horizon=4,
        )
    assert not BehaviourDataset.objects.exists()
    assert not list(Path(settings.DATASETS_ROOT).glob("w*"))


def test_the_command_offers_every_dataset_environment():
    assert ENVS == dataset_envs()


def test_an_evaluation_uses_a_model_trained_on_imported_feedback(
    tiny_dataset, tmp_path
):
    from learning.data.datasets import segment_starts
    from tests.annotation.test_evaluation_job import TINY_SPEC

    data = load_dataset(tiny_dataset.file_path)
    starts = segment_starts(data, 32, 8)
    rng = np.random.default_rng(0)
    first, second = rng.choice(starts, 40), rng.choice(starts, 40)
    window = np.arange(32)
    obs1, obs2 = (
        data.observations[first[:, None] + window],
        data.observations[second[:, None] + window],
    )
    # The authors' sign: -1 where the first segment moved further.
    moved = data.qpos[first + 31, 0] - data.qpos[first, 0]
    moved_second = data.qpos[second + 31, 0] - data.qpos[second, 0]
    src = tmp_path / "walker_hum_train.hdf5"
    with h5py.File(src, "w") as h5:
        h5["pref"] = np.where(moved > moved_second, -1, 1)[:, None]
        h5["obs1"], h5["obs2"] = obs1, obs2
    call_command(
        "import_feedback", str(src), dataset=tiny_dataset.name, attributes="speed"
    )
    call_command(
        "train_asm", feedback="walker_hum_train", dataset=tiny_dataset.name, steps=20
    )
    model = ModelArtifact.objects.get(kind=ModelArtifact.Kind.ASM)

    study = services.study_create(
        name="evaluated", dataset=tiny_dataset, n_pairs=4, gold_rate=0
    )
    job = services.job_create(
        kind=Job.Kind.EVALUATE,
        study=study,
        config={
            "spec": {**TINY_SPEC, "algorithms": ["AlignDiff"], "covering": []},
            "model": model.pk,
        },
        created_by=None,
    )
    job = services.job_run(job=job)
    assert job.status == Job.Status.DONE, job.error + job.log
    assert [row["algorithm"] for row in job.metrics["table"]] == ["AlignDiff"]
    # The planner ranks with that model: its attribute model is the imported one.
    from django.conf import settings

    from learning.models.asm import load_asm

    planner = ModelArtifact.objects.get(kind=ModelArtifact.Kind.PLANNER)
    used = load_asm(Path(settings.MEDIA_ROOT) / planner.path / "asm.pt")
    trained = load_asm(Path(settings.MEDIA_ROOT) / model.path / "asm.pt")
    assert used.attributes == ("speed",) and used.version == trained.version


def test_the_authors_hopper_feedback_trains_a_model_of_their_gym_hopper(
    db, tmp_path, capsys
):
    src = tmp_path / "hopper.hdf5"
    rng = np.random.default_rng(0)
    with h5py.File(src, "w") as h5:
        h5["observations"] = rng.normal(size=(1000, 11))
        h5["actions"] = rng.normal(size=(1000, 3))
    call_command("import_dataset", str(src), env="gym-hopper", name="authors-hopper")
    feedback = tmp_path / "hopper_hum_train.hdf5"
    write_authors_feedback(feedback, n=30, obs_dim=11)
    with pytest.raises(CommandError, match="names no attributes"):
        call_command("import_feedback", str(feedback), dataset="authors-hopper")
    call_command(
        "import_feedback",
        str(feedback),
        dataset="authors-hopper",
        attributes="speed,jump_height",
    )
    call_command(
        "train_asm", feedback="hopper_hum_train", dataset="authors-hopper", steps=10
    )
    model = ModelArtifact.objects.get(kind=ModelArtifact.Kind.ASM)
    assert model.env == "gym-hopper"
    assert model.config["attributes"] == ["speed", "jump_height"]
