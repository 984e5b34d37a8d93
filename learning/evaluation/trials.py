"""Evaluating attribute-conditioned policies in the simulator (section 5).

Matching (RQ1), the MAE curve: a trial starts from a random dataset state with
a random target and mask (`PlanningData.random_preferences`), runs the policy
for ``T`` steps and compares the strengths the trajectory exhibits with the
target over the asked-for attributes:

    MAE = sum_i m_i |v_i - v_targ,i| / sum_i m_i

The curve gives, for log-spaced thresholds from 1 down to 0.01, the share of
trials whose MAE lies below the threshold; its area is the mean of the curve
over the thresholds (1 when every trial is within 0.01 of its target).

The authors' area (their ``plot.py``), reported beside ours: 100 thresholds,
x_j = exp(-4.6 j / 89) for j = 0..89 (1 down to 0.01) and then 10 evenly
spaced from 0.01 down to 0 (0.01 itself twice, as theirs), and

    area_authors = (1 / 100) sum_j  #{trials i : min_s MAE_i,s < x_j} / n

where MAE_i,s is trial i's MAE over its segment s. For Walker a trial's best
segment counts (their three 50-step segments; here the judged ``H``-step
windows, `MatchingResult.segment_maes`); elsewhere the trial's one MAE (their
one segment). On the same MAEs their thresholds, denser near 0, give a lower
area than ours (`mae_area_authors`).

Exhibited strengths come from a *judge*, applied to the non-overlapping
``H``-step windows after the first ``settle`` steps (the time a policy gets to
leave the behaviour of its initial state) and averaged over them:

- `ASMJudge`: the attribute strength model, normalised like the dataset's
  labels (the paper's evaluation). AlignDiff ranks its candidates with the same
  model, so this judge can be flattered by trajectories the model misreads.
- `ScriptJudge`: the physics script of each attribute (metres per second,
  metres) mapped to [0, 1] by quantile matching against the dataset: a script
  value at the q-th quantile of the dataset windows' script values maps to the
  q-th quantile of their strength labels. It measures the motion itself and
  cannot be gamed; attributes without a script (humanness) are not judged.

Switching (RQ2) and covering (RQ3) reuse the same rollouts: `switching_run`
changes targets during one long run, `covering_run` records the actual
attribute against uniformly drawn targets.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from learning.data.attributes import FALL_TESTS, get_attribute, segment_attributes
from learning.data.datasets import BehaviourData
from learning.data.envs import make_env
from learning.data.quantities import env_spec
from learning.models.policy import PlanningData, Policy, StrengthScorer

# T per environment: five planning horizons for Walker (4 s at 40 Hz), four
# for Hopper and Humanoid (100-step horizons).
DEFAULT_TRIAL_STEPS = {"walker": 192, "hopper": 500, "humanoid": 500}
N_THRESHOLDS = 50
# Robots on which the authors' area counts a trial's best segment (module docstring).
AUTHORS_BEST_SEGMENT = ("walker",)


def mae_thresholds(n: int = N_THRESHOLDS) -> np.ndarray:
    """Log-spaced MAE thresholds from 1 down to 0.01 (n,)."""
    return np.logspace(0.0, -2.0, n)


def mae_curve(maes: np.ndarray, thresholds: np.ndarray | None = None) -> np.ndarray:
    """Share of trials with MAE below each threshold (n,); NaN MAEs are dropped."""
    thresholds = mae_thresholds() if thresholds is None else thresholds
    maes = np.asarray(maes, dtype=np.float64)
    maes = maes[np.isfinite(maes)]
    if len(maes) == 0:
        return np.full(len(thresholds), np.nan)
    return (maes[None, :] < np.asarray(thresholds)[:, None]).mean(axis=1)


def mae_area(maes: np.ndarray, thresholds: np.ndarray | None = None) -> float:
    """The area enclosed by the MAE curve: its mean over the thresholds."""
    return float(np.mean(mae_curve(maes, thresholds)))


def authors_thresholds() -> np.ndarray:
    """The authors' 100 MAE thresholds (module docstring), 1 down to 0."""
    logs = np.exp(np.linspace(0.0, -4.6, 90))
    return np.concatenate([logs, np.linspace(logs[-1], 0.0, 10)])


