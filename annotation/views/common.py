"""Thin views: check who asks, call a selector or service, render."""

from __future__ import annotations

import json

from django.conf import settings
from django.contrib.auth.decorators import login_required
from django.core.exceptions import PermissionDenied
from django.http import Http404, JsonResponse
from django.shortcuts import get_object_or_404, render
from django.utils import timezone
from django.views.decorators.cache import never_cache
from django.views.decorators.http import require_GET

from .. import selectors
from ..forms import ImportFeedbackForm, RelabelForm, TrainASMForm
from ..health import health
from ..media import media_response
from ..models import Job, Study


class BadBody(Exception):
    """A request body that is no JSON object, or too large; ``status`` is the
    HTTP status to answer with (413 or 400)."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


def json_body(request, *, max_bytes: int) -> dict:
    """The request's body as a JSON object (an empty body is ``{}``), or
    BadBody saying what is wrong with it."""
    if len(request.body) > max_bytes:
        raise BadBody(413, f"the request body is larger than {max_bytes} bytes")
    try:
        body = json.loads(request.body or b"{}")
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise BadBody(400, "the request body is not valid JSON") from None
    if not isinstance(body, dict):
        raise BadBody(400, "the request body must be a JSON object")
    return body


def join_rate(group, request) -> str:
    """django-ratelimit's rate for entries and resume links, per client
    address (read at request time, so tests and deployments can set it)."""
    return settings.ALIGNDIFF_JOIN_RATE


def login_rate(group, request) -> str:
    return settings.ALIGNDIFF_LOGIN_RATE


def _require_admin(request) -> None:
    """Admin pages: 403 for annotators and evaluators (anonymous users are sent
    to the login page by ``login_required`` first)."""
    if not selectors.user_is_admin(request.user):
        raise PermissionDenied("this page is for study admins")


def _managed_study(request, study_id: int) -> Study:
    """The study if the admin manages it; 404 otherwise, also for another
    admin's study, so that the page does not tell which studies exist."""
    _require_admin(request)
    return get_object_or_404(
        selectors.studies_manageable_by(user=request.user).select_related("dataset"),
        pk=study_id,
    )


def _managed_job(request, job_id: int) -> Job:
    _require_admin(request)
    return get_object_or_404(
        selectors.jobs_manageable_by(user=request.user).select_related(
            "study", "artifact"
        ),
        pk=job_id,
    )


@require_GET
@never_cache
def healthz(request):
    return JsonResponse(health(), status=200)


@login_required
def home(request):
    is_admin = selectors.user_is_admin(request.user)
    studies = selectors.studies_for_admin(user=request.user) if is_admin else []
    return render(
        request,
        "home.html",
        {
            "studies": studies,
            "is_admin": is_admin,
            "participations": selectors.participations_of(user=request.user),
            "questionnaires": selectors.questionnaires_of(user=request.user),
        },
    )


def _study_page(
    request,
    study: Study,
    *,
    train_form=None,
    relabel_form=None,
    import_form=None,
    status=200,
):
    """The study page; the job views show it again with their refused form."""
    from .estimates import form_estimate

    return render(
        request,
        "studies/detail.html",
        {
            "study": study,
            "progress": selectors.study_progress(study=study),
            "pairs": selectors.study_pairs_with_videos(study=study),
            "jobs": selectors.study_jobs(study=study),
            "train_form": train_form or TrainASMForm(study=study),
            "train_estimate": form_estimate(request, study, "train_asm", train_form),
            "import_form": import_form or ImportFeedbackForm(),
            "imported_feedback": selectors.imported_feedback_list(
                dataset=study.dataset
            ),
            "relabel_form": relabel_form or RelabelForm(study=study, user=request.user),
            "invitations": study.invitations.all(),
            "now": timezone.now(),
        },
        status=status,
    )


@login_required
def study_detail(request, study_id: int):
    return _study_page(request, _managed_study(request, study_id))


@login_required
@never_cache
def study_progress(request, study_id: int):
    study = _managed_study(request, study_id)
    return JsonResponse(selectors.study_progress(study=study))


@login_required
def media(request, path: str):
    if not selectors.media_visible_to(user=request.user, path=path):
        raise Http404("no such media file")
    return media_response(request, path)
