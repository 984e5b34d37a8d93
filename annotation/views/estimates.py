"""How long a long action will take, shown beside the form that starts it.

Each form carries ``data-estimate-url``; ``static/js/estimate.js`` asks it
again whenever a field changes. The page itself shows the estimate for the
values it was rendered with.
"""

from __future__ import annotations

from django import forms
from django.contrib.auth.decorators import login_required
from django.http import Http404, JsonResponse, QueryDict
from django.views.decorators.http import require_GET

from .. import services
from ..forms import BuildForm, EvaluateForm, TrainASMForm
from .common import _managed_study


def _initial_data(form: forms.Form) -> QueryDict:
    """The values an unbound form shows, as the data a submit would send."""
    data = QueryDict(mutable=True)
    for name, field in form.fields.items():
        value = form.get_initial_for_field(field, name)
        if value is None or value == "" or value is False:
            continue
        values = value if isinstance(value, list | tuple) else [value]
        data.setlist(name, [str(getattr(item, "pk", item)) for item in values])
    return data


def _evaluate(request, study, data):
    form = EvaluateForm(data, study=study, user=request.user)
    if not form.is_valid():
        return form, None
    trains = form.cleaned_data["models_from"] is None
    return form, services.evaluate_estimate(
        study=study, spec=form.spec(), trains=trains
    )


def _train_asm(request, study, data):
    form = TrainASMForm(data, study=study)
    if not form.is_valid():
        return form, None
    return form, services.train_asm_estimate(
        preset=form.cleaned_data["preset"], steps=form.cleaned_data["steps"]
    )


def _questionnaire(request, study, data):
    form = BuildForm(data, user=request.user)
    if not form.is_valid():
        return form, None
    return form, services.questionnaire_estimate(**form.video_sets())


ESTIMATORS = {
    "evaluate": _evaluate,
    "train_asm": _train_asm,
    "questionnaire": _questionnaire,
}


def _errors(form: forms.Form) -> str:
    return "; ".join(
        f"{'settings' if name == '__all__' else name}: {' '.join(errors)}"
        for name, errors in form.errors.items()
    )


def form_estimate(request, study, action: str, form: forms.Form | None = None) -> dict:
    """The estimate for a form's current values (its initial ones when
    unbound), or its problem in words under "text"."""
    data = form.data if form is not None and form.is_bound else None
    if data is None:  # an unbound form (data None) shows its initial values
        unbound, _ = ESTIMATORS[action](request, study, None)
        data = _initial_data(unbound)
    try:
        checked, estimate = ESTIMATORS[action](request, study, data)
    except services.ServiceError as error:
        return {"seconds": None, "text": f"no estimate: {error}", "parts": {}}
    if estimate is None:
        return {
            "seconds": None,
            "text": f"no estimate: {_errors(checked)}",
            "parts": {},
        }
    return estimate


@login_required
@require_GET
def study_estimate(request, study_id: int, action: str):
    study = _managed_study(request, study_id)
    if action not in ESTIMATORS:
        raise Http404(f"no estimate for {action!r}; there are {', '.join(ESTIMATORS)}")
    try:
        form, estimate = ESTIMATORS[action](request, study, request.GET)
    except services.ServiceError as error:
        return JsonResponse({"error": str(error)}, status=400)
    if estimate is None:
        return JsonResponse({"error": _errors(form)}, status=400)
    return JsonResponse(estimate)
