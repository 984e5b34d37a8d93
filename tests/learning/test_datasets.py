import os
import pickle

import h5py
import numpy as np
import pytest

from learning.data.datasets import (
    ARRAY_KEYS,
    BehaviourData,
    DatasetError,
    concatenate,
    dataset_hash,
    episode_bounds,
    import_dataset,
    load_dataset,
    save_dataset,
    segment_starts,
)
from learning.data.quantities import env_spec


def make_data(env="walker", episode_lengths=(30, 12, 25), seed=0) -> BehaviourData:
    spec = env_spec(env)
    rng = np.random.default_rng(seed)
    n = sum(episode_lengths)
    episode_ids = np.repeat(np.arange(len(episode_lengths)), episode_lengths)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[np.cumsum(episode_lengths) - 1] = True
    return BehaviourData(
        observations=rng.normal(size=(n, spec.obs_dim)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(n, spec.act_dim)).astype(np.float32),
        rewards=rng.uniform(size=n).astype(np.float32),
        terminals=np.zeros(n, dtype=bool),
        timeouts=timeouts,
        qpos=rng.normal(size=(n, spec.nq)),
        qvel=rng.normal(size=(n, spec.nv)),
        episode_ids=episode_ids.astype(np.int32),
        metadata={"env": env, "seed": seed, "generator": "test"},
    )


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "walker.h5"
    data = make_data()
    save_dataset(path, data)
    return path, data


def assert_same(a: BehaviourData, b: BehaviourData) -> None:
    for key in ARRAY_KEYS:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.metadata == b.metadata


def rewrite_array(path, key, value) -> None:
    with h5py.File(path, "r+") as h5:
        del h5[key]
        if value is not None:
            h5[key] = value


# ---------------------------------------------------------------- storage


def test_round_trip_keeps_arrays_dtypes_and_metadata(saved):
    path, data = saved
    loaded = load_dataset(path, env="walker")
    assert_same(loaded, data)
    assert loaded.n_steps == 67
    assert loaded.env == "walker"
    assert loaded.observations.dtype == np.float32
    assert loaded.terminals.dtype == np.bool_
    assert loaded.qpos.dtype == np.float64
    assert loaded.episode_ids.dtype == np.int32


def test_save_converts_numpy_scalars_in_metadata(tmp_path):
    data = make_data()
    data.metadata["seed"] = np.int64(7)
    save_dataset(tmp_path / "d.h5", data)
    assert load_dataset(tmp_path / "d.h5").metadata["seed"] == 7


def test_failed_write_leaves_no_file_and_no_temp_file(tmp_path, monkeypatch):
    path = tmp_path / "new.h5"
    original = h5py.Group.create_dataset
    calls = []

    def failing_create_dataset(self, *args, **kwargs):
        calls.append(args[0])
        if len(calls) == 3:
            raise OSError("disk full")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing_create_dataset)
    with pytest.raises(OSError, match="disk full"):
        save_dataset(path, make_data())
    assert os.listdir(tmp_path) == []


