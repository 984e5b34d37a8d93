"""Settings shared by every deployment.

Everything that differs between a laptop and a cluster comes from environment
variables; the defaults are the embedded ones (SQLite, a filesystem Celery
broker) so a fresh clone runs with Python alone.
"""

import os
from pathlib import Path

import dj_database_url

BASE_DIR = Path(__file__).resolve().parent.parent.parent
# Everything the app writes at run time (database, broker queues, datasets,
# videos) lives under one directory, ignored by git.
VAR_DIR = Path(os.environ.get("ALIGNDIFF_VAR_DIR", BASE_DIR / "var")).resolve()

SECRET_KEY = os.environ.get(
    "DJANGO_SECRET_KEY", "insecure-development-key-not-for-production"
)
DEBUG = os.environ.get("DJANGO_DEBUG", "1") == "1"
ALLOWED_HOSTS = [
    h.strip()
    for h in os.environ.get("DJANGO_ALLOWED_HOSTS", "127.0.0.1,localhost").split(",")
    if h.strip()
]

INSTALLED_APPS = [
    "django.contrib.admin",
    "django.contrib.auth",
    "django.contrib.contenttypes",
    "django.contrib.sessions",
    "django.contrib.messages",
    "django.contrib.staticfiles",
    "annotation",
]

MIDDLEWARE = [
    "django.middleware.security.SecurityMiddleware",
    "django.contrib.sessions.middleware.SessionMiddleware",
    "django.middleware.common.CommonMiddleware",
    "django.middleware.csrf.CsrfViewMiddleware",
    "django.contrib.auth.middleware.AuthenticationMiddleware",
    "django.contrib.messages.middleware.MessageMiddleware",
    "django.middleware.clickjacking.XFrameOptionsMiddleware",
    # Turns django-ratelimit's refusals into RATELIMIT_VIEW's 429 page.
    "django_ratelimit.middleware.RatelimitMiddleware",
]

ROOT_URLCONF = "config.urls"
SESSION_ENGINE = "config.sessions"  # database sessions, read without the ORM

TEMPLATES = [
    {
        "BACKEND": "django.template.backends.django.DjangoTemplates",
        "DIRS": [BASE_DIR / "templates"],
        "APP_DIRS": True,
        "OPTIONS": {
            "context_processors": [
                "django.template.context_processors.request",
                "django.contrib.auth.context_processors.auth",
                "django.contrib.messages.context_processors.messages",
            ],
        },
    },
]

WSGI_APPLICATION = "config.wsgi.application"

_SQLITE_OPTIONS = {
    # WAL lets readers run beside the single writer; IMMEDIATE takes the write
    # lock at BEGIN so two writers queue on busy_timeout instead of failing
    # halfway through a transaction.
    "transaction_mode": "IMMEDIATE",
    "timeout": 20,
    "init_command": (
        "PRAGMA journal_mode=WAL; PRAGMA synchronous=NORMAL; PRAGMA busy_timeout=20000;"
    ),
}


def _database() -> dict:
    url = os.environ.get("DATABASE_URL")
    if url:
        return dj_database_url.parse(url, conn_max_age=60, conn_health_checks=True)
    return {
        "ENGINE": "config.sqlite",
        "NAME": Path(os.environ.get("ALIGNDIFF_SQLITE_PATH", VAR_DIR / "db.sqlite3")),
        "OPTIONS": dict(_SQLITE_OPTIONS),
        # Each web thread keeps its connection: opening one (and its pragmas)
        # costs more than most requests' queries.
        "CONN_MAX_AGE": 60,
        "CONN_HEALTH_CHECKS": True,
    }


DATABASES = {"default": _database()}
DEFAULT_AUTO_FIELD = "django.db.models.BigAutoField"

AUTH_PASSWORD_VALIDATORS = [
    {"NAME": "django.contrib.auth.password_validation.MinimumLengthValidator"},
]

LANGUAGE_CODE = "en-us"
TIME_ZONE = "UTC"
USE_I18N = True
USE_TZ = True

