"""Evaluator questionnaires: building one from a trained planner, handing
questions out balanced, the evaluator's pages and answers, and the results
(accuracy table and t-tests) checked against values worked out by hand."""

from __future__ import annotations

import csv
import io
import json
import re
from collections import Counter
from pathlib import Path

import imageio_ffmpeg
import pytest
import torch
from django.conf import settings
from django.test import Client
from django.urls import reverse
from scipy import stats

from annotation import services, tasks
from annotation.models import Job, ModelArtifact, Question, Questionnaire, Role
from tests.annotation.factories import make_admin, make_study, make_worker
from tests.annotation.questionnaire_factories import (
    answer_by_levels,
    make_questionnaire,
    make_respondent,
)
from tests.annotation.test_evaluation_job import TINY_SPEC

torch.set_num_threads(1)

# AlignDiff and one baseline, no switching or covering runs: the smallest run
# that publishes a planner with a baseline beside it.
BUILD_SPEC = {
    **TINY_SPEC,
    "algorithms": ["AlignDiff", "GC"],
    "train_steps": {"AlignDiff": 20, "GC": 20},
    "train_options": {},
    "switching": False,
    "covering": [],
}


def _answer(client: Client, code: str, question: int, answer, **extra):
    return client.post(
        reverse("questionnaire_answer", args=[code]),
        json.dumps({"question": question, "answer": answer, **extra}),
        content_type="application/json",
    )


# --- building from a trained planner ------------------------------------------


def test_admin_builds_a_questionnaire_from_a_trained_planner(tiny_dataset, client):
    owner = services.user_create_with_role(
        username="boss", password="pw-boss-123", role=Role.ADMIN
    )
    study = services.study_create(
        name="evaluated", dataset=tiny_dataset, n_pairs=4, gold_rate=0, owner=owner
    )
    evaluation = services.job_run(
        job=Job.objects.create(
            kind=Job.Kind.EVALUATE,
            study=study,
            config={"spec": BUILD_SPEC, "model": None},
            created_by=owner,
        )
    )
    assert evaluation.status == Job.Status.DONE, evaluation.error + evaluation.log
    planner = ModelArtifact.objects.get(kind=ModelArtifact.Kind.PLANNER)
    assert services.planner_algorithms(planner=planner) == ["AlignDiff", "GC"]

    client.force_login(owner)
    results = client.get(reverse("study_results", args=[study.pk])).content.decode()
    assert 'id="build-questionnaire"' in results
    form = client.get(reverse("questionnaire_new", args=[study.pk]))
    assert form.status_code == 200
    assert f'value="{planner.pk}"' in form.content.decode()
    # The form starts with what the planner's run trained checked: AlignDiff
    # and GC, not SM or TDL (building with those would be refused).
    checked = re.findall(
        r'<input type="checkbox" name="algorithms" value="(\w+)"[^>]*checked',
        form.content.decode(),
    )
    assert checked == ["AlignDiff", "GC"]
    response = client.post(
        reverse("questionnaire_new", args=[study.pk]),
        {
            "name": "Walker sorting",
            "planners": [planner.pk],
            "algorithms": ["AlignDiff", "GC"],
            "attributes": ["speed", "torso_height", "humanness"],
            "sets_per_cell": "1",
            "sets_per_evaluator": "3",
            "seconds": "0.5",
            "before_seconds": "0.1",
            "video_size": "160x120",
            "seed": "0",
        },
    )
    assert response.status_code == 302, response.content.decode()[:500]
    questionnaire = Questionnaire.objects.get()
    assert response["Location"] == questionnaire.get_absolute_url()
    assert questionnaire.status == Questionnaire.Status.BUILDING
    job = questionnaire.build_job
    assert job.kind == Job.Kind.VIDEO_SETS

    assert tasks.run_job(job.pk) == Job.Status.DONE  # the Celery task, directly
    job.refresh_from_db()
    questionnaire.refresh_from_db()
    assert questionnaire.status == Questionnaire.Status.OPEN, job.error + job.log
    assert job.progress == 1.0 and job.metrics["video_sets"] == 4

    # humanness had no labels in this run: only speed and torso height.
    sets = list(questionnaire.video_sets.order_by("algorithm", "attribute"))
    assert [(s.algorithm, s.attribute) for s in sets] == [
        ("AlignDiff", "speed"),
        ("AlignDiff", "torso_height"),
        ("GC", "speed"),
        ("GC", "torso_height"),
    ]
    assert len({s.start_step for s in sets}) == 1  # one start state for all
    for video_set in sets:
        assert video_set.levels == [0.1, 0.5, 0.9]
        assert video_set.label_type == "synthetic" and video_set.planner == planner
        assert 0.0 <= video_set.current_strength <= 1.0
        assert video_set.before_seconds == pytest.approx(0.1)
        for clip in video_set.clips:
            path = Path(settings.MEDIA_ROOT) / clip
            assert imageio_ffmpeg.count_frames_and_secs(str(path))[0] == 21
            # A random token alone names the file: nothing of the algorithm or
            # the level (a name like "gc-0.9.mp4" would give the answer away).
            assert re.fullmatch(r"[A-Za-z0-9_-]{16}\.mp4", path.name), path.name
        before = Path(settings.MEDIA_ROOT) / video_set.before_clip
        assert imageio_ffmpeg.count_frames_and_secs(str(before))[0] == 5

    assert client.get(job.get_absolute_url()).status_code == 200

    # A worker that died mid-job: the job runs again and keeps what it made.
    made = {
        s.pk: (Path(settings.MEDIA_ROOT) / s.clips[0]).stat().st_mtime_ns for s in sets
    }
    Job.objects.filter(pk=job.pk).update(status=Job.Status.RUNNING)
    assert services.job_run(job=job).status == Job.Status.DONE
    again = {
        s.pk: (Path(settings.MEDIA_ROOT) / s.clips[0]).stat().st_mtime_ns
        for s in questionnaire.video_sets.all()
    }
    assert again == made
    detail = client.get(questionnaire.get_absolute_url()).content.decode()
    assert detail.count('<tr data-algorithm="') == 4
    assert 'id="evaluator-link"' in detail
    status = client.get(reverse("questionnaire_status", args=[questionnaire.pk]))
    assert status.json()["status"] == "open" and status.json()["video_sets"] == 4

    # An evaluator answers one question; the results page counts it.
    evaluator = Client()
    entry = evaluator.post(
        reverse("questionnaire_join", args=[questionnaire.code]), {"PROLIFIC_PID": "p1"}
    )
    assert entry["Location"] == reverse(
        "questionnaire_consent", args=[questionnaire.code]
    )
    evaluator.post(entry["Location"], {"agree": "yes"})
    evaluator.post(
        reverse("questionnaire_about", args=[questionnaire.code]),
        {
            "gender": "female",
            "age_band": "25-34",
            "education": "master",
            "ai_experience": "none",
        },
    )
    page = evaluator.get(reverse("questionnaire_question", args=[questionnaire.code]))
    assert page.status_code == 200
    question = Question.objects.get(respondent__prolific_pid="p1", position=0)
    assert (
        _answer(evaluator, questionnaire.code, question.pk, [0, 1, 2]).status_code
        == 201
    )
    results = client.get(reverse("questionnaire_results", args=[questionnaire.pk]))
    html = results.content.decode()
    assert 'data-total="1"' in html and 'id="t-test-table"' in html


