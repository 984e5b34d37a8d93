"""The AlignDiff planner (`learning.planning.planner`) on a tiny diffusion model of the
tiny Walker dataset, scored by a deterministic stand-in for the attribute
strength model."""

import dataclasses
import warnings

import numpy as np
import pytest
import torch

from learning.models.diffusion import DIFFUSION_PRESETS
from learning.models.policy import Policy
from learning.models.train_diffuser import train_diffuser
from learning.planning.planner import AlignDiffPlanner, PlannerSettings, planner_preset

TINY = dataclasses.replace(
    DIFFUSION_PRESETS["cpu-demo"],
    width=32,
    depth=1,
    n_heads=2,
    attr_width=16,
    attr_heads=2,
    batch_size=16,
    lr=3e-3,
    warmup_steps=0,
    steps=10,
    eval_every=10,
)
# Few candidates and sampler steps: every act call is a handful of forwards.
FAST = PlannerSettings(n_candidates=6, steps=3, seed=0)


class ColumnScorer:
    """A `StrengthScorer` whose attribute j is the sigmoid of the window's mean
    of observation column j; it keeps the windows of its last call."""

    def __init__(self, attributes):
        self.attributes = tuple(attributes)
        self.last = None

    def __call__(self, observations):
        observations = np.asarray(observations, dtype=np.float32)  # (N, H, obs_dim)
        self.last = observations.copy()
        means = observations[:, :, : len(self.attributes)].mean(axis=1)  # (N, k)
        return (1.0 / (1.0 + np.exp(-means))).astype(np.float32)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained(tiny_planning):
    return train_diffuser(tiny_planning, TINY, seed=0, progress=False)


@pytest.fixture
def scorer(trained):
    return ColumnScorer(trained.attributes)


def _planner(trained, scorer, **settings):
    return AlignDiffPlanner(trained, scorer, dataclasses.replace(FAST, **settings))


def _situation(data, n=2, seed=0):
    """Dataset observations (n, obs_dim), targets in [0, 1] and masks over the
    labelled attributes (n, k)."""
    rng = np.random.default_rng(seed)
    observations = data.observations[rng.choice(len(data.observations), n)]
    target, mask = data.random_preferences(rng, n)
    return observations, target, mask


def test_act_returns_bounded_actions_from_plans_that_start_here(
    trained, scorer, tiny_planning
):
    planner = _planner(trained, scorer)
    assert isinstance(planner, Policy) and planner.guidance == 3.0  # Walker's w
    observations, target, mask = _situation(tiny_planning, n=3)
    actions = planner.act(observations, target, mask)
    assert actions.shape == (3, trained.act_dim) and actions.dtype == np.float32
    assert np.isfinite(actions).all()
    assert (actions >= trained.action_low).all()
    assert (actions <= trained.action_high).all()
    plans = planner.last_plans()
    h = trained.horizon
    assert plans.observations.shape == (3, h, trained.obs_dim)
    assert plans.actions.shape == (3, h, trained.act_dim)
    np.testing.assert_allclose(plans.observations[:, 0], observations, atol=1e-4)
    # The action executed is the plan's first, clipped to the bounds.
    first = np.clip(plans.actions[:, 0], trained.action_low, trained.action_high)
    np.testing.assert_allclose(actions, first, rtol=1e-6)
    assert plans.executed.tolist() == [1, 1, 1]
    assert np.isfinite(plans.error).all() and np.isfinite(plans.strengths).all()
    timings = planner.timings
    assert (timings.act_calls, timings.sampler_calls, timings.plans) == (1, 1, 3)
    assert timings.network_forwards == 3  # one guided pass per DDIM step
    assert timings.sequences == 3 * 3 * 6 * 2  # steps x B x N x both halves
    # reset forgets the plans.
    planner.reset(3)
    assert np.isnan(planner.last_plans().observations).all()


