"""Evaluator questionnaires: the admin's build and results pages, and the
evaluator's entry, consent, questions about themselves, questions and code.

The evaluator's pages mirror the annotator's (`annotate.py`): a link enters
(making an account for a platform worker), a resume link comes back, every
answer is stored when sent, and the completion code shows once the server has
stored the last answer.
"""

from __future__ import annotations

import csv
import io
import json
import logging

from django import forms
from django.contrib.auth.decorators import login_required
from django.http import Http404, HttpResponse, JsonResponse
from django.shortcuts import get_object_or_404, redirect, render
from django.urls import reverse
from django.views.decorators.cache import never_cache
from django.views.decorators.http import require_GET, require_http_methods, require_POST
from django_ratelimit.decorators import ratelimit

from .. import selectors, services
from ..forms import VIDEO_SIZES, AboutYouForm, BuildForm, SplitForm
from ..models import Questionnaire, Respondent
from ..services.questionnaires import ATTRIBUTE_EXPLANATIONS
from .annotate import (
    _consent_page,
    _error_page,
    _id_in_body,
    _json_error,
    _log_in,
    _platform_params,
    _plausible_code,
    _refuser,
    _resume_link,
    already_taking_part,
)
from .common import _managed_study, _require_admin, join_rate

logger = logging.getLogger("annotation.requests")

MAX_ANSWER_BYTES = 4 * 1024
EXPORT_FORMATS = {"csv": "text/csv", "jsonl": "application/x-ndjson"}
LETTERS = "ABCDEFGHIJ"


# --- admin: building -------------------------------------------------------------


def _field_errors(form: forms.Form) -> dict[str, list[str]]:
    return {name: list(errors) for name, errors in form.errors.items()}


@login_required
@require_http_methods(["GET", "POST"])
def questionnaire_new(request, study_id: int):
    from .estimates import form_estimate

    study = _managed_study(request, study_id)
    if request.method == "GET":
        form = BuildForm(user=request.user)
        return render(
            request,
            "questionnaires/new.html",
            {
                "study": study,
                "form": form,
                "estimate": form_estimate(request, study, "questionnaire"),
            },
        )
    form = BuildForm(request.POST, user=request.user)
    error = ""
    if form.is_valid():
        data = form.cleaned_data
        width, height = VIDEO_SIZES[data["video_size"]]
        try:
            questionnaire = services.questionnaire_create(
                study=study,
                name=data["name"],
                **form.video_sets(),
                sets_per_evaluator=data["sets_per_evaluator"],
                width=width,
                height=height,
                seed=data["seed"],
                completion_redirect_url=data["completion_redirect_url"],
                created_by=request.user,
            )
        except services.ServiceError as exc:
            error = str(exc)
        else:
            return redirect(questionnaire.get_absolute_url())
    return render(
        request,
        "questionnaires/new.html",
        {
            "study": study,
            "form": form,
            "error": error,
            "estimate": form_estimate(request, study, "questionnaire", form),
        },
        status=400,
    )


def _managed_questionnaire(request, questionnaire_id: int) -> Questionnaire:
    _require_admin(request)
    return get_object_or_404(
        selectors.questionnaires_manageable_by(user=request.user).select_related(
            "study", "build_job"
        ),
        pk=questionnaire_id,
    )


def _status(questionnaire: Questionnaire) -> dict:
    job = questionnaire.build_job
    return {
        "status": questionnaire.status,
        "status_text": questionnaire.get_status_display(),
        "video_sets": questionnaire.video_sets.count(),
        "total_sets": questionnaire.config.get("total_sets", 0),
        "answers": selectors.questionnaire_answer_count(questionnaire=questionnaire),
        "job": (
            {
                "url": job.get_absolute_url(),
                "status": job.status,
                "progress": job.progress,
                "progress_text": job.progress_text,
                "error": job.error,
            }
            if job
            else None
        ),
    }


