"""Samplers for the trajectory noise predictor, and classifier-free guidance.

Every sampler has one interface: it receives a noise model ``eps(x_t, t)``
(a callable, usually `ClassifierFreeGuidance` around a `TrajectoryDiT`), the
`NoiseSchedule` and a starting point, and returns clean trajectories. It
never owns the network. After every step (and before every network call) it
writes the known current state back into the plan (`Inpaint`), so the network
always sees the state clean, as in training.

* `DDIMSampler`: the paper's sampler (eq. 5) over a subsequence kappa of S of
  the T steps; eta = 0 (default) is deterministic.
* `DPMSolverSampler`: DPM-Solver++(2M) (Lu et al. 2022), a second-order
  multistep solver of the probability-flow ODE in data prediction, on the
  same eps model. In terms of sigma = sqrt((1 - abar) / abar) and
  lambda = -log sigma it is exactly k-diffusion's ``sample_dpmpp_2m`` for a
  discrete eps model; here it only visits grid steps, so no interpolation
  of t is needed. Good plans in 3 to 5 network calls.

Both clip their x_0 predictions to optional per-dimension bounds
(`TrainedDiffuser.x0_bounds`): at the last step of the cosine schedule
abar is about 6e-8, and without the bounds an eps error there is multiplied
by 1/sqrt(abar) in x_0.

Classifier-free guidance (`ClassifierFreeGuidance`) uses the convention

    eps~ = eps_u + w (eps_c - eps_u)

(w = 1: the conditional model, w = 0: the unconditional one). The paper writes
(1 + w') eps_c - w' eps_u, i.e. w = 1 + w'. Defaults per environment are the
authors' evaluation script's (`DEFAULT_GUIDANCE`: Hopper 2, Walker 3,
Humanoid 3, in this convention).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from learning.models.diffusion import NoiseSchedule, TrajectoryDiT

EpsModel = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""eps(x_t (B, H, D), t (B,) int64) -> predicted noise (B, H, D)."""

# The step spacings `NoiseSchedule.timesteps` knows.
SPACINGS = ("uniform", "quadratic", "logsnr")

# eps_u + w (eps_c - eps_u); the authors' eval.py: w = 2 on Hopper, 3 otherwise.
DEFAULT_GUIDANCE: dict[str, float] = {"hopper": 2.0, "walker": 3.0, "humanoid": 3.0}


def default_guidance(env: str) -> float:
    """The guidance scale w used for ``env`` unless asked otherwise."""
    if env not in DEFAULT_GUIDANCE:
        raise ValueError(
            f"no default guidance scale for env {env!r}; known: "
            f"{', '.join(sorted(DEFAULT_GUIDANCE))}"
        )
    return DEFAULT_GUIDANCE[env]


# ---------------------------------------------------------------- guidance


