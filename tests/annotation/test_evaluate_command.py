"""`manage.py evaluate`: one run trains and evaluates every algorithm, and
bad options are refused before anything is trained."""

import json

import pytest
from django.core.management import CommandError, call_command

from annotation import services
from annotation.models import Job, Role

TINY = [
    "--labels", "60", "--asm-steps", "30", "--seeds", "1", "--trials", "2",
    "--trial-steps", "64", "--steps", "AlignDiff=10", "GC=10", "SM=10", "TDL=10",
    "--option", "TDL.reward_steps=10",
    "--planner", "n_candidates=2", "steps=1", "actions_per_plan=8",
    "--no-switching", "--no-covering",
]  # fmt: skip


@pytest.fixture
def study(tiny_dataset):
    owner = services.user_create_with_role(
        username="boss", password="pw-boss-123", role=Role.ADMIN
    )
    return services.study_create(
        name="cmd", dataset=tiny_dataset, n_pairs=4, gold_rate=0, owner=owner
    )


def test_evaluate_prints_the_table_of_every_algorithm(study, capsys):
    call_command("evaluate", "--study", str(study.pk), *TINY)
    out = capsys.readouterr().out
    for name in ("AlignDiff", "GC", "SM", "TDL"):
        assert f"| {name} |" in out
    job = Job.objects.get(kind=Job.Kind.EVALUATE)
    assert job.status == Job.Status.DONE
    spec = json.loads((job.work_dir / "spec.json").read_text())
    assert spec["train_options"] == {"TDL": {"reward_steps": 10}}
    assert spec["asm_steps"] == 30 and spec["trial_steps"] == 64


@pytest.mark.parametrize(
    "args, message",
    [
        (["--study", "999"], "no study with id 999"),
        (["--option", "TDL.reward_steps"], "NAME=VALUE"),
        (["--option", "reward_steps=3"], "NAME.FIELD=VALUE"),
        (["--option", "XYZ.steps=3"], "unknown algorithms"),
        (["--steps", "GC"], "NAME=VALUE"),
        (["--asm-steps", "0"], "asm_steps must be >= 1"),
    ],
)
def test_bad_options_are_refused_and_nothing_runs(study, args, message):
    if args[0] != "--study":
        args = ["--study", str(study.pk), *args]
    with pytest.raises(CommandError, match=message):
        call_command("evaluate", *args)
    assert not Job.objects.exists()
