"""The study's results page: evaluation runs (table, plots) and the playground."""

from __future__ import annotations

from django.contrib import messages
from django.contrib.auth.decorators import login_required
from django.http import FileResponse, Http404, JsonResponse
from django.shortcuts import get_object_or_404, redirect, render
from django.views.decorators.cache import never_cache
from django.views.decorators.http import require_GET, require_POST

from .. import selectors, services
from ..forms import EvaluateForm
from ..models import Job, ModelArtifact, PlaygroundSession
from .common import BadBody, _managed_study, _require_admin, json_body

PLOTS = (
    ("mae_curves.png", "MAE curves"),
    ("switching.png", "Switching"),
    ("covering_speed.png", "Covering: speed"),
    ("covering_torso_height.png", "Covering: torso height"),
    ("robustness.png", "Robustness"),
)
MAX_JSON_BYTES = 4096


def _study(request, study_id: int):
    return _managed_study(request, study_id)


def _session(request, session_id: int) -> PlaygroundSession:
    _require_admin(request)
    studies = selectors.studies_manageable_by(user=request.user)
    return get_object_or_404(
        PlaygroundSession.objects.select_related("artifact", "study"),
        pk=session_id,
        study__in=studies,
    )


def _media_url(job: Job, name: str) -> str | None:
    from django.conf import settings

    path = job.work_dir / name
    if not path.exists():
        return None
    relative = path.relative_to(settings.MEDIA_ROOT).as_posix()
    return f"{settings.MEDIA_URL}{relative}?v={int(path.stat().st_mtime)}"


@login_required
@require_GET
def study_results(request, study_id: int):
    return _results_page(request, _study(request, study_id))


def _with_paper_areas(results: dict, *, labels: str) -> None:
    """Each table row gets the paper's area for its algorithm and robot
    (``paper``: {mean, std}, or None), the results their seed set and the
    paper's label source."""
    from learning.evaluation.paper import paper_area
    from learning.evaluation.seeds import seed_set

    for row in results["table"]:
        area = paper_area(results["env"], row["algorithm"], labels=labels)
        row["paper"] = None if area is None else {"mean": area[0], "std": area[1]}
    results.setdefault("seed_set", seed_set(results["spec"]["seeds"]))
    results["paper_labels"] = labels
    results["authors_missing"] = any(
        row.get("asm_authors_mean") is None for row in results["table"]
    )


def _results_page(request, study, *, form=None, status: int = 200):
    """The results page; ``job_evaluate`` shows it again with a refused form."""
    from .estimates import form_estimate

    jobs = list(study.jobs.filter(kind=Job.Kind.EVALUATE).order_by("-created_at"))
    chosen = None
    if request.GET.get("job"):
        try:
            chosen = next(j for j in jobs if j.pk == int(request.GET["job"]))
        except (ValueError, StopIteration):
            raise Http404("no such evaluation run of this study") from None
    else:
        chosen = next((j for j in jobs if j.status == Job.Status.DONE), None)
    results = services.evaluation_results(job=chosen) if chosen else None
    plots = []
    if chosen is not None:
        for name, title in PLOTS:
            url = _media_url(chosen, name)
            if url:
                plots.append({"title": title, "url": url, "name": name})
    planners = selectors.model_artifacts_usable_by(user=request.user).filter(
        kind=ModelArtifact.Kind.PLANNER, env=study.env
    )
    attributes = []
    if results:
        _with_paper_areas(
            results, labels="synthetic" if not chosen.config.get("model") else "human"
        )
        from learning.planning.playground import default_preference

        names, labelled = results["attributes"], results["labelled"]
        # The playground's sliders start at the page's default targets.
        target, asked = default_preference(study.env, names, labelled)
        attributes = [
            {
                "name": name,
                "labelled": known,
                "default": target[name],
                "asked": name in asked,
            }
            for name, known in zip(names, labelled, strict=True)
        ]
    return render(
        request,
        "studies/results.html",
        {
            "study": study,
            "jobs": jobs,
            "chosen": chosen,
            "results": results,
            "plots": plots,
            "planners": planners,
            "attributes": attributes,
            "form": form or EvaluateForm(study=study, user=request.user),
            "estimate": form_estimate(request, study, "evaluate", form),
        },
        status=status,
    )


