from django.urls import path

from . import views

urlpatterns = [
    path("", views.home, name="home"),
    path("studies/<int:study_id>/", views.study_detail, name="study_detail"),
    path("studies/new/", views.study_new, name="study_new"),
    path("studies/<int:study_id>/quality/", views.study_quality, name="study_quality"),
    path(
        "studies/<int:study_id>/quality/exclude-below/",
        views.study_exclude_below,
        name="study_exclude_below",
    ),
    path(
        "studies/<int:study_id>/workers/<int:participation_id>/exclusion/",
        views.worker_exclusion,
        name="worker_exclusion",
    ),
    path(
        "studies/<int:study_id>/export.<str:fmt>",
        views.study_export,
        name="study_export",
    ),
    path(
        "studies/<int:study_id>/invitations/",
        views.study_invitation_create,
        name="study_invitation_create",
    ),
    path(
        "studies/<int:study_id>/invitations/<int:invitation_id>/revoke/",
        views.study_invitation_revoke,
        name="study_invitation_revoke",
    ),
    path(
        "studies/<int:study_id>/progress.json",
        views.study_progress,
        name="study_progress",
    ),
    # Jobs.
    path(
        "studies/<int:study_id>/jobs/train-asm/",
        views.job_train_asm,
        name="job_train_asm",
    ),
    path("studies/<int:study_id>/jobs/relabel/", views.job_relabel, name="job_relabel"),
    path(
        "studies/<int:study_id>/feedback/import/",
        views.study_feedback_import,
        name="study_feedback_import",
    ),
    path(
        "studies/<int:study_id>/jobs/evaluate/",
        views.job_evaluate,
        name="job_evaluate",
    ),
    path("jobs/<int:job_id>/", views.job_detail, name="job_detail"),
    path("jobs/<int:job_id>/status.json", views.job_status, name="job_status"),
    path("jobs/<int:job_id>/cancel/", views.job_cancel, name="job_cancel"),
    path("jobs/<int:job_id>/resume/", views.job_resume, name="job_resume"),
    # Results and the playground.
    path("studies/<int:study_id>/results/", views.study_results, name="study_results"),
    path(
        "studies/<int:study_id>/playground/",
        views.playground_start,
        name="playground_start",
    ),
    path(
        "playground/<int:session_id>/state.json",
        views.playground_state,
        name="playground_state",
    ),
    path(
        "playground/<int:session_id>/frame.jpg",
        views.playground_frame,
        name="playground_frame",
    ),
    path(
        "playground/<int:session_id>/target",
        views.playground_target,
        name="playground_target",
    ),
    path(
        "playground/<int:session_id>/instruct",
        views.playground_instruct,
        name="playground_instruct",
    ),
    path(
        "playground/<int:session_id>/stop",
        views.playground_stop,
        name="playground_stop",
    ),
    # Annotators.
    path("join/", views.join_code, name="join"),
    path("join/<str:token>/", views.join_invitation, name="join_invitation"),
    path("r/<str:token>/", views.resume, name="resume"),
    path("s/<str:code>/consent/", views.consent, name="consent"),
    path("s/<str:code>/instructions/", views.instructions, name="instructions"),
    path("s/<str:code>/annotate/", views.annotate, name="annotate"),
    path("s/<str:code>/paused/", views.paused, name="paused"),
    path("s/<str:code>/done/", views.done, name="done"),
    path("s/<str:code>/api/next", views.api_next, name="api_next"),
    path("s/<str:code>/api/submit", views.api_submit, name="api_submit"),
    path(
        "studies/<int:study_id>/estimate/<str:action>.json",
        views.study_estimate,
        name="study_estimate",
    ),
    # Evaluator questionnaires: building and results (admins).
    path(
        "studies/<int:study_id>/questionnaires/new/",
        views.questionnaire_new,
        name="questionnaire_new",
    ),
    path(
        "questionnaires/<int:questionnaire_id>/",
        views.questionnaire_detail,
        name="questionnaire_detail",
    ),
    path(
        "questionnaires/<int:questionnaire_id>/status.json",
        views.questionnaire_status,
        name="questionnaire_status",
    ),
    path(
        "questionnaires/<int:questionnaire_id>/results/",
        views.questionnaire_results,
        name="questionnaire_results",
    ),
    path(
        "questionnaires/<int:questionnaire_id>/answers.<str:fmt>",
        views.questionnaire_export,
        name="questionnaire_export",
    ),
    # Evaluators.
    path("q/<str:code>/", views.questionnaire_join, name="questionnaire_join"),
    path("qr/<str:token>/", views.questionnaire_resume, name="questionnaire_resume"),
    path(
        "q/<str:code>/consent/",
        views.questionnaire_consent,
        name="questionnaire_consent",
    ),
    path(
        "q/<str:code>/about-you/", views.questionnaire_about, name="questionnaire_about"
    ),
    path(
        "q/<str:code>/question/",
        views.questionnaire_question,
        name="questionnaire_question",
    ),
    path(
        "q/<str:code>/api/answer",
        views.questionnaire_answer,
        name="questionnaire_answer",
    ),
    path(
        "q/<str:code>/paused/", views.questionnaire_paused, name="questionnaire_paused"
    ),
    path("q/<str:code>/done/", views.questionnaire_done, name="questionnaire_done"),
]
