"""Every URL of the project against every role: the answer each one gets.

``MATRIX`` lists every named URL pattern with the status each role receives.
A URL pattern that is not listed fails ``test_every_url_is_in_the_matrix``:
a new view is added here together with who may use it.

Roles: anonymous, an annotator who joined the study, an evaluator, the
study's owner (an admin), an admin who owns another study, and a superuser.
Another study's admin gets 404 from a study's pages and objects, as an id
that does not exist does, so a page never tells which studies exist.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import pytest
from django.test import Client
from django.urls import URLPattern, URLResolver, get_resolver, reverse

from tests.annotation.factories import labels_for, make_world

ROLES = ("anonymous", "annotator", "evaluator", "owner", "other_admin", "superuser")
LOGIN = "login"  # a redirect to a login page
# Django's own admin site checks its own permissions; its index stands for it.
DJANGO_ADMIN_NAMESPACE = "admin"


def everyone(status) -> dict:
    return dict.fromkeys(ROLES, status)


def logged_in(status) -> dict:
    return {**everyone(status), "anonymous": LOGIN}


def admin_page(ok) -> dict:
    """A study's admin page: its owner and superusers; 403 for non-admins."""
    return {
        "anonymous": LOGIN,
        "annotator": 403,
        "evaluator": 403,
        "owner": ok,
        "other_admin": 404,
        "superuser": ok,
    }


def post_only() -> dict:
    """The GET of a POST-only admin URL: 405 once logged in."""
    return logged_in(405)


def worker_page(ok) -> dict:
    """A study's labelling page: only workers who joined it."""
    return {**everyone(404), "anonymous": LOGIN, "annotator": ok}


@dataclass(frozen=True)
class Case:
    name: str
    expected: dict
    method: str = "get"
    kwargs: object = None  # world -> reverse kwargs
    data: object = None  # world -> POST data
    json: bool = False
    label: str = ""
    query: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def id(self) -> str:
        return f"{self.name}{'-' + self.label if self.label else ''}-{self.method}"


def _study_id(w):
    return {"study_id": w["study"].pk}


def _job_id(w):
    return {"job_id": w["job"].pk}


def _session_id(w):
    return {"session_id": w["playground"].pk}


def _code(w):
    return {"code": w["study"].code}


def evaluator_page(ok) -> dict:
    """A questionnaire's page for evaluators: only those who joined it."""
    return {**everyone(404), "anonymous": LOGIN, "evaluator": ok}


def _questionnaires(w):
    from tests.annotation.questionnaire_factories import questionnaire_world

    return questionnaire_world(w)


def _questionnaire_id(w):
    return {"questionnaire_id": _questionnaires(w)["ready"].pk}


def _questionnaire_code(w):
    return {"code": _questionnaires(w)["ready"].code}