@login_required
@require_GET
def questionnaire_detail(request, questionnaire_id: int):
    questionnaire = _managed_questionnaire(request, questionnaire_id)
    respondents = questionnaire.respondents
    return render(
        request,
        "questionnaires/detail.html",
        {
            "questionnaire": questionnaire,
            "study": questionnaire.study,
            "state": _status(questionnaire),
            "link": request.build_absolute_uri(
                reverse("questionnaire_join", args=[questionnaire.code])
            ),
            "started": respondents.count(),
            "completed": respondents.filter(completed_at__isnull=False).count(),
            "video_sets": questionnaire.video_sets.select_related("planner")[:60],
            "refusals": questionnaire.entry_refusals.all()[:100],
        },
    )


@login_required
@require_GET
@never_cache
def questionnaire_status(request, questionnaire_id: int):
    return JsonResponse(_status(_managed_questionnaire(request, questionnaire_id)))


# --- admin: results -----------------------------------------------------------


def _percent(share: float | None) -> str:
    return f"{100 * share:.2f}%" if share is not None else ""


def _display_table(table: dict) -> dict:
    """The accuracy table with each cell's algorithm and percentage, for the page."""
    algorithms = table["algorithms"]
    blocks = []
    for block in table["blocks"]:
        rows = [
            {
                **row,
                "cells": [
                    {
                        "algorithm": algorithm,
                        "correct": cell.correct if cell else 0,
                        "total": cell.total if cell else 0,
                        "percent": _percent(cell.accuracy) if cell else "",
                    }
                    for algorithm, cell in zip(algorithms, row["cells"], strict=True)
                ],
            }
            for row in block["rows"]
        ]
        average = [
            {"algorithm": algorithm, "percent": _percent(value)}
            for algorithm, value in zip(algorithms, block["average"], strict=True)
        ]
        blocks.append({**block, "rows": rows, "average": average})
    return {"algorithms": algorithms, "blocks": blocks}


def _split_choices() -> list[dict]:
    return [
        {"field": field, "choices": list(choices.choices)}
        for field, choices in services.DEMOGRAPHICS.items()
    ]


@login_required
@require_GET
def questionnaire_results(request, questionnaire_id: int):
    questionnaire = _managed_questionnaire(request, questionnaire_id)
    splits = list(selectors.DEFAULT_SPLITS)
    error, status = "", 200
    if "field" in request.GET:
        form = SplitForm(request.GET)
        if form.is_valid():
            data = form.cleaned_data
            splits.append(
                {"field": data["field"], "a": tuple(data["a"]), "b": tuple(data["b"])}
            )
        else:
            error = "; ".join(
                f"{name}: {' '.join(errors)}" if name != "__all__" else " ".join(errors)
                for name, errors in form.errors.items()
            )
            status = 400
    people = selectors.respondent_accuracies(questionnaire=questionnaire)
    return render(
        request,
        "questionnaires/results.html",
        {
            "questionnaire": questionnaire,
            "study": questionnaire.study,
            "table": _display_table(
                selectors.questionnaire_accuracy_table(questionnaire=questionnaire)
            ),
            "t_tests": selectors.questionnaire_t_tests(
                questionnaire=questionnaire, splits=splits
            ),
            "evaluators": len(people),
            "answers": sum(p["answered"] for p in people),
            "split_choices": _split_choices(),
            "split_error": error,
        },
        status=status,
    )


def _csv_value(value) -> str:
    if isinstance(value, list | dict):
        return json.dumps(value)
    return "" if value is None else str(value)


@login_required
@require_GET
def questionnaire_export(request, questionnaire_id: int, fmt: str):
    questionnaire = _managed_questionnaire(request, questionnaire_id)
    if fmt not in EXPORT_FORMATS:
        raise Http404(f"no export format {fmt!r}; use one of {sorted(EXPORT_FORMATS)}")
    rows = selectors.questionnaire_answer_rows(questionnaire=questionnaire)
    if fmt == "jsonl":
        body = "".join(json.dumps(row) + "\n" for row in rows)
    else:
        out = io.StringIO()
        fields = list(rows[0]) if rows else ["questionnaire"]
        writer = csv.DictWriter(out, fieldnames=fields)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(v) for k, v in row.items()})
        body = out.getvalue()
    response = HttpResponse(body, content_type=EXPORT_FORMATS[fmt])
    response["Content-Disposition"] = (
        f'attachment; filename="questionnaire-{questionnaire.code}-answers.{fmt}"'
    )
    return response