class ClassifierFreeGuidance:
    """eps~(x_t, t) for B plans, each with its own strengths and mask (B, k).

    The conditional and unconditional halves go through the network in one
    batched forward pass of 2B sequences (the unconditional half has an
    all-zero mask, which is exactly the unconditional model). With w = 1 only
    the conditional half and with w = 0 only the unconditional half is run.
    ``max_batch`` splits a forward pass into chunks of at most that many
    sequences to bound memory (None: one pass). ``forwards`` counts network
    calls, ``sequences`` the sequences they processed.
    """

    def __init__(
        self,
        network: TrajectoryDiT,
        strengths: torch.Tensor,
        mask: torch.Tensor,
        scale: float,
        *,
        max_batch: int | None = None,
    ):
        if strengths.shape != mask.shape or strengths.dim() != 2:
            raise ValueError(
                f"strengths and mask must both be (B, k), got {tuple(strengths.shape)} "
                f"and {tuple(mask.shape)}"
            )
        if not math.isfinite(scale):
            raise ValueError(f"guidance scale must be finite, got {scale}")
        if max_batch is not None and max_batch < 1:
            raise ValueError(f"max_batch must be >= 1 or None, got {max_batch}")
        self.network, self.scale, self.max_batch = network, float(scale), max_batch
        self.strengths = strengths  # (B, k)
        self.mask = mask.to(strengths.dtype)  # (B, k)
        self.forwards = 0
        self.sequences = 0

    def _network(
        self, x: torch.Tensor, t: torch.Tensor, v: torch.Tensor, m: torch.Tensor
    ) -> torch.Tensor:
        self.forwards += 1
        self.sequences += len(x)
        if self.max_batch is None or len(x) <= self.max_batch:
            return self.network(x, t, v, m)
        parts = [
            self.network(x[i : i + self.max_batch], t[i : i + self.max_batch],
                         v[i : i + self.max_batch], m[i : i + self.max_batch])
            for i in range(0, len(x), self.max_batch)
        ]  # fmt: skip
        return torch.cat(parts)

    def __call__(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        b = len(x)
        if self.scale == 1.0:
            return self._network(x, t, self.strengths, self.mask)  # (B, H, D)
        if self.scale == 0.0:
            return self._network(x, t, self.strengths, torch.zeros_like(self.mask))
        eps = self._network(
            torch.cat([x, x]),  # (2B, H, D)
            torch.cat([t, t]),  # (2B,)
            torch.cat([self.strengths, self.strengths]),  # (2B, k)
            torch.cat([self.mask, torch.zeros_like(self.mask)]),  # (2B, k)
        )  # (2B, H, D)
        eps_c, eps_u = eps[:b], eps[b:]  # (B, H, D) each
        return eps_u + self.scale * (eps_c - eps_u)  # (B, H, D)


# ---------------------------------------------------------------- inpainting


@dataclass(frozen=True)
class Inpaint:
    """Known values written into every plan: the current state at step 0."""

    state: torch.Tensor  # (B, obs_dim) in network units

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        x = x.clone()
        x[:, 0, : self.state.shape[-1]] = self.state  # (B, H, D)
        return x


# ---------------------------------------------------------------- samplers


class Sampler(abc.ABC):
    """Turns noisy trajectories at step ``t_start`` into clean ones."""

    name: str
    steps: int  # network evaluations (S) for a start at T - 1
    spacing: str

    def sample(
        self,
        eps_model: EpsModel,
        schedule: NoiseSchedule,
        x: torch.Tensor,
        *,
        t_start: int | None = None,
        inpaint: Inpaint | None = None,
        x0_bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Clean trajectories (B, H, D) from ``x`` (B, H, D) ~ q(x_{t_start} | .).

        ``t_start`` None means T - 1: ``x`` is pure noise N(0, I). ``inpaint``
        writes the known states into every iterate and the result; ``x0_bounds``
        clips every x_0 prediction.
        """
        fix = inpaint or _identity
        visits = schedule.timesteps(self.steps, start=t_start, spacing=self.spacing)
        abar = schedule.alphas_cumprod.tolist()  # (T,) float64
        steps = _Steps(eps_model, visits, abar, fix, x0_bounds, generator)
        return fix(self._denoise(x, steps))

    @abc.abstractmethod
    def _denoise(self, x: torch.Tensor, steps: _Steps) -> torch.Tensor:
        """The clean trajectories from ``x`` at ``steps.visits[0]``."""


@dataclass(frozen=True)
class _Steps:
    """What one `Sampler.sample` call visits and with what."""

    eps_model: EpsModel
    visits: list[int]  # the steps visited, t_start first
    abar: list[float]  # (T,) alphas_cumprod
    fix: Callable[[torch.Tensor], torch.Tensor]  # inpainting (or identity)
    x0_bounds: tuple[torch.Tensor, torch.Tensor] | None
    generator: torch.Generator | None

    def x0(self, x: torch.Tensor, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(x_0 prediction, eps) of the network at step ``t``."""
        t_batch = torch.full((len(x),), t, dtype=torch.long, device=x.device)
        return _predict_x0(x, self.eps_model(x, t_batch), self.abar[t], self.x0_bounds)


def _predict_x0(
    x: torch.Tensor,
    eps: torch.Tensor,
    abar: float,
    bounds: tuple[torch.Tensor, torch.Tensor] | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """x_0 = (x_t - sqrt(1 - abar) eps) / sqrt(abar), clipped to ``bounds``;
    eps re-derived from the clipped x_0 so the pair stays consistent."""
    x0 = (x - math.sqrt(1 - abar) * eps) / math.sqrt(abar)  # (B, H, D)
    if bounds is None:
        return x0, eps
    x0 = torch.maximum(torch.minimum(x0, bounds[1]), bounds[0])  # (B, H, D)
    eps = (x - math.sqrt(abar) * x0) / math.sqrt(1 - abar)  # (B, H, D)
    return x0, eps


def _identity(x: torch.Tensor) -> torch.Tensor:
    return x


def _check_spacing(spacing: str) -> None:
    if spacing not in SPACINGS:
        raise ValueError(
            f"unknown spacing {spacing!r}; valid: {', '.join(map(repr, SPACINGS))}"
        )


class DDIMSampler(Sampler):
    """DDIM (Song et al. 2021) over S steps kappa_S > ... > kappa_1, the paper's eq. (5).

    With abar the schedule's alphas_cumprod (the paper's xi):

    1. write the current state into x_{kappa_i};
    2. eps~ = eps_model(x_{kappa_i}, kappa_i);
    3. x0^ = (x_{kappa_i} - sqrt(1 - abar_{kappa_i}) eps~) / sqrt(abar_{kappa_i})
       (clipped to the bounds, eps~ re-derived from it);
    4. sigma_i = eta sqrt((1 - abar_{kappa_{i-1}}) / (1 - abar_{kappa_i}))
                     sqrt(1 - abar_{kappa_i} / abar_{kappa_{i-1}});
    5. x_{kappa_{i-1}} = sqrt(abar_{kappa_{i-1}}) x0^
                         + sqrt(1 - abar_{kappa_{i-1}} - sigma_i^2) eps~ + sigma_i z,
       z ~ N(0, I), with abar_{kappa_0} = 1 (the last step returns x0^).

    eta = 0 is deterministic; eta = 1 with S = T is DDPM's ancestral sampler.
    """

    name = "ddim"

    def __init__(self, steps: int = 10, *, eta: float = 0.0, spacing: str = "uniform"):
        if steps < 1:
            raise ValueError(f"DDIM needs >= 1 step, got {steps}")
        if not 0.0 <= eta <= 1.0:
            raise ValueError(f"DDIM eta must be in [0, 1], got {eta}")
        _check_spacing(spacing)
        self.steps, self.eta, self.spacing = int(steps), float(eta), spacing

    def _denoise(self, x: torch.Tensor, steps: _Steps) -> torch.Tensor:
        kappa, abar = steps.visits, steps.abar
        for i, t in enumerate(kappa):
            x = steps.fix(x)  # step 1
            x0, eps = steps.x0(x, t)  # steps 2 and 3
            abar_prev = abar[kappa[i + 1]] if i + 1 < len(kappa) else 1.0
            sigma = (
                self.eta
                * math.sqrt((1 - abar_prev) / (1 - abar[t]))
                * math.sqrt(1 - abar[t] / abar_prev)
            )  # step 4
            x = (
                math.sqrt(abar_prev) * x0
                + math.sqrt(max(1 - abar_prev - sigma**2, 0.0)) * eps
            )  # step 5, (B, H, D)
            if sigma > 0:
                z = torch.randn(
                    x.shape, generator=steps.generator, device=x.device, dtype=x.dtype
                )
                x = x + sigma * z
        return x


class DPMSolverSampler(Sampler):
    """DPM-Solver++(2M) (Lu et al. 2022) on a discrete eps model, S network calls.

    At the visited steps t_0 = t_start > t_1 > ... > t_{S-1} (default spacing:
    uniform in t, as DDIM) let alpha_i = sqrt(abar_{t_i}),
    s_i = sqrt(1 - abar_{t_i}), lambda_i = log(alpha_i / s_i) = -log sigma_i:

    1. write the current state into x_i;
    2. D_i = x0^(x_i, t_i) = (x_i - s_i eps(x_i, t_i)) / alpha_i (clipped);
    3. h_i = lambda_{i+1} - lambda_i; first step: D = D_i; later, with
       r_i = h_{i-1} / h_i, the second-order multistep correction
           D = (1 + 1 / (2 r_i)) D_i - 1 / (2 r_i) D_{i-1};
    4. x_{i+1} = (s_{i+1} / s_i) x_i - alpha_{i+1} (exp(-h_i) - 1) D
       (k-diffusion's x' = (sigma'/sigma) x - expm1(-h) D in the VE variables
       x / alpha);
    5. after the last call (sigma_{S} = 0) the plan is D_{S-1}.
    """

    name = "dpm"

    def __init__(self, steps: int = 3, *, spacing: str = "uniform"):
        if steps < 1:
            raise ValueError(f"DPM-Solver needs >= 1 step, got {steps}")
        _check_spacing(spacing)
        self.steps, self.spacing = int(steps), spacing

    def _denoise(self, x: torch.Tensor, steps: _Steps) -> torch.Tensor:
        visits, abar = steps.visits, steps.abar
        alpha = [math.sqrt(abar[t]) for t in visits]
        s = [math.sqrt(1 - abar[t]) for t in visits]
        lam = [math.log(a / b) for a, b in zip(alpha, s, strict=True)]
        previous: torch.Tensor | None = None
        x0 = x
        for i, t in enumerate(visits):
            x = steps.fix(x)  # step 1
            x0, _ = steps.x0(x, t)  # step 2
            if i + 1 == len(visits):
                break  # step 5
            h = lam[i + 1] - lam[i]  # step 3
            if previous is None:
                d = x0
            else:
                r = (lam[i] - lam[i - 1]) / h
                d = (1 + 1 / (2 * r)) * x0 - (1 / (2 * r)) * previous
            x = (s[i + 1] / s[i]) * x - alpha[i + 1] * math.expm1(-h) * d  # step 4
            previous = x0
        return x0


SAMPLERS: dict[str, type[Sampler]] = {
    "ddim": DDIMSampler,
    "dpm": DPMSolverSampler,
}


def make_sampler(
    name: str, *, steps: int, eta: float = 0.0, spacing: str = "uniform"
) -> Sampler:
    """The sampler called ``name`` ("ddim" or "dpm") with ``steps`` network calls."""
    if name == "ddim":
        return DDIMSampler(steps, eta=eta, spacing=spacing)
    if name == "dpm":
        if eta != 0.0:
            raise ValueError(
                "the DPM-Solver++(2M) sampler is deterministic: eta must be 0"
            )
        return DPMSolverSampler(steps, spacing=spacing)
    raise ValueError(f"unknown sampler {name!r}; valid: {', '.join(sorted(SAMPLERS))}")
