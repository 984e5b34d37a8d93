"""`manage.py evaluate`: one run trains and evaluates every algorithm, and
bad options are refused before anything is trained."""

import json
from pathlib import Path

import pytest
import torch
from django.conf import settings
from django.core.management import CommandError, call_command

from annotation import services
from annotation.models import Job, ModelArtifact, Role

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
    # Reporting seeds by default; the table has the authors' areas and the
    # training steps (TDL: its reward model's too).
    results = json.loads((job.work_dir / "results.json").read_text())
    assert results["spec"]["seeds"] == [100] and results["seed_set"] == "reporting"
    rows = {row["algorithm"]: row for row in results["table"]}
    assert {name: rows[name]["train_steps"] for name in rows} == {
        "AlignDiff": 10, "GC": 10, "SM": 10, "TDL": 20,
    }  # fmt: skip
    for row in rows.values():
        assert 0.0 <= row["asm_authors_mean"] <= 1.0
        assert 0.0 <= row["script_authors_mean"] <= 1.0
    assert "Attribute model, authors'" in out and "reporting seed(s)" in out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--study", "999"], "no study with id 999"),
        (["--option", "TDL.reward_steps"], "NAME=VALUE"),
        (["--option", "reward_steps=3"], "NAME.FIELD=VALUE"),
        (["--option", "XYZ.steps=3"], "unknown algorithms"),
        (["--steps", "GC"], "NAME=VALUE"),
        (["--asm-steps", "0"], "asm_steps must be >= 1"),
        # A misspelt or impossible planner setting, before any training.
        (
            ["--planner", "n_candiates=64"],
            "unknown PlannerSettings fields.*n_candiates.*valid: n_candidates",
        ),
        (["--planner", "sampler=euler"], "unknown sampler 'euler'"),
        (["--seeds", "0"], "--seeds: the number of seeds must be 1-100"),
    ],
)
def test_bad_options_are_refused_and_nothing_runs(study, args, message):
    if args[0] != "--study":
        args = ["--study", str(study.pk), *args]
    with pytest.raises(CommandError, match=message):
        call_command("evaluate", *args)
    assert not Job.objects.exists()


def test_an_inverse_dynamics_planner_trains_its_model_into_the_run(study):
    """With ``action_source=inverse_dynamics`` the run trains the inverse
    dynamics model beside the diffuser and counts it in AlignDiff's time."""
    drop = ("GC=10", "SM=10", "TDL=10", "--option", "TDL.reward_steps=10")
    args = [a for a in TINY if a not in drop]
    at = args.index("--planner") + 1
    args[at:at] = ["action_source=inverse_dynamics", "elites=2"]
    call_command("evaluate", "--study", str(study.pk), "--algorithms", "AlignDiff",
                 "--option", "AlignDiff.idm_steps=200", *args)  # fmt: skip
    job = Job.objects.get(kind=Job.Kind.EVALUATE)
    assert job.status == Job.Status.DONE
    folder = job.work_dir / "models" / "AlignDiff"
    diffuser = json.loads((folder / "train.json").read_text())["seconds"]
    results = json.loads((job.work_dir / "results.json").read_text())
    (row,) = results["table"]
    stored = torch.load(folder / "idm.pt", weights_only=False)
    # Trained with the run's idm_* option, on the actions the simulator ran.
    assert stored["config"]["steps"] == 200
    assert stored["metrics"]["labels"] == "executed"
    idm = stored["metrics"]["seconds"]
    assert row["train_seconds"] == pytest.approx(diffuser + idm, abs=0.11)
    assert results["spec"]["planner"]["action_source"] == "inverse_dynamics"
    # The published planner loads as evaluated (inverse dynamics, 2 elites),
    # with the caller's settings over those.
    from learning.evaluation.experiment import load_planner_bundle

    artifact = ModelArtifact.objects.get(kind=ModelArtifact.Kind.PLANNER)
    folder = Path(settings.MEDIA_ROOT) / artifact.path
    planner, _, _ = load_planner_bundle(folder, {"n_candidates": 3})
    assert planner.settings.action_source == "inverse_dynamics"
    assert (planner.settings.elites, planner.settings.n_candidates) == (2, 3)
    assert planner.inverse_dynamics is not None


def test_a_job_can_evaluate_a_finished_jobs_models_with_other_settings(study, capsys):
    """``--reuse-models JOB``: another planner setting without training again;
    a job that trained otherwise is refused and no job is created, and so is
    one on reporting seeds (the default set) unless it says ``--final``."""
    args = [a for a in TINY if a not in ("AlignDiff=10", "SM=10", "TDL=10")]
    args = args[: args.index("--option")] + args[args.index("--planner") :]
    call_command("evaluate", "--study", str(study.pk), "--algorithms", "GC", *args)
    first = Job.objects.get(kind=Job.Kind.EVALUATE)
    capsys.readouterr()
    call_command("evaluate", "--study", str(study.pk), "--algorithms", "GC",
                 *args, "--trials", "3", "--reuse-models", str(first.pk),
                 "--final")  # fmt: skip
    second = Job.objects.exclude(pk=first.pk).get()
    assert second.status == Job.Status.DONE and "| GC |" in capsys.readouterr().out
    assert second.config["models_from"] == first.pk
    assert f"trained models from evaluation job {first.pk}" in second.log
    results = json.loads((second.work_dir / "results.json").read_text())
    assert results["models_from"]["source"] == str(first.work_dir.resolve())
    assert results["spec"]["n_trials"] == 3
    assert results["spec"]["seeds"] == [100] and results["seed_set"] == "reporting"
    checkpoint = "models/GC/checkpoint.pt"
    assert (second.work_dir / checkpoint).read_bytes() == (
        first.work_dir / checkpoint
    ).read_bytes()
    for extra, message in [
        (["--reuse-models", "999"], "no evaluation job 999"),
        (["--reuse-models", str(first.pk), "--labels", "70"], "labels: 60 there"),
        (["--reuse-models", str(first.pk), "--algorithms", "SM"], "did not train"),
        (["--reuse-models", str(first.pk)], r"seed\(s\) 100 are reporting seeds"),
    ]:
        with pytest.raises(CommandError, match=message):
            call_command(
                "evaluate",
                "--study",
                str(study.pk),
                "--algorithms",
                "GC",
                *args,
                *extra,
            )
    assert Job.objects.count() == 2
