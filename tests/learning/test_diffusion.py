"""The AlignDiff diffusion model (`learning.models.diffusion`) and its samplers
(`learning.models.samplers`): the maths pinned on small tensors, training and
checkpoints on the tiny Walker dataset."""

import contextlib
import dataclasses
import math

import numpy as np
import pytest
import torch

from learning.models.diffusion import (
    DIFFUSION_PRESETS,
    AttributeEncoder,
    NoiseSchedule,
    TrajectoryDiT,
    attribute_tokens,
    load_diffuser,
)
from learning.models.samplers import (
    ClassifierFreeGuidance,
    DDIMSampler,
    DPMSolverSampler,
    Inpaint,
    make_sampler,
)
from learning.models.train_diffuser import (
    _Trajectories,
    diffusion_loss,
    learning_rate,
    train_diffuser,
)

# A DiT small enough to train a few dozen steps in seconds on one core.
TINY = dataclasses.replace(
    DIFFUSION_PRESETS["cpu-demo"],
    width=32,
    depth=1,
    n_heads=2,
    attr_width=16,
    batch_size=16,
    lr=3e-3,
    warmup_steps=0,
    steps=40,
    log_every=2,
    eval_every=20,
)
# Sizes for the network tests that need no data.
SIZES = {"obs_dim": 5, "act_dim": 2, "n_attributes": 3, "horizon": 8}
CPU = torch.device("cpu")


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return tmp_path_factory.mktemp("diffuser") / "diffuser.pt"


@pytest.fixture(scope="module")
def trained(tiny_planning, checkpoint):
    return train_diffuser(
        tiny_planning, TINY, seed=0, progress=False, checkpoint_path=checkpoint
    )


@contextlib.contextmanager
def _inputs_seen(network):
    """The x_t (B, H, D) each forward of ``network`` is given, while inside."""
    seen: list[torch.Tensor] = []
    hook = network.input.register_forward_pre_hook(
        lambda module, args: seen.append(args[0].clone())
    )
    try:
        yield seen
    finally:
        hook.remove()


