"""One evaluation run end to end: labels, attribute model, planners, trials, plots.

`run_experiment` takes a behaviour dataset and an `ExperimentSpec` and writes
everything into one run folder, resuming whatever an interrupted run left:

============================  ===============================================
``asm/asm.pt``                the attribute strength model (synthetic labels,
                              or the one given)
``strengths.h5``              the dataset's windows relabelled by it
``models/<name>/``            one checkpoint folder per algorithm
``models_from.json``          only in a run that evaluates another run's
                              trained models (`reuse_trained`): whose
``results.json``              every figure: areas per judge and seed, curves,
                              decisions per second, switching and covering data
``table.md``                  the areas as algorithms x judges, mean ± std
``mae_curves.png``, ``switching.png``, ``covering_<attribute>.png``,
``robustness.png``
============================  ===============================================

Progress goes to tqdm (``progress=True``) and to ``on_progress(share, text)``
(share in [0, 1]); returning False from it stops the run at the next step
boundary with `ExperimentStopped` (checkpoints are kept, so a second call
resumes).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import numpy as np

from learning.common.atomic import atomic_path
from learning.common.checkpoints import StoredConfig
from learning.data.datasets import BehaviourData, load_dataset
from learning.evaluation.algorithms import ALGORITHM_NAMES, BUDGETS
from learning.models.policy import ASMScorer, PlanningData, Policy
from learning.models.relabel import StrengthLabels
from learning.planning.planner import PlannerSettings

JUDGES = ("asm", "script")
HELD_OUT_SHARE = 0.2


class ExperimentStopped(Exception):
    """``on_progress`` asked the run to stop; its checkpoints are kept."""


@dataclass(frozen=True)
class ExperimentSpec(StoredConfig):
    """What one run trains and measures; every default is the cpu-demo scale."""

    algorithms: tuple[str, ...] = ALGORITHM_NAMES
    preset: str = "cpu-demo"  # preset of every learner ("paper" for the tables)
    train_steps: dict[str, int] = field(default_factory=dict)  # per-name override
    # Per-name overrides of other config fields, e.g. {"TDL": {"reward_steps": 50}}.
    train_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    asm_preset: str = "cpu-demo"
    asm_steps: int | None = None  # None: the ASM preset's steps
    labels: int = 3200  # synthetic training labels for the attribute model
    segment_length: int = 100  # states per labelled segment, the 100-step clips
    train_seed: int = 0
    # Evaluation seeds (trial sets); from 100 up they are reporting seeds
    # (`learning.evaluation.seeds`), which evaluate and the form default to.
    seeds: tuple[int, ...] = (0, 1, 2)
    n_trials: int = 64  # matching trials per seed
    trial_steps: int | None = None  # T; None: DEFAULT_TRIAL_STEPS
    planner: PlannerSettings = field(default_factory=PlannerSettings)  # AlignDiff's
    switching: bool = True
    switching_steps: int = 800  # the paper's run; targets change every quarter
    covering: tuple[str, ...] = ("speed", "torso_height")
    covering_trials: int = 48
    # "steps": each baseline trains its preset's steps (or train_steps');
    # "equal": at least AlignDiff's training time (`equal_budget_steps`).
    budget: str = "steps"

    def __post_init__(self) -> None:
        if self.budget not in BUDGETS:
            raise ValueError(
                f"unknown budget {self.budget!r}; valid: {', '.join(BUDGETS)}"
            )
        unknown = [name for name in self.algorithms if name not in ALGORITHM_NAMES]
        if unknown or not self.algorithms:
            raise ValueError(
                f"unknown algorithms {unknown}; choose from {list(ALGORITHM_NAMES)}"
            )
        if self.labels < 20:
            raise ValueError(f"labels must be >= 20, got {self.labels}")
        if self.n_trials < 1 or not self.seeds:
            raise ValueError("n_trials must be >= 1 and seeds must not be empty")
        for kind, per_name in (
            ("train_steps", self.train_steps),
            ("train_options", self.train_options),
        ):
            stray = [name for name in per_name if name not in ALGORITHM_NAMES]
            if stray:
                raise ValueError(
                    f"{kind} names unknown algorithms {stray}; "
                    f"choose from {list(ALGORITHM_NAMES)}"
                )
        if self.asm_steps is not None and self.asm_steps < 1:
            raise ValueError(f"asm_steps must be >= 1, got {self.asm_steps}")
        if not isinstance(self.planner, PlannerSettings):
            raise TypeError(
                f"planner must be PlannerSettings, got {type(self.planner).__name__}"
            )

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Self:
        """The spec of ``values`` (a job's or a run's stored dict); ``planner``
        holds PlannerSettings fields, those not given keep their defaults."""
        values = dict(values)
        for name in ("algorithms", "seeds", "covering"):
            if name in values:
                values[name] = tuple(values[name])
        if "planner" in values:
            values["planner"] = PlannerSettings.from_dict(values["planner"])
        return super().from_dict(values)


Progress = Callable[[float, str], bool | None]


class _Stages:
    """Maps each stage's own progress onto the run's [0, 1] and checks for stop."""

    def __init__(self, weights: dict[str, float], on_progress: Progress | None):
        total = sum(weights.values())
        self.offsets: dict[str, float] = {}
        offset = 0.0
        for name, weight in weights.items():
            self.offsets[name] = offset
            offset += weight / total
        self.weights = {name: w / total for name, w in weights.items()}
        self.on_progress = on_progress

    def report(self, stage: str, share: float, text: str) -> None:
        if self.on_progress is None:
            return
        overall = self.offsets[stage] + self.weights[stage] * min(max(share, 0.0), 1.0)
        if self.on_progress(min(overall, 1.0), text) is False:
            raise ExperimentStopped(f"stopped during {stage}")


def _write_json(path: Path, value: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(value, indent=2, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# ---------------------------------------------------------------- labels


def prepare_strengths(
    data: BehaviourData,
    out_dir: str | os.PathLike,
    *,
    spec: ExperimentSpec,
    asm=None,
    progress: bool = True,
    report: Callable[[float, str], None] | None = None,
) -> tuple[Any, StrengthLabels]:
    """The attribute model (trained on synthetic labels unless given) and labels.

    Both are kept in ``out_dir`` (``asm/asm.pt``, ``strengths.h5``) and reused
    by a later call.
    """
    from learning.labels.synthetic_labels import split_feedback, synthetic_feedback
    from learning.models.asm import ASM_PRESETS, load_asm, observation_stats
    from learning.models.relabel import load_strengths, relabel_dataset, save_strengths
    from learning.models.train_asm import train_asm

    out_dir = Path(out_dir)
    strengths_file = out_dir / "strengths.h5"
    asm_file = out_dir / "asm" / "asm.pt"
    if asm is None:
        if asm_file.exists() and strengths_file.exists():
            asm = load_asm(asm_file)
        else:
            if spec.asm_preset not in ASM_PRESETS:
                raise ValueError(
                    f"unknown ASM preset {spec.asm_preset!r}; "
                    f"choose one of {sorted(ASM_PRESETS)}"
                )
            config = ASM_PRESETS[spec.asm_preset]
            if spec.asm_steps:
                config = dataclasses.replace(config, steps=int(spec.asm_steps))
            held = max(1, int(spec.labels * HELD_OUT_SHARE / (1 - HELD_OUT_SHARE)))
            if report:
                report(0.0, f"labelling {spec.labels + held} pairs with the scripts")
            pairs = synthetic_feedback(
                data,
                spec.labels + held,
                length=spec.segment_length,
                seed=spec.train_seed,
                progress=progress,
            )
            train, held_out = split_feedback(pairs, held, seed=spec.train_seed)
            mean, std = observation_stats(data.observations)
            asm_file.parent.mkdir(parents=True, exist_ok=True)

            def on_step(step: int, _metrics: dict) -> None:
                if report and step % 20 == 0:
                    report(
                        0.2 + 0.6 * step / config.steps,
                        f"attribute model step {step} of {config.steps}",
                    )

            asm = train_asm(
                config,
                obs_mean=mean,
                obs_std=std,
                pairs=train,
                held_out=held_out,
                seed=spec.train_seed,
                progress=progress,
                on_step=on_step,
                checkpoint_path=asm_file,
                checkpoint_every=max(config.steps // 5, 10),
            )
    if strengths_file.exists():
        labels = load_strengths(strengths_file)
        if labels.model_version == asm.version:
            return asm, labels
    if report:
        report(0.85, "relabelling the dataset's windows")
    labels = relabel_dataset(asm, data, progress=progress)
    save_strengths(strengths_file, labels)
    return asm, labels


def load_run_inputs(
    dataset_path: str | os.PathLike, out_dir: str | os.PathLike
) -> tuple[BehaviourData, PlanningData, ASMScorer]:
    """The dataset, planning data and scorer of a prepared run folder."""
    from learning.models.asm import load_asm
    from learning.models.relabel import load_strengths

    out_dir = Path(out_dir)
    data = load_dataset(dataset_path)
    labels = load_strengths(out_dir / "strengths.h5")
    asm = load_asm(out_dir / "asm" / "asm.pt")
    return data, PlanningData.from_labels(data, labels), ASMScorer(asm, labels)


def summarise(values: Sequence[float]) -> tuple[float, float]:
    """(mean, std) over seeds; std 0 for a single seed."""
    array = np.asarray(values, dtype=np.float64)
    return float(array.mean()), float(array.std()) if len(array) > 1 else 0.0


def elapsed(started: float) -> float:
    return round(time.perf_counter() - started, 1)


# ---------------------------------------------------------------- algorithms

TRAIN_WEIGHTS = {"AlignDiff": 40.0, "GC": 4.0, "SM": 10.0, "TDL": 14.0}
EVAL_WEIGHTS = {"AlignDiff": 20.0, "GC": 2.0, "SM": 4.0, "TDL": 2.0}


def model_checkpoint(out_dir: str | os.PathLike, name: str) -> Path:
    """Where algorithm ``name``'s checkpoint lives in a run folder."""
    return Path(out_dir) / "models" / name / "checkpoint.pt"


