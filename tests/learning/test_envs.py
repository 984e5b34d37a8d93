import mujoco
import numpy as np
import pytest

from learning.data.envs import ENV_SPECS, make_env


@pytest.mark.parametrize("name", sorted(ENV_SPECS))
def test_every_env_constructs_with_consistent_sizes(name):
    env = make_env(name, seed=0)
    observation = env.reset(1)
    qpos, qvel = env.state()

    assert observation.dtype == np.float32
    assert observation.shape == (env.obs_dim,)
    assert qpos.shape == (env.nq,) and qvel.shape == (env.nv,)
    assert env.control_timestep > 0
    obs, reward, done = env.step(np.zeros(env.act_dim))
    assert obs.shape == (env.obs_dim,)
    assert np.isfinite(reward) and done is False


def test_set_state_reproduces_a_stored_state_exactly():
    env = make_env("walker", seed=3)
    env.reset(3)
    rng = np.random.default_rng(0)
    for _ in range(20):  # move somewhere non-trivial first
        env.step(rng.uniform(-1, 1, env.act_dim))
    qpos, qvel = env.state()
    stored_obs = env.observation()
    actions = rng.uniform(-1, 1, (10, env.act_dim))

    runs = []
    for _ in range(2):
        obs = env.set_state(qpos, qvel)
        np.testing.assert_array_equal(obs, stored_obs)
        runs.append([obs] + [env.step(action)[0] for action in actions])

    for first, second in zip(*runs, strict=True):
        np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(env.set_state(qpos, qvel), stored_obs)
    np.testing.assert_array_equal(env.state()[0], qpos)


def test_state_returns_copies():
    env = make_env("walker", seed=0)
    qpos, _ = env.state()
    qpos[:] = 123.0
    assert not np.any(env.state()[0] == 123.0)


def test_set_state_rejects_wrong_shapes():
    env = make_env("walker", seed=0)
    with pytest.raises(ValueError, match="qpos"):
        env.set_state(np.zeros(3), np.zeros(env.nv))


def test_unknown_env_name_lists_the_valid_ones():
    with pytest.raises(ValueError) as error:
        make_env("cheetah")
    message = str(error.value)
    assert "'cheetah'" in message
    for name in ENV_SPECS:
        assert name in message


def test_the_hopper_is_gymnasiums_hopper_v5():
    """Its observation is Hopper-v5's (positions but the forward one, then the
    velocities clipped to +-10), it starts within 0.005 of the rest pose and
    stands at 1.25 m, and it steps 10 x 0.002 s of RK4 physics a control step."""
    env = make_env("hopper", seed=0)
    observation = env.reset(3)
    qpos, qvel = env.state()
    assert env.control_timestep == pytest.approx(0.02) and env.n_substeps == 10
    assert env.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert (env.obs_dim, env.act_dim, env.nq, env.nv) == (11, 3, 6, 6)
    np.testing.assert_allclose(observation[:5], qpos[1:], rtol=1e-6)
    np.testing.assert_allclose(observation[5:], qvel, rtol=1e-6)
    assert np.abs(qpos - env.model.qpos0).max() <= 5e-3
    assert qpos[1] == pytest.approx(1.25, abs=5e-3)
    assert list(env.model.actuator_gear[:, 0]) == [200.0, 200.0, 200.0]
    env.set_state(qpos, np.full(6, 30.0))
    assert np.abs(env.observation()[5:]).max() == pytest.approx(10.0)
