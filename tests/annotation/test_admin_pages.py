"""Admin pages through HTTP: new study, quality dashboard, exclusion, exports."""

from __future__ import annotations

import json

import pytest
from django.test import Client
from django.urls import reverse
from django.utils.html import escape

from annotation import services
from annotation.models import BehaviourDataset, Invitation, Participation, Role, Study
from learning.labels import feedback
from tests.annotation.factories import make_admin, make_study, make_worker
from tests.annotation.test_quality import (
    make_fixed_study,
    submit_preferences,
    write_behaviour_file,
)


def _admin_client(*owned: Study):
    user = make_admin("boss", owns=owned)
    client = Client()
    client.force_login(user)
    return client


def _annotator_client():
    user = services.user_create_with_role(
        username="annie", password="pw-12345678", role=Role.ANNOTATOR
    )
    client = Client()
    client.force_login(user)
    return client


def _pages(study_id: int):
    return [
        ("get", reverse("study_new")),
        ("get", reverse("study_quality", args=[study_id])),
        ("get", reverse("study_export", args=[study_id, "h5"])),
        ("post", reverse("study_exclude_below", args=[study_id])),
        ("post", reverse("study_invitation_create", args=[study_id])),
    ]


@pytest.mark.django_db
def test_admin_pages_refuse_annotators_and_send_anonymous_to_login():
    study = make_study(n_pairs=1)
    annotator, anonymous = _annotator_client(), Client()
    for method, url in _pages(study.pk):
        assert getattr(annotator, method)(url).status_code == 403, url
        response = getattr(anonymous, method)(url)
        assert response.status_code == 302 and "/accounts/login/" in response.url


@pytest.mark.django_db
def test_unknown_study_or_format_is_404():
    study = make_study(n_pairs=1)
    client = _admin_client(study)
    for _, url in _pages(987654)[1:]:
        method = "post" if "exclude" in url or "invitations" in url else "get"
        assert getattr(client, method)(url).status_code == 404, url
    assert client.get(f"/studies/{study.pk}/export.xlsx").status_code == 404
    other = make_study(n_pairs=1)
    stranger = make_worker(other)
    url = reverse("worker_exclusion", args=[study.pk, stranger.pk])
    assert client.post(url, {"excluded": "1"}).status_code == 404


@pytest.mark.django_db
def test_quality_dashboard_shows_the_paper_table_and_the_workers():
    study, workers = make_fixed_study()
    client = _admin_client(study)
    page = client.get(reverse("study_quality", args=[study.pk]))
    assert page.status_code == 200
    html = page.content.decode()
    for title in (
        "Agreement (gt)",
        "Masked agreement (gt)",
        "Agreement (inter)",
        "Masked agreement (inter)",
        "alpha",
    ):
        assert title in html
    assert '83.3% <small class="meta">(n=12)</small>' in html  # speed, gt
    assert "87.5%" in html and "(n=8)" in html  # speed, masked gt
    assert "–" in html  # torso height has no script here
    assert "<svg" in html and "agreement-chart" in html
    for worker in workers:
        assert worker.user.username in html
    assert 'name="csrfmiddlewaretoken"' in html


