"""The area-ratio benchmark on a run folder written in evaluate's layout."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import area_ratio
from learning.evaluation.trials import mae_area


def write_run(folder, maes: dict, *, seeds=(0, 1), shuffle: str | None = None):
    rng = np.random.default_rng(0)
    n = len(next(iter(maes.values())))
    per_seed = n // len(seeds)
    targets = rng.uniform(size=(n, 5))
    masks = rng.uniform(size=(n, 5)) < 0.5
    thresholds = np.logspace(0, -2, 50)
    (folder / "trials").mkdir(parents=True)
    spec = {"algorithms": list(maes), "seeds": list(seeds)}
    results = {
        "spec": spec,
        "thresholds": thresholds.tolist(),
        "attributes": ["a", "b", "c", "d", "e"],
    }
    (folder / "results.json").write_text(json.dumps(results))
    for name, values in maes.items():
        mine = targets[::-1] if name == shuffle else targets
        for k, seed in enumerate(seeds):
            part = slice(k * per_seed, (k + 1) * per_seed)
            record = {
                "seed": seed,
                "targets": mine[part].tolist(),
                "masks": masks[part].tolist(),
                "maes": {"asm": list(values[part]), "script": list(values[part])},
                # off the target by the trial's MAE on every attribute
                "exhibited": {"asm": (mine[part] + values[part, None]).tolist()},
            }
            path = folder / "trials" / f"{name}-seed{seed}.json"
            path.write_text(json.dumps(record))
    return thresholds


def test_the_ratio_is_the_areas_ratio_and_its_interval_holds_it(tmp_path):
    rng = np.random.default_rng(1)
    theirs = rng.uniform(0.05, 0.6, size=64)
    mine = theirs * 0.6  # lower MAE on every trial
    worse = theirs * 1.5
    thresholds = write_run(tmp_path, {"AlignDiff": mine, "GC": theirs, "SM": worse})
    figures = area_ratio.measure(tmp_path, target=1.3, resamples=200)
    assert figures["trials"] == 64
    for judge in ("asm", "script"):
        result = figures[judge]
        assert result["best_baseline"] == "GC"
        expected = mae_area(mine, thresholds) / mae_area(theirs, thresholds)
        assert result["ratio"] == pytest.approx(expected, abs=2e-3)
        assert result["ratio"] > 1
        low, high = result["ratio_95"]
        assert low <= result["ratio"] <= high
        assert result["lower_mae_share"] == 1.0
    errors = figures["asm"]["attribute_mae"]
    assert set(errors) == {"AlignDiff", "GC"}  # ours and the best baseline's
    for attribute, error in errors["AlignDiff"].items():
        assert error == pytest.approx(mine.mean(), abs=0.1), attribute
        assert error < errors["GC"][attribute]
    assert figures["script"]["attribute_mae"] == {}  # no script strengths written


def test_equal_algorithms_give_ratio_one_and_rarely_the_target(tmp_path):
    values = np.random.default_rng(2).uniform(0.05, 0.6, size=40)
    write_run(tmp_path, {"AlignDiff": values, "GC": values.copy()})
    result = area_ratio.measure(tmp_path, resamples=200)["asm"]
    assert result["ratio"] == 1.0 and result["ratio_95"] == [1.0, 1.0]
    assert result["share_at_target"] == 0.0 and result["lower_mae_share"] == 0.0


def test_unpaired_trials_and_missing_files_are_refused_by_name(tmp_path):
    values = np.linspace(0.1, 0.5, 8)
    write_run(tmp_path / "a", {"AlignDiff": values, "GC": values}, shuffle="GC")
    with pytest.raises(ValueError, match="GC's trials are not AlignDiff's"):
        area_ratio.measure(tmp_path / "a")
    write_run(tmp_path / "b", {"AlignDiff": values, "GC": values})
    (tmp_path / "b" / "trials" / "GC-seed1.json").unlink()
    with pytest.raises(ValueError, match="GC-seed1.json is missing"):
        area_ratio.measure(tmp_path / "b")
    with pytest.raises(ValueError, match="results.json is missing"):
        area_ratio.measure(tmp_path / "c")
    write_run(tmp_path / "d", {"GC": values, "SM": values})
    with pytest.raises(ValueError, match="needs AlignDiff and a baseline"):
        area_ratio.measure(tmp_path / "d")


def test_two_runs_of_one_algorithm_are_compared_on_their_paired_trials(tmp_path):
    rng = np.random.default_rng(3)
    before = rng.uniform(0.05, 0.6, size=48)
    after = before * 0.7  # the second setting: lower MAE on every trial
    baseline = rng.uniform(0.05, 0.6, size=48)
    thresholds = write_run(tmp_path / "old", {"AlignDiff": before, "GC": baseline})
    write_run(tmp_path / "new", {"AlignDiff": after, "GC": baseline})
    figures = area_ratio.measure_against(
        tmp_path / "new", tmp_path / "old", resamples=200
    )
    result = figures["asm"]
    expected = mae_area(after, thresholds) / mae_area(before, thresholds)
    assert result["ratio"] == pytest.approx(expected, abs=2e-3) and expected > 1
    assert result["share_above_one"] == 1.0 and result["lower_mae_share"] == 1.0
    low, high = result["ratio_95"]
    assert low <= result["ratio"] <= high
    same = area_ratio.measure_against(tmp_path / "old", tmp_path / "old")["script"]
    assert same["ratio"] == 1.0 and same["share_above_one"] == 0.0
    # Other trials or other seeds cannot be paired.
    write_run(tmp_path / "shuffled", {"AlignDiff": after}, shuffle="AlignDiff")
    with pytest.raises(ValueError, match="cannot pair"):
        area_ratio.measure_against(tmp_path / "shuffled", tmp_path / "old")
    write_run(tmp_path / "seeds", {"AlignDiff": after}, seeds=(0, 2))
    with pytest.raises(ValueError, match=r"ran seeds \[0, 2\]"):
        area_ratio.measure_against(tmp_path / "old", tmp_path / "seeds")
