import os

from django.core.wsgi import get_wsgi_application

# Production unless told otherwise: without its environment the app refuses to
# start instead of serving with DEBUG on and the repository's development key.
# Development asks for it by name (DJANGO_SETTINGS_MODULE=config.settings.base,
# as manage.py does).
os.environ.setdefault("DJANGO_SETTINGS_MODULE", "config.settings.production")
os.environ.setdefault("MUJOCO_GL", "egl")

application = get_wsgi_application()
