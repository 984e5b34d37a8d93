"""The Celery app. Settings come from Django's, prefixed ``CELERY_``."""

import os

from celery import Celery

# Production unless told otherwise, as in config/wsgi.py: a worker started with
# nothing set refuses to start rather than run on the development settings.
os.environ.setdefault("DJANGO_SETTINGS_MODULE", "config.settings.production")
# Rendering happens in worker processes without a display.
os.environ.setdefault("MUJOCO_GL", "egl")

app = Celery("aligndiff")
app.config_from_object("django.conf:settings", namespace="CELERY")
app.autodiscover_tasks()
