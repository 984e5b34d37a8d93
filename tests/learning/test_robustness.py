"""Robustness variants: random-action episodes, mixed datasets, one tiny run."""

import json

import numpy as np
import pytest

from learning.data.datasets import episode_bounds, load_dataset
from learning.evaluation.experiment import ExperimentSpec
from learning.evaluation.robustness import (
    Variant,
    mixed_dataset,
    random_episodes,
    run_robustness,
)
from learning.evaluation.trials import initial_states


def test_random_episodes_are_random_actions_in_bounds():
    from learning.data.envs import make_env

    data = random_episodes("walker", 250, episode_steps=100, seed=3)
    env = make_env("walker")
    assert data.n_steps == 250
    assert [end - start for start, end in episode_bounds(data)] == [100, 100, 50]
    assert (data.actions >= env.action_low - 1e-6).all()
    assert (data.actions <= env.action_high + 1e-6).all()
    # Uniform: spread over the whole range, not a fixed policy.
    assert data.actions.std(axis=0).min() > 0.4
    data.validate()
    again = random_episodes("walker", 250, episode_steps=100, seed=3)
    np.testing.assert_array_equal(data.actions, again.actions)


def test_mixed_dataset_replaces_a_share_and_trials_start_in_behaviour(tiny_behaviour):
    mixed = mixed_dataset(tiny_behaviour, 0.5, seed=0)
    assert mixed.n_steps == tiny_behaviour.n_steps
    first_random = mixed.metadata["random_episodes_from"]
    kept = mixed.episode_ids < first_random
    assert 0 < kept.sum() < mixed.n_steps
    assert mixed.metadata["random_share"] == pytest.approx(1 - kept.mean())
    np.testing.assert_array_equal(
        mixed.observations[kept], tiny_behaviour.observations[: kept.sum()]
    )
    qpos, _ = initial_states(mixed, np.random.default_rng(0), 200)
    behaviour = {row.tobytes() for row in tiny_behaviour.qpos[: kept.sum()]}
    assert all(row.tobytes() in behaviour for row in qpos)
    with pytest.raises(ValueError, match="random share"):
        mixed_dataset(tiny_behaviour, 1.0)


def test_run_robustness_trains_one_aligndiff_per_variant(tiny_shards, tmp_path):
    from learning.data.generate import merge_shards

    merge_shards(tiny_shards, tmp_path / "tiny.h5")
    spec = ExperimentSpec.from_dict(
        {
            "labels": 40,
            "segment_length": 32,
            "asm_steps": 20,
            "train_steps": {"AlignDiff": 10},
            "seeds": [0],
            "n_trials": 2,
            "trial_steps": 64,
            "planner": {"n_candidates": 2, "steps": 1, "actions_per_plan": 8},
        }
    )
    variants = (
        Variant("50% random", random_share=0.5),
        Variant("60 labels", labels=60),
    )
    rows = run_robustness(
        tmp_path / "tiny.h5",
        tmp_path / "robust",
        spec,
        variants=variants,
        progress=False,
    )
    assert [row["setting"] for row in rows] == ["50% random", "60 labels"]
    for row in rows:
        assert 0.0 <= row["asm"] <= 1.0 and 0.0 <= row["script"] <= 1.0
    assert rows[1]["labels"] == 60
    mixed = load_dataset(tmp_path / "robust" / "50-random" / "dataset.h5")
    assert mixed.metadata["random_episodes_from"] >= 1
    stored = json.loads((tmp_path / "robust" / "robustness.json").read_text())
    assert stored == rows
    png = (tmp_path / "robust" / "robustness.png").read_bytes()
    assert png[:4] == b"\x89PNG"
    results = json.loads(
        (tmp_path / "robust" / "60-labels" / "results.json").read_text()
    )
    assert [r["algorithm"] for r in results["table"]] == ["AlignDiff"]