@pytest.mark.django_db
def test_exclude_below_form_and_per_worker_buttons():
    study = make_study(n_pairs=4, gold_pairs=2, labels_per_worker=2, gold_rate=1.0)
    good, bad = make_worker(study), make_worker(study)
    submit_preferences(good, {i: {"speed": 1, "torso_height": -1} for i in (4, 5)})
    submit_preferences(bad, {i: {"speed": -1, "torso_height": -1} for i in (4, 5)})
    client = _admin_client(study)
    url = reverse("study_exclude_below", args=[study.pk])

    refused = client.post(
        url, {"min_gold_accuracy_percent": "150", "min_gold_labels": "4"}
    )
    assert refused.status_code == 400
    assert b'data-field="min_gold_accuracy_percent"' in refused.content
    assert not Participation.objects.filter(excluded=True).exists()

    done = client.post(
        url, {"min_gold_accuracy_percent": "75", "min_gold_labels": "4"}, follow=True
    )
    assert done.status_code == 200 and b"Excluded 1 worker" in done.content
    assert list(Participation.objects.filter(excluded=True)) == [bad]

    include = reverse("worker_exclusion", args=[study.pk, bad.pk])
    assert client.post(include, {"excluded": "0"}).status_code == 302
    assert not Participation.objects.get(pk=bad.pk).excluded
    assert client.post(include, {"excluded": "maybe"}).status_code == 400
    exclude = reverse("worker_exclusion", args=[study.pk, good.pk])
    client.post(exclude, {"excluded": "1", "reason": "odd answers"})
    good.refresh_from_db()
    assert good.excluded and good.excluded_reason == "odd answers"


@pytest.mark.django_db
def test_posts_need_the_csrf_token():
    study = make_study(n_pairs=1)
    user = services.user_create_with_role(
        username="boss", password="pw-12345678", role=Role.ADMIN
    )
    client = Client(enforce_csrf_checks=True)
    client.force_login(user)
    url = reverse("study_exclude_below", args=[study.pk])
    response = client.post(
        url, {"min_gold_accuracy_percent": "50", "min_gold_labels": "1"}
    )
    assert response.status_code == 403


@pytest.mark.django_db
def test_export_downloads_with_and_without_excluded_workers(tmp_path):
    study, (w1, w2, w3) = make_fixed_study()
    write_behaviour_file(study.dataset, tmp_path / "walker.h5")
    services.worker_set_excluded(participation=w3, excluded=True)
    client = _admin_client(study)

    response = client.get(reverse("study_export", args=[study.pk, "h5"]))
    assert response.status_code == 200
    assert response["Content-Type"] == "application/x-hdf5"
    assert "attachment" in response["Content-Disposition"]
    path = tmp_path / "download.h5"
    path.write_bytes(b"".join(response.streaming_content))
    data = feedback.load_feedback_h5(path)
    assert len(data) == 8 and not data.excluded.any()

    response = client.get(
        reverse("study_export", args=[study.pk, "jsonl"]) + "?include_excluded=1"
    )
    lines = b"".join(response.streaming_content).decode().splitlines()
    assert len(lines) == 12
    assert sum(json.loads(line)["excluded"] for line in lines) == 4
    assert "with-excluded" in response["Content-Disposition"]

    response = client.get(reverse("study_export", args=[study.pk, "csv"]))
    text = b"".join(response.streaming_content).decode()
    assert response["Content-Type"].startswith("text/csv")
    assert len(text.strip().splitlines()) == 1 + 8

    # A dataset file gone missing: a clear refusal, not a crash.
    study.dataset.path = str(tmp_path / "gone.h5")
    study.dataset.save()
    response = client.get(reverse("study_export", args=[study.pk, "h5"]))
    assert response.status_code == 409 and b"gone.h5" in response.content


@pytest.mark.django_db
def test_invitation_button_makes_a_link():
    study = make_study(n_pairs=1)
    client = _admin_client(study)
    url = reverse("study_invitation_create", args=[study.pk])
    response = client.post(url, {"max_uses": "25", "back": "quality"}, follow=True)
    invitation = Invitation.objects.get(study=study)
    assert invitation.max_uses == 25
    assert f"/join/{invitation.token}/".encode() in response.content
    assert response.redirect_chain[-1][0] == reverse("study_quality", args=[study.pk])
    assert client.post(url, {"max_uses": "0"}).status_code == 400


# --- new study -------------------------------------------------------------


@pytest.fixture
def walker_dataset(db, tmp_path):
    row = BehaviourDataset.objects.create(
        name="hand-walker",
        env="walker",
        path="unused.h5",
        status=BehaviourDataset.Status.READY,
        episodes_total=2,
        episodes_merged=2,
    )
    write_behaviour_file(row, tmp_path / "walker.h5", steps=1200, episode=600)
    return row