MATRIX: list[Case] = [
    Case("healthz", everyone(200)),
    Case("login", everyone(200)),
    Case("logout", everyone(LOGIN), method="post"),
    Case("logout", everyone(405), label="get"),
    Case(
        "admin:index",
        {**everyone(LOGIN), "superuser": 200},
        label="django-admin",
    ),
    Case(
        "media",
        logged_in(200),
        kwargs=lambda w: {"path": w["video_file"]},
        label="video",
    ),
    Case(
        "media",
        admin_page(200) | {"annotator": 404, "evaluator": 404},
        kwargs=lambda w: {"path": w["model_file"]},
        label="model",
    ),
    Case(
        "media",
        admin_page(200) | {"annotator": 404, "evaluator": 404},
        kwargs=lambda w: {"path": w["job_file"]},
        label="job",
    ),
    Case(
        "media",
        admin_page(200) | {"annotator": 404, "evaluator": 404},
        kwargs=lambda w: {"path": "videos/../" + w["model_file"]},
        label="dotdot",
    ),
    Case("home", logged_in(200)),
    Case("study_detail", admin_page(200), kwargs=_study_id),
    Case("study_new", admin_page(200) | {"other_admin": 200}),
    Case("study_quality", admin_page(200), kwargs=_study_id),
    Case(
        "study_exclude_below",
        admin_page(302),
        method="post",
        kwargs=_study_id,
        data=lambda w: {"min_gold_accuracy_percent": "50", "min_gold_labels": "1"},
    ),
    Case("study_exclude_below", post_only(), kwargs=_study_id),
    Case(
        "worker_exclusion",
        admin_page(302),
        method="post",
        kwargs=lambda w: {
            "study_id": w["study"].pk,
            "participation_id": w["participation"].pk,
        },
        data=lambda w: {"excluded": "1", "reason": "matrix"},
    ),
    Case(
        "study_export",
        admin_page(200),
        kwargs=lambda w: {"study_id": w["study"].pk, "fmt": "jsonl"},
    ),
    Case(
        "study_invitation_create",
        admin_page(302),
        method="post",
        kwargs=_study_id,
        data=lambda w: {"max_uses": "5"},
    ),
    Case("study_invitation_create", post_only(), kwargs=_study_id),
    Case(
        "study_invitation_revoke",
        admin_page(302),
        method="post",
        kwargs=lambda w: {
            "study_id": w["study"].pk,
            "invitation_id": w["invitation"].pk,
        },
    ),
    Case(
        "study_invitation_revoke",
        post_only(),
        kwargs=lambda w: {
            "study_id": w["study"].pk,
            "invitation_id": w["invitation"].pk,
        },
    ),
    Case("study_progress", admin_page(200), kwargs=_study_id),
    Case(
        "job_train_asm",
        admin_page(302),
        method="post",
        kwargs=_study_id,
        data=lambda w: {"source": "synthetic", "preset": "cpu-demo", "seed": "0"},
    ),
    Case("job_train_asm", post_only(), kwargs=_study_id),
    Case(
        "job_relabel",
        admin_page(302),
        method="post",
        kwargs=_study_id,
        data=lambda w: {"model": str(w["artifact"].pk)},
    ),
    Case("job_relabel", post_only(), kwargs=_study_id),
    Case(
        "study_feedback_import",
        admin_page(400),  # no file: the form is refused, by the page it is on
        method="post",
        kwargs=_study_id,
        data=lambda w: {"name": "imported"},
    ),
    Case("study_feedback_import", post_only(), kwargs=_study_id),
    Case("job_detail", admin_page(200), kwargs=_job_id),
    Case("job_status", admin_page(200), kwargs=_job_id),
    Case("job_cancel", admin_page(302), method="post", kwargs=_job_id),
    Case("job_cancel", post_only(), kwargs=_job_id),
    Case("job_resume", admin_page(302), method="post", kwargs=_job_id),
    Case("job_resume", post_only(), kwargs=_job_id),
    Case("study_results", admin_page(200), kwargs=_study_id),
    Case(
        "study_estimate",
        admin_page(200),
        kwargs=lambda w: {**_study_id(w), "action": "train_asm"},
        query="?source=synthetic&preset=cpu-demo&seed=0",
    ),
    Case(
        "job_evaluate",
        admin_page(302),
        method="post",
        kwargs=_study_id,
        data=lambda w: {
            "algorithms": ["AlignDiff"],
            "preset": "cpu-demo",
            "labels": "100",
            "seeds": "1",
            "trials": "4",
        },
    ),
    Case("job_evaluate", post_only(), kwargs=_study_id),
    Case(
        "playground_start",
        admin_page(201),
        method="post",
        kwargs=_study_id,
        json=True,
        data=lambda w: {"planner": w["planner"].pk},
    ),
    Case("playground_state", admin_page(200), kwargs=_session_id),
    Case("playground_frame", admin_page(200), kwargs=_session_id),
    Case(
        "playground_target",
        admin_page(200),
        method="post",
        kwargs=_session_id,
        json=True,
        data=lambda w: {"target": {"speed": 0.7}, "mask": ["speed"]},
    ),
    # An empty instruction: past the access checks, refused without loading
    # the language model.
    Case(
        "playground_instruct",
        admin_page(400),
        method="post",
        kwargs=_session_id,
        json=True,
        data=lambda w: {"text": ""},
        label="empty-text",
    ),
    Case("playground_stop", admin_page(200), method="post", kwargs=_session_id),
    Case("playground_stop", post_only(), kwargs=_session_id),
    Case("join", everyone(200)),
    # Opening a study's link shows its start page (the worker who joined it
    # goes straight on); starting enters.
    Case(
        "join", {**everyone(200), "annotator": 302}, query="?code={code}", label="code"
    ),
    Case(
        "join",
        everyone(302),
        method="post",
        data=lambda w: {"code": w["study"].code},
        label="code",
    ),
    Case(
        "join_invitation",
        {**everyone(200), "annotator": 302},
        kwargs=lambda w: {"token": w["invitation"].token},
    ),
    Case(
        "join_invitation",
        everyone(302),
        method="post",
        kwargs=lambda w: {"token": w["invitation"].token},
    ),
    # A worker's own resume link, for an account made with a password: only
    # its owner is let through, everyone else is asked to log in.
    Case(
        "resume",
        {**everyone(LOGIN), "annotator": 302},
        kwargs=lambda w: {"token": w["participation"].resume_token},
        label="password-account",
    ),
    # A platform worker's link (no password, no privileges) opens the account.
    Case(
        "resume",
        everyone(302),
        kwargs=lambda w: {"token": w["platform_worker"].resume_token},
        label="platform-worker",
    ),
    Case("consent", worker_page(200), kwargs=_code),
    Case(
        "consent",
        worker_page(302),
        method="post",
        kwargs=_code,
        data=lambda w: {"agree": "yes"},
    ),
    Case("instructions", worker_page(200), kwargs=_code),
    Case("instructions", worker_page(302), method="post", kwargs=_code),
    Case("annotate", worker_page(200), kwargs=_code),
    Case("paused", worker_page(200), kwargs=_code),
    Case("done", worker_page(302), kwargs=_code),
    Case("api_next", worker_page(200) | {"anonymous": 401}, kwargs=_code),
    Case("api_next", everyone(405), method="post", kwargs=_code),
    Case(
        "api_submit",
        worker_page(201) | {"anonymous": 401},
        method="post",
        kwargs=_code,
        json=True,
        data=lambda w: {
            "assignment": w["assignment"].pk,
            "labels": labels_for(w["study"]),
            "submit_token": "matrix-token-1",
            "time_on_task_ms": 5000,
        },
    ),
    Case("api_submit", everyone(405), kwargs=_code),
    # Evaluator questionnaires: the admin's pages follow the study.
    Case("questionnaire_new", admin_page(200), kwargs=_study_id),
    Case(
        "questionnaire_new",
        admin_page(302),
        method="post",
        kwargs=_study_id,
        data=lambda w: {
            "name": "Matrix questionnaire",
            "planners": [_questionnaires(w)["planner"].pk],
            "algorithms": ["AlignDiff"],
            "attributes": ["speed"],
            "sets_per_cell": "1",
            "sets_per_evaluator": "1",
            "seconds": "5",
            "video_size": "320x240",
            "seed": "0",
        },
    ),
    Case("questionnaire_detail", admin_page(200), kwargs=_questionnaire_id),
    Case("questionnaire_status", admin_page(200), kwargs=_questionnaire_id),
    Case("questionnaire_results", admin_page(200), kwargs=_questionnaire_id),
    Case(
        "questionnaire_export",
        admin_page(200),
        kwargs=lambda w: {**_questionnaire_id(w), "fmt": "csv"},
    ),
    # Anyone with the link sees its start page (the evaluator who joined goes
    # straight on) and joins by starting (a platform account is made for the
    # anonymous).
    Case(
        "questionnaire_join",
        {**everyone(200), "evaluator": 302},
        kwargs=_questionnaire_code,
    ),
    Case(
        "questionnaire_join", everyone(302), method="post", kwargs=_questionnaire_code
    ),
    Case(
        "questionnaire_resume",
        {**everyone(LOGIN), "evaluator": 302},
        kwargs=lambda w: {"token": _questionnaires(w)["respondent"].resume_token},
        label="password-account",
    ),
    Case(
        "questionnaire_resume",
        everyone(302),
        kwargs=lambda w: {"token": _questionnaires(w)["platform"].resume_token},
        label="platform-evaluator",
    ),
    # The evaluator's pages: only evaluators who joined the questionnaire.
    Case("questionnaire_consent", evaluator_page(200), kwargs=_questionnaire_code),
    Case(
        "questionnaire_consent",
        evaluator_page(302),
        method="post",
        kwargs=_questionnaire_code,
        data=lambda w: {"agree": "yes"},
    ),
    Case(
        "questionnaire_about",
        evaluator_page(200),
        kwargs=lambda w: {"code": _questionnaires(w)["about"].code},
    ),
    Case(
        "questionnaire_about",
        evaluator_page(302),
        method="post",
        kwargs=lambda w: {"code": _questionnaires(w)["about"].code},
        data=lambda w: {
            "gender": "female",
            "age_band": "25-34",
            "education": "master",
            "ai_experience": "none",
        },
    ),
    Case("questionnaire_question", evaluator_page(200), kwargs=_questionnaire_code),
    Case(
        "questionnaire_answer",
        evaluator_page(201) | {"anonymous": 401},
        method="post",
        kwargs=_questionnaire_code,
        json=True,
        data=lambda w: {
            "question": _questionnaires(w)["current"].pk,
            "answer": [0, 1, 2],
            "time_on_task_ms": 5000,
        },
    ),
    Case("questionnaire_answer", everyone(405), kwargs=_questionnaire_code),
    Case("questionnaire_paused", evaluator_page(200), kwargs=_questionnaire_code),
    Case("questionnaire_done", evaluator_page(302), kwargs=_questionnaire_code),
]


