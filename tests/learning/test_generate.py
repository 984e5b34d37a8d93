import dataclasses

import mujoco
import numpy as np
import pytest

from learning.data import generate
from learning.data.attributes import hopper_fallen_observations
from learning.data.behaviours import (
    PLANNER_PRESETS,
    BehaviourMode,
    PlannerConfig,
    behaviour_modes,
)
from learning.data.coverage import coverage_report
from learning.data.datasets import BehaviourData, load_dataset
from learning.data.envs import ENV_SPECS, make_env
from learning.data.generate import (
    EpisodeSpec,
    generate_dataset,
    generate_shard,
    merge_shards,
    plan_episodes,
    run_episode,
    shard_is_complete,
    shard_path,
)

WALKER_DT = 0.025


def _spec(index=0, steps=10, speed=1.0, seed=None):
    mode = BehaviourMode(name=f"test-{speed}", target_speed=speed, target_height=1.25)
    return EpisodeSpec(index=index, mode=mode, seed=seed or 100 + index, steps=steps)


def _torso_speed(data: BehaviourData) -> float:
    x = data.qpos[:, 1]  # walker rootx
    return float((x[-1] - x[0]) / ((len(x) - 1) * WALKER_DT))


def _speed_under(actions_for_step, steps, seed):
    env = make_env("walker", seed=seed)
    generate.initial_state(env, seed)
    x0 = env.state()[0][1]
    for t in range(steps):
        env.step(actions_for_step(t))
    return float((env.state()[0][1] - x0) / (steps * WALKER_DT))


@pytest.mark.parametrize("name", sorted(ENV_SPECS))
def test_each_env_has_at_least_20_distinct_modes(name):
    modes = behaviour_modes(name, 32)
    assert len({mode.name for mode in modes}) == 32
    targets = {(mode.target_speed, mode.target_height) for mode in modes}
    assert len(targets) >= 20


def test_plan_of_the_demo_dataset():
    specs = plan_episodes("walker", total_steps=50_000, seed=0)
    assert len(specs) == 100
    assert sum(spec.steps for spec in specs) == 50_000
    assert len({spec.mode.name for spec in specs}) >= 20
    assert len({spec.seed for spec in specs}) == 100
    assert [spec.index for spec in specs] == list(range(100))

    short = plan_episodes("walker", total_steps=1_050, episode_steps=500)
    assert [spec.steps for spec in short] == [500, 500, 50]


def test_mpc_tracks_the_target_speed_unlike_zero_or_random_controls():
    steps = 60
    fast = run_episode("walker", _spec(steps=steps, speed=2.0, seed=7))
    still = run_episode("walker", _spec(steps=steps, speed=0.0, seed=7))
    rng = np.random.default_rng(0)
    random_speed = _speed_under(lambda t: rng.uniform(-1, 1, 6), steps, seed=7)
    zero_speed = _speed_under(lambda t: np.zeros(6), steps, seed=7)

    fast_speed, still_speed = _torso_speed(fast), _torso_speed(still)
    assert fast_speed > 0.6, fast_speed
    assert fast_speed > still_speed + 0.5
    assert fast_speed > random_speed + 0.5
    assert fast_speed > zero_speed + 0.5
    assert abs(still_speed) < 0.3
    # Standing upright, not collapsed: torso height is qpos rootz + 1.3 m.
    assert still.qpos[-10:, 0].mean() + 1.3 > 1.0


def test_episode_records_the_state_before_each_action():
    data = run_episode("walker", _spec(steps=12))
    assert data.n_steps == 12
    assert not data.terminals.any()
    assert data.timeouts.tolist() == [False] * 11 + [True]
    assert data.metadata["mode"]["target_speed"] == 1.0
    assert data.metadata["generator"]["name"] == generate.GENERATOR_NAME

    env = make_env("walker")
    for t in (0, 5, 11):
        obs = env.set_state(data.qpos[t], data.qvel[t])
        np.testing.assert_array_equal(obs, data.observations[t])
    # Replaying action t from state t lands on state t + 1.
    env.set_state(data.qpos[5], data.qvel[5])
    env.step(data.actions[5])
    np.testing.assert_allclose(env.state()[0], data.qpos[6], atol=1e-6)