def test_building_refuses_what_it_cannot_render(db):
    study = make_study(n_pairs=1)
    owner = make_admin("qowner", owns=[study])
    planner = ModelArtifact.objects.create(
        kind=ModelArtifact.Kind.PLANNER,
        env="walker",
        version=1,
        study=study,
        path="models/planner/walker/v1-x",
        config={"labelled": ["speed"]},
        data_hash="x",
    )
    common = {
        "study": study,
        "name": "q",
        "planners": [planner],
        "sets_per_cell": 2,
        "created_by": owner,
    }
    with pytest.raises(services.ServiceError, match="has no GC model"):
        services.questionnaire_create(
            **common,
            algorithms=["AlignDiff", "GC"],
            attributes=["speed"],
            sets_per_evaluator=1,
        )
    with pytest.raises(services.ServiceError, match="learnt any of the chosen"):
        services.questionnaire_create(
            **common,
            algorithms=["AlignDiff"],
            attributes=["stride"],
            sets_per_evaluator=1,
        )
    with pytest.raises(services.ServiceError, match="from 1 to the 2 video sets"):
        services.questionnaire_create(
            **common,
            algorithms=["AlignDiff"],
            attributes=["speed"],
            sets_per_evaluator=3,
        )
    assert not Questionnaire.objects.exists() and not Job.objects.exists()


