"""Thin views: check who asks, call a selector or service, render."""

from __future__ import annotations

from django.contrib.auth.decorators import login_required
from django.core.exceptions import PermissionDenied
from django.http import JsonResponse
from django.shortcuts import get_object_or_404, render
from django.views.decorators.cache import never_cache
from django.views.decorators.http import require_GET

from .. import selectors
from ..health import health
from ..media import media_response
from ..models import Study


def _require_admin(request) -> None:
    """Admin pages: 403 for annotators and evaluators (anonymous users are sent
    to the login page by ``login_required`` first)."""
    if not selectors.user_is_admin(request.user):
        raise PermissionDenied("this page is for study admins")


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
        },
    )


@login_required
def study_detail(request, study_id: int):
    from .jobs import RelabelForm, TrainASMForm

    _require_admin(request)
    study = get_object_or_404(Study.objects.select_related("dataset"), pk=study_id)
    return render(
        request,
        "studies/detail.html",
        {
            "study": study,
            "progress": selectors.study_progress(study=study),
            "pairs": selectors.study_pairs_with_videos(study=study),
            "jobs": selectors.study_jobs(study=study),
            "train_form": TrainASMForm(),
            "relabel_form": RelabelForm(study=study),
        },
    )


@login_required
@never_cache
def study_progress(request, study_id: int):
    _require_admin(request)
    study = get_object_or_404(Study.objects.select_related("dataset"), pk=study_id)
    return JsonResponse(selectors.study_progress(study=study))


@login_required
def media(request, path: str):
    return media_response(request, path)
