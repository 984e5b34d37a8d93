import threading
import uuid
from collections import Counter
from datetime import timedelta

import pytest
from django.db import close_old_connections, connection
from django.utils import timezone

from annotation import services
from annotation.models import Assignment, Label, Pair, Participation
from tests.annotation.factories import labels_for, make_study, make_worker


def _submit(worker, assignment, choice="left", token=None, ms=5000):
    return services.label_set_submit(
        participation=worker,
        assignment_id=assignment.pk,
        labels=labels_for(worker.study, choice),
        submit_token=token or uuid.uuid4().hex,
        time_on_task_ms=ms,
    )


@pytest.mark.django_db
def test_the_unfinished_assignment_comes_back_first():
    study = make_study()
    worker = make_worker(study)
    first = services.assignment_next(participation=worker).assignment
    again = services.assignment_next(participation=worker).assignment
    assert first is not None and first.pk == again.pk


@pytest.mark.django_db
def test_a_worker_never_gets_the_same_pair_twice_and_stops_at_quota():
    study = make_study(n_pairs=8, labels_per_worker=8)
    worker = make_worker(study)
    seen = []
    for _ in range(8):
        nxt = services.assignment_next(participation=worker)
        seen.append(nxt.assignment.pair_id)
        _submit(worker, nxt.assignment)
    assert len(set(seen)) == 8
    nxt = services.assignment_next(participation=worker)
    assert nxt.finished and nxt.assignment is None and nxt.done == 8


@pytest.mark.django_db
def test_overlap_pairs_fill_up_to_three_workers_before_new_pairs_open():
    study = make_study(n_pairs=5, overlap_pairs=1, labels_per_worker=1)
    workers = [make_worker(study) for _ in range(5)]
    pairs = [services.assignment_next(participation=w).assignment.pair for w in workers]
    counts = Counter(p.index for p in pairs)
    assert counts[0] == 3  # the overlap pair, started first, is filled first
    assert all(n == 1 for i, n in counts.items() if i != 0)


@pytest.mark.django_db
def test_a_pair_is_marked_filled_once_its_quota_is_submitted_and_gold_never():
    study = make_study(n_pairs=2, overlap_pairs=1, gold_pairs=1, labels_per_worker=3)
    workers = [make_worker(study) for _ in range(3)]
    overlap = Pair.objects.get(study=study, index=0)
    gold = Pair.objects.get(study=study, is_gold=True)
    for i, worker in enumerate(workers):
        assignment = services.assignment_next(participation=worker).assignment
        assert assignment.pair_id == overlap.pk
        _submit(worker, assignment)
        overlap.refresh_from_db()
        assert overlap.filled is (i == 2)  # quota 3: filled by the third
    # A gold pair has no quota: labelled by everyone, it stays open.
    for worker in workers:
        theirs = Assignment.objects.create(
            participation=worker,
            pair=gold,
            swapped=False,
            is_gold=True,
            expires_at=timezone.now() + timedelta(minutes=5),
        )
        _submit(worker, theirs)
    gold.refresh_from_db()
    assert not gold.filled


@pytest.mark.django_db
def test_the_filled_hint_is_only_a_hint_the_count_decides():
    """A pair whose slots are all taken but not (yet) marked filled, as after
    an import of old assignments, is never handed out again."""
    study = make_study(n_pairs=2, labels_per_worker=2)
    first, second = make_worker(study), make_worker(study)
    taken = services.assignment_next(participation=first).assignment
    _submit(first, taken)
    Pair.objects.filter(pk=taken.pair_id).update(filled=False)
    assert services.assignment_next(participation=second).assignment.pair_id != (
        taken.pair_id
    )


@pytest.mark.django_db
def test_the_migration_marks_the_pairs_already_filled():
    import importlib

    from django.apps import apps

    migration = importlib.import_module("annotation.migrations.0007_pair_filled")
    study = make_study(n_pairs=2, labels_per_worker=2)
    worker = make_worker(study)
    taken = services.assignment_next(participation=worker).assignment
    _submit(worker, taken)
    Pair.objects.filter(study=study).update(filled=False)
    migration.fill(apps, None)
    assert set(Pair.objects.filter(study=study, filled=True)) == {taken.pair}


