"""The annotator's pages: entry, consent, instructions, labelling, completion."""

from __future__ import annotations

import logging
from urllib.parse import urlencode

from django.contrib.auth import login
from django.contrib.auth.decorators import login_required
from django.contrib.auth.views import redirect_to_login
from django.http import Http404, JsonResponse
from django.shortcuts import redirect, render
from django.urls import reverse
from django.views.decorators.cache import never_cache
from django.views.decorators.http import (
    require_GET,
    require_http_methods,
    require_POST,
)
from django_ratelimit.decorators import ratelimit

from .. import selectors, services
from ..models import Participation, Questionnaire, Study
from .common import BadBody, join_rate, json_body

logger = logging.getLogger("annotation.requests")

MAX_SUBMIT_BYTES = 16 * 1024
_CODE_MAX = Study._meta.get_field("code").max_length


def _platform_params(request) -> dict[str, str]:
    """The platform parameters from the query string, or from the start page's
    form (which carries them over from the link)."""
    source = request.POST if request.method == "POST" else request.GET
    return {k: source.get(k, "") for k in services.PLATFORM_PARAMS}


def _log_in(request, user, destination):
    """The browser logged in as ``user`` (unless it is already) and sent on to
    ``destination`` (what `redirect` takes)."""
    if not request.user.is_authenticated or request.user != user:
        login(request, user, backend="django.contrib.auth.backends.ModelBackend")
    return redirect(destination)


def _log_in_as_participant(request, participation: Participation):
    return _log_in(
        request,
        participation.user,
        reverse("annotate", args=[participation.study.code]),
    )


def _resume_link(request, token: str, entries, *, may_open, destination):
    """A personal resume link: the one way to continue in another browser.

    ``entries`` are the participations or respondents (a queryset) whose
    ``resume_token`` may be ``token``; ``may_open(user=...)`` says whether a
    link may open the entry's account; ``destination(entry)`` is where the
    entry continues.
    """
    entry = (
        entries.filter(resume_token=token).first()
        if services.TOKEN_PATTERN.fullmatch(token)
        else None
    )
    if entry is None:
        return _error_page(request, "This resume link is not valid.", 404)
    if request.user != entry.user:
        if not may_open(user=entry.user):
            # An account with a password (an admin who joined a study) is
            # never opened by a link: its owner logs in and comes back here.
            return redirect_to_login(request.get_full_path())
        services.account_move_to_this_browser(user=entry.user)
    return _log_in(request, entry.user, destination(entry))


def _plausible_code(code: str) -> bool:
    """Whether ``code`` could be a study code; anything else is not looked up."""
    return 0 < len(code) <= _CODE_MAX and code.isprintable()


def _error_page(request, message: str, status: int):
    return render(request, "annotate/error.html", {"message": message}, status=status)


def _refusal_page(request, exc: services.ServiceError):
    """Why an entry service refused: a taken platform ID, a link that is not
    (or no longer) valid (404), or bad input (400)."""
    if isinstance(exc, services.AlreadyTakingPart):
        return already_taking_part(request, exc)
    if isinstance(exc, services.NotYours | services.Conflict):
        return _error_page(request, str(exc), 404)
    return _error_page(request, str(exc), 400)


def already_taking_part(request, refusal: services.AlreadyTakingPart):
    """The page for a platform ID that takes part from another browser; the
    attempt is stored for the admins."""
    services.entry_refusal_record(
        refusal=refusal, user_agent=request.headers.get("User-Agent", "")
    )
    logger.warning("refused entry: %s", refusal)
    return render(
        request,
        "annotate/taken.html",
        {
            "pid": refusal.pid,
            "what": "study" if refusal.study is not None else "questionnaire",
        },
        status=409,
    )


def _start_page(request, *, study: Study, action: str, code: str = ""):
    """The page a link opens: it enters nobody (its platform parameters were
    checked by the service that found no participation yet)."""
    return render(
        request,
        "annotate/start.html",
        {
            "study": study,
            "action": action,
            "code": code,
            "params": {k: v for k, v in _platform_params(request).items() if v},
        },
    )


def _enter(request, enter):
    """Run an entry service and log the browser in, or show why not."""
    try:
        participation = enter()
    except services.ServiceError as exc:
        return _refusal_page(request, exc)
    return _log_in_as_participant(request, participation)


@never_cache
@require_http_methods(["GET", "POST"])
@ratelimit(group="join", key="ip", rate=join_rate, block=True)
def join_invitation(request, token: str):
    """GET: the start page (nothing is used up); POST: enter the study."""
    if request.method == "GET":
        try:
            invitation, own = services.invitation_open(
                token=token, user=request.user, params=_platform_params(request)
            )
        except services.ServiceError as exc:
            return _refusal_page(request, exc)
        if own is not None:
            return _log_in_as_participant(request, own)
        return _start_page(
            request,
            study=invitation.study,
            action=reverse("join_invitation", args=[token]),
        )
    return _enter(
        request,
        lambda: services.invitation_accept(
            token=token, user=request.user, params=_platform_params(request)
        ),
    )


