"""The app's pages and JSON endpoints, grouped by what they belong to: a study
(admins), a job, a playground session, a questionnaire (admins), and the
participants' pages, which carry a public code or token."""

from django.urls import include, path

from . import views

# Admins: one study, under studies/<study_id>/.
study = [
    path("", views.study_detail, name="study_detail"),
    path("quality/", views.study_quality, name="study_quality"),
    path(
        "quality/exclude-below/", views.study_exclude_below, name="study_exclude_below"
    ),
    path(
        "workers/<int:participation_id>/exclusion/",
        views.worker_exclusion,
        name="worker_exclusion",
    ),
    path("export.<str:fmt>", views.study_export, name="study_export"),
    path("invitations/", views.study_invitation_create, name="study_invitation_create"),
    path(
        "invitations/<int:invitation_id>/revoke/",
        views.study_invitation_revoke,
        name="study_invitation_revoke",
    ),
    path("progress.json", views.study_progress, name="study_progress"),
    path("feedback/import/", views.study_feedback_import, name="study_feedback_import"),
    path("estimate/<str:action>.json", views.study_estimate, name="study_estimate"),
    # Jobs it starts, its results and the playground on its planners.
    path("jobs/train-asm/", views.job_train_asm, name="job_train_asm"),
    path("jobs/relabel/", views.job_relabel, name="job_relabel"),
    path("jobs/evaluate/", views.job_evaluate, name="job_evaluate"),
    path("results/", views.study_results, name="study_results"),
    path("playground/", views.playground_start, name="playground_start"),
    path("questionnaires/new/", views.questionnaire_new, name="questionnaire_new"),
]

job = [
    path("", views.job_detail, name="job_detail"),
    path("status.json", views.job_status, name="job_status"),
    path("cancel/", views.job_cancel, name="job_cancel"),
    path("resume/", views.job_resume, name="job_resume"),
]

playground = [
    path("state.json", views.playground_state, name="playground_state"),
    path("frame.jpg", views.playground_frame, name="playground_frame"),
    path("target", views.playground_target, name="playground_target"),
    path("instruct", views.playground_instruct, name="playground_instruct"),
    path("stop", views.playground_stop, name="playground_stop"),
]

# Admins: one questionnaire's building and results.
questionnaire = [
    path("", views.questionnaire_detail, name="questionnaire_detail"),
    path("status.json", views.questionnaire_status, name="questionnaire_status"),
    path("results/", views.questionnaire_results, name="questionnaire_results"),
    path("answers.<str:fmt>", views.questionnaire_export, name="questionnaire_export"),
]

# Annotators, in a study by its public code.
annotating = [
    path("consent/", views.consent, name="consent"),
    path("instructions/", views.instructions, name="instructions"),
    path("annotate/", views.annotate, name="annotate"),
    path("paused/", views.paused, name="paused"),
    path("done/", views.done, name="done"),
    path("api/next", views.api_next, name="api_next"),
    path("api/submit", views.api_submit, name="api_submit"),
]

# Evaluators, in a questionnaire by its public code.
evaluating = [
    path("", views.questionnaire_join, name="questionnaire_join"),
    path("consent/", views.questionnaire_consent, name="questionnaire_consent"),
    path("about-you/", views.questionnaire_about, name="questionnaire_about"),
    path("question/", views.questionnaire_question, name="questionnaire_question"),
    path("api/answer", views.questionnaire_answer, name="questionnaire_answer"),
    path("paused/", views.questionnaire_paused, name="questionnaire_paused"),
    path("done/", views.questionnaire_done, name="questionnaire_done"),
]

urlpatterns = [
    path("", views.home, name="home"),
    path("studies/new/", views.study_new, name="study_new"),
    path("studies/<int:study_id>/", include(study)),
    path("jobs/<int:job_id>/", include(job)),
    path("playground/<int:session_id>/", include(playground)),
    path("questionnaires/<int:questionnaire_id>/", include(questionnaire)),
    path("join/", views.join_code, name="join"),
    path("join/<str:token>/", views.join_invitation, name="join_invitation"),
    path("r/<str:token>/", views.resume, name="resume"),
    path("s/<str:code>/", include(annotating)),
    path("q/<str:code>/", include(evaluating)),
    path("qr/<str:token>/", views.questionnaire_resume, name="questionnaire_resume"),
]
