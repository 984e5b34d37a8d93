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
]