def _inputs(config, batch=3, seed=0):
    """Random x_t, t, strengths and a mixed mask for a network of ``config``."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, config.horizon, config.transition_dim, generator=g)
    t = torch.randint(0, config.n_diffusion_steps, (batch,), generator=g)
    v = torch.rand(batch, config.n_attributes, generator=g)
    m = (torch.rand(batch, config.n_attributes, generator=g) < 0.5).float()
    return x, t, v, m


# ---------------------------------------------------------------- network


def test_attribute_tokens_follow_equation_4():
    n_bins, slack = 10, 1e-6
    strengths = torch.tensor(
        [[0.0, 1.0, 0.55], [0.999, 0.1, 1e-9], [-0.3, 1.7, 0.7]], dtype=torch.float32
    )
    tokens = attribute_tokens(strengths, n_bins, slack)
    # Written out: v = 0 is bin 0 and v = 1 the last bin V - 1 of its attribute.
    assert tokens[0].tolist() == [0, 1 * n_bins + 9, 2 * n_bins + 5]
    assert tokens[1].tolist() == [9, 1 * n_bins + 1, 2 * n_bins + 0]
    assert tokens[2, :2].tolist() == [0, 1 * n_bins + 9]  # clipped to [0, 1 - delta]
    # The formula itself, on random values of every float the tensor holds.
    values = torch.rand(200, 4, generator=torch.Generator().manual_seed(0))
    values[:5] = torch.tensor([0.0, 1.0, 1.0 - 1e-7, 0.5])
    v = values.numpy().astype(np.float64)
    expected = np.floor(np.clip(v, 0.0, 1.0 - slack) * 100) + np.arange(4) * 100
    assert attribute_tokens(values, 100, slack).tolist() == expected.tolist()
    assert attribute_tokens(values, 100, slack).max() == 4 * 100 - 1


def test_zero_mask_encodes_the_same_whatever_the_strengths():
    config = dataclasses.replace(TINY, **SIZES)
    torch.manual_seed(0)
    encoder = AttributeEncoder(config).eval()
    g = torch.Generator().manual_seed(1)
    a, b = torch.rand(4, 3, generator=g), torch.rand(4, 3, generator=g)
    zero = torch.zeros(4, 3)
    assert encoder(a, zero).shape == (4, config.width)
    torch.testing.assert_close(encoder(a, zero), encoder(b, zero), rtol=0, atol=0)
    # All four rows are the one unconditional vector.
    torch.testing.assert_close(encoder(a, zero), encoder(a, zero)[:1].expand(4, -1))
    # A masked attribute's value is ignored; an unmasked one's is not.
    mask = torch.tensor([[1.0, 0.0, 1.0]]).expand(4, 3)
    moved = a.clone()
    moved[:, 1] = 1.0 - a[:, 1]
    torch.testing.assert_close(encoder(a, mask), encoder(moved, mask))
    moved[:, 0] = (a[:, 0] + 0.5) % 1.0
    assert not torch.allclose(encoder(a, mask), encoder(moved, mask))


@pytest.mark.parametrize("positions", ["learned", "sinusoidal"])
def test_fresh_dit_outputs_zero_and_blocks_are_identities(positions):
    """adaLN-Zero (`TrajectoryDiT.initialise`): zero modulation and final layer."""
    config = dataclasses.replace(TINY, positions=positions, depth=2, **SIZES)
    torch.manual_seed(0)
    network = TrajectoryDiT(config).eval()
    x, t, v, m = _inputs(config, batch=3)
    out = network(x, t, v, m)
    assert out.shape == (3, config.horizon, config.transition_dim)
    assert torch.count_nonzero(out) == 0
    h = torch.randn(3, config.horizon, config.width)
    c = network.condition(t, v, m)
    assert c.shape == (3, config.width)
    for block in network.blocks:
        torch.testing.assert_close(block(h, c), h, rtol=0, atol=0)


def test_trained_dit_ignores_strengths_under_a_zero_mask(trained):
    config = trained.config
    x, t, v, _ = _inputs(config, batch=4)
    zero = torch.zeros_like(v)
    with torch.no_grad():
        base = trained.network(x, t, v, zero)
        other = trained.network(x, t, torch.rand_like(v), zero)
        conditional = trained.network(x, t, v, torch.ones_like(v))
    assert base.shape == x.shape and torch.count_nonzero(base) > 0
    torch.testing.assert_close(base, other, rtol=0, atol=0)
    assert not torch.allclose(base, conditional)


# ---------------------------------------------------------------- schedule


@pytest.mark.parametrize("kind", ["cosine", "linear"])
def test_add_noise_matches_the_forward_process(kind):
    schedule = NoiseSchedule(200, kind)
    abar = schedule.alphas_cumprod.numpy()
    assert (np.diff(abar) < 0).all() and 0 < abar[-1] < abar[0] < 1
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(5, 8, 3, generator=g, dtype=torch.float64)
    noise = torch.randn(5, 8, 3, generator=g, dtype=torch.float64)
    t = torch.tensor([0, 1, 57, 150, 199])
    x_t = schedule.add_noise(x0, t, noise)
    a = abar[t.numpy()][:, None, None]
    expected = np.sqrt(a) * x0.numpy() + np.sqrt(1 - a) * noise.numpy()
    np.testing.assert_allclose(x_t.numpy(), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("spacing", ["uniform", "quadratic", "logsnr"])
def test_timesteps_decrease_within_range(spacing):
    schedule = NoiseSchedule(200)
    for start in (None, 199, 100, 3, 0):
        top = 199 if start is None else start
        for n in (1, 2, 3, 10, 50, 200, 500):
            steps = schedule.timesteps(n, start=start, spacing=spacing)
            assert steps[0] == top and all(0 <= s < 200 for s in steps)
            assert all(a > b for a, b in zip(steps, steps[1:], strict=False))
            assert 1 <= len(steps) <= min(n, top + 1)
            if n > 1 and top > 0:
                assert steps[-1] == 0
            if spacing == "uniform":
                assert len(steps) == min(n, top + 1)
    assert schedule.timesteps(200) == list(range(199, -1, -1))


def test_timesteps_reject_bad_arguments():
    schedule = NoiseSchedule(200)
    with pytest.raises(ValueError, match="start must be in"):
        schedule.timesteps(5, start=200)
    with pytest.raises(ValueError, match="must be >= 1"):
        schedule.timesteps(0)
    with pytest.raises(ValueError, match="unknown spacing"):
        schedule.timesteps(5, spacing="cubic")
    with pytest.raises(ValueError, match="unknown schedule"):
        NoiseSchedule(200, "sigmoid")


# ---------------------------------------------------------------- training


def test_training_batch_keeps_the_current_state_clean(tiny_planning, trained):
    data, config = tiny_planning, trained.config
    obs_dim = data.obs_dim
    trajectories = _Trajectories(data, data.action_scale(), config, 0, CPU)
    weights = trajectories.weights  # (H, D)
    assert weights.shape == (data.horizon, data.obs_dim + data.act_dim)
    assert (weights[0, :obs_dim] == 0).all() and weights.sum() == weights.numel() - (
        obs_dim
    )
    batch = trajectories.batch([0, 0, 3], 8)
    again = trajectories.batch([0, 0, 3], 8)  # a step's batch depends on the step only
    for key in batch:
        assert torch.equal(batch[key], again[key]), key
    assert not torch.equal(batch["noise"], trajectories.batch([0, 0, 4], 8)["noise"])

    with _inputs_seen(trained.network) as seen, torch.no_grad():
        loss = diffusion_loss(
            trained.network, trained.schedule, batch, weights, obs_dim
        )
        x_t = seen[0]  # (B, H, D) what the network was given
        predicted = trained.network(x_t, batch["t"], batch["strengths"], batch["mask"])
        shifted = dict(batch, noise=batch["noise"].clone())
        shifted["noise"][:, 0, :obs_dim] += 5.0
        loss_shifted = diffusion_loss(
            trained.network, trained.schedule, shifted, weights, obs_dim
        )
        moved = dict(batch, noise=batch["noise"].clone())
        moved["noise"][:, 1, :obs_dim] += 5.0
        loss_moved = diffusion_loss(
            trained.network, trained.schedule, moved, weights, obs_dim
        )
    x0, noise = batch["x0"], batch["noise"]
    assert torch.equal(x_t[:, 0, :obs_dim], x0[:, 0, :obs_dim])
    noised = trained.schedule.add_noise(x0, batch["t"], noise)
    torch.testing.assert_close(x_t[:, 1:], noised[:, 1:])
    torch.testing.assert_close(x_t[:, 0, obs_dim:], noised[:, 0, obs_dim:])
    # Eq. (2): the mean over every element but the current state.
    keep = torch.ones_like(x0, dtype=torch.bool)
    keep[:, 0, :obs_dim] = False
    expected = ((predicted - noise) ** 2)[keep].mean()
    torch.testing.assert_close(loss, expected)
    # Noise drawn for the current state reaches neither x_t nor the loss.
    assert float(loss_shifted) == float(loss)
    assert float(loss_moved) != float(loss)


def test_condition_noise_moves_only_the_conditioning_state(tiny_planning, trained):
    data, obs_dim = tiny_planning, tiny_planning.obs_dim
    clean = _Trajectories(data, data.action_scale(), trained.config, 0, CPU)
    noisy_config = dataclasses.replace(trained.config, condition_noise=0.5)
    noisy = _Trajectories(data, data.action_scale(), noisy_config, 0, CPU)
    batch, base = noisy.batch([0, 0, 3], 64), clean.batch([0, 0, 3], 64)
    # The same windows, times and noise as without it: only "condition" is new.
    assert "condition" not in base and set(batch) == set(base) | {"condition"}
    for key in base:
        assert torch.equal(batch[key], base[key]), key
    offset = batch["condition"] - batch["x0"][:, 0, :obs_dim]  # (B, obs)
    assert 0.4 < float(offset.std()) < 0.6 and abs(float(offset.mean())) < 0.1
    # The evaluation batch (every attribute unmasked) stays clean.
    assert "condition" not in noisy.batch([0, 1], 8, full_mask=True)

    with _inputs_seen(trained.network) as seen, torch.no_grad():
        loss = diffusion_loss(
            trained.network, trained.schedule, batch, clean.weights, obs_dim
        )
        loss_clean = diffusion_loss(
            trained.network, trained.schedule, base, clean.weights, obs_dim
        )
    x_t, x_t_clean = seen
    # The network sees the perturbed state; every other element is as before.
    assert torch.equal(x_t[:, 0, :obs_dim], batch["condition"])
    assert torch.equal(x_t[:, 1:], x_t_clean[:, 1:])
    assert torch.equal(x_t[:, 0, obs_dim:], x_t_clean[:, 0, obs_dim:])
    assert float(loss) != float(loss_clean)
    with pytest.raises(ValueError, match="condition_noise must be >= 0"):
        dataclasses.replace(trained.config, condition_noise=-0.1)


def test_action_weight_weights_the_executed_actions(tiny_planning, trained):
    data, obs_dim = tiny_planning, tiny_planning.obs_dim
    config = dataclasses.replace(
        trained.config, action_weight=10.0, action_weight_steps=2
    )
    weights = _Trajectories(data, data.action_scale(), config, 0, CPU).weights
    assert (weights[:2, obs_dim:] == 10.0).all()
    assert (weights[0, :obs_dim] == 0).all() and (weights[1, :obs_dim] == 1).all()
    assert (weights[2:] == 1).all()
    # An action error on the first step costs ten times one on a later step.
    # The target is moved by +-d with x_t kept (x0 moved against the noise),
    # so the network's prediction stays and the mean of the two changes is
    # the weight times the target's move squared, whatever the network.
    batch = _Trajectories(data, data.action_scale(), config, 0, CPU).batch([0, 0, 3], 8)
    abar = trained.schedule.alphas_cumprod.to(batch["x0"])[batch["t"]][:, None]
    with torch.no_grad():
        base = diffusion_loss(
            trained.network, trained.schedule, batch, weights, obs_dim
        )
        losses = []
        for step in (0, 3):
            change = 0.0
            for sign in (1.0, -1.0):
                moved = dict(
                    batch, noise=batch["noise"].clone(), x0=batch["x0"].clone()
                )
                moved["noise"][:, step, obs_dim:] += sign * 5.0
                moved["x0"][:, step, obs_dim:] -= (
                    sign * 5.0 * ((1.0 - abar) / abar).sqrt()
                )
                change += float(
                    diffusion_loss(
                        trained.network, trained.schedule, moved, weights, obs_dim
                    )
                    - base
                )
            losses.append(change / 2)
    assert losses[1] > 0
    assert losses[0] == pytest.approx(10 * losses[1], rel=0.01)

    too_long = dataclasses.replace(config, action_weight_steps=data.horizon + 1)
    with pytest.raises(ValueError, match="action_weight_steps .* horizon"):
        _Trajectories(data, data.action_scale(), too_long, 0, CPU)
    with pytest.raises(ValueError, match="action_weight must be > 0"):
        dataclasses.replace(config, action_weight=0.0)


def test_loss_goes_down(trained):
    loss = np.asarray(trained.metrics["loss"])  # (steps / log_every, 2)
    assert loss[:, 0].tolist() == list(range(2, TINY.steps + 1, 2))
    assert np.isfinite(loss[:, 1]).all()
    first, last = loss[:3, 1].mean(), loss[-3:, 1].mean()
    assert last < 0.8 * first, (first, last)
    assert [step for step, _ in trained.metrics["eval_loss"]] == [20, 40]
    assert trained.step == TINY.steps


def test_v_prediction_returns_the_noise_and_trains_on_v(tiny_planning, tmp_path):
    config = dataclasses.replace(TINY, prediction="v", **SIZES)
    torch.manual_seed(0)
    network = TrajectoryDiT(config)
    with torch.no_grad():  # a non-zero last layer, so that v is not 0
        network.final.linear.bias.normal_()
    x, t, v, m = _inputs(config, batch=4, seed=1)
    abar = NoiseSchedule.from_config(config).alphas_cumprod.float()[t][:, None, None]
    with torch.no_grad():
        raw = network.predict(x, t, v, m)
        eps = network(x, t, v, m)
    torch.testing.assert_close(eps, (1 - abar).sqrt() * x + abar.sqrt() * raw)
    # The x_0 a sampler reads off that eps is sqrt(abar) x_t - sqrt(1 - abar) v.
    x0 = (x - (1 - abar).sqrt() * eps) / abar.sqrt()
    torch.testing.assert_close(
        x0, abar.sqrt() * x - (1 - abar).sqrt() * raw, rtol=1e-3, atol=1e-3
    )
    # The weights do not hold the schedule: a v checkpoint is as large as before.
    assert "alphas_cumprod" not in network.state_dict()

    # The loss is the MSE against v = sqrt(abar) eps - sqrt(1 - abar) x_0.
    schedule = NoiseSchedule.from_config(config)
    g = torch.Generator().manual_seed(2)
    x0_data = torch.randn(4, config.horizon, config.transition_dim, generator=g)
    noise = torch.randn(x0_data.shape, generator=g)
    batch = {"x0": x0_data, "t": t, "noise": noise, "strengths": v, "mask": m}
    weights = torch.ones(config.horizon, config.transition_dim)
    weights[0, : config.obs_dim] = 0
    with torch.no_grad():
        loss = diffusion_loss(network, schedule, batch, weights, config.obs_dim)
        x_t = schedule.add_noise(x0_data, t, noise)
        x_t[:, 0, : config.obs_dim] = x0_data[:, 0, : config.obs_dim]
        target = abar.sqrt() * noise - (1 - abar).sqrt() * x0_data
        expected = ((network.predict(x_t, t, v, m) - target) ** 2 * weights).sum()
    torch.testing.assert_close(loss, expected / (weights.sum() * 4))

    trained_v = train_diffuser(
        tiny_planning,
        dataclasses.replace(TINY, prediction="v"),
        seed=0,
        progress=False,
        checkpoint_path=tmp_path / "v.pt",
    )
    curve = np.asarray(trained_v.metrics["loss"])[:, 1]
    assert curve[-3:].mean() < 0.93 * curve[:3].mean()  # v starts lower than eps
    loaded = load_diffuser(tmp_path / "v.pt")
    assert loaded.config.prediction == "v"
    inputs = _inputs(loaded.config, batch=2, seed=4)
    with torch.no_grad():
        torch.testing.assert_close(
            loaded.network(*inputs), trained_v.network(*inputs), rtol=0, atol=0
        )
    with pytest.raises(ValueError, match="prediction must be one of"):
        dataclasses.replace(TINY, prediction="x0")


def test_save_load_round_trip(trained, checkpoint):
    loaded = load_diffuser(checkpoint)
    assert loaded.config == trained.config and loaded.step == trained.step
    assert loaded.attributes == trained.attributes and loaded.version == trained.version
    for name in ("labelled", "obs_mean", "obs_std", "action_scale", "x_low", "x_high"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(trained, name))
    assert not loaded.network.training
    x, t, v, m = _inputs(trained.config, batch=4, seed=3)
    with torch.no_grad():
        expected = trained.network(x, t, v, m)
        torch.testing.assert_close(loaded.network(x, t, v, m), expected, rtol=0, atol=0)
    raw = load_diffuser(checkpoint, weights="model")
    for name, tensor in raw.network.state_dict().items():
        assert torch.equal(tensor, trained.model_state[name]), name
    assert checkpoint.with_suffix(".metrics.json").is_file()


def test_learning_rate_warms_up_then_decays():
    constant = dataclasses.replace(TINY, lr=1.0, warmup_steps=4, steps=24)
    assert [learning_rate(constant, s) for s in (0, 1, 3, 4, 23)] == [
        0.25, 0.5, 1.0, 1.0, 1.0
    ]  # fmt: skip
    cosine = dataclasses.replace(constant, lr_decay="cosine")
    rates = [learning_rate(cosine, s) for s in range(24)]
    assert rates[:4] == [0.25, 0.5, 0.75, 1.0]
    assert rates[4] == 1.0 and rates[14] == pytest.approx(0.5)
    assert (np.diff(rates[4:]) < 0).all()
    assert learning_rate(cosine, 24) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="lr_decay must be one of"):
        dataclasses.replace(TINY, lr_decay="step")


def test_resume_continues_the_step_count(tiny_planning, tmp_path):
    # Dropout on, so the restored RNG state matters too; a warm-up and a
    # cosine decay, so the learning rate must follow the restored step.
    config = dataclasses.replace(
        TINY, dropout=0.1, steps=10, eval_every=5, warmup_steps=2, lr_decay="cosine"
    )
    path = tmp_path / "resumed.pt"
    seen = []

    def record(step, report):
        seen.append(step)
        return step != 6  # stop after 6 steps: the checkpoint is written there

    first = train_diffuser(
        tiny_planning, config, seed=1, progress=False, checkpoint_path=path,
        on_step=record,
    )  # fmt: skip
    assert first.step == 6 and first.metrics["stopped"] and seen == [1, 2, 3, 4, 5, 6]
    assert load_diffuser(path).step == 6
    seen.clear()
    resumed = train_diffuser(
        tiny_planning, config, seed=1, progress=False, checkpoint_path=path,
        on_step=record,
    )  # fmt: skip
    assert seen == [7, 8, 9, 10] and resumed.step == 10
    assert "stopped" not in resumed.metrics
    assert [s for s, _ in resumed.metrics["loss"]] == [2, 4, 6, 8, 10]
    # The same weights as ten uninterrupted steps.
    straight = train_diffuser(tiny_planning, config, seed=1, progress=False)
    for name, tensor in straight.network.state_dict().items():
        torch.testing.assert_close(resumed.network.state_dict()[name], tensor)
    # A finished checkpoint comes back as it is; another seed is refused.
    seen.clear()
    again = train_diffuser(
        tiny_planning, config, seed=1, progress=False, checkpoint_path=path,
        on_step=record,
    )  # fmt: skip
    assert seen == [] and again.step == 10
    with pytest.raises(ValueError, match="seed"):
        train_diffuser(
            tiny_planning, config, seed=2, progress=False, checkpoint_path=path
        )


# ---------------------------------------------------------------- samplers


def _gaussian_eps(schedule, mu, s):
    """The exact eps of data x_0 ~ N(mu, s^2 I): E[x_0 | x_t] in closed form."""
    abar = schedule.alphas_cumprod  # (T,) float64

    def eps(x, t):
        a = abar[t].sqrt().view(-1, 1, 1)
        b = (1 - abar[t]).sqrt().view(-1, 1, 1)
        mean = mu + a * s**2 / (a**2 * s**2 + b**2) * (x - a * mu)  # E[x_0 | x_t]
        return (x - a * mean) / b

    return eps


def test_samplers_solve_the_gaussian_probability_flow_ode():
    """For Gaussian data the ODE's solution is linear: x_0 = mu + (y_T - mu) s /
    sqrt(s^2 + sigma_T^2), y_T = x_T / sqrt(abar_T). DDIM converges to it at
    first order, DPM-Solver++(2M) at second."""
    schedule, mu, s = NoiseSchedule(200), 0.7, 0.5
    eps = _gaussian_eps(schedule, mu, s)
    x = torch.randn(4, 8, 3, generator=torch.Generator().manual_seed(0)).double()
    abar_T = schedule.alphas_cumprod[-1]
    exact = mu + (x / abar_T.sqrt() - mu) * s / (s**2 + schedule.sigmas[-1] ** 2).sqrt()

    def error(sampler):
        return float((sampler.sample(eps, schedule, x) - exact).abs().max())

    ddim = {n: error(DDIMSampler(n)) for n in (40, 80, 200)}
    dpm = {n: error(DPMSolverSampler(n)) for n in (40, 80)}
    assert ddim[200] < 0.02
    assert 0.4 < ddim[80] / ddim[40] < 0.6  # first order
    assert dpm[80] < 0.01 and dpm[80] / dpm[40] < 0.3  # second order
    assert dpm[80] < ddim[80] / 3


@pytest.mark.parametrize("eta", [1.0, 0.5])
def test_stochastic_ddim_samples_the_data_distribution(eta):
    schedule, mu, s = NoiseSchedule(200), 0.7, 0.5
    g = torch.Generator().manual_seed(0)
    x = torch.randn(50, 8, 10, generator=g).double()
    out = DDIMSampler(100, eta=eta).sample(
        _gaussian_eps(schedule, mu, s), schedule, x, generator=g
    )
    assert abs(float(out.mean()) - mu) < 0.03
    assert abs(float(out.std()) - s) < 0.03


def test_ddim_noise_level_follows_step_4():
    """With eps = 0, two DDIM steps kappa = (100, 0) give x / sqrt(abar_100) plus
    sigma_1 z / sqrt(abar_0): the spread of the stochastic part is sigma_1's."""
    schedule = NoiseSchedule(200)
    abar = schedule.alphas_cumprod.tolist()
    x = torch.randn(40, 16, 16, generator=torch.Generator().manual_seed(0)).double()

    def zero_eps(x, t):
        return torch.zeros_like(x)

    def run(eta):
        return DDIMSampler(2, eta=eta).sample(
            zero_eps,
            schedule,
            x,
            t_start=100,
            generator=torch.Generator().manual_seed(1),
        )

    torch.testing.assert_close(run(0.0), x / math.sqrt(abar[100]))
    sigma = math.sqrt((1 - abar[0]) / (1 - abar[100])) * math.sqrt(
        1 - abar[100] / abar[0]
    )
    for eta in (1.0, 0.5):
        spread = float((run(eta) - run(0.0)).std()) * math.sqrt(abar[0])
        assert abs(spread / (eta * sigma) - 1) < 0.03, (eta, spread, sigma)


