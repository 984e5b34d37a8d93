"""A run's progress moves through its switching and covering runs too."""

from __future__ import annotations

from learning.evaluation.experiment import ExperimentSpec, run_experiment


def test_switching_and_covering_report_their_steps(tiny_shards, tmp_path):
    from learning.data.generate import merge_shards

    merge_shards(tiny_shards, tmp_path / "tiny.h5")
    spec = ExperimentSpec.from_dict(
        {
            "algorithms": ["GC"],
            "labels": 40,
            "segment_length": 32,
            "asm_steps": 20,
            "train_steps": {"GC": 10},
            "seeds": [0],
            "n_trials": 2,
            "trial_steps": 64,
            "switching_steps": 32,
            "covering": ["speed"],
            "covering_trials": 2,
        }
    )
    reports: list[tuple[float, str]] = []
    run_experiment(
        tmp_path / "tiny.h5",
        tmp_path / "run",
        spec,
        progress=False,
        on_progress=lambda share, text: reports.append((share, text)),
    )
    switching = [r for r in reports if r[1].startswith("GC: switching run, step")]
    covering = [r for r in reports if r[1].startswith("GC: covering speed, step")]
    assert switching and switching[-1][1].endswith("step 32 of 32")
    assert covering and covering[-1][1].endswith("step 64 of 64")
    shares = [share for share, _ in switching + covering]
    assert shares == sorted(shares) and shares[0] < shares[-1]