STATIC_URL = "static/"
STATICFILES_DIRS = [BASE_DIR / "static"]
STATIC_ROOT = VAR_DIR / "staticfiles"
MEDIA_URL = "/media/"
MEDIA_ROOT = Path(os.environ.get("ALIGNDIFF_MEDIA_ROOT", VAR_DIR / "media"))
# Where the pair videos are served from. "filesystem": MEDIA_ROOT, a
# directory every machine mounts at the same path. "s3": an S3-compatible
# bucket through django-storages: render workers upload each video after
# rendering and the media view redirects to a signed URL (the bucket answers
# the range requests). Model files and job folders stay in MEDIA_ROOT either
# way. Credentials come from boto3's own chain (AWS_ACCESS_KEY_ID and
# AWS_SECRET_ACCESS_KEY in the environment, an instance role), never from here.
ALIGNDIFF_MEDIA_STORAGE = os.environ.get("ALIGNDIFF_MEDIA_STORAGE", "filesystem")


def _storages(kind: str) -> dict:
    from django.core.exceptions import ImproperlyConfigured

    if kind == "filesystem":
        default = {"BACKEND": "django.core.files.storage.FileSystemStorage"}
    elif kind == "s3":
        if not os.environ.get("AWS_STORAGE_BUCKET_NAME"):
            raise ImproperlyConfigured(
                "ALIGNDIFF_MEDIA_STORAGE=s3 needs AWS_STORAGE_BUCKET_NAME"
            )
        default = {
            "BACKEND": "storages.backends.s3.S3Storage",
            "OPTIONS": {
                "bucket_name": os.environ["AWS_STORAGE_BUCKET_NAME"],
                # Another S3-compatible service (MinIO, Ceph, R2...).
                "endpoint_url": os.environ.get("AWS_S3_ENDPOINT_URL") or None,
                "region_name": os.environ.get("AWS_S3_REGION_NAME") or None,
                "addressing_style": os.environ.get("AWS_S3_ADDRESSING_STYLE") or None,
                "location": os.environ.get("AWS_LOCATION", ""),
                # Private objects, reached through URLs signed for an hour.
                "default_acl": None,
                "querystring_auth": True,
                "querystring_expire": int(
                    os.environ.get("AWS_QUERYSTRING_EXPIRE", "3600")
                ),
                # A video's name is its content key: the same name, the same file.
                "file_overwrite": True,
            },
        }
    else:
        raise ImproperlyConfigured(
            f"ALIGNDIFF_MEDIA_STORAGE must be filesystem or s3, got {kind!r}"
        )
    return {
        "default": default,
        "staticfiles": {
            "BACKEND": "django.contrib.staticfiles.storage.StaticFilesStorage"
        },
    }


STORAGES = _storages(ALIGNDIFF_MEDIA_STORAGE)
# Behaviour datasets (HDF5) and their generation shards.
DATASETS_ROOT = Path(os.environ.get("ALIGNDIFF_DATASETS_ROOT", VAR_DIR / "datasets"))
# The largest dataset file `import_dataset` reads; a larger one is refused
# before it is opened. 2 GiB holds D4RL's million-step files several times.
ALIGNDIFF_MAX_UPLOAD_BYTES = int(
    os.environ.get("ALIGNDIFF_MAX_UPLOAD_BYTES", str(2 * 1024**3))
)

# The cache holds django-ratelimit's counters, so it must be one every web
# process shares. With Redis (the production layout) it is Redis, whose INCR
# is atomic; the embedded default is a folder under VAR_DIR, shared by the
# processes of one machine (an increment there is a read and a write, so two
# requests at the same instant may count once: fine for a development server).
_CACHE_URL = os.environ.get("ALIGNDIFF_CACHE_URL") or (
    os.environ.get("CELERY_BROKER_URL", "")
    if os.environ.get("CELERY_BROKER_URL", "").startswith(("redis://", "rediss://"))
    else ""
)
CACHES = {
    "default": (
        {
            "BACKEND": "django.core.cache.backends.redis.RedisCache",
            "LOCATION": _CACHE_URL,
        }
        if _CACHE_URL
        else {
            "BACKEND": "django.core.cache.backends.filebased.FileBasedCache",
            "LOCATION": str(VAR_DIR / "cache"),
        }
    )
}
# Entries (study code, invitation, questionnaire and resume links) and login
# attempts allowed per client address; more get a 429 page. The address is
# REMOTE_ADDR; behind a proxy set DJANGO_RATELIMIT_IP_META_KEY to the header
# it writes (e.g. HTTP_X_REAL_IP).
ALIGNDIFF_JOIN_RATE = os.environ.get("ALIGNDIFF_JOIN_RATE", "30/m")
ALIGNDIFF_LOGIN_RATE = os.environ.get("ALIGNDIFF_LOGIN_RATE", "10/m")
RATELIMIT_USE_CACHE = "default"
RATELIMIT_VIEW = "annotation.views.annotate.ratelimited"
RATELIMIT_IP_META_KEY = os.environ.get("DJANGO_RATELIMIT_IP_META_KEY") or None