@pytest.mark.parametrize("name", ["hopper", "humanoid"])
def test_other_envs_run_a_few_mpc_steps(name):
    mode = behaviour_modes(name, 4)[2]
    data = run_episode(name, EpisodeSpec(index=0, mode=mode, seed=1, steps=4))
    assert data.n_steps == 4
    assert np.all(np.isfinite(data.qpos))


def test_generate_shard_skips_an_existing_complete_shard(tmp_path, monkeypatch):
    calls = []
    real_run = generate.run_episode

    def counting_run(*args, **kwargs):
        calls.append(args[1].index)
        return real_run(*args, **kwargs)

    monkeypatch.setattr(generate, "run_episode", counting_run)
    spec = _spec(index=3, steps=6)
    path = generate_shard("walker", spec, tmp_path)
    assert path.name == "episode_00003.h5"
    mtime = path.stat().st_mtime_ns

    assert generate_shard("walker", spec, tmp_path) == path
    assert calls == [3]
    assert path.stat().st_mtime_ns == mtime

    other_plan = _spec(index=3, steps=6, seed=999)
    with pytest.raises(ValueError, match="another plan"):
        generate_shard("walker", other_plan, tmp_path)


def test_merge_keeps_episode_order_and_ids(tmp_path):
    specs = [_spec(index=i, steps=n) for i, n in [(0, 5), (1, 7), (2, 4)]]
    for spec in reversed(specs):
        generate_shard("walker", spec, tmp_path / "parts")

    merged = merge_shards(tmp_path / "parts", tmp_path / "all.h5", expected=3)
    assert merged.episode_ids.tolist() == [0] * 5 + [1] * 7 + [2] * 4
    assert [e["index"] for e in merged.metadata["episodes"]] == [0, 1, 2]
    assert merged.timeouts.sum() == 3
    reloaded = load_dataset(tmp_path / "all.h5", env="walker")
    np.testing.assert_array_equal(reloaded.qpos, merged.qpos)

    with pytest.raises(ValueError, match="missing: 3"):
        merge_shards(tmp_path / "parts", tmp_path / "more.h5", expected=4)


def test_generate_dataset_resumes_after_an_interruption(tmp_path, monkeypatch):
    out = tmp_path / "walker.h5"
    first = generate_dataset(
        "walker", total_steps=24, episode_steps=8, out_path=out, progress=False
    )
    assert first.n_steps == 24
    parts = tmp_path / "walker.h5.parts"
    (parts / "episode_00001.h5").unlink()  # as if killed before writing it

    calls = []
    real_run = generate.run_episode
    monkeypatch.setattr(
        generate,
        "run_episode",
        lambda *a, **k: calls.append(a[1].index) or real_run(*a, **k),
    )
    second = generate_dataset(
        "walker", total_steps=24, episode_steps=8, out_path=out, progress=False
    )
    assert calls == [1]
    np.testing.assert_array_equal(second.qpos, first.qpos)  # deterministic

    with pytest.raises(ValueError, match="another plan"):
        generate_dataset(
            "walker", total_steps=24, episode_steps=8, out_path=out, seed=5
        )


def test_generate_dataset_with_a_worker_pool(tmp_path):
    data = generate_dataset(
        "walker",
        total_steps=16,
        episode_steps=8,
        out_path=tmp_path / "pool.h5",
        workers=2,
        progress=False,
    )
    assert data.episode_ids.tolist() == [0] * 8 + [1] * 8