def mae_area_authors(maes: np.ndarray) -> float:
    """The authors' area (module docstring) of ``maes``: (trials,), or
    (trials, segments) where a trial's best (lowest) segment MAE counts.
    Unjudged (NaN) segments are skipped; a trial with none is dropped."""
    maes = np.asarray(maes, dtype=np.float64)
    if maes.ndim == 2:
        judged = np.isfinite(maes).any(axis=1)
        best = np.full(len(maes), np.nan)
        best[judged] = np.nanmin(maes[judged], axis=1)
        maes = best
    elif maes.ndim != 1:
        raise ValueError(
            f"maes must be (trials,) or (trials, segments), got shape {maes.shape}"
        )
    return float(np.mean(mae_curve(maes, authors_thresholds())))


def masked_mae(
    exhibited: np.ndarray, target: np.ndarray, mask: np.ndarray
) -> np.ndarray:
    """Per-trial MAE (B,) over attributes with mask 1 and a finite judgement.

    A trial none of whose asked-for attributes could be judged gets NaN.
    """
    exhibited = np.asarray(exhibited, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool) & np.isfinite(exhibited)
    error = np.where(mask, np.abs(np.nan_to_num(exhibited) - target), 0.0)
    count = mask.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, error.sum(axis=1) / count, np.nan)


def window_maes(
    strengths: np.ndarray, target: np.ndarray, mask: np.ndarray
) -> np.ndarray:
    """Per-window MAE (B, W) of judged strengths (B, W, k), as `masked_mae`."""
    strengths = np.asarray(strengths, dtype=np.float64)
    b, w, k = strengths.shape
    flat = masked_mae(
        strengths.reshape(b * w, k),
        np.repeat(target, w, axis=0),
        np.repeat(mask, w, axis=0),
    )
    return flat.reshape(b, w)


# ---------------------------------------------------------------- judges


class ASMJudge:
    """Strengths of state windows by the attribute model (`ASMScorer`)."""

    name = "asm"

    def __init__(self, scorer: StrengthScorer, labelled: np.ndarray):
        self.scorer = scorer
        self.attributes = tuple(scorer.attributes)
        self.judged = np.asarray(labelled, dtype=bool)  # (k,)

    def window_strengths(self, rollouts: Rollouts, starts: np.ndarray, length: int):
        """(B, W, k) strengths of the windows ``starts`` (W,) of every trial."""
        steps = starts[:, None] + np.arange(length)[None, :]  # (W, L)
        windows = rollouts.observations[:, steps]  # (B, W, L, obs_dim)
        b, w = windows.shape[:2]
        flat = windows.reshape(b * w, length, -1)
        strengths = np.asarray(self.scorer(flat), dtype=np.float64)
        strengths = strengths.reshape(b, w, -1)
        return np.where(self.judged[None, None, :], strengths, np.nan)


