"""The baselines GC, SM and TDL: smoke tests of every training entry point on
tiny configs, checkpoints (round trip, resume), the policies, and the maths
(truncated-Gaussian likelihood, the distilled reward's ranking)."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from learning.baselines import (
    BASELINES,
    GC_PRESETS,
    GCConfig,
    GCPolicy,
    SMConfig,
    SMPolicy,
    TDLConfig,
    TDLPolicy,
    baseline_policy,
    load_baseline,
    load_gc,
    load_sm,
    load_tdl,
    preset_for,
    train_baseline,
    train_gc,
    train_sm,
    train_tdl,
)
from learning.baselines.gc import truncated_normal_log_prob
from learning.baselines.tdl import proximity_labels
from learning.models.policy import Policy

GC_TINY = GCConfig(width=64, batch_size=64, lr=1e-3, steps=100, log_every=10)
SM_TINY = SMConfig(
    n_layers=1,
    embed_dim=16,
    context_length=8,
    batch_size=8,
    lr=1e-3,
    warmup_steps=2,
    steps=6,
    log_every=2,
)
TDL_TINY = TDLConfig(
    reward_width=32,
    reward_batch_size=16,
    reward_lr=1e-3,
    reward_steps=4,
    width=32,
    batch_size=16,
    steps=6,
    log_every=2,
)
TINY = {
    "GC": dataclasses.replace(GC_TINY, steps=6, log_every=2),
    "SM": SM_TINY,
    "TDL": TDL_TINY,
}
TRAIN = {"GC": train_gc, "SM": train_sm, "TDL": train_tdl}
LOAD = {"GC": load_gc, "SM": load_sm, "TDL": load_tdl}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _steps_of(config):
    return config.total_steps if isinstance(config, TDLConfig) else config.steps


def _preferences(data, n, seed=0):
    rng = np.random.default_rng(seed)
    steps = rng.integers(0, len(data.observations), size=n)
    target, mask = data.random_preferences(rng, n)
    return data.observations[steps], target, mask


def _weights(trained):
    return {k: v.clone() for k, v in trained.model.state_dict().items()}


@pytest.fixture(scope="module")
def trained_tiny(tiny_planning, tmp_path_factory):
    """Each baseline trained for a few steps, with a checkpoint."""
    folder = tmp_path_factory.mktemp("baselines")
    return {
        name: TRAIN[name](
            tiny_planning,
            TINY[name],
            seed=0,
            progress=False,
            checkpoint_path=folder / f"{name}.pt",
        )
        for name in TRAIN
    }


# ---------------------------------------------------------------- training


def test_gc_loss_decreases(tiny_planning):
    losses = []
    trained = train_gc(
        tiny_planning,
        GC_TINY,
        seed=0,
        progress=False,
        on_step=lambda step, report: losses.append(report["loss"]),
    )
    assert trained.step == 100 and len(losses) == 100
    assert np.mean(losses[-10:]) < np.mean(losses[:10]) - 1.0
    curve = trained.metrics["curves"]["loss"]
    assert [step for step, _ in curve] == list(range(10, 101, 10))


@pytest.mark.parametrize("name", ["GC", "SM", "TDL"])
def test_every_entry_point_trains_and_writes_beside_its_checkpoint(name, trained_tiny):
    trained = trained_tiny[name]
    config = TINY[name]
    assert trained.name == name and trained.step == _steps_of(config)
    assert trained.config.obs_dim == 24 and trained.config.act_dim == 6
    assert all(np.isfinite(v).all() for _, v in trained.metrics["curves"]["loss"])
    path = trained.checkpoint_path
    summary = json.loads(path.with_suffix(".metrics.json").read_text())
    assert summary["baseline"] == name and summary["step"] == trained.step
    assert summary["seed"] == 0 and summary["config"]["obs_dim"] == 24
    assert "loss" in summary["metrics"]["curves"]
    assert path.with_suffix(".curves.png").stat().st_size > 0
    checkpoint = torch.load(path, weights_only=True)
    for key in ("model", "ema", "optimizer", "config", "step", "metrics"):
        assert key in checkpoint


def test_tdl_reports_both_phases(tiny_planning):
    phases = []
    train_tdl(
        tiny_planning,
        TDL_TINY,
        seed=1,
        progress=False,
        on_step=lambda step, report: phases.append((step, report["phase"])),
    )
    assert phases[0] == (1, "reward") and phases[3] == (4, "reward")
    assert phases[4] == (5, "td3") and len(phases) == TDL_TINY.total_steps


# ---------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("name", ["GC", "SM", "TDL"])
def test_save_load_round_trip_gives_identical_actions(
    name, trained_tiny, tiny_planning
):
    trained = trained_tiny[name]
    loaded = LOAD[name](trained.checkpoint_path)
    assert loaded.config == trained.config and loaded.step == trained.step
    np.testing.assert_array_equal(loaded.spec.obs_mean, trained.spec.obs_mean)
    observations, target, mask = _preferences(tiny_planning, 5)
    before, after = baseline_policy(trained), baseline_policy(loaded)
    before.reset(5)
    after.reset(5)
    for _ in range(3):  # SM: identical histories too
        a = before.act(observations, target, mask)
        b = after.act(observations, target, mask)
        np.testing.assert_array_equal(a, b)
        observations = observations + 0.01


@pytest.mark.parametrize("name", ["GC", "SM", "TDL"])
def test_resume_continues_from_the_stored_step(name, tiny_planning, tmp_path):
    config = dataclasses.replace(TINY[name], steps=TINY[name].steps + 2)
    total = _steps_of(config)
    stop_at = 3  # TDL: inside the reward phase, resumed into TD3+BC
    path = tmp_path / f"{name}.pt"
    first = TRAIN[name](
        tiny_planning,
        config,
        seed=3,
        progress=False,
        checkpoint_path=path,
        on_step=lambda step, report: step < stop_at,
    )
    assert first.step == stop_at and first.metrics["stopped"]
    assert LOAD[name](path).step == stop_at
    seen = []
    resumed = TRAIN[name](
        tiny_planning,
        config,
        seed=3,
        progress=False,
        checkpoint_path=path,
        on_step=lambda step, report: seen.append(step),
    )
    assert seen == list(range(stop_at + 1, total + 1))
    assert resumed.step == total and "stopped" not in resumed.metrics
    straight = TRAIN[name](tiny_planning, config, seed=3, progress=False)
    for key, value in _weights(straight).items():
        torch.testing.assert_close(_weights(resumed)[key], value, rtol=0, atol=0)
    # A finished checkpoint is returned as it is.
    again = TRAIN[name](
        tiny_planning,
        config,
        seed=3,
        progress=False,
        checkpoint_path=path,
        on_step=lambda step, report: pytest.fail("trained again"),
    )
    assert again.step == total


def test_resume_refuses_another_config_or_seed(tiny_planning, tmp_path):
    path = tmp_path / "gc.pt"
    config = TINY["GC"]
    train_gc(tiny_planning, config, seed=0, progress=False, checkpoint_path=path)
    wider = dataclasses.replace(config, width=32)
    with pytest.raises(ValueError, match="differs"):
        train_gc(tiny_planning, wider, seed=0, progress=False, checkpoint_path=path)
    with pytest.raises(ValueError, match="seed"):
        train_gc(tiny_planning, config, seed=1, progress=False, checkpoint_path=path)
    with pytest.raises(ValueError, match="not SM"):
        load_sm(path)
    restarted = train_gc(
        tiny_planning, wider, seed=1, progress=False, checkpoint_path=path, resume=False
    )
    assert load_gc(path).config == restarted.config


# ---------------------------------------------------------------- policies


@pytest.mark.parametrize("name", ["GC", "SM", "TDL"])
def test_policies_act_within_the_action_bounds(name, trained_tiny, tiny_planning):
    policy = baseline_policy(trained_tiny[name])
    assert isinstance(policy, Policy)
    assert policy.name == name and policy.env == "walker"
    assert policy.attributes == tiny_planning.attributes
    b = 7
    observations, target, mask = _preferences(tiny_planning, b)
    policy.reset(b)
    for scale in (1.0, 50.0):  # far outside the data too
        actions = policy.act(observations * scale, target, mask)
        assert actions.shape == (b, 6) and actions.dtype == np.float32
        assert (actions >= tiny_planning.action_low).all()
        assert (actions <= tiny_planning.action_high).all()


@pytest.mark.parametrize("name", ["GC", "TDL"])
def test_masked_targets_are_ignored(name, trained_tiny, tiny_planning):
    policy = baseline_policy(trained_tiny[name])
    observations, _, _ = _preferences(tiny_planning, 4)
    mask = np.zeros((4, 5), np.float32)
    policy.reset(4)
    a = policy.act(observations, np.zeros((4, 5)), mask)
    b = policy.act(observations, np.full((4, 5), np.nan), mask)
    np.testing.assert_array_equal(a, b)


def test_sm_history_resets_and_slides(trained_tiny, tiny_planning):
    policy = SMPolicy(trained_tiny["SM"])
    observations, target, mask = _preferences(tiny_planning, 3)
    policy.reset(3)
    first = policy.act(observations, target, mask)
    second = policy.act(observations + 0.5, target, mask)
    assert policy.history_length == 2
    policy.reset(3)
    assert policy.history_length == 0
    np.testing.assert_array_equal(policy.act(observations, target, mask), first)
    # The history matters: the same state after another one acts otherwise.
    policy.reset(3)
    alone = policy.act(observations + 0.5, target, mask)
    assert not np.allclose(alone, second)
    for _ in range(2 * SM_TINY.context_length):
        policy.act(observations, target, mask)
    assert policy.history_length == SM_TINY.context_length
    with pytest.raises(ValueError, match="3 trials"):
        policy.act(observations[:2], target[:2], mask[:2])


def test_policies_reject_bad_input(trained_tiny, tiny_planning):
    policy = GCPolicy(trained_tiny["GC"])
    observations, target, mask = _preferences(tiny_planning, 2)
    with pytest.raises(ValueError, match="observations must be"):
        policy.act(observations[:, :5], target, mask)
    with pytest.raises(ValueError, match="target must be"):
        policy.act(observations, target[:, :3], mask)
    outside = target.copy()
    outside[mask > 0] = 1.5
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        policy.act(observations, outside, mask)
    with pytest.raises(ValueError, match="only 0 and 1"):
        policy.act(observations, target, mask * 0.5)
    humanness = np.zeros_like(mask)
    humanness[:, tiny_planning.attributes.index("humanness")] = 1
    with pytest.raises(ValueError, match="humanness"):
        policy.act(observations, target, humanness)
    with pytest.raises(TypeError):
        TDLPolicy(trained_tiny["GC"])


def test_bad_configs_are_refused(tiny_planning):
    with pytest.raises(ValueError, match="unknown GCConfig preset 'fast'"):
        train_gc(tiny_planning, "fast", seed=0)
    with pytest.raises(ValueError, match="context_length"):
        train_sm(tiny_planning, dataclasses.replace(SM_TINY, context_length=64), seed=0)
    with pytest.raises(ValueError, match="width"):
        GCConfig(width=0)
    with pytest.raises(ValueError, match="hindsight_fraction"):
        TDLConfig(hindsight_fraction=1.5)
    with pytest.raises(ValueError, match="obs_dim"):
        train_gc(tiny_planning, dataclasses.replace(GC_TINY, obs_dim=3), seed=0)
    broken = dataclasses.replace(
        tiny_planning, strengths=tiny_planning.strengths[:, :2]
    )
    with pytest.raises(ValueError, match="strengths"):
        train_tdl(broken, TDL_TINY, seed=0)


# ---------------------------------------------------------------- registry


def test_registry_trains_loads_and_wraps(tiny_planning, tmp_path):
    assert list(BASELINES) == ["GC", "SM", "TDL"]
    assert set(BASELINES["GC"].presets) >= {"paper", "cpu-demo"}
    assert preset_for("SM", "paper", "hopper").context_length == 100
    assert preset_for("SM", "paper", "walker").context_length == 32
    assert preset_for("GC", "paper", "humanoid").steps == 1_000_000
    assert GC_PRESETS["paper"].width == 1024 and GC_PRESETS["paper"].lr == 1e-3
    path = tmp_path / "sm.pt"
    train_baseline(
        "SM", tiny_planning, SM_TINY, seed=0, progress=False, checkpoint_path=path
    )
    loaded = load_baseline(path)
    assert loaded.name == "SM"
    assert isinstance(baseline_policy(loaded), SMPolicy)
    with pytest.raises(ValueError, match="not GC"):
        load_baseline(path, "GC")
    with pytest.raises(ValueError, match="unknown baseline"):
        train_baseline("BC", tiny_planning, seed=0)


# ---------------------------------------------------------------- maths


def test_truncated_normal_log_prob_integrates_to_one():
    u = torch.linspace(-1, 1, 20001)[:, None]  # (U, 1)
    mu = torch.tensor([[0.0, 0.7, -0.95, 0.3]])
    log_sigma = torch.tensor([[-1.0, 0.0, -2.0, 1.0]])
    density = truncated_normal_log_prob(u, mu, log_sigma).exp()  # (U, 4)
    mass = torch.trapezoid(density, u[:, 0], dim=0)
    torch.testing.assert_close(mass, torch.ones(4), atol=1e-3, rtol=0)


def test_proximity_labels_follow_eq_tdl2():
    target = torch.tensor([[0.5, 0.5], [0.5, 0.5], [0.5, 0.5]])
    mask = torch.tensor([[1.0, 0.0], [1.0, 1.0], [0.0, 0.0]])
    near = torch.tensor([[0.6, 0.0], [0.6, 0.4], [0.0, 0.0]])
    far = torch.tensor([[0.1, 0.5], [0.9, 0.5], [1.0, 1.0]])
    labels = proximity_labels(near, far, target, mask)
    torch.testing.assert_close(labels, torch.tensor([1.0, 1.0, 0.5]))


def test_tdl_reward_ranks_the_window_closer_to_the_target_higher(tiny_planning):
    config = TDLConfig(
        reward_width=64,
        reward_batch_size=64,
        reward_lr=1e-3,
        reward_steps=600,
        steps=0,
        log_every=50,
    )
    trained = train_tdl(tiny_planning, config, seed=0, progress=False)
    rng = np.random.default_rng(1)
    n = 400
    first, second = (tiny_planning.sample_windows(rng, n) for _ in range(2))
    target = rng.random((n, tiny_planning.n_attributes)).astype(np.float32)
    mask = tiny_planning.sample_masks(rng, n)
    labels = proximity_labels(
        *(torch.from_numpy(tiny_planning.strengths[ids]) for ids in (first, second)),
        torch.from_numpy(target),
        torch.from_numpy(mask),
    ).numpy()
    returns = [
        trained.returns(*tiny_planning.windows(ids), target, mask)
        for ids in (first, second)
    ]
    decided = labels != 0.5
    agree = (returns[0] > returns[1]) == (labels > 0.5)
    assert agree[decided].mean() > 0.8
    # One attribute asked for at a window's own strength: that window beats
    # the one farthest from it on that attribute.
    column = tiny_planning.attributes.index("speed")
    values = tiny_planning.strengths[:, column]
    slow, fast = int(values.argmin()), int(values.argmax())
    mask = np.zeros((2, tiny_planning.n_attributes), np.float32)
    mask[:, column] = 1
    for here, there in ((slow, fast), (fast, slow)):
        target = tiny_planning.strengths[[here, here]]
        mine, theirs = (
            trained.returns(*tiny_planning.windows(np.array([w, w])), target, mask)[0]
            for w in (here, there)
        )
        assert mine > theirs
