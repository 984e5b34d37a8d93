from django.apps import AppConfig
from django.db.models.signals import post_migrate


def _ensure_roles(sender, **kwargs) -> None:
    from .services import roles_ensure

    roles_ensure()


def _ensure_embedded_broker_folders() -> None:
    """The filesystem broker and result backend need their folders to exist."""
    from pathlib import Path

    from django.conf import settings

    options = getattr(settings, "CELERY_BROKER_TRANSPORT_OPTIONS", {}) or {}
    folders = [
        options.get(k)
        for k in (
            "data_folder_in",
            "data_folder_out",
            "processed_folder",
            "control_folder",
        )
    ]
    backend = getattr(settings, "CELERY_RESULT_BACKEND", "") or ""
    if backend.startswith("file://"):
        folders.append(backend[len("file://") :])
    for folder in filter(None, folders):
        Path(folder).mkdir(parents=True, exist_ok=True)


class AnnotationConfig(AppConfig):
    default_auto_field = "django.db.models.BigAutoField"
    name = "annotation"
    verbose_name = "Annotation"

    def ready(self) -> None:
        post_migrate.connect(_ensure_roles, sender=self)
        _ensure_embedded_broker_folders()