def _form(dataset, **changes):
    data = {
        "name": "Walker speed",
        "dataset": str(dataset.pk),
        "segment_length": "100",
        "n_pairs": "6",
        "labels_per_worker": "120",
        "overlap_percent": "50",
        "gold_percent": "0",
        "assignment_expiry_minutes": "30",
        "completion_redirect_url": "https://app.prolific.com/submissions/complete?cc=X",
        "seed": "3",
        "pair_selection": "uniform",
        "use_speed": "on",
        "definition_speed": "How fast it goes right.",
        "use_torso_height": "on",
        "definition_torso_height": "How high the torso is.",
    }
    data.update(changes)
    return {k: v for k, v in data.items() if v is not None}


def test_new_study_form_lists_the_environments_attributes(walker_dataset):
    client = _admin_client()
    page = client.get(reverse("study_new"))
    assert page.status_code == 200
    html = page.content.decode()
    assert "hand-walker" in html
    for attribute in services.default_attributes("walker"):
        assert f'name="use_{attribute["name"]}"' in html
        assert escape(attribute["definition"][:30]) in html  # prefilled, editable
    assert 'value="120"' in html and 'value="100"' in html


def test_new_study_is_created_with_pairs_and_the_chosen_attributes(
    walker_dataset, django_capture_on_commit_callbacks
):
    client = _admin_client()
    with django_capture_on_commit_callbacks() as callbacks:
        response = client.post(reverse("study_new"), _form(walker_dataset))
    study = Study.objects.get()
    assert response.status_code == 302 and response.url == study.get_absolute_url()
    assert [a["name"] for a in study.attributes] == ["speed", "torso_height"]
    assert study.attributes[0]["definition"] == "How fast it goes right."
    assert study.attributes[0]["label"] == "Speed"
    assert (study.overlap, study.gold_rate, study.seed) == (0.5, 0.0, 3)
    assert study.completion_redirect_url.startswith("https://app.prolific.com/")
    assert study.created_by.username == "boss"
    assert study.pairs.count() == 6
    assert len(callbacks) >= 6  # the pair videos are queued for rendering


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"segment_length": "5"}, "segment_length"),
        ({"segment_length": "700"}, "segment_length"),  # > half the steps merged
        ({"n_pairs": "0"}, "n_pairs"),
        ({"overlap_percent": "120"}, "overlap_percent"),
        ({"gold_percent": "-1"}, "gold_percent"),
        ({"assignment_expiry_minutes": "0"}, "assignment_expiry_minutes"),
        ({"completion_redirect_url": "not a url"}, "completion_redirect_url"),
        ({"definition_speed": "  "}, "definition_speed"),
        ({"name": ""}, "name"),
    ],
)
def test_invalid_values_give_field_errors_and_create_nothing(
    walker_dataset, changes, field
):
    client = _admin_client()
    response = client.post(reverse("study_new"), _form(walker_dataset, **changes))
    assert response.status_code == 400
    assert f'data-field="{field}"'.encode() in response.content
    assert not Study.objects.exists()


def test_no_attribute_or_a_refused_dataset_creates_nothing(walker_dataset, tmp_path):
    client = _admin_client()
    response = client.post(
        reverse("study_new"),
        _form(walker_dataset, use_speed=None, use_torso_height=None),
    )
    assert response.status_code == 400 and b"Choose at least one attribute" in (
        response.content
    )
    # 500-step segments fit the 1200 merged steps but not the 400-step
    # episodes: the service refuses and its half-made study is rolled back.
    write_behaviour_file(walker_dataset, tmp_path / "short.h5", episode=400)
    response = client.post(
        reverse("study_new"), _form(walker_dataset, segment_length="500")
    )
    assert (
        response.status_code == 400 and b"room for 0 distinct pairs" in response.content
    )
    assert not Study.objects.exists()
