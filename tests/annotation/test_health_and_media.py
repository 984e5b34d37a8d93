import json
from pathlib import Path

import pytest
from django.conf import settings

from annotation.models import Role
from annotation.services import user_create_with_role


@pytest.mark.django_db
def test_healthz_reports_database_and_broker(client):
    response = client.get("/healthz")
    assert response.status_code == 200
    body = json.loads(response.content)
    assert body["database"]["ok"] is True
    assert body["broker"]["ok"] is True
    assert body["status"] == "ok"


@pytest.mark.django_db
def test_healthz_says_when_the_broker_is_unreachable(client, settings):
    from config.celery import app

    old = app.conf.broker_url
    # A loopback port where nothing listens.
    app.conf.broker_url = "redis://127.0.0.1:9/0"
    try:
        body = json.loads(client.get("/healthz").content)
    finally:
        app.conf.broker_url = old
    assert body["broker"]["ok"] is False
    assert body["status"] == "degraded"
    assert body["database"]["ok"] is True


@pytest.fixture
def media_file():
    path = Path(settings.MEDIA_ROOT) / "videos" / "range-test.mp4"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(bytes(range(256)) * 40)  # 10,240 bytes
    yield path
    path.unlink()


@pytest.fixture
def logged_in(client, db):
    user = user_create_with_role(
        username="ann", password="pw-ann-123", role=Role.ANNOTATOR
    )
    client.force_login(user)
    return client


def test_media_needs_login(client, db, media_file):
    response = client.get("/media/videos/range-test.mp4")
    assert response.status_code == 302


def test_media_serves_whole_file_and_ranges(logged_in, media_file):
    whole = logged_in.get("/media/videos/range-test.mp4")
    assert whole.status_code == 200
    assert whole["Accept-Ranges"] == "bytes"
    assert b"".join(whole.streaming_content) == media_file.read_bytes()

    part = logged_in.get("/media/videos/range-test.mp4", HTTP_RANGE="bytes=100-199")
    assert part.status_code == 206
    assert part["Content-Range"] == "bytes 100-199/10240"
    assert b"".join(part.streaming_content) == media_file.read_bytes()[100:200]

    tail = logged_in.get("/media/videos/range-test.mp4", HTTP_RANGE="bytes=-10")
    assert tail.status_code == 206
    assert b"".join(tail.streaming_content) == media_file.read_bytes()[-10:]

    open_ended = logged_in.get(
        "/media/videos/range-test.mp4", HTTP_RANGE="bytes=10200-"
    )
    assert open_ended["Content-Range"] == "bytes 10200-10239/10240"


@pytest.mark.parametrize(
    "header", ["bytes=99999-", "bytes=50-10", "items=1-2", "bytes=-"]
)
def test_media_refuses_bad_ranges(logged_in, media_file, header):
    response = logged_in.get("/media/videos/range-test.mp4", HTTP_RANGE=header)
    assert response.status_code == 416
    assert response["Content-Range"] == "bytes */10240"


@pytest.mark.parametrize(
    "path", ["../settings.py", "videos/../../x", "/etc/passwd", "videos/missing.mp4"]
)
def test_media_refuses_paths_outside_media_root(logged_in, path):
    assert logged_in.get(f"/media/{path}").status_code == 404
