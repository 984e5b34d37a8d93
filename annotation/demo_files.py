"""The files the demo ships: a trained planner, its evaluation run, start states.

`make demo` installs them so that the results page, the playground and a
questionnaire work from the first minute, instead of after the hour a
"Train and evaluate" job takes on two cores. They are rebuilt by one command,

    .venv/bin/python manage.py build_demo_files

which generates the demo's dataset (the plan `annotation.demo.DemoSize`
declares), runs `learning.evaluation.experiment.run_experiment` with `DEMO_SPEC` on it and
writes ``annotation/demo_files/``:

============================  ===============================================
``manifest.json``             the versions, the dataset's plan, controller
                              and content hash, the spec, every file's size
                              and sha256
``planner/``                  the published planner folder (diffusion, inverse
                              dynamics and attribute models, strength labels,
                              ``bundle.json``) with ``starts.h5``: the
                              dataset's episodes that `start_episodes` picks,
                              where the playground and the questionnaire
                              start, and the strength labels of their windows
``run/``                      the evaluation run's results, table and plots,
                              and the models of the baselines the demo
                              questionnaire shows
============================  ===============================================

`check_demo_files` compares the folder with its manifest (and the installed
versions, the dataset's plan and its controller with the ones it was built
with). ``--starts-only`` rewrites the start
states alone, keeping the shipped models and run (`build_demo_starts`).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from learning.planning.planner import PLANNER_PRESETS

from .services.evaluation import DIFFUSER_CHOICES

DEMO_FILES = Path(__file__).resolve().parent / "demo_files"
MANIFEST_NAME = "manifest.json"
COMMAND = "manage.py build_demo_files"
# Episodes of the training data shipped as start states (500 steps each).
START_EPISODE_COUNT = 4
DEMO_ENV = "walker"
DATASET_SEED = 0
# The evaluate form's preselected setting (the README's measured one): the
# diffuser trained 12,000 steps predicting v, the "fast, actions by inverse
# dynamics" planner; one evaluation seed of 16 trials keeps the build near 80
# minutes on two cores.
DEMO_SPEC: dict[str, Any] = {
    **DIFFUSER_CHOICES["long"],
    "planner": dict(PLANNER_PRESETS["idm"]),
    "seeds": [0],
    "n_trials": 16,
    "covering_trials": 16,
}
# Versions whose change changes the data or the models' behaviour.
VERSIONED = ("mujoco", "torch", "numpy")
MAX_BYTES = 10 * 1024 * 1024


class DemoFilesError(Exception):
    """The shipped files do not match their manifest (or are missing)."""


def versions() -> dict[str, str]:
    from importlib.metadata import version

    return {name: version(name) for name in VERSIONED}


def dataset_plan() -> dict[str, Any]:
    """The demo dataset's generation plan (what `annotation.demo` generates)."""
    from .demo import DemoSize

    size = DemoSize()
    return {
        "env": DEMO_ENV,
        "total_steps": size.steps,
        "episode_steps": size.episode_steps,
        "seed": DATASET_SEED,
        **({"action_noise": size.action_noise} if size.action_noise else {}),
    }


def dataset_controller() -> dict[str, Any]:
    """The controller that generates the demo dataset: its planner settings and
    cost weights (`learning.data.behaviours`), recorded in the manifest so that
    files built on another controller's data are refused."""
    from learning.data.generate import generator_settings

    settings = generator_settings(DEMO_ENV)
    return {"planner": settings["planner"], "cost_weights": settings["cost_weights"]}


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _file_table(folder: Path) -> dict[str, dict[str, Any]]:
    return {
        str(path.relative_to(folder)): {
            "bytes": path.stat().st_size,
            "sha256": _sha256(path),
        }
        for path in sorted(folder.rglob("*"))
        if path.is_file() and path.name != MANIFEST_NAME
    }


def load_manifest(folder: Path = DEMO_FILES) -> dict[str, Any]:
    path = folder / MANIFEST_NAME
    if not path.is_file():
        raise DemoFilesError(f"{path} is missing: run {COMMAND}")
    return json.loads(path.read_text())