LOGIN_URL = "login"
LOGIN_REDIRECT_URL = "home"
LOGOUT_REDIRECT_URL = "login"

# Celery. The embedded broker is kombu's filesystem transport: messages are
# files in a local folder, so no server is needed on one machine. The
# transport ignores the host; naming one spares every process kombu's "No
# hostname was supplied" warning.
CELERY_BROKER_URL = os.environ.get("CELERY_BROKER_URL", "filesystem://localhost//")
_BROKER_DIR = VAR_DIR / "broker"
CELERY_BROKER_TRANSPORT_OPTIONS = (
    {
        "data_folder_in": str(_BROKER_DIR / "queue"),
        "data_folder_out": str(_BROKER_DIR / "queue"),
        "processed_folder": str(_BROKER_DIR / "processed"),
        # Broadcast (control) messages: purge, ping, revoke.
        "control_folder": str(_BROKER_DIR / "control"),
        "store_processed": False,
    }
    if CELERY_BROKER_URL.startswith("filesystem")
    # Redis redelivers a task whose worker died after this many seconds. It must
    # exceed the longest dataset shard, or a slow one is started twice
    # (harmless: shards are idempotent); renders and training jobs do not
    # depend on it (a render claims its video, a job its row, and the sweep
    # below brings back the ones whose worker died).
    else {
        "visibility_timeout": int(os.environ.get("CELERY_VISIBILITY_TIMEOUT", 1800)),
        # Workers look for such messages every 10 s (kombu's default looks on
        # every tenth of those turns only, every 100 s).
        "unacked_restore_throttle": 1,
    }
)
CELERY_RESULT_BACKEND = os.environ.get(
    "CELERY_RESULT_BACKEND",
    "file://" + str(VAR_DIR / "celery-results")
    if CELERY_BROKER_URL.startswith("filesystem")
    else CELERY_BROKER_URL,
)
CELERY_TASK_SERIALIZER = "json"
CELERY_RESULT_SERIALIZER = "json"
CELERY_ACCEPT_CONTENT = ["json"]
# A task is acknowledged after it ran, so a worker killed mid-task leaves it
# on the queue for another worker; tasks are written to be re-run safely.
CELERY_TASK_ACKS_LATE = True
CELERY_TASK_REJECT_ON_WORKER_LOST = True
CELERY_WORKER_PREFETCH_MULTIPLIER = 1
CELERY_BROKER_CONNECTION_RETRY_ON_STARTUP = True
CELERY_TASK_ALWAYS_EAGER = os.environ.get("CELERY_TASK_ALWAYS_EAGER") == "1"
# Nothing reads a task's return value: the rows say how the work went.
CELERY_TASK_IGNORE_RESULT = True

LOGGING = {
    "version": 1,
    "disable_existing_loggers": False,
    "formatters": {
        "plain": {"format": "%(asctime)s %(levelname)s %(name)s %(message)s"}
    },
    "handlers": {"console": {"class": "logging.StreamHandler", "formatter": "plain"}},
    # The handler sits on the root logger, so that absl (dm_control's logging)
    # finds one there and does not add its own, which printed every
    # annotation message a second time.
    "root": {"handlers": ["console"], "level": "WARNING"},
    "loggers": {
        "annotation": {"level": "INFO"},
        # 500s with their tracebacks, also when DEBUG is off.
        "django.request": {
            "handlers": ["console"],
            "level": "ERROR",
            "propagate": False,
        },
    },
}

