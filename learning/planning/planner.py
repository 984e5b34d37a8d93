"""AlignDiff planning (section 4.4, algorithm "AlignDiff planning").

At every decision the planner samples N candidate plans of H steps from the
state it is in, conditioned on the preference (v, m) with classifier-free
guidance, scores each candidate's states with the attribute strength model
zeta and keeps the one closest to what was asked:

    tau* = argmin_tau || (v - zeta(tau)) * m ||^2                          (6)

and executes its first action (actions are read off the plan; there is no
inverse dynamics model). B independent trials are planned together: their
B * N candidates go through the sampler as one batch, so one network forward
pass handles B * N * 2 sequences (conditional and unconditional halves).

Beyond the paper:

* ``actions_per_plan = k > 1`` executes the chosen plan's next k actions
  open loop before planning again (k times fewer sampler calls). A trial
  whose target or mask changes replans at once.
* ``warm_start`` (SDEdit, Meng et al. 2022): the next plan starts from the
  previous chosen plan shifted by the steps executed since (the last step
  repeated to fill the end), noised to step ``t_w = round(warm_start_noise *
  (T - 1))`` by q(x_t | x_0), and denoised from there with
  ``warm_start_steps`` sampler steps (default ``ceil(steps *
  warm_start_noise)``). It keeps consecutive plans coherent for fewer
  network calls; it is skipped for a trial whose preference changed (the old
  plan shows the old behaviour) and for the first plan of a trial.
* A trial whose mask is all zero asks for nothing: its candidates are
  unconditional samples and the first one is taken, unscored.
* ``elites = e > 1`` executes the mean of the actions of the e candidates
  closest to the target (the chosen one among them) instead of the chosen
  plan's own; the states followed stay the chosen plan's. With the inverse
  dynamics action source, each elite's action is the model's for that
  candidate's next planned state, and their mean is executed. A sample carries the
  noise of the behaviour policy's actions (the sampling MPC that made the demo
  data is noisy given the state); the mean of several conditioned samples is
  closer to the action the data would take there, as MPPI averages its
  elite samples. ``benchmarks/plan_diagnosis.py`` measures the action error.
* ``noise_scale = tau < 1`` draws the starting noise from N(0, tau^2 I)
  instead of N(0, I) (for a warm start: the noise added to the previous
  plan), as Diffuser's low-temperature sampling (Janner et al. 2022, which
  scales its reverse-process noise by 0.5). The deterministic samplers then
  land nearer the modes of the conditional distribution: less of the data's
  action noise in the plan, and less diversity among the N candidates.
* ``fall_guard`` ranks the candidates first on how many of their planned
  states are fallen (Walker: torso below 0.6 m or tilted over 60 degrees, the
  test the stride script and ``plan_diagnosis``'s upright check use) and only
  then on (6): a plan that falls is chosen only when every candidate falls,
  and then the one fallen least. About 6% of the demo data's steps are
  fallen, so the model can plan falls, and a target the attribute model
  scores as low torso height can be met best by falling. The elites are the
  e first in the same order. Whether the guard is on or not, the planner
  counts the chosen plans that fall and the decisions where every candidate
  fell (`PlannerTimings`). On the measured Walker run it did not raise the MAE
  area (3 planner seeds, 32 trials: 0.406 against 0.411 unguarded): in about
  40% of the plans every candidate already falls, because the robot is down
  or going down, and a guard can only choose among the plans it is given.
  ``fall_margin = m`` has the guard count the planned states near a fall
  (the rule's thresholds moved m of the way towards upright) instead: on the
  demo planner (tuning seeds 0-3, 32 trials each) m = 0.3 ended fallen in 21
  of 128 trials against 26 unguarded, for an MAE area 0.03 lower, and in
  the playground's 60-s runs it fell from 5 of 7 tuning starts against 2.
* ``physics_check = L`` tries every candidate in the simulator before the
  choice (`learning.planning.physics_check`, Walker): from the state the
  robot is in, each candidate is tracked L control steps by the inverse
  dynamics model, as the planner would act on it, and the candidates are
  ranked first on how many of the simulated states are fallen
  (``physics_margin``: near a fall, as ``fall_margin``; with
  ``physics_alarm`` the near falls count second, and only in decisions where
  that share of the candidates fall in the simulator), then as above;
  with ``physics_retries`` a trial whose every candidate falls there draws
  up to that many more batches without the targets, ranked with the first;
  with ``physics_survivors`` the executed mean leaves out the elites that
  fall in the simulator more than the chosen plan (the next candidates in
  order are taken whatever they do otherwise).
  A plan can look steady and still not be followable: in the data's deep
  squat the walker sinks out of plans that hold it
  (`benchmarks/fall_onset.py`). The check uses the true simulator, which
  the paper's planner and the baselines do not; results name it.

    planner = AlignDiffPlanner(trained, scorer, PlannerSettings(seed=0))
    planner.reset(n_trials=16)
    actions = planner.act(observations, target, mask)   # (16, act_dim)
    plans = planner.last_plans()                          # for drawing
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from learning.common.checkpoints import StoredConfig
from learning.data.attributes import FALL_TESTS
from learning.models.diffusion import TrainedDiffuser
from learning.models.policy import StrengthScorer
from learning.models.samplers import (
    SAMPLERS,
    ClassifierFreeGuidance,
    Inpaint,
    default_guidance,
    make_sampler,
)

ACTION_SOURCES = ("plan", "inverse_dynamics")


@dataclass(frozen=True)
class PlannerSettings(StoredConfig):
    """How the planner samples and chooses; defaults follow the paper (None:
    the paper's value for the env). `PLANNER_PRESETS` names the measured
    settings; a run stores its settings with `to_dict`."""

    n_candidates: int = 256  # N plans sampled per trial and decision
    sampler: str = "ddim"  # "ddim" (the paper) or "dpm" (DPM-Solver++(2M))
    steps: int | None = None  # S network calls per plan; None: per env (`steps_for`)
    spacing: str = "uniform"  # "uniform", "quadratic" or "logsnr" steps
    guidance: float | None = None  # w in eps_u + w (eps_c - eps_u); None: per env
    eta: float = 0.0  # DDIM stochasticity (0: deterministic given the noise)
    actions_per_plan: int = 1  # k actions executed open loop per plan
    warm_start: bool = False  # SDEdit from the previous plan (module docstring)
    warm_start_noise: float = 0.5  # t_w / (T - 1) of the warm start
    warm_start_steps: int | None = None  # None: ceil(steps * warm_start_noise)
    clip_x0: bool = True  # clip x_0 predictions to the data's range
    max_batch: int | None = None  # sequences per network forward (None: all)
    seed: int = 0  # seeds the planner's noise generator
    # "plan": execute the plan's own action (the authors' code); "inverse_dynamics":
    # a = f(current observation, the plan's next state) (learning.models.inverse_dynamics).
    action_source: str = "plan"
    # Actions executed: the mean of the ``elites`` best-scoring candidates'
    # actions (1: the chosen plan's own, as the paper), planned or read off by
    # the inverse dynamics model. See the module docstring.
    elites: int = 1
    # Sampling temperature: the starting Gaussian noise is scaled by this
    # (1: the model's distribution; < 1 pulls the samples towards its modes,
    # as Diffuser's low-temperature sampling). See the module docstring.
    noise_scale: float = 1.0
    # Prefer candidates that do not fall (Walker only). See the module docstring.
    fall_guard: bool = False
    # With the guard: the share of the way the fall rule's thresholds move
    # towards upright for the guard's count (0: the rule itself; 0.2 on Walker:
    # torso under 0.72 m or tilted past 53 degrees), so that it turns away
    # from plans that go near a fall, not only from those that fall.
    fall_margin: float = 0.0
    # Candidates tried in the simulator this many control steps ahead, tracked
    # by the inverse dynamics model, and ranked first on their simulated
    # fallen states (0: not tried; Walker only). See the module docstring.
    physics_check: int = 0
    # With the check: the share of the way the fall rule's thresholds move
    # towards upright for its count, as ``fall_margin`` does for the plans.
    physics_margin: float = 0.0
    # With the margin: the near-fall count ranks a trial's candidates (after
    # their simulated falls, before the attribute error) only in decisions
    # where at least this share of them fall in the simulator, the walker in
    # danger (0: the near-fall count ranks every decision, in place of the
    # fall count). At 0.25 with a margin of 0.3 the demo planner fell as
    # often as without on its tuning trials (10 of 128; README "Demo files").
    physics_alarm: float = 0.0
    # With the check: the elites' actions averaged only over those that fall
    # in the simulator as little as the chosen one (fewer than ``elites``
    # where fewer do), not over the next candidates in order whatever they do.
    physics_survivors: bool = False
    # With the check: where every candidate falls in the simulator, this many
    # more batches of N candidates at most, drawn without the targets (the
    # data's own behaviour), each checked and ranked with the first; the
    # retries stop once one candidate stands. Two retries: the demo planner
    # fell in 12 of its 128 tuning trials against 10 (README "Demo files").
    physics_retries: int = 0

    def steps_for(self, env: str) -> int:
        """S on ``env``: ``steps``, else the paper's (20 DDIM steps on Humanoid,
        10 elsewhere)."""
        if self.steps is not None:
            return self.steps
        return 20 if env == "humanoid" else 10

    def __post_init__(self) -> None:
        if self.action_source not in ACTION_SOURCES:
            raise ValueError(
                f"unknown action_source {self.action_source!r}; valid: "
                f"{', '.join(ACTION_SOURCES)}"
            )
        if self.sampler not in SAMPLERS:
            raise ValueError(
                f"unknown sampler {self.sampler!r}; valid: {', '.join(sorted(SAMPLERS))}"
            )
        for name in ("n_candidates", "steps", "actions_per_plan", "elites"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(
                    f"PlannerSettings.{name} must be >= 1, got {getattr(self, name)}"
                )
        if not 0.0 <= self.fall_margin < 1.0:
            raise ValueError(
                f"PlannerSettings.fall_margin must lie in [0, 1), got {self.fall_margin}"
            )
        if self.physics_check < 0:
            raise ValueError(
                f"PlannerSettings.physics_check must be >= 0, got {self.physics_check}"
            )
        if self.physics_check and self.action_source != "inverse_dynamics":
            raise ValueError(
                "PlannerSettings.physics_check tracks plans with the inverse dynamics "
                'model: it needs action_source="inverse_dynamics"'
            )
        if not 0.0 <= self.physics_margin < 1.0:
            raise ValueError(
                "PlannerSettings.physics_margin must lie in [0, 1), got "
                f"{self.physics_margin}"
            )
        if self.physics_survivors and not self.physics_check:
            raise ValueError(
                "PlannerSettings.physics_survivors needs physics_check > 0"
            )
        if self.physics_margin and not self.physics_check:
            raise ValueError("PlannerSettings.physics_margin needs physics_check > 0")
        if self.physics_retries < 0:
            raise ValueError(
                "PlannerSettings.physics_retries must be >= 0, got "
                f"{self.physics_retries}"
            )
        if self.physics_retries and not self.physics_check:
            raise ValueError("PlannerSettings.physics_retries needs physics_check > 0")
        if not 0.0 <= self.physics_alarm <= 1.0:
            raise ValueError(
                "PlannerSettings.physics_alarm must lie in [0, 1], got "
                f"{self.physics_alarm}"
            )
        if self.physics_alarm and not self.physics_margin:
            raise ValueError("PlannerSettings.physics_alarm needs physics_margin > 0")
        if self.fall_margin and not self.fall_guard:
            raise ValueError("PlannerSettings.fall_margin needs fall_guard=True")
        if not (0.0 < self.noise_scale <= 1.0):
            raise ValueError(
                f"PlannerSettings.noise_scale must lie in (0, 1], got {self.noise_scale}"
            )
        if self.max_batch is not None and self.max_batch < 1:
            raise ValueError(
                f"PlannerSettings.max_batch must be >= 1 or None, got {self.max_batch}"
            )
        if self.warm_start_steps is not None and self.warm_start_steps < 1:
            raise ValueError(
                "PlannerSettings.warm_start_steps must be >= 1 or None, "
                f"got {self.warm_start_steps}"
            )
        if not 0.0 < self.warm_start_noise <= 1.0:
            raise ValueError(
                "PlannerSettings.warm_start_noise must be in (0, 1], "
                f"got {self.warm_start_noise}"
            )
        if self.guidance is not None and not math.isfinite(self.guidance):
            raise ValueError(
                f"PlannerSettings.guidance must be finite, got {self.guidance}"
            )
        if self.sampler != "ddim" and self.eta != 0.0:
            raise ValueError(
                f"eta is a DDIM setting; the {self.sampler} sampler has none"
            )
        # Builds the sampler once to check steps, eta and spacing.
        make_sampler(
            self.sampler, steps=self.steps_for(""), eta=self.eta, spacing=self.spacing
        )


# Named planner settings (PlannerSettings fields over the paper's defaults), as
# the evaluate form offers them. "paper": 256 candidate plans, 10 DDIM steps, a
# new plan every step; on two CPU cores that is about 8 s a decision. "fast":
# the setting benchmarks/plan.py chose, about 150 times as many decisions a
# second for an MAE area 2 % lower on the cpu-demo Walker run. "idm": the
# README's measured runs, no warm start and every action read off the 4 best
# plans' next states by an inverse dynamics model (averaged), and guidance
# w = 1: the conditional model alone. With the authors' w = 3 (and 1.5) the
# demo planner, a 12,000-step CPU-trained diffuser (measured on the earlier
# Walker generator's data), plans gaits it cannot keep: on the playground's
# tuning starts 1 and 2 it fell after 1.2 and 2.7 s (w = 1.5: 11.8 and 0.9 s)
# and stayed up for the 15 s at w = 1 (benchmarks/playground.py --first-start 1
# --starts 2 --seconds 15).
_FAST = {
    "n_candidates": 32,
    "sampler": "dpm",
    "steps": 3,
    "spacing": "logsnr",
    "actions_per_plan": 4,
}
_IDM = {
    **_FAST,
    "warm_start": False,
    "action_source": "inverse_dynamics",
    "elites": 4,
    "guidance": 1.0,
}
PLANNER_PRESETS: dict[str, dict[str, Any]] = {
    "fast": _FAST,
    "idm": _IDM,
    # "idm" with every candidate tried 32 steps in the simulator before the
    # choice (`physics_check`): on the demo planner's tuning trials (seeds
    # 0-3, 32 each) it ended fallen in 10 of 128 against 21, for MAE areas of
    # 0.439 / 0.435 (attribute model / scripts) against 0.434 / 0.427, at 19
    # decisions a second of 32 trials against 28. It plans with the true
    # simulator, which the paper's planner and the baselines do not have.
    "physics": {**_IDM, "physics_check": 32},
    "paper": {},
}


def _pooled(old: np.ndarray, new: np.ndarray, lost: np.ndarray) -> np.ndarray:
    """``old`` (b, N, ...) with ``new`` (l, M, ...) as M more candidates of its
    rows ``lost``; the other rows get copies of their first candidate, which
    rank last where the array is a sort key (the largest value)."""
    fill = np.repeat(old[:, :1], new.shape[1], axis=1)
    if old.ndim == 2:  # a key (b, N): an error or a count
        last = np.inf if old.dtype.kind == "f" else np.iinfo(old.dtype).max
        fill = np.full_like(fill, last)
    fill[lost] = new
    return np.concatenate([old, fill], axis=1)


def planner_preset(name: str) -> PlannerSettings:
    """The `PLANNER_PRESETS` entry ``name`` as settings; ValueError naming the
    presets when there is none."""
    if name not in PLANNER_PRESETS:
        raise ValueError(
            f"unknown planner preset {name!r}; choose one of {sorted(PLANNER_PRESETS)}"
        )
    return PlannerSettings.from_dict(PLANNER_PRESETS[name])


@dataclass
class ChosenPlans:
    """The plan each trial is following, in raw units (for drawing and logs)."""

    observations: np.ndarray  # (B, H, obs_dim) planned states, from where planned
    actions: np.ndarray  # (B, H, act_dim) planned actions
    strengths: np.ndarray  # (B, k) the scorer's strengths of the plan
    error: np.ndarray  # (B,) masked squared error (6) of the plan
    executed: np.ndarray  # (B,) actions of the plan executed so far


@dataclass
class PlannerTimings:
    """Counters since the last `reset_timings` (seconds are wall-clock)."""

    act_calls: int = 0  # calls of `act`
    sampler_calls: int = 0  # batched sampler runs
    plans: int = 0  # trial plans made (a sampler run plans several trials)
    network_forwards: int = 0  # forward passes of the network
    sequences: int = 0  # sequences those passes processed
    act_seconds: float = 0.0
    sampler_seconds: float = 0.0
    scorer_seconds: float = 0.0
    # Plans chosen with a fallen planned state, and plans made where every
    # candidate had one (envs with a fall test only; see the docstring).
    fallen_plans: int = 0
    all_fallen: int = 0
    # With the physics check: candidates simulated, and those that fell there.
    simulated: int = 0
    simulated_falls: int = 0
    # ... and the decisions that ranked by near falls (``physics_alarm``).
    alarms: int = 0
    # ... and the trials' plans that drew more candidates (``physics_retries``).
    retries: int = 0
    history: list[float] = field(default_factory=list)  # seconds of each act call


class AlignDiffPlanner:
    """The AlignDiff planning `Policy` (module docstring)."""

    name = "AlignDiff"

    def __init__(
        self,
        trained: TrainedDiffuser,
        scorer: StrengthScorer,
        settings: PlannerSettings | None = None,
        inverse_dynamics=None,
    ):
        settings = PlannerSettings() if settings is None else settings
        self.inverse_dynamics = inverse_dynamics
        if not isinstance(settings, PlannerSettings):
            raise TypeError(
                f"settings must be PlannerSettings, got {type(settings).__name__}"
            )
        if settings.action_source == "inverse_dynamics" and inverse_dynamics is None:
            raise ValueError(
                'action_source "inverse_dynamics" needs a trained inverse dynamics '
                "model (learning.models.inverse_dynamics)"
            )
        if tuple(scorer.attributes) != tuple(trained.attributes):
            raise ValueError(
                f"the scorer has attributes {tuple(scorer.attributes)}, the "
                f"diffusion model {tuple(trained.attributes)}"
            )
        if settings.actions_per_plan > trained.horizon:
            raise ValueError(
                f"actions_per_plan ({settings.actions_per_plan}) exceeds the plan "
                f"horizon H = {trained.horizon}"
            )
        self._fallen = FALL_TESTS.get(trained.env)
        if settings.fall_guard and self._fallen is None:
            raise ValueError(
                f"fall_guard needs a fall test for the env; {trained.env!r} has "
                f"none (there is one for: {', '.join(sorted(FALL_TESTS))})"
            )
        self.physics = None
        if settings.physics_check:
            from learning.planning.physics_check import PhysicsCheck

            self.physics = PhysicsCheck(
                trained.env,
                inverse_dynamics,
                settings.physics_check,
                threads=torch.get_num_threads(),
            )
        self.trained, self.scorer, self.settings = trained, scorer, settings
        self.env = trained.env
        self.attributes = tuple(trained.attributes)
        self._n_elites = min(settings.elites, settings.n_candidates)
        self.guidance = (
            default_guidance(trained.env)
            if settings.guidance is None
            else settings.guidance
        )
        self.device = trained.device
        steps = settings.steps_for(trained.env)
        self.sampler = make_sampler(
            settings.sampler, steps=steps, eta=settings.eta, spacing=settings.spacing
        )
        warm_steps = settings.warm_start_steps or math.ceil(
            steps * settings.warm_start_noise
        )
        self.warm_sampler = make_sampler(
            settings.sampler,
            steps=warm_steps,
            eta=settings.eta,
            spacing=settings.spacing,
        )
        self.warm_t = round(settings.warm_start_noise * (trained.schedule.n_steps - 1))
        self.x0_bounds = trained.x0_bounds() if settings.clip_x0 else None
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(settings.seed)
        self.timings = PlannerTimings()
        self._labelled = np.asarray(trained.labelled, dtype=bool)
        self._warned_unlabelled = False
        self.reset(0)

    # ------------------------------------------------------------ policy

    def reset(self, n_trials: int) -> None:
        """Start ``n_trials`` trials: forget every plan and preference."""
        if n_trials < 0:
            raise ValueError(f"n_trials must be >= 0, got {n_trials}")
        self.n_trials = int(n_trials)
        h, d = self.trained.horizon, self.trained.config.transition_dim
        k = self.trained.n_attributes
        self._plans = np.zeros((n_trials, h, d), np.float32)  # network units
        self._have_plan = np.zeros(n_trials, bool)
        self._executed = np.zeros(n_trials, np.int64)
        self._target = np.zeros((n_trials, k), np.float32)
        self._mask = np.zeros((n_trials, k), np.float32)
        self._strengths = np.full((n_trials, k), np.nan, np.float32)
        self._error = np.full(n_trials, np.nan, np.float32)
        # The states of the elite candidates (network units), for the inverse
        # dynamics model; the chosen plan's alone when elites = 1.
        self._elite_states = np.zeros(
            (n_trials, self._n_elites, h, self.trained.obs_dim), np.float32
        )
        # Each elite's weight in the executed mean with ``physics_survivors``
        # (0 for those it leaves out); without, the plain mean is taken.
        self._elite_weights = np.full(
            (n_trials, self._n_elites), 1.0 / self._n_elites, np.float32
        )

    def act(
        self, observations: np.ndarray, target: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """Actions (B, act_dim) for observations (B, obs_dim), target and mask (B, k)."""
        clock = time.perf_counter()
        observations, target, mask = self._validate(observations, target, mask)
        if len(observations) != self.n_trials:
            if self.n_trials == 0:
                self.reset(len(observations))
            else:
                raise ValueError(
                    f"act got {len(observations)} rows but {self.n_trials} trials "
                    "are running; call reset(n_trials) first"
                )
        k = self.settings.actions_per_plan
        changed = (target != self._target).any(axis=1) | (mask != self._mask).any(
            axis=1
        )
        replan = ~self._have_plan | (self._executed >= k) | changed
        rows = np.flatnonzero(replan)
        if len(rows):
            warm = (
                self._have_plan[rows] & ~changed[rows]
                if self.settings.warm_start
                else np.zeros(len(rows), bool)
            )
            for group, is_warm in ((rows[~warm], False), (rows[warm], True)):
                if len(group):
                    self._plan(group, observations, target, mask, warm=is_warm)
        obs_dim = self.trained.obs_dim
        steps = self._executed  # (B,) index of the action to execute in each plan
        rows = np.arange(self.n_trials)
        if self.settings.action_source == "inverse_dynamics":
            following = np.minimum(steps + 1, self.trained.horizon - 1)
            e = self._n_elites
            next_states = self.trained.denormalise(
                self._elite_states[rows[:, None], np.arange(e), following[:, None]]
            ).reshape(-1, obs_dim)  # (B * e, obs_dim)
            actions = self.inverse_dynamics.predict(
                np.repeat(observations, e, axis=0), next_states
            )
            actions = actions.reshape(self.n_trials, e, -1)
            if self.settings.physics_survivors:
                actions = (actions * self._elite_weights[:, :, None]).sum(axis=1)
            else:
                actions = actions.mean(axis=1)
        else:
            actions = self._plans[rows, steps, obs_dim:]  # (B, act_dim)
            actions = np.clip(
                actions * self.trained.action_scale,
                self.trained.action_low,
                self.trained.action_high,
            )
        self._executed = self._executed + 1
        elapsed = time.perf_counter() - clock
        self.timings.act_calls += 1
        self.timings.act_seconds += elapsed
        self.timings.history.append(elapsed)
        return actions.astype(np.float32)

    # ------------------------------------------------------------ inspection

    def last_plans(self) -> ChosenPlans:
        """The plans being followed (raw units; rows without a plan are NaN)."""
        observations, actions = self.trained.from_network(self._plans)
        observations[~self._have_plan] = np.nan
        actions[~self._have_plan] = np.nan
        return ChosenPlans(
            observations=observations,
            actions=actions,
            strengths=self._strengths.copy(),
            error=self._error.copy(),
            executed=self._executed.copy(),
        )

    def reset_timings(self) -> None:
        self.timings = PlannerTimings()

    # ------------------------------------------------------------ internals

    def _validate(
        self, observations: np.ndarray, target: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs_dim, k = self.trained.obs_dim, self.trained.n_attributes
        observations = np.asarray(observations, dtype=np.float32)
        target = np.asarray(target, dtype=np.float32)
        mask = np.asarray(mask)
        if observations.ndim != 2:
            raise ValueError(
                f"observations must be (B, obs_dim), got shape {observations.shape}"
            )
        if observations.shape[1] != obs_dim:
            raise ValueError(
                f"observations have {observations.shape[1]} dimensions, the diffusion "
                f"model was trained on {obs_dim} ({self.env})"
            )
        b = len(observations)
        if b == 0:
            raise ValueError("act needs at least one trial (B >= 1)")
        for name, value in (("target", target), ("mask", mask)):
            if value.shape != (b, k):
                raise ValueError(
                    f"{name} must be (B, k) = ({b}, {k}) for attributes "
                    f"{self.attributes}, got {value.shape}"
                )
        if not np.isfinite(observations).all():
            raise ValueError("observations contain NaN or inf")
        if not np.isfinite(target).all() or (target < 0).any() or (target > 1).any():
            raise ValueError(
                f"target strengths must lie in [0, 1], got values in "
                f"[{np.nanmin(target):.3g}, {np.nanmax(target):.3g}]"
            )
        if not np.isin(mask, (0, 1)).all():
            raise ValueError("mask must hold only 0 and 1 (or False and True)")
        mask = mask.astype(np.float32)
        unlabelled = (mask[:, ~self._labelled] > 0).any()
        if unlabelled:
            if not self._warned_unlabelled:
                names = [
                    a
                    for a, ok in zip(self.attributes, self._labelled, strict=True)
                    if not ok
                ]
                warnings.warn(
                    f"attributes {names} had no labels in training; they are "
                    "masked out",
                    stacklevel=3,
                )
                self._warned_unlabelled = True
            mask = mask * self._labelled[None, :]
        return observations, target, mask

    @torch.inference_mode()
    def _sample(
        self,
        rows: np.ndarray,
        observations: np.ndarray,
        target: np.ndarray,
        mask: np.ndarray,
        *,
        warm: bool,
        free: bool = False,
    ) -> np.ndarray:
        """N candidates (b, N, H, D), network units, for trials ``rows``: one
        sampler call; ``free``: not conditioned on the targets (mask cleared)."""
        trained, device = self.trained, self.device
        n, b = self.settings.n_candidates, len(rows)
        h, d = trained.horizon, trained.config.transition_dim
        state = (observations[rows] - trained.obs_mean) / trained.obs_std  # (b, obs)
        state_t = torch.as_tensor(state, device=device).repeat_interleave(
            n, 0
        )  # (bN, obs)
        v = torch.as_tensor(target[rows], device=device).repeat_interleave(
            n, 0
        )  # (bN, k)
        m = torch.as_tensor(mask[rows], device=device).repeat_interleave(
            n, 0
        )  # (bN, k)
        if free:
            m = torch.zeros_like(m)
        noise = torch.randn(
            (b * n, h, d), generator=self.generator, device=device
        )  # (bN, H, D)
        if self.settings.noise_scale != 1.0:
            noise = noise * self.settings.noise_scale
        t_start = None
        sampler = self.sampler
        if warm:
            shifted = self._shifted_plans(rows)  # (b, H, D)
            x0 = torch.as_tensor(shifted, device=device).repeat_interleave(n, 0)
            t_start = self.warm_t
            t = torch.full((b * n,), t_start, dtype=torch.long, device=device)
            noise = trained.schedule.add_noise(x0, t, noise)  # (bN, H, D) at t_w
            sampler = self.warm_sampler
        guided = ClassifierFreeGuidance(
            trained.network, v, m, self.guidance, max_batch=self.settings.max_batch
        )
        clock = time.perf_counter()
        x = sampler.sample(
            guided,
            trained.schedule,
            noise,
            t_start=t_start,
            inpaint=Inpaint(state_t),
            x0_bounds=self.x0_bounds,
            generator=self.generator,
        )  # (bN, H, D)
        timings = self.timings
        timings.sampler_calls += 1
        timings.network_forwards += guided.forwards
        timings.sequences += guided.sequences
        timings.sampler_seconds += time.perf_counter() - clock
        return x.float().cpu().numpy().reshape(b, n, h, d)

    def _judge(
        self,
        rows: np.ndarray,
        observations: np.ndarray,
        target: np.ndarray,
        mask: np.ndarray,
        candidates: np.ndarray,
    ) -> dict[str, Any]:
        """What the choice among candidates (b, N, H, D) of trials ``rows``
        reads: their planned states ``plan_obs`` (raw units), ``scores``, the
        attribute ``error`` (6), their ``fallen`` planned states (None without
        a fall test), the sort ``keys`` (the last the first sorted on) and
        ``down``, their simulated fallen states (None without the check)."""
        b, n, h = candidates.shape[:3]
        obs_dim = self.trained.obs_dim
        plan_obs = self.trained.denormalise(candidates[..., :obs_dim])  # (b, N, H, obs)
        scores = self._score(plan_obs.reshape(b * n, h, obs_dim)).reshape(b, n, -1)
        error = (((target[rows, None, :] - scores) * mask[rows, None, :]) ** 2).sum(-1)
        test = self._fallen
        fallen = (
            None if test is None else test(plan_obs).sum(-1)
        )  # (b, N) fallen planned states of each candidate
        # Candidates best first: by (6), or with the guard by fewest fallen
        # states and then (6). Both sorts are stable, so an "any" row (zero
        # error everywhere) takes its first unconditional sample, or the first
        # of those that fall least.
        keys = [error]
        if self.settings.fall_guard and test is not None and fallen is not None:
            near = fallen
            if self.settings.fall_margin:
                near = test(plan_obs, margin=self.settings.fall_margin).sum(-1)
            keys.append(near)
        down = None
        if self.physics is not None and test is not None:
            simulated = self.physics.track(observations[rows], plan_obs)
            down = test(simulated).sum(-1)  # (b, N) simulated fallen states
            if self.settings.physics_margin:
                near = test(simulated, margin=self.settings.physics_margin).sum(-1)
                alarm = self.settings.physics_alarm
                if alarm:  # near falls count where enough candidates fall
                    danger = (down > 0).mean(axis=1) >= alarm  # (b,)
                    keys += [np.where(danger[:, None], near, 0), down]
                    self.timings.alarms += int(danger.sum())
                else:
                    keys.append(near)
            else:
                keys.append(down)
            self.timings.simulated_falls += int((down > 0).sum())
            self.timings.simulated += down.size
        return {
            "candidates": candidates,
            "plan_obs": plan_obs,
            "scores": scores,
            "error": error,
            "fallen": fallen,
            "keys": keys,
            "down": down,
        }

    def _retry(
        self,
        rows: np.ndarray,
        observations: np.ndarray,
        target: np.ndarray,
        mask: np.ndarray,
        judged: dict[str, Any],
    ) -> dict[str, Any]:
        """``judged`` with ``physics_retries`` more batches of N candidates,
        drawn without the targets, for the trials whose every candidate falls
        in the simulator; the other trials' added places are filled with
        copies that rank last."""
        for _ in range(self.settings.physics_retries):
            down = judged["down"]
            lost = np.flatnonzero((down > 0).all(axis=1))  # (l,) rows of rows
            if not len(lost):
                break
            self.timings.retries += len(lost)
            extra = self._sample(
                rows[lost], observations, target, mask, warm=False, free=True
            )
            more = self._judge(rows[lost], observations, target, mask, extra)
            keys = [
                _pooled(old, new, lost)
                for old, new in zip(judged["keys"], more["keys"], strict=True)
            ]
            judged = {
                name: None if value is None else _pooled(value, more[name], lost)
                for name, value in judged.items()
                if name != "keys"
            }
            judged["keys"] = keys
        return judged

    def _plan(
        self,
        rows: np.ndarray,
        observations: np.ndarray,
        target: np.ndarray,
        mask: np.ndarray,
        *,
        warm: bool,
    ) -> None:
        """New plans for trials ``rows``: N candidates each, one sampler call
        (and one per retry)."""
        b, obs_dim = len(rows), self.trained.obs_dim
        candidates = self._sample(rows, observations, target, mask, warm=warm)
        sampled, retry_sampling = time.perf_counter(), self.timings.sampler_seconds
        judged = self._judge(rows, observations, target, mask, candidates)
        if self.settings.physics_retries and judged["down"] is not None:
            judged = self._retry(rows, observations, target, mask, judged)
            candidates = judged["candidates"]
        scores, error, fallen, keys = (
            judged["scores"],
            judged["error"],
            judged["fallen"],
            judged["keys"],
        )
        if len(keys) > 1:
            order = np.lexsort(tuple(keys), axis=-1)  # (b, N), the last key first
        else:
            order = np.argsort(error, axis=1, kind="stable")  # (b, N)
        choice = order[:, 0]  # (b,)
        picked = np.arange(b)
        plans = candidates[picked, choice]  # (b, H, D)
        best = order[:, : self._n_elites]  # (b, e)
        if self._n_elites > 1:
            plans[:, :, obs_dim:] = candidates[picked[:, None], best, :, obs_dim:].mean(
                1
            )
        if self.settings.action_source == "inverse_dynamics":
            self._elite_states[rows] = candidates[picked[:, None], best, :, :obs_dim]
            weights = np.ones(best.shape, np.float32)
            if self.settings.physics_survivors and self.physics is not None:
                checked = keys[-1]  # (b, N) the physics check's count
                weights = (
                    np.take_along_axis(checked, best, axis=1)
                    == checked[picked, choice][:, None]
                ).astype(np.float32)
            self._elite_weights[rows] = weights / weights.sum(axis=1, keepdims=True)
        self._plans[rows] = plans
        self._strengths[rows] = scores[picked, choice]
        self._error[rows] = error[picked, choice]
        self._have_plan[rows] = True
        self._executed[rows] = 0
        self._target[rows] = target[rows]
        self._mask[rows] = mask[rows]

        timings = self.timings
        if fallen is not None:
            timings.fallen_plans += int((fallen[picked, choice] > 0).sum())
            timings.all_fallen += int((fallen > 0).all(axis=1).sum())
        timings.plans += b
        # The retries' sampling is the sampler's time, not the scorer's.
        retry_sampling = timings.sampler_seconds - retry_sampling
        timings.scorer_seconds += time.perf_counter() - sampled - retry_sampling

    def _shifted_plans(self, rows: np.ndarray) -> np.ndarray:
        """Previous plans (b, H, D) advanced by their executed steps, the last
        step repeated to fill the horizon."""
        h = self.trained.horizon
        index = np.minimum(
            self._executed[rows, None] + np.arange(h)[None, :], h - 1
        )  # (b, H)
        return self._plans[rows[:, None], index]  # (b, H, D)

    def _score(self, plan_observations: np.ndarray) -> np.ndarray:
        scores = np.asarray(self.scorer(plan_observations), dtype=np.float32)
        expected = (len(plan_observations), self.trained.n_attributes)
        if scores.shape != expected:
            raise ValueError(
                f"the scorer returned strengths of shape {scores.shape}, expected {expected}"
            )
        return scores