def check_demo_files(folder: Path = DEMO_FILES) -> dict[str, Any]:
    """The manifest, once every file matches it and the versions are the
    installed ones; a DemoFilesError naming the first difference otherwise."""
    manifest = load_manifest(folder)
    declared, found = manifest["files"], _file_table(folder)
    for name in sorted(set(declared) | set(found)):
        if name not in found:
            raise DemoFilesError(f"{name} is declared in the manifest but missing")
        if name not in declared:
            raise DemoFilesError(f"{name} is not in the manifest")
        if declared[name] != found[name]:
            raise DemoFilesError(f"{name} differs from the manifest: run {COMMAND}")
    installed = versions()
    for name, built in manifest["versions"].items():
        if installed.get(name) != built:
            raise DemoFilesError(
                f"the demo files were built with {name} {built}, "
                f"{installed.get(name)} is installed: run {COMMAND}"
            )
    if manifest["dataset"]["plan"] != dataset_plan():
        raise DemoFilesError(
            f"the demo files were trained on the plan {manifest['dataset']['plan']}, "
            f"the demo generates {dataset_plan()}: run {COMMAND}"
        )
    built, current = manifest["dataset"].get("controller"), dataset_controller()
    if built != current:
        raise DemoFilesError(
            f"the demo files were trained on data of the controller {built}, the "
            f"demo generates with {current}: run {COMMAND}"
        )
    return manifest


def planned_episodes(plan: dict[str, Any]) -> list:
    """The `EpisodeSpec` of every episode of the demo dataset ``plan``."""
    from learning.data.generate import plan_episodes

    return plan_episodes(
        plan["env"],
        total_steps=plan["total_steps"],
        episode_steps=plan["episode_steps"],
        seed=plan["seed"],
        action_noise=plan.get("action_noise", 0.0),
    )


def start_episodes(plan: dict[str, Any]) -> list[int]:
    """The episodes of the demo dataset ``plan`` shipped as start states.

    The playground starts at the middle of every slider (0.5), so its runs
    start in the data's middle gaits: the first episode of each of the
    `START_EPISODE_COUNT` behaviour modes whose targets (speed, height,
    stride, asymmetry: every one the modes vary) lie nearest the middle of
    the modes' ranges, each range scaled to 1. The dataset's first episodes
    begin with a squat held still and a deep crouch: started there, the
    playground's planner stood wedged for whole minutes or fell within
    seconds (README, "Demo files").
    """
    first: dict[str, Any] = {}
    for spec in planned_episodes(plan):
        first.setdefault(spec.mode.name, spec)
    modes = list(first.values())
    names = [
        name
        for name, value in modes[0].mode.to_dict().items()
        if isinstance(value, (int, float)) and not isinstance(value, bool)
    ]
    targets = np.array([[spec.mode.to_dict()[n] for n in names] for spec in modes])
    low, high = targets.min(axis=0), targets.max(axis=0)
    span = high - low
    varied = span > 0
    scaled = (targets[:, varied] - (low + high)[varied] / 2) / span[varied]
    distance = np.sqrt((scaled**2).sum(axis=1))
    nearest = np.argsort(distance, kind="stable")[:START_EPISODE_COUNT]
    return sorted(modes[i].index for i in nearest)


def _start_states(plan: dict[str, Any], work: Path, *, workers: int, progress: bool):
    """The `start_episodes` of ``plan`` as a dataset of their own.

    Generated again rather than cut out of the dataset: an episode's seed
    depends on its plan and index alone, so it comes out bit for bit as in
    the dataset (tested), and the start states can be rebuilt without the
    dataset's 50,000 steps. Shards go to ``work/starts.parts`` (resumable).
    """
    from learning.data.generate import generate_shards, merge_shards

    chosen = start_episodes(plan)
    specs = [planned_episodes(plan)[index] for index in chosen]
    parts = work / "starts.parts"
    for stale in parts.glob("episode_*.h5"):
        if int(stale.stem.removeprefix("episode_")) not in chosen:
            stale.unlink()
    bar = tqdm(
        total=sum(spec.steps for spec in specs),
        unit="step",
        desc="start episodes",
        disable=not progress,
    )
    with bar:
        generate_shards(plan["env"], specs, parts, workers=workers, bar=bar)
    starts = merge_shards(parts, work / "starts.h5")
    starts.metadata["start_states_of"] = plan
    starts.metadata["start_episodes"] = chosen
    return starts


