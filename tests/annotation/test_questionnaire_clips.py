"""What an evaluator's browser gets of a video set: nothing that tells a
clip's level or algorithm (names, order on the page, response headers).

The sets here are rendered for real (`video_set_files_render`) from rollouts
of a simple Walker controller; only the planner training is left out (the
whole build is `test_questionnaires`).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from django.conf import settings
from django.db import transaction
from django.test import Client
from django.urls import reverse
from django.utils.http import http_date

from annotation.models import Questionnaire, VideoSet
from annotation.services.questionnaires import video_set_files_render
from tests.annotation.factories import make_study
from tests.annotation.questionnaire_factories import (
    make_questionnaire,
    make_respondent,
)
from tests.learning.test_video_sets import LevelSeekingPolicy

torch.set_num_threads(1)
CLIP_URL = re.compile(r"/media/videos/questionnaires/[A-Za-z0-9_-]{16}\.mp4")
# What may differ between the clips of a set: their random names (and the
# validator made from them); their lengths are the same.
PER_FILE = {"ETag", "Content-Disposition"}


@pytest.fixture(scope="module")
def walker_data(tiny_shards, tmp_path_factory):
    from learning.data.generate import merge_shards

    return merge_shards(tiny_shards, tmp_path_factory.mktemp("clips") / "tiny.h5")


def rendered_questionnaire(data) -> Questionnaire:
    """An open questionnaire of one video set whose videos are rendered."""
    from learning.evaluation.video_sets import VideoSetSettings, rollout_levels

    video = VideoSetSettings(seconds=0.25, before_seconds=0.1, width=64, height=48)
    rollouts = rollout_levels(LevelSeekingPolicy(), data, 100, "speed", video)
    files = video_set_files_render(rollouts=rollouts, width=64, height=48)
    questionnaire = make_questionnaire(
        make_study(n_pairs=1),
        algorithms=("AlignDiff",),
        attributes=("speed",),
        sets_per_cell=1,
        sets_per_evaluator=1,
        before=True,
    )
    VideoSet.objects.filter(questionnaire=questionnaire).update(
        clips=files.clips, before_clip=files.before_clip
    )
    return questionnaire


def evaluator_page(questionnaire: Questionnaire) -> tuple[Client, list[str]]:
    """A logged-in evaluator's client and the clip URLs of their question page,
    in the order the page has them (and the browser asks for them)."""
    respondent = make_respondent(questionnaire)
    client = Client()
    client.force_login(respondent.user)
    page = client.get(reverse("questionnaire_question", args=[questionnaire.code]))
    assert page.status_code == 200
    html = page.content.decode().split('<form id="ranks"', 1)[1]
    question = respondent.questions.select_related("video_set").get()
    urls = re.findall(r'<video src="([^"]+)"', html)
    assert urls == [question.video_set.urls[clip] for clip in question.order]
    return client, urls


def test_the_clips_response_headers_tell_nothing_of_the_level(db, walker_data):
    questionnaire = rendered_questionnaire(walker_data)
    video_set = questionnaire.video_sets.get()
    client, urls = evaluator_page(questionnaire)
    assert len(urls) == 3 and len(set(urls)) == 3
    for url in urls:  # a random token alone names each clip
        assert CLIP_URL.fullmatch(url), url

    responses = [client.get(url) for url in urls]
    for url, response in zip(urls, responses, strict=True):
        assert response.status_code == 200, url
        # No date: the three files were written one after another.
        assert "Last-Modified" not in response, response["Last-Modified"]
        # An opaque validator (a keyed hash), no time or size in it.
        assert re.fullmatch(r'"[0-9a-f]{32}"', response["ETag"])
        name = url.rsplit("/", 1)[1]
        assert response["Content-Disposition"] == f'inline; filename="{name}"'
        path = Path(settings.MEDIA_ROOT) / url.removeprefix(settings.MEDIA_URL)
        assert b"".join(response.streaming_content) == path.read_bytes()
    shared = [
        {k: v for k, v in r.headers.items() if k not in PER_FILE} for r in responses
    ]
    assert shared[0] == shared[1] == shared[2], shared
    assert len({r["ETag"] for r in responses}) == 3

    # Seeking still works, and If-Range with the ETag resumes a download; a
    # date cannot match a file that is served with none.
    url, etag = urls[0], responses[0]["ETag"]
    path = Path(settings.MEDIA_ROOT) / url.removeprefix(settings.MEDIA_URL)
    part = client.get(url, HTTP_RANGE="bytes=10-19", HTTP_IF_RANGE=etag)
    assert part.status_code == 206 and "Last-Modified" not in part
    assert b"".join(part.streaming_content) == path.read_bytes()[10:20]
    dated = client.get(
        url, HTTP_RANGE="bytes=10-19", HTTP_IF_RANGE=http_date(path.stat().st_mtime)
    )
    assert dated.status_code == 200
    assert client.get(url, HTTP_IF_NONE_MATCH=etag).status_code == 304
    # "./" in the path is the same file, served the same way.
    dotted = client.get(url.replace("/questionnaires/", "/./questionnaires/"))
    assert "Last-Modified" not in dotted
    # The before-video plays too (it is the same for every level).
    assert client.get(video_set.before_url).status_code == 200


class _Undo(Exception):
    pass


def test_the_order_on_the_page_is_not_derived_from_what_an_evaluator_knows(db):
    """The same evaluator entering the same questionnaire twice (the first
    entry undone, so the rows and ids are the same again) sees other orders:
    the order comes from no seed of ids and the code in their link."""
    questionnaire = make_questionnaire(
        make_study(n_pairs=1), sets_per_cell=3, sets_per_evaluator=12
    )
    entries = []
    for _ in range(2):
        with pytest.raises(_Undo), transaction.atomic():
            respondent = make_respondent(questionnaire, pid="same-person")
            questions = respondent.questions.order_by("position")
            entries.append(
                (respondent.pk, [(q.video_set_id, q.order) for q in questions])
            )
            raise _Undo
    (first_pk, first), (second_pk, second) = entries
    if first_pk != second_pk:
        pytest.skip("this database does not reuse the undone respondent's id")
    # The sets handed out are the same (balanced, from the seeded draw) ...
    assert [s for s, _ in first] == [s for s, _ in second]
    # ... but 12 questions' orders all alike again would be a 1 in 6**12 chance.
    assert [o for _, o in first] != [o for _, o in second]
    for _, order in first + second:
        assert sorted(order) == [0, 1, 2]
