"""The load benchmark runs end to end on a tiny crowd and loses nothing."""

from __future__ import annotations

import json

import pytest

from benchmarks import annotate_load


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_annotate_load_small_crowd_loses_and_duplicates_nothing(capsys):
    # Half the submits double-clicked, so the resend path is exercised too.
    result = annotate_load.main(
        ["--workers", "3", "--seconds", "3", "--double-click-rate", "0.5"]
    )

    last_line = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last_line) == result
    assert result["submits"] > 0
    # The next pair comes with each stored submit's answer: one GET api/next
    # per annotator, at the start.
    assert result["next_requests"] == 3
    assert result["lost"] == 0
    assert result["duplicated"] == 0
    assert result["errors"] == {}
    assert result["database"] in {"sqlite", "postgresql"}