# --- the evaluator ------------------------------------------------------------


def _step_url(respondent: Respondent) -> str:
    code = respondent.questionnaire.code
    if respondent.consented_at is None:
        return reverse("questionnaire_consent", args=[code])
    if respondent.demographics_at is None:
        return reverse("questionnaire_about", args=[code])
    if respondent.completion_code:
        return reverse("questionnaire_done", args=[code])
    return reverse("questionnaire_question", args=[code])


def _log_in_as(request, respondent: Respondent):
    return _log_in(request, respondent.user, _step_url(respondent))


def _entry_refused(request, exc: services.ServiceError):
    """Why an evaluator cannot enter: a taken platform ID, a questionnaire not
    open (409), or bad input (400)."""
    if isinstance(exc, services.AlreadyTakingPart):
        return already_taking_part(request, exc)
    if isinstance(exc, services.Conflict):
        return _error_page(request, f"Sorry: {exc}.", 409)
    return _error_page(request, str(exc), 400)


@never_cache
@require_http_methods(["GET", "POST"])
@ratelimit(group="join", key="ip", rate=join_rate, block=True)
def questionnaire_join(request, code: str):
    """GET: the start page (no account is made); POST: enter."""
    questionnaire = (
        Questionnaire.objects.filter(code=code).first()
        if _plausible_code(code)
        else None
    )
    if questionnaire is None:
        return _error_page(request, "No questionnaire has this link.", 404)
    if request.method == "GET":
        try:
            own = services.respondent_own(
                questionnaire=questionnaire,
                user=request.user,
                params=_platform_params(request),
            )
            if own is not None:
                return _log_in_as(request, own)
            services.questionnaire_check_open(questionnaire=questionnaire)
        except services.ServiceError as exc:
            return _entry_refused(request, exc)
        return render(
            request,
            "questionnaires/start.html",
            {
                "questionnaire": questionnaire,
                "params": {k: v for k, v in _platform_params(request).items() if v},
            },
        )
    try:
        respondent = services.respondent_enter(
            questionnaire=questionnaire,
            user=request.user,
            params=_platform_params(request),
        )
    except services.ServiceError as exc:
        return _entry_refused(request, exc)
    return _log_in_as(request, respondent)


@never_cache
@require_GET
@ratelimit(group="join", key="ip", rate=join_rate, block=True)
def questionnaire_resume(request, token: str):
    """A personal resume link: the one way to continue in another browser."""
    return _resume_link(
        request,
        token,
        Respondent.objects.select_related("questionnaire", "user"),
        may_open=services.user_opens_by_link,
        destination=_step_url,
    )


def _respondent(request, code: str) -> Respondent:
    if not _plausible_code(code):
        raise Http404("no questionnaire has this code")
    respondent = (
        Respondent.objects.select_related("questionnaire")
        .filter(questionnaire__code=code, user=request.user)
        .first()
    )
    if respondent is not None:
        return respondent
    if not Questionnaire.objects.filter(code=code).exists():
        raise Http404("no questionnaire has this code")
    raise Http404("you have not joined this questionnaire; use its link")


@login_required
@never_cache
@require_http_methods(["GET", "POST"])
def questionnaire_consent(request, code: str):
    respondent = _respondent(request, code)
    return _consent_page(
        request,
        respondent.questionnaire,
        lambda: services.respondent_consent(respondent=respondent),
        lambda: _step_url(respondent),
    )


