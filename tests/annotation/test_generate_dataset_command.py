"""`manage.py generate_dataset`: MPC settings and action noise from the command line."""

import pytest
from django.core.management import CommandError, call_command

from learning.datasets import load_dataset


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
    _generate(out, "--planner", "n_samples=8", "temperature=0.05", "--action-noise=0.1")
    data = load_dataset(out, env="walker")
    assert data.n_steps == 6
    generator = data.metadata["generator"]
    assert generator["planner"]["n_samples"] == 8
    assert generator["planner"]["temperature"] == 0.05
    assert generator["action_noise"] == 0.1
    assert data.metadata["plan"]["action_noise"] == 0.1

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
        (["--celery", "--action-noise=0.2"], "not supported with --celery"),
    ],
)
def test_bad_settings_are_refused_before_anything_runs(tmp_path, arguments, message):
    out = tmp_path / "never.h5"
    with pytest.raises(CommandError, match=message):
        _generate(out, *arguments)
    assert not out.exists()
    assert not (tmp_path / "never.h5.parts").exists()
