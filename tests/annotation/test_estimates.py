"""Every long action says how long it will take for the chosen settings before
it starts (learning.evaluation.durations' measured figures, on the forms and as JSON)."""

from __future__ import annotations

import dataclasses
import io

import pytest

from annotation import services
from annotation.models import Role
from learning.data.behaviours import COSTS
from learning.evaluation.durations import (
    UNIT_SECONDS,
    describe,
    experiment_seconds,
    generation_seconds,
)
from learning.evaluation.experiment import ExperimentSpec
from learning.planning.planner import PlannerSettings


def test_every_unit_has_a_measured_figure():
    needed = {
        "asm_step",
        "relabel_step",
        "idm_training",
        "AlignDiff_trial_step_fixed",
        "AlignDiff_trial_step_per_denoise",
        "AlignDiff_physics_check_step",
        "video_set_second",
    }
    for name in ("AlignDiff", "GC", "SM", "TDL"):
        needed.add(f"{name}_train_step")
    for name in ("GC", "SM", "TDL"):
        needed.add(f"{name}_trial_step")
    assert needed <= set(UNIT_SECONDS)
    assert all(value > 0 for value in UNIT_SECONDS.values())


def test_the_estimate_follows_the_settings():
    fast = {"n_candidates": 32, "sampler": "dpm", "steps": 3, "actions_per_plan": 4}
    base = ExperimentSpec(planner=PlannerSettings.from_dict(fast))
    total = experiment_seconds(base, "walker", dataset_steps=50_000)["total"]
    longer = dataclasses.replace(base, train_steps={"AlignDiff": 12_000})
    more = dataclasses.replace(base, n_trials=base.n_trials * 4)
    heavier = dataclasses.replace(
        base, planner=PlannerSettings.from_dict({**fast, "n_candidates": 256})
    )
    checked = dataclasses.replace(
        base,
        planner=PlannerSettings.from_dict(
            {**fast, "action_source": "inverse_dynamics", "physics_check": 32}
        ),
    )
    for spec in (longer, more, heavier, checked):
        assert experiment_seconds(spec, "walker", dataset_steps=50_000)["total"] > total
    reused = experiment_seconds(base, "walker", dataset_steps=50_000, trains=False)
    assert reused["total"] < total and "training AlignDiff" not in reused


def test_generating_data_is_estimated_for_every_robot(monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    for env in COSTS:  # the robots data is generated for
        one = generation_seconds(env=env, steps=50_000, workers=1)
        assert one is not None and one > 0
        # Two workers share the steps; more workers than cores do not help.
        assert generation_seconds(env=env, steps=50_000, workers=2) == one / 2
        assert generation_seconds(env=env, steps=50_000, workers=8) == one / 2
        assert generation_seconds(env=env, steps=100_000, workers=1) == 2 * one
    assert generation_seconds(env="gym-hopper", steps=1000) is None


def test_generate_dataset_says_how_long_it_will_take(tmp_path, monkeypatch):
    from django.core.management import call_command

    out = io.StringIO()
    call_command(
        "generate_dataset",
        "--env=humanoid",
        "--steps=3",
        "--episode-steps=3",
        f"--out={tmp_path / 'h.h5'}",
        stdout=out,
    )
    expected = describe(generation_seconds(env="humanoid", steps=3))
    assert f"Estimated duration: {expected}" in out.getvalue()


def test_durations_read_as_people_say_them():
    assert describe(12) == "about 10 s"
    assert describe(61) == "about 2 min"
    assert describe(6600) == "about 1 h 50 min"
    assert describe(7200) == "about 2 h"


@pytest.fixture
def study(tiny_dataset):
    owner = services.user_create_with_role(
        username="boss", password="pw-boss-123", role=Role.ADMIN
    )
    return services.study_create(
        name="estimates", dataset=tiny_dataset, n_pairs=4, gold_rate=0, owner=owner
    )


def _seconds(client, url, **params):
    response = client.get(url, params)
    assert response.status_code == 200, response.content
    return response.json()["seconds"]


def test_the_forms_show_an_estimate_and_the_endpoint_follows_changes(study, client):
    client.login(username="boss", password="pw-boss-123")
    results = client.get(f"/studies/{study.pk}/results/").content.decode()
    assert "Estimated duration: <span" in results and "about " in results
    detail = client.get(f"/studies/{study.pk}/").content.decode()
    assert f'data-estimate-url="/studies/{study.pk}/estimate/train_asm.json"' in detail

    url = f"/studies/{study.pk}/estimate/evaluate.json"
    form = {
        "algorithms": ["AlignDiff", "GC"],
        "preset": "cpu-demo",
        "planner": "idm",
        "diffuser": "long",
        "labels": 3200,
        "seeds": 1,
        "trials": 32,
    }
    one = _seconds(client, url, **form)
    three = _seconds(client, url, **{**form, "seeds": 3})
    short = _seconds(client, url, **{**form, "diffuser": ""})
    assert one < three and short < one
    # GC trained as long as AlignDiff: the estimate grows by about that time.
    fair = _seconds(client, url, **{**form, "budget": "equal"})
    assert fair > one + 2000
    paper = client.get(url, {**form, "preset": "paper", "diffuser": ""}).json()
    assert paper["seconds"] is None and "no measured duration" in paper["text"]

    bad = client.get(url, {**form, "trials": 2})
    assert bad.status_code == 400 and "trials" in bad.json()["error"]
    assert client.get(f"/studies/{study.pk}/estimate/nothing.json").status_code == 404

    asm = f"/studies/{study.pk}/estimate/train_asm.json"
    quick = _seconds(client, asm, source="synthetic", preset="cpu-demo", seed=0)
    slow = _seconds(
        client, asm, source="synthetic", preset="cpu-demo", seed=0, steps=6000
    )
    assert slow > quick


def test_someone_elses_study_gets_no_estimate(study, client):
    services.user_create_with_role(
        username="other", password="pw-other-123", role=Role.ADMIN
    )
    client.login(username="other", password="pw-other-123")
    response = client.get(f"/studies/{study.pk}/estimate/evaluate.json")
    assert response.status_code in (403, 404)