def _synthetic_walker(segment_speeds, segment_heights, length=100):
    """Episodes of one segment each, moving at a constant speed and height."""
    rows = len(segment_speeds) * length
    qpos = np.zeros((rows, 9))
    for i, (speed, height) in enumerate(
        zip(segment_speeds, segment_heights, strict=True)
    ):
        window = slice(i * length, (i + 1) * length)
        qpos[window, 1] = speed * WALKER_DT * np.arange(length)  # rootx
        qpos[window, 0] = height - 1.3  # rootz: torso stands at 1.3 m
    episode_ids = np.repeat(np.arange(len(segment_speeds)), length)
    timeouts = np.zeros(rows, bool)
    timeouts[length - 1 :: length] = True
    return BehaviourData(
        observations=np.zeros((rows, 24), np.float32),
        actions=np.zeros((rows, 6), np.float32),
        rewards=np.zeros(rows, np.float32),
        terminals=np.zeros(rows, bool),
        timeouts=timeouts,
        qpos=qpos,
        qvel=np.zeros((rows, 9)),
        episode_ids=episode_ids.astype(np.int32),
        metadata={"env": "walker", "control_timestep": WALKER_DT},
    )


def test_coverage_passes_when_every_bin_is_filled():
    speeds = np.linspace(0.1, 2.9, 24)
    heights = np.tile(np.linspace(0.83, 1.17, 6), 4)
    report = coverage_report(_synthetic_walker(speeds, heights))
    assert report.passed, report.failures
    assert report.n_segments == 24
    assert report.histograms["speed"].counts.tolist() == [4] * 6
    assert "PASSED" in report.format()


def test_coverage_fails_naming_the_empty_bin():
    speeds = np.linspace(0.1, 2.4, 24)  # nothing in [2.5, 3.0]
    heights = np.tile(np.linspace(0.83, 1.17, 6), 4)
    report = coverage_report(_synthetic_walker(speeds, heights))
    assert not report.passed
    assert len(report.failures) == 1
    assert "speed bin [2.50, 3.00]" in report.failures[0]
    assert "0 of 24 segments" in report.failures[0]
    text = report.format()
    assert "FAILED" in text and "too few" in text
    assert "#" in text


def test_mppi_averaging_variant_runs():
    config = dataclasses.replace(PLANNER_PRESETS["walker"], temperature=0.2)
    data = run_episode("walker", _spec(steps=5), config=config)
    assert data.metadata["generator"]["planner"]["temperature"] == 0.2
    assert np.all(np.abs(data.actions) <= 1.0)


def test_action_noise_is_executed_but_the_controllers_action_is_recorded():
    clean = run_episode("walker", _spec(steps=8, seed=11))
    noisy_spec = dataclasses.replace(_spec(steps=8, seed=11), action_noise=0.3)
    noisy = run_episode("walker", noisy_spec)
    assert noisy.metadata["generator"]["action_noise"] == 0.3
    assert clean.metadata["generator"]["action_noise"] == 0.0
    # The same seed and start: step 0's recorded action is the same controller
    # decision; the states after it differ because a noisy action ran.
    np.testing.assert_allclose(noisy.actions[0], clean.actions[0], atol=1e-6)
    assert np.abs(noisy.qpos[1:] - clean.qpos[1:]).max() > 1e-3

    env = make_env("walker")

    def replay_gap(data):
        env.set_state(data.qpos[3], data.qvel[3])
        env.step(data.actions[3])
        return float(np.abs(env.state()[0] - data.qpos[4]).max())

    assert replay_gap(clean) < 1e-6
    assert replay_gap(noisy) > 1e-4  # the row holds the action before the noise
    # The noise is drawn from the episode's seed: the episode is reproducible.
    again = run_episode("walker", noisy_spec)
    np.testing.assert_array_equal(again.qpos, noisy.qpos)


def test_episode_spec_carries_planner_settings_and_keeps_old_dicts():
    spec = _spec()
    assert set(spec.to_dict()) == {"index", "mode", "seed", "steps"}
    assert EpisodeSpec.from_dict(spec.to_dict()) == spec

    config = PLANNER_PRESETS["walker"].with_options(
        {"n_samples": "8", "temperature": "0.05"}
    )
    assert (config.n_samples, config.temperature) == (8, 0.05)
    custom = dataclasses.replace(spec, planner=config, action_noise=0.1)
    assert EpisodeSpec.from_dict(custom.to_dict()) == custom

    specs = plan_episodes(
        "walker", total_steps=1_000, planner=config, action_noise=0.1, seed=3
    )
    assert {(s.planner, s.action_noise) for s in specs} == {(config, 0.1)}
    with pytest.raises(ValueError, match="action_noise must lie in"):
        plan_episodes("walker", total_steps=1_000, action_noise=-0.1)


