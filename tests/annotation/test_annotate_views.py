import json
import logging

import pytest
from django.test import Client
from django.urls import reverse

from annotation import services
from annotation.models import Assignment, Label, Participation
from tests.annotation.factories import labels_for, make_study, make_worker


def _join(client, study, **params):
    """Open the study's link (its start page), then start."""
    query = "&".join(f"{k}={v}" for k, v in params.items())
    start = client.get(f"/join/?code={study.code}&{query}")
    assert start.status_code == 200 and b'id="enter-study"' in start.content
    return client.post("/join/", {"code": study.code, **params})


@pytest.mark.django_db
def test_entry_by_code_stores_platform_ids_and_leads_through_consent(client):
    study = make_study()
    response = _join(
        client, study, PROLIFIC_PID="abc123", STUDY_ID="s1", SESSION_ID="x9"
    )
    assert response.status_code == 302
    p = Participation.objects.get()
    assert (p.prolific_pid, p.platform_study_id, p.platform_session_id) == (
        "abc123",
        "s1",
        "x9",
    )
    page = client.get(reverse("annotate", args=[study.code]))
    assert page.status_code == 302 and page.url.endswith("/consent/")
    refused = client.post(reverse("consent", args=[study.code]), {})
    assert refused.status_code == 400
    client.post(reverse("consent", args=[study.code]), {"agree": "yes"})
    page = client.get(reverse("annotate", args=[study.code]))
    assert page.url.endswith("/instructions/")
    client.post(reverse("instructions", args=[study.code]))
    page = client.get(reverse("annotate", args=[study.code]))
    assert page.status_code == 200
    assert b"pair-video" in page.content and b"Torso height" in page.content


@pytest.mark.django_db
def test_entry_by_invitation_link_and_unknown_codes(client):
    study = make_study()
    invitation = services.invitation_create(study=study, max_uses=1)
    assert client.get(f"/join/{invitation.token}/").status_code == 200  # start page
    assert client.post(f"/join/{invitation.token}/").status_code == 302
    assert Client().get(f"/join/{invitation.token}/").status_code == 404  # used up
    assert Client().get("/join/not-a-token/").status_code == 404
    response = Client().get("/join/?code=NOPE")
    assert response.status_code == 404 and b"No study has that code" in response.content


def _api_client(study):
    worker = make_worker(study)
    client = Client(enforce_csrf_checks=False)
    client.force_login(worker.user)
    return worker, client


def _post(client, study, body, **extra):
    return client.post(
        reverse("api_submit", args=[study.code]),
        data=body if isinstance(body, (bytes, str)) else json.dumps(body),
        content_type="application/json",
        **extra,
    )


@pytest.mark.django_db
def test_api_round_trip_and_idempotent_resend():
    study = make_study(labels_per_worker=2)
    worker, client = _api_client(study)
    nxt = client.get(reverse("api_next", args=[study.code])).json()
    body = {
        "assignment": nxt["assignment"]["id"],
        "labels": labels_for(study, "right"),
        "submit_token": "tok-12345678",
        "time_on_task_ms": 4000,
    }
    first = _post(client, study, body)
    assert first.status_code == 201 and first.json()["done"] == 1
    resent = _post(client, study, body)
    assert resent.status_code == 200 and resent.json()["created"] is False
    assert Label.objects.count() == 2
    # Each answer brings the next pair, as GET api/next now gives it: the
    # resend finds the same one the first answer opened.
    brought = first.json()["next"]
    assert brought["assignment"]["id"] != nxt["assignment"]["id"]
    assert brought == resent.json()["next"]
    assert brought == client.get(reverse("api_next", args=[study.code])).json()
    last = _post(
        client,
        study,
        {
            **body,
            "assignment": brought["assignment"]["id"],
            "submit_token": "tok-2-12345678",
        },
    )
    assert last.json()["finished"] is True and "next" not in last.json()


@pytest.mark.django_db
@pytest.mark.parametrize(
    "body, status, message",
    [
        (b"{not json", 400, "not valid JSON"),
        ([1, 2], 400, "must be a JSON object"),
        ({"assignment": "1"}, 400, "assignment must be an integer"),
        (
            {"assignment": 999999, "labels": {}, "submit_token": "tok-12345678"},
            403,
            "not one of yours",
        ),
    ],
)
def test_api_refuses_malformed_submits(body, status, message, caplog):
    study = make_study()
    worker, client = _api_client(study)
    with caplog.at_level(logging.WARNING, logger="annotation.requests"):
        response = _post(client, study, body)
    assert response.status_code == status
    assert message in response.json()["error"]
    assert not Label.objects.exists()
    assert any("rejected submit" in r.message for r in caplog.records)


@pytest.mark.django_db
def test_api_refuses_an_oversized_body_and_a_missing_csrf_token():
    study = make_study()
    worker, client = _api_client(study)
    a = services.assignment_next(participation=worker).assignment
    big = {
        "assignment": a.pk,
        "labels": labels_for(study),
        "submit_token": "x" * 20_000,
    }
    assert _post(client, study, big).status_code == 413
    strict = Client(enforce_csrf_checks=True)
    strict.force_login(worker.user)
    body = {
        "assignment": a.pk,
        "labels": labels_for(study),
        "submit_token": "tok-12345678",
    }
    response = _post(strict, study, body)
    assert response.status_code == 403 and "CSRF" in response.json()["error"]
    assert not Label.objects.exists()


@pytest.mark.django_db
def test_another_workers_assignment_and_another_study_are_refused():
    study, other_study = make_study(), make_study()
    owner = make_worker(study)
    theirs = services.assignment_next(participation=owner).assignment
    worker, client = _api_client(study)
    body = {
        "assignment": theirs.pk,
        "labels": labels_for(study),
        "submit_token": "tok-12345678",
    }
    assert _post(client, study, body).status_code == 403
    # not joined: no access to another study's pages or API
    assert client.get(reverse("api_next", args=[other_study.code])).status_code == 404
    assert client.get(reverse("annotate", args=[other_study.code])).status_code == 404
    assert Assignment.objects.get(pk=theirs.pk).status == Assignment.Status.ACTIVE
    assert not Label.objects.exists()


@pytest.mark.django_db
def test_done_page_shows_the_code_only_when_every_label_set_is_stored():
    study = make_study(labels_per_worker=1)
    worker, client = _api_client(study)
    assert client.get(reverse("done", args=[study.code])).status_code == 302
    a = services.assignment_next(participation=worker).assignment
    services.label_set_submit(
        participation=worker,
        assignment_id=a.pk,
        labels=labels_for(study),
        submit_token="tok-12345678",
        time_on_task_ms=5000,
    )
    page = client.get(reverse("done", args=[study.code]))
    worker.refresh_from_db()
    assert page.status_code == 200 and worker.completion_code.encode() in page.content


@pytest.mark.django_db
def test_annotators_cannot_reach_admin_pages():
    study = make_study()
    worker, client = _api_client(study)
    assert client.get(reverse("study_detail", args=[study.pk])).status_code == 403
    assert client.get(reverse("study_progress", args=[study.pk])).status_code == 403


@pytest.mark.django_db
def test_home_lists_only_the_workers_own_studies():
    study, other = make_study(), make_study()
    worker, client = _api_client(study)
    make_worker(other)  # someone else's participation
    page = client.get("/")
    assert page.status_code == 200
    html = page.content.decode()
    assert study.name in html and other.name not in html
    assert reverse("annotate", args=[study.code]) in html
