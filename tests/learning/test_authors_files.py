"""The authors' released files (ZibinDong/AlignDiff-ICLR2024): feedback,
behaviour and relabelled strengths, written here in their layout and read
through this project's loaders."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from learning.data.datasets import DatasetError, import_dataset, load_dataset
from learning.data.envs import make_env
from learning.labels.feedback import FeedbackFileError, load_feedback_h5
from learning.models.asm import ASM_PRESETS, observation_stats
from learning.models.relabel import authors_window_starts, load_authors_strengths
from learning.models.train_asm import train_asm


def write_authors_feedback(path, *, n=40, length=8, obs_dim=24, n_attr=2, acts=False):
    """A ``{task}_hum_train.hdf5``: pref, obs1, obs2 (and act1, act2)."""
    rng = np.random.default_rng(5)
    obs1 = rng.normal(size=(n, length, obs_dim)).astype(np.float32)
    obs2 = rng.normal(size=(n, length, obs_dim)).astype(np.float32)
    # Attribute 0 follows the first observation entry's mean: -1 when obs1's
    # is larger (the authors' sign), so a model can learn it.
    first = obs1[:, :, 0].mean(1) > obs2[:, :, 0].mean(1)
    pref = np.stack([np.where(first, -1.0, 1.0), rng.integers(-1, 2, size=n)], axis=1)[
        :, :n_attr
    ]
    with h5py.File(path, "w") as h5:
        h5["pref"] = pref  # float64, as numpy writes it
        h5["obs1"] = obs1
        h5["obs2"] = obs2
        if acts:
            h5["act1"] = rng.normal(size=(n, length, 6))
            h5["act2"] = rng.normal(size=(n, length, 6))
    return pref, obs1, obs2


def test_the_authors_feedback_layout_loads_with_attribute_names(tmp_path):
    path = tmp_path / "walker_hum_train.hdf5"
    pref, obs1, obs2 = write_authors_feedback(path, acts=True)
    data = load_feedback_h5(path, attributes=["speed", "torso_height"], obs_dim=24)
    assert data.attributes == ("speed", "torso_height")
    assert data.start1 is None and data.start2 is None
    assert data.segment_length == 8 and len(data) == 40
    np.testing.assert_array_equal(data.pref, pref.astype(np.int8))
    np.testing.assert_array_equal(data.obs1, obs1)
    np.testing.assert_array_equal(data.obs2, obs2)
    assert data.act1.shape == (40, 8, 6)
    # The model's labels: +1 when the first segment is stronger.
    pairs = data.pairs()
    np.testing.assert_array_equal(pairs.labels, -pref.astype(np.int8))
    np.testing.assert_array_equal(pairs.obs1, obs1)
    assert pairs.mask.all() and pairs.attributes == data.attributes


@pytest.mark.parametrize(
    "kwargs, key, message",
    [
        ({}, "attributes", r"names no attributes.*2 column"),
        ({"attributes": ["speed"]}, "pref", r"2 attribute column.*1 attribute name"),
        ({"attributes": ["a", "a"]}, "attributes", "distinct"),
        ({"attributes": ["a", "b"], "obs_dim": 15}, "obs1", "24 wide.*15 wide"),
    ],
)
def test_the_authors_feedback_refuses_what_does_not_fit(tmp_path, kwargs, key, message):
    path = tmp_path / "f.hdf5"
    write_authors_feedback(path)
    with pytest.raises(FeedbackFileError, match=message) as error:
        load_feedback_h5(path, **kwargs)
    assert error.value.key == key and str(path) in str(error.value)


def test_named_attributes_in_the_file_must_match_the_asked_ones(tmp_path):
    path = tmp_path / "f.hdf5"
    write_authors_feedback(path)
    with h5py.File(path, "a") as h5:
        h5["attributes"] = np.array([b"speed", b"stride"])
    assert load_feedback_h5(path).attributes == ("speed", "stride")
    with pytest.raises(FeedbackFileError, match="names.*speed.*stride") as error:
        load_feedback_h5(path, attributes=["speed", "torso_height"])
    assert error.value.key == "attributes"


@pytest.mark.parametrize(
    "spoil, key, message",
    [
        (lambda h5: h5.__delitem__("obs2"), "obs2", "missing"),
        (lambda h5: h5.__setitem__("x", 1) or h5.move("x", "y"), None, None),
        (lambda h5: _replace(h5, "obs2", np.zeros((39, 8, 24))), "obs2", "39"),
        (lambda h5: _replace(h5, "obs2", np.zeros((40, 8, 7))), "obs2", "must match"),
        (lambda h5: _replace(h5, "pref", np.full((40, 2), 3.0)), "pref", "-1, 0 or 1"),
        (lambda h5: _replace(h5, "pref", np.full((40, 2), 0.5)), "pref", "row 0 is"),
        (lambda h5: h5["obs2"].__setitem__((7, 0, 0), np.nan), "obs2", "NaN.*row 7"),
        (lambda h5: _replace(h5, "obs1", np.zeros((40, 8))), "obs1", "needs shape"),
        (lambda h5: h5.__delitem__("act2"), "act2", "must match act1"),
        (lambda h5: _replace(h5, "obs1", np.array([b"x"] * 40)), "obs1", "numeric"),
    ],
)
def test_mismatched_feedback_files_are_refused_naming_the_key(
    tmp_path, spoil, key, message
):
    path = tmp_path / "f.hdf5"
    write_authors_feedback(path, acts=True)
    with h5py.File(path, "a") as h5:
        spoil(h5)
    if message is None:  # a harmless extra key does not matter
        load_feedback_h5(path, attributes=["a", "b"])
        return
    with pytest.raises(FeedbackFileError, match=message) as error:
        load_feedback_h5(path, attributes=["a", "b"])
    assert error.value.key == key


def _replace(h5, key, value):
    del h5[key]
    h5[key] = value


def test_corrupt_and_truncated_feedback_files_are_refused(tmp_path):
    good = tmp_path / "good.hdf5"
    write_authors_feedback(good, n=400)
    corrupt = tmp_path / "corrupt.hdf5"
    corrupt.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(range(256)) * 20)
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    for path in (corrupt, truncated):
        with pytest.raises(FeedbackFileError, match="corrupt or truncated|cannot be"):
            load_feedback_h5(path, attributes=["a", "b"])


def test_the_model_trains_on_segments_given_as_observations(tmp_path):
    path = tmp_path / "walker_hum_train.hdf5"
    write_authors_feedback(path, n=200, n_attr=1)
    pairs = load_feedback_h5(path, attributes=["speed"]).pairs()
    train, held_out = pairs.subset(range(160)), pairs.subset(range(160, 200))
    mean, std = observation_stats(np.concatenate(pairs.obs1))
    config = ASM_PRESETS["cpu-demo"]
    config = type(config)(**{**config.to_dict(), "steps": 150, "eval_every": 50})
    asm = train_asm(
        config,
        obs_mean=mean,
        obs_std=std,
        pairs=train,
        held_out=held_out,
        seed=0,
        progress=False,
    )
    # Attribute 0 is learnable from the observations alone.
    assert asm.metrics["held_out_accuracy"]["speed"] > 0.7


# ------------------------------------------------------------- behaviour


def write_authors_walker(path, *, steps=30, with_states=True, terminals=None):
    """A ``walker.hdf5`` from a real dm_control rollout, as dmc2gym records it."""
    env = make_env("walker", seed=3)
    rng = np.random.default_rng(0)
    obs, actions, states = [], [], []
    observation = env.reset(seed=3)
    for _ in range(steps):
        obs.append(observation)
        states.append(env.physics.get_state().copy())  # qpos, qvel (no act)
        action = rng.uniform(-1, 1, size=env.act_dim)
        actions.append(action)
        observation, _, _ = env.step(action)
    with h5py.File(path, "w") as h5:
        h5["observations"] = np.array(obs)
        h5["actions"] = np.array(actions)
        if with_states:
            h5["states"] = np.array(states)
        if terminals is not None:
            h5["terminals"] = terminals
    return np.array(obs), np.array(states)


def test_the_authors_walker_imports_with_states_as_joint_positions(tmp_path):
    src, dst = tmp_path / "walker.hdf5", tmp_path / "walker.h5"
    obs, states = write_authors_walker(src, steps=30)
    data = import_dataset(src, dst, env="walker", episode_steps=10)
    assert data.metadata["source_format"] == "aligndiff-authors"
    assert data.renderable and "not_renderable" not in data.metadata
    assert data.episode_ids.tolist() == [0] * 10 + [1] * 10 + [2] * 10
    np.testing.assert_array_equal(data.qpos, states[:, :9])
    np.testing.assert_array_equal(data.qvel, states[:, 9:])
    # The stored state puts the walker back where its observation was taken.
    env = make_env("walker")
    for i in (0, 17, 29):
        np.testing.assert_allclose(
            env.set_state(data.qpos[i], data.qvel[i]), obs[i], atol=1e-5
        )
    loaded = load_dataset(dst, env="walker")
    np.testing.assert_array_equal(loaded.observations, obs.astype(np.float32))


def test_terminals_end_the_authors_episodes(tmp_path):
    terminals = np.zeros(30, dtype=np.float32)
    terminals[[11, 29]] = 1
    src = tmp_path / "walker.hdf5"
    write_authors_walker(src, terminals=terminals)
    data = import_dataset(src, tmp_path / "w.h5", env="walker")
    assert data.episode_ids.tolist() == [0] * 12 + [1] * 18


def test_an_authors_file_without_physics_state_imports_unrenderable(tmp_path):
    src = tmp_path / "walker.hdf5"
    write_authors_walker(src, with_states=False)
    data = import_dataset(src, tmp_path / "w.h5", env="walker", episode_steps=30)
    assert not data.renderable
    assert "no physics state" in data.metadata["not_renderable"]
    assert np.isnan(data.qpos).all()


def write_authors_gym(path, *, obs_dim, act_dim, rows, nq=None, nv=None):
    rng = np.random.default_rng(1)
    with h5py.File(path, "w") as h5:
        h5["observations"] = rng.normal(size=(rows, obs_dim))
        h5["actions"] = rng.uniform(-1, 1, size=(rows, act_dim))
        if nq:
            h5["qpos"] = rng.normal(size=(rows, nq))
            h5["qvel"] = rng.normal(size=(rows, nv))


def test_the_authors_hopper_is_a_gym_robot_that_cannot_be_rendered(tmp_path):
    src = tmp_path / "hopper.hdf5"
    write_authors_gym(src, obs_dim=11, act_dim=3, rows=1000)
    # Not this project's hopper (0.02 s steps, not 0.008 s): the error says
    # which robot it is.
    with pytest.raises(DatasetError, match="gym-hopper") as error:
        import_dataset(src, tmp_path / "h.h5", env="hopper")
    assert error.value.key == "observations"
    assert not (tmp_path / "h.h5").exists()
    data = import_dataset(src, tmp_path / "h.h5", env="gym-hopper")
    assert not data.renderable and "gym robot" in data.metadata["not_renderable"]
    assert data.n_steps == 1000 and data.episode_ids.max() == 1  # 500-step episodes
    assert load_dataset(tmp_path / "h.h5").env == "gym-hopper"


def test_the_authors_humanoid_keeps_its_gym_joint_state(tmp_path):
    src = tmp_path / "humanoid.hdf5"
    write_authors_gym(src, obs_dim=270, act_dim=17, rows=1000, nq=24, nv=23)
    data = import_dataset(src, tmp_path / "h.h5", env="gym-humanoid")
    assert not data.renderable
    with h5py.File(src) as h5:
        np.testing.assert_array_equal(data.qpos, h5["qpos"][()])
    loaded = load_dataset(tmp_path / "h.h5")
    np.testing.assert_array_equal(loaded.qvel, data.qvel)


@pytest.mark.parametrize(
    "spoil, key, message",
    [
        (lambda h5: _replace(h5, "states", np.zeros((30, 17))), "states", "18"),
        (lambda h5: _replace(h5, "states", np.zeros((29, 18))), "states", "29 rows"),
        (lambda h5: _replace(h5, "actions", np.zeros((30, 5))), "actions", "6"),
        (lambda h5: h5.__setitem__("terminals", np.zeros(12)), "terminals", "12"),
        (lambda h5: h5.__delitem__("actions"), "actions", "missing"),
        (lambda h5: _swap_state(h5), "qvel", "go together"),
    ],
)
def test_mismatched_authors_behaviour_files_are_refused(tmp_path, spoil, key, message):
    src, dst = tmp_path / "walker.hdf5", tmp_path / "w.h5"
    write_authors_walker(src)
    with h5py.File(src, "a") as h5:
        spoil(h5)
    with pytest.raises(DatasetError, match=message) as error:
        import_dataset(src, dst, env="walker", episode_steps=10)
    assert error.value.key == key
    assert not dst.exists() and not list(tmp_path.glob(".*.tmp"))


def _swap_state(h5):
    h5["qpos"] = h5["states"][:, :9]
    del h5["states"]


def test_episodes_that_do_not_divide_the_rows_are_refused(tmp_path):
    src = tmp_path / "walker.hdf5"
    write_authors_walker(src)
    with pytest.raises(DatasetError, match="not a multiple of 1000") as error:
        import_dataset(src, tmp_path / "w.h5", env="walker")
    assert error.value.key == "observations"


def test_a_truncated_authors_behaviour_file_is_refused(tmp_path):
    src = tmp_path / "walker.hdf5"
    write_authors_walker(src, steps=400)
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    with pytest.raises(DatasetError, match="corrupt|truncated"):
        import_dataset(cut, tmp_path / "w.h5", env="walker", episode_steps=10)
    assert not (tmp_path / "w.h5").exists()


# ------------------------------------------------------------- strengths


def _authors_windows(terminals, n, horizon, episode_len):
    """The loops of the authors' train_attr_func.py, verbatim in spirit."""
    if terminals is None:
        return [
            episode_len * e + t
            for e in range(n // episode_len)
            for t in range(episode_len - horizon)
        ]
    return [
        i
        for i in range(n)
        if i <= n - horizon
        and (terminals[i : i + horizon].sum() == 0 or terminals[i + horizon - 1] == 1)
    ]


@pytest.mark.parametrize("with_terminals", [False, True])
def test_window_starts_follow_the_authors_loops(tmp_path, with_terminals):
    terminals = None
    if with_terminals:
        terminals = np.zeros(30, dtype=np.float32)
        terminals[[4, 11, 13, 29]] = 1
    src = tmp_path / "walker.hdf5"
    write_authors_walker(src, terminals=terminals)
    data = import_dataset(src, tmp_path / "w.h5", env="walker", episode_steps=10)
    starts = authors_window_starts(data, 4)
    assert starts.tolist() == _authors_windows(terminals, 30, 4, 10)


def write_authors_strengths(path, rows, k=2):
    rng = np.random.default_rng(2)
    strength = rng.normal(size=(rows, k)).astype(np.float32)
    low, high = strength.min(0), strength.max(0)
    indices = np.clip(((strength - low) / (high - low) * 100).astype(int), 0, 99)
    with h5py.File(path, "w") as h5:
        h5["attr_strength"] = strength
        h5["attr_indices"] = indices
    return strength


def test_the_authors_strengths_load_as_relabelled_strengths(tmp_path):
    src = tmp_path / "walker.hdf5"
    write_authors_walker(src)
    data = import_dataset(src, tmp_path / "w.h5", env="walker", episode_steps=10)
    path = tmp_path / "walker_hum.hdf5"
    strength = write_authors_strengths(path, rows=3 * (10 - 4))
    labels = load_authors_strengths(
        path, data, attributes=["speed", "torso_height"], horizon=4
    )
    assert labels.window_starts.tolist() == _authors_windows(None, 30, 4, 10)
    np.testing.assert_array_equal(labels.raw, strength)
    assert labels.normalised.min() == 0 and labels.normalised.max() == 1
    assert labels.attributes == ("speed", "torso_height") and labels.labelled.all()

    with pytest.raises(DatasetError, match="18 rows.*12 windows of 6") as error:
        load_authors_strengths(path, data, attributes=["a", "b"], horizon=6)
    assert error.value.key == "attr_strength"
    with pytest.raises(DatasetError, match=r"\(windows, 3\)") as error:
        load_authors_strengths(path, data, attributes=["a", "b", "c"], horizon=4)
    assert error.value.key == "attr_strength"
    with h5py.File(path, "a") as h5:
        h5["attr_indices"][0, 0] = 100
    with pytest.raises(DatasetError, match="0..99") as error:
        load_authors_strengths(path, data, attributes=["a", "b"], horizon=4)
    assert error.value.key == "attr_indices"
    with h5py.File(path, "a") as h5:
        del h5["attr_indices"]
    with pytest.raises(DatasetError, match="missing") as error:
        load_authors_strengths(path, data, attributes=["a", "b"], horizon=4)
    assert error.value.key == "attr_indices"


def test_corrupt_and_truncated_strength_files_are_refused(tmp_path):
    src = tmp_path / "walker.hdf5"
    write_authors_walker(src)
    data = import_dataset(src, tmp_path / "w.h5", env="walker", episode_steps=10)
    good = tmp_path / "good.hdf5"
    write_authors_strengths(good, rows=3000)
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    corrupt = tmp_path / "corrupt.hdf5"
    corrupt.write_bytes(b"attr_strength" * 100)
    for path in (truncated, corrupt):
        with pytest.raises(DatasetError, match="corrupt or truncated|cannot be read"):
            load_authors_strengths(path, data, attributes=["a", "b"], horizon=4)
