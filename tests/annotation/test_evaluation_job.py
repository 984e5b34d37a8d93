"""The evaluation job end to end on the tiny dataset, the results page and the
playground's service loop (a real planner, a real simulator, real frames)."""

import json
import threading
import time

import pytest
from django.contrib.auth.models import User
from django.urls import reverse

from annotation import services
from annotation.models import (
    BehaviourDataset,
    Job,
    ModelArtifact,
    PlaygroundSession,
    Role,
    Study,
)

# Tiny: a few training steps each, two trials, short runs. The figures mean
# nothing; every stage runs and writes what the page shows.
TINY_SPEC = {
    "algorithms": ["AlignDiff", "GC", "SM", "TDL"],
    "labels": 60,
    "segment_length": 32,
    "train_steps": {"AlignDiff": 20, "GC": 20, "SM": 20, "TDL": 20},
    "train_options": {"TDL": {"reward_steps": 20}},
    "asm_steps": 40,
    "seeds": [0],
    "n_trials": 2,
    "trial_steps": 64,
    "planner": {"n_candidates": 4, "steps": 2, "actions_per_plan": 4},
    "switching_steps": 24,
    "covering": ["speed"],
    "covering_trials": 2,
}


@pytest.fixture
def owner(db):
    return services.user_create_with_role(
        username="boss", password="pw-boss-123", role=Role.ADMIN
    )


@pytest.fixture(scope="module")
def _evaluation(django_db_setup, django_db_blocker, tiny_shards):
    """One evaluation job for the tests that read its results: it trains and
    evaluates four algorithms (about 25 s), so it runs once per module, its
    rows committed; each test reads them in its own rolled-back transaction.
    A ``transaction=True`` test flushes the database after it, which
    pytest-django runs after the others: the job runs again for it."""
    from tests.conftest import make_tiny_dataset, remove_tiny_dataset_files

    with django_db_blocker.unblock():
        admin = services.user_create_with_role(
            username="evaluating-admin", password="pw-admin-123", role=Role.ADMIN
        )
        dataset = make_tiny_dataset(tiny_shards)
        study = services.study_create(
            name="evaluated", dataset=dataset, n_pairs=4, gold_rate=0, owner=admin
        )
        job = Job.objects.create(
            kind=Job.Kind.EVALUATE,
            study=study,
            config={"spec": TINY_SPEC, "model": None},
            created_by=admin,
        )
        job = services.job_run(job=job)
        assert job.status == Job.Status.DONE, job.error + job.log
    yield study.pk, job.pk
    with django_db_blocker.unblock():
        Job.objects.filter(pk=job.pk).delete()
        ModelArtifact.objects.filter(study_id=study.pk).delete()
        Study.objects.filter(pk=study.pk).delete()
        BehaviourDataset.objects.filter(pk=dataset.pk).delete()
        User.objects.filter(pk=admin.pk).delete()
        remove_tiny_dataset_files(dataset)


@pytest.fixture
def evaluated(db, _evaluation):
    """(study, job) of the module's evaluation job."""
    study_pk, job_pk = _evaluation
    return Study.objects.get(pk=study_pk), Job.objects.get(pk=job_pk)


@pytest.fixture
def study_owner(evaluated):
    """The admin who owns the evaluated study."""
    return evaluated[0].owner


