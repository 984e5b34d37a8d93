"""Candidate plans tried in the simulator (`learning.planning.physics_check`) and
the planner's ranking on them (``PlannerSettings.physics_check``)."""

import dataclasses

import numpy as np
import pytest

from learning.data.attributes import walker_fallen_observations
from learning.data.envs import make_env
from learning.models.inverse_dynamics import InverseDynamicsConfig
from learning.models.train_inverse_dynamics import train_inverse_dynamics
from learning.planning.physics_check import (
    PhysicsCheck,
    walker_observations,
    walker_state,
)
from learning.planning.planner import AlignDiffPlanner, PlannerSettings
from tests.learning.test_planner import TINY, ColumnScorer, RecordingSampler

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def idm(tiny_planning, tmp_path_factory):
    config = InverseDynamicsConfig(width=32, batch_size=64, steps=200)
    path = tmp_path_factory.mktemp("idm") / "idm.pt"
    return train_inverse_dynamics(
        tiny_planning, config, seed=0, progress=False, checkpoint_path=path
    )


@pytest.fixture(scope="module")
def trained(tiny_planning):
    from learning.models.train_diffuser import train_diffuser

    return train_diffuser(tiny_planning, TINY, seed=0, progress=False)


def _checked(n: int, horizon: int, **extra) -> PlannerSettings:
    """Settings of ``n`` candidates checked ``horizon`` steps in the simulator."""
    return PlannerSettings(
        n_candidates=n,
        steps=3,
        seed=0,
        action_source="inverse_dynamics",
        physics_check=horizon,
        **extra,
    )


def test_the_walkers_state_is_read_off_its_observation_and_back():
    env = make_env("walker")
    rng = np.random.default_rng(0)
    for _ in range(20):
        qpos = rng.normal(size=env.nq) * 0.8
        qpos[1] = 0.0  # the horizontal position is not observed
        qvel = rng.normal(size=env.nv)
        observation = env.set_state(qpos, qvel)
        np.testing.assert_allclose(
            walker_observations(qpos, qvel), observation, atol=1e-6
        )
        back_qpos, back_qvel = walker_state(observation)
        np.testing.assert_allclose(back_qpos, qpos, atol=1e-5)
        np.testing.assert_allclose(back_qvel, qvel, atol=1e-6)


def test_tracking_is_the_simulation_the_planner_would_run(tiny_behaviour, idm):
    """Each candidate's simulated states are those the env reaches under the
    inverse dynamics model's actions towards that candidate's next state."""
    data = tiny_behaviour
    starts = [40, 300]
    steps = 6
    plans = np.stack(
        [
            np.stack([data.observations[s : s + 8], data.observations[s + 20 : s + 28]])
            for s in starts
        ]
    )  # (2 trials, 2 candidates, H = 8, obs_dim)
    check = PhysicsCheck("walker", idm, steps)
    reached = check.track(data.observations[starts], plans)
    assert reached.shape == (2, 2, steps + 1, data.observations.shape[1])
    env = make_env("walker")
    for trial, start in enumerate(starts):
        for candidate in range(2):
            qpos, qvel = walker_state(data.observations[start])
            current = env.set_state(qpos, qvel)
            np.testing.assert_allclose(reached[trial, candidate, 0], current, atol=1e-5)
            for t in range(steps):
                goal = plans[trial, candidate, t + 1]
                current, _, _ = env.step(idm.predict(current[None], goal[None])[0])
                np.testing.assert_allclose(
                    reached[trial, candidate, t + 1], current, atol=1e-4
                )
    check.close()


def test_the_planner_ranks_on_simulated_falls_first(
    trained, tiny_planning, tiny_behaviour, idm
):
    scorer = ColumnScorer(trained.attributes)
    n = 12
    settings = _checked(n, trained.horizon)
    planner = AlignDiffPlanner(trained, scorer, settings, inverse_dynamics=idm)
    planner.sampler = RecordingSampler(planner.sampler)
    rng = np.random.default_rng(4)
    observations = tiny_behaviour.observations[rng.choice(tiny_behaviour.n_steps, 3)]
    target, mask = tiny_planning.random_preferences(rng, 3)
    planner.act(observations, target, mask)
    h, obs_dim = trained.horizon, trained.obs_dim
    states, _ = trained.from_network(planner.sampler.last.numpy().reshape(3, n, h, -1))
    scores = scorer(states.reshape(3 * n, h, obs_dim)).reshape(3, n, -1)
    errors = (((target[:, None] - scores) * mask[:, None]) ** 2).sum(-1)  # (3, N)
    simulated = PhysicsCheck("walker", idm, h).track(observations, states)
    falls = walker_fallen_observations(simulated).sum(-1)  # (3, N)
    # The tiny model's plans are not all followed upright, nor all fallen.
    assert falls.min() < falls.max()
    plans = planner.last_plans()
    for row in range(3):
        order = sorted(range(n), key=lambda i: (falls[row, i], errors[row, i], i))
        np.testing.assert_array_equal(plans.observations[row], states[row, order[0]])
    assert planner.timings.simulated == 3 * n
    assert planner.timings.simulated_falls == int((falls > 0).sum())