def test_failed_write_keeps_the_previous_file(saved, monkeypatch):
    path, data = saved

    def failing_create_dataset(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(h5py.Group, "create_dataset", failing_create_dataset)
    with pytest.raises(OSError):
        save_dataset(path, make_data(seed=1))
    monkeypatch.undo()
    assert os.listdir(path.parent) == [path.name]
    assert_same(load_dataset(path), data)


def test_save_refuses_invalid_data_without_touching_disk(tmp_path):
    data = make_data()
    data.rewards = data.rewards[:-1]
    with pytest.raises(DatasetError, match="rewards"):
        save_dataset(tmp_path / "bad.h5", data)
    assert os.listdir(tmp_path) == []


# ---------------------------------------------------------------- bad files


def test_missing_file(tmp_path):
    path = tmp_path / "absent.h5"
    with pytest.raises(DatasetError, match="absent.h5.*no such file"):
        load_dataset(path)


def test_random_bytes_are_refused(tmp_path):
    path = tmp_path / "noise.h5"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(DatasetError) as info:
        load_dataset(path)
    assert str(path) in str(info.value)
    assert "HDF5" in str(info.value)


def test_truncated_file_is_refused(saved):
    path, _ = saved
    content = path.read_bytes()
    path.write_bytes(content[: len(content) // 2])
    with pytest.raises(DatasetError) as info:
        load_dataset(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("key", ["rewards", "qpos", "episode_ids"])
def test_missing_key_is_named(saved, key):
    path, _ = saved
    rewrite_array(path, key, None)
    with pytest.raises(DatasetError) as info:
        load_dataset(path)
    assert str(path) in str(info.value)
    assert f"[{key}]" in str(info.value)
    assert info.value.key == key


@pytest.mark.parametrize("key", ["rewards", "actions", "timeouts"])
def test_wrong_length_names_the_key(saved, key):
    path, data = saved
    rewrite_array(path, key, getattr(data, key)[:-5])
    with pytest.raises(DatasetError, match=rf"\[{key}\].*62 rows.*67") as info:
        load_dataset(path)
    assert str(path) in str(info.value)


def test_wrong_qpos_width_for_env(saved):
    path, data = saved
    rewrite_array(path, "qpos", np.zeros((data.n_steps, 7)))
    with pytest.raises(DatasetError, match=r"\[qpos\].*width 7.*needs 9") as info:
        load_dataset(path)
    assert str(path) in str(info.value)


def test_wrong_observation_width_for_env(saved):
    path, data = saved
    rewrite_array(path, "observations", np.zeros((data.n_steps, 3), np.float32))
    with pytest.raises(DatasetError, match=r"\[observations\].*width 3"):
        load_dataset(path)


def test_non_numeric_dtype(saved):
    path, data = saved
    rewrite_array(path, "rewards", np.array(["x"] * data.n_steps, dtype="S1"))
    with pytest.raises(DatasetError, match=r"\[rewards\].*not numeric"):
        load_dataset(path)


def test_decreasing_episode_ids(saved):
    path, data = saved
    rewrite_array(path, "episode_ids", data.episode_ids[::-1])
    with pytest.raises(DatasetError, match=r"\[episode_ids\].*non-decreasing"):
        load_dataset(path)


def test_wrong_env(saved):
    path, _ = saved
    with pytest.raises(
        DatasetError, match=r"\[metadata.env\].*'walker'.*'hopper'"
    ) as info:
        load_dataset(path, env="hopper")
    assert str(path) in str(info.value)


def test_plain_hdf5_file_is_not_a_dataset(tmp_path):
    path = tmp_path / "plain.h5"
    with h5py.File(path, "w") as h5:
        h5["observations"] = np.zeros((3, 24))
    with pytest.raises(DatasetError, match=r"\[format_version\].*import_dataset"):
        load_dataset(path)


def test_nan_qpos_needs_renderable_false(tmp_path):
    data = make_data()
    data.qpos[3, 2] = np.nan
    with pytest.raises(DatasetError, match=r"\[qpos\].*renderable"):
        save_dataset(tmp_path / "d.h5", data)
    data.metadata["renderable"] = False
    save_dataset(tmp_path / "d.h5", data)
    assert not load_dataset(tmp_path / "d.h5").renderable


def test_dataset_error_survives_pickling():
    error = DatasetError("/data/x.h5", "qpos", "bad")
    copy = pickle.loads(pickle.dumps(error))
    assert str(copy) == str(error) == "/data/x.h5 [qpos]: bad"
    assert copy.key == "qpos"


# ---------------------------------------------------------------- hash


def test_hash_is_stable_for_identical_rewrites_and_changes_with_data(tmp_path):
    data = make_data()
    save_dataset(tmp_path / "a.h5", data)
    first = dataset_hash(tmp_path / "a.h5")
    save_dataset(tmp_path / "a.h5", data)
    save_dataset(tmp_path / "b.h5", data)
    assert dataset_hash(tmp_path / "a.h5") == first
    assert dataset_hash(tmp_path / "b.h5") == first
    assert len(first) == 64

    data.qpos[10, 0] += 1e-9
    save_dataset(tmp_path / "a.h5", data)
    assert dataset_hash(tmp_path / "a.h5") != first


def test_hash_without_cached_attribute_is_computed(saved):
    path, _ = saved
    cached = dataset_hash(path)
    with h5py.File(path, "r+") as h5:
        del h5.attrs["content_sha256"]
    assert dataset_hash(path) == cached


# ---------------------------------------------------------------- episodes


def test_episode_bounds():
    assert episode_bounds(make_data()) == [(0, 30), (30, 42), (42, 67)]


@pytest.mark.parametrize("length, stride", [(10, None), (10, 3), (1, 1), (25, 7)])
def test_segment_starts_stay_inside_episodes(length, stride):
    rng = np.random.default_rng(1)
    data = make_data(episode_lengths=rng.integers(1, 40, size=20).tolist())
    starts = segment_starts(data, length, stride)
    ids = data.episode_ids
    assert np.all(ids[starts] == ids[starts + length - 1])
    step = stride or length
    expected = sum(
        len(range(start, end - length + 1, step)) for start, end in episode_bounds(data)
    )
    assert len(starts) == expected
    assert np.all(np.diff(starts) > 0)


def test_segment_starts_skips_short_episodes():
    data = make_data(episode_lengths=(5, 20, 3))
    assert segment_starts(data, 10).tolist() == [5, 15]


def test_concatenate_renumbers_episodes():
    first = make_data(episode_lengths=(4, 6))
    second = make_data(episode_lengths=(3, 2, 5), seed=1)
    second.episode_ids = second.episode_ids + 7  # arbitrary ids get renumbered
    joined = concatenate([first, second])
    assert joined.n_steps == 20
    assert np.unique(joined.episode_ids).tolist() == [0, 1, 2, 3, 4]
    assert episode_bounds(joined) == [(0, 4), (4, 10), (10, 13), (13, 15), (15, 20)]
    np.testing.assert_array_equal(joined.qpos[10:], second.qpos)
    assert joined.metadata["concatenated_from"][1]["seed"] == 1


def test_concatenate_refuses_mixed_envs():
    with pytest.raises(ValueError, match="different envs"):
        concatenate([make_data("walker"), make_data("hopper")])


# ---------------------------------------------------------------- import


def write_d4rl(path, *, with_joints=True, obs_dim=24):
    n = 10
    rng = np.random.default_rng(2)
    terminals = np.zeros(n, dtype=np.float32)  # D4RL often stores floats
    terminals[3] = 1
    timeouts = np.zeros(n, dtype=bool)
    timeouts[6] = True
    with h5py.File(path, "w") as h5:
        h5["observations"] = rng.normal(size=(n, obs_dim))
        h5["actions"] = rng.normal(size=(n, 6))
        h5["rewards"] = rng.normal(size=n)
        h5["terminals"] = terminals
        h5["timeouts"] = timeouts
        if with_joints:
            h5["infos/qpos"] = rng.normal(size=(n, 9))
            h5["infos/qvel"] = rng.normal(size=(n, 9))
    return n


def test_import_d4rl_with_joint_states(tmp_path):
    src, dst = tmp_path / "d4rl.hdf5", tmp_path / "out.h5"
    write_d4rl(src)
    data = import_dataset(src, dst, env="walker")
    assert data.episode_ids.tolist() == [0, 0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert data.terminals.tolist()[3] and data.timeouts.tolist()[6]
    assert data.metadata["renderable"] is True
    assert data.metadata["source_format"] == "d4rl"
    loaded = load_dataset(dst, env="walker")
    assert_same(loaded, data)
    with h5py.File(src) as h5:
        np.testing.assert_array_equal(loaded.qpos, h5["infos/qpos"][()])


def test_import_d4rl_without_joint_states_is_not_renderable(tmp_path):
    src, dst = tmp_path / "d4rl.hdf5", tmp_path / "out.h5"
    n = write_d4rl(src, with_joints=False)
    import_dataset(src, dst, env="walker")
    data = load_dataset(dst)
    assert data.metadata["renderable"] is False
    assert data.qpos.shape == (n, 9) and np.all(np.isnan(data.qpos))
    assert np.all(np.isnan(data.qvel))


def test_import_refuses_data_of_another_model(tmp_path):
    src, dst = tmp_path / "gym.hdf5", tmp_path / "out.h5"
    write_d4rl(src, obs_dim=17)
    with pytest.raises(DatasetError, match=r"gym.hdf5 \[observations\]"):
        import_dataset(src, dst, env="walker")
    assert not dst.exists()


def write_minari(path, lengths=(4, 3, 5), with_joints=True):
    rng = np.random.default_rng(3)
    with h5py.File(path, "w") as h5:
        # episode_10 sorts after episode_2 only when sorted by number
        for index, steps in zip((0, 2, 10), lengths, strict=True):
            group = h5.create_group(f"episode_{index}")
            group["observations"] = np.full((steps + 1, 24), index, dtype=np.float64)
            group["observations"][-1] = -1.0  # final observation, dropped on import
            group["actions"] = rng.normal(size=(steps, 6))
            group["rewards"] = rng.normal(size=steps)
            group["terminations"] = np.eye(1, steps, steps - 1, dtype=bool)[0]
            group["truncations"] = np.zeros(steps, dtype=bool)
            if with_joints:
                group["infos/qpos"] = np.full((steps + 1, 9), index, dtype=np.float64)
                group["infos/qvel"] = rng.normal(size=(steps + 1, 9))


def test_import_minari(tmp_path):
    src, dst = tmp_path / "minari.hdf5", tmp_path / "out.h5"
    write_minari(src)
    data = import_dataset(src, dst, env="walker")
    assert data.n_steps == 12
    assert data.episode_ids.tolist() == [0] * 4 + [1] * 3 + [2] * 5
    assert data.observations[:, 0].tolist() == [0] * 4 + [2] * 3 + [10] * 5
    assert data.qpos[:, 0].tolist() == [0] * 4 + [2] * 3 + [10] * 5
    assert data.terminals.nonzero()[0].tolist() == [3, 6, 11]
    assert data.metadata["renderable"] is True
    assert_same(load_dataset(dst), data)


def test_import_minari_without_joint_states(tmp_path):
    src, dst = tmp_path / "minari.hdf5", tmp_path / "out.h5"
    write_minari(src, with_joints=False)
    data = import_dataset(src, dst, env="walker")
    assert data.metadata["renderable"] is False
    assert np.all(np.isnan(data.qpos))


def test_import_minari_names_the_bad_episode_key(tmp_path):
    src, dst = tmp_path / "minari.hdf5", tmp_path / "out.h5"
    write_minari(src)
    with h5py.File(src, "r+") as h5:
        del h5["episode_2/rewards"]
        h5["episode_2/rewards"] = np.zeros(2)
    with pytest.raises(DatasetError, match=r"minari.hdf5 \[episode_2/rewards\]"):
        import_dataset(src, dst, env="walker")