@pytest.fixture(scope="module")
def guided(trained):
    g = torch.Generator().manual_seed(5)
    v = torch.rand(3, trained.n_attributes, generator=g)
    m = torch.as_tensor(trained.labelled, dtype=torch.float32).expand(3, -1)
    return ClassifierFreeGuidance(trained.network, v, m, 3.0)


def test_guidance_combines_the_two_halves(trained, guided):
    x, t, _, _ = _inputs(trained.config, batch=3, seed=2)
    with torch.no_grad():
        eps_c = trained.network(x, t, guided.strengths, guided.mask)
        eps_u = trained.network(x, t, guided.strengths, torch.zeros_like(guided.mask))
        forwards, sequences = guided.forwards, guided.sequences
        combined = guided(x, t)
        conditional = ClassifierFreeGuidance(
            trained.network, guided.strengths, guided.mask, 1.0
        )
        chunked = ClassifierFreeGuidance(
            trained.network, guided.strengths, guided.mask, 3.0, max_batch=4
        )
        torch.testing.assert_close(conditional(x, t), eps_c)
        torch.testing.assert_close(chunked(x, t), combined)
    torch.testing.assert_close(combined, eps_u + 3.0 * (eps_c - eps_u))
    assert (guided.forwards - forwards, guided.sequences - sequences) == (1, 6)
    assert (conditional.forwards, conditional.sequences) == (1, 3)
    assert (chunked.forwards, chunked.sequences) == (1, 6)