def test_the_physics_check_is_refused_where_it_cannot_run(tiny_planning, idm):
    with pytest.raises(ValueError, match='needs action_source="inverse_dynamics"'):
        PlannerSettings(physics_check=8)
    with pytest.raises(ValueError, match="physics_check must be >= 0"):
        PlannerSettings(physics_check=-1, action_source="inverse_dynamics")
    with pytest.raises(ValueError, match="'hopper' has no such reading"):
        PhysicsCheck("hopper", idm, 4)
    with pytest.raises(ValueError, match=">= 1 step"):
        PhysicsCheck("walker", idm, 0)
    assert dataclasses.asdict(PlannerSettings())["physics_check"] == 0


def test_survivors_and_margin_change_what_is_counted_and_averaged(
    trained, tiny_planning, tiny_behaviour, idm
):
    """``physics_margin`` counts the simulated states near a fall;
    ``physics_survivors`` averages the actions of the elites that fall no
    more than the chosen one in the simulator, and of no others."""
    scorer = ColumnScorer(trained.attributes)
    n, e, h = 12, 4, trained.horizon
    settings = _checked(n, h, elites=e, physics_margin=0.3, physics_survivors=True)
    planner = AlignDiffPlanner(trained, scorer, settings, inverse_dynamics=idm)
    planner.sampler = RecordingSampler(planner.sampler)
    rng = np.random.default_rng(4)
    observations = tiny_behaviour.observations[rng.choice(tiny_behaviour.n_steps, 3)]
    target, mask = tiny_planning.random_preferences(rng, 3)
    actions = planner.act(observations, target, mask)
    obs_dim = trained.obs_dim
    states, _ = trained.from_network(planner.sampler.last.numpy().reshape(3, n, h, -1))
    scores = scorer(states.reshape(3 * n, h, obs_dim)).reshape(3, n, -1)
    errors = (((target[:, None] - scores) * mask[:, None]) ** 2).sum(-1)
    simulated = PhysicsCheck("walker", idm, h).track(observations, states)
    near = walker_fallen_observations(simulated, margin=0.3).sum(-1)  # (3, N)
    assert (near > walker_fallen_observations(simulated).sum(-1)).any()
    left_out = 0
    for row in range(3):
        order = sorted(range(n), key=lambda i: (near[row, i], errors[row, i], i))
        np.testing.assert_array_equal(
            planner.last_plans().observations[row], states[row, order[0]]
        )
        kept = [i for i in order[:e] if near[row, i] == near[row, order[0]]]
        left_out += e - len(kept)
        each = idm.predict(
            np.repeat(observations[row : row + 1], len(kept), 0), states[row, kept, 1]
        )
        np.testing.assert_allclose(actions[row], each.mean(0), atol=1e-5)
    assert left_out > 0  # some elite fell more than the chosen plan and was left out
    with pytest.raises(ValueError, match="physics_survivors needs physics_check"):
        PlannerSettings(physics_survivors=True)
    with pytest.raises(ValueError, match="physics_margin needs physics_check"):
        PlannerSettings(physics_margin=0.2)
    with pytest.raises(ValueError, match=r"physics_margin must lie in \[0, 1\)"):
        PlannerSettings(physics_margin=1.0)