@login_required
@require_POST
def job_evaluate(request, study_id: int):
    study = _study(request, study_id)
    form = EvaluateForm(request.POST, study=study, user=request.user)
    if not form.is_valid():
        errors = "; ".join(f"{k}: {' '.join(v)}" for k, v in form.errors.items())
        messages.error(request, f"Evaluation not started: {errors}")
        return _results_page(request, study, form=form, status=400)
    model, source = form.cleaned_data["model"], form.cleaned_data["models_from"]
    config = {"spec": form.spec(), "model": model.pk if model else None}
    if source is not None:
        config["models_from"] = source.pk
    job = services.job_create(
        kind=Job.Kind.EVALUATE, study=study, config=config, created_by=request.user
    )
    return redirect(job.get_absolute_url())


def _error(message: str, status: int = 400) -> JsonResponse:
    return JsonResponse({"error": message}, status=status)


def _session_urls(session: PlaygroundSession) -> dict:
    from django.urls import reverse

    return {
        "id": session.pk,
        "state": reverse("playground_state", args=[session.pk]),
        "frame": reverse("playground_frame", args=[session.pk]),
        "target": reverse("playground_target", args=[session.pk]),
        "instruct": reverse("playground_instruct", args=[session.pk]),
        "stop": reverse("playground_stop", args=[session.pk]),
    }


@login_required
@require_POST
def playground_start(request, study_id: int):
    study = _study(request, study_id)
    try:
        body = json_body(request, max_bytes=MAX_JSON_BYTES)
        artifact_id = body.get("planner")
        if isinstance(artifact_id, bool) or not isinstance(artifact_id, int):
            raise services.ServiceError("planner must be a planner model id")
        artifact = (
            selectors.model_artifacts_usable_by(user=request.user)
            .filter(pk=artifact_id, kind=ModelArtifact.Kind.PLANNER)
            .first()
        )
        if artifact is None:
            return _error(f"planner {artifact_id} does not exist", 404)
        session = services.playground_start(
            study=study,
            artifact=artifact,
            user=request.user,
            target=body.get("target"),
            mask=body.get("mask"),
        )
    except BadBody as error:
        return _error(str(error), error.status)
    except services.ServiceError as error:
        return _error(str(error))
    return JsonResponse(_session_urls(session), status=201)


@login_required
@require_GET
@never_cache
def playground_state(request, session_id: int):
    session = _session(request, session_id)
    return JsonResponse(services.playground_state(session=session))


@login_required
@require_GET
@never_cache
def playground_frame(request, session_id: int):
    session = _session(request, session_id)
    path = session.media_dir / "frame.jpg"
    try:
        handle = open(path, "rb")  # noqa: SIM115 (FileResponse closes it)
    except FileNotFoundError:
        raise Http404("no frame yet") from None
    return FileResponse(handle, content_type="image/jpeg")


@login_required
@require_POST
def playground_target(request, session_id: int):
    session = _session(request, session_id)
    try:
        body = json_body(request, max_bytes=MAX_JSON_BYTES)
        session = services.playground_set_target(
            session=session, target=body.get("target"), mask=body.get("mask")
        )
    except BadBody as error:
        return _error(str(error), error.status)
    except services.ServiceError as error:
        return _error(str(error))
    return JsonResponse({"target": session.target, "mask": session.mask})


@login_required
@require_POST
def playground_instruct(request, session_id: int):
    session = _session(request, session_id)
    try:
        body = json_body(request, max_bytes=MAX_JSON_BYTES)
        answer = services.playground_instruct(session=session, text=body.get("text"))
    except BadBody as error:
        return _error(str(error), error.status)
    except services.ServiceError as error:
        return _error(str(error))
    return JsonResponse(answer)


@login_required
@require_POST
def playground_stop(request, session_id: int):
    session = _session(request, session_id)
    services.playground_stop(session=session)
    return JsonResponse({"stopping": True})