def test_bad_inputs_are_refused(trained, scorer, tiny_planning):
    planner = _planner(trained, scorer)
    observations, target, mask = _situation(tiny_planning, n=2)
    k = trained.n_attributes
    low = target.copy()
    low[0, 0] = -0.2
    bad = {
        "dimensions": (observations[:, :-1], target, mask),
        "observations must be": (observations[0], target, mask),
        "NaN or inf": (np.where(observations > 0, np.nan, observations), target, mask),
        r"target strengths must lie in \[0, 1\]": (observations, target + 1.5, mask),
        r"must lie in \[0, 1\], got values in \[-0.2,": (observations, low, mask),
        "mask must hold only 0 and 1": (observations, target, mask * 0.5),
        r"target must be \(B, k\)": (observations, target[:, :-1], mask),
        r"mask must be \(B, k\)": (observations, target, np.ones((3, k))),
        "at least one trial": (observations[:0], target[:0], mask[:0]),
    }
    for message, arguments in bad.items():
        with pytest.raises(ValueError, match=message):
            planner.act(*arguments)
    assert planner.timings.act_calls == 0
    planner.act(observations, target, mask.astype(bool))  # bool masks are fine
    three = _situation(tiny_planning, n=3, seed=1)
    with pytest.raises(ValueError, match=r"2 trials are running; call reset"):
        planner.act(*three)
    planner.reset(4)
    with pytest.raises(ValueError, match=r"act got 3 rows but 4 trials"):
        planner.act(*three)
    planner.reset(3)
    planner.act(*three)


def test_planner_refuses_a_mismatched_scorer_or_horizon(trained, scorer):
    wrong = ColumnScorer(trained.attributes[::-1])
    with pytest.raises(ValueError, match="the scorer has attributes"):
        AlignDiffPlanner(trained, wrong, FAST)
    with pytest.raises(ValueError, match="exceeds the plan horizon"):
        _planner(trained, scorer, actions_per_plan=trained.horizon + 1)
    with pytest.raises(TypeError, match="PlannerSettings"):
        AlignDiffPlanner(trained, scorer, {"steps": 3})


def test_actions_per_plan_runs_the_sampler_once_per_k_calls(
    trained, scorer, tiny_planning
):
    planner = _planner(trained, scorer, actions_per_plan=3)
    observations, target, mask = _situation(tiny_planning, n=2)
    calls = []
    for i in range(7):
        actions = planner.act(observations, target, mask)
        calls.append(planner.timings.sampler_calls)
        plans = planner.last_plans()
        assert plans.executed.tolist() == [i % 3 + 1] * 2
        step = plans.actions[:, i % 3]  # open loop: the plan's next action
        np.testing.assert_allclose(
            actions, np.clip(step, trained.action_low, trained.action_high)
        )
    assert calls == [1, 1, 1, 2, 2, 2, 3]
    assert planner.timings.act_calls == 7 and planner.timings.plans == 6


def test_a_new_preference_replans_at_once(trained, scorer, tiny_planning):
    planner = _planner(trained, scorer, actions_per_plan=4)
    observations, target, mask = _situation(tiny_planning, n=2)
    planner.act(observations, target, mask)
    planner.act(observations, target, mask)
    assert planner.timings.sampler_calls == 1
    target = target.copy()
    target[1] = 1.0 - target[1]
    planner.act(observations, target, mask)  # trial 1 only
    assert (planner.timings.sampler_calls, planner.timings.plans) == (2, 3)
    assert planner.last_plans().executed.tolist() == [3, 1]
    mask = mask.copy()
    labelled = np.flatnonzero(trained.labelled)
    mask[0, labelled] = 1.0 - mask[0, labelled]
    planner.act(observations, target, mask)  # trial 0 asks for something else
    assert (planner.timings.sampler_calls, planner.timings.plans) == (3, 4)
    assert planner.last_plans().executed.tolist() == [1, 2]