def test_the_alarm_counts_near_falls_only_where_enough_candidates_fall(
    trained, tiny_planning, tiny_behaviour, idm
):
    """With ``physics_alarm`` a trial's candidates rank on their simulated
    falls, then on their near falls where at least that share of them fall
    in the simulator, then on the attribute error."""
    scorer = ColumnScorer(trained.attributes)
    n, h, obs_dim, b = 12, trained.horizon, trained.obs_dim, 6
    rng = np.random.default_rng(4)
    observations = tiny_behaviour.observations[rng.choice(tiny_behaviour.n_steps, b)]
    target, mask = tiny_planning.random_preferences(rng, b)
    base = _checked(n, h)

    def planned(settings):
        planner = AlignDiffPlanner(trained, scorer, settings, inverse_dynamics=idm)
        planner.sampler = RecordingSampler(planner.sampler)
        planner.act(observations, target, mask)
        return planner

    plain = planned(base)
    states, _ = trained.from_network(plain.sampler.last.numpy().reshape(b, n, h, -1))
    simulated = PhysicsCheck("walker", idm, h).track(observations, states)
    down = walker_fallen_observations(simulated).sum(-1)  # (b, N)
    near = walker_fallen_observations(simulated, margin=0.3).sum(-1)
    share = (down > 0).mean(axis=1)  # (b,)
    # An alarm between the trials' shares: some rank on near falls, some not.
    alarm = float(np.sort(np.unique(share))[-1])
    assert share.min() < alarm
    danger = share >= alarm
    alarmed = planned(
        dataclasses.replace(base, physics_margin=0.3, physics_alarm=alarm)
    )
    np.testing.assert_array_equal(alarmed.sampler.last, plain.sampler.last)
    scores = scorer(states.reshape(b * n, h, obs_dim)).reshape(b, n, -1)
    errors = (((target[:, None] - scores) * mask[:, None]) ** 2).sum(-1)
    changed = 0
    for row in range(b):
        second = near[row] if danger[row] else np.zeros(n, int)
        order = sorted(
            range(n), key=lambda i: (down[row, i], second[i], errors[row, i], i)
        )
        np.testing.assert_array_equal(
            alarmed.last_plans().observations[row], states[row, order[0]]
        )
        changed += not np.array_equal(
            plain.last_plans().observations[row], states[row, order[0]]
        )
    assert changed > 0  # the near falls chose another plan somewhere
    assert alarmed.timings.alarms == int(danger.sum())
    with pytest.raises(ValueError, match="physics_alarm needs physics_margin"):
        PlannerSettings(
            action_source="inverse_dynamics", physics_check=4, physics_alarm=0.5
        )
    with pytest.raises(ValueError, match=r"physics_alarm must lie in \[0, 1\]"):
        PlannerSettings(
            action_source="inverse_dynamics",
            physics_check=4,
            physics_margin=0.3,
            physics_alarm=1.5,
        )


class EverySampler(RecordingSampler):
    """Keeps every call's candidates and its guided model's mask."""

    def __init__(self, sampler):
        super().__init__(sampler)
        self.calls = []

    def sample(self, *args, **kwargs):
        out = super().sample(*args, **kwargs)
        self.calls.append((out.numpy().copy(), args[0].mask.numpy().copy()))
        return out


def test_retries_draw_untargeted_candidates_where_every_candidate_falls(
    trained, tiny_planning, tiny_behaviour, idm
):
    """With ``physics_retries`` the trials whose every candidate falls in the
    simulator draw one more batch without the targets, and the choice ranks
    the pooled candidates; the other trials choose as without."""
    scorer = ColumnScorer(trained.attributes)
    n, h, b = 3, trained.horizon, 8
    rng = np.random.default_rng(4)
    observations = tiny_behaviour.observations[rng.choice(tiny_behaviour.n_steps, b)]
    target, mask = tiny_planning.random_preferences(rng, b)
    planner = AlignDiffPlanner(
        trained, scorer, _checked(n, h, physics_retries=1), inverse_dynamics=idm
    )
    planner.sampler = EverySampler(planner.sampler)
    planner.act(observations, target, mask)
    first, first_mask = planner.sampler.calls[0]
    states, _ = trained.from_network(first.reshape(b, n, h, -1))
    check = PhysicsCheck("walker", idm, h)
    down = walker_fallen_observations(check.track(observations, states)).sum(-1)
    lost = np.flatnonzero((down > 0).all(axis=1))
    # Some trials lose every candidate, some keep one standing.
    assert 0 < len(lost) < b
    assert len(planner.sampler.calls) == 2
    extra, extra_mask = planner.sampler.calls[1]
    assert not extra_mask.any() and first_mask.any()
    more, _ = trained.from_network(extra.reshape(len(lost), n, h, -1))
    more_down = walker_fallen_observations(check.track(observations[lost], more))
    more_down = more_down.sum(-1)
    for row in range(b):
        pool, falls = states[row], down[row]
        if row in lost:
            at = int(np.flatnonzero(lost == row)[0])
            pool = np.concatenate([pool, more[at]])
            falls = np.concatenate([falls, more_down[at]])
        scores = scorer(pool)
        errors = (((target[row] - scores) * mask[row]) ** 2).sum(-1)
        best = min(range(len(pool)), key=lambda i: (falls[i], errors[i], i))
        np.testing.assert_array_equal(
            planner.last_plans().observations[row], pool[best]
        )
    assert planner.timings.retries == len(lost)
    assert planner.timings.simulated == b * n + len(lost) * n
    with pytest.raises(ValueError, match="physics_retries needs physics_check"):
        PlannerSettings(physics_retries=1)
    with pytest.raises(ValueError, match="physics_retries must be >= 0"):
        _checked(n, h, physics_retries=-1)