class ScriptJudge:
    """Script values of windows, quantile-matched to the strength labels."""

    name = "script"

    def __init__(
        self,
        data: BehaviourData,
        planning: PlanningData,
        *,
        max_windows: int = 4000,
        seed: int = 0,
        n_quantiles: int = 201,
    ):
        if data.env != planning.env:
            raise ValueError(
                f"dataset env {data.env!r} differs from the planning data's "
                f"{planning.env!r}"
            )
        self.env = data.env
        self.attributes = planning.attributes
        self.horizon = planning.horizon
        self.dt = env_spec(data.env).control_dt
        self.scripted = np.array(
            [get_attribute(data.env, name).has_script for name in self.attributes]
        )
        self.judged = self.scripted & planning.labelled
        rng = np.random.default_rng(seed)
        ids = rng.choice(
            planning.n_windows,
            size=min(max_windows, planning.n_windows),
            replace=False,
        )
        steps = planning.window_steps(ids)  # (W, H)
        raw = self._script_values(data.qpos[steps], data.qvel[steps])  # (W, k)
        levels = np.linspace(0.0, 1.0, n_quantiles)
        self._script_q = np.full((len(self.attributes), n_quantiles), np.nan)
        self._strength_q = np.full((len(self.attributes), n_quantiles), np.nan)
        for i in np.flatnonzero(self.judged):
            self._script_q[i] = np.quantile(raw[:, i], levels)
            self._strength_q[i] = np.quantile(planning.strengths[ids, i], levels)
        # Per attribute the dataset's script value range, for plots.
        self.dataset_values = raw  # (W, k) physical units, NaN when unscripted
        self.dataset_strengths = planning.strengths[ids]  # (W, k)

    def _script_values(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Physical script values (N, k) of windows (N, L, nq|nv); NaN unscripted."""
        values = np.full((len(qpos), len(self.attributes)), np.nan)
        for n in range(len(qpos)):
            row = segment_attributes(self.env, qpos[n], qvel[n], self.dt)
            for i, name in enumerate(self.attributes):
                if name in row:
                    values[n, i] = row[name]
        return values

    def to_strength(self, values: np.ndarray) -> np.ndarray:
        """Physical values (..., k) to [0, 1] by the quantile map; NaN unjudged."""
        values = np.asarray(values, dtype=np.float64)
        out = np.full(values.shape, np.nan)
        for i in np.flatnonzero(self.judged):
            xs = self._script_q[i]
            # Ties in xs (a flat stretch of the distribution) are fine for
            # np.interp, which needs them non-decreasing only.
            out[..., i] = np.interp(values[..., i], xs, self._strength_q[i])
        return out

    def window_values(self, rollouts: Rollouts, starts: np.ndarray, length: int):
        """(B, W, k) physical script values of the windows of every trial."""
        steps = starts[:, None] + np.arange(length)[None, :]  # (W, L)
        b, w = rollouts.qpos.shape[0], len(starts)
        qpos = rollouts.qpos[:, steps].reshape(b * w, length, -1)
        qvel = rollouts.qvel[:, steps].reshape(b * w, length, -1)
        return self._script_values(qpos, qvel).reshape(b, w, -1)

    def window_strengths(self, rollouts: Rollouts, starts: np.ndarray, length: int):
        return self.to_strength(self.window_values(rollouts, starts, length))


Judge = ASMJudge | ScriptJudge


# ---------------------------------------------------------------- rollouts


@dataclass
class Rollouts:
    """Batched trials: row b is trial b; step 0 is the initial state."""

    observations: np.ndarray  # (B, T+1, obs_dim) float32
    qpos: np.ndarray  # (B, T+1, nq)
    qvel: np.ndarray  # (B, T+1, nv)
    actions: np.ndarray  # (B, T, act_dim)
    targets: np.ndarray  # (B, T, k) the target in force at each step
    masks: np.ndarray  # (B, T, k)
    diverged: np.ndarray  # (B,) bool: the simulation failed, the rest is frozen
    policy_seconds: float  # wall time inside policy.act
    decisions: int  # policy.act calls times trials

    @property
    def n_steps(self) -> int:
        return int(self.actions.shape[1])

    @property
    def decisions_per_second(self) -> float:
        return self.decisions / max(self.policy_seconds, 1e-9)


def initial_states(
    data: BehaviourData, rng: np.random.Generator, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of ``n`` random dataset steps: the trials' start states.

    A dataset mixed with random-action episodes (`learning.evaluation.robustness`)
    names the first of them in ``metadata["random_episodes_from"]``; trials
    start only in the episodes before it, so every variant of a robustness
    run is tested from the same kind of states.
    """
    if not data.renderable:
        raise ValueError("the dataset stores no joint states; trials cannot start")
    first_random = data.metadata.get("random_episodes_from")
    if first_random is None:
        steps = rng.integers(0, data.n_steps, size=n)
    else:
        eligible = np.flatnonzero(data.episode_ids < int(first_random))
        steps = eligible[rng.integers(0, len(eligible), size=n)]
    return data.qpos[steps].copy(), data.qvel[steps].copy()


def rollout(
    policy: Policy,
    env: str,
    qpos0: np.ndarray,
    qvel0: np.ndarray,
    targets: np.ndarray,
    masks: np.ndarray,
    *,
    progress: bool = False,
    on_step: Callable[[int, int], None] | None = None,
    desc: str = "rollout",
) -> Rollouts:
    """Run ``policy`` on B trials in lock-step for T steps.

    ``targets``/``masks`` are (B, k) for a fixed preference or (B, T, k) for
    one that changes over time. ``on_step(done, total)`` is called after every
    step.
    """
    qpos0 = np.asarray(qpos0, dtype=np.float64)
    b = len(qpos0)
    targets = np.asarray(targets, dtype=np.float32)
    masks = np.asarray(masks, dtype=np.float32)
    if targets.ndim != 3 or masks.shape != targets.shape or targets.shape[0] != b:
        raise ValueError(
            f"targets and masks must both be (B={b}, T, k), got {targets.shape} "
            f"and {masks.shape}"
        )
    steps = targets.shape[1]
    envs = [make_env(env) for _ in range(b)]
    first = np.stack([e.set_state(qpos0[i], qvel0[i]) for i, e in enumerate(envs)])
    observations = np.zeros((b, steps + 1, first.shape[1]), np.float32)
    qpos = np.zeros((b, steps + 1, envs[0].nq))
    qvel = np.zeros((b, steps + 1, envs[0].nv))
    actions = np.zeros((b, steps, envs[0].act_dim), np.float32)
    observations[:, 0] = first
    for i, e in enumerate(envs):
        qpos[i, 0], qvel[i, 0] = e.state()
    diverged = np.zeros(b, bool)
    policy.reset(b)
    policy_seconds = 0.0
    for t in tqdm(range(steps), desc=desc, unit="step", disable=not progress):
        started = time.perf_counter()
        action = policy.act(observations[:, t], targets[:, t], masks[:, t])
        policy_seconds += time.perf_counter() - started
        actions[:, t] = action
        for i, e in enumerate(envs):
            if diverged[i]:
                observations[i, t + 1] = observations[i, t]
                qpos[i, t + 1], qvel[i, t + 1] = qpos[i, t], qvel[i, t]
                continue
            obs, _, done = e.step(action[i])
            if done or not np.all(np.isfinite(obs)):
                diverged[i] = True
                observations[i, t + 1] = observations[i, t]
                qpos[i, t + 1], qvel[i, t + 1] = qpos[i, t], qvel[i, t]
                continue
            observations[i, t + 1] = obs
            qpos[i, t + 1], qvel[i, t + 1] = e.state()
        if on_step is not None:
            on_step(t + 1, steps)
    return Rollouts(
        observations=observations,
        qpos=qpos,
        qvel=qvel,
        actions=actions,
        targets=targets,
        masks=masks,
        diverged=diverged,
        policy_seconds=policy_seconds,
        decisions=steps * b,
    )


def judged_windows(n_steps: int, horizon: int, settle: int) -> np.ndarray:
    """Starts of the non-overlapping H-windows inside steps [settle, n_steps]."""
    starts = np.arange(settle, n_steps + 2 - horizon, horizon)
    if len(starts) == 0:
        raise ValueError(
            f"a run of {n_steps} steps settling for {settle} holds no "
            f"{horizon}-step window to judge"
        )
    return starts


def window_strengths(
    rollouts: Rollouts, judge: Judge, *, horizon: int, settle: int
) -> np.ndarray:
    """Judged strengths (B, W, k) of the windows after ``settle`` steps."""
    starts = judged_windows(rollouts.n_steps, horizon, settle)
    return judge.window_strengths(rollouts, starts, horizon)


def exhibited_strengths(
    rollouts: Rollouts, judge: Judge, *, horizon: int, settle: int
) -> np.ndarray:
    """Mean judged strength (B, k) over the windows after ``settle`` steps."""
    return _nanmean(
        window_strengths(rollouts, judge, horizon=horizon, settle=settle), axis=1
    )


def _nanmean(values: np.ndarray, axis: int) -> np.ndarray:
    """np.nanmean without its warning for all-NaN columns (unjudged ones)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=axis)


# ---------------------------------------------------------------- matching


@dataclass(frozen=True)
class MatchingSettings:
    n_trials: int = 64  # trials per seed
    steps: int | None = None  # T; None: DEFAULT_TRIAL_STEPS of the env
    settle: int | None = None  # steps not judged; None: one horizon
    batch: int = 32  # trials run in lock-step


@dataclass
class MatchingResult:
    """One policy's matching trials for one seed, under every judge."""

    seed: int
    targets: np.ndarray  # (n, k)
    masks: np.ndarray  # (n, k)
    exhibited: dict[str, np.ndarray]  # judge name -> (n, k)
    maes: dict[str, np.ndarray]  # judge name -> (n,)
    decisions_per_second: float
    diverged_share: float
    seconds: float
    # trials whose last state is fallen (FALL_TESTS); None: no rule for the env
    fallen_share: float | None = None
    # (n,) the first step at which each trial's state is fallen, -1 where it
    # never is, and (n,) whether its last state is; empty without a rule
    fell_at: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    ended_fallen: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    # judge name -> (n, W): the MAE of each judged window of each trial
    segment_maes: dict[str, np.ndarray] = field(default_factory=dict)
    # the authors' count: each trial's best window (AUTHORS_BEST_SEGMENT envs)
    best_segment: bool = False
    areas: dict[str, float] = field(default_factory=dict)
    areas_authors: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.areas = {name: mae_area(m) for name, m in self.maes.items()}
        self.areas_authors = {
            name: mae_area_authors(self.segment_maes[name] if self.best_segment else m)
            for name, m in self.maes.items()
            if not self.best_segment or name in self.segment_maes
        }


def matching_trials(
    policy: Policy,
    data: BehaviourData,
    planning: PlanningData,
    judges: Sequence[Judge],
    settings: MatchingSettings = MatchingSettings(),
    *,
    seed: int = 0,
    progress: bool = False,
    on_step: Callable[[int, int], None] | None = None,
) -> MatchingResult:
    """The MAE trials of ``policy`` (see the module docstring)."""
    started = time.perf_counter()
    steps = settings.steps or DEFAULT_TRIAL_STEPS.get(
        planning.env, 5 * planning.horizon
    )
    settle = planning.horizon if settings.settle is None else settings.settle
    judged_windows(steps, planning.horizon, settle)  # fail before running
    rng = np.random.default_rng(seed)
    qpos0, qvel0 = initial_states(data, rng, settings.n_trials)
    targets, masks = planning.random_preferences(rng, settings.n_trials)
    windows: dict[str, list[np.ndarray]] = {judge.name: [] for judge in judges}
    policy_seconds, decisions, diverged = 0.0, 0, 0
    fell_at: list[np.ndarray] = []
    ended_fallen: list[np.ndarray] = []
    fall_test = FALL_TESTS.get(planning.env)
    total = settings.n_trials * steps
    done_before = 0
    for first in range(0, settings.n_trials, settings.batch):
        rows = slice(first, min(first + settings.batch, settings.n_trials))
        n = rows.stop - rows.start

        def batch_step(done: int, _total: int, base: int = done_before, n=n) -> None:
            if on_step is not None:
                on_step(base + done * n, total)

        runs = rollout(
            policy,
            planning.env,
            qpos0[rows],
            qvel0[rows],
            np.repeat(targets[rows, None, :], steps, axis=1),
            np.repeat(masks[rows, None, :], steps, axis=1),
            progress=progress,
            on_step=batch_step,
            desc=f"{policy.name} trials {rows.start}-{rows.stop}",
        )
        done_before += n * steps
        policy_seconds += runs.policy_seconds
        decisions += runs.decisions
        diverged += int(runs.diverged.sum())
        if fall_test is not None:
            down = fall_test(runs.observations)  # (n, T + 1)
            fell_at.append(np.where(down.any(axis=1), down.argmax(axis=1), -1))
            ended_fallen.append(down[:, -1])
        for judge in judges:
            windows[judge.name].append(
                window_strengths(runs, judge, horizon=planning.horizon, settle=settle)
            )
    by_window = {name: np.concatenate(parts) for name, parts in windows.items()}
    first_fallen = np.concatenate(fell_at) if fell_at else np.zeros(0, np.int64)
    ended = np.concatenate(ended_fallen) if ended_fallen else np.zeros(0, bool)
    exhibited_all = {
        name: _nanmean(values, axis=1) for name, values in by_window.items()
    }
    return MatchingResult(
        seed=seed,
        targets=targets,
        masks=masks,
        exhibited=exhibited_all,
        maes={
            name: masked_mae(values, targets, masks)
            for name, values in exhibited_all.items()
        },
        segment_maes={
            name: window_maes(values, targets, masks)
            for name, values in by_window.items()
        },
        best_segment=planning.env in AUTHORS_BEST_SEGMENT,
        decisions_per_second=decisions / max(policy_seconds, 1e-9),
        diverged_share=diverged / settings.n_trials,
        seconds=time.perf_counter() - started,
        fallen_share=(
            None if fall_test is None else int(ended.sum()) / settings.n_trials
        ),
        fell_at=first_fallen,
        ended_fallen=ended,
    )


# ---------------------------------------------------------------- switching


# The paper's tracking run: 800 steps, targets changed at 0, 200, 400, 600.
SWITCH_STEPS = 800
SWITCH_EVERY = 200
SWITCH_ATTRIBUTES = ("speed", "torso_height")
SWITCH_TARGETS = ((0.3, 0.8), (0.8, 0.8), (0.8, 0.3), (0.3, 0.3))


@dataclass
class SwitchingResult:
    attributes: tuple[str, ...]  # the tracked attributes
    targets: np.ndarray  # (T, a) target strength per step
    actual: np.ndarray  # (T, a) script judge over the window ending at each step
    actual_physical: np.ndarray  # (T, a) the same in the script's units
    units: tuple[str, ...]


def switching_run(
    policy: Policy,
    data: BehaviourData,
    planning: PlanningData,
    judge: ScriptJudge,
    *,
    attributes: Sequence[str] = SWITCH_ATTRIBUTES,
    schedule: Sequence[Sequence[float]] = SWITCH_TARGETS,
    steps: int = SWITCH_STEPS,
    change_every: int = SWITCH_EVERY,
    seed: int = 0,
    progress: bool = False,
    on_step: Callable[[int, int], None] | None = None,
) -> SwitchingResult:
    """One run from one dataset state, targets switched every ``change_every``."""
    index = [planning.attributes.index(name) for name in attributes]
    k = planning.n_attributes
    targets = np.zeros((1, steps, k), np.float32)
    masks = np.zeros((1, steps, k), np.float32)
    for t in range(steps):
        values = schedule[min(t // change_every, len(schedule) - 1)]
        targets[0, t, index] = values
        masks[0, t, index] = 1.0
    qpos0, qvel0 = initial_states(data, np.random.default_rng(seed), 1)
    runs = rollout(
        policy,
        planning.env,
        qpos0,
        qvel0,
        targets,
        masks,
        progress=progress,
        on_step=on_step,
        desc=f"{policy.name} switching",
    )
    h = planning.horizon
    # The window ending at step t (shorter at the start of the run).
    physical = np.full((steps, len(index)), np.nan)
    for end in range(1, steps + 1):
        start = max(0, end - h)
        row = segment_attributes(
            planning.env,
            runs.qpos[0, start : end + 1],
            runs.qvel[0, start : end + 1],
            judge.dt,
        )
        physical[end - 1] = [row[name] for name in attributes]
    full = np.full((steps, k), np.nan)
    full[:, index] = physical
    actual = judge.to_strength(full)[:, index]
    return SwitchingResult(
        attributes=tuple(attributes),
        targets=targets[0][:, index],
        actual=actual,
        actual_physical=physical,
        units=tuple(get_attribute(planning.env, name).unit for name in attributes),
    )


# ---------------------------------------------------------------- covering


@dataclass
class CoveringResult:
    attribute: str
    unit: str
    targets: np.ndarray  # (n,) target strength v
    actual: np.ndarray  # (n,) actual attribute u, in the script's units
    dataset_strengths: np.ndarray  # (W,) the dataset windows' labels
    dataset_actual: np.ndarray  # (W,) their script values


def covering_run(
    policy: Policy,
    data: BehaviourData,
    planning: PlanningData,
    judge: ScriptJudge,
    *,
    attribute: str = "speed",
    n_trials: int = 64,
    steps: int | None = None,
    batch: int = 32,
    seed: int = 0,
    progress: bool = False,
    on_step: Callable[[int, int], None] | None = None,
) -> CoveringResult:
    """Actual attribute u against uniform targets v (only ``attribute`` asked)."""
    i = planning.attributes.index(attribute)
    if not judge.scripted[i]:
        raise ValueError(f"attribute {attribute!r} has no script to measure it")
    steps = steps or DEFAULT_TRIAL_STEPS.get(planning.env, 5 * planning.horizon)
    rng = np.random.default_rng(seed)
    qpos0, qvel0 = initial_states(data, rng, n_trials)
    v = rng.random(n_trials).astype(np.float32)
    actual = []
    settle = planning.horizon
    for first in range(0, n_trials, batch):
        rows = slice(first, min(first + batch, n_trials))
        n = rows.stop - rows.start
        targets = np.zeros((n, steps, planning.n_attributes), np.float32)
        masks = np.zeros_like(targets)
        targets[:, :, i] = v[rows, None]
        masks[:, :, i] = 1.0
        runs = rollout(
            policy,
            planning.env,
            qpos0[rows],
            qvel0[rows],
            targets,
            masks,
            progress=progress,
            on_step=on_step,
            desc=f"{policy.name} covering {attribute}",
        )
        starts = judged_windows(steps, planning.horizon, settle)
        values = judge.window_values(runs, starts, planning.horizon)  # (n, W, k)
        actual.append(_nanmean(values[:, :, i], axis=1))
    return CoveringResult(
        attribute=attribute,
        unit=get_attribute(planning.env, attribute).unit,
        targets=v,
        actual=np.concatenate(actual),
        dataset_strengths=judge.dataset_strengths[:, i],
        dataset_actual=judge.dataset_values[:, i],
    )


def covering_histogram(
    targets: np.ndarray,
    actual: np.ndarray,
    *,
    bins: int = 10,
    actual_range: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's P_ij(u, v): shares of (u, v) in K x K cells (appendix G).

    Returns (P (K, K) rows u cells, columns v cells; u edges; v edges).
    """
    actual = np.asarray(actual, dtype=np.float64)
    keep = np.isfinite(actual)
    targets, actual = np.asarray(targets)[keep], actual[keep]
    if actual_range is None:
        actual_range = (float(actual.min()), float(actual.max()))
    counts, u_edges, v_edges = np.histogram2d(
        actual, targets, bins=bins, range=[actual_range, (0.0, 1.0)]
    )
    return counts / max(len(actual), 1), u_edges, v_edges