def test_cost_weights_travel_with_the_spec_into_the_episode(tmp_path):
    from learning.data.behaviours import WalkerCost

    specs = plan_episodes(
        "walker", total_steps=6, episode_steps=6, cost={"w_upright": "9"}
    )
    assert specs[0].cost == {"w_upright": 9.0}
    assert EpisodeSpec.from_dict(specs[0].to_dict()) == specs[0]
    assert "cost" not in plan_episodes("walker", total_steps=6)[0].to_dict()
    with pytest.raises(ValueError, match="unknown WalkerCost option 'w_up'"):
        plan_episodes("walker", total_steps=6, cost={"w_up": 1})
    default = WalkerCost.w_upright
    shard_dir = tmp_path / "parts"
    shard_dir.mkdir()
    generate_shard("walker", specs[0], shard_dir)
    data = load_dataset(shard_path(shard_dir, 0))
    weights = data.metadata["generator"]["cost_weights"]
    assert weights["w_upright"] == 9.0 and WalkerCost.w_upright == default
    assert weights["w_speed"] == WalkerCost.w_speed
    # The same episode with the class's weights is another plan's.
    plain = plan_episodes("walker", total_steps=6, episode_steps=6)[0]
    with pytest.raises(ValueError, match="other cost weights .w_upright"):
        shard_is_complete(shard_path(shard_dir, 0), plain)
    assert shard_is_complete(shard_path(shard_dir, 0), specs[0])


def test_planner_options_name_what_is_wrong():
    preset = PLANNER_PRESETS["walker"]
    with pytest.raises(ValueError, match="unknown planner option 'samples'"):
        preset.with_options({"samples": "8"})
    with pytest.raises(ValueError, match="n_samples: 'many' is not a int"):
        preset.with_options({"n_samples": "many"})
    with pytest.raises(ValueError, match="temperature must be >= 0"):
        preset.with_options({"temperature": "-1"})
    with pytest.raises(ValueError, match="smoothness must be >= 0"):
        preset.with_options({"smoothness": "-0.5"})
    with pytest.raises(ValueError, match=r"n_knots must lie in \[2, horizon=40\]"):
        preset.with_options({"n_knots": "50"})
    assert preset.with_options({"plan_substeps": "none"}).plan_substeps is None
    euler = preset.with_options({"plan_integrator": "euler"})
    assert euler.plan_integrator == "euler"
    assert euler.with_options({"plan_integrator": "none"}).plan_integrator is None
    with pytest.raises(ValueError, match="plan_integrator must be one of euler"):
        preset.with_options({"plan_integrator": "leapfrog"})
    # Unset, it is not stored: older data's settings compare equal.
    unset = euler.with_options({"plan_integrator": "none"})
    assert "plan_integrator" not in unset.to_dict()
    assert PlannerConfig.from_dict(euler.to_dict()) == euler


def test_the_hopper_hops_to_the_asked_height_and_stays_up():
    """Gymnasium's hopper under the generator's controller jumps: asked for
    1.5 m apexes in place, its torso rises well above its 1.25 m standing
    height within 2 s, and it is never fallen (dm_control's hopper, whose
    motors are 5-7 times weaker, never rose 2 cm above standing)."""
    mode = BehaviourMode(name="hop", target_speed=0.0, target_height=1.5)
    data = run_episode("hopper", EpisodeSpec(index=0, mode=mode, seed=5, steps=100))
    height = data.qpos[:, 1]  # rootz: the torso height
    assert height.max() > 1.4, height.max()
    assert not hopper_fallen_observations(data.observations).any()
    assert data.metadata["rewinds"] == 0


