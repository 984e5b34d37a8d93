"""Label quality: agreement with the scripts and between workers, gold accuracy,
and excluding workers. The fixed study below is small enough to count by hand.
"""

from __future__ import annotations

import uuid
from datetime import timedelta

import krippendorff
import numpy as np
import pytest
from django.db.models import F

from annotation import quality, services
from annotation.models import Assignment, Pair, Participation
from learning.data.datasets import BehaviourData, save_dataset
from tests.annotation.factories import make_study, make_worker

# Speed preferences (+1 first segment stronger, -1 second, 0 equal) of three
# workers on four overlap pairs, and the script's label of each pair.
SPEED = {0: (1, 1, 1), 1: (-1, -1, 1), 2: (0, 0, 0), 3: (1, 0, 1)}
SCRIPT_SPEED = {0: "left", 1: "right", 2: "equal", 3: "left"}
# Everyone says the first segment has the higher torso; it has no script here.
TORSO = 1


def choice_for(preference: int, swapped: bool) -> str:
    """The side a worker clicks to mean ``preference`` for the first segment."""
    value = -preference if swapped else preference
    return {1: "left", 0: "equal", -1: "right"}[value]


def submit_preferences(worker, prefs, *, ms=5000) -> list[Assignment]:
    """Label every pair the worker is given; ``prefs[pair_index][attr]`` is the
    preference (relative to the first segment) to give, ``ms`` the time."""
    done = []
    while True:
        assignment = services.assignment_next(participation=worker).assignment
        if assignment is None:
            return done
        # Served ten seconds ago, so the server's own clock does not flag it.
        Assignment.objects.filter(pk=assignment.pk).update(
            created_at=F("created_at") - timedelta(seconds=10)
        )
        wanted = prefs[assignment.pair.index]
        services.label_set_submit(
            participation=worker,
            assignment_id=assignment.pk,
            labels={a: choice_for(p, assignment.swapped) for a, p in wanted.items()},
            submit_token=uuid.uuid4().hex,
            time_on_task_ms=ms(assignment) if callable(ms) else ms,
        )
        done.append(assignment)


def make_fixed_study():
    """Three workers (w1, w2, w3) label the same four overlap pairs."""
    study = make_study(n_pairs=4, overlap_pairs=4, labels_per_worker=4)
    for index, label in SCRIPT_SPEED.items():
        Pair.objects.filter(study=study, index=index).update(
            synthetic={"labels": {"speed": label}}
        )
    workers = []
    for k in range(3):
        worker = make_worker(study, f"w{k + 1}-{uuid.uuid4().hex[:6]}")
        prefs = {i: {"speed": SPEED[i][k], "torso_height": TORSO} for i in SPEED}
        submit_preferences(worker, prefs)
        workers.append(worker)
    return study, workers