# --- the world every case runs in ---------------------------------------------


@pytest.fixture
def world(db):
    return make_world()


def _client(world, role: str) -> Client:
    client = Client(enforce_csrf_checks=False)
    if role != "anonymous":
        client.force_login(world["users"][role])
    return client


def _request(client: Client, case: Case, world):
    kwargs = case.kwargs(world) if case.kwargs else None
    url = reverse(case.name, kwargs=kwargs) + case.query.format(
        code=world["study"].code
    )
    data = case.data(world) if case.data else {}
    if case.method == "post" and case.json:
        return client.post(url, json.dumps(data), content_type="application/json")
    return getattr(client, case.method)(url, data)


def _matches(response, expected) -> bool:
    if expected == LOGIN:
        return response.status_code == 302 and "/login/" in response["Location"]
    if expected == 302:  # a redirect, but not to a login page
        return response.status_code == 302 and "/login/" not in response["Location"]
    return response.status_code == expected


@pytest.mark.parametrize("role", ROLES)
@pytest.mark.parametrize("case", MATRIX, ids=lambda case: case.id)
def test_access(world, case: Case, role: str):
    response = _request(_client(world, role), case, world)
    expected = case.expected[role]
    where = response.get("Location", "")
    assert _matches(response, expected), (
        f"{case.id} as {role}: got {response.status_code} {where}, "
        f"the matrix expects {expected}"
    )