def test_a_shard_of_other_collection_settings_is_refused(tmp_path):
    spec = _spec(index=1, steps=4)
    generate_shard("walker", spec, tmp_path)
    noisy = dataclasses.replace(spec, action_noise=0.2)
    with pytest.raises(ValueError, match="other settings"):
        generate_shard("walker", noisy, tmp_path)
    fewer = dataclasses.replace(
        spec, planner=PLANNER_PRESETS["walker"].with_options({"n_samples": "8"})
    )
    with pytest.raises(ValueError, match="other settings"):
        generate_shard("walker", fewer, tmp_path)


def test_mode_steps_switch_the_controllers_mode_within_an_episode():
    specs = plan_episodes("walker", total_steps=1_100, mode_steps=200, seed=4)
    assert [len(s.later_modes) for s in specs] == [2, 2, 0]  # 500, 500, 100 steps
    first = specs[0]
    assert first.mode_steps == 200 and specs[2].mode_steps == 0
    modes = [first.mode, *first.later_modes]
    assert all(a != b for a, b in zip(modes, modes[1:], strict=False))
    assert first.mode_at(199) == first.mode
    assert first.mode_at(200) == first.later_modes[0]
    assert first.mode_at(499) == first.later_modes[1]
    assert EpisodeSpec.from_dict(first.to_dict()) == first
    # The same plan seed draws the same schedule; another seed another one.
    assert plan_episodes("walker", total_steps=1_100, mode_steps=200, seed=4) == specs
    other = plan_episodes("walker", total_steps=1_100, mode_steps=200, seed=5)
    assert [s.later_modes for s in other] != [s.later_modes for s in specs]

    fast = BehaviourMode(name="test-fast", target_speed=2.5)
    still = BehaviourMode(name="test-still", target_speed=0.0)
    spec = EpisodeSpec(
        index=0, mode=still, seed=7, steps=120, mode_steps=40, later_modes=(fast,)
    )
    data = run_episode("walker", spec)
    assert data.metadata["mode_schedule"] == [
        {"start": 0, "mode": "test-still"},
        {"start": 40, "mode": "test-fast"},
    ]
    # The controller takes up to a second to get going from standing (here
    # about 0.6 s; 1.8 m/s over the second after it).
    x = data.qpos[:, 1]
    before = (x[39] - x[10]) / (29 * WALKER_DT)
    after = (x[119] - x[80]) / (39 * WALKER_DT)
    assert after > before + 0.4, (before, after)

    with pytest.raises(ValueError, match="mode_steps must be >= 0"):
        plan_episodes("walker", total_steps=1_000, mode_steps=-1)


def test_a_shard_of_another_mode_schedule_is_refused(tmp_path):
    spec = plan_episodes("walker", total_steps=8, episode_steps=8, mode_steps=4)[0]
    generate_shard("walker", spec, tmp_path)
    plain = dataclasses.replace(spec, mode_steps=0, later_modes=())
    with pytest.raises(ValueError, match="its modes change as"):
        generate_shard("walker", plain, tmp_path)


