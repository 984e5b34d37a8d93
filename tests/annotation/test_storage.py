"""Media in an S3-compatible bucket (django-storages), served by redirect.

moto's server is the bucket: a real S3 HTTP endpoint on loopback, reached by
boto3 through django-storages exactly as Amazon's or MinIO's would be.
"""

from __future__ import annotations

import urllib.request
from pathlib import Path

import pytest
from django.conf import settings
from django.test import Client

from annotation.media import media_publish
from annotation.models import Role, Video
from annotation.services import user_create_with_role
from config.servers import free_port
from config.settings.base import _storages

BUCKET = "aligndiff-media"


@pytest.fixture
def bucket(settings, monkeypatch):
    import boto3
    from moto.server import ThreadedMotoServer

    port = free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    for name, value in {
        "AWS_ACCESS_KEY_ID": "test-access-key",
        "AWS_SECRET_ACCESS_KEY": "test-secret-key",
        "AWS_STORAGE_BUCKET_NAME": BUCKET,
        "AWS_S3_ENDPOINT_URL": endpoint,
        "AWS_S3_REGION_NAME": "us-east-1",
        "AWS_S3_ADDRESSING_STYLE": "path",
    }.items():
        monkeypatch.setenv(name, value)
    # The server keeps its buckets in this process: start from none.
    urllib.request.urlopen(
        urllib.request.Request(endpoint + "/moto-api/reset", method="POST")
    ).close()
    client = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1")
    client.create_bucket(Bucket=BUCKET)
    settings.STORAGES = _storages("s3")
    yield client
    server.stop()


@pytest.fixture
def annotator(client, db):
    user = user_create_with_role(
        username="ann", password="pw-ann-123", role=Role.ANNOTATOR
    )
    client.force_login(user)
    return client


def _local(relative: str, content: bytes) -> Path:
    path = Path(settings.MEDIA_ROOT) / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(content)
    return path


def test_a_published_video_is_served_from_the_bucket_with_ranges(bucket, annotator):
    content = bytes(range(256)) * 40
    _local("videos/s3-test.mp4", content)
    media_publish(relative_path="videos/s3-test.mp4")
    stored = bucket.get_object(Bucket=BUCKET, Key="videos/s3-test.mp4")
    assert stored["Body"].read() == content

    response = annotator.get("/media/videos/s3-test.mp4")
    assert response.status_code == 302
    signed = response["Location"]
    assert signed.startswith(bucket.meta.endpoint_url + f"/{BUCKET}/videos/")
    assert "Signature" in signed and "Expires" in signed
    request = urllib.request.Request(signed, headers={"Range": "bytes=100-199"})
    with urllib.request.urlopen(request, timeout=10) as part:
        assert part.status == 206
        assert part.headers["Content-Range"] == "bytes 100-199/10240"
        assert part.read() == content[100:200]


def test_only_logged_in_users_get_the_signed_url(bucket, client, db):
    _local("videos/s3-private.mp4", b"x" * 100)
    media_publish(relative_path="videos/s3-private.mp4")
    response = client.get("/media/videos/s3-private.mp4")
    assert response.status_code == 302
    assert response["Location"].startswith("/accounts/login/")
    assert BUCKET not in response["Location"]


def test_files_other_than_videos_stay_in_media_root(bucket, annotator, tmp_path):
    media_publish(relative_path="jobs/1/curves.png")  # not published: no error
    assert "Contents" not in bucket.list_objects_v2(Bucket=BUCKET)
    video = _local("videos/local-only.mp4", b"abc")
    # The filesystem storage serves from MEDIA_ROOT with ranges, as before.
    from django.test import override_settings

    with override_settings(STORAGES=_storages("filesystem")):
        response = annotator.get("/media/videos/local-only.mp4")
        assert response.status_code == 200
        assert b"".join(response.streaming_content) == video.read_bytes()


def test_rendering_uploads_the_video_to_the_bucket(bucket, tiny_dataset):
    from annotation import services

    study = services.study_create(
        name="s3", dataset=tiny_dataset, n_pairs=1, gold_rate=0
    )
    video = services.video_render(video=study.pairs.get().video)
    assert video.status == Video.Status.READY
    local = (Path(settings.MEDIA_ROOT) / video.file).read_bytes()
    remote = bucket.get_object(Bucket=BUCKET, Key=video.file)["Body"].read()
    assert remote == local and local[4:8] == b"ftyp"


def test_questionnaire_videos_are_uploaded_and_play_from_the_bucket(
    bucket, db, tiny_shards, tmp_path
):
    from learning.data.generate import merge_shards
    from tests.annotation.questionnaire_factories import make_respondent
    from tests.annotation.test_questionnaire_clips import rendered_questionnaire

    data = merge_shards(tiny_shards, tmp_path / "tiny.h5")
    questionnaire = rendered_questionnaire(data)
    video_set = questionnaire.video_sets.get()
    files = [*video_set.clips, video_set.before_clip]
    keys = {o["Key"] for o in bucket.list_objects_v2(Bucket=BUCKET)["Contents"]}
    assert keys == set(files)
    for relative in files:
        local = (Path(settings.MEDIA_ROOT) / relative).read_bytes()
        remote = bucket.get_object(Bucket=BUCKET, Key=relative)["Body"].read()
        assert remote == local and local[4:8] == b"ftyp"

    # The evaluator's browser is sent to the bucket, which plays the clip.
    evaluator = make_respondent(questionnaire).user
    client = Client()
    client.force_login(evaluator)
    for clip, url in zip(video_set.clips, video_set.urls, strict=True):
        response = client.get(url)
        assert response.status_code == 302, url
        signed = response["Location"]
        assert signed.startswith(bucket.meta.endpoint_url + f"/{BUCKET}/{clip}?")
        request = urllib.request.Request(signed, headers={"Range": "bytes=0-99"})
        with urllib.request.urlopen(request, timeout=10) as part:
            assert part.status == 206
            local = (Path(settings.MEDIA_ROOT) / clip).read_bytes()
            assert part.read() == local[:100]


def test_a_set_whose_upload_fails_leaves_no_videos_behind(
    bucket, db, tiny_shards, tmp_path
):
    from learning.data.generate import merge_shards
    from tests.annotation.test_questionnaire_clips import rendered_questionnaire

    data = merge_shards(tiny_shards, tmp_path / "tiny.h5")
    folder = Path(settings.MEDIA_ROOT) / "videos" / "questionnaires"
    before = set(folder.iterdir()) if folder.is_dir() else set()
    bucket.delete_bucket(Bucket=BUCKET)  # every upload now fails
    with pytest.raises(Exception, match="NoSuchBucket"):
        rendered_questionnaire(data)
    assert set(folder.iterdir()) == before


def test_s3_storage_needs_a_bucket(monkeypatch):
    from django.core.exceptions import ImproperlyConfigured

    monkeypatch.delenv("AWS_STORAGE_BUCKET_NAME", raising=False)
    with pytest.raises(ImproperlyConfigured, match="AWS_STORAGE_BUCKET_NAME"):
        _storages("s3")
    with pytest.raises(ImproperlyConfigured, match="filesystem or s3"):
        _storages("ftp")
