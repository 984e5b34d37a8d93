"""The app's pages and JSON endpoints: the admins' studies, jobs, playground
sessions and questionnaires, and the participants' pages, which carry a public
code or token."""

from django.urls import path

from . import views


def _route(pattern, view):
    """A route named after its view."""
    return path(pattern, view, name=view.__name__)


urlpatterns = [
    # Admins: their home page and new studies.
    _route("", views.home),
    _route("studies/new/", views.study_new),
    # Admins: one study.
    _route("studies/<int:study_id>/", views.study_detail),
    _route("studies/<int:study_id>/quality/", views.study_quality),
    _route("studies/<int:study_id>/quality/exclude-below/", views.study_exclude_below),
    _route(
        "studies/<int:study_id>/workers/<int:participation_id>/exclusion/",
        views.worker_exclusion,
    ),
    _route("studies/<int:study_id>/export.<str:fmt>", views.study_export),
    _route("studies/<int:study_id>/invitations/", views.study_invitation_create),
    _route(
        "studies/<int:study_id>/invitations/<int:invitation_id>/revoke/",
        views.study_invitation_revoke,
    ),
    _route("studies/<int:study_id>/progress.json", views.study_progress),
    _route("studies/<int:study_id>/feedback/import/", views.study_feedback_import),
    _route("studies/<int:study_id>/estimate/<str:action>.json", views.study_estimate),
    # Jobs it starts, its results and the playground on its planners.
    _route("studies/<int:study_id>/jobs/train-asm/", views.job_train_asm),
    _route("studies/<int:study_id>/jobs/relabel/", views.job_relabel),
    _route("studies/<int:study_id>/jobs/evaluate/", views.job_evaluate),
    _route("studies/<int:study_id>/results/", views.study_results),
    _route("studies/<int:study_id>/playground/", views.playground_start),
    _route("studies/<int:study_id>/questionnaires/new/", views.questionnaire_new),
    # One job, one playground session.
    _route("jobs/<int:job_id>/", views.job_detail),
    _route("jobs/<int:job_id>/status.json", views.job_status),
    _route("jobs/<int:job_id>/cancel/", views.job_cancel),
    _route("jobs/<int:job_id>/resume/", views.job_resume),
    _route("playground/<int:session_id>/state.json", views.playground_state),
    _route("playground/<int:session_id>/frame.jpg", views.playground_frame),
    _route("playground/<int:session_id>/target", views.playground_target),
    _route("playground/<int:session_id>/instruct", views.playground_instruct),
    _route("playground/<int:session_id>/stop", views.playground_stop),
    # One questionnaire's building and results.
    _route("questionnaires/<int:questionnaire_id>/", views.questionnaire_detail),
    _route(
        "questionnaires/<int:questionnaire_id>/status.json", views.questionnaire_status
    ),
    _route(
        "questionnaires/<int:questionnaire_id>/results/", views.questionnaire_results
    ),
    _route(
        "questionnaires/<int:questionnaire_id>/answers.<str:fmt>",
        views.questionnaire_export,
    ),
    # Participants, by a public code or a signed token.
    path("join/", views.join_code, name="join"),
    _route("join/<str:token>/", views.join_invitation),
    _route("r/<str:token>/", views.resume),
    # Annotators, in a study by its public code.
    _route("s/<str:code>/consent/", views.consent),
    _route("s/<str:code>/instructions/", views.instructions),
    _route("s/<str:code>/annotate/", views.annotate),
    _route("s/<str:code>/paused/", views.paused),
    _route("s/<str:code>/done/", views.done),
    _route("s/<str:code>/api/next", views.api_next),
    _route("s/<str:code>/api/submit", views.api_submit),
    # Evaluators, in a questionnaire by its public code.
    _route("q/<str:code>/", views.questionnaire_join),
    _route("q/<str:code>/consent/", views.questionnaire_consent),
    _route("q/<str:code>/about-you/", views.questionnaire_about),
    _route("q/<str:code>/question/", views.questionnaire_question),
    _route("q/<str:code>/api/answer", views.questionnaire_answer),
    _route("q/<str:code>/paused/", views.questionnaire_paused),
    _route("q/<str:code>/done/", views.questionnaire_done),
    _route("qr/<str:token>/", views.questionnaire_resume),
]
