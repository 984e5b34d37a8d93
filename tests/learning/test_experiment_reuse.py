"""A run can evaluate another finished run's trained models instead of
training its own, and refuses a run that trained something else."""

from __future__ import annotations

import json

import pytest

from learning.evaluation.experiment import ExperimentSpec, run_experiment

BASE = {
    "algorithms": ["GC"],
    "labels": 40,
    "segment_length": 32,
    "asm_steps": 20,
    "train_steps": {"GC": 10},
    "seeds": [0],
    "n_trials": 2,
    "trial_steps": 64,
    "switching": False,
    "covering": [],
}


@pytest.fixture(scope="module")
def finished(tiny_shards, tmp_path_factory):
    from learning.data.generate import merge_shards

    folder = tmp_path_factory.mktemp("reuse")
    merge_shards(tiny_shards, folder / "tiny.h5")
    run_experiment(
        folder / "tiny.h5", folder / "first", ExperimentSpec.from_dict(BASE),
        progress=False,
    )  # fmt: skip
    return folder / "tiny.h5", folder / "first"


def test_a_run_evaluates_the_models_of_a_finished_run_without_training(
    finished, tmp_path
):
    dataset, first = finished
    spec = ExperimentSpec.from_dict({**BASE, "seeds": [0, 1], "n_trials": 3})
    reports: list[str] = []
    results = run_experiment(
        dataset,
        tmp_path / "second",
        spec,
        models_from=first,
        progress=False,
        on_progress=lambda share, text: reports.append(text),
    )
    assert not [text for text in reports if text.startswith("training GC: step")]
    assert results["models_from"] == {
        "source": str(first.resolve()),
        "algorithms": ["GC"],
    }
    for piece in ("asm/asm.pt", "strengths.h5", "models/GC/checkpoint.pt"):
        assert (tmp_path / "second" / piece).read_bytes() == (
            first / piece
        ).read_bytes()
    before = json.loads((first / "results.json").read_text())
    assert results["table"][0]["train_seconds"] == before["table"][0]["train_seconds"]
    assert results["asm_version"] == before["asm_version"]
    assert len(results["areas"]["asm"]["GC"]) == 2  # its own seeds and trials
    assert not list((tmp_path / "second").glob(".models-from.*"))
    # A resumed run keeps the reused models; another source is refused.
    again = run_experiment(
        dataset, tmp_path / "second", spec, models_from=first, progress=False
    )
    assert again["areas"] == results["areas"]
    with pytest.raises(ValueError, match="took its models from"):
        run_experiment(
            dataset, tmp_path / "second", spec, models_from=tmp_path, progress=False
        )


@pytest.mark.parametrize(
    "change, message",
    [
        ({"labels": 50}, "labels: 40 there, 50 here"),
        ({"train_steps": {"GC": 11}}, "train_steps of GC: 10 there, 11 here"),
        ({"train_options": {"GC": {"batch_size": 8}}}, "train_options of GC"),
        ({"algorithms": ["GC", "SM"]}, r"did not train \['SM'\]"),
    ],
)
def test_a_run_that_trained_otherwise_is_refused_and_nothing_is_written(
    finished, tmp_path, change, message
):
    dataset, first = finished
    spec = ExperimentSpec.from_dict({**BASE, **change})
    with pytest.raises(ValueError, match=message):
        run_experiment(
            dataset, tmp_path / "run", spec, models_from=first, progress=False
        )
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())


def test_an_unfinished_run_or_a_used_folder_is_refused(finished, tmp_path):
    import shutil

    from learning.evaluation.experiment import reuse_trained

    dataset, first = finished
    spec = ExperimentSpec.from_dict(BASE)
    unfinished = tmp_path / "unfinished"
    shutil.copytree(first, unfinished)
    (unfinished / "results.json").unlink()
    with pytest.raises(ValueError, match="has not finished"):
        reuse_trained(unfinished, tmp_path / "run", spec, dataset)
    used = tmp_path / "used"
    (used / "models" / "GC").mkdir(parents=True)
    with pytest.raises(ValueError, match="already holds its own"):
        reuse_trained(first, used, spec, dataset)
    assert not (used / "asm").exists()