def _with_overrides(config, name: str, spec: ExperimentSpec):
    """``config`` with the spec's ``train_steps`` and ``train_options`` for ``name``.

    AlignDiff's options named ``idm_<field>`` are its inverse dynamics model's
    (`inverse_dynamics_config`), checked here and left out of ``config``.
    """
    options = dict(spec.train_options.get(name, {}))
    if name == "AlignDiff":
        inverse_dynamics_config(spec)
        options = {k: v for k, v in options.items() if not k.startswith(IDM_OPTION)}
    if spec.train_steps.get(name):
        options["steps"] = int(spec.train_steps[name])
    known = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(
            f"{name} has no settings {unknown}; its {type(config).__name__} has "
            f"{sorted(known)}"
        )
    return dataclasses.replace(config, **options)


def learner_config(name: str, spec: ExperimentSpec, env: str):
    """The training config of algorithm ``name`` under ``spec`` on ``env``:
    its preset with the spec's ``train_steps`` and ``train_options``; under
    ``budget="equal"`` a baseline without its own ``train_steps`` trains
    `equal_budget_steps`."""
    if name == "AlignDiff":
        from learning.models.diffusion import preset_for

        return _with_overrides(preset_for(spec.preset, env), name, spec)
    from learning.baselines import preset_for as baseline_preset

    config = _with_overrides(baseline_preset(name, spec.preset, env), name, spec)
    if spec.budget == "equal" and not spec.train_steps.get(name):
        config = dataclasses.replace(
            config, steps=equal_budget_steps(name, config, spec, env)
        )
    return config