def write_behaviour_file(dataset_row, path, *, steps=1200, episode=600):
    """A hand-built Walker dataset at ``path``, pointed to by ``dataset_row``.

    ``observations[t, j] = t + j / 100`` and ``actions[t, j] = -t - j / 10``,
    so a segment's rows say where they came from.
    """
    t = np.arange(steps)[:, None]
    qpos = np.zeros((steps, 9))
    qpos[:, 0] = np.linspace(0.0, 12.0, steps)  # walks forward
    qpos[:, 1] = 0.1 * np.sin(t[:, 0] / 20)
    data = BehaviourData(
        observations=(t + np.arange(24)[None, :] / 100).astype(np.float32),
        actions=(-t - np.arange(6)[None, :] / 10).astype(np.float32),
        rewards=np.zeros(steps, np.float32),
        terminals=np.zeros(steps, bool),
        timeouts=np.zeros(steps, bool),
        qpos=qpos,
        qvel=np.full((steps, 9), 0.5),
        episode_ids=(np.arange(steps) // episode).astype(np.int32),
        metadata={"env": "walker"},
    )
    save_dataset(path, data)
    dataset_row.path = str(path)  # absolute: DATASETS_ROOT / path is path
    dataset_row.steps_merged = steps
    dataset_row.save(update_fields=["path", "steps_merged"])
    return data


def _by_name(result):
    return {a.name: a for a in result.attributes}


# --- agreement -------------------------------------------------------------


@pytest.mark.django_db
def test_agreement_with_the_script_counted_by_hand():
    study, _ = make_fixed_study()
    speed = _by_name(quality.study_quality(study=study))["speed"]
    # pair 0: 3 of 3 agree, pair 1: 2 of 3, pair 2 (all Equal = script): 3,
    # pair 3: 2 of 3 (w2 said Equal).
    assert (speed.gt.agree, speed.gt.n) == (10, 12)
    assert speed.gt.percent == pytest.approx(100 * 10 / 12)
    # Masked: pair 2 goes (script Equal) and w2 on pair 3 (worker Equal).
    assert (speed.gt_masked.agree, speed.gt_masked.n) == (7, 8)


@pytest.mark.django_db
def test_inter_annotator_agreement_all_three_and_masked():
    study, _ = make_fixed_study()
    result = quality.study_quality(study=study)
    speed, torso = _by_name(result)["speed"], _by_name(result)["torso_height"]
    assert result.overlap_pairs == 4 and speed.overlap_pairs == 4
    # All three agree on pairs 0 and 2.
    assert (speed.inter.agree, speed.inter.n) == (2, 4)
    # Pairs 2 and 3 have an Equal: of pairs 0 and 1, only 0 agrees.
    assert (speed.inter_masked.agree, speed.inter_masked.n) == (1, 2)
    # No script for torso height here: "not applicable", not 0 %.
    assert torso.gt is None and torso.gt_masked is None
    assert (torso.inter.agree, torso.inter.n) == (4, 4)
    # Everyone gave one value: alpha is undefined rather than a number.
    assert torso.alpha is None


@pytest.mark.django_db
def test_alpha_matches_the_krippendorff_package_on_the_same_matrix():
    study, _ = make_fixed_study()
    speed = _by_name(quality.study_quality(study=study))["speed"]
    matrix = np.array([[SPEED[i][k] for i in range(4)] for k in range(3)], float)
    expected = krippendorff.alpha(
        reliability_data=matrix, level_of_measurement="nominal"
    )
    assert speed.alpha == pytest.approx(expected)


def test_alpha_by_hand_on_a_trivial_matrix():
    # Unit 1: (1, 1, 1), unit 2: (1, 1, -1). Coincidences o_11 = 4,
    # o_1,-1 = o_-1,1 = 1; n_1 = 5, n_-1 = 1, n = 6. D_o = 2/6,
    # D_e = 2 * 5 * 1 / (6 * 5) = 1/3, so alpha = 1 - D_o / D_e = 0.
    assert quality.nominal_alpha(np.array([[1, 1], [1, 1], [1, -1]], float)) == (
        pytest.approx(0.0)
    )
    # Perfect agreement with two values in use: alpha = 1.
    assert quality.nominal_alpha(np.array([[1, -1], [1, -1]], float)) == 1.0
    # Missing ratings (NaN) are skipped; a lone rating pairs with nothing.
    assert quality.nominal_alpha(np.array([[1.0, np.nan], [np.nan, -1.0]])) is None


@pytest.mark.django_db
def test_excluded_workers_are_left_out_unless_asked():
    study, (w1, w2, w3) = make_fixed_study()
    services.worker_set_excluded(participation=w3, excluded=True, reason="test")
    result = quality.study_quality(study=study)
    speed = _by_name(result)["speed"]
    # w1 and w2: pairs 0-2 agree with the script, pair 3 only w1 does.
    assert (speed.gt.agree, speed.gt.n) == (7, 8)
    # Two label sets per pair are not enough for inter-annotator agreement.
    assert speed.inter is None and speed.alpha is None
    assert result.label_sets == 8 and result.label_sets_excluded == 4
    # The worker table still shows the excluded worker.
    rows = {w.participation_id: w for w in result.workers}
    assert rows[w3.pk].excluded and rows[w3.pk].excluded_reason == "test"
    assert rows[w3.pk].label_sets == 4

    everyone = quality.study_quality(study=study, include_excluded=True)
    assert _by_name(everyone)["speed"].gt.n == 12


@pytest.mark.django_db
def test_no_labels_gives_not_applicable_everywhere():
    study = make_study(n_pairs=3)
    result = quality.study_quality(study=study)
    for attribute in result.attributes:
        assert attribute.gt is None and attribute.inter is None
        assert attribute.alpha is None
    assert result.workers == [] and result.label_sets == 0
    assert [title for title, _, _ in result.table_rows()] == [
        "Agreement (gt)",
        "Masked agreement (gt)",
        "Agreement (inter)",
        "Masked agreement (inter)",
        "Krippendorff's alpha (inter)",
    ]


# --- workers and gold ------------------------------------------------------


def _gold_study():
    # Gold pairs' script: speed "left" (+1), torso_height "right" (-1).
    return make_study(n_pairs=4, gold_pairs=2, labels_per_worker=2, gold_rate=1.0)


@pytest.mark.django_db
def test_gold_accuracy_median_time_and_fast_flags():
    study = _gold_study()
    good, bad, idle = (make_worker(study) for _ in range(3))
    right = {"speed": 1, "torso_height": -1}
    half = {"speed": -1, "torso_height": -1}
    times = iter([1000, 8000])
    submit_preferences(good, {4: right, 5: right}, ms=lambda a: next(times))
    submit_preferences(bad, {4: half, 5: half}, ms=5000)
    rows = {w.participation_id: w for w in quality.worker_quality(study=study)}

    assert (rows[good.pk].gold.agree, rows[good.pk].gold.n) == (4, 4)
    assert (rows[bad.pk].gold.agree, rows[bad.pk].gold.n) == (2, 4)
    assert rows[bad.pk].gold.percent == 50.0
    assert rows[good.pk].label_sets == 2
    assert rows[good.pk].median_time_ms == 4500.0  # median of 1000 and 8000
    # 1000 ms is shorter than the 100-step clip (3.3 s): flagged.
    assert rows[good.pk].flagged_fast == 1 and rows[bad.pk].flagged_fast == 0
    assert rows[idle.pk].gold.n == 0 and rows[idle.pk].median_time_ms is None


@pytest.mark.django_db
def test_median_time_falls_back_to_the_server_clock():
    study = _gold_study()
    worker = make_worker(study)
    submit_preferences(worker, {i: {"speed": 1, "torso_height": -1} for i in (4, 5)})
    Assignment.objects.filter(participation=worker).update(
        time_on_task_ms=None, server_time_ms=7000
    )
    (row,) = quality.worker_quality(study=study)
    assert row.median_time_ms == 7000.0


@pytest.mark.django_db
def test_exclude_below_threshold_only_judges_workers_with_enough_gold():
    study = _gold_study()
    good, bad, idle = (make_worker(study) for _ in range(3))
    submit_preferences(good, {i: {"speed": 1, "torso_height": -1} for i in (4, 5)})
    submit_preferences(bad, {i: {"speed": -1, "torso_height": -1} for i in (4, 5)})

    # 4 gold judgements each; asking for 5 judges no one.
    assert (
        services.workers_exclude_below(
            study=study, min_gold_accuracy=0.75, min_gold_labels=5
        )
        == []
    )
    excluded = services.workers_exclude_below(
        study=study, min_gold_accuracy=0.75, min_gold_labels=4
    )
    assert [p.pk for p in excluded] == [bad.pk]
    bad.refresh_from_db()
    assert (
        bad.excluded and "50%" in bad.excluded_reason and "(2/4)" in bad.excluded_reason
    )
    assert not Participation.objects.get(pk=good.pk).excluded
    assert not Participation.objects.get(pk=idle.pk).excluded
    # Labels stay stored.
    assert Assignment.objects.filter(participation=bad, status="submitted").count() == 2

    # Included again by hand, and the reason is cleared.
    services.worker_set_excluded(participation=bad, excluded=False, reason="")
    bad.refresh_from_db()
    assert not bad.excluded and bad.excluded_reason == ""


@pytest.mark.django_db
def test_exclude_below_refuses_a_percentage_for_a_share():
    study = _gold_study()
    with pytest.raises(services.ServiceError, match="share from 0 to 1"):
        services.workers_exclude_below(study=study, min_gold_accuracy=60)