def test_a_planner_from_a_human_labelled_attribute_model_has_human_labels(db):
    study = make_study(n_pairs=1)
    asm = {}
    for source in ("synthetic", "study"):
        asm[source] = ModelArtifact.objects.create(
            kind=ModelArtifact.Kind.ASM,
            env="walker",
            version=len(asm) + 1,
            study=study,
            path=f"models/asm/walker/v{len(asm) + 1}-x",
            metrics={"source": source},
            data_hash="x",
        )
    label_types = []
    for model in (None, asm["synthetic"].pk, asm["study"].pk):
        run = Job.objects.create(
            kind=Job.Kind.EVALUATE, study=study, config={"model": model}
        )
        planner = ModelArtifact.objects.create(
            kind=ModelArtifact.Kind.PLANNER,
            env="walker",
            version=run.pk,
            study=study,
            path=f"models/planner/walker/v{run.pk}-x",
            config={"evaluation_job": run.pk, "labelled": ["speed"]},
            data_hash="x",
        )
        label_types.append(services.planner_label_type(planner=planner))
    assert label_types == ["synthetic", "synthetic", "human"]


# --- handing out ----------------------------------------------------------------


def test_questions_are_balanced_within_and_across_evaluators(db):
    study = make_study(n_pairs=1)
    # 2 algorithms x 2 attributes = 4 conditions, 2 sets each.
    questionnaire = make_questionnaire(study, sets_per_cell=2, sets_per_evaluator=4)
    respondents = [make_respondent(questionnaire) for _ in range(4)]
    uses = Counter()
    for respondent in respondents:
        questions = list(respondent.questions.select_related("video_set"))
        cells = Counter(
            (q.video_set.algorithm, q.video_set.attribute) for q in questions
        )
        assert len(cells) == 4 and set(cells.values()) == {1}  # one per condition
        assert sorted(q.position for q in questions) == [0, 1, 2, 3]
        for q in questions:
            assert sorted(q.order) == [0, 1, 2]
            uses[q.video_set_id] += 1
    assert sorted(uses.values()) == [2] * 8  # every set asked equally often
    # Fewer questions than conditions: the next evaluators get the others.
    small = make_questionnaire(study, sets_per_cell=1, sets_per_evaluator=2)
    first, second = make_respondent(small), make_respondent(small)
    seen = [
        {(q.video_set.algorithm, q.video_set.attribute) for q in r.questions.all()}
        for r in (first, second)
    ]
    assert len(seen[0] | seen[1]) == 4


def test_a_questionnaire_still_rendering_cannot_be_joined(db, client):
    study = make_study(n_pairs=1)
    building = make_questionnaire(study, status=Questionnaire.Status.BUILDING)
    response = client.get(reverse("questionnaire_join", args=[building.code]))
    assert response.status_code == 409
    assert "not open yet" in response.content.decode()
    assert not building.respondents.exists()


# --- the evaluator's flow ----------------------------------------------------------


