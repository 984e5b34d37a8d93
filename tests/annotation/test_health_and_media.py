import json
import os
import re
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


@pytest.mark.parametrize("header", ["bytes=10240-", "bytes=99999-199999", "bytes=-0"])
def test_media_refuses_a_range_past_the_end(logged_in, media_file, header):
    response = logged_in.get("/media/videos/range-test.mp4", HTTP_RANGE=header)
    assert response.status_code == 416
    assert response["Content-Range"] == "bytes */10240"


@pytest.mark.parametrize(
    "header",
    [
        "bytes=50-10",  # last before first: an invalid range-spec
        "items=1-2",  # a unit this server does not know
        "bytes=-",
        "bytes=",
        "bytes = 0-9",
        "bytes=0-9,20-29",  # several ranges: the whole file instead
        "bytes=0-0,-1",
        "bytes=1-2-3",
        "bytes=\u0661-\u0669",  # digits, but not ASCII ones
        "bytes=" + "9" * 5000 + "-",  # int() refuses to read 5,000 digits
        "bytes=0-" + "9" * 5000,
        "bytes=-" + "1" * 19,
    ],
)
def test_media_ignores_ranges_it_does_not_serve(logged_in, media_file, header):
    response = logged_in.get("/media/videos/range-test.mp4", HTTP_RANGE=header)
    assert response.status_code == 200, header
    assert "Content-Range" not in response
    assert response["Content-Length"] == "10240"
    assert b"".join(response.streaming_content) == media_file.read_bytes()


@pytest.mark.parametrize(
    "header, first, last",
    [("BYTES=0-9", 0, 9), ("bytes=0-9, ,", 0, 9), ("bytes=-99999", 0, 10239)],
)
def test_media_reads_a_range_as_rfc_9110_allows(
    logged_in, media_file, header, first, last
):
    response = logged_in.get("/media/videos/range-test.mp4", HTTP_RANGE=header)
    assert response.status_code == 206
    assert response["Content-Range"] == f"bytes {first}-{last}/10240"
    content = media_file.read_bytes()[first : last + 1]
    assert b"".join(response.streaming_content) == content


def test_media_honours_if_range(logged_in, media_file):
    os.utime(media_file, (1_700_000_000, 1_700_000_000))
    url = "/media/videos/range-test.mp4"
    whole = logged_in.get(url)
    etag, date = whole["ETag"], whole["Last-Modified"]
    assert date == "Tue, 14 Nov 2023 22:13:20 GMT"
    assert re.fullmatch(r'"[0-9a-f]{32}"', etag), etag

    for validator in (etag, date):
        part = logged_in.get(url, HTTP_RANGE="bytes=0-9", HTTP_IF_RANGE=validator)
        assert part.status_code == 206, validator
        assert b"".join(part.streaming_content) == media_file.read_bytes()[:10]
    for stale in ('"0123456789abcdef0123456789abcdef"', "W/" + etag, "yesterday"):
        response = logged_in.get(url, HTTP_RANGE="bytes=0-9", HTTP_IF_RANGE=stale)
        assert response.status_code == 200, stale
        assert b"".join(response.streaming_content) == media_file.read_bytes()
    # Another version of the file has another ETag and date.
    os.utime(media_file, (1_700_000_100, 1_700_000_100))
    for old in (etag, date):
        response = logged_in.get(url, HTTP_RANGE="bytes=0-9", HTTP_IF_RANGE=old)
        assert response.status_code == 200, old
    # Unsatisfiable, but for another version: the whole file, not 416.
    stale = logged_in.get(url, HTTP_RANGE="bytes=99999-", HTTP_IF_RANGE=etag)
    assert stale.status_code == 200
    # A cached copy is still good while the ETag is the same.
    current = logged_in.get(url)["ETag"]
    assert current != etag
    assert logged_in.get(url, HTTP_IF_NONE_MATCH=current).status_code == 304


@pytest.mark.parametrize(
    "path", ["../settings.py", "videos/../../x", "/etc/passwd", "videos/missing.mp4"]
)
def test_media_refuses_paths_outside_media_root(logged_in, path):
    assert logged_in.get(f"/media/{path}").status_code == 404