@never_cache
@require_http_methods(["GET", "POST"])
@ratelimit(group="join", key="ip", rate=join_rate, block=True)
def join_code(request):
    """The code form; with a code, GET shows the study's start page and POST
    enters it. The platform parameters of the link travel through both."""
    code = (request.POST.get("code") or request.GET.get("code") or "").strip().upper()
    params = {k: v for k, v in _platform_params(request).items() if v}
    if not code:
        return render(request, "annotate/join.html", {"params": params})
    study = Study.objects.filter(code=code).first() if _plausible_code(code) else None
    if study is None and _plausible_code(code):
        # An evaluator's code: the questionnaire's own entry takes it from here.
        if Questionnaire.objects.filter(code=code).exists():
            target = reverse("questionnaire_join", args=[code])
            return redirect(f"{target}?{urlencode(params)}" if params else target)
    if study is None:
        logger.info("join with unknown study code %r", code[:32])
        return render(
            request,
            "annotate/join.html",
            {
                "error": "No study has that code. Check it and try again.",
                "code": code[:_CODE_MAX],
                "params": params,
            },
            status=404,
        )
    if request.method == "GET":
        try:
            own = services.participation_own(
                study=study, user=request.user, params=_platform_params(request)
            )
        except services.ServiceError as exc:
            return _refusal_page(request, exc)
        if own is not None:
            return _log_in_as_participant(request, own)
        return _start_page(request, study=study, action=reverse("join"), code=code)
    return _enter(
        request,
        lambda: services.participation_enter(
            study=study, user=request.user, params=_platform_params(request), via="code"
        ),
    )


@never_cache
@require_GET
@ratelimit(group="join", key="ip", rate=join_rate, block=True)
def resume(request, token: str):
    """A personal resume link: the one way to continue in another browser."""
    return _resume_link(
        request,
        token,
        Participation.objects.select_related("study", "user"),
        may_open=services.user_is_platform_worker,
        destination=lambda entry: reverse("annotate", args=[entry.study.code]),
    )


def _participation(request, code: str) -> Participation:
    if not _plausible_code(code):
        raise Http404("no study has this code")
    participation = selectors.participation_in_study(user=request.user, code=code)
    if participation is not None:
        return participation
    if not Study.objects.filter(code=code).exists():
        raise Http404("no study has this code")
    raise Http404("you have not joined this study; use its link or code")


def _consent_page(request, project, agree, next_url):
    """The consent page of ``project`` (a study or a questionnaire: its name
    and consent text). A ticked box calls ``agree()`` and goes on to
    ``next_url()``; an unticked one shows the page again with the reason."""
    context = {"project": project}
    if request.method == "POST":
        if request.POST.get("agree") != "yes":
            context["error"] = "Tick the box to agree, or close this page to leave."
            return render(request, "consent.html", context, status=400)
        agree()
        return redirect(next_url())
    return render(request, "consent.html", context)


@login_required
@never_cache
@require_http_methods(["GET", "POST"])
def consent(request, code: str):
    participation = _participation(request, code)
    return _consent_page(
        request,
        participation.study,
        lambda: services.participation_consent(participation=participation),
        lambda: reverse("instructions", kwargs={"code": code}),
    )


@login_required
@never_cache
@require_http_methods(["GET", "POST"])
def instructions(request, code: str):
    participation = _participation(request, code)
    if participation.consented_at is None:
        return redirect("consent", code=code)
    if request.method == "POST":
        services.participation_instructions_seen(participation=participation)
        return redirect("annotate", code=code)
    return render(request, "annotate/instructions.html", {"study": participation.study})


def _assignment_payload(participation: Participation, nxt: services.Next) -> dict:
    study = participation.study
    payload = {"done": nxt.done, "quota": nxt.quota, "finished": nxt.finished}
    a = nxt.assignment
    if a is None:
        payload["assignment"] = None
        return payload
    payload["assignment"] = {
        "id": a.pk,
        "video_url": nxt.video_url,
        "clip_seconds": study.segment_length / services.FPS,
        "expires_at": a.expires_at.isoformat(),
        "attributes": [
            {"name": x["name"], "label": x["label"], "definition": x["definition"]}
            for x in study.attributes
        ],
    }
    return payload


@login_required
@never_cache
def annotate(request, code: str):
    participation = _participation(request, code)
    if participation.consented_at is None:
        return redirect("consent", code=code)
    if participation.instructions_seen_at is None:
        return redirect("instructions", code=code)
    nxt = services.assignment_next(participation=participation)
    if nxt.finished:
        return redirect("done", code=code)
    context = {
        "study": participation.study,
        "participation": participation,
        "next": nxt,
        "payload": _assignment_payload(participation, nxt),
    }
    if nxt.assignment is None:
        return render(request, "annotate/waiting.html", context)
    return render(request, "annotate/annotate.html", context)