def test_evaluator_flow_answers_once_each_and_gets_a_code(db):
    study = make_study(n_pairs=1)
    questionnaire = make_questionnaire(
        study, sets_per_cell=1, sets_per_evaluator=2, before=True
    )
    code = questionnaire.code
    client = Client()
    join_url = reverse("questionnaire_join", args=[code])
    start = client.get(join_url + "?PROLIFIC_PID=ab1")
    assert start.status_code == 200 and not questionnaire.respondents.exists()
    assert 'name="PROLIFIC_PID" value="ab1"' in start.content.decode()
    entry = client.post(join_url, {"PROLIFIC_PID": "ab1"})
    assert entry.status_code == 302
    respondent = questionnaire.respondents.get()
    assert (
        respondent.user.username.startswith("e-") and respondent.prolific_pid == "ab1"
    )
    assert respondent.user.groups.filter(name=Role.EVALUATOR.value).exists()
    assert respondent.questions.count() == 2

    # Consent, then the four questions about the evaluator, in this order.
    question_url = reverse("questionnaire_question", args=[code])
    assert client.get(question_url)["Location"].endswith("/consent/")
    assert client.post(entry["Location"], {}).status_code == 400
    client.post(entry["Location"], {"agree": "yes"})
    about = reverse("questionnaire_about", args=[code])
    assert client.get(question_url)["Location"] == about
    page = client.get(about).content.decode()
    assert page.count('value="unsaid"') == 4  # "prefer not to say" for each
    refused = client.post(about, {"gender": "male", "age_band": "25-34"})
    assert refused.status_code == 400
    respondent.refresh_from_db()
    assert respondent.demographics_at is None and respondent.gender == ""
    answers = {
        "gender": "unsaid",
        "age_band": "18-24",
        "education": "bachelor",
        "ai_experience": "work",
    }
    assert client.post(about, answers)["Location"] == question_url
    respondent.refresh_from_db()
    assert (respondent.gender, respondent.ai_experience) == ("unsaid", "work")

    # The question page: description, explanation, before-video, three videos
    # in the question's shuffled order, nothing telling level or algorithm.
    page = client.get(question_url)
    html = page.content.decode()
    first = respondent.questions.select_related("video_set").get(position=0)
    video_set = first.video_set
    assert first.served_at is not None
    assert "Walker is a bipedal robot" in html and "3-second video" in html
    assert 'id="current-strength">0.42<' in html
    shown = [video_set.urls[clip] for clip in first.order]
    positions = [html.index(f'src="{url}"') for url in shown]
    assert positions == sorted(positions)
    main = html.split("<main>", 1)[1]  # (the brand in the top bar is the app's)
    assert "AlignDiff" not in main and "0.9)" in main  # only the scale is named

    # Bad answers are refused and leave nothing stored.
    for answer, status, says in [
        ([1, 1, 0], 400, "1 is given to more than one video"),
        ([0, 1, 3], 400, "3 is not an answer"),
        ([0, 1, "x"], 400, "not an answer"),
        ([0, 1], 400, "exactly 3 answers"),
    ]:
        response = _answer(client, code, first.pk, answer)
        assert response.status_code == status and says in response.json()["error"]
    first.refresh_from_db()
    assert first.answered_at is None and first.answer is None

    # Right order, with a None for one video: stored, but wrong.
    answer = answer_by_levels(first, [0, None, 2])
    stored = _answer(client, code, first.pk, answer, time_on_task_ms=6500)
    assert stored.status_code == 201 and stored.json()["done"] == 1
    first.refresh_from_db()
    assert first.answer == answer and first.ranks == [0, None, 2]
    assert first.correct is False and first.time_on_task_ms == 6500
    replay = _answer(client, code, first.pk, answer, time_on_task_ms=6500)
    assert replay.status_code == 409 and replay.json()["already_stored"]
    assert "answered already" in replay.json()["error"]
    assert Question.objects.filter(answered_at__isnull=False).count() == 1

    # Not done yet; save and stop gives a link that resumes from anywhere.
    assert client.get(reverse("questionnaire_done", args=[code]))["Location"] == (
        question_url
    )
    paused = client.get(reverse("questionnaire_paused", args=[code])).content.decode()
    assert 'id="paused-done">1<' in paused
    elsewhere = Client()
    resumed = elsewhere.get(
        reverse("questionnaire_resume", args=[respondent.resume_token])
    )
    assert resumed["Location"] == question_url
    second = respondent.questions.get(position=1)
    assert (
        f'data-question="{second.pk}"' in elsewhere.get(question_url).content.decode()
    )
    done = _answer(elsewhere, code, second.pk, answer_by_levels(second, [0, 1, 2]))
    assert done.json()["finished"] and done.json()["next_url"].endswith("/done/")
    respondent.refresh_from_db()
    assert respondent.completion_code and respondent.completed_at
    page = elsewhere.get(reverse("questionnaire_done", args=[code])).content.decode()
    assert respondent.completion_code in page
    # The resume link moved the work: the first browser is logged out.
    assert client.get(question_url)["Location"].startswith(reverse("login"))


def test_an_answer_to_someone_elses_question_is_refused(db):
    study = make_study(n_pairs=1)
    questionnaire = make_questionnaire(study)
    mine, theirs = make_respondent(questionnaire), make_respondent(questionnaire)
    their_question = services.question_current(respondent=theirs).question
    with pytest.raises(services.NotYours, match="not one of yours"):
        services.question_answer(
            respondent=mine,
            question_id=their_question.pk,
            answer=[0, 1, 2],
            time_on_task_ms=None,
        )
    unserved = mine.questions.get(position=1)
    with pytest.raises(services.Conflict, match="not been shown"):
        services.question_answer(
            respondent=mine,
            question_id=unserved.pk,
            answer=[0, 1, 2],
            time_on_task_ms=1,
        )
    assert not Question.objects.filter(answered_at__isnull=False).exists()


def test_an_annotator_account_is_not_opened_by_an_evaluator_link(db):
    """A platform annotator keeps their own account and resume link."""
    study = make_study(n_pairs=1)
    questionnaire = make_questionnaire(study)
    worker = make_worker(study, "anna")  # has a password
    respondent = make_respondent(questionnaire, worker.user)
    assert respondent.user == worker.user
    response = Client().get(
        reverse("questionnaire_resume", args=[respondent.resume_token])
    )
    assert "/login/" in response["Location"]