def equal_budget_steps(name: str, config, spec: ExperimentSpec, env: str) -> int:
    """Steps of baseline ``name`` (``config``: its settings otherwise) that
    take at least AlignDiff's training time: the diffuser's steps and, when
    the planner uses one, the inverse dynamics model, at the seconds per step
    `learning.evaluation.durations.UNIT_SECONDS` measured on this kind of
    machine, and never fewer than its own preset's. A fixed count, so a run
    resumes and is reused as any other; its table shows the seconds each
    learner really took. TDL's reward model counts in its steps."""
    from learning.evaluation.durations import UNIT_SECONDS

    aligndiff = learner_config("AlignDiff", spec, env)
    budget = aligndiff.steps * UNIT_SECONDS["AlignDiff_train_step"]
    if spec.planner.action_source == "inverse_dynamics":
        budget += UNIT_SECONDS["idm_training"]
    total = math.ceil(budget / UNIT_SECONDS[f"{name}_train_step"])
    reward = int(getattr(config, "reward_steps", 0) or 0)
    return max(config.steps, total - reward)


def training_steps(spec: ExperimentSpec, env: str) -> dict[str, int]:
    """Gradient steps each learner of ``spec`` takes: its algorithms (TDL's
    reward model and policy together), the attribute model ("asm") and
    AlignDiff's inverse dynamics model ("idm", 0 when the planner reads
    actions off the plans)."""
    from learning.models.asm import ASM_PRESETS

    steps = {"asm": spec.asm_steps or ASM_PRESETS[spec.asm_preset].steps}
    for name in spec.algorithms:
        config = learner_config(name, spec, env)
        if name == "AlignDiff":
            steps[name] = config.steps
            uses_idm = spec.planner.action_source == "inverse_dynamics"
            steps["idm"] = inverse_dynamics_config(spec).steps if uses_idm else 0
            continue
        steps[name] = config.steps + int(getattr(config, "reward_steps", 0))
    return steps


