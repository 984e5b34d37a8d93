import dataclasses

import h5py
import numpy as np
import pytest

from learning.data.datasets import BehaviourData, dataset_hash, save_dataset
from learning.data.quantities import env_spec
from learning.labels.synthetic_labels import synthetic_feedback
from learning.models.asm import ASMConfig, observation_stats
from learning.models.relabel import (
    DEFAULT_HORIZONS,
    load_strengths,
    normalise_strengths,
    relabel_dataset,
    relabel_file,
    strengths_path,
)
from learning.models.train_asm import train_asm

TINY = ASMConfig(
    embed_dim=16,
    n_heads=2,
    n_layers=1,
    ff_mult=2,
    patch=4,
    max_length=100,
    batch_size=8,
    steps=3,
    eval_every=3,
)
EPISODES = (140, 40, 110)  # steps per episode


@pytest.fixture(scope="module")
def walker():
    spec = env_spec("walker")
    rng = np.random.default_rng(0)
    n = sum(EPISODES)
    data = BehaviourData(
        observations=rng.normal(size=(n, spec.obs_dim)).astype(np.float32),
        actions=np.zeros((n, spec.act_dim), np.float32),
        rewards=np.zeros(n, np.float32),
        terminals=np.zeros(n, bool),
        timeouts=np.zeros(n, bool),
        qpos=rng.normal(scale=0.3, size=(n, spec.nq)),
        qvel=rng.normal(size=(n, spec.nv)),
        episode_ids=np.repeat(np.arange(len(EPISODES)), EPISODES).astype(np.int32),
        metadata={"env": "walker"},
    )
    mean, std = observation_stats(data.observations)
    asm = train_asm(
        TINY,
        obs_mean=mean,
        obs_std=std,
        pairs=synthetic_feedback(data, 16, seed=0, progress=False),
        seed=0,
        progress=False,
    )
    return data, asm


def test_normalisation_maps_min_to_zero_and_max_to_one():
    raw = np.array([[-3.0, 2.0, 5.0], [1.0, 4.0, 5.0], [-1.0, 3.0, 5.0]])
    low, high = raw.min(0), raw.max(0)
    value = normalise_strengths(raw, low, high)
    np.testing.assert_allclose(value[:, 0], [0.0, 1.0, 0.5])
    np.testing.assert_allclose(value[:, 1], [0.0, 1.0, 0.5])
    np.testing.assert_allclose(value[:, 2], 0.5)  # an empty range says nothing
    outside = normalise_strengths(np.array([[-5.0, 10.0, 5.0]]), low, high)
    np.testing.assert_allclose(outside, [[0.0, 1.0, 0.5]])
    unclipped = normalise_strengths(np.array([[-7.0, 2.0, 5.0]]), low, high, clip=False)
    assert unclipped[0, 0] == pytest.approx(-1.0)


def test_relabelled_windows_count_and_shapes(walker):
    data, asm = walker
    horizon = DEFAULT_HORIZONS["walker"]
    labels = relabel_dataset(asm, data, progress=False)
    expected = sum(length - horizon + 1 for length in EPISODES)
    k = len(asm.attributes)
    assert labels.horizon == 32 and len(labels) == expected
    assert (
        labels.raw.shape == labels.normalised.shape == labels.std.shape == (expected, k)
    )
    assert (
        labels.window_starts[0] == 0
        and labels.window_starts[-1] == sum(EPISODES) - horizon
    )
    assert labels.attributes[-1] == "humanness"
    np.testing.assert_array_equal(labels.labelled, [True, True, True, True, False])
    np.testing.assert_allclose(labels.normalised[:, :4].min(0), 0.0, atol=1e-6)
    np.testing.assert_allclose(labels.normalised[:, :4].max(0), 1.0, atol=1e-6)
    np.testing.assert_array_equal(labels.normalised[:, 4], 0.5)  # never labelled
    assert labels.model_version == asm.version

    # The first window's strength is the model's prediction for it.
    mean, _ = asm.predict(data.observations[None, :horizon])
    np.testing.assert_allclose(labels.raw[0], mean[0], atol=1e-5)

    strided = relabel_dataset(asm, data, horizon=20, stride=10, progress=False)
    assert len(strided) == sum((length - 20) // 10 + 1 for length in EPISODES)


def test_relabel_file_writes_strengths_beside_the_dataset(walker, tmp_path):
    data, asm = walker
    dataset = tmp_path / "walker.h5"
    save_dataset(dataset, dataclasses.replace(data))
    out = relabel_file(asm, dataset, horizon=16, stride=4, progress=False)
    assert out == strengths_path(dataset) == tmp_path / "walker.strengths.h5"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    with h5py.File(out) as h5:
        assert set(h5) >= {"window_starts", "raw", "normalised", "std"}
    labels = load_strengths(out)
    assert labels.horizon == 16 and labels.stride == 4
    assert labels.attributes == asm.attributes
    assert labels.dataset_sha256 == dataset_hash(dataset)
    assert labels.normalised.shape == (len(labels.window_starts), len(asm.attributes))
    assert labels.labelled.dtype == bool and labels.model_version == asm.version
