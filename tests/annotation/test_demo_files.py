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
    START_EPISODE_COUNT,
    DemoFilesError,
    build_demo_files,
    build_demo_starts,
    check_demo_files,
    dataset_controller,
    dataset_plan,
    load_manifest,
    planned_episodes,
    start_episodes,
    versions,
)
from annotation.models import Job, ModelArtifact, Questionnaire


def test_the_shipped_files_match_their_manifest_and_the_installed_versions():
    manifest = check_demo_files()
    assert manifest["versions"] == versions()
    assert manifest["dataset"]["plan"] == dataset_plan()
    assert manifest["dataset"]["controller"] == dataset_controller()
    assert {"planner/diffusion.pt", "planner/idm.pt", "run/results.json"} <= set(
        manifest["files"]
    )


def test_the_shipped_files_are_small():
    total = sum(p.stat().st_size for p in DEMO_FILES.rglob("*") if p.is_file())
    assert total <= MAX_BYTES
    assert load_manifest()["bytes"] <= total


# Control steps of a regenerated episode that agree with the shipped one on
# any machine. The sampling controller amplifies a last-bit difference into a
# different trajectory: on an AMD EPYC with AVX-512, against the machine that
# built the files, the first start episode's actions agree exactly for 4 steps,
# to 5e-7 at the 5th, and part by 8e-3 at the 6th (numpy's and MuJoCo's
# vectorised arithmetic differ by CPU). A changed controller changes the very
# first action (by 0.06 with knot noise 0.3 for 0.4, 0.02 with a speed weight
# of 5 for 6).
AGREEING_STEPS = 4


def test_the_start_states_are_the_dataset_the_demo_generates():
    """The demo's generator, run again for the first start episode, gives the
    shipped start states: the planner was trained on the data the demo
    generates (same plan, same controller, same physics). To 1e-5 over the
    first `AGREEING_STEPS`; the whole episode bit for bit where this machine's
    arithmetic is the building machine's, and otherwise a trajectory of the
    same length that parts from it only after them."""
    from learning.data.datasets import load_dataset
    from learning.data.generate import run_episode

    plan = dataset_plan()
    chosen = start_episodes(plan)
    shipped = load_dataset(DEMO_FILES / "planner" / "starts.h5")
    assert shipped.metadata["start_episodes"] == chosen
    assert load_manifest()["dataset"]["start_episodes"] == chosen
    assert [e["index"] for e in shipped.metadata["episodes"]] == chosen
    again = run_episode(plan["env"], planned_episodes(plan)[chosen[0]])
    rows = shipped.episode_ids == shipped.episode_ids[0]
    assert again.n_steps == int(rows.sum())
    first = slice(0, AGREEING_STEPS)
    for name in ("qpos", "qvel", "actions", "observations"):
        ours, theirs = getattr(again, name), getattr(shipped, name)[rows]
        # to float32 rounding: another CPU may part in the last bits earlier
        np.testing.assert_allclose(
            ours[first], theirs[first], rtol=0, atol=1e-5, err_msg=name
        )
    same = all(
        np.array_equal(getattr(again, name), getattr(shipped, name)[rows])
        for name in ("qpos", "qvel", "actions", "observations")
    )
    print("whole episode bit for bit:", same)


def test_the_start_episodes_are_middle_gaits_of_distinct_modes():
    """Not the squat held still that the demo data begins with: the playground
    starts at the middle of every slider."""
    plan = dataset_plan()
    specs = planned_episodes(plan)
    chosen = start_episodes(plan)
    assert len(chosen) == START_EPISODE_COUNT and chosen == sorted(chosen)
    modes = [specs[index].mode for index in chosen]
    assert len({mode.name for mode in modes}) == START_EPISODE_COUNT
    for index, mode in zip(chosen, modes, strict=True):
        assert min(s.index for s in specs if s.mode.name == mode.name) == index
    speeds = [s.mode.target_speed for s in specs]
    assert all(min(speeds) < mode.target_speed < max(speeds) for mode in modes)
    assert 0 not in chosen  # walker-000: speed 0, a held squat


