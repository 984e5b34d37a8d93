"""Settings for the test suite: a private var directory, fast hashing."""

import os
import tempfile
from pathlib import Path

os.environ.setdefault("ALIGNDIFF_VAR_DIR", tempfile.mkdtemp(prefix="aligndiff-test-"))
# A worker a test kills has its job claimed again within seconds (production
# waits a minute); the worker processes tests start read these too.
os.environ.setdefault("ALIGNDIFF_JOB_HEARTBEAT_S", "1")
os.environ.setdefault("ALIGNDIFF_JOB_STALE_AFTER_S", "10")

from .base import *  # noqa: E402,F403
from .base import DATABASES, VAR_DIR  # noqa: E402

PASSWORD_HASHERS = ["django.contrib.auth.hashers.MD5PasswordHasher"]
MEDIA_ROOT = Path(VAR_DIR) / "media"
DATASETS_ROOT = Path(VAR_DIR) / "datasets"

if DATABASES["default"]["ENGINE"] == "config.sqlite":
    # A file, not memory, so a real Celery worker process started by a test
    # sees the rows the test wrote (ALIGNDIFF_SQLITE_PATH points it here).
    DATABASES["default"]["TEST"] = {"NAME": str(Path(VAR_DIR) / "test-db.sqlite3")}
