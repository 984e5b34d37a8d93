"""Admin pages: create a study, watch label quality, export the feedback.

Every page here is for study admins (``_require_admin``), and a study's pages
for the admins who manage it (its owner and superusers, ``_managed_study``):
another admin's study answers 404, as an unknown id does.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from django import forms
from django.contrib import messages
from django.contrib.auth.decorators import login_required
from django.db import transaction
from django.http import FileResponse, Http404, HttpResponse
from django.shortcuts import get_object_or_404, redirect, render
from django.urls import reverse
from django.views.decorators.cache import never_cache
from django.views.decorators.http import require_GET, require_http_methods, require_POST

from learning.data.datasets import DatasetError

from .. import export, quality, services
from ..forms import (
    ExcludeBelowForm,
    InvitationForm,
    StudyForm,
    WorkerExclusionForm,
    _usable_datasets,
)
from ..models import Participation, Study
from .common import _managed_study, _require_admin


def _field_errors(form: forms.Form) -> str:
    """The form's errors as one line naming each field, for plain-text 400s."""
    return "; ".join(
        f"{name}: {' '.join(errors)}" if name != "__all__" else " ".join(errors)
        for name, errors in form.errors.items()
    )


@login_required
@require_http_methods(["GET", "POST"])
def study_new(request):
    _require_admin(request)
    datasets = list(_usable_datasets())
    picked = request.POST.get("dataset") or request.GET.get("dataset")
    chosen = next((d for d in datasets if str(d.pk) == str(picked)), None)
    if chosen is None and datasets:
        chosen = datasets[0]
    env = chosen.env if chosen else None
    context = {"datasets": datasets, "chosen": chosen}
    if env is None:
        return render(request, "studies/new.html", {**context, "form": None})

    if request.method == "GET":
        form = StudyForm(env=env, initial={"dataset": chosen})
        return render(request, "studies/new.html", {**context, "form": form})

    form = StudyForm(request.POST, env=env)
    if form.is_valid():
        data = form.cleaned_data
        try:
            # One transaction: a refused study leaves no row behind.
            with transaction.atomic():
                study = services.study_create(
                    name=data["name"],
                    dataset=data["dataset"],
                    n_pairs=data["n_pairs"],
                    attributes=data["attributes"],
                    segment_length=data["segment_length"],
                    labels_per_worker=data["labels_per_worker"],
                    overlap=data["overlap_percent"] / 100,
                    gold_rate=data["gold_percent"] / 100,
                    assignment_expiry_minutes=data["assignment_expiry_minutes"],
                    seed=data["seed"],
                    pair_selection=data["pair_selection"],
                    completion_redirect_url=data["completion_redirect_url"],
                    created_by=request.user,
                )
        except (services.ServiceError, DatasetError) as exc:
            form.add_error(None, str(exc))
        else:
            messages.success(
                request,
                f"Study {study.name} created: {study.pairs.count()} pairs sampled, "
                "their videos are rendering.",
            )
            return redirect(study.get_absolute_url())
    return render(request, "studies/new.html", {**context, "form": form}, status=400)


def _quality_page(request, study: Study, *, exclude_form=None, status=200):
    include_excluded = request.GET.get("include_excluded") == "1"
    return render(
        request,
        "studies/quality.html",
        {
            "study": study,
            "quality": quality.study_quality(
                study=study, include_excluded=include_excluded
            ),
            "include_excluded": include_excluded,
            "exclude_form": exclude_form or ExcludeBelowForm(),
            "invitation_form": InvitationForm(initial={"back": "quality"}),
            "formats": export.FORMATS,
            "refusals": study.entry_refusals.all()[:100],
        },
        status=status,
    )


@login_required
@require_GET
@never_cache
def study_quality(request, study_id: int):
    return _quality_page(request, _managed_study(request, study_id))


