"""Robustness of AlignDiff (paper, "Robustness" and the noisy-dataset table).

Two kinds of variation, each trained and evaluated as its own AlignDiff run
by `learning.evaluation.experiment.run_experiment`:

* noisy data: a share of the dataset's steps is replaced by episodes of
  uniformly random actions (same start postures as the generator's episodes,
  same episode length), so the data volume stays the same and only its
  quality drops. The random episodes come after the kept ones and
  ``metadata["random_episodes_from"]`` names the first, so the trials of
  every variant start from the same kind of (behaviour) states;
* fewer or more labels: the attribute model is trained on 500 / 2,000 /
  10,000 synthetic labels instead of the run's count.

    rows = run_robustness("walker.h5", "runs/robust", ExperimentSpec())
    # [{"setting": "20% random", "asm": 0.41, "script": 0.38, ...}, ...]

Each variant keeps its own folder (``out_dir/<slug>/``), so an interrupted
run resumes where it stopped; ``robustness.json`` and ``robustness.png`` sum
them up.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from learning.common.atomic import atomic_path
from learning.data.datasets import (
    BehaviourData,
    concatenate,
    episode_bounds,
    first_steps,
    load_dataset,
    save_dataset,
)


@dataclass(frozen=True)
class Variant:
    """One robustness setting: what changes against the base run."""

    setting: str  # shown in the table and plot
    random_share: float = 0.0  # share of steps replaced by random episodes
    labels: int | None = None  # synthetic labels for the attribute model
    spec_overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def slug(self) -> str:
        return re.sub(r"[^a-z0-9]+", "-", self.setting.lower()).strip("-")


# The paper's settings.
VARIANTS: tuple[Variant, ...] = (
    Variant("20% random", random_share=0.2),
    Variant("50% random", random_share=0.5),
    Variant("500 labels", labels=500),
    Variant("2,000 labels", labels=2000),
    Variant("10,000 labels", labels=10_000),
)


def random_episodes(
    env_name: str,
    n_steps: int,
    *,
    episode_steps: int,
    seed: int,
    progress: bool = False,
) -> BehaviourData:
    """``n_steps`` steps of uniformly random actions in episodes of
    ``episode_steps`` (the last one shorter), recorded as the generator does."""
    from learning.data.envs import make_env
    from learning.data.generate import initial_state

    if n_steps < 1 or episode_steps < 1:
        raise ValueError(
            f"n_steps and episode_steps must be >= 1, got {n_steps}, {episode_steps}"
        )
    rng = np.random.default_rng(seed)
    parts = []
    left = n_steps
    index = 0
    bar = tqdm(total=n_steps, desc="random episodes", unit="step", disable=not progress)
    while left > 0:
        steps = min(episode_steps, left)
        episode_seed = int(rng.integers(2**31))
        env = make_env(env_name, seed=episode_seed)
        observation = initial_state(env, episode_seed)
        rows: dict[str, np.ndarray] = {
            "observations": np.zeros((steps, env.obs_dim), np.float32),
            "actions": np.zeros((steps, env.act_dim), np.float32),
            "rewards": np.zeros(steps, np.float32),
            "qpos": np.zeros((steps, env.nq)),
            "qvel": np.zeros((steps, env.nv)),
        }
        recorded = steps
        for t in range(steps):
            qpos, qvel = env.state()
            action = rng.uniform(env.action_low, env.action_high).astype(np.float32)
            rows["observations"][t] = observation
            rows["actions"][t] = action
            rows["qpos"][t] = qpos
            rows["qvel"][t] = qvel
            observation, reward, done = env.step(action)
            rows["rewards"][t] = reward
            if done:  # a diverged simulation ends the episode early
                recorded = max(t, 1)
                break
        rows = {key: value[:recorded] for key, value in rows.items()}
        timeouts = np.zeros(recorded, bool)
        timeouts[-1] = True
        parts.append(
            BehaviourData(
                **rows,
                terminals=np.zeros(recorded, bool),
                timeouts=timeouts,
                episode_ids=np.full(recorded, index, np.int32),
                metadata={
                    "env": env_name,
                    "generator": "uniform random actions",
                    "seed": episode_seed,
                    "control_timestep": env.control_timestep,
                },
            )
        )
        left -= recorded
        index += 1
        bar.update(recorded)
    bar.close()
    return concatenate(parts)


def mixed_dataset(
    data: BehaviourData, share: float, *, seed: int = 0, progress: bool = False
) -> BehaviourData:
    """``data`` with its last episodes (about ``share`` of the steps) replaced
    by random-action episodes of the same length; see the module docstring."""
    if not 0.0 < share < 1.0:
        raise ValueError(f"random share must be in (0, 1), got {share}")
    bounds = episode_bounds(data)
    lengths = [end - start for start, end in bounds]
    keep_steps = data.n_steps * (1.0 - share)
    kept, total = 0, 0
    while kept < len(bounds) and total + lengths[kept] <= keep_steps:
        total += lengths[kept]
        kept += 1
    if kept == 0:
        raise ValueError(
            f"a random share of {share} leaves no whole episode of the dataset"
        )
    end = bounds[kept - 1][1]
    kept_part = first_steps(data, end)
    episode_steps = int(np.median(lengths))
    noise = random_episodes(
        data.env,
        data.n_steps - total,
        episode_steps=episode_steps,
        seed=seed,
        progress=progress,
    )
    mixed = concatenate([kept_part, noise])
    mixed.metadata.update(
        {
            "random_share": round((data.n_steps - total) / data.n_steps, 4),
            "random_episodes_from": kept,
            "control_timestep": data.metadata.get("control_timestep"),
        }
    )
    return mixed


def run_robustness(
    dataset_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    spec=None,
    *,
    variants: Sequence[Variant] = VARIANTS,
    base_results: dict | None = None,
    progress: bool = True,
    on_progress: Callable[[float, str], bool | None] | None = None,
) -> list[dict]:
    """Train and evaluate AlignDiff once per variant; rows of areas.

    ``spec`` (an `ExperimentSpec`, default the cpu-demo one) is the base: only
    AlignDiff is trained, without the switching and covering runs.
    ``base_results`` (a finished run's results.json) adds the unchanged
    setting as the first row, named "dataset".
    """
    from learning.evaluation.experiment import ExperimentSpec, run_experiment
    from learning.evaluation.plots import plot_robustness

    spec = ExperimentSpec() if spec is None else spec
    spec = dataclasses.replace(
        spec, algorithms=("AlignDiff",), switching=False, covering=()
    )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    if base_results is not None:
        row = next(r for r in base_results["table"] if r["algorithm"] == "AlignDiff")
        rows.append(
            {
                "setting": "dataset",
                "asm": row["asm_mean"],
                "asm_std": row["asm_std"],
                "script": row["script_mean"],
                "script_std": row["script_std"],
            }
        )
    data = None
    for number, variant in enumerate(variants):
        folder = out_dir / variant.slug
        folder.mkdir(parents=True, exist_ok=True)
        path = Path(dataset_path)
        if variant.random_share:
            path = folder / "dataset.h5"
            if not path.exists():
                if data is None:
                    data = load_dataset(dataset_path)
                save_dataset(
                    path,
                    mixed_dataset(
                        data,
                        variant.random_share,
                        seed=spec.train_seed,
                        progress=progress,
                    ),
                )
        variant_spec = dataclasses.replace(
            spec,
            **({"labels": variant.labels} if variant.labels else {}),
            **variant.spec_overrides,
        )

        def report(share: float, text: str, number=number, variant=variant):
            if on_progress is None:
                return None
            return on_progress(
                (number + share) / len(variants), f"{variant.setting}: {text}"
            )

        results = run_experiment(
            path, folder, variant_spec, progress=progress, on_progress=report
        )
        row = results["table"][0]
        rows.append(
            {
                "setting": variant.setting,
                "asm": row["asm_mean"],
                "asm_std": row["asm_std"],
                "script": row["script_mean"],
                "script_std": row["script_std"],
                "labels": variant_spec.labels,
                "random_share": variant.random_share,
            }
        )
    with atomic_path(out_dir / "robustness.json") as tmp:
        tmp.write_text(json.dumps(rows, indent=2))
    plot_robustness(rows, out_dir / "robustness.png")
    return rows
