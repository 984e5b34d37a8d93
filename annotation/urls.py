from django.urls import path

from . import views

urlpatterns = [
    path("", views.home, name="home"),
    path("studies/<int:study_id>/", views.study_detail, name="study_detail"),
    path(
        "studies/<int:study_id>/progress.json",
        views.study_progress,
        name="study_progress",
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
]