def test_warm_start_denoises_from_the_previous_plan(trained, scorer, tiny_planning):
    observations, target, mask = _situation(tiny_planning, n=2)
    cold = _planner(trained, scorer, steps=4)
    warm = _planner(trained, scorer, steps=4, warm_start=True, warm_start_noise=0.5)
    assert warm.warm_t == round(0.5 * (trained.schedule.n_steps - 1))
    for _ in range(3):
        cold.act(observations, target, mask)
        actions = warm.act(observations, target, mask)
        assert np.isfinite(actions).all()
        assert (actions >= trained.action_low).all()
        assert (actions <= trained.action_high).all()
        np.testing.assert_allclose(
            warm.last_plans().observations[:, 0], observations, atol=1e-4
        )
    assert cold.timings.network_forwards == 3 * 4
    # One cold plan (4 steps), then ceil(4 * 0.5) = 2 steps from t_w.
    assert warm.timings.network_forwards == 4 + 2 + 2
    assert warm.timings.sampler_calls == 3
    # A changed preference starts from noise again.
    warm.act(observations, 1.0 - target, mask)
    assert warm.timings.network_forwards == 8 + 4
    # So does the first plan after a reset.
    warm.reset(2)
    warm.act(observations, target, mask)
    assert warm.timings.network_forwards == 12 + 4


def test_same_seed_same_actions(trained, scorer, tiny_planning):
    observations, target, mask = _situation(tiny_planning, n=2)

    def run(seed, **settings):
        planner = _planner(trained, scorer, seed=seed, **settings)
        return [planner.act(observations, target, mask) for _ in range(2)]

    for settings in ({}, {"eta": 0.5}, {"sampler": "dpm"}):
        first, again = run(0, **settings), run(0, **settings)
        for a, b in zip(first, again, strict=True):
            np.testing.assert_array_equal(a, b)
    assert not np.array_equal(run(0)[0], run(1)[0])


def _candidates(scorer, b, n, planner):
    """The last sampler run's candidate states (b, N, H, obs_dim), as scored."""
    return scorer.last.reshape(b, n, planner.trained.horizon, -1)


def test_the_chosen_plan_minimises_the_masked_error(trained, scorer, tiny_planning):
    planner = _planner(trained, scorer)
    observations, target, mask = _situation(tiny_planning, n=2, seed=3)
    labelled = np.flatnonzero(trained.labelled)
    mask[0] = 0.0  # trial 0 asks for nothing
    mask[1] = 0.0
    mask[1, labelled[:2]] = 1.0
    target[1, labelled[:2]] = [0.9, 0.1]
    planner.act(observations, target, mask)
    candidates = _candidates(scorer, 2, FAST.n_candidates, planner)
    plans = planner.last_plans()
    # Trial 0: the first unconditional candidate, error 0.
    np.testing.assert_array_equal(plans.observations[0], candidates[0, 0])
    assert plans.error[0] == 0.0
    # Trial 1: argmin over candidates of || (v - zeta(tau)) * m ||^2, eq. (6).
    scores = scorer(candidates[1])  # (N, k)
    errors = (((target[1] - scores) * mask[1]) ** 2).sum(axis=1)  # (N,)
    assert errors.max() > errors.min()
    best = int(errors.argmin())
    np.testing.assert_array_equal(plans.observations[1], candidates[1, best])
    np.testing.assert_allclose(plans.strengths[1], scores[best])
    np.testing.assert_allclose(plans.error[1], errors[best], rtol=1e-5)
    np.testing.assert_allclose(plans.strengths[0], scorer(candidates[0])[0])


class RecordingSampler:
    """Wraps a planner's sampler and keeps its last output (the candidates)."""

    def __init__(self, sampler):
        self.sampler, self.last, self.args = sampler, None, None

    def sample(self, *args, **kwargs):
        self.args = args  # (guided model, schedule, starting noise, ...)
        self.last = self.sampler.sample(*args, **kwargs)
        return self.last


