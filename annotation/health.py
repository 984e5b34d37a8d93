"""Reachability checks for /healthz."""

from __future__ import annotations

import re
from pathlib import Path

from django.db import connection

# user:password@ in a URL a driver's error message repeats (/healthz is public).
_CREDENTIALS = re.compile(r"(\w+://)[^/@\s]*@")


def _without_credentials(text: str) -> str:
    return _CREDENTIALS.sub(r"\1***@", text)


def database_check() -> tuple[bool, str]:
    try:
        with connection.cursor() as cursor:
            cursor.execute("SELECT 1")
            cursor.fetchone()
    except Exception as exc:
        return False, f"{type(exc).__name__}: {exc}"
    return True, connection.vendor


def broker_check(*, timeout: float = 2.0) -> tuple[bool, str]:
    from config.celery import app

    url = app.conf.broker_url or ""
    if url.startswith("filesystem"):
        options = app.conf.broker_transport_options or {}
        folder = Path(options.get("data_folder_in", ""))
        try:
            folder.mkdir(parents=True, exist_ok=True)
            probe = folder / ".healthz"
            probe.write_text("ok")
            probe.unlink()
        except OSError as exc:
            return False, f"filesystem broker folder {folder}: {exc}"
        return True, "filesystem"
    try:
        with app.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=timeout)
            transport = conn.transport_cls
    except Exception as exc:
        return False, f"{type(exc).__name__}: {exc}"
    return True, str(transport)


def health() -> dict:
    db_ok, db_detail = database_check()
    broker_ok, broker_detail = broker_check()
    return {
        "status": "ok" if db_ok and broker_ok else "degraded",
        "database": {"ok": db_ok, "detail": _without_credentials(db_detail)},
        "broker": {"ok": broker_ok, "detail": _without_credentials(broker_detail)},
    }