# Jobs (annotation/services/jobs.py): a running job's process stamps its
# heartbeat this often; one whose heartbeat is older than the stale limit has
# lost its worker and is claimed by the next delivery or queued again by the
# sweep, which Celery beat runs this often.
ALIGNDIFF_JOB_HEARTBEAT_S = float(os.environ.get("ALIGNDIFF_JOB_HEARTBEAT_S", "5"))
ALIGNDIFF_JOB_STALE_AFTER_S = float(os.environ.get("ALIGNDIFF_JOB_STALE_AFTER_S", "60"))
ALIGNDIFF_SWEEP_EVERY_S = float(os.environ.get("ALIGNDIFF_SWEEP_EVERY_S", "30"))
# A job (or video) whose worker died this many times ends failed, with the
# reason on its page, instead of being delivered again for ever.
ALIGNDIFF_JOB_MAX_ATTEMPTS = int(os.environ.get("ALIGNDIFF_JOB_MAX_ATTEMPTS", "3"))
# A running job whose runner made no progress report for this long is hung
# (its heartbeat thread may still beat): the sweep fails it and its process
# is terminated.
ALIGNDIFF_JOB_NO_PROGRESS_S = float(
    os.environ.get("ALIGNDIFF_JOB_NO_PROGRESS_S", "3600")
)
# A run told to stop (cancelled, failed by the sweep, taken over) whose runner
# does not stop within this many seconds has its process terminated.
ALIGNDIFF_JOB_STOP_GRACE_S = float(os.environ.get("ALIGNDIFF_JOB_STOP_GRACE_S", "30"))
CELERY_BEAT_SCHEDULE = {
    "requeue-lost-work": {
        "task": "annotation.tasks.requeue_lost_work",
        "schedule": ALIGNDIFF_SWEEP_EVERY_S,
        # A sweep that waited longer than this is replaced by the next one.
        "options": {"queue": "default", "expires": ALIGNDIFF_SWEEP_EVERY_S},
    }
}
CELERY_BEAT_SCHEDULE_FILENAME = str(VAR_DIR / "celerybeat-schedule")

# Separate queues so a long job never holds up video rendering.
CELERY_TASK_DEFAULT_QUEUE = "default"
CELERY_TASK_ROUTES = {
    "annotation.tasks.render_video": {"queue": "render"},
    "annotation.tasks.run_job": {"queue": "train"},
    # Interactive: never queued behind a training job.
    "annotation.tasks.run_playground": {"queue": "default"},
}
# A hard time limit per queue, in seconds: a task still running after it has
# its process killed. Its soft limit comes a little earlier, so a job or video
# can still record that it ran out of time (the sweep fails one that could
# not). A render claim older than the render limit lost its worker. The
# limits travel with each message, so the web, beat and worker processes
# need the same values.
ALIGNDIFF_QUEUE_TIME_LIMITS_S = {
    "render": float(os.environ.get("ALIGNDIFF_TIME_LIMIT_RENDER_S", "900")),
    "train": float(os.environ.get("ALIGNDIFF_TIME_LIMIT_TRAIN_S", str(24 * 3600))),
    "default": float(os.environ.get("ALIGNDIFF_TIME_LIMIT_DEFAULT_S", "3600")),
}


def _time_limits(queue: str) -> dict:
    hard = ALIGNDIFF_QUEUE_TIME_LIMITS_S[queue]
    return {"time_limit": hard, "soft_time_limit": hard - min(60.0, hard / 10)}


CELERY_TASK_TIME_LIMIT = _time_limits("default")["time_limit"]
CELERY_TASK_SOFT_TIME_LIMIT = _time_limits("default")["soft_time_limit"]
CELERY_TASK_ANNOTATIONS = {
    name: _time_limits(route["queue"]) for name, route in CELERY_TASK_ROUTES.items()
}

CSRF_FAILURE_VIEW = "annotation.views.annotate.csrf_failure"