def test_executed_actions_are_drawn_again_from_each_episodes_seed(tmp_path):
    """A noisy dataset's executed actions replay every transition exactly; the
    recorded ones do not. Without noise they are the recorded actions, a
    robustness mix's random episodes keep theirs, and a dataset whose episodes
    do not match its metadata, or that no generator made, has none."""
    from learning.data.generate import executed_actions
    from learning.evaluation.robustness import mixed_dataset

    noisy = generate_dataset(
        "walker", total_steps=24, episode_steps=8, out_path=tmp_path / "n.h5",
        action_noise=0.3, progress=False,
    )  # fmt: skip
    executed = executed_actions(load_dataset(tmp_path / "n.h5"))
    assert executed.shape == noisy.actions.shape
    assert np.abs(executed).max() <= 1.0  # clipped to the walker's ctrlrange
    env = make_env("walker")

    def replay_gaps(actions):
        gaps = []
        for t in np.flatnonzero(noisy.episode_ids[:-1] == noisy.episode_ids[1:]):
            env.set_state(noisy.qpos[t], noisy.qvel[t])
            env.step(actions[t])
            gaps.append(np.abs(env.state()[0] - noisy.qpos[t + 1]).max())
        return np.array(gaps)

    assert replay_gaps(executed).max() < 1e-5  # every step, every episode
    assert np.median(replay_gaps(noisy.actions)) > 1e-3

    clean = generate_dataset(
        "walker", total_steps=8, episode_steps=8, out_path=tmp_path / "c.h5",
        progress=False,
    )  # fmt: skip
    np.testing.assert_array_equal(executed_actions(clean), clean.actions)

    mixed = mixed_dataset(noisy, 0.4, seed=1)
    first_random = mixed.metadata["random_episodes_from"]
    random_rows = mixed.episode_ids >= first_random
    assert random_rows.any() and not random_rows.all()
    mixed_executed = executed_actions(mixed)
    np.testing.assert_array_equal(
        mixed_executed[random_rows], mixed.actions[random_rows]
    )
    np.testing.assert_array_equal(
        mixed_executed[~random_rows], executed[: int((~random_rows).sum())]
    )

    shifted = dataclasses.replace(noisy, metadata=dict(noisy.metadata))
    shifted.metadata["episodes"] = noisy.metadata["episodes"][1:]
    assert executed_actions(shifted) is None
    imported = dataclasses.replace(noisy, metadata={"env": "walker"})
    assert executed_actions(imported) is None


def _replay_gap(data, actions) -> float:
    """The largest |qpos| gap between a recorded next step and the one that
    `actions` simulate from the recorded step before it."""
    env = make_env(data.env)
    gaps = []
    for t in range(data.n_steps - 1):
        env.set_state(data.qpos[t], data.qvel[t])
        env.step(actions[t])
        gaps.append(float(np.abs(env.state()[0] - data.qpos[t + 1]).max()))
    return max(gaps)


def _falls_at(calls: set[int]):
    """A fall test that reports a fall on the given calls (counted from 0)."""
    count = iter(range(10**6))

    def fallen(observations):
        return np.array([next(count) in calls])

    return fallen


def test_a_fall_is_rewound_and_the_recorded_steps_still_follow_each_other(
    monkeypatch,
):
    # Falls injected on the 21st and the 31st step (counting the steps
    # simulated, rewound ones included).
    monkeypatch.setitem(generate.FALL_TESTS, "walker", _falls_at({20, 30}))
    monkeypatch.setattr(generate, "REWIND_STEPS", 8)
    data = run_episode("walker", _spec(steps=40, seed=5))
    assert data.n_steps == 40
    assert data.metadata["rewinds"] == 2
    # steps 0-20 (falls), back to 12; 12-21 (falls), back to 13; 13-39
    assert data.metadata["simulated_steps"] == 21 + 10 + 27
    # Every recorded step is the one simulated from the step before it.
    assert _replay_gap(data, data.actions) < 1e-6


def test_rewinds_stop_at_the_budget_and_later_falls_are_recorded(monkeypatch):
    monkeypatch.setitem(generate.FALL_TESTS, "walker", lambda obs: np.array([True]))
    monkeypatch.setattr(generate, "REWIND_STEPS", 4)
    monkeypatch.setitem(generate.REWIND_BUDGETS, "walker", 3)
    data = run_episode("walker", _spec(steps=12, seed=5))
    assert data.n_steps == 12
    assert data.metadata["rewinds"] == 3


def test_falls_under_action_noise_are_rewound_and_pushed_the_same_way_again(
    monkeypatch,
):
    """DART's pushes and rewinds together: a rewound step runs with the noise
    drawn for that step, so the executed actions recovered from the seed
    are the ones that made every recorded next state."""
    monkeypatch.setitem(generate.FALL_TESTS, "walker", _falls_at({20, 30}))
    monkeypatch.setattr(generate, "REWIND_STEPS", 8)
    spec = dataclasses.replace(_spec(steps=40, seed=5), action_noise=0.3)
    data = run_episode("walker", spec)
    assert data.metadata["rewinds"] == 2
    assert data.metadata["simulated_steps"] == 21 + 10 + 27
    data.metadata["episodes"] = [{"seed": spec.seed, "steps": data.n_steps}]
    from learning.data.generate import executed_actions

    executed = executed_actions(data)
    assert np.abs(executed - data.actions).max() > 0.1  # pushed
    assert _replay_gap(data, executed) < 1e-6


