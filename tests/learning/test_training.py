"""The shared training loop (`learning.common.training`)."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch import nn

from learning.common.checkpoints import StoredConfig, torch_rng_state
from learning.common.training import ema_update, resume_run, run_steps

CPU = torch.device("cpu")


def _run(total=10, **kwargs):
    draws, saved, reports = [], [], []

    def train_step(i):
        draws.append(float(torch.rand(())))
        return {"loss": float(i)}

    outcome = run_steps(
        train_step,
        step=kwargs.pop("step", 0),
        total_steps=total,
        metrics=kwargs.pop("metrics", {}),
        device=CPU,
        seed=kwargs.pop("seed", 0),
        desc="test",
        save=lambda done, rng: saved.append(done),
        on_step=lambda done, report: reports.append((done, report)) or None,
        progress=False,
        **kwargs,
    )
    return outcome, draws, saved, reports


def test_steps_run_under_their_own_generator_and_checkpoint_on_schedule():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    metrics: dict = {}
    outcome, draws, saved, reports = _run(metrics=metrics, checkpoint_every=4)
    assert torch.equal(torch.get_rng_state(), before)  # the caller's is untouched
    assert outcome == (10, False)
    assert saved == [4, 8, 10]
    assert [done for done, _ in reports] == list(range(1, 11))
    assert reports[-1][1] == {"loss": 9.0, "steps": 10}
    assert metrics["train_seconds"] > 0 and metrics["steps_per_second"] > 0
    assert _run()[1] == draws  # the same seed draws the same
    assert _run(seed=1)[1] != draws


def test_a_run_resumed_from_its_generator_state_draws_on_the_same():
    _, whole, _, _ = _run(total=6)
    states = []

    def keep(done, rng):
        states.append(rng)

    first_draws: list[float] = []
    run_steps(
        lambda i: first_draws.append(float(torch.rand(()))) or {"loss": 0.0},
        step=0,
        total_steps=3,
        metrics={},
        device=CPU,
        seed=0,
        desc="test",
        save=keep,
        progress=False,
    )
    _, rest, _, _ = _run(total=6, step=3, rng_state=states[-1])
    assert first_draws + rest == whole


def test_on_step_returning_false_stops_and_saves():
    metrics: dict = {}
    saved = []
    outcome = run_steps(
        lambda i: {"loss": 1.0},
        step=0,
        total_steps=100,
        metrics=metrics,
        device=CPU,
        seed=0,
        desc="test",
        finish=lambda done: saved.append(("finish", done)),
        save=lambda done, rng: saved.append(("save", done)),
        on_step=lambda done, report: done < 5,
        progress=False,
    )
    assert outcome == (5, True)
    assert saved == [("finish", 5), ("save", 5)]
    assert metrics["stopped"] is True


def test_after_step_adds_to_the_report():
    reports = []
    run_steps(
        lambda i: {"loss": 2.0},
        step=0,
        total_steps=4,
        metrics={},
        device=CPU,
        seed=0,
        desc="test",
        after_step=lambda done, figures, last: {"eval": 1.0} if last else {},
        on_step=lambda done, report: reports.append(report) or None,
        progress=False,
    )
    assert reports[0] == {"loss": 2.0, "steps": 4}
    assert reports[-1] == {"loss": 2.0, "steps": 4, "eval": 1.0}


def test_checkpoint_every_must_be_positive():
    with pytest.raises(ValueError, match="checkpoint_every must be >= 1, got 0"):
        _run(checkpoint_every=0)


def test_ema_update_moves_towards_the_model():
    model, ema = nn.Linear(2, 1), nn.Linear(2, 1)
    with torch.no_grad():
        for p in model.parameters():
            p.fill_(1.0)
        for p in ema.parameters():
            p.fill_(0.0)
    ema_update(ema, model, 0.75)
    assert all(torch.allclose(p, torch.full_like(p, 0.25)) for p in ema.parameters())


@dataclasses.dataclass(frozen=True)
class _Config(StoredConfig):
    width: int = 4
    steps: int = 10


def test_resume_run_loads_the_run_and_names_what_differs(tmp_path):
    stored_model = nn.Linear(2, 1)
    stored = {
        "config": _Config().to_dict(),
        "seed": 0,
        "step": 3,
        "metrics": {"loss": [[3, 0.5]], "stopped": True},
        "model": stored_model.state_dict(),
        "optimizer": None,
        "rng": None,
    }
    model = nn.Linear(2, 1)
    resume = dict(
        path=tmp_path / "x.pt",
        checkpoint=stored,
        stored_fingerprint="a",
        modules={"model": model},
        optimizer=torch.optim.SGD(model.parameters(), lr=0.1),
    )
    # A longer run continues the same checkpoint.
    step, metrics, rng = resume_run(
        **resume, config=_Config(steps=20), seed=0, fingerprint="a"
    )
    assert (step, metrics, rng) == (3, {"loss": [[3, 0.5]]}, None)
    assert torch.equal(model.weight, stored_model.weight)
    with pytest.raises(ValueError, match="differs"):
        resume_run(**resume, config=_Config(width=8), seed=0, fingerprint="a")
    with pytest.raises(ValueError, match="seed 0, not 1"):
        resume_run(**resume, config=_Config(), seed=1, fingerprint="a")
    with pytest.raises(ValueError, match="different data"):
        resume_run(**resume, config=_Config(), seed=0, fingerprint="b")
    assert torch_rng_state(CPU)["torch"].dtype == torch.uint8


@dataclasses.dataclass(frozen=True)
class _SizedConfig(StoredConfig):
    width: int = 4
    obs_dim: int | None = None


def test_with_sizes_fills_what_is_unknown_and_refuses_a_contradiction():
    filled = _SizedConfig().with_sizes(obs_dim=7)
    assert filled == _SizedConfig(obs_dim=7)
    assert filled.with_sizes(obs_dim=7) == filled
    with pytest.raises(
        ValueError, match="_SizedConfig.obs_dim is 7 but the data has 9"
    ):
        filled.with_sizes(obs_dim=9)