@login_required
@never_cache
def paused(request, code: str):
    participation = _participation(request, code)
    resume_url = request.build_absolute_uri(
        reverse("resume", args=[participation.resume_token])
    )
    return render(
        request,
        "annotate/paused.html",
        {
            "study": participation.study,
            "participation": participation,
            "resume_url": resume_url,
            "done": selectors.participation_done_count(participation=participation),
        },
    )


@login_required
@never_cache
def done(request, code: str):
    participation = _participation(request, code)
    stored = selectors.participation_done_count(participation=participation)
    quota = participation.study.labels_per_worker
    if stored < quota or not participation.completion_code:
        return redirect("annotate", code=code)
    return render(
        request,
        "annotate/done.html",
        {
            "study": participation.study,
            "participation": participation,
            "stored": stored,
        },
    )


def _json_error(status: int, message: str, **extra) -> JsonResponse:
    return JsonResponse({"error": message, **extra}, status=status)


def _refuser(request, what: str):
    """``refuse(status, message, **extra)``: the JSON error answer to a
    participant's ``what`` ("submit", "answer"), logged with who sent it."""

    def refuse(status: int, message: str, **extra) -> JsonResponse:
        logger.warning("rejected %s from %s: %s", what, request.user.username, message)
        return _json_error(status, message, **extra)

    return refuse


def _id_in_body(request, refuse, *, max_bytes: int, field: str):
    """(body, id): the request's JSON body and its ``field``, which must be an
    integer id; else ``refuse``'s answer saying what is wrong."""
    try:
        body = json_body(request, max_bytes=max_bytes)
    except BadBody as exc:
        return refuse(exc.status, str(exc))
    value = body.get(field)
    if not isinstance(value, int) or isinstance(value, bool):
        return refuse(400, f"{field} must be an integer id")
    return body, value


def _api_participation(request, code: str) -> Participation | JsonResponse:
    if not request.user.is_authenticated:
        return _json_error(401, "log in or join the study first")
    try:
        return _participation(request, code)
    except Http404 as exc:
        return _json_error(404, str(exc))


@never_cache
def api_next(request, code: str):
    if request.method != "GET":
        return _json_error(405, "use GET")
    participation = _api_participation(request, code)
    if isinstance(participation, JsonResponse):
        return participation
    if participation.consented_at is None:
        return _json_error(409, "consent to the study first")
    nxt = services.assignment_next(participation=participation)
    return JsonResponse(_assignment_payload(participation, nxt))


@never_cache
@require_POST
def api_submit(request, code: str):
    participation = _api_participation(request, code)
    if isinstance(participation, JsonResponse):
        return participation

    refuse = _refuser(request, "submit")
    parsed = _id_in_body(
        request, refuse, max_bytes=MAX_SUBMIT_BYTES, field="assignment"
    )
    if isinstance(parsed, JsonResponse):
        return parsed
    body, assignment_id = parsed
    try:
        result = services.label_set_submit(
            participation=participation,
            assignment_id=assignment_id,
            labels=body.get("labels"),
            submit_token=body.get("submit_token"),
            time_on_task_ms=body.get("time_on_task_ms"),
        )
    except services.NotYours as exc:
        return refuse(403, str(exc))
    except services.Conflict as exc:
        return refuse(409, str(exc), next_url=reverse("annotate", args=[code]))
    except services.ServiceError as exc:
        return refuse(400, str(exc))
    finished = result.done >= result.quota
    answer = {
        "stored": True,
        "created": result.created,
        "assignment": result.assignment.pk,
        "done": result.done,
        "quota": result.quota,
        "finished": finished,
        "next_url": reverse("done" if finished else "annotate", args=[code]),
    }
    if not finished:
        # The next pair comes with the answer (as GET api/next would give
        # it), so the page swaps it in without a round trip or a reload.
        answer["next"] = _assignment_payload(
            participation, services.assignment_next(participation=participation)
        )
    return JsonResponse(answer, status=201 if result.created else 200)


def ratelimited(request, exception):
    """RATELIMIT_VIEW: too many entry or login attempts from one client."""
    message = (
        "Too many attempts from your connection in a short time. Wait a minute, "
        "then try again."
    )
    logger.warning(
        "rate limited %s from %s", request.path, request.META.get("REMOTE_ADDR")
    )
    if "/api/" in request.path:
        response = _json_error(429, message)
    else:
        response = render(
            request, "annotate/error.html", {"message": message}, status=429
        )
    response["Retry-After"] = "60"
    return response


def csrf_failure(request, reason=""):
    """CSRF refusals: JSON for the API, a readable page otherwise."""
    message = "The request lacked a valid CSRF token; reload the page and try again."
    logger.warning("CSRF refusal on %s: %s", request.path, reason)
    if request.path.startswith("/s/") and "/api/" in request.path:
        return _json_error(403, message)
    return render(request, "annotate/error.html", {"message": message}, status=403)
