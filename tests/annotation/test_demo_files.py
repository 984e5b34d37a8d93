"""The files the demo ships: they match their manifest and the dataset the demo
generates, they stay small, and installing them gives the results page, the
playground's planner and the evaluator's questionnaire."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from annotation import services
from annotation.demo import (
    DEMO_USERS,
    DemoSize,
    demo_planner_install,
    demo_questionnaire_ensure,
    demo_users_ensure,
)
from annotation.demo_files import (
    DEMO_FILES,
    MAX_BYTES,
    START_EPISODES,
    DemoFilesError,
    check_demo_files,
    dataset_plan,
    load_manifest,
    versions,
)
from annotation.models import Job, ModelArtifact, Questionnaire


def test_the_shipped_files_match_their_manifest_and_the_installed_versions():
    manifest = check_demo_files()
    assert manifest["versions"] == versions()
    assert manifest["dataset"]["plan"] == dataset_plan()
    assert {"planner/diffusion.pt", "planner/idm.pt", "run/results.json"} <= set(
        manifest["files"]
    )


def test_the_shipped_files_are_small():
    total = sum(p.stat().st_size for p in DEMO_FILES.rglob("*") if p.is_file())
    assert total <= MAX_BYTES
    assert load_manifest()["bytes"] <= total


def test_the_start_states_are_the_dataset_the_demo_generates():
    """The demo's generator, run again for episode 0, gives the shipped start
    states bit for bit: the planner was trained on the data the demo generates
    (same plan, same physics). The whole episode, since a fall late in it can
    rewind it to an early step."""
    from learning.data.datasets import load_dataset
    from learning.data.generate import plan_episodes, run_episode

    plan = dataset_plan()
    first = plan_episodes(
        plan["env"],
        total_steps=plan["total_steps"],
        episode_steps=plan["episode_steps"],
        seed=plan["seed"],
        action_noise=plan.get("action_noise", 0.0),
    )[0]
    again = run_episode(plan["env"], first)
    shipped = load_dataset(DEMO_FILES / "planner" / "starts.h5")
    assert len(set(shipped.episode_ids.tolist())) == START_EPISODES
    rows = shipped.episode_ids == shipped.episode_ids[0]
    for name in ("qpos", "qvel", "actions", "observations"):
        assert np.array_equal(getattr(again, name), getattr(shipped, name)[rows])


def _copy(tmp_path):
    folder = tmp_path / "demo_files"
    shutil.copytree(DEMO_FILES, folder)
    return folder


def test_a_changed_or_missing_file_is_named(tmp_path):
    folder = _copy(tmp_path)
    with (folder / "run" / "table.md").open("a") as handle:
        handle.write("edited\n")
    with pytest.raises(DemoFilesError, match="run/table.md differs"):
        check_demo_files(folder)
    folder = _copy(tmp_path / "again")
    (folder / "planner" / "idm.pt").unlink()
    with pytest.raises(DemoFilesError, match="planner/idm.pt is declared"):
        check_demo_files(folder)


def test_other_versions_ask_for_a_rebuild(tmp_path):
    folder = _copy(tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["versions"]["mujoco"] = "0.0.1"
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(
        DemoFilesError, match="built with mujoco 0.0.1.*build_demo_files"
    ):
        check_demo_files(folder)


@pytest.fixture
def demo_study(tiny_dataset):
    demo_users_ensure()
    owner = services.user_create_with_role(
        username=DEMO_USERS[0][0], password=DEMO_USERS[0][1], role=DEMO_USERS[0][2]
    )
    return services.study_create(
        name="Walker demo study", dataset=tiny_dataset, n_pairs=4, owner=owner
    )


def test_installing_gives_a_finished_evaluation_and_a_planner_once(demo_study, client):
    planner = demo_planner_install(study=demo_study)
    assert planner.kind == ModelArtifact.Kind.PLANNER and planner.study == demo_study
    job = Job.objects.get(study=demo_study, kind=Job.Kind.EVALUATE)
    assert job.status == Job.Status.DONE and job.artifact == planner
    assert demo_planner_install(study=demo_study) == planner  # not again
    assert Job.objects.filter(study=demo_study).count() == 1

    from django.conf import settings

    from learning.evaluation.experiment import load_planner_bundle

    policy, data, labels = load_planner_bundle(Path(settings.MEDIA_ROOT) / planner.path)
    assert labels.env == "walker" and data.n_steps == START_EPISODES * 500
    assert policy.settings.action_source == "inverse_dynamics"

    client.login(username=DEMO_USERS[0][0], password=DEMO_USERS[0][1])
    page = client.get(f"/studies/{demo_study.pk}/results/").content.decode()
    assert 'id="area-table"' in page and 'data-algorithm="AlignDiff"' in page
    # the share of trials that ended fallen, per algorithm
    assert len(re.findall(r"<td data-fallen>\d+%</td>", page)) == 4
    assert 'data-plot="mae_curves.png"' in page
    assert f'<option value="{planner.pk}">{planner}</option>' in page  # playground


@pytest.mark.slow
def test_the_demo_evaluator_finds_an_open_questionnaire(demo_study, client):
    planner = demo_planner_install(study=demo_study)
    size = DemoSize(questionnaire_attributes=("speed",), questionnaire_seconds=1.0)
    questionnaire = demo_questionnaire_ensure(
        study=demo_study, planner=planner, size=size
    )
    assert questionnaire.status == Questionnaire.Status.OPEN
    assert questionnaire.video_sets.count() == len(size.questionnaire_algorithms)
    again = demo_questionnaire_ensure(study=demo_study, planner=planner, size=size)
    assert again == questionnaire and questionnaire.respondents.count() == 1
    client.login(username=DEMO_USERS[2][0], password=DEMO_USERS[2][1])
    home = client.get("/").content.decode()
    assert 'id="my-questionnaires"' in home and questionnaire.name in home