def _start_labels(asm_path: Path, starts, whole):
    """Strength labels of the start states' windows by the attribute model at
    ``asm_path``, normalised with the range of the whole dataset's labels
    ``whole`` (as the planner was trained with), not the starts' own."""
    from learning.models.asm import load_asm
    from learning.models.relabel import relabel_dataset

    return relabel_dataset(
        load_asm(asm_path, device="cpu"),
        starts,
        horizon=whole.horizon,
        stride=whole.stride,
        progress=False,
        dataset_sha256=whole.dataset_sha256,
        raw_range=(whole.raw_min, whole.raw_max),
    )


def shipped_baselines() -> list[str]:
    """The baselines whose models ship: those the demo questionnaire shows
    (the results table has them all, from the run's results)."""
    from .demo import DemoSize

    return [name for name in DemoSize().questionnaire_algorithms if name != "AlignDiff"]


def _inference_checkpoint(source: Path, target: Path) -> None:
    """A training checkpoint without what only resuming needs: the optimizer
    state, and raw weights beside the EMA ones (the EMA weights are the ones
    the planner loads and the run evaluated). A quarter of the size."""
    import torch

    checkpoint = torch.load(source, map_location="cpu", weights_only=True)
    if "optimizer" in checkpoint:
        checkpoint["optimizer"] = None
    if isinstance(checkpoint.get("ema"), dict) and checkpoint["ema"]:
        checkpoint["model"] = checkpoint["ema"]  # one stored copy
    torch.save(checkpoint, target)


def _build_seconds(work: Path, this_call: float) -> float:
    """Seconds the build took over every call on ``work`` (a resumed build
    trains nothing again, so its own time alone would say a few seconds)."""
    path = work / "build_seconds.json"
    before = json.loads(path.read_text())["seconds"] if path.exists() else 0.0
    total = round(before + this_call, 1)
    path.write_text(json.dumps({"seconds": total}) + "\n")
    return total