def _train_algorithm(
    name: str,
    planning: PlanningData,
    scorer: ASMScorer,
    spec: ExperimentSpec,
    out_dir: Path,
    *,
    progress: bool,
    report: Callable[[float, str], None],
):
    """Train (or finish, or load) algorithm ``name``; returns the trained model."""
    checkpoint = model_checkpoint(out_dir, name)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)

    def on_step(step: int, _metrics: dict) -> None:
        total = total_steps
        if step % 25 == 0:
            report(step / max(total, 1), f"training {name}: step {step} of {total}")

    config = learner_config(name, spec, planning.env)
    if name == "AlignDiff":
        from learning.models.train_diffuser import train_diffuser

        total_steps = config.steps
        return train_diffuser(
            planning,
            config,
            seed=spec.train_seed,
            progress=progress,
            on_step=on_step,
            checkpoint_path=checkpoint,
            checkpoint_every=max(config.steps // 10, 50),
        )
    from learning.baselines import train_baseline

    total_steps = getattr(config, "total_steps", config.steps)
    extra = {"scorer": scorer} if name == "TDL" else {}
    return train_baseline(
        name,
        planning,
        config,
        seed=spec.train_seed,
        progress=progress,
        on_step=on_step,
        checkpoint_path=checkpoint,
        checkpoint_every=max(config.steps // 10, 50),
        **extra,
    )


IDM_OPTION = "idm_"


def inverse_dynamics_config(spec: ExperimentSpec):
    """AlignDiff's `InverseDynamicsConfig`: the defaults with the spec's
    AlignDiff ``train_options`` named ``idm_<field>``, e.g. ``idm_steps``."""
    from learning.models.inverse_dynamics import InverseDynamicsConfig

    options = {
        key.removeprefix(IDM_OPTION): value
        for key, value in spec.train_options.get("AlignDiff", {}).items()
        if key.startswith(IDM_OPTION)
    }
    known = {f.name for f in dataclasses.fields(InverseDynamicsConfig)}
    unknown = sorted(IDM_OPTION + key for key in set(options) - known)
    if unknown:
        raise ValueError(
            f"AlignDiff has no inverse dynamics settings {unknown}; they are "
            f"{sorted(IDM_OPTION + key for key in known)}"
        )
    return InverseDynamicsConfig(**options)


def inverse_dynamics_for(
    planning: PlanningData,
    out_dir: str | os.PathLike,
    *,
    seed: int,
    progress: bool,
    config=None,
    on_train: Callable[[], None] | None = None,
):
    """The run's inverse dynamics model (models/AlignDiff/idm.pt), trained once.

    With ``config``, a stored model trained with other settings (a copy from
    a run with older defaults, say) is trained again with these; without,
    the stored one is taken as it is. ``on_train`` is called before training.
    """
    from learning.models.inverse_dynamics import (
        InverseDynamicsConfig,
        load_inverse_dynamics,
    )
    from learning.models.train_inverse_dynamics import train_inverse_dynamics

    path = model_checkpoint(out_dir, "AlignDiff").parent / IDM_NAME
    if path.exists():
        stored = load_inverse_dynamics(path)
        if config is None or stored.config == config:
            return stored
    if on_train is not None:
        on_train()
    return train_inverse_dynamics(
        planning,
        config or InverseDynamicsConfig(),
        seed=seed,
        progress=progress,
        checkpoint_path=path,
    )


IDM_NAME = "idm.pt"


def _policy(
    name: str,
    trained,
    scorer: ASMScorer,
    spec: ExperimentSpec,
    planning: PlanningData,
    out_dir: Path,
    progress: bool = False,
    on_idm_train: Callable[[], None] | None = None,
):
    if name == "AlignDiff":
        from learning.planning.planner import AlignDiffPlanner

        settings = spec.planner
        idm = None
        if settings.action_source == "inverse_dynamics":
            idm = inverse_dynamics_for(
                planning,
                out_dir,
                seed=spec.train_seed,
                progress=progress,
                config=inverse_dynamics_config(spec),
                on_train=on_idm_train,
            )
        return AlignDiffPlanner(trained, scorer, settings, inverse_dynamics=idm)
    from learning.baselines import baseline_policy

    return baseline_policy(trained)


def load_planner_bundle(folder: str | os.PathLike, options: dict | None = None):
    """(policy, dataset, strength labels) of a published planner folder.

    The folder holds ``diffusion.pt``, ``asm.pt``, ``strengths.h5`` and
    ``bundle.json`` (with the evaluated planner's settings and the dataset's
    path: absolute, or relative to the folder for a bundle that carries its
    own start states); ``options`` are planner settings over the evaluated
    ones. The dataset is where runs start; the labels give the planner's
    env, horizon and attribute names.
    """
    from learning.models.asm import load_asm
    from learning.models.diffusion import load_diffuser
    from learning.models.relabel import load_strengths
    from learning.planning.planner import AlignDiffPlanner, PlannerSettings

    folder = Path(folder)
    meta = json.loads((folder / "bundle.json").read_text())
    data = load_dataset(folder / meta["dataset"])  # an absolute path stays one
    labels = load_strengths(folder / "strengths.h5")
    if labels.env != data.env:
        raise ValueError(
            f"the planner's labels are for {labels.env!r}, its dataset is {data.env!r}"
        )
    scorer = ASMScorer(load_asm(folder / "asm.pt"), labels)
    trained = load_diffuser(folder / "diffusion.pt")
    options = {**meta.get("planner", {}), **(options or {})}
    settings = PlannerSettings.from_dict(options)
    idm = None
    if settings.action_source == "inverse_dynamics":
        from learning.models.inverse_dynamics import load_inverse_dynamics

        idm = load_inverse_dynamics(folder / IDM_NAME)
    return (
        AlignDiffPlanner(trained, scorer, settings, inverse_dynamics=idm),
        data,
        labels,
    )


# ---------------------------------------------------------------- reuse

MODELS_FROM_NAME = "models_from.json"
# The spec fields that decide what a run trains (besides per-algorithm steps
# and options); two runs that agree on them train the same models.
TRAINING_FIELDS = (
    "preset",
    "budget",
    "asm_preset",
    "asm_steps",
    "labels",
    "segment_length",
    "train_seed",
)


def training_differences(source: ExperimentSpec, spec: ExperimentSpec) -> list[str]:
    """What ``spec`` would train differently from ``source`` (empty: nothing)."""
    differences = [
        f"{name}: {getattr(source, name)!r} there, {getattr(spec, name)!r} here"
        for name in TRAINING_FIELDS
        if getattr(source, name) != getattr(spec, name)
    ]
    for algorithm in spec.algorithms:
        for kind, default in (("train_steps", None), ("train_options", {})):
            there = getattr(source, kind).get(algorithm, default)
            here = getattr(spec, kind).get(algorithm, default)
            if there != here:
                differences.append(
                    f"{kind} of {algorithm}: {there!r} there, {here!r} here"
                )
    return differences


def check_reusable(
    source_dir: str | os.PathLike,
    spec: ExperimentSpec,
    dataset_path: str | os.PathLike,
    *,
    asm=None,
) -> list[Path]:
    """ValueError unless finished run ``source_dir`` trained what ``spec``
    would train on this dataset; else the pieces to copy (`reuse_trained`)."""
    from learning.data.datasets import dataset_hash

    source_dir = Path(source_dir)
    results_file = source_dir / "results.json"
    if not results_file.exists():
        raise ValueError(
            f"run {source_dir} has not finished (no results.json), so its "
            "models may be half-trained; reuse a finished run"
        )
    source_results = json.loads(results_file.read_text())
    source = ExperimentSpec.from_dict(
        json.loads((source_dir / "spec.json").read_text())
    )
    missing = [name for name in spec.algorithms if name not in source.algorithms]
    if missing:
        raise ValueError(
            f"run {source_dir} did not train {missing}; it trained "
            f"{list(source.algorithms)}"
        )
    differences = training_differences(source, spec)
    if differences:
        raise ValueError(
            f"run {source_dir} trained with other settings: " + "; ".join(differences)
        )
    digest = dataset_hash(dataset_path)
    if source_results.get("dataset_sha256") != digest:
        raise ValueError(
            f"run {source_dir} was trained on dataset "
            f"{str(source_results.get('dataset_sha256'))[:12]}…, this one is "
            f"{digest[:12]}…"
        )
    if asm is not None and asm.version != source_results.get("asm_version"):
        raise ValueError(
            f"run {source_dir} was labelled by attribute model "
            f"{source_results.get('asm_version')!r}, this run is given "
            f"{asm.version!r}"
        )
    pieces = [Path("asm"), Path("strengths.h5")] + [
        Path("models") / name for name in spec.algorithms
    ]
    absent = [str(p) for p in pieces if not (source_dir / p).exists()]
    if absent:
        raise ValueError(f"run {source_dir} lacks {absent}")
    return pieces


def reuse_trained(
    source_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    spec: ExperimentSpec,
    dataset_path: str | os.PathLike,
    *,
    asm=None,
) -> dict[str, Any]:
    """Start run ``out_dir`` with the trained models of finished run ``source_dir``.

    Copies the attribute model, the strength labels and the checkpoint folder
    of every algorithm in ``spec`` (the inverse dynamics model with
    AlignDiff's), so `run_experiment` only evaluates: another planner
    setting, more seeds or trials, without training again. The source must
    have finished on the same dataset, with the same training settings (and
    the same given attribute model, if any); anything else is refused with
    what differs (`check_reusable`), and ``out_dir`` is left as it was.
    Returns what ``models_from.json`` records.
    """
    source_dir, out_dir = Path(source_dir).resolve(), Path(out_dir)
    pieces = check_reusable(source_dir, spec, dataset_path, asm=asm)
    present = [str(p) for p in pieces if (out_dir / p).exists()]
    if present:
        raise ValueError(
            f"run {out_dir} already holds its own {present}; reuse models only "
            "into a new run"
        )
    record = {"source": str(source_dir), "algorithms": list(spec.algorithms)}
    out_dir.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out_dir, prefix=".models-from."))
    try:  # copy everything first, then move it in: no half-copied model
        for piece in pieces:
            target = staging / piece
            target.parent.mkdir(parents=True, exist_ok=True)
            if (source_dir / piece).is_dir():
                shutil.copytree(source_dir / piece, target)
            else:
                shutil.copy2(source_dir / piece, target)
        for piece in pieces:
            (out_dir / piece).parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging / piece, out_dir / piece)
        _write_json(out_dir / MODELS_FROM_NAME, record)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return record