@login_required
@require_POST
def study_exclude_below(request, study_id: int):
    study = _managed_study(request, study_id)
    form = ExcludeBelowForm(request.POST)
    if not form.is_valid():
        return _quality_page(request, study, exclude_form=form, status=400)
    threshold = form.cleaned_data["min_gold_accuracy_percent"]
    excluded = services.workers_exclude_below(
        study=study,
        min_gold_accuracy=threshold / 100,
        min_gold_labels=form.cleaned_data["min_gold_labels"],
    )
    messages.success(
        request,
        f"Excluded {len(excluded)} worker(s) below {threshold:g}% gold accuracy.",
    )
    return redirect("study_quality", study_id=study.pk)


@login_required
@require_POST
def worker_exclusion(request, study_id: int, participation_id: int):
    study = _managed_study(request, study_id)
    participation = get_object_or_404(
        Participation.objects.select_related("user"), pk=participation_id, study=study
    )
    form = WorkerExclusionForm(request.POST)
    if not form.is_valid():
        return HttpResponse(
            f"worker not changed: {_field_errors(form)} "
            "(excluded is 1 to exclude or 0 to include; reason at most 200 characters)",
            status=400,
            content_type="text/plain",
        )
    services.worker_set_excluded(
        participation=participation,
        excluded=form.cleaned_data["excluded"],
        reason=form.cleaned_data["reason"],
    )
    verb = "Excluded" if form.cleaned_data["excluded"] else "Included"
    messages.success(request, f"{verb} {participation.user.username}.")
    return redirect("study_quality", study_id=study.pk)


@login_required
@require_GET
@never_cache
def study_export(request, study_id: int, fmt: str):
    study = _managed_study(request, study_id)
    if fmt not in export.FORMATS:
        raise Http404(f"no export format {fmt!r}; use one of {export.FORMATS}")
    include_excluded = request.GET.get("include_excluded") == "1"
    folder = Path(tempfile.mkdtemp(prefix="feedback-export-"))
    try:
        path = folder / "export"
        try:
            export.feedback_export(
                study=study, path=path, fmt=fmt, include_excluded=include_excluded
            )
        except (export.ExportError, DatasetError) as exc:
            return HttpResponse(
                f"cannot export: {exc}", status=409, content_type="text/plain"
            )
        # The open handle keeps the file readable after its folder is removed.
        handle = open(path, "rb")  # noqa: SIM115 - FileResponse closes it
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return FileResponse(
        handle,
        as_attachment=True,
        filename=export.export_filename(
            study=study, fmt=fmt, include_excluded=include_excluded
        ),
        content_type=export.CONTENT_TYPES[fmt],
    )


@login_required
@require_POST
def study_invitation_create(request, study_id: int):
    study = _managed_study(request, study_id)
    form = InvitationForm(request.POST)
    if not form.is_valid():
        return HttpResponse(
            f"no invitation created: {_field_errors(form)} "
            "(max_uses is a whole number from 1 to 1000000, days one from 1 to "
            f"{services.INVITATION_MAX_DAYS})",
            status=400,
            content_type="text/plain",
        )
    invitation = services.invitation_create(
        study=study,
        max_uses=form.cleaned_data["max_uses"],
        days=form.cleaned_data["days"] or services.INVITATION_DAYS,
    )
    link = request.build_absolute_uri(
        reverse("join_invitation", args=[invitation.token])
    )
    messages.success(
        request,
        f"Invitation link (up to {invitation.max_uses} uses, until "
        f"{invitation.expires_at:%Y-%m-%d %H:%M} UTC): {link}",
    )
    if form.cleaned_data.get("back") == "quality":
        return redirect("study_quality", study_id=study.pk)
    return redirect(study.get_absolute_url())


@login_required
@require_POST
def study_invitation_revoke(request, study_id: int, invitation_id: int):
    study = _managed_study(request, study_id)
    invitation = get_object_or_404(study.invitations, pk=invitation_id)
    services.invitation_revoke(invitation=invitation)
    messages.success(
        request, f"Invitation link withdrawn after {invitation.uses} uses."
    )
    return redirect(f"{study.get_absolute_url()}#invitations")