def test_smoothness_makes_the_actions_change_less():
    # On the best candidate (no MPPI average, which smooths the actions by
    # itself and leaves the term little to do).
    best = dataclasses.replace(PLANNER_PRESETS["walker"], temperature=0.0)
    rough = dataclasses.replace(best, smoothness=0.0)
    smooth = dataclasses.replace(best, smoothness=200.0)

    def jerk(config):
        data = run_episode("walker", _spec(steps=40, seed=3), config=config)
        return float(np.abs(np.diff(data.actions, axis=0)).mean())

    assert jerk(smooth) < 0.8 * jerk(rough)


def _mid_range_qpos(model) -> np.ndarray:
    """A walker pose with every limited hinge halfway between its stops."""
    qpos = np.zeros(model.nq)
    for joint in range(model.njnt):
        if model.jnt_limited[joint]:
            qpos[model.jnt_qposadr[joint]] = model.jnt_range[joint].mean()
    return qpos


def test_joints_at_their_stops_are_flagged_and_cost():
    from learning.data.behaviours import WalkerCost
    from learning.data.quantities import at_joint_limit, env_model, limited_hinges

    model = env_model("walker")
    hip = model.joint("right_hip")
    middle = _mid_range_qpos(model)
    split = middle.copy()
    split[hip.qposadr[0]] = hip.range[1]  # right hip thrown forward to its stop
    inside = middle.copy()  # half the cost's margin inside the stop
    inside[hip.qposadr[0]] = hip.range[1] - WalkerCost.limit_margin / 2

    flags = at_joint_limit("walker", np.stack([middle, split, inside]))
    assert set(flags) == {
        f"{side}_{part}"
        for side in ("left", "right")
        for part in ("hip", "knee", "ankle")
    }
    assert flags["right_hip"].tolist() == [False, True, False]
    assert not any(flags[name].any() for name in flags if name != "right_hip")

    cost = WalkerCost()
    _, cost.limit_qpos, cost.limit_range = limited_hinges(model)
    plans = np.stack([middle, split, inside])[:, None, :]  # (N=3, H=1, nq)
    assert cost.limit_cost(plans) == pytest.approx([0.0, 1.0, 0.25])


def test_the_joint_limit_weight_reaches_the_controller():
    from learning.data.behaviours import MPCController

    config = PLANNER_PRESETS["walker"].with_options({"n_samples": "4", "horizon": "4"})
    mode = behaviour_modes("walker", generate.DEFAULT_MODE_COUNTS["walker"])[0]
    costs = {}
    for weight in (0.0, 1000.0):
        env = make_env("walker")
        generate.initial_state(env, 0)
        knee = env.model.joint("right_knee")
        env.data.qpos[knee.qposadr[0]] = knee.range[1]  # straight: at its stop
        mujoco.mj_forward(env.model, env.data)
        controller = MPCController(
            env, mode, config=config, seed=0, cost={"w_limit": weight}
        )
        try:
            controller.act()
        finally:
            controller.close()
        costs[weight] = controller.last_cost
    assert costs[1000.0] > costs[0.0] + 100.0


def test_every_robot_takes_the_joint_limit_weight():
    from learning.data.behaviours import cost_weights

    for env_name in ("walker", "hopper", "humanoid"):
        assert cost_weights(env_name, {"w_limit": "2", "limit_margin": "0.1"}) == {
            "w_limit": 2.0,
            "limit_margin": 0.1,
        }
    with pytest.raises(ValueError, match="limit_margin=0 must be > 0"):
        cost_weights("walker", {"limit_margin": 0})