@login_required
@never_cache
@require_http_methods(["GET", "POST"])
def questionnaire_about(request, code: str):
    respondent = _respondent(request, code)
    if respondent.consented_at is None or respondent.demographics_at is not None:
        return redirect(_step_url(respondent))
    if request.method == "GET":
        form = AboutYouForm()
        status = 200
    else:
        form = AboutYouForm(request.POST)
        if form.is_valid():
            services.respondent_demographics_set(
                respondent=respondent, answers=form.cleaned_data
            )
            return redirect(_step_url(respondent))
        status = 400
    return render(
        request,
        "questionnaires/about.html",
        {"questionnaire": respondent.questionnaire, "form": form},
        status=status,
    )


def _question_context(respondent: Respondent, progress) -> dict:
    question = progress.question
    video_set = question.video_set
    title, explanation = ATTRIBUTE_EXPLANATIONS.get(
        video_set.attribute, (video_set.attribute, "")
    )
    return {
        "questionnaire": respondent.questionnaire,
        "progress": progress,
        "number": progress.done + 1,
        "question": question,
        "video_set": video_set,
        "description": services.video_set_description(video_set=video_set),
        "attribute_title": title,
        "explanation": explanation,
        "videos": [
            {"letter": LETTERS[position], "url": video_set.urls[clip]}
            for position, clip in enumerate(question.order)
        ],
    }


@login_required
@never_cache
@require_GET
def questionnaire_question(request, code: str):
    respondent = _respondent(request, code)
    if respondent.consented_at is None or respondent.demographics_at is None:
        return redirect(_step_url(respondent))
    progress = services.question_current(respondent=respondent)
    if progress.finished:
        return redirect("questionnaire_done", code=code)
    return render(
        request,
        "questionnaires/question.html",
        _question_context(respondent, progress),
    )


@never_cache
@require_POST
def questionnaire_answer(request, code: str):
    if not request.user.is_authenticated:
        return _json_error(401, "log in or open the questionnaire's link first")
    try:
        respondent = _respondent(request, code)
    except Http404 as exc:
        return _json_error(404, str(exc))

    refuse = _refuser(request, "answer")
    parsed = _id_in_body(request, refuse, max_bytes=MAX_ANSWER_BYTES, field="question")
    if isinstance(parsed, JsonResponse):
        return parsed
    body, question_id = parsed
    try:
        answered = services.question_answer(
            respondent=respondent,
            question_id=question_id,
            answer=body.get("answer"),
            time_on_task_ms=body.get("time_on_task_ms"),
        )
    except services.NotYours as exc:
        return refuse(403, str(exc))
    except services.AlreadyAnswered as exc:
        return refuse(
            409, str(exc), already_stored=True, next_url=_step_url(respondent)
        )
    except services.Conflict as exc:
        return refuse(409, str(exc), next_url=_step_url(respondent))
    except services.ServiceError as exc:
        return refuse(400, str(exc))
    respondent.refresh_from_db()
    return JsonResponse(
        {
            "stored": True,
            "question": answered.question.pk,
            "done": answered.done,
            "total": answered.total,
            "finished": answered.finished,
            "next_url": _step_url(respondent),
        },
        status=201,
    )


@login_required
@never_cache
@require_GET
def questionnaire_paused(request, code: str):
    respondent = _respondent(request, code)
    return render(
        request,
        "questionnaires/paused.html",
        {
            "questionnaire": respondent.questionnaire,
            "resume_url": request.build_absolute_uri(
                reverse("questionnaire_resume", args=[respondent.resume_token])
            ),
            "continue_url": _step_url(respondent),
            "done": respondent.questions.filter(answered_at__isnull=False).count(),
            "total": respondent.questions.count(),
        },
    )


@login_required
@never_cache
@require_GET
def questionnaire_done(request, code: str):
    respondent = _respondent(request, code)
    if not respondent.completion_code:
        return redirect(_step_url(respondent))
    return render(
        request,
        "questionnaires/done.html",
        {
            "questionnaire": respondent.questionnaire,
            "respondent": respondent,
            "total": respondent.questions.count(),
        },
    )
