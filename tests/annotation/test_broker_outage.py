"""The broker away for 10 s: labels are still accepted (they never go through
it) and the queued jobs run once it is back, including one created while it
was away. benchmarks/faults.py's code path, with no other fault."""

from __future__ import annotations

import pytest

from benchmarks import faults

pytestmark = [pytest.mark.redis, pytest.mark.slow]


@pytest.mark.timeout(420)
def test_labels_keep_coming_and_jobs_run_after_the_broker_is_back(tiny_shards):
    result = faults.main(
        [
            *("--workers", "3", "--seconds", "14", "--faults", ""),
            *("--broker-outage-s", "10"),
            *("--render-pairs", "1", "--train-steps", "30"),
            *("--synthetic-labels", "40", "--shards", str(tiny_shards)),
            *("--timeout", "300"),
        ]
    )

    outage = result["broker_outage"]
    assert outage["seconds"] >= 10
    assert outage["labels_stored_meanwhile"] > 0
    assert result["lost"] == 0 and result["duplicated"] == 0
    assert result["labels_stored"] == result["labels_sent"]
    # Two pair videos, the training job queued before and the one made while
    # the broker was away.
    assert result["jobs_total"] == 4
    assert result["jobs_done"] == result["jobs_total"]
    assert str(outage["job_made_meanwhile"]) in result["job_attempts"]