# ---------------------------------------------------------------- the run


def _matching_cached(
    path: Path,
    run: Callable[[], Any],
) -> dict[str, Any]:
    """A seed's matching result, computed once and kept as JSON."""
    if path.exists():
        return json.loads(path.read_text())
    result = run()
    stored = {
        "seed": result.seed,
        "targets": result.targets,
        "masks": result.masks,
        "exhibited": result.exhibited,
        "maes": result.maes,
        "segment_maes": result.segment_maes,
        "areas": result.areas,
        "areas_authors": result.areas_authors,
        "decisions_per_second": result.decisions_per_second,
        "diverged_share": result.diverged_share,
        "fallen_share": result.fallen_share,
        "seconds": result.seconds,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_json(path, stored)
    return json.loads(path.read_text())


def _mean_or_none(values: list[float | None]) -> float | None:
    """The mean, or None when any value is missing (a run cached before the
    figure existed, or a robot without the rule)."""
    present = [value for value in values if value is not None]
    if not values or len(present) < len(values):
        return None
    return float(np.mean(present))


def _area_cell(mean: float | None, std: float | None) -> str:
    return "-" if mean is None else f"{mean:.3f} ± {std:.3f}"


def _table_markdown(rows: list[dict], spec: ExperimentSpec, env: str) -> str:
    from learning.evaluation.seeds import seed_set

    lines = [
        f"MAE area on {env} ({spec.preset}; mean ± std over {len(spec.seeds)} "
        f"{seed_set(spec.seeds)} seed(s) x {spec.n_trials} trials; ours: 50 "
        "log-spaced thresholds, authors': their plot.py's 100)",
        "",
        "| Algorithm | Attribute model, ours | Attribute model, authors' "
        "| Scripts, ours | Scripts, authors' | Ended fallen | Decisions/s "
        "| Train s | Train steps |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        fallen = row.get("fallen_share")
        steps = row.get("train_steps")
        lines.append(
            f"| {row['algorithm']} | {_area_cell(row['asm_mean'], row['asm_std'])} "
            f"| {_area_cell(row.get('asm_authors_mean'), row.get('asm_authors_std'))} "
            f"| {_area_cell(row['script_mean'], row['script_std'])} "
            f"| {_area_cell(row.get('script_authors_mean'), row.get('script_authors_std'))} "
            f"| {'-' if fallen is None else f'{fallen:.0%}'} "
            f"| {row['decisions_per_second']:.1f} "
            f"| {row['train_seconds']:.0f} | {'-' if steps is None else f'{steps:,}'} |"
        )
    return "\n".join(lines) + "\n"


def run_experiment(
    dataset_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    spec: ExperimentSpec = ExperimentSpec(),
    *,
    asm=None,
    models_from: str | os.PathLike | None = None,
    progress: bool = True,
    on_progress: Progress | None = None,
) -> dict[str, Any]:
    """Train and evaluate ``spec.algorithms``; see the module docstring.

    ``models_from``: a finished run whose trained models this one evaluates
    instead of training its own (`reuse_trained`); a resumed run keeps them.
    The stages run in order: models from another run, strength labels,
    training, policies, matching trials, their summary, switching and
    covering, plots and the results file.
    """
    from learning.evaluation.trials import ASMJudge, ScriptJudge

    started = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    reused = _models_from_stage(out_dir, spec, dataset_path, models_from, asm)
    _write_json(out_dir / "spec.json", spec.to_dict())
    stages = _Stages(_stage_weights(spec), on_progress)

    data = load_dataset(dataset_path)
    asm, labels = prepare_strengths(
        data,
        out_dir,
        spec=spec,
        asm=asm,
        progress=progress,
        report=lambda share, text: stages.report("labels", share, text),
    )
    planning = PlanningData.from_labels(data, labels)
    scorer = ASMScorer(asm, labels)
    if not (out_dir / "asm" / "asm.pt").exists():  # a given model: keep a copy
        from learning.models.asm import save_asm

        save_asm(asm, out_dir / "asm" / "asm.pt")

    trained, train_seconds = _train_stage(
        planning, scorer, spec, out_dir, stages, progress
    )
    policies = _policies_stage(
        trained, scorer, spec, planning, out_dir, stages, progress, train_seconds
    )
    judges = [
        ASMJudge(scorer, planning.labelled),
        ScriptJudge(data, planning, seed=spec.train_seed),
    ]
    script_judge = judges[1]
    matching = _matching_stage(
        policies, data, planning, judges, spec, out_dir, stages, progress
    )
    summary = _summary_stage(
        matching, judges, train_seconds, training_steps(spec, planning.env)
    )
    switching, covering = _switching_covering_stage(
        policies, data, planning, script_judge, spec, out_dir, stages, progress
    )
    stages.report("plots", 0.0, "drawing the plots")
    _plots_stage(summary, switching, covering, planning, spec, script_judge, out_dir)
    results = _results(
        summary, switching, covering, planning, spec, asm, reused, dataset_path
    )
    results["seconds"] = elapsed(started)
    _write_json(out_dir / "results.json", results)
    with atomic_path(out_dir / "table.md") as tmp:
        tmp.write_text(_table_markdown(summary.rows, spec, planning.env))
    stages.report("plots", 1.0, "finished")
    return json.loads((out_dir / "results.json").read_text())


def _models_from_stage(
    out_dir: Path,
    spec: ExperimentSpec,
    dataset_path: str | os.PathLike,
    models_from: str | os.PathLike | None,
    asm,
) -> dict | None:
    """The record of the run whose models this one reuses, if any: read back
    for a resumed run (which must name the same source), made by
    `reuse_trained` for a new one."""
    if (out_dir / MODELS_FROM_NAME).exists():  # a resumed run that reused models
        reused = json.loads((out_dir / MODELS_FROM_NAME).read_text())
        if (
            models_from is not None
            and Path(reused["source"]) != Path(models_from).resolve()
        ):
            raise ValueError(
                f"run {out_dir} took its models from {reused['source']}, "
                f"not {models_from}"
            )
        return reused
    if models_from is not None:
        return reuse_trained(models_from, out_dir, spec, dataset_path, asm=asm)
    return None


def _stage_weights(spec: ExperimentSpec) -> dict[str, float]:
    """Each stage's share of the progress bar, by its measured cost."""
    weights = {"labels": 5.0}
    for name in spec.algorithms:
        weights[f"train {name}"] = TRAIN_WEIGHTS[name]
    for name in spec.algorithms:
        weights[f"evaluate {name}"] = EVAL_WEIGHTS[name]
    if spec.switching or spec.covering:
        weights["switching and covering"] = 4.0 * len(spec.algorithms)
    weights["plots"] = 1.0
    return weights


def _train_stage(
    planning: PlanningData,
    scorer: ASMScorer,
    spec: ExperimentSpec,
    out_dir: Path,
    stages: _Stages,
    progress: bool,
) -> tuple[dict[str, Any], dict[str, float]]:
    """Every algorithm's trained model, and its training time (kept in its
    folder's train.json, so a resumed run reports the first one's)."""
    trained: dict[str, Any] = {}
    train_seconds: dict[str, float] = {}
    for name in spec.algorithms:
        stage = f"train {name}"
        stages.report(stage, 0.0, f"training {name}")
        timing_file = model_checkpoint(out_dir, name).parent / "train.json"
        tick = time.perf_counter()
        trained[name] = _train_algorithm(
            name,
            planning,
            scorer,
            spec,
            out_dir,
            progress=progress,
            report=functools.partial(stages.report, stage),
        )
        if timing_file.exists():
            train_seconds[name] = json.loads(timing_file.read_text())["seconds"]
        else:
            train_seconds[name] = round(time.perf_counter() - tick, 1)
            _write_json(timing_file, {"seconds": train_seconds[name]})
    return trained, train_seconds


def _policies_stage(
    trained: dict[str, Any],
    scorer: ASMScorer,
    spec: ExperimentSpec,
    planning: PlanningData,
    out_dir: Path,
    stages: _Stages,
    progress: bool,
    train_seconds: dict[str, float],
) -> dict[str, Policy]:
    """The policy of every trained model. AlignDiff's inverse dynamics model,
    when its settings ask for one, is trained here and its time added to
    AlignDiff's training time (``train_seconds`` is updated)."""
    policies = {
        name: _policy(
            name,
            model,
            scorer,
            spec,
            planning,
            out_dir,
            progress,
            on_idm_train=lambda: stages.report(  # a couple of minutes
                f"evaluate {spec.algorithms[0]}",
                0.0,
                "training AlignDiff's inverse dynamics model",
            ),
        )
        for name, model in trained.items()
    }
    idm = getattr(policies.get("AlignDiff"), "inverse_dynamics", None)
    if idm is not None:  # its training is part of AlignDiff's
        train_seconds["AlignDiff"] = round(
            train_seconds["AlignDiff"] + idm.metrics["seconds"], 1
        )
    return policies


def _matching_stage(
    policies: dict[str, Policy],
    data: BehaviourData,
    planning: PlanningData,
    judges: list,
    spec: ExperimentSpec,
    out_dir: Path,
    stages: _Stages,
    progress: bool,
) -> dict[str, list[dict]]:
    """Every policy's matching trials, one cached result per seed."""
    from learning.evaluation.trials import MatchingSettings, matching_trials

    settings = MatchingSettings(n_trials=spec.n_trials, steps=spec.trial_steps)
    matching: dict[str, list[dict]] = {}
    for name, policy in policies.items():
        stage = f"evaluate {name}"
        matching[name] = []
        for index, seed in enumerate(spec.seeds):

            def on_step(done, total, index=index, stage=stage, name=name):
                if done % 64 == 0:
                    stages.report(
                        stage,
                        (index + done / total) / len(spec.seeds),
                        f"{name} trials, seed {index + 1} of {len(spec.seeds)}",
                    )

            matching[name].append(
                _matching_cached(
                    out_dir / "trials" / f"{name}-seed{seed}.json",
                    functools.partial(
                        matching_trials,
                        policy,
                        data,
                        planning,
                        judges,
                        settings,
                        seed=seed,
                        progress=progress,
                        on_step=on_step,
                    ),
                )
            )
    return matching


@dataclass
class _Summary:
    """The matching trials summed up per judge and algorithm."""

    thresholds: np.ndarray
    curves: dict[str, dict[str, list[float]]]  # judge -> algorithm -> curve
    areas: dict[str, dict[str, list[float]]]  # judge -> algorithm -> per seed
    # the same in the authors' units; None for a seed cached without them
    areas_authors: dict[str, dict[str, list[float | None]]]
    summary: dict[str, dict[str, tuple[float, float]]]  # judge -> algorithm
    rows: list[dict]  # the table, one row an algorithm


def _summary_stage(
    matching: dict[str, list[dict]],
    judges: list,
    train_seconds: dict[str, float],
    train_steps: dict[str, int],
) -> _Summary:
    from learning.evaluation.trials import mae_curve, mae_thresholds

    thresholds = mae_thresholds()
    curves: dict[str, dict[str, list[float]]] = {judge.name: {} for judge in judges}
    areas: dict[str, dict[str, list[float]]] = {judge.name: {} for judge in judges}
    authors: dict[str, dict[str, list[float | None]]] = {j.name: {} for j in judges}
    summary: dict[str, dict[str, tuple[float, float]]] = {j.name: {} for j in judges}
    authors_summary: dict[str, tuple[float | None, float | None]] = {}
    rows = []
    for name, seeds in matching.items():
        for judge in judges:
            per_seed = [run["areas"][judge.name] for run in seeds]
            areas[judge.name][name] = per_seed
            summary[judge.name][name] = summarise(per_seed)
            theirs = [run.get("areas_authors", {}).get(judge.name) for run in seeds]
            authors[judge.name][name] = theirs
            authors_summary[judge.name] = (
                (None, None) if None in theirs else summarise(theirs)
            )
            all_maes = np.concatenate(
                [np.asarray(run["maes"][judge.name], dtype=np.float64) for run in seeds]
            )
            curves[judge.name][name] = mae_curve(all_maes, thresholds).tolist()
        rows.append(
            {
                "algorithm": name,
                "asm_mean": summary["asm"][name][0],
                "asm_std": summary["asm"][name][1],
                "script_mean": summary["script"][name][0],
                "script_std": summary["script"][name][1],
                "asm_authors_mean": authors_summary["asm"][0],
                "asm_authors_std": authors_summary["asm"][1],
                "script_authors_mean": authors_summary["script"][0],
                "script_authors_std": authors_summary["script"][1],
                "decisions_per_second": float(
                    np.mean([run["decisions_per_second"] for run in seeds])
                ),
                "diverged_share": float(
                    np.mean([run["diverged_share"] for run in seeds])
                ),
                "fallen_share": _mean_or_none(
                    [run.get("fallen_share") for run in seeds]
                ),
                "train_seconds": train_seconds[name],
                "train_steps": train_steps.get(name),
            }
        )
    return _Summary(thresholds, curves, areas, authors, summary, rows)


def _switching_covering_stage(
    policies: dict[str, Policy],
    data: BehaviourData,
    planning: PlanningData,
    script_judge,
    spec: ExperimentSpec,
    out_dir: Path,
    stages: _Stages,
    progress: bool,
) -> tuple[dict[str, dict], dict[str, dict[str, dict]]]:
    """The switching run and the covering runs the spec asks for, per policy
    (cached in trials/<name>-extra.json): (switching, covering[attribute])."""
    from learning.evaluation.trials import covering_run, switching_run

    switching: dict[str, dict] = {}
    covering: dict[str, dict[str, dict]] = {}
    if not (spec.switching or spec.covering):
        return switching, covering
    extra_stage = "switching and covering"
    units = len(policies) * (int(spec.switching) + len(spec.covering))
    done_units = 0

    def steps_reporter(text: str, unit: int):
        """on_step for one switching or covering run: the stage's share
        moves within the run's unit, the text counts its steps."""

        def on_step(done: int, total: int) -> None:
            if done % 16 == 0 or done == total:
                stages.report(
                    extra_stage,
                    (unit + done / max(total, 1)) / units,
                    f"{text}, step {done} of {total}",
                )

        return on_step

    for name, policy in policies.items():
        cache = out_dir / "trials" / f"{name}-extra.json"
        if cache.exists():
            stored = json.loads(cache.read_text())
        else:
            stored = {"switching": None, "covering": {}}
            if spec.switching and all(
                a in planning.attributes for a in ("speed", "torso_height")
            ):
                stages.report(extra_stage, done_units / units, f"{name}: switching run")
                result = switching_run(
                    policy,
                    data,
                    planning,
                    script_judge,
                    steps=spec.switching_steps,
                    change_every=max(spec.switching_steps // 4, 1),
                    progress=progress,
                    on_step=steps_reporter(f"{name}: switching run", done_units),
                )
                stored["switching"] = dataclasses.asdict(result)
            done_units += int(spec.switching)
            for attribute in spec.covering:
                if attribute not in planning.attributes:
                    continue
                stages.report(
                    extra_stage,
                    done_units / units,
                    f"{name}: covering {attribute}",
                )
                covered = covering_run(
                    policy,
                    data,
                    planning,
                    script_judge,
                    attribute=attribute,
                    n_trials=spec.covering_trials,
                    steps=spec.trial_steps,
                    progress=progress,
                    on_step=steps_reporter(f"{name}: covering {attribute}", done_units),
                )
                stored["covering"][attribute] = dataclasses.asdict(covered)
                done_units += 1
            _write_json(cache, stored)
            stored = json.loads(cache.read_text())
        if stored["switching"]:
            switching[name] = stored["switching"]
        for attribute, result in stored["covering"].items():
            covering.setdefault(attribute, {})[name] = result
    return switching, covering


def _plots_stage(
    summary: _Summary,
    switching: dict[str, dict],
    covering: dict[str, dict[str, dict]],
    planning: PlanningData,
    spec: ExperimentSpec,
    script_judge,
    out_dir: Path,
) -> None:
    """mae_curves.png, switching.png and covering_<attribute>.png."""
    from learning.evaluation.plots import plot_covering, plot_mae_curves, plot_switching
    from learning.evaluation.trials import covering_histogram

    plot_mae_curves(
        summary.thresholds,
        {
            j: {n: np.asarray(c) for n, c in cs.items()}
            for j, cs in summary.curves.items()
        },
        summary.summary,
        out_dir / "mae_curves.png",
        title=f"MAE curves, {planning.env} ({spec.preset})",
    )
    if switching:
        plot_switching(switching, out_dir / "switching.png", control_dt=script_judge.dt)
    for attribute, per_algorithm in covering.items():
        first = next(iter(per_algorithm.values()))
        everything = np.concatenate(
            [np.asarray(r["actual"], dtype=np.float64) for r in per_algorithm.values()]
            + [np.asarray(first["dataset_actual"], dtype=np.float64)]
        )
        finite = everything[np.isfinite(everything)]
        value_range = (float(finite.min()), float(finite.max()))
        histograms = {
            name: covering_histogram(
                np.asarray(r["targets"]),
                np.asarray(r["actual"], dtype=np.float64),
                actual_range=value_range,
            )
            for name, r in per_algorithm.items()
        }
        histograms["dataset"] = covering_histogram(
            np.asarray(first["dataset_strengths"]),
            np.asarray(first["dataset_actual"], dtype=np.float64),
            actual_range=value_range,
        )
        plot_covering(
            histograms,
            out_dir / f"covering_{attribute}.png",
            attribute=attribute,
            unit=first["unit"],
        )


def _results(
    summary: _Summary,
    switching: dict[str, dict],
    covering: dict[str, dict[str, dict]],
    planning: PlanningData,
    spec: ExperimentSpec,
    asm,
    reused: dict | None,
    dataset_path: str | os.PathLike,
) -> dict[str, Any]:
    """What results.json holds (less the run's seconds)."""
    from learning.data.datasets import dataset_hash
    from learning.evaluation.seeds import seed_set
    from learning.evaluation.trials import DEFAULT_TRIAL_STEPS

    trial_steps = spec.trial_steps or DEFAULT_TRIAL_STEPS.get(
        planning.env, 5 * planning.horizon
    )
    return {
        "env": planning.env,
        "spec": spec.to_dict(),
        "attributes": list(planning.attributes),
        "labelled": planning.labelled.tolist(),
        "trial_steps": trial_steps,
        "thresholds": summary.thresholds.tolist(),
        "curves": summary.curves,
        "areas": summary.areas,
        "areas_authors": summary.areas_authors,
        "seed_set": seed_set(spec.seeds),
        "table": summary.rows,
        "switching": switching,
        "covering": {
            attribute: {
                name: {"targets": r["targets"], "actual": r["actual"]}
                for name, r in per.items()
            }
            for attribute, per in covering.items()
        },
        "planner_settings": (
            dataclasses.replace(
                spec.planner, steps=spec.planner.steps_for(planning.env)
            ).to_dict()
            if "AlignDiff" in spec.algorithms
            else {}
        ),
        "models_from": reused,
        "asm_version": asm.version,
        "asm_held_out_accuracy": asm.metrics.get("best_held_out_accuracy"),
        "dataset_sha256": dataset_hash(dataset_path),
    }