@pytest.mark.parametrize(
    "sampler",
    [DDIMSampler(4), DDIMSampler(4, eta=0.5), DPMSolverSampler(3)],
    ids=["ddim", "ddim-eta", "dpm"],
)
def test_sampler_output_is_finite_inpainted_and_bounded(trained, guided, sampler):
    h, d, obs_dim = trained.horizon, trained.config.transition_dim, trained.obs_dim
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, h, d, generator=g)
    state = torch.randn(3, obs_dim, generator=g) * 3.0  # outside the bounds at times
    x_in = x.clone()
    low, high = trained.x0_bounds()
    with torch.no_grad():
        out = sampler.sample(
            guided,
            trained.schedule,
            x,
            inpaint=Inpaint(state),
            x0_bounds=(low, high),
            generator=g,
        )
        partial = sampler.sample(
            guided, trained.schedule, x, t_start=60, inpaint=Inpaint(state)
        )
    assert out.shape == (3, h, d) and torch.isfinite(out).all()
    assert torch.equal(out[:, 0, :obs_dim], state)
    assert torch.equal(partial[:, 0, :obs_dim], state)
    assert partial.shape == (3, h, d) and torch.isfinite(partial).all()
    assert torch.equal(x, x_in)  # the input is not written to
    rest = out.clone()
    rest[:, 0, :obs_dim] = low[:obs_dim]
    assert (rest >= low).all() and (rest <= high).all()