def test_elites_execute_the_mean_action_of_the_best_candidates(
    trained, scorer, tiny_planning
):
    n, elites = FAST.n_candidates, 3
    planner = _planner(trained, scorer, elites=elites)
    planner.sampler = RecordingSampler(planner.sampler)
    observations, target, mask = _situation(tiny_planning, n=2, seed=3)
    actions = planner.act(observations, target, mask)
    h, obs_dim = trained.horizon, trained.obs_dim
    candidates = planner.sampler.last.numpy().reshape(2, n, h, -1)
    states, raw_actions = trained.from_network(candidates)
    scores = scorer(states.reshape(2 * n, h, obs_dim)).reshape(2, n, -1)
    errors = (((target[:, None] - scores) * mask[:, None]) ** 2).sum(-1)  # (2, N)
    plans = planner.last_plans()
    for row in range(2):
        order = np.argsort(errors[row], kind="stable")
        best = order[:elites]
        expected = raw_actions[row, best].mean(axis=0)  # (H, act_dim)
        np.testing.assert_allclose(plans.actions[row], expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(
            actions[row],
            np.clip(expected[0], trained.action_low, trained.action_high),
            rtol=1e-5,
            atol=1e-6,
        )
        # The plan's states are still the chosen candidate's.
        np.testing.assert_array_equal(plans.observations[row], states[row, order[0]])
    assert not np.allclose(actions, raw_actions[:, 0, 0])
    # One elite is the chosen plan itself, as the paper.
    single = _planner(trained, scorer)
    single.sampler = RecordingSampler(single.sampler)
    first = single.act(observations, target, mask)
    again = single.sampler.last.numpy().reshape(2, n, h, -1)
    _, again_actions = trained.from_network(again)
    picked = errors.argmin(axis=1)
    np.testing.assert_allclose(
        first,
        np.clip(
            again_actions[[0, 1], picked, 0], trained.action_low, trained.action_high
        ),
        rtol=1e-5,
        atol=1e-6,
    )


def test_noise_scale_scales_the_starting_noise(trained, scorer, tiny_planning):
    observations, target, mask = _situation(tiny_planning, n=2, seed=5)
    starts, actions = {}, {}
    for scale in (1.0, 0.25):
        planner = _planner(trained, scorer, noise_scale=scale)
        planner.sampler = RecordingSampler(planner.sampler)
        actions[scale] = planner.act(observations, target, mask)
        starts[scale] = planner.sampler.args[2].numpy()
    # The same seed draws the same noise; the sampler starts from tau times it.
    np.testing.assert_allclose(starts[0.25], 0.25 * starts[1.0], rtol=1e-6)
    assert not np.allclose(actions[0.25], actions[1.0])


def test_unlabelled_attributes_are_masked_out_with_a_warning(
    trained, scorer, tiny_planning
):
    unlabelled = np.flatnonzero(~trained.labelled)
    assert len(unlabelled), "the tiny data should leave humanness unlabelled"
    observations, target, mask = _situation(tiny_planning, n=2)
    asking = mask.copy()
    asking[:, unlabelled] = 1.0
    target[:, unlabelled] = 1.0
    plain = _planner(trained, scorer)
    masked = _planner(trained, scorer)
    with pytest.warns(UserWarning, match=r"no labels in training.*masked out") as w:
        first = masked.act(observations, target, asking)
    messages = " ".join(str(warning.message) for warning in w)
    assert repr(trained.attributes[unlabelled[0]]) in messages
    np.testing.assert_array_equal(first, plain.act(observations, target, mask))
    np.testing.assert_array_equal(masked.last_plans().error, plain.last_plans().error)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*no labels")  # warned once
        masked.act(observations, target, asking)
    # Asking for an unlabelled attribute alone is asking for nothing.
    only = np.zeros_like(mask)
    only[:, unlabelled] = 1.0
    masked.reset(2)
    masked.act(observations, target, only)
    candidates = _candidates(scorer, 2, FAST.n_candidates, masked)
    np.testing.assert_array_equal(masked.last_plans().error, [0.0, 0.0])
    np.testing.assert_array_equal(masked.last_plans().observations, candidates[:, 0])


def test_settings_are_validated():
    bad = {
        "unknown sampler": {"sampler": "euler"},
        "steps must be >= 1": {"steps": 0},
        "n_candidates must be >= 1": {"n_candidates": 0},
        "actions_per_plan must be >= 1": {"actions_per_plan": 0},
        "elites must be >= 1": {"elites": 0},
        "eta is a DDIM setting": {"sampler": "dpm", "eta": 0.5},
        r"eta must be in \[0, 1\]": {"eta": 2.0},
        r"warm_start_noise must be in \(0, 1\]": {"warm_start_noise": 0.0},
        "warm_start_steps must be >= 1": {"warm_start_steps": 0},
        "guidance must be finite": {"guidance": float("inf")},
        "unknown spacing": {"spacing": "cubic"},
        r"noise_scale must lie in \(0, 1\]": {"noise_scale": 0.0},
        r"noise_scale must lie in \(0, 1\], got nan": {"noise_scale": float("nan")},
    }
    for message, values in bad.items():
        with pytest.raises(ValueError, match=message):
            PlannerSettings(**values)
    PlannerSettings(sampler="dpm", steps=3, spacing="logsnr")


def test_settings_steps_per_env():
    assert PlannerSettings().steps_for("humanoid") == 20
    assert PlannerSettings().steps_for("walker") == 10
    assert PlannerSettings().steps_for("hopper") == 10
    tuned = PlannerSettings.from_dict({"steps": 5, "n_candidates": 8, "sampler": "dpm"})
    assert (tuned.steps_for("humanoid"), tuned.n_candidates) == (5, 8)
    assert PlannerSettings.from_dict({"guidance": 1.5}).guidance == 1.5
    with pytest.raises(ValueError, match="eta is a DDIM setting"):
        PlannerSettings.from_dict({"sampler": "dpm", "eta": 0.1})
    with pytest.raises(ValueError, match=r"\['n_candiates'\]; valid: n_candidates,"):
        PlannerSettings.from_dict({"n_candiates": 64})


def test_planner_presets_are_settings():
    assert planner_preset("paper") == PlannerSettings()
    assert planner_preset("idm").action_source == "inverse_dynamics"
    with pytest.raises(ValueError, match="unknown planner preset 'turbo'.*'fast'"):
        planner_preset("turbo")


def test_guidance_setting_overrides_the_env_default(trained, scorer):
    assert _planner(trained, scorer, guidance=1.0).guidance == 1.0
    assert _planner(trained, scorer).guidance == 3.0


def test_inverse_dynamics_reads_the_action_off_the_next_planned_state(
    trained, scorer, tiny_planning, tmp_path
):
    from learning.models.inverse_dynamics import (
        InverseDynamicsConfig,
        load_inverse_dynamics,
    )
    from learning.models.train_inverse_dynamics import train_inverse_dynamics

    config = InverseDynamicsConfig(width=32, batch_size=64, steps=300)
    idm = train_inverse_dynamics(
        tiny_planning, config, seed=0, progress=False, checkpoint_path=tmp_path / "i.pt"
    )
    # It learns: the held-out error is well below predicting zero actions.
    scale = idm.action_scale
    zero_mse = float(np.mean((tiny_planning.actions / scale) ** 2))
    assert idm.metrics["held_out_mse"] < 0.7 * zero_mse
    loaded = load_inverse_dynamics(tmp_path / "i.pt")
    obs = tiny_planning.observations[:5]
    np.testing.assert_array_equal(
        loaded.predict(obs, tiny_planning.observations[1:6]),
        idm.predict(obs, tiny_planning.observations[1:6]),
    )

    with pytest.raises(ValueError, match="needs a trained inverse dynamics"):
        _planner(trained, scorer, action_source="inverse_dynamics")
    with pytest.raises(ValueError, match="unknown action_source"):
        PlannerSettings(action_source="telepathy")
    settings = PlannerSettings(
        n_candidates=4, steps=2, seed=0, action_source="inverse_dynamics"
    )
    planner = AlignDiffPlanner(trained, scorer, settings, inverse_dynamics=idm)
    observations, target, mask = _situation(tiny_planning)
    actions = planner.act(observations, target, mask)
    planned = planner.last_plans().observations[:, 1]  # the plan's next state
    np.testing.assert_allclose(actions, idm.predict(observations, planned), atol=1e-6)
    assert (actions >= tiny_planning.action_low - 1e-6).all()
    assert (actions <= tiny_planning.action_high + 1e-6).all()
    # Elites: the mean of the model's actions for the next planned state of
    # each of the e candidates closest to the target.
    settings = dataclasses.replace(settings, elites=3)
    planner = AlignDiffPlanner(trained, scorer, settings, inverse_dynamics=idm)
    planner.sampler = RecordingSampler(planner.sampler)
    actions = planner.act(observations, target, mask)
    b, h, obs_dim = len(observations), trained.horizon, trained.obs_dim
    candidates = planner.sampler.last.numpy().reshape(b, 4, h, -1)
    states, _ = trained.from_network(candidates)
    scores = scorer(states.reshape(b * 4, h, obs_dim)).reshape(b, 4, -1)
    errors = (((target[:, None] - scores) * mask[:, None]) ** 2).sum(-1)  # (b, N)
    for row in range(b):
        best = np.argsort(errors[row], kind="stable")[:3]
        each = idm.predict(
            np.repeat(observations[row : row + 1], 3, 0), states[row, best, 1]
        )
        np.testing.assert_allclose(actions[row], each.mean(0), atol=1e-5)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable inverse dynamics"):
        load_inverse_dynamics(tmp_path / "bad.pt")


def test_inverse_dynamics_learns_the_executed_actions_where_they_are_known(
    tiny_planning,
):
    """A dataset made with action noise records the controller's actions; the
    model learns the ones that ran (`executed_actions`) unless told otherwise,
    and the recorded ones where the executed are unknown."""
    from learning.models.inverse_dynamics import InverseDynamicsConfig
    from learning.models.train_inverse_dynamics import train_inverse_dynamics

    recorded = tiny_planning.actions
    ran = np.clip(0.5 - recorded, tiny_planning.action_low, tiny_planning.action_high)
    noisy = dataclasses.replace(tiny_planning, executed_actions=ran.astype(np.float32))
    config = InverseDynamicsConfig(width=32, batch_size=64, steps=300)
    obs, nxt = tiny_planning.observations[:-1], tiny_planning.observations[1:]

    def fitted(data, **change):
        idm = train_inverse_dynamics(
            data, dataclasses.replace(config, **change), seed=0, progress=False
        )
        predicted = idm.predict(obs, nxt)
        to_ran = float(np.mean((predicted - ran[:-1]) ** 2))
        to_recorded = float(np.mean((predicted - recorded[:-1]) ** 2))
        return idm.metrics["labels"], to_ran < to_recorded

    assert fitted(noisy) == ("executed", True)
    assert fitted(noisy, labels="recorded") == ("recorded", False)
    unknown = dataclasses.replace(tiny_planning, executed_actions=None)
    assert fitted(unknown) == ("recorded", False)
    with pytest.raises(ValueError, match="labels must be 'executed' or 'recorded'"):
        InverseDynamicsConfig(labels="imagined")


def test_a_runs_inverse_dynamics_is_trained_again_only_for_other_settings(
    tiny_planning, tmp_path
):
    from learning.evaluation.experiment import (
        ExperimentSpec,
        _with_overrides,
        inverse_dynamics_config,
        inverse_dynamics_for,
        model_checkpoint,
    )
    from learning.models.inverse_dynamics import (
        InverseDynamicsConfig,
        load_inverse_dynamics,
    )

    small = InverseDynamicsConfig(width=16, batch_size=32, steps=20)
    first = inverse_dynamics_for(
        tiny_planning, tmp_path, seed=0, progress=False, config=small
    )
    path = model_checkpoint(tmp_path, "AlignDiff").parent / "idm.pt"
    stamp = path.stat().st_mtime_ns
    again = inverse_dynamics_for(
        tiny_planning, tmp_path, seed=0, progress=False, config=small
    )
    assert path.stat().st_mtime_ns == stamp and again.config == first.config
    other = dataclasses.replace(small, steps=30)
    # No settings: the run's model as it is (a finished run is not retrained).
    assert (
        inverse_dynamics_for(tiny_planning, tmp_path, seed=0, progress=False).config
        == small
    )
    retrained = inverse_dynamics_for(
        tiny_planning, tmp_path, seed=0, progress=False, config=other
    )
    assert retrained.config == other == load_inverse_dynamics(path).config
    # A checkpoint from before `labels` existed learnt the recorded actions.
    stored = torch.load(path, weights_only=True)
    del stored["config"]["labels"]
    torch.save(stored, path)
    assert load_inverse_dynamics(path).config.labels == "recorded"

    # The settings come from AlignDiff's idm_* training options.
    spec = ExperimentSpec(
        algorithms=("AlignDiff",),
        train_options={"AlignDiff": {"idm_steps": 50, "idm_labels": "recorded"}},
    )
    assert inverse_dynamics_config(spec) == InverseDynamicsConfig(
        steps=50, labels="recorded"
    )
    assert inverse_dynamics_config(ExperimentSpec()) == InverseDynamicsConfig()
    diffuser = _with_overrides(DIFFUSION_PRESETS["cpu-demo"], "AlignDiff", spec)
    assert diffuser == DIFFUSION_PRESETS["cpu-demo"]  # none of them is the diffuser's
    bad = ExperimentSpec(train_options={"AlignDiff": {"idm_depth": 3}})
    for call in (
        lambda: inverse_dynamics_config(bad),
        lambda: _with_overrides(DIFFUSION_PRESETS["cpu-demo"], "AlignDiff", bad),
    ):
        with pytest.raises(
            ValueError, match=r"no inverse dynamics settings \['idm_depth'\]"
        ):
            call()


def test_fall_guard_chooses_the_candidates_that_fall_least(
    trained, scorer, tiny_planning
):
    """Candidates are ranked on their fallen planned states first and the
    masked error (6) second; the elites follow the same order, and the
    counters say how many chosen plans fall."""
    from learning.data.attributes import walker_fallen_observations

    n, elites = 16, 3
    planner = _planner(trained, scorer, n_candidates=n, elites=elites, fall_guard=True)
    planner.sampler = RecordingSampler(planner.sampler)
    observations, target, mask = _situation(tiny_planning, n=4, seed=3)
    mask[0] = 0.0  # asks for nothing: the first of the least fallen
    planner.act(observations, target, mask)
    h, obs_dim = trained.horizon, trained.obs_dim
    candidates = planner.sampler.last.numpy().reshape(4, n, h, -1)
    states, raw_actions = trained.from_network(candidates)
    scores = scorer(states.reshape(4 * n, h, obs_dim)).reshape(4, n, -1)
    errors = (((target[:, None] - scores) * mask[:, None]) ** 2).sum(-1)  # (4, N)
    fallen = walker_fallen_observations(states).sum(-1)  # (4, N)
    # The tiny model plans falls in some candidates and not in others.
    assert (fallen.min(axis=1) < fallen.max(axis=1)).any()
    plans = planner.last_plans()
    for row in range(4):
        order = sorted(range(n), key=lambda i: (fallen[row, i], errors[row, i], i))
        np.testing.assert_array_equal(plans.observations[row], states[row, order[0]])
        np.testing.assert_allclose(
            plans.actions[row],
            raw_actions[row, order[:elites]].mean(axis=0),
            rtol=1e-5,
            atol=1e-6,
        )
    assert planner.timings.fallen_plans == int((fallen.min(axis=1) > 0).sum())
    assert planner.timings.all_fallen == int((fallen > 0).all(axis=1).sum())
    # Without the guard the choice is eq. (6) alone, and the counters still count.
    plain = _planner(trained, scorer, n_candidates=n)
    plain.sampler = RecordingSampler(plain.sampler)
    plain.act(observations, target, mask)
    again = plain.sampler.last.numpy().reshape(4, n, h, -1)
    again_states, _ = trained.from_network(again)
    again_fallen = walker_fallen_observations(again_states).sum(-1)
    again_errors = (
        (
            (
                target[:, None]
                - scorer(again_states.reshape(4 * n, h, obs_dim)).reshape(4, n, -1)
            )
            * mask[:, None]
        )
        ** 2
    ).sum(-1)
    picked = again_errors.argmin(axis=1)
    picked[0] = 0
    assert plain.timings.fallen_plans == int((again_fallen[range(4), picked] > 0).sum())


def test_fall_margin_ranks_by_states_near_a_fall(trained, scorer, tiny_planning):
    """With a margin the guard counts the planned states under the stricter
    rule; the counters still count falls by the rule itself."""
    from learning.data.attributes import walker_fallen_observations

    n, margin = 16, 0.3
    planner = _planner(
        trained, scorer, n_candidates=n, fall_guard=True, fall_margin=margin
    )
    planner.sampler = RecordingSampler(planner.sampler)
    observations, target, mask = _situation(tiny_planning, n=4, seed=3)
    planner.act(observations, target, mask)
    h, obs_dim = trained.horizon, trained.obs_dim
    states, _ = trained.from_network(planner.sampler.last.numpy().reshape(4, n, h, -1))
    scores = scorer(states.reshape(4 * n, h, obs_dim)).reshape(4, n, -1)
    errors = (((target[:, None] - scores) * mask[:, None]) ** 2).sum(-1)  # (4, N)
    near = walker_fallen_observations(states, margin=margin).sum(-1)  # (4, N)
    fallen = walker_fallen_observations(states).sum(-1)
    # The margin sees states the rule does not, so the two rankings can differ.
    assert (near > fallen).any()
    plans = planner.last_plans()
    chosen = []
    for row in range(4):
        order = sorted(range(n), key=lambda i: (near[row, i], errors[row, i], i))
        np.testing.assert_array_equal(plans.observations[row], states[row, order[0]])
        chosen.append(order[0])
    assert planner.timings.fallen_plans == int((fallen[range(4), chosen] > 0).sum())
    with pytest.raises(ValueError, match="fall_margin needs fall_guard"):
        dataclasses.replace(FAST, fall_margin=0.2)
    with pytest.raises(ValueError, match=r"fall_margin must lie in \[0, 1\)"):
        dataclasses.replace(FAST, fall_guard=True, fall_margin=1.0)


def test_fall_guard_needs_a_fall_test(trained, scorer, monkeypatch):
    from learning.data.attributes import FALL_TESTS

    monkeypatch.delitem(FALL_TESTS, "hopper")  # a robot without a fall rule
    hopper = dataclasses.replace(trained, env="hopper")
    with pytest.raises(ValueError, match="fall_guard needs a fall test.*'hopper'"):
        AlignDiffPlanner(hopper, scorer, dataclasses.replace(FAST, fall_guard=True))
    AlignDiffPlanner(hopper, scorer, FAST)  # without the guard: no test needed