@pytest.mark.django_db
def test_no_pair_beyond_its_quota_and_none_when_all_taken():
    study = make_study(n_pairs=2, labels_per_worker=2)
    a, b, c = (make_worker(study) for _ in range(3))
    assert services.assignment_next(participation=a).assignment is not None
    assert services.assignment_next(participation=b).assignment is not None
    nxt = services.assignment_next(participation=c)
    assert nxt.assignment is None and not nxt.finished


@pytest.mark.django_db
def test_gold_pairs_are_mixed_in_at_the_configured_rate():
    study = make_study(n_pairs=40, gold_pairs=6, labels_per_worker=30, gold_rate=0.2)
    worker = make_worker(study)
    gold = 0
    for _ in range(30):
        a = services.assignment_next(participation=worker).assignment
        gold += a.is_gold
        _submit(worker, a)
    assert 1 <= gold <= 6  # about 6 of 30 wanted, at most the 6 that exist
    # every worker may see the same gold pair: gold has no quota
    other = make_worker(study)
    study.gold_rate = 1.0
    study.save()
    assert services.assignment_next(participation=other).assignment.is_gold


@pytest.mark.django_db
def test_expired_assignments_return_to_the_pool():
    study = make_study(n_pairs=1, labels_per_worker=1)
    a, b = make_worker(study), make_worker(study)
    first = services.assignment_next(participation=a).assignment
    assert services.assignment_next(participation=b).assignment is None
    Assignment.objects.filter(pk=first.pk).update(
        expires_at=timezone.now() - timedelta(seconds=1)
    )
    taken = services.assignment_next(participation=b).assignment
    assert taken is not None and taken.pair_id == first.pair_id
    # The lapsed assignment no longer holds the slot and can't be submitted.
    with pytest.raises(services.Conflict, match="expired"):
        _submit(a, first)
    assert not Label.objects.filter(assignment=first).exists()
    # Its owner coming back finds it expired (and gets no pair: none is open).
    assert services.assignment_next(participation=a).assignment is None
    first.refresh_from_db()
    assert first.status == Assignment.Status.EXPIRED


@pytest.mark.django_db
def test_a_resent_submit_stores_one_label_set():
    study = make_study()
    worker = make_worker(study)
    a = services.assignment_next(participation=worker).assignment
    first = _submit(worker, a, token="token-123456")
    again = _submit(worker, a, token="token-123456")
    assert first.created and not again.created
    assert Label.objects.filter(assignment=a).count() == len(study.attributes)
    with pytest.raises(services.Conflict, match="submitted already"):
        _submit(worker, a, token="another-token-1")


@pytest.mark.django_db
def test_labels_are_stored_relative_to_the_pair_whatever_the_side_order():
    study = make_study(n_pairs=12, labels_per_worker=12)
    worker = make_worker(study)
    swaps = set()
    for _ in range(12):
        a = services.assignment_next(participation=worker).assignment
        _submit(worker, a, choice="left")
        swaps.add(a.swapped)
        expected = -1 if a.swapped else 1
        assert set(
            Label.objects.filter(assignment=a).values_list("preference", flat=True)
        ) == {expected}
    assert swaps == {True, False}  # the order really is randomised


@pytest.mark.django_db
@pytest.mark.parametrize(
    "labels, message",
    [
        ({"speed": "left", "torso_height": "up"}, "must be one of left, equal, right"),
        (
            {"speed": "left", "torso_height": "left", "humour": "left"},
            "not in this study: humour",
        ),
        ({"speed": "left"}, "missing labels for: torso_height"),
        (["left", "right"], "must be an object"),
        ({"speed": 1, "torso_height": "left"}, "must be one of"),
    ],
)
def test_bad_label_sets_are_refused_and_nothing_is_stored(labels, message):
    study = make_study()
    worker = make_worker(study)
    a = services.assignment_next(participation=worker).assignment
    with pytest.raises(services.ServiceError, match=message):
        services.label_set_submit(
            participation=worker,
            assignment_id=a.pk,
            labels=labels,
            submit_token="token-123456",
            time_on_task_ms=4000,
        )
    assert not Label.objects.exists()
    a.refresh_from_db()
    assert a.status == Assignment.Status.ACTIVE


