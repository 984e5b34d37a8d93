"""Production: everything that differs comes from the environment.

config.wsgi and config.celery (gunicorn, the Celery workers and beat) use
these settings unless DJANGO_SETTINGS_MODULE names others.

Required: DJANGO_SECRET_KEY (50 or more random characters),
DJANGO_ALLOWED_HOSTS (comma-separated), DATABASE_URL (PostgreSQL) and
CELERY_BROKER_URL (Redis).

Optional: ALIGNDIFF_MEDIA_ROOT (the media directory, one that every machine
mounts at the same path); ALIGNDIFF_MEDIA_STORAGE=s3 with
AWS_STORAGE_BUCKET_NAME (and AWS_S3_ENDPOINT_URL for a service other than
Amazon's) to serve the pair videos from a bucket (see base.py);
DJANGO_CSRF_TRUSTED_ORIGINS (https://host, comma-separated, when a proxy
changes the host); DJANGO_SECURE_SSL_REDIRECT=0 behind a proxy that redirects
itself, or to try the layout over plain HTTP on loopback (`make serve`);
DJANGO_HSTS_SECONDS.

Static files are served by WhiteNoise from STATIC_ROOT (`manage.py
collectstatic` first), compressed and with hashed names cached for ever.
"""

import os

from django.core.exceptions import ImproperlyConfigured

from .base import *  # noqa: F403
from .base import MIDDLEWARE, STORAGES

DEBUG = False

for _name in (
    "DJANGO_SECRET_KEY",
    "DJANGO_ALLOWED_HOSTS",
    "DATABASE_URL",
    "CELERY_BROKER_URL",
):
    if not os.environ.get(_name):
        raise ImproperlyConfigured(f"{_name} must be set in production")
SECRET_KEY = os.environ["DJANGO_SECRET_KEY"]
if len(SECRET_KEY) < 50 or SECRET_KEY.startswith("insecure-"):
    raise ImproperlyConfigured("DJANGO_SECRET_KEY must be a long random string")
if os.environ["CELERY_BROKER_URL"].startswith("filesystem"):
    raise ImproperlyConfigured(
        "CELERY_BROKER_URL must name a broker every machine reaches (redis://...)"
    )

# WhiteNoise right after SecurityMiddleware, as its documentation says.
MIDDLEWARE = list(MIDDLEWARE)
MIDDLEWARE.insert(
    MIDDLEWARE.index("django.middleware.security.SecurityMiddleware") + 1,
    "whitenoise.middleware.WhiteNoiseMiddleware",
)
STORAGES = {
    **STORAGES,
    "staticfiles": {
        "BACKEND": "whitenoise.storage.CompressedManifestStaticFilesStorage"
    },
}

# Cookies only over HTTPS, and HTTPS enforced.
SESSION_COOKIE_SECURE = True
CSRF_COOKIE_SECURE = True
SESSION_COOKIE_HTTPONLY = True
CSRF_TRUSTED_ORIGINS = [
    o.strip()
    for o in os.environ.get("DJANGO_CSRF_TRUSTED_ORIGINS", "").split(",")
    if o.strip()
]
SECURE_SSL_REDIRECT = os.environ.get("DJANGO_SECURE_SSL_REDIRECT", "1") == "1"
SECURE_PROXY_SSL_HEADER = ("HTTP_X_FORWARDED_PROTO", "https")
SECURE_HSTS_SECONDS = int(os.environ.get("DJANGO_HSTS_SECONDS", str(365 * 24 * 3600)))
SECURE_HSTS_INCLUDE_SUBDOMAINS = True
SECURE_HSTS_PRELOAD = True
SECURE_CONTENT_TYPE_NOSNIFF = True
SECURE_REFERRER_POLICY = "same-origin"
X_FRAME_OPTIONS = "DENY"