def test_the_shipped_labels_are_the_shipped_models_on_the_starts():
    """The start windows' labels: the shipped attribute model on the shipped
    starts, in the whole dataset's range (not the starts' own)."""
    from learning.data.datasets import load_dataset
    from learning.models.asm import load_asm
    from learning.models.relabel import load_strengths, relabel_dataset

    shipped = load_strengths(DEMO_FILES / "planner" / "strengths.h5")
    starts = load_dataset(DEMO_FILES / "planner" / "starts.h5")
    again = relabel_dataset(
        load_asm(DEMO_FILES / "planner" / "asm.pt", device="cpu"),
        starts,
        horizon=shipped.horizon,
        progress=False,
    )
    assert np.array_equal(again.window_starts, shipped.window_starts)
    assert np.allclose(again.raw, shipped.raw, atol=1e-5)
    labelled = shipped.labelled
    # the whole dataset's range holds the starts' outputs
    assert (shipped.raw_min[labelled] <= again.raw_min[labelled] + 1e-5).all()
    assert (shipped.raw_max[labelled] >= again.raw_max[labelled] - 1e-5).all()
    span = shipped.raw_max - shipped.raw_min
    expected = (shipped.raw[:, labelled] - shipped.raw_min[labelled]) / span[labelled]
    assert np.allclose(shipped.normalised[:, labelled], expected, atol=1e-5)


def test_rewriting_the_start_states_keeps_the_models(tmp_path, monkeypatch):
    """`build_demo_starts` on a copy, for a small plan (8 episodes of 40
    steps): the models and the run stay byte for byte, the starts are the
    plan's chosen episodes and the folder matches its new manifest."""
    import annotation.demo_files as demo_files
    from learning.data.datasets import load_dataset

    folder = _copy(tmp_path)
    small = {**dataset_plan(), "total_steps": 320, "episode_steps": 40}
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["dataset"]["plan"] = small
    (folder / "manifest.json").write_text(json.dumps(manifest))
    monkeypatch.setattr(demo_files, "dataset_plan", lambda: small)
    before = manifest["files"]
    written = build_demo_starts(
        out=folder, work=tmp_path / "work", workers=1, progress=False
    )
    assert check_demo_files(folder) == written
    chosen = start_episodes(small)
    assert written["dataset"]["start_episodes"] == chosen
    starts = load_dataset(folder / "planner" / "starts.h5")
    assert starts.n_steps == START_EPISODE_COUNT * 40
    assert [e["index"] for e in starts.metadata["episodes"]] == chosen
    changed = {name for name in before if before[name] != written["files"][name]}
    assert changed == {"planner/starts.h5", "planner/strengths.h5"}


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


def test_files_trained_on_another_controllers_data_ask_for_a_rebuild(tmp_path):
    folder = _copy(tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["dataset"]["controller"]["planner"]["noise_std"] = 0.25
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DemoFilesError, match="controller.*build_demo_files"):
        check_demo_files(folder)


def test_a_dataset_of_another_controller_is_refused(tmp_path, monkeypatch):
    """Data of the demo's plan generated by other planner settings is not
    trained on: the error names the settings, nothing is written."""
    import annotation.demo_files as demo_files
    from learning.data.behaviours import PLANNER_PRESETS
    from learning.data.generate import generate_dataset

    small = {**dataset_plan(), "total_steps": 8, "episode_steps": 8}
    monkeypatch.setattr(demo_files, "dataset_plan", lambda: small)
    dataset = tmp_path / "other.h5"
    generate_dataset(
        small["env"],
        total_steps=8,
        episode_steps=8,
        seed=small["seed"],
        planner=PLANNER_PRESETS["walker"].with_options(
            {"n_samples": "4", "horizon": "4"}
        ),
        out_path=dataset,
        progress=False,
    )
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="not the demo's dataset.*'planner'"):
        build_demo_files(out=out, work=tmp_path / "work", dataset=dataset)
    assert not out.exists()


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
    assert labels.env == "walker" and data.n_steps == START_EPISODE_COUNT * 500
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


def test_rewriting_the_starts_of_files_that_do_not_match_is_refused(tmp_path):
    """The start states are rewritten only over files that match their
    manifest (they keep its models); the command names what was wrong."""
    from django.core.management import CommandError, call_command

    folder = _copy(tmp_path)
    with (folder / "run" / "table.md").open("a") as handle:
        handle.write("edited\n")
    with pytest.raises(CommandError, match="run/table.md differs"):
        call_command(
            "build_demo_files", "--starts-only", "--out", str(folder), "--workers", "1"
        )
    assert (folder / "planner" / "starts.h5").read_bytes() == (
        DEMO_FILES / "planner" / "starts.h5"
    ).read_bytes()
    with pytest.raises(CommandError, match="drop --dataset"):
        call_command("build_demo_files", "--starts-only", "--dataset", "x.h5")
