"""Bad input to every form and JSON endpoint: a 4xx that says what was wrong,
and the database exactly as it was.

Each case sends one bad request as one role of ``make_world``: wrong types,
missing fields, huge values, unknown ids, other users' ids, HTML in text
fields, NUL bytes, path-like values. The snapshot compares every table's row
count and every row of the app's tables (and of users) before and after.
The last tests check that HTML given as a study name, attribute definition
or exclusion reason is shown escaped on every page that shows it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from urllib.parse import urlsplit

import pytest
from django.apps import apps
from django.contrib.auth.models import User
from django.db import connection
from django.test import Client
from django.urls import Resolver404, resolve, reverse

from annotation import services
from annotation.models import Participation, Study
from tests.annotation.factories import labels_for, make_world

SCRIPT = "<script>alert(1)</script>"
MEGABYTE = "x" * 1_000_000
HUGE = str(10**12)
PATH = "../../etc/passwd"


# --- the database snapshot -------------------------------------------------------

# Rows whose content a refused request may still touch: sessions (a login
# cookie is refreshed) and the last-login stamp.
_VOLATILE_MODELS = {"sessions.session", "admin.logentry"}
_VOLATILE_FIELDS = {"last_login"}


def db_snapshot() -> dict:
    tables = set(connection.introspection.table_names())
    snapshot = {}
    for model in apps.get_models():
        if model._meta.db_table not in tables:
            continue  # a model whose migration is not written yet
        label = model._meta.label_lower
        if label in _VOLATILE_MODELS or not (
            model._meta.app_label == "annotation" or model is User
        ):
            snapshot[label] = model._default_manager.count()
            continue
        fields = [
            f.attname
            for f in model._meta.concrete_fields
            if f.name not in _VOLATILE_FIELDS
        ]
        snapshot[label] = list(
            model._default_manager.order_by("pk").values_list(*fields)
        )
    return snapshot


def assert_unchanged(before: dict, after: dict) -> None:
    changed = [label for label in before if before[label] != after.get(label)]
    assert not changed, f"a refused request changed {changed}"


# --- the cases -----------------------------------------------------------------------


@dataclass(frozen=True)
class Bad:
    id: str
    role: str
    url: object  # world -> URL
    data: object = None  # world -> POST data (form fields, or a JSON value)
    method: str = "post"
    json: bool = False
    raw: bytes | None = None  # a request body sent as it is
    status: int = 400
    says: str = ""  # what the answer must mention (the field, the problem)


def _study_url(name, **extra):
    return lambda w: reverse(name, kwargs={"study_id": w["study"].pk, **extra})


def _job_url(name, job="job"):
    return lambda w: reverse(name, kwargs={"job_id": w[job].pk})


def _session_url(name):
    return lambda w: reverse(name, kwargs={"session_id": w["playground"].pk})


def _code_url(name):
    return lambda w: reverse(name, kwargs={"code": w["study"].code})


def _study_form(w, **changes):
    data = {
        "name": "A study",
        "dataset": str(w["study"].dataset_id),
        "segment_length": "100",
        "n_pairs": "6",
        "labels_per_worker": "120",
        "overlap_percent": "10",
        "gold_percent": "0",
        "assignment_expiry_minutes": "30",
        "completion_redirect_url": "",
        "seed": "0",
        "pair_selection": "uniform",
        "use_speed": "on",
        "definition_speed": "How fast it goes.",
    }
    data.update(changes)
    return {k: v for k, v in data.items() if v is not None}


def _new_study(says, **changes):
    return {
        "role": "owner",
        "url": lambda w: reverse("study_new"),
        "data": lambda w: _study_form(w, **changes),
        "says": says,
    }


def _submit(w, **changes):
    body = {
        "assignment": w["assignment"].pk,
        "labels": labels_for(w["study"]),
        "submit_token": "battery-token-1",
        "time_on_task_ms": 5000,
    }
    body.update(changes)
    return {k: v for k, v in body.items() if v is not None}


def _api_submit(says, status=400, **changes):
    return {
        "role": "annotator",
        "url": _code_url("api_submit"),
        "data": lambda w: _submit(w, **changes),
        "json": True,
        "status": status,
        "says": says,
    }


def _field(name):
    return f'data-field="{name}"'


def _feedback_upload(content: bytes | None = None):
    """An upload of the authors' feedback layout (pref, obs1, obs2), or of
    ``content``."""
    import io

    import h5py
    import numpy as np
    from django.core.files.uploadedfile import SimpleUploadedFile

    if content is None:
        buffer = io.BytesIO()
        with h5py.File(buffer, "w") as h5:
            h5["pref"] = np.zeros((4, 2))
            h5["obs1"] = np.zeros((4, 8, 24))
            h5["obs2"] = np.zeros((4, 8, 24))
        content = buffer.getvalue()
    return SimpleUploadedFile("walker_hum_train.hdf5", content)


def _questionnaires(w):
    from tests.annotation.questionnaire_factories import questionnaire_world

    return questionnaire_world(w)


def _questionnaire_url(name, *, which="ready", query=""):
    """A questionnaire URL; the questionnaires are made before the snapshot."""

    def url(w):
        questionnaire = _questionnaires(w)[which]
        if name in ("questionnaire_results", "questionnaire_detail"):
            return reverse(name, args=[questionnaire.pk]) + query
        return reverse(name, args=[questionnaire.code]) + query

    return url


def _build(says, **changes):
    def data(w):
        form = {
            "name": "A questionnaire",
            "planners": [str(_questionnaires(w)["planner"].pk)],
            "algorithms": ["AlignDiff"],
            "attributes": ["speed"],
            "sets_per_cell": "1",
            "sets_per_evaluator": "1",
            "seconds": "5",
            "before_seconds": "",
            "video_size": "320x240",
            "seed": "0",
            "completion_redirect_url": "",
        }
        form.update(changes)
        return {k: v for k, v in form.items() if v is not None}

    def url(w):
        _questionnaires(w)
        return reverse("questionnaire_new", args=[w["study"].pk])

    return {"role": "owner", "url": url, "data": data, "says": says}


def _about(**changes):
    answers = {
        "gender": "female",
        "age_band": "25-34",
        "education": "master",
        "ai_experience": "none",
    }
    answers.update(changes)
    return {k: v for k, v in answers.items() if v is not None}


def _answer_body(w, **changes):
    questions = _questionnaires(w)
    body = {
        "question": questions["current"].pk,
        "answer": [0, 1, 2],
        "time_on_task_ms": 5000,
    }
    for key, value in changes.items():
        body[key] = value(questions) if callable(value) else value
    return {k: v for k, v in body.items() if v is not None}


def _api_answer(says, status=400, **changes):
    return {
        "role": "evaluator",
        "url": _questionnaire_url("questionnaire_answer"),
        "data": lambda w: _answer_body(w, **changes),
        "json": True,
        "status": status,
        "says": says,
    }


BATTERY: list[Bad] = [
    # Study creation.
    Bad("study-name-missing", **_new_study(_field("name"), name=None)),
    Bad("study-name-megabyte", **_new_study(_field("name"), name=MEGABYTE)),
    Bad("study-name-nul", **_new_study(_field("name"), name="a\x00b")),
    Bad(
        "study-name-script-with-bad-pairs",
        **_new_study("&lt;script&gt;alert(1)&lt;/script&gt;", name=SCRIPT, n_pairs="0"),
    ),
    Bad("study-n-pairs-text", **_new_study(_field("n_pairs"), n_pairs="many")),
    Bad("study-n-pairs-huge", **_new_study(_field("n_pairs"), n_pairs=HUGE)),
    Bad("study-n-pairs-float", **_new_study(_field("n_pairs"), n_pairs="2.5")),
    Bad(
        "study-segment-negative",
        **_new_study(_field("segment_length"), segment_length="-5"),
    ),
    Bad(
        "study-overlap-nan",
        **_new_study(_field("overlap_percent"), overlap_percent="nan"),
    ),
    Bad(
        "study-overlap-infinite",
        **_new_study(_field("overlap_percent"), overlap_percent="inf"),
    ),
    Bad("study-gold-huge", **_new_study(_field("gold_percent"), gold_percent=HUGE)),
    Bad("study-seed-huge", **_new_study(_field("seed"), seed=str(2**40))),
    Bad("study-dataset-unknown", **_new_study(_field("dataset"), dataset="999999")),
    Bad("study-dataset-path", **_new_study(_field("dataset"), dataset=PATH)),
    Bad(
        "study-pair-selection-unknown",
        **_new_study(_field("pair_selection"), pair_selection="evil"),
    ),
    Bad(
        "study-redirect-javascript",
        **_new_study(
            _field("completion_redirect_url"),
            completion_redirect_url="javascript:alert(1)",
        ),
    ),
    Bad(
        "study-definition-megabyte",
        **_new_study(_field("definition_speed"), definition_speed=MEGABYTE),
    ),
    Bad(
        "study-no-attribute",
        **_new_study("Choose at least one attribute", use_speed=None),
    ),
    Bad(
        "study-not-an-admin",
        role="annotator",
        url=lambda w: reverse("study_new"),
        data=lambda w: _study_form(w),
        status=403,
    ),
    # Invitations.
    *[
        Bad(
            f"invitation-max-uses-{label}",
            "owner",
            _study_url("study_invitation_create"),
            data=lambda w, value=value: {} if value is None else {"max_uses": value},
            says="max_uses",
        )
        for label, value in (
            ("missing", None),
            ("text", "lots"),
            ("huge", HUGE),
            ("zero", "0"),
            ("negative", "-1"),
            ("float", "1.5"),
        )
    ],
    Bad(
        "invitation-back-elsewhere",
        "owner",
        _study_url("study_invitation_create"),
        data=lambda w: {"max_uses": "5", "back": "https://evil.example/"},
        says="back",
    ),
    *[
        Bad(
            f"invitation-days-{label}",
            "owner",
            _study_url("study_invitation_create"),
            data=lambda w, value=value: {"max_uses": "5", "days": value},
            says="days",
        )
        for label, value in (("zero", "0"), ("too-many", "366"), ("text", "soon"))
    ],
    Bad(
        "invitation-revoke-unknown",
        "owner",
        lambda w: reverse("study_invitation_revoke", args=[w["study"].pk, 999999]),
        status=404,
    ),
    Bad(
        "invitation-revoke-other-studys",
        "other_admin",
        lambda w: reverse(
            "study_invitation_revoke", args=[w["other_study"].pk, w["invitation"].pk]
        ),
        status=404,
    ),
    Bad(
        "invitation-unknown-study",
        "owner",
        lambda w: reverse("study_invitation_create", args=[999999]),
        data=lambda w: {"max_uses": "5"},
        status=404,
    ),
    Bad(
        "invitation-other-admins-study",
        "owner",
        lambda w: reverse("study_invitation_create", args=[w["other_study"].pk]),
        data=lambda w: {"max_uses": "5"},
        status=404,
    ),
    # Excluding workers.
    Bad(
        "exclusion-value-unknown",
        "owner",
        lambda w: reverse(
            "worker_exclusion", args=[w["study"].pk, w["participation"].pk]
        ),
        data=lambda w: {"excluded": "maybe"},
        says="excluded",
    ),
    Bad(
        "exclusion-value-missing",
        "owner",
        lambda w: reverse(
            "worker_exclusion", args=[w["study"].pk, w["participation"].pk]
        ),
        data=lambda w: {"reason": "no value"},
        says="excluded",
    ),
    Bad(
        "exclusion-reason-megabyte",
        "owner",
        lambda w: reverse(
            "worker_exclusion", args=[w["study"].pk, w["participation"].pk]
        ),
        data=lambda w: {"excluded": "1", "reason": MEGABYTE},
        says="reason",
    ),
    Bad(
        "exclusion-other-studys-worker",
        "owner",
        lambda w: reverse(
            "worker_exclusion", args=[w["study"].pk, w["other_worker"].pk]
        ),
        data=lambda w: {"excluded": "1"},
        status=404,
    ),
    Bad(
        "exclusion-unknown-worker",
        "owner",
        lambda w: reverse("worker_exclusion", args=[w["study"].pk, 10**18]),
        data=lambda w: {"excluded": "1"},
        status=404,
    ),
    Bad(
        "exclusion-by-other-admin",
        "other_admin",
        lambda w: reverse(
            "worker_exclusion", args=[w["study"].pk, w["participation"].pk]
        ),
        data=lambda w: {"excluded": "1"},
        status=404,
    ),
    *[
        Bad(
            f"exclude-below-{label}",
            "owner",
            _study_url("study_exclude_below"),
            data=lambda w, data=data: data,
            says=_field(field),
        )
        for label, data, field in (
            (
                "accuracy-text",
                {"min_gold_accuracy_percent": "high", "min_gold_labels": "1"},
                "min_gold_accuracy_percent",
            ),
            (
                "accuracy-huge",
                {"min_gold_accuracy_percent": HUGE, "min_gold_labels": "1"},
                "min_gold_accuracy_percent",
            ),
            (
                "accuracy-nan",
                {"min_gold_accuracy_percent": "nan", "min_gold_labels": "1"},
                "min_gold_accuracy_percent",
            ),
            (
                "labels-missing",
                {"min_gold_accuracy_percent": "50"},
                "min_gold_labels",
            ),
            (
                "labels-huge",
                {"min_gold_accuracy_percent": "50", "min_gold_labels": HUGE},
                "min_gold_labels",
            ),
        )
    ],
    # Jobs.
    *[
        Bad(
            f"train-{label}",
            "owner",
            _study_url("job_train_asm"),
            data=lambda w, changes=changes: {
                "source": "synthetic",
                "preset": "cpu-demo",
                "seed": "0",
                **changes,
            },
            says=_field(field),
        )
        for label, changes, field in (
            ("source-unknown", {"source": "nope"}, "source"),
            ("preset-path", {"preset": PATH}, "preset"),
            ("steps-huge", {"steps": HUGE}, "steps"),
            ("seed-text", {"seed": "x"}, "seed"),
            ("labels-negative", {"synthetic_labels": "-1"}, "synthetic_labels"),
        )
    ],
    *[
        Bad(
            f"relabel-model-{label}",
            "owner",
            _study_url("job_relabel"),
            data=lambda w, value=value: {} if value is None else {"model": value(w)},
            says=_field("model"),
        )
        for label, value in (
            ("missing", None),
            ("text", lambda w: "abc"),
            ("unknown", lambda w: "999999"),
            ("of-another-study", lambda w: str(w["other_artifact"].pk)),
            ("a-planner", lambda w: str(w["planner"].pk)),
        )
    ],
    Bad(
        "train-imported-without-a-file",
        "owner",
        _study_url("job_train_asm"),
        data=lambda w: {"source": "imported", "preset": "cpu-demo", "seed": "0"},
        says=_field("feedback"),
    ),
    Bad(
        "train-imported-path",
        "owner",
        _study_url("job_train_asm"),
        data=lambda w: {
            "source": "imported",
            "feedback": PATH,
            "preset": "cpu-demo",
            "seed": "0",
        },
        says=_field("feedback"),
    ),
    *[
        Bad(
            f"import-feedback-{label}",
            "owner",
            _study_url("study_feedback_import"),
            data=lambda w, changes=changes: {
                key: value
                for key, value in {
                    "file": _feedback_upload(),
                    "attributes": "speed,torso_height",
                    "name": "authors",
                    **changes,
                }.items()
                if value is not None
            },
            says=says,
        )
        for label, changes, says in (
            ("no-file", {"file": None}, _field("file")),
            ("name-path", {"name": PATH}, _field("name")),
            ("name-html", {"name": SCRIPT}, _field("name")),
            ("no-attributes", {"attributes": ""}, "names no attributes"),
            ("attributes-html", {"attributes": SCRIPT + ",x"}, "not attributes of"),
            ("too-few-attributes", {"attributes": "speed"}, "2 attribute column"),
            ("not-hdf5", {"file": _feedback_upload(b"not HDF5")}, "not a readable"),
            ("huge-attributes", {"attributes": MEGABYTE}, _field("attributes")),
        )
    ],
    Bad(
        "import-feedback-other-admins-study",
        "other_admin",
        _study_url("study_feedback_import"),
        data=lambda w: {"file": _feedback_upload(), "name": "authors"},
        status=404,
    ),
    Bad(
        "train-other-admins-study",
        "other_admin",
        _study_url("job_train_asm"),
        data=lambda w: {"source": "synthetic", "preset": "cpu-demo", "seed": "0"},
        status=404,
    ),
    Bad(
        "cancel-finished-job",
        "owner",
        _job_url("job_cancel", "finished_job"),
        status=409,
        says="Cannot cancel",
    ),
    Bad(
        "resume-finished-job",
        "owner",
        _job_url("job_resume", "finished_job"),
        status=409,
        says="Cannot resume",
    ),
    Bad(
        "cancel-other-studys-job",
        "owner",
        _job_url("job_cancel", "other_job"),
        status=404,
    ),
    # Exports.
    Bad(
        "export-format-unknown",
        "owner",
        _study_url("study_export", fmt="xlsx"),
        method="get",
        status=404,
    ),
    Bad(
        "export-format-path",
        "owner",
        lambda w: f"/studies/{w['study'].pk}/export.%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        method="get",
        status=404,
    ),
    Bad(
        "media-path",
        "owner",
        lambda w: "/media/videos/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
        method="get",
        status=404,
    ),
    # Evaluation and the playground.
    Bad(
        "evaluate-algorithm-unknown",
        "owner",
        _study_url("job_evaluate"),
        data=lambda w: {
            "algorithms": ["rm -rf"],
            "preset": "cpu-demo",
            "labels": "100",
            "seeds": "1",
            "trials": "4",
        },
        says="algorithms",
    ),
    Bad(
        "evaluate-planner-unknown",
        "owner",
        _study_url("job_evaluate"),
        data=lambda w: {
            "algorithms": ["AlignDiff"],
            "preset": "cpu-demo",
            "planner": "turbo",
            "labels": "100",
            "seeds": "1",
            "trials": "4",
        },
        says="planner",
    ),
    Bad(
        "evaluate-seeds-huge",
        "owner",
        _study_url("job_evaluate"),
        data=lambda w: {
            "algorithms": ["AlignDiff"],
            "preset": "cpu-demo",
            "labels": "100",
            "seeds": HUGE,
            "trials": "4",
        },
        says="seeds",
    ),
    Bad(
        "playground-planner-text",
        "owner",
        _study_url("playground_start"),
        data=lambda w: {"planner": "abc"},
        json=True,
        says="planner",
    ),
    Bad(
        "playground-planner-unknown",
        "owner",
        _study_url("playground_start"),
        data=lambda w: {"planner": 10**30},
        json=True,
        status=404,
        says="planner",
    ),
    Bad(
        "playground-planner-is-an-asm",
        "owner",
        _study_url("playground_start"),
        data=lambda w: {"planner": w["artifact"].pk},
        json=True,
        status=404,
        says="planner",
    ),
    Bad(
        # Checked before the session is made: no run starts, none is stopped.
        "playground-start-target-out-of-range",
        "owner",
        _study_url("playground_start"),
        data=lambda w: {
            "planner": w["planner"].pk,
            "target": {"speed": 2},
            "mask": ["speed"],
        },
        json=True,
        says="target for speed must lie in [0, 1]",
    ),
    Bad(
        "playground-body-deeply-nested",
        "owner",
        _study_url("playground_start"),
        raw=b"[" * 3000,
        says="JSON",
    ),
    Bad(
        "playground-target-text",
        "owner",
        _session_url("playground_target"),
        data=lambda w: {"target": {"speed": "fast"}, "mask": ["speed"]},
        json=True,
        says="speed",
    ),
    Bad(
        "playground-target-huge",
        "owner",
        _session_url("playground_target"),
        data=lambda w: {"target": {"speed": 10**12}, "mask": ["speed"]},
        json=True,
        says="speed",
    ),
    Bad(
        "playground-target-unknown-attribute",
        "owner",
        _session_url("playground_target"),
        data=lambda w: {"target": {SCRIPT: 0.5}, "mask": []},
        json=True,
        says="unknown attributes",
    ),
    Bad(
        "playground-target-wrong-types",
        "owner",
        _session_url("playground_target"),
        data=lambda w: {"target": [0.5], "mask": "speed"},
        json=True,
        says="target",
    ),
    Bad(
        "playground-instruct-megabyte",
        "owner",
        _session_url("playground_instruct"),
        raw=json.dumps({"text": MEGABYTE}).encode(),
        status=413,
        says="bytes",
    ),
    Bad(
        "playground-instruct-not-text",
        "owner",
        _session_url("playground_instruct"),
        data=lambda w: {"text": 12},
        json=True,
        says="instruction",
    ),
    # Joining, consent and resuming.
    Bad(
        "join-code-unknown",
        "anonymous",
        lambda w: "/join/?code=NOPE1234",
        method="get",
        status=404,
        says="No study has that code",
    ),
    Bad(
        "join-code-script",
        "anonymous",
        lambda w: "/join/",
        data=lambda w: {"code": SCRIPT},
        status=404,
        says="&lt;SCRIPT&gt;",
    ),
    Bad(
        "join-code-nul",
        "anonymous",
        lambda w: "/join/?code=AB%00CD",
        method="get",
        status=404,
    ),
    Bad(
        "join-code-megabyte",
        "anonymous",
        lambda w: "/join/",
        data=lambda w: {"code": MEGABYTE},
        status=404,
    ),
    *[
        Bad(
            f"join-platform-id-{label}",
            "anonymous",
            lambda w, value=value: (
                f"/join/?code={w['study'].code}&PROLIFIC_PID={value}"
            ),
            method="get",
            says="PROLIFIC_PID",
        )
        for label, value in (
            ("path", "..%2F..%2Fetc%2Fpasswd"),
            ("script", "%3Cscript%3E"),
            ("long", "a" * 65),
            ("nul", "ab%00"),
        )
    ],
    Bad(
        "invitation-platform-id-path",
        "anonymous",
        lambda w: (
            reverse("join_invitation", args=[w["invitation"].token])
            + "?PROLIFIC_PID=..%2F..%2Fetc"
        ),
        method="get",
        says="PROLIFIC_PID",
    ),
    Bad(
        "invitation-token-unknown",
        "anonymous",
        lambda w: reverse("join_invitation", args=["not-a-real-token"]),
        method="get",
        status=404,
        says="not valid",
    ),
    Bad(
        "invitation-token-path",
        "anonymous",
        lambda w: "/join/..%2F..%2Fetc%2Fpasswd/",
        method="get",
        status=404,
    ),
    Bad(
        "invitation-token-nul",
        "anonymous",
        lambda w: "/join/ab%00cd/",
        method="get",
        status=404,
    ),
    Bad(
        "resume-token-unknown",
        "anonymous",
        lambda w: reverse("resume", args=["nope"]),
        method="get",
        status=404,
        says="not valid",
    ),
    Bad(
        "resume-token-nul",
        "anonymous",
        lambda w: "/r/ab%00cd/",
        method="get",
        status=404,
    ),
    Bad(
        "consent-not-agreed",
        "annotator",
        _code_url("consent"),
        data=lambda w: {"agree": "no"},
        says="Tick the box",
    ),
    Bad(
        "consent-unknown-code",
        "annotator",
        lambda w: reverse("consent", args=["ZZZZ9999"]),
        data=lambda w: {"agree": "yes"},
        status=404,
    ),
    Bad(
        "consent-code-nul",
        "annotator",
        lambda w: "/s/AB%00CD/consent/",
        data=lambda w: {"agree": "yes"},
        status=404,
    ),
    Bad(
        "consent-study-not-joined",
        "annotator",
        lambda w: reverse("consent", args=[w["other_study"].code]),
        data=lambda w: {"agree": "yes"},
        status=404,
    ),
    # Submitting labels.
    Bad(
        "submit-not-json",
        "annotator",
        _code_url("api_submit"),
        raw=b"labels=left",
        says="not valid JSON",
    ),
    Bad(
        "submit-deeply-nested",
        "annotator",
        _code_url("api_submit"),
        raw=b"[" * 5000,
        says="not valid JSON",
    ),
    Bad(
        "submit-not-utf8",
        "annotator",
        _code_url("api_submit"),
        raw=b"\xff\xfe{}",
        says="not valid JSON",
    ),
    Bad(
        "submit-a-list",
        "annotator",
        _code_url("api_submit"),
        data=lambda w: [1, 2],
        json=True,
        says="JSON object",
    ),
    Bad(
        "submit-too-large",
        "annotator",
        _code_url("api_submit"),
        raw=json.dumps({"assignment": 1, "pad": MEGABYTE}).encode(),
        status=413,
        says="larger than",
    ),
    Bad("submit-assignment-missing", **_api_submit("assignment", assignment=None)),
    Bad("submit-assignment-text", **_api_submit("assignment", assignment="1")),
    Bad("submit-assignment-bool", **_api_submit("assignment", assignment=True)),
    Bad(
        "submit-assignment-huge",
        **_api_submit("not one of yours", status=403, assignment=10**30),
    ),
    Bad(
        "submit-someone-elses-assignment",
        role="annotator",
        url=_code_url("api_submit"),
        data=lambda w: _submit(w, assignment=w["other_assignment"].pk),
        json=True,
        status=403,
        says="not one of yours",
    ),
    Bad("submit-labels-missing", **_api_submit("labels", labels=None)),
    Bad("submit-labels-a-list", **_api_submit("labels", labels=["left"])),
    Bad(
        "submit-label-script",
        **_api_submit(
            "one of left, equal, right",
            labels={"speed": SCRIPT, "torso_height": "left"},
        ),
    ),
    Bad(
        "submit-label-unknown-attribute",
        **_api_submit(
            "not in this study",
            labels={"speed": "left", "torso_height": "left", "x\ny": "left"},
        ),
    ),
    Bad(
        "submit-label-missing-attribute",
        **_api_submit("missing labels", labels={"speed": "left"}),
    ),
    Bad("submit-token-missing", **_api_submit("submit_token", submit_token=None)),
    Bad("submit-token-short", **_api_submit("submit_token", submit_token="abc")),
    Bad(
        "submit-token-nul",
        **_api_submit("submit_token", submit_token="abcdefgh\x00ijk"),
    ),
    Bad("submit-token-path", **_api_submit("submit_token", submit_token=PATH)),
    Bad(
        "submit-time-huge",
        **_api_submit("time_on_task_ms", time_on_task_ms=10**12),
    ),
    Bad(
        "submit-time-text",
        **_api_submit("time_on_task_ms", time_on_task_ms="fast"),
    ),
    Bad(
        "submit-time-negative",
        **_api_submit("time_on_task_ms", time_on_task_ms=-1),
    ),
    Bad(
        "submit-study-not-joined",
        role="annotator",
        url=lambda w: reverse("api_submit", args=[w["other_study"].code]),
        data=lambda w: _submit(w),
        json=True,
        status=404,
        says="not joined",
    ),
    Bad(
        "submit-anonymous",
        role="anonymous",
        url=_code_url("api_submit"),
        data=lambda w: _submit(w),
        json=True,
        status=401,
        says="log in",
    ),
    Bad(
        "next-by-post",
        "annotator",
        _code_url("api_next"),
        data=lambda w: {},
        status=405,
        says="GET",
    ),
    # Building a questionnaire.
    *[
        Bad(f"questionnaire-{label}", **_build(says, **changes))
        for label, says, changes in (
            ("name-missing", _field("name"), {"name": None}),
            ("name-nul", _field("name"), {"name": "a\x00b"}),
            ("planner-unknown", _field("planners"), {"planners": ["999999"]}),
            ("planner-path", _field("planners"), {"planners": [PATH]}),
            ("planner-missing", _field("planners"), {"planners": None}),
            ("algorithm-unknown", _field("algorithms"), {"algorithms": ["Oracle"]}),
            ("attribute-unknown", _field("attributes"), {"attributes": ["flight"]}),
            ("sets-huge", _field("sets_per_cell"), {"sets_per_cell": HUGE}),
            ("sets-zero", _field("sets_per_cell"), {"sets_per_cell": "0"}),
            ("seconds-nan", _field("seconds"), {"seconds": "nan"}),
            ("seconds-text", _field("seconds"), {"seconds": "long"}),
            ("before-negative", _field("before_seconds"), {"before_seconds": "-1"}),
            ("size-unknown", _field("video_size"), {"video_size": "9999x9999"}),
            ("seed-huge", _field("seed"), {"seed": str(2**40)}),
            (
                "redirect-javascript",
                _field("completion_redirect_url"),
                {"completion_redirect_url": "javascript:alert(1)"},
            ),
            (
                "more-per-evaluator-than-sets",
                "sets per evaluator must be from 1 to the 1 video sets",
                {"sets_per_evaluator": "2"},
            ),
            (
                "baseline-the-run-lacks",
                "has no GC model",
                {"algorithms": ["AlignDiff", "GC"]},
            ),
            (
                "attribute-not-learnt",
                "learnt any of the chosen attributes",
                {"attributes": ["stride"]},
            ),
            (
                "name-script-with-bad-sets",
                "&lt;script&gt;alert(1)&lt;/script&gt;",
                {"name": SCRIPT, "sets_per_cell": "0"},
            ),
        )
    ],
    # Results and exports.
    *[
        Bad(
            f"questionnaire-split-{label}",
            "owner",
            _questionnaire_url("questionnaire_results", query=query),
            method="get",
            says=says,
        )
        for label, query, says in (
            ("overlap", "?field=gender&a=male&b=male", "male is in both groups"),
            ("unknown-field", "?field=shoe_size&a=male&b=female", "shoe_size"),
            ("unknown-value", "?field=gender&a=male&b=phd", "phd"),
            ("other-field-value", "?field=gender&a=male&b=master", "not an answer"),
            ("group-missing", "?field=gender&a=male", "b:"),
            ("script", "?field=gender&a=male&b=%3Cscript%3E", "&lt;script&gt;"),
        )
    ],
    Bad(
        "questionnaire-export-unknown-format",
        "owner",
        lambda w: reverse(
            "questionnaire_export",
            args=[_questionnaires(w)["ready"].pk, "xlsx"],
        ),
        method="get",
        status=404,
    ),
    # Entering and coming back.
    Bad(
        "questionnaire-join-unknown",
        "anonymous",
        lambda w: reverse("questionnaire_join", args=["ZZZZ9999"]),
        method="get",
        status=404,
        says="No questionnaire",
    ),
    Bad(
        "questionnaire-join-nul",
        "anonymous",
        lambda w: "/q/AB%00CD/",
        method="get",
        status=404,
    ),
    Bad(
        "questionnaire-join-still-rendering",
        "anonymous",
        _questionnaire_url("questionnaire_join", which="building"),
        method="get",
        status=409,
        says="not open yet",
    ),
    Bad(
        "questionnaire-join-platform-id-script",
        "anonymous",
        _questionnaire_url("questionnaire_join", query="?PROLIFIC_PID=%3Cscript%3E"),
        method="get",
        says="PROLIFIC_PID",
    ),
    Bad(
        "questionnaire-resume-unknown",
        "anonymous",
        lambda w: reverse("questionnaire_resume", args=["nope"]),
        method="get",
        status=404,
        says="not valid",
    ),
    Bad(
        "questionnaire-resume-nul",
        "anonymous",
        lambda w: "/qr/ab%00cd/",
        method="get",
        status=404,
    ),
    # Consent and the questions about the evaluator.
    Bad(
        "questionnaire-consent-not-agreed",
        "evaluator",
        _questionnaire_url("questionnaire_consent", which="about"),
        data=lambda w: {"agree": "no"},
        says="Tick the box",
    ),
    Bad(
        "questionnaire-consent-not-joined",
        "annotator",
        _questionnaire_url("questionnaire_consent"),
        data=lambda w: {"agree": "yes"},
        status=404,
    ),
    *[
        Bad(
            f"questionnaire-about-{label}",
            "evaluator",
            _questionnaire_url("questionnaire_about", which="about"),
            data=lambda w, changes=changes: _about(**changes),
            says=says,
        )
        for label, says, changes in (
            ("gender-missing", _field("gender"), {"gender": None}),
            ("gender-unknown", _field("gender"), {"gender": "robot"}),
            ("age-script", _field("age_band"), {"age_band": SCRIPT}),
            ("education-megabyte", _field("education"), {"education": MEGABYTE}),
            ("experience-nul", _field("ai_experience"), {"ai_experience": "no\x00ne"}),
        )
    ],
    # Answers.
    Bad(
        "answer-not-json",
        "evaluator",
        _questionnaire_url("questionnaire_answer"),
        raw=b"answer=0,1,2",
        says="not valid JSON",
    ),
    Bad(
        "answer-a-list",
        "evaluator",
        _questionnaire_url("questionnaire_answer"),
        data=lambda w: [0, 1, 2],
        json=True,
        says="JSON object",
    ),
    Bad(
        "answer-too-large",
        "evaluator",
        _questionnaire_url("questionnaire_answer"),
        raw=json.dumps({"question": 1, "pad": MEGABYTE}).encode(),
        status=413,
        says="larger than",
    ),
    Bad("answer-question-missing", **_api_answer("question", question=None)),
    Bad("answer-question-text", **_api_answer("question", question="1")),
    Bad("answer-question-bool", **_api_answer("question", question=True)),
    Bad(
        "answer-question-huge",
        **_api_answer("not one of yours", status=403, question=10**30),
    ),
    Bad(
        "answer-duplicate-rank",
        **_api_answer("1 is given to more than one video", answer=[1, 1, 0]),
    ),
    Bad("answer-duplicate-zero", **_api_answer("0 is given", answer=[0, None, 0])),
    Bad("answer-unknown-value", **_api_answer("3 is not an answer", answer=[0, 1, 3])),
    Bad("answer-negative", **_api_answer("-1 is not an answer", answer=[-1, 1, 2])),
    Bad("answer-text", **_api_answer("not an answer", answer=["0", "1", "2"])),
    Bad("answer-script", **_api_answer("not an answer", answer=[SCRIPT, 1, 2])),
    Bad("answer-float", **_api_answer("not an answer", answer=[0.0, 1, 2])),
    Bad("answer-missing", **_api_answer("exactly 3 answers", answer=None)),
    Bad("answer-too-few", **_api_answer("exactly 3 answers", answer=[0, 1])),
    Bad("answer-an-object", **_api_answer("exactly 3 answers", answer={"A": 0})),
    Bad("answer-time-negative", **_api_answer("time_on_task_ms", time_on_task_ms=-1)),
    Bad("answer-time-huge", **_api_answer("time_on_task_ms", time_on_task_ms=10**12)),
    Bad(
        "answer-someone-elses-question",
        **_api_answer(
            "not one of yours",
            status=403,
            question=lambda q: q["platform_question"].pk,
        ),
    ),
    Bad(
        "answer-replayed",
        **_api_answer(
            "answered already", status=409, question=lambda q: q["answered"].pk
        ),
    ),
    Bad(
        "answer-not-shown-yet",
        **_api_answer(
            "not been shown", status=409, question=lambda q: q["unserved"].pk
        ),
    ),
    Bad(
        "answer-before-the-questions-about-you",
        "evaluator",
        _questionnaire_url("questionnaire_answer", which="about"),
        data=lambda w: {
            "question": _questionnaires(w)["about_respondent"].questions.first().pk,
            "answer": [0, 1, 2],
        },
        json=True,
        status=409,
        says="questions about yourself",
    ),
    Bad(
        "answer-not-joined",
        "annotator",
        _questionnaire_url("questionnaire_answer"),
        data=lambda w: _answer_body(w),
        json=True,
        status=404,
        says="not joined",
    ),
    Bad(
        "answer-anonymous",
        "anonymous",
        _questionnaire_url("questionnaire_answer"),
        data=lambda w: _answer_body(w),
        json=True,
        status=401,
        says="log in",
    ),
]


def _client(world, role: str) -> Client:
    client = Client()
    if role != "anonymous":
        client.force_login(world["users"][role])
    return client


@pytest.mark.parametrize("case", BATTERY, ids=lambda case: case.id)
def test_bad_input_is_refused_and_changes_nothing(db, case: Bad):
    world = make_world()
    client = _client(world, case.role)
    url = case.url(world)
    before = db_snapshot()
    if case.raw is not None:
        response = client.post(url, case.raw, content_type="application/json")
    elif case.json:
        response = client.post(
            url, json.dumps(case.data(world)), content_type="application/json"
        )
    elif case.method == "get":
        response = client.get(url)
    else:
        response = client.post(url, case.data(world) if case.data else {})
    body = b"".join(response) if response.streaming else response.content
    text = body.decode(errors="replace")
    assert response.status_code == case.status, (
        f"{case.id}: expected {case.status}, got {response.status_code}: {text[:300]}"
    )
    if case.says:
        assert case.says in text, f"{case.id}: the answer does not say {case.says!r}"
    if response["Content-Type"].startswith("text/html"):
        assert SCRIPT not in text and SCRIPT.upper() not in text, "unescaped HTML"
    else:  # JSON and plain text are data: the pages insert them as text
        assert response["Content-Type"].startswith(("application/json", "text/plain"))
    assert_unchanged(before, db_snapshot())


@pytest.mark.django_db
def test_every_form_and_json_endpoint_has_bad_input_cases():
    """A new form or JSON endpoint gets its cases here, as a new URL gets its
    row in the access matrix."""
    from tests.annotation.test_access_matrix import MATRIX

    # Django's own login and logout, and POSTs that carry no input.
    no_input = {"logout", "instructions", "playground_stop"}
    expected = {case.name for case in MATRIX if case.method == "post"} - no_input
    expected |= {"study_new", "join", "join_invitation", "resume", "study_export"}
    expected |= {"media"}
    world = make_world()
    covered = set()
    for case in BATTERY:
        try:
            covered.add(resolve(urlsplit(case.url(world)).path).url_name)
        except Resolver404:
            pass  # a path-like value that matches no URL at all
    missing = sorted(expected - covered)
    assert not missing, (
        f"no bad-input case for {missing}; add cases to BATTERY in "
        "tests/annotation/test_bad_input.py"
    )


# --- HTML given as text is shown escaped -----------------------------------------


@pytest.mark.django_db
def test_html_in_names_definitions_and_reasons_is_shown_escaped():
    world = make_world()
    study = world["study"]
    Study.objects.filter(pk=study.pk).update(
        name=SCRIPT,
        attributes=[
            {"name": "speed", "label": SCRIPT, "definition": SCRIPT},
            {"name": "torso_height", "label": "Torso", "definition": SCRIPT},
        ],
        instructions=SCRIPT,
        consent_text=SCRIPT,
    )
    owner = _client(world, "owner")
    response = owner.post(
        reverse("worker_exclusion", args=[study.pk, world["participation"].pk]),
        {"excluded": "1", "reason": SCRIPT},
    )
    assert response.status_code == 302
    assert Participation.objects.get(pk=world["participation"].pk).excluded_reason == (
        SCRIPT
    )
    escaped = "&lt;script&gt;alert(1)&lt;/script&gt;"
    admin_pages = [
        reverse("home"),
        reverse("study_detail", args=[study.pk]),
        reverse("study_quality", args=[study.pk]),
        reverse("study_results", args=[study.pk]),
        reverse("job_detail", args=[world["job"].pk]),
    ]
    for url in admin_pages:
        page = owner.get(url)
        text = page.content.decode()
        assert page.status_code == 200, url
        assert SCRIPT not in text, f"{url} shows the study name unescaped"
        assert escaped in text, f"{url} does not show the study name"

    services.worker_set_excluded(participation=world["participation"], excluded=False)
    worker = _client(world, "annotator")
    for name in ("consent", "instructions", "annotate", "paused"):
        page = worker.get(reverse(name, args=[study.code]))
        text = page.content.decode()
        assert page.status_code == 200, name
        assert SCRIPT not in text, f"{name} shows HTML unescaped"
        assert escaped in text, f"{name} does not show the study's text"
    payload = worker.get(reverse("api_next", args=[study.code])).json()
    # JSON is data, not markup: the page puts it in with textContent.
    assert payload["assignment"]["attributes"][0]["label"] == SCRIPT
