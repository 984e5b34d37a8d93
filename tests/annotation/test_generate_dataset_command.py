"""`manage.py generate_dataset`: MPC settings and action noise from the command line."""

import pytest
from django.core.management import CommandError, call_command

from learning.data.datasets import load_dataset


def _generate(out, *arguments):
    """Two 3-step walker episodes into ``out``."""
    call_command(
        "generate_dataset",
        "--env=walker",
        "--steps=6",
        "--episode-steps=3",
        f"--out={out}",
        *arguments,
    )


def test_planner_options_and_action_noise_reach_the_data(tmp_path):
    out = tmp_path / "walker-small.h5"
    _generate(
        out,
        "--planner",
        "n_samples=8",
        "temperature=0.05",
        "--cost",
        "w_upright=10",
        "--action-noise=0.1",
    )
    data = load_dataset(out, env="walker")
    assert data.n_steps == 6
    generator = data.metadata["generator"]
    assert generator["planner"]["n_samples"] == 8
    assert generator["planner"]["temperature"] == 0.05
    assert generator["action_noise"] == 0.1
    assert generator["cost_weights"]["w_upright"] == 10.0
    assert data.metadata["plan"]["action_noise"] == 0.1
    assert data.metadata["plan"]["cost"] == {"w_upright": 10.0}

    # The same out path with other settings is refused, and its shards stay.
    with pytest.raises(ValueError, match="another plan"):
        _generate(out, "--planner", "n_samples=16")
    assert len(list((tmp_path / "walker-small.h5.parts").glob("episode_*.h5"))) == 2


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--planner", "n_samples"], "--planner takes NAME=VALUE, got 'n_samples'"),
        (["--planner", "samples=8"], "unknown planner option 'samples'"),
        (["--planner", "n_samples=1"], "n_samples must be at least 2"),
        (["--action-noise=1.5"], r"--action-noise must lie in \[0, 1\]"),
        (["--cost", "w_upright"], "--cost takes NAME=VALUE, got 'w_upright'"),
        (["--cost", "w_up=3"], "--cost: unknown WalkerCost option 'w_up'"),
        (["--celery", "--cost", "w_upright=3"], "not supported with --celery"),
        (["--celery", "--mode-steps=2"], "not supported with --celery"),
        (["--celery", "--register"], "--register is for local generation"),
    ],
)
@pytest.mark.django_db
def test_bad_settings_are_refused_before_anything_runs(tmp_path, arguments, message):
    out = tmp_path / "never.h5"
    with pytest.raises(CommandError, match=message):
        _generate(out, *arguments)
    assert not out.exists()
    assert not (tmp_path / "never.h5.parts").exists()


@pytest.mark.django_db
def test_register_makes_a_ready_dataset_a_study_can_use(tmp_path):
    from annotation.models import BehaviourDataset
    from annotation.services import study_create

    out = tmp_path / "walker-registered.h5"
    _generate(out, "--register")
    dataset = BehaviourDataset.objects.get(name="walker-registered")
    assert dataset.status == BehaviourDataset.Status.READY
    assert dataset.file_path == out
    assert (dataset.steps_merged, dataset.episodes_merged) == (6, 2)
    assert dataset.metadata["content_hash"]
    study = study_create(
        name="registered", dataset=dataset, n_pairs=1, segment_length=2
    )
    assert study.dataset == dataset

    # A taken name is refused before a single episode runs.
    again = tmp_path / "other" / "walker-registered.h5"
    with pytest.raises(CommandError, match="named 'walker-registered' exists"):
        _generate(again, "--register")
    assert not again.parent.exists()


@pytest.mark.django_db
def test_register_refuses_a_file_name_that_is_no_slug(tmp_path):
    out = tmp_path / "walker data.h5"
    with pytest.raises(CommandError, match="'walker data' is not a slug"):
        _generate(out, "--register")
    assert not out.exists()


@pytest.mark.django_db
def test_register_on_a_database_not_set_up_says_what_to_run(tmp_path, monkeypatch):
    """A fresh clone's database has no tables until ``migrate``: the name check
    says so before anything is generated (the fault injected: the query fails
    as SQLite's does there)."""
    from django.db import OperationalError

    from annotation.models import BehaviourDataset

    def missing(*args, **kwargs):
        raise OperationalError("no such table: annotation_behaviourdataset")

    monkeypatch.setattr(BehaviourDataset.objects, "filter", missing)
    out = tmp_path / "walker-fresh.h5"
    with pytest.raises(CommandError, match="run manage.py migrate"):
        _generate(out, "--register")
    assert not out.exists()
    assert not (tmp_path / "walker-fresh.h5.parts").exists()


@pytest.mark.django_db
def test_celery_episodes_are_generated_with_the_asked_action_noise(tmp_path):
    """The dataset row carries the noise, so every worker's episode is pushed
    as asked; queueing the same dataset with other noise is refused."""
    from annotation import services
    from annotation.models import BehaviourDataset

    out = tmp_path / "walker-pushed.h5"
    _generate(out, "--celery", "--action-noise=0.2")
    dataset = BehaviourDataset.objects.get(name="walker-pushed")
    assert dataset.metadata["action_noise"] == 0.2
    shard = load_dataset(services.dataset_generate_shard(dataset=dataset, index=1))
    assert shard.metadata["generator"]["action_noise"] == 0.2
    with pytest.raises(CommandError, match="generated with action noise 0.2, not 0.0"):
        _generate(out, "--celery")
