"""The paper-table benchmark on run folders in evaluate's layout."""

from __future__ import annotations

import json
import sys

import pytest

from benchmarks import paper_table


def _row(name, asm, authors, script, fallen):
    return {
        "algorithm": name,
        "asm_mean": asm, "asm_std": 0.01,
        "asm_authors_mean": authors, "asm_authors_std": 0.01,
        "script_mean": script, "script_std": 0.01,
        "script_authors_mean": None if authors is None else script - 0.05,
        "script_authors_std": 0.01,
        "fallen_share": fallen, "train_seconds": 100.0, "train_steps": 1000,
    }  # fmt: skip


def write_run(folder, env, rows, seeds=(100, 101, 102)):
    folder.mkdir(parents=True)
    results = {
        "env": env,
        "spec": {"seeds": list(seeds), "n_trials": 32},
        "table": rows,
    }
    (folder / "results.json").write_text(json.dumps(results))


def run_main(monkeypatch, capsys, *args):
    monkeypatch.setattr(sys, "argv", ["paper_table.py", *map(str, args)])
    paper_table.main()
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_one_line_per_robot_with_the_papers_figure_and_ratios(
    tmp_path, monkeypatch, capsys
):
    write_run(tmp_path / "w", "walker", [
        _row("AlignDiff", 0.50, 0.45, 0.52, 0.1),
        _row("GC", 0.30, 0.25, 0.28, 0.5),
        _row("TDL", 0.40, 0.30, 0.26, 0.4),
    ])  # fmt: skip
    write_run(tmp_path / "h", "hopper", [_row("AlignDiff", 0.6, None, 0.5, 0.0)],
              seeds=(0,))  # fmt: skip
    out = run_main(monkeypatch, capsys, tmp_path / "w", tmp_path / "h")
    walker = out["walker"]
    assert walker["AlignDiff"] == {
        "area_ours": 0.5, "area_authors": 0.45, "area_scripts": 0.52,
        "area_scripts_authors": 0.47, "fall_share": 0.1, "train_seconds": 100.0,
        "train_steps": 1000, "paper": 0.621,
    }  # fmt: skip
    assert walker["GC"]["paper"] == 0.319
    summary = out["summary"]["walker"]
    assert summary["seed_set"] == "reporting" and summary["seeds"] == [100, 101, 102]
    assert summary["ratio_ours"] == pytest.approx(0.5 / 0.4, abs=1e-3)
    assert summary["ratio_authors"] == pytest.approx(0.45 / 0.30, abs=1e-3)
    assert summary["ratio_scripts"] == pytest.approx(0.52 / 0.28, abs=1e-3)
    # A run without the authors' area, or without baselines, has no ratio.
    hopper = out["summary"]["hopper"]
    assert hopper["seed_set"] == "tuning" and hopper["ratio_authors"] is None
    assert out["hopper"]["AlignDiff"]["area_authors"] is None


def test_two_runs_on_one_robot_or_a_missing_run_are_refused(
    tmp_path, monkeypatch, capsys
):
    for name in ("a", "b"):
        write_run(tmp_path / name, "walker", [_row("GC", 0.3, 0.2, 0.3, 0.5)])
    with pytest.raises(SystemExit, match="two runs on walker"):
        run_main(monkeypatch, capsys, tmp_path / "a", tmp_path / "b")
    with pytest.raises(SystemExit, match="results.json is missing"):
        run_main(monkeypatch, capsys, tmp_path / "none")
