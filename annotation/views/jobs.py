"""Admin pages for jobs: start, watch (progress bar, log, curves), cancel."""

from __future__ import annotations

from django import forms
from django.contrib import messages
from django.contrib.auth.decorators import login_required
from django.http import JsonResponse
from django.shortcuts import redirect, render
from django.views.decorators.cache import never_cache
from django.views.decorators.http import require_POST

from .. import selectors, services
from ..forms import ImportFeedbackForm, RelabelForm, TrainASMForm
from ..models import Job
from .common import _managed_job, _managed_study, _study_page


def _form_errors(form: forms.Form) -> str:
    return "; ".join(
        f"{name}: {' '.join(errors)}" if name != "__all__" else " ".join(errors)
        for name, errors in form.errors.items()
    )


@login_required
@require_POST
def job_train_asm(request, study_id: int):
    study = _managed_study(request, study_id)
    form = TrainASMForm(request.POST, study=study)
    if not form.is_valid():
        messages.error(request, f"Training not started: {_form_errors(form)}")
        return _study_page(request, study, train_form=form, status=400)
    job = services.job_create(
        kind=Job.Kind.TRAIN_ASM,
        study=study,
        config=form.cleaned_data,
        created_by=request.user,
    )
    return redirect(job.get_absolute_url())


@login_required
@require_POST
def study_feedback_import(request, study_id: int):
    study = _managed_study(request, study_id)
    form = ImportFeedbackForm(request.POST, request.FILES)
    if not form.is_valid():
        messages.error(request, f"Feedback not imported: {_form_errors(form)}")
        return _study_page(request, study, import_form=form, status=400)
    try:
        imported = services.feedback_import(
            dataset=study.dataset,
            src=form.cleaned_data["file"],
            name=form.cleaned_data["name"],
            attributes=form.cleaned_data["attributes"] or None,
        )
    except services.ServiceError as exc:
        messages.error(request, f"Feedback not imported: {exc}")
        return _study_page(request, study, import_form=form, status=400)
    messages.success(
        request,
        f"Imported {imported.pairs} pairs as {imported.name}; train on them with "
        "the source “Imported feedback file”.",
    )
    return redirect("study_detail", study_id=study.pk)


@login_required
@require_POST
def job_relabel(request, study_id: int):
    study = _managed_study(request, study_id)
    form = RelabelForm(request.POST, study=study, user=request.user)
    if not form.is_valid():
        messages.error(
            request,
            "Relabelling not started: choose one of this study's trained "
            f"attribute models ({_form_errors(form)})",
        )
        return _study_page(request, study, relabel_form=form, status=400)
    job = services.job_create(
        kind=Job.Kind.RELABEL,
        study=study,
        config={"model": form.cleaned_data["model"].pk},
        created_by=request.user,
    )
    return redirect(job.get_absolute_url())


def _job_page(request, job: Job, *, status: int = 200):
    return render(
        request,
        "jobs/detail.html",
        {"job": job, "status": selectors.job_status(job=job)},
        status=status,
    )


@login_required
def job_detail(request, job_id: int):
    return _job_page(request, _managed_job(request, job_id))


@login_required
@never_cache
def job_status(request, job_id: int):
    job = _managed_job(request, job_id)
    return JsonResponse(selectors.job_status(job=job))


@login_required
@require_POST
def job_cancel(request, job_id: int):
    job = _managed_job(request, job_id)
    try:
        services.job_cancel(job=job)
    except services.ServiceError as exc:
        messages.error(request, f"Cannot cancel: {exc}")
        return _job_page(request, job, status=409)
    return redirect(job.get_absolute_url())


@login_required
@require_POST
def job_resume(request, job_id: int):
    job = _managed_job(request, job_id)
    try:
        services.job_resume(job=job)
    except services.ServiceError as exc:
        messages.error(request, f"Cannot resume: {exc}")
        return _job_page(request, job, status=409)
    return redirect(job.get_absolute_url())