# --- results ------------------------------------------------------------------------


@pytest.fixture
def answered(db):
    """Six evaluators and fixed answers, worked out by hand below.

    Walker, synthetic labels, 2 algorithms x 2 attributes x 1 set; every
    evaluator gets all 4 sets. Per evaluator, the sets they sort right:

    ======= ======== ============ ========== =========================
    who     gender   experience   right      accuracy
    ======= ======== ============ ========== =========================
    m1      male     none         4 of 4     1.00
    m2      male     work         3 of 4     0.75
    m3      male     studied      1 of 4     0.25
    f1      female   none         2 of 4     0.50
    f2      female   none         2 of 4     0.50
    u1      unsaid   unsaid       0 of 4     0.00
    ======= ======== ============ ========== =========================
    """
    study = make_study(n_pairs=1)
    owner = make_admin("results-owner", owns=[study])
    questionnaire = make_questionnaire(study, sets_per_cell=1, sets_per_evaluator=4)
    people = [
        ("male", "none", 4),
        ("male", "work", 3),
        ("male", "studied", 1),
        ("female", "none", 2),
        ("female", "none", 2),
        ("unsaid", "unsaid", 0),
    ]
    # Which sets an evaluator gets right: AlignDiff first, speed before torso.
    order = [("AlignDiff", "speed"), ("AlignDiff", "torso_height"), ("GC", "speed")]
    order.append(("GC", "torso_height"))
    for gender, experience, right in people:
        respondent = make_respondent(
            questionnaire, demographics={"gender": gender, "ai_experience": experience}
        )
        good = set(order[:right])
        for _ in range(4):
            question = services.question_current(respondent=respondent).question
            key = (question.video_set.algorithm, question.video_set.attribute)
            services.question_answer(
                respondent=respondent,
                question_id=question.pk,
                answer=answer_by_levels(
                    question, [0, 1, 2] if key in good else [1, 0, None]
                ),
                time_on_task_ms=3000,
            )
    return questionnaire, owner


def test_accuracy_counts_from_the_stored_answers(answered, client):
    questionnaire, owner = answered
    from annotation import selectors

    table = selectors.questionnaire_accuracy_table(questionnaire=questionnaire)
    assert table["algorithms"] == ["GC", "AlignDiff"]
    (block,) = table["blocks"]
    assert block["name"] == "synthetic"
    rows = {row["attribute"]: row["cells"] for row in block["rows"]}
    # AlignDiff speed right for m1, m2, m3, f1, f2 (5 of 6); torso for m1, m2,
    # f1, f2 (4 of 6). GC speed for m1, m2 (2 of 6); GC torso for m1 (1 of 6).
    gc, aligndiff = 0, 1
    assert (rows["speed"][aligndiff].correct, rows["speed"][aligndiff].total) == (5, 6)
    assert rows["torso_height"][aligndiff].correct == 4
    assert (rows["speed"][gc].correct, rows["torso_height"][gc].correct) == (2, 1)
    assert (rows[None][aligndiff].correct, rows[None][aligndiff].total) == (9, 12)
    assert block["average"] == [pytest.approx(3 / 12), pytest.approx(9 / 12)]

    client.force_login(owner)
    page = client.get(reverse("questionnaire_results", args=[questionnaire.pk]))
    html = page.content.decode()
    assert page.status_code == 200
    assert "75.00% <span" in html and 'data-correct="9" data-total="12"' in html
    assert "25.00%" in html  # GC's average


