"""benchmarks/faults.py's code path, short: a few annotators for a few seconds
on PostgreSQL and Redis while the web process is killed and restarted and the
render and train workers are killed mid-job."""

from __future__ import annotations

import json

import pytest

from benchmarks import faults

pytestmark = [pytest.mark.redis, pytest.mark.slow]


@pytest.mark.timeout(420)
def test_no_label_is_lost_or_doubled_and_every_job_finishes(tiny_shards, capsys):
    result = faults.main(
        [
            *("--workers", "3", "--seconds", "8"),
            *("--render-pairs", "1", "--train-steps", "40"),
            *("--synthetic-labels", "60", "--shards", str(tiny_shards)),
            *("--timeout", "300"),
            # The killed render's video is queued again after this (a render
            # of the tiny dataset's pair takes a few seconds).
            *("--render-time-limit-s", "45"),
        ]
    )

    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == result
    assert set(result["faults"]) == {"web", "render", "train"}
    assert result["labels_sent"] > 0
    assert result["labels_stored"] == result["labels_sent"]
    assert result["lost"] == 0 and result["duplicated"] == 0
    assert result["jobs_total"] == 3  # two pair videos and the training job
    assert result["jobs_done"] == result["jobs_total"]
    # The training job was resumed by another delivery after the kill.
    assert list(result["job_attempts"].values())[0] >= 2
    assert result["secret_in_logs"] is False