@pytest.mark.parametrize("sampler", [DDIMSampler(4), DPMSolverSampler(3)])
def test_deterministic_samplers_repeat(trained, guided, sampler):
    x = torch.randn(3, trained.horizon, trained.config.transition_dim)
    with torch.no_grad():
        a = sampler.sample(guided, trained.schedule, x)
        b = sampler.sample(guided, trained.schedule, x)
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_stochastic_ddim_repeats_with_a_seeded_generator(trained, guided):
    sampler = DDIMSampler(4, eta=1.0)
    x = torch.randn(3, trained.horizon, trained.config.transition_dim)

    def run(seed):
        with torch.no_grad():
            return sampler.sample(
                guided,
                trained.schedule,
                x,
                generator=torch.Generator().manual_seed(seed),
            )

    torch.testing.assert_close(run(0), run(0), rtol=0, atol=0)
    assert not torch.allclose(run(0), run(1))


def test_sampler_settings_are_checked():
    with pytest.raises(ValueError, match="unknown sampler"):
        make_sampler("euler", steps=3)
    with pytest.raises(ValueError, match="eta must be 0"):
        make_sampler("dpm", steps=3, eta=0.5)
    with pytest.raises(ValueError, match=">= 1 step"):
        make_sampler("ddim", steps=0)
    with pytest.raises(ValueError, match=">= 1 step"):
        make_sampler("dpm", steps=0)
    with pytest.raises(ValueError, match=r"eta must be in \[0, 1\]"):
        DDIMSampler(3, eta=1.5)
    with pytest.raises(ValueError, match="spacing"):
        make_sampler("ddim", steps=3, spacing="cubic")
    with pytest.raises(ValueError, match="spacing"):
        make_sampler("dpm", steps=3, spacing="cubic")
    assert math.isclose(make_sampler("ddim", steps=3, eta=0.3).eta, 0.3)