@pytest.mark.django_db
def test_someone_elses_assignment_is_refused():
    study = make_study()
    a, b = make_worker(study), make_worker(study)
    theirs = services.assignment_next(participation=a).assignment
    with pytest.raises(services.NotYours):
        _submit(b, theirs)
    assert not Label.objects.exists()


@pytest.mark.django_db
def test_fast_label_sets_are_flagged_and_completion_code_comes_last():
    study = make_study(n_pairs=3, labels_per_worker=2)
    worker = make_worker(study)
    a = services.assignment_next(participation=worker).assignment
    _submit(worker, a, ms=800)  # faster than the 3.3 s clip
    a.refresh_from_db()
    assert a.flagged_fast
    worker.refresh_from_db()
    assert worker.completion_code == ""
    b = services.assignment_next(participation=worker).assignment
    Assignment.objects.filter(pk=b.pk).update(
        created_at=timezone.now() - timedelta(seconds=10)
    )
    _submit(worker, b, ms=6000)
    b.refresh_from_db()
    assert not b.flagged_fast
    worker.refresh_from_db()
    assert worker.completion_code and worker.completed_at


@pytest.mark.django_db
def test_platform_parameters_are_stored_and_bad_ones_refused():
    study = make_study()
    p = services.participation_enter(
        study=study,
        user=None,
        params={"PROLIFIC_PID": "5f1a2b", "STUDY_ID": "st-9", "SESSION_ID": "se.1"},
        via="invitation",
    )
    assert (p.prolific_pid, p.platform_study_id, p.platform_session_id) == (
        "5f1a2b",
        "st-9",
        "se.1",
    )
    assert p.user.groups.filter(name="annotator").exists()
    # The same ID from another browser (nobody logged in) does not get it; the
    # browser that has it (its user) continues.
    with pytest.raises(services.AlreadyTakingPart, match="5f1a2b"):
        services.participation_enter(
            study=study, user=None, params={"PROLIFIC_PID": "5f1a2b"}, via="code"
        )
    again = services.participation_enter(
        study=study, user=p.user, params={"PROLIFIC_PID": "5f1a2b"}, via="code"
    )
    assert again.pk == p.pk
    with pytest.raises(services.ServiceError, match="PROLIFIC_PID"):
        services.participation_enter(
            study=study, user=None, params={"PROLIFIC_PID": "<script>"}, via="code"
        )


@pytest.mark.django_db(transaction=True)
def test_concurrent_workers_never_overfill_a_pair_or_lose_a_label():
    """Eight threads, each its own database connection, label as fast as they can."""
    study = make_study(n_pairs=30, overlap_pairs=5, labels_per_worker=8)
    workers = [make_worker(study) for _ in range(8)]
    errors = []
    sent = Counter()
    barrier = threading.Barrier(len(workers))

    def run(worker_id):
        try:
            worker = Participation.objects.select_related("study").get(pk=worker_id)
            barrier.wait()
            while True:
                nxt = services.assignment_next(participation=worker)
                if nxt.assignment is None:
                    break
                token = uuid.uuid4().hex
                for _ in range(2):  # a double click: the same submit twice
                    _submit(worker, nxt.assignment, token=token)
                sent[worker_id] += 1
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(repr(exc))
        finally:
            connection.close()

    threads = [threading.Thread(target=run, args=(w.pk,)) for w in workers]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    close_old_connections()
    assert not errors, errors
    submitted = Assignment.objects.filter(status=Assignment.Status.SUBMITTED)
    per_pair = Counter(submitted.values_list("pair__index", flat=True))
    quotas = dict(study.pairs.values_list("index", "quota"))
    assert all(n <= quotas[i] for i, n in per_pair.items()), per_pair
    # 25 single pairs + 5 overlap pairs x 3 = 40 slots, fewer than 8 x 8 wanted:
    # every slot is filled once, and every label set sent is stored once.
    assert sum(sent.values()) == submitted.count() == 40
    assert Label.objects.count() == 40 * len(study.attributes)