# --- the matrix lists every URL -------------------------------------------------


def _url_names(patterns, prefix: str = ""):
    """(namespace, full name or None, pattern) of every pattern, recursively."""
    for pattern in patterns:
        if isinstance(pattern, URLResolver):
            namespace = f"{prefix}{pattern.namespace}:" if pattern.namespace else prefix
            yield from _url_names(pattern.url_patterns, namespace)
        elif isinstance(pattern, URLPattern):
            name = f"{prefix}{pattern.name}" if pattern.name else None
            yield prefix, name, str(pattern.pattern)


def _project_url_names() -> tuple[set[str], list[str]]:
    names, unnamed = set(), []
    for namespace, name, description in _url_names(get_resolver().url_patterns):
        if namespace.startswith(f"{DJANGO_ADMIN_NAMESPACE}:"):
            continue
        if name is None:
            unnamed.append(description)
        else:
            names.add(name)
    names.add(f"{DJANGO_ADMIN_NAMESPACE}:index")
    return names, unnamed


def test_every_url_is_in_the_matrix():
    names, unnamed = _project_url_names()
    listed = {case.name for case in MATRIX}
    missing = sorted(names - listed)
    assert not unnamed, (
        f"URL patterns without a name: {unnamed}; name them and add them to MATRIX "
        "in tests/annotation/test_access_matrix.py"
    )
    assert not missing, (
        "URL names missing from the access matrix: "
        + ", ".join(missing)
        + ". Add a Case for each to MATRIX in tests/annotation/test_access_matrix.py "
        "with the status every role should get."
    )
    stale = sorted(listed - names)
    assert not stale, f"MATRIX lists URL names that no longer exist: {stale}"


def test_every_case_says_what_each_role_gets():
    for case in MATRIX:
        assert set(case.expected) == set(ROLES), case.id