# The reference call on the female group (0.5, 0.5) warns about its zero variance.
@pytest.mark.filterwarnings("ignore:Precision loss:RuntimeWarning")
def test_t_tests_match_scipy_on_the_evaluators_accuracies(answered, client):
    questionnaire, owner = answered
    from annotation import selectors

    rows = selectors.questionnaire_t_tests(questionnaire=questionnaire)
    assert [row["label"] for row in rows] == [
        "Male/Female",
        "No experience/Experienced",
    ]
    gender, experience = (row["test"] for row in rows)
    # Male 1.00, 0.75, 0.25 against female 0.50, 0.50 ("unsaid" is left out).
    reference = stats.ttest_ind([1.0, 0.75, 0.25], [0.5, 0.5], equal_var=False)
    assert gender.t == pytest.approx(float(reference.statistic), rel=1e-12)
    assert gender.p == pytest.approx(float(reference.pvalue), rel=1e-12)
    assert (gender.n_a, gender.n_b) == (3, 2)
    # By hand: mean 2/3 - 1/2 = 1/6; the male variance is 7/48 and the female 0,
    # so se = sqrt(7/48 / 3) and t = (1/6) / se.
    assert gender.t == pytest.approx((1 / 6) / (7 / 144) ** 0.5, rel=1e-12)
    # No experience (1.00, 0.50, 0.50) against experienced (0.75, 0.25).
    reference = stats.ttest_ind([1.0, 0.5, 0.5], [0.75, 0.25], equal_var=False)
    assert experience.p == pytest.approx(float(reference.pvalue), rel=1e-12)
    assert (experience.n_a, experience.n_b) == (3, 2)

    client.force_login(owner)
    url = reverse("questionnaire_results", args=[questionnaire.pk])
    html = client.get(url).content.decode()
    assert f"{gender.t:.4f}" in html and f"{gender.p:.4f}" in html
    assert "Welch" in html and "equal_var=False" in html
    # Any split on request: the two men with an answer about AI.
    custom = client.get(url, {"field": "ai_experience", "a": ["none"], "b": ["work"]})
    assert custom.status_code == 200
    assert 'data-split="No experience with AI/I work with AI or machine learning"' in (
        custom.content.decode()
    )
    refused = client.get(url, {"field": "gender", "a": ["male"], "b": ["male"]})
    assert refused.status_code == 400
    assert "male is in both groups" in refused.content.decode()


def test_every_answer_exports_as_csv_and_json_lines(answered, client):
    questionnaire, owner = answered
    client.force_login(owner)
    lines = (
        client.get(reverse("questionnaire_export", args=[questionnaire.pk, "jsonl"]))
        .content.decode()
        .splitlines()
    )
    assert len(lines) == 24
    row = json.loads(lines[0])
    for key in ("evaluator", "gender", "age_band", "education", "ai_experience"):
        assert key in row
    assert row["levels"] == [0.1, 0.5, 0.9] and row["time_on_task_ms"] == 3000
    assert sorted(row["shown_levels"]) == row["levels"]
    assert row["algorithm"] in ("AlignDiff", "GC") and row["answered_at"]
    response = client.get(
        reverse("questionnaire_export", args=[questionnaire.pk, "csv"])
    )
    assert response["Content-Type"] == "text/csv"
    records = list(csv.DictReader(io.StringIO(response.content.decode())))
    assert len(records) == 24
    assert {r["correct"] for r in records} == {"True", "False"}
    assert json.loads(records[0]["answer"]) == json.loads(lines[0])["answer"]
    assert (
        client.get(
            reverse("questionnaire_export", args=[questionnaire.pk, "xlsx"])
        ).status_code
        == 404
    )


def test_the_results_page_lists_questionnaires_and_offers_building(answered, client):
    questionnaire, owner = answered
    client.force_login(owner)
    study = questionnaire.study
    html = client.get(reverse("study_results", args=[study.pk])).content.decode()
    assert questionnaire.get_absolute_url() in html
    assert 'id="build-questionnaire"' in html  # the study has a planner


@pytest.mark.django_db
def test_an_evaluators_home_lists_their_questionnaires_and_join_takes_the_code():
    from django.contrib.auth.models import User

    from tests.annotation.questionnaire_factories import answer_next

    study = make_study()
    mine, theirs = make_questionnaire(study), make_questionnaire(study)
    evaluator = services.user_create_with_role(
        username="eva", password="eva-pass-12345", role=Role.EVALUATOR
    )
    respondent = make_respondent(mine, evaluator)
    answer_next(respondent)
    make_respondent(theirs, User.objects.create(username="someone-else"))
    client = Client()
    client.force_login(evaluator)
    html = client.get("/").content.decode()
    assert mine.name in html and theirs.name not in html
    assert "1 / 4" in html  # sorted one of the four sets they were given
    assert reverse("questionnaire_join", args=[mine.code]) in html

    # The code box at /join/ takes a questionnaire's code too, with the
    # platform parameters passed on.
    entry = client.get("/join/", {"code": theirs.code.lower(), "PROLIFIC_PID": "p9"})
    assert entry.status_code == 302
    assert entry["Location"] == (
        reverse("questionnaire_join", args=[theirs.code]) + "?PROLIFIC_PID=p9"
    )
