"""A simulated crowd labels a tiny study through the HTTP API (the crowd
benchmark's own workers); aggregation and exclusion change the training set
as documented."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from django.test import Client

from annotation import services
from annotation.models import Assignment
from benchmarks import crowd
from tests.annotation.factories import make_admin

pytestmark = pytest.mark.slow


@pytest.fixture
def crowd_study(transactional_db, live_server, tiny_dataset, settings):
    settings.ALIGNDIFF_JOIN_RATE = "10000/m"  # the whole crowd is one address
    setup = crowd.study_setup(
        dataset_path=str(tiny_dataset.file_path),
        workers=5,
        labels_per_worker=8,
        overlap=0.6,
        seed=0,
        n_pairs=24,
        gold_rate=0.3,
    )
    workers = [
        crowd.Worker(pid=f"{kind}-{i}", kind=kind)
        for i, kind in enumerate(("careful", "careful", "careful", "spammer", "equal"))
    ]
    stored = crowd.crowd_label(
        live_server.url, setup["code"], workers, setup, seed=0, concurrency=1
    )
    return setup, workers, stored


def _pid_labels(study, pid: str) -> int:
    return Assignment.objects.filter(
        participation__study=study,
        participation__prolific_pid=pid,
        status=Assignment.Status.SUBMITTED,
    ).count()


def test_aggregation_and_exclusion_change_the_training_set(crowd_study):
    """One crowd for every check: making it is the slow part."""
    from annotation.models import Study

    setup, workers, stored = crowd_study
    study = Study.objects.get(pk=setup["study"])
    assert stored == 5 * 8 == Assignment.objects.filter(status="submitted").count()
    per_pair = Counter(
        Assignment.objects.filter(status="submitted").values_list("pair_id", flat=True)
    )
    assert max(per_pair.values()) >= 2  # overlap: some pairs labelled more than once

    # All labels: one training pair per label set; aggregated: one per pair.
    everything = services.study_feedback_pairs(study=study, include_excluded=True)
    majority = services.study_feedback_pairs(
        study=study, include_excluded=True, aggregation="majority"
    )
    skene = services.study_feedback_pairs(
        study=study, include_excluded=True, aggregation="dawid_skene"
    )
    assert len(everything) == stored
    assert len(majority) == len(skene) == len(per_pair) < stored
    with pytest.raises(services.ServiceError, match="aggregation"):
        services.study_feedback_pairs(
            study=study, include_excluded=True, aggregation="median"
        )

    assert set(np.unique(everything.labels)) <= {-1, 0, 1}

    # Dawid-Skene rates the careful workers above the spammer and the
    # always-Equal worker; the quality page shows it.
    from annotation.quality import worker_quality

    skill = {w.prolific_pid: w.skill for w in worker_quality(study=study)}
    careful = [skill[w.pid] for w in workers if w.kind == "careful"]
    assert min(careful) > skill["spammer-3"] and min(careful) > skill["equal-4"]
    owner = make_admin("crowd-owner", owns=[study])
    admin = Client()
    admin.force_login(owner)
    page = admin.get(f"/studies/{study.pk}/quality/").content.decode()
    assert "Skill (Dawid–Skene)" in page

    # The dashboard's gold exclusion finds the spammer and the always-Equal
    # worker, and takes exactly their label sets out of training.
    excluded = services.workers_exclude_below(
        study=study, min_gold_accuracy=crowd.MIN_GOLD_ACCURACY, min_gold_labels=2
    )
    assert {p.prolific_pid for p in excluded} == {"spammer-3", "equal-4"}
    kept = services.study_feedback_pairs(study=study, include_excluded=False)
    gone = _pid_labels(study, "spammer-3") + _pid_labels(study, "equal-4")
    assert len(kept) == stored - gone
    included = services.study_feedback_pairs(study=study, include_excluded=True)
    assert len(included) == stored