def test_one_evaluation_job_trains_and_evaluates_every_algorithm(evaluated):
    study, job = evaluated
    results = json.loads((job.work_dir / "results.json").read_text())
    names = [row["algorithm"] for row in results["table"]]
    assert names == ["AlignDiff", "GC", "SM", "TDL"]
    for row in results["table"]:
        for judge in ("asm", "script"):
            assert 0.0 <= row[f"{judge}_mean"] <= 1.0
        assert row["decisions_per_second"] > 0
    for name in ("mae_curves.png", "switching.png", "covering_speed.png"):
        assert (job.work_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| AlignDiff |" in (job.work_dir / "table.md").read_text()
    planner = ModelArtifact.objects.get(kind=ModelArtifact.Kind.PLANNER)
    assert planner.study == study and job.artifact == planner
    assert job.metrics["table"] == results["table"]


def test_results_page_shows_the_table_and_plots(client, evaluated, study_owner):
    study, job = evaluated
    client.force_login(study_owner)
    page = client.get(reverse("study_results", args=[study.pk]))
    assert page.status_code == 200
    html = page.content.decode()
    for name in ("AlignDiff", "GC", "SM", "TDL"):
        assert f'data-algorithm="{name}"' in html
    assert 'data-plot="mae_curves.png"' in html
    # Seed 0 is a tuning seed, and the page says these are no figures to report.
    assert 'data-seed-set="tuning"' in html and "not figures to report" in html
    # Both units under both judges, and the paper's Walker figure beside ours.
    row = html.split('data-algorithm="AlignDiff"')[1].split("</tr>")[0]
    assert row.count("±") == 5  # ours and authors' twice, the paper's
    assert "0.621 ± 0.023" in row
    assert 'data-authors="asm">–' not in row
    assert 'id="pg-start"' in html  # a planner exists, so the playground shows
    # Its sliders start at Walker's default targets: speed 0.5 and stride 0.8
    # asked, the rest at 0.5 and not asked.
    sliders = {
        part.split('"', 1)[0]: part.split("</div>", 1)[0]
        for part in html.split('class="pg-attribute" data-attribute="')[1:]
    }
    assert {"speed", "stride", "torso_height"} <= set(sliders)
    for name, row in sliders.items():
        asked = {"speed": "0.50", "stride": "0.80"}.get(name)
        assert ("checked" in row) == (asked is not None), name
        assert f'value="{asked or "0.50"}"' in row, row
    # The plot files are served to the study's admin.
    src = html.split('data-plot="mae_curves.png"')[0].rsplit('src="', 1)[1]
    image = client.get(src.split('"')[0].replace("&amp;", "&"))
    assert image.status_code == 200
    # The job's own page shows the MAE curves and links to the results.
    status = client.get(reverse("job_status", args=[job.pk])).json()
    assert (
        status["curves_url"]
        .split("?")[0]
        .endswith(f"{job.work_dir.name}/mae_curves.png")
    )
    detail = client.get(job.get_absolute_url()).content.decode()
    assert 'id="job-results"' in detail
    # The finished run's models can be evaluated again, but only by a run
    # that would have trained the same: the form's 3200 labels are not 60.
    assert f'<option value="{job.pk}">from run #{job.pk}</option>' in html
    refused = client.post(
        reverse("job_evaluate", args=[study.pk]),
        {"algorithms": ["GC"], "preset": "cpu-demo", "planner": "fast",
         "labels": "3200", "seeds": "1", "trials": "4", "models_from": str(job.pk)},
    )  # fmt: skip
    assert refused.status_code == 400
    assert "labels: 60 there, 3200 here" in refused.content.decode()
    assert study.jobs.count() == 1


def _run_in_thread(session_id: int) -> None:
    from django.db import connection

    try:
        services.playground_run(session_id=session_id)
    finally:
        connection.close()


@pytest.mark.django_db(transaction=True)
def test_the_playground_loop_follows_target_changes_and_stops(evaluated, study_owner):
    """The loop runs in another thread (its own database connection), as in a
    worker: the rows it reads must be committed, hence transaction=True."""
    study, _ = evaluated
    planner = ModelArtifact.objects.get(kind=ModelArtifact.Kind.PLANNER)
    assert planner.config["labelled"] == [
        "speed",
        "torso_height",
        "stride",
        "leg_preference",
    ]
    session = services.playground_start(study=study, artifact=planner, user=study_owner)
    services.playground_set_target(
        session=session, target={"speed": 0.9}, mask=["speed"]
    )
    worker = threading.Thread(target=_run_in_thread, args=(session.pk,))
    worker.start()
    try:
        deadline = time.monotonic() + 120
        state = {}
        while time.monotonic() < deadline:
            state = services.playground_state(session=session)
            if state.get("step", 0) >= 8:
                break
            time.sleep(0.2)
        assert state.get("step", 0) >= 8, state
        assert (session.media_dir / "frame.jpg").read_bytes()[:2] == b"\xff\xd8"
        assert state["history"][-1]["target"]["speed"] == pytest.approx(0.9)
        services.playground_set_target(
            session=session, target={"speed": 0.1}, mask=["speed"]
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            state = services.playground_state(session=session)
            if state["history"][-1]["target"]["speed"] == pytest.approx(0.1):
                break
            time.sleep(0.2)
        assert state["history"][-1]["target"]["speed"] == pytest.approx(0.1)
    finally:
        services.playground_stop(session=session)
        worker.join(timeout=60)
    session.refresh_from_db()
    assert session.status == PlaygroundSession.Status.STOPPED
    assert not worker.is_alive()


def test_the_playground_runs_the_planner_as_it_was_evaluated(evaluated, study_owner):
    """Only the speed settings are the playground's own; warm start and where
    the actions come from stay as the evaluation ran them."""
    import dataclasses

    from django.conf import settings

    from learning.evaluation.experiment import load_planner_bundle
    from learning.planning.planner import PlannerSettings
    from learning.planning.playground import playground_planner

    study, _ = evaluated
    planner = ModelArtifact.objects.get(kind=ModelArtifact.Kind.PLANNER)
    session = services.playground_start(study=study, artifact=planner, user=study_owner)
    folder = settings.MEDIA_ROOT / planner.path
    evaluated_with = json.loads((folder / "bundle.json").read_text())["planner"]
    live = load_planner_bundle(folder, session.options)[0].settings
    options = playground_planner(evaluated_with, planner.env)
    assert session.options == options
    want = PlannerSettings.from_dict({**evaluated_with, **options})
    assert live == want
    assert live.warm_start == evaluated_with["warm_start"] is False
    assert (live.n_candidates, live.steps) == (32, 3)  # the playground's, not 4, 2
    assert {f.name for f in dataclasses.fields(live)} >= set(evaluated_with)


def test_playground_rejects_bad_targets(evaluated, study_owner):
    study, _ = evaluated
    planner = ModelArtifact.objects.get(kind=ModelArtifact.Kind.PLANNER)
    session = services.playground_start(study=study, artifact=planner, user=study_owner)
    with pytest.raises(services.ServiceError, match="unknown attributes"):
        services.playground_set_target(session=session, target={"flight": 0.5}, mask=[])
    with pytest.raises(services.ServiceError, match=r"lie in \[0, 1\]"):
        services.playground_set_target(
            session=session, target={"speed": 1.5}, mask=["speed"]
        )
    with pytest.raises(services.ServiceError, match="must be a number"):
        services.playground_set_target(
            session=session, target={"speed": "fast"}, mask=["speed"]
        )
    session.refresh_from_db()
    assert session.target == {}


def test_playground_instructions_change_the_target_or_are_refused(
    evaluated, study_owner
):
    study, _ = evaluated
    planner = ModelArtifact.objects.get(kind=ModelArtifact.Kind.PLANNER)
    session = services.playground_start(study=study, artifact=planner, user=study_owner)
    answer = services.playground_instruct(session=session, text="Please go faster")
    assert answer["understood"], answer
    assert (answer["attribute"], answer["direction"]) == ("speed", "increase")
    session.refresh_from_db()
    assert session.target["speed"] == pytest.approx(0.75)  # (0.5 + 1) / 2
    assert session.mask == ["speed"]
    services.playground_instruct(session=session, text="Go faster still")
    session.refresh_from_db()
    assert session.target["speed"] == pytest.approx(0.875)
    refused = services.playground_instruct(session=session, text="What time is it?")
    assert not refused["understood"] and "close enough" in refused["detail"]
    session.refresh_from_db()
    assert session.target["speed"] == pytest.approx(0.875)
    # humanness had no labels in this run: the planner cannot control it.
    cannot = services.playground_instruct(session=session, text="Be more human-like")
    assert not cannot["understood"] and "cannot control" in cannot["detail"]


def _evaluate_form(owner, **fields):
    from annotation.forms import EvaluateForm
    from tests.annotation.factories import make_study

    data = {
        "algorithms": ["AlignDiff", "GC"],
        "preset": "cpu-demo",
        "planner": "idm",
        "labels": "3200",
        "seeds": "1",
        "trials": "4",
        **fields,
    }
    return EvaluateForm(data, study=make_study(owner=owner), user=owner)


@pytest.mark.django_db
@pytest.mark.parametrize("choice", ["fast", "idm", "physics", "paper", ""])
def test_the_evaluate_forms_planner_choice_gives_real_planner_settings(owner, choice):
    from learning.evaluation.experiment import ExperimentSpec
    from learning.planning.planner import PlannerSettings

    form = _evaluate_form(owner, algorithms=["AlignDiff"], planner=choice)
    assert form.is_valid(), form.errors
    spec = ExperimentSpec.from_dict(json.loads(json.dumps(form.spec())))
    chosen = spec.planner
    assert isinstance(chosen, PlannerSettings)
    if choice == "paper":
        assert chosen == PlannerSettings() and chosen.steps_for("walker") == 10
    else:  # blank means fast: what a CPU runs in minutes, not hours
        assert (chosen.n_candidates, chosen.sampler, chosen.steps) == (32, "dpm", 3)
        assert chosen.actions_per_plan == 4 and chosen.spacing == "logsnr"
    if choice in ("idm", "physics"):  # the README's runs read actions off an IDM
        assert chosen.action_source == "inverse_dynamics" and chosen.elites == 4
        assert not chosen.warm_start
    else:
        assert chosen.action_source == "plan" and chosen.elites == 1
    # Only "physics" tries its plans in the simulator first.
    assert chosen.physics_check == (32 if choice == "physics" else 0)


@pytest.mark.django_db
def test_the_evaluate_forms_long_training_is_the_readme_runs_diffuser(owner):
    from learning.evaluation.experiment import ExperimentSpec, _with_overrides
    from learning.models.diffusion import preset_for

    form = _evaluate_form(owner, diffuser="long")
    assert form.is_valid(), form.errors
    spec = ExperimentSpec.from_dict(json.loads(json.dumps(form.spec())))
    preset = preset_for("cpu-demo", "walker")
    config = _with_overrides(preset, "AlignDiff", spec)
    assert (config.steps, config.prediction) == (12000, "v")
    assert (preset.steps, preset.prediction) == (3000, "epsilon")
    # Only AlignDiff's training changes; without the choice nothing does.
    assert _with_overrides(preset, "GC", spec) == preset
    plain = _evaluate_form(owner)
    assert plain.is_valid(), plain.errors
    spec = ExperimentSpec.from_dict(plain.spec())
    assert spec.train_steps == {} and spec.train_options == {}
    # Each form gets its own copy: changing one spec leaves the next form's alone.
    form.spec()["train_steps"]["AlignDiff"] = 5
    assert _evaluate_form(owner, diffuser="long").is_valid()
    assert services.evaluation.DIFFUSER_CHOICES["long"]["train_steps"] == {
        "AlignDiff": 12000
    }


@pytest.mark.django_db
@pytest.mark.parametrize(
    "fields, field, words",
    [
        ({"diffuser": "long", "preset": "paper"}, "diffuser", "cpu-demo preset's"),
        ({"diffuser": "longer"}, "diffuser", "not one of the available choices"),
        ({"planner": "idm-ish"}, "planner", "not one of the available choices"),
    ],
)
def test_the_evaluate_form_refuses_a_training_it_does_not_offer(
    owner, fields, field, words
):
    form = _evaluate_form(owner, **fields)
    assert not form.is_valid()
    assert words in " ".join(form.errors[field])