def build_demo_files(
    *,
    out: Path = DEMO_FILES,
    work: Path,
    dataset: Path | None = None,
    workers: int = 2,
    progress: bool = True,
) -> dict[str, Any]:
    """Generate the dataset (unless given), train and evaluate, write ``out``."""
    from learning.data.datasets import dataset_hash, load_dataset
    from learning.data.generate import generate_dataset
    from learning.evaluation.experiment import (
        ExperimentSpec,
        model_checkpoint,
        run_experiment,
    )
    from learning.models.relabel import load_strengths

    started = time.perf_counter()
    plan = dataset_plan()
    work.mkdir(parents=True, exist_ok=True)
    if dataset is None:
        dataset = work / "dataset.h5"
        generate_dataset(
            plan["env"],
            total_steps=plan["total_steps"],
            episode_steps=plan["episode_steps"],
            seed=plan["seed"],
            action_noise=plan.get("action_noise", 0.0),
            out_path=dataset,
            workers=workers,
            progress=progress,
        )
    data = load_dataset(dataset)
    theirs = data.metadata.get("plan", {})
    mismatch = {k: (theirs.get(k), v) for k, v in plan.items() if theirs.get(k) != v}
    generator = data.metadata.get("generator", {})
    controller = dataset_controller()
    # The generator's recorded settings against the controller and the plan's
    # action noise, one comparison naming whatever differs.
    expected = {**controller, "action_noise": plan.get("action_noise", 0.0)}
    recorded = {"action_noise": 0.0, **generator}  # no entry: generated without
    mismatch |= {
        name: (recorded.get(name), value)
        for name, value in expected.items()
        if recorded.get(name) != value
    }
    if data.metadata.get("mode_steps"):
        mismatch["mode_steps"] = (data.metadata["mode_steps"], None)
    if mismatch:
        raise ValueError(
            f"{dataset} is not the demo's dataset (plan {plan}); differences: "
            f"{mismatch}"
        )
    spec = ExperimentSpec.from_dict(DEMO_SPEC)
    run = work / "run"
    results = run_experiment(dataset, run, spec, progress=progress)

    staging = out.with_name(out.name + ".staging")
    shutil.rmtree(staging, ignore_errors=True)
    planner, run_out = staging / "planner", staging / "run"
    planner.mkdir(parents=True)
    (run_out / "models").mkdir(parents=True)
    aligndiff = model_checkpoint(run, "AlignDiff")
    _inference_checkpoint(aligndiff, planner / "diffusion.pt")
    if (aligndiff.parent / "idm.pt").exists():
        _inference_checkpoint(aligndiff.parent / "idm.pt", planner / "idm.pt")
    _inference_checkpoint(run / "asm" / "asm.pt", planner / "asm.pt")
    _write_starts(
        planner,
        _start_states(plan, work, workers=workers, progress=progress),
        whole=load_strengths(run / "strengths.h5"),
    )
    (planner / "bundle.json").write_text(
        json.dumps(
            {
                "dataset": "starts.h5",
                "env": plan["env"],
                "planner": results.get("planner_settings", {}),
            },
            indent=2,
        )
        + "\n"
    )
    for path in sorted(run.iterdir()):
        if path.is_file() and (path.suffix == ".png" or path.name in ("table.md",)):
            shutil.copy2(path, run_out / path.name)
    shutil.copy2(run / "results.json", run_out / "results.json")
    for name in shipped_baselines():
        target = run_out / "models" / name
        target.mkdir()
        _inference_checkpoint(model_checkpoint(run, name), target / "checkpoint.pt")
    manifest = {
        "command": COMMAND,
        "versions": versions(),
        "dataset": {
            "plan": plan,
            "controller": controller,
            "sha256": dataset_hash(dataset),
            "steps": data.n_steps,
            "start_episodes": start_episodes(plan),
        },
        "spec": spec.to_dict(),
        "seconds": _build_seconds(work, time.perf_counter() - started),
    }
    _publish(staging, out, manifest)
    return manifest


def _write_starts(planner: Path, starts, *, whole) -> None:
    """``starts.h5`` and its windows' ``strengths.h5`` into ``planner``."""
    from learning.data.datasets import save_dataset
    from learning.models.relabel import save_strengths

    save_dataset(planner / "starts.h5", starts)
    save_strengths(
        planner / "strengths.h5", _start_labels(planner / "asm.pt", starts, whole)
    )


def _publish(staging: Path, out: Path, manifest: dict[str, Any]) -> None:
    """Write the manifest of ``staging`` and swap it in for ``out``."""
    manifest["files"] = _file_table(staging)
    manifest["bytes"] = sum(entry["bytes"] for entry in manifest["files"].values())
    (staging / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n")
    old = out.with_name(out.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if out.exists():
        out.rename(old)
    staging.rename(out)
    shutil.rmtree(old, ignore_errors=True)


def build_demo_starts(
    *, out: Path = DEMO_FILES, work: Path, workers: int = 2, progress: bool = True
) -> dict[str, Any]:
    """Rewrite the start states of the shipped files ``out`` alone.

    The models and the run stay; the `start_episodes` are generated again
    (107 s measured on two cores, where the whole build takes 80 min) and
    relabelled by the shipped attribute model with the whole dataset's
    range, which the shipped labels keep, so the files are what a whole
    build with the same models writes. The manifest's other entries stay.
    """
    from learning.models.relabel import load_strengths

    manifest = check_demo_files(out)
    plan = manifest["dataset"]["plan"]
    work.mkdir(parents=True, exist_ok=True)
    staging = out.with_name(out.name + ".staging")
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(out, staging)
    whole = load_strengths(out / "planner" / "strengths.h5")
    _write_starts(
        staging / "planner",
        _start_states(plan, work, workers=workers, progress=progress),
        whole=whole,
    )
    manifest["dataset"]["start_episodes"] = start_episodes(plan)
    _publish(staging, out, manifest)
    return manifest
