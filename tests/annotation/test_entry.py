"""Entering a study or questionnaire: identity from the browser session, codes
nobody guesses, rate limits, invitations that a GET does not use up, and the
operations rows in the Django admin."""

from __future__ import annotations

import math
from datetime import timedelta

import pytest
from django.contrib.auth.models import User
from django.test import Client, override_settings
from django.urls import reverse
from django.utils import timezone

from annotation import services
from annotation.models import (
    CODE_ALPHABET,
    EntryRefusal,
    Invitation,
    Participation,
    Questionnaire,
    Study,
    public_code,
)
from tests.annotation.factories import make_admin, make_study, make_world

PLATFORM = {"PROLIFIC_PID": "5f0a1b2c", "STUDY_ID": "st-1", "SESSION_ID": "se-1"}


def _enter_by_code(client: Client, study: Study, **params) -> object:
    start = client.get("/join/", {"code": study.code, **params})
    assert start.status_code == 200, start.content.decode()[:300]
    return client.post("/join/", {"code": study.code, **params})


# --- identity ----------------------------------------------------------------


@pytest.mark.django_db
def test_the_same_platform_id_from_another_browser_does_not_get_the_work():
    study = make_study()
    first = Client()
    assert _enter_by_code(first, study, **PLATFORM).status_code == 302
    participation = Participation.objects.get()
    users = User.objects.count()

    second = Client(HTTP_USER_AGENT="SecondBrowser/1.0")
    refused = _enter_by_code(second, study, **PLATFORM)
    assert refused.status_code == 409
    html = refused.content.decode()
    assert "already taking part" in html and "resume link" in html
    # Nothing of the first worker's reaches the second browser.
    assert participation.resume_token not in html
    assert User.objects.count() == users and Participation.objects.count() == 1
    assert "_auth_user_id" not in second.session
    annotate = second.get(reverse("annotate", args=[study.code]))
    assert annotate.status_code == 302 and annotate["Location"].startswith(
        reverse("login")
    )
    refusal = EntryRefusal.objects.get()
    assert (refusal.study, refusal.prolific_pid, refusal.entered_via) == (
        study,
        PLATFORM["PROLIFIC_PID"],
        "code",
    )
    assert refusal.user_agent == "SecondBrowser/1.0"

    # The first browser carries on, also through the same link again.
    again = first.get("/join/", {"code": study.code, **PLATFORM})
    assert again.status_code == 302
    assert first.get(reverse("consent", args=[study.code])).status_code == 200

    # The admin sees the attempt on the quality page.
    owner = make_admin("owner-q", owns=[study])
    admin = Client()
    admin.force_login(owner)
    quality = admin.get(reverse("study_quality", args=[study.pk])).content.decode()
    assert 'id="entry-refusals"' in quality
    assert f'data-pid="{PLATFORM["PROLIFIC_PID"]}"' in quality


@pytest.mark.django_db
def test_the_resume_link_moves_the_work_to_another_browser():
    study = make_study()
    first = Client()
    _enter_by_code(first, study, **PLATFORM)
    participation = Participation.objects.get()
    assert first.get(reverse("consent", args=[study.code])).status_code == 200

    second = Client()
    moved = second.get(reverse("resume", args=[participation.resume_token]))
    assert moved.status_code == 302
    assert second.get(reverse("consent", args=[study.code])).status_code == 200
    # One browser at a time: the first one's session has ended.
    gone = first.get(reverse("consent", args=[study.code]))
    assert gone.status_code == 302 and gone["Location"].startswith(reverse("login"))
    assert Participation.objects.count() == 1


@pytest.mark.django_db
def test_another_person_at_the_same_browser_gets_an_account_of_their_own():
    study = make_study()
    browser = Client()
    _enter_by_code(browser, study, PROLIFIC_PID="firstperson")
    first = Participation.objects.get()
    _enter_by_code(browser, study, PROLIFIC_PID="secondperson")
    second = Participation.objects.exclude(pk=first.pk).get()
    assert second.user != first.user and second.prolific_pid == "secondperson"
    first.refresh_from_db()
    assert first.prolific_pid == "firstperson"


@pytest.mark.django_db
def test_platform_parameters_survive_entry_through_the_code_form():
    study = make_study()
    client = Client()
    form = client.get("/join/", PLATFORM).content.decode()
    for name, value in PLATFORM.items():
        assert f'name="{name}" value="{value}"' in form
    # The worker types the code into that form: the hidden fields go with it.
    typed = client.post("/join/", {"code": study.code.lower(), **PLATFORM})
    assert typed.status_code == 302
    p = Participation.objects.get()
    assert (p.prolific_pid, p.platform_study_id, p.platform_session_id) == (
        "5f0a1b2c",
        "st-1",
        "se-1",
    )


@pytest.mark.django_db
def test_the_same_platform_id_is_refused_for_evaluators_too():
    from tests.annotation.questionnaire_factories import make_questionnaire

    study = make_study(n_pairs=1)
    questionnaire = make_questionnaire(study, sets_per_cell=1, sets_per_evaluator=1)
    url = reverse("questionnaire_join", args=[questionnaire.code])
    first = Client()
    assert first.post(url, {"PROLIFIC_PID": "eval42"}).status_code == 302
    respondent = questionnaire.respondents.get()

    second = Client()
    refused = second.post(url, {"PROLIFIC_PID": "eval42"})
    assert (
        refused.status_code == 409 and "already taking part" in refused.content.decode()
    )
    assert questionnaire.respondents.count() == 1
    assert EntryRefusal.objects.get().questionnaire == questionnaire

    moved = second.get(reverse("questionnaire_resume", args=[respondent.resume_token]))
    assert moved.status_code == 302
    consent = reverse("questionnaire_consent", args=[questionnaire.code])
    assert second.get(consent).status_code == 200
    assert first.get(consent)["Location"].startswith(reverse("login"))

    owner = make_admin("owner-e", owns=[study])
    admin = Client()
    admin.force_login(owner)
    detail = admin.get(reverse("questionnaire_detail", args=[questionnaire.pk]))
    assert 'data-pid="eval42"' in detail.content.decode()


# --- codes and throttling ----------------------------------------------------


@pytest.mark.django_db
def test_study_and_questionnaire_codes_carry_at_least_40_random_bits():
    from tests.annotation.questionnaire_factories import make_questionnaire

    study = make_study(n_pairs=1)
    codes = [study.code, make_questionnaire(study).code]
    codes += [public_code() for _ in range(200)]
    for code in codes:
        assert set(code) <= set(CODE_ALPHABET)
        assert len(code) * math.log2(len(CODE_ALPHABET)) >= 40
    assert len(set(codes)) == len(codes)
    assert Questionnaire._meta.get_field("code").max_length >= len(codes[1])


@pytest.mark.django_db
def test_a_wrong_code_or_a_start_page_makes_no_user_row():
    study = make_study()
    invitation = services.invitation_create(study=study)
    users = User.objects.count()
    assert Client().get("/join/", {"code": "WRONGCODE1"}).status_code == 404
    assert Client().post("/join/", {"code": "WRONGCODE1"}).status_code == 404
    assert Client().get("/join/", {"code": study.code}).status_code == 200
    assert Client().get(f"/join/{invitation.token}/").status_code == 200
    assert User.objects.count() == users


@pytest.mark.django_db
@override_settings(ALIGNDIFF_JOIN_RATE="3/m")
def test_join_attempts_are_rate_limited_per_client():
    client = Client(REMOTE_ADDR="10.9.8.7")
    for _ in range(3):
        assert client.get("/join/", {"code": "GUESS00001"}).status_code == 404
    limited = client.get("/join/", {"code": "GUESS00002"})
    assert limited.status_code == 429
    assert "Too many attempts" in limited.content.decode()
    assert limited["Retry-After"] == "60"
    # The same count covers the other entries and the resume links.
    assert client.get(reverse("resume", args=["x" * 32])).status_code == 429
    assert client.get(reverse("questionnaire_join", args=["ABC"])).status_code == 429
    # Another client is not held up.
    assert Client(REMOTE_ADDR="10.9.8.8").get("/join/").status_code == 200


@pytest.mark.django_db
@override_settings(ALIGNDIFF_LOGIN_RATE="2/m")
def test_login_attempts_are_rate_limited_per_client():
    make_admin("boss")
    client = Client(REMOTE_ADDR="10.1.1.1")
    for _ in range(2):
        wrong = client.post(reverse("login"), {"username": "boss", "password": "no"})
        assert wrong.status_code == 200  # the form again, with its error
    limited = client.post(
        reverse("login"), {"username": "boss", "password": "pw-12345678"}
    )
    assert limited.status_code == 429 and "_auth_user_id" not in client.session
    # The Django admin's login form counts too.
    assert client.post("/django-admin/login/", {"username": "boss"}).status_code == 429


# --- invitations -------------------------------------------------------------


@pytest.mark.django_db
def test_an_invitation_link_is_used_on_start_not_on_open():
    study = make_study()
    invitation = services.invitation_create(study=study, max_uses=1)
    url = reverse("join_invitation", args=[invitation.token])
    users = User.objects.count()
    for _ in range(3):  # a link preview, a scanner, the worker
        page = Client().get(url, PLATFORM)
        assert page.status_code == 200 and 'id="enter-study"' in page.content.decode()
    invitation.refresh_from_db()
    assert invitation.uses == 0 and User.objects.count() == users

    worker = Client()
    assert worker.post(url, PLATFORM).status_code == 302
    invitation.refresh_from_db()
    assert invitation.uses == 1
    assert Participation.objects.get().entered_via == "invitation"
    # Coming back through the link continues without using another slot.
    assert worker.get(url).status_code == 302
    assert worker.post(url, PLATFORM).status_code == 302
    invitation.refresh_from_db()
    assert invitation.uses == 1
    used_up = Client().post(url, {"PROLIFIC_PID": "someone-else"})
    assert used_up.status_code == 404 and "used up" in used_up.content.decode()


@pytest.mark.django_db
def test_invitations_expire_and_can_be_revoked_from_the_study_page():
    study = make_study()
    owner = make_admin("inviter", owns=[study])
    admin = Client()
    admin.force_login(owner)
    made = admin.post(
        reverse("study_invitation_create", args=[study.pk]),
        {"max_uses": "10", "days": "3"},
    )
    assert made.status_code == 302
    invitation = Invitation.objects.get()
    left = invitation.expires_at - timezone.now()
    assert timedelta(days=2, hours=23) < left <= timedelta(days=3)
    page = admin.get(study.get_absolute_url()).content.decode()
    assert f'data-invitation="{invitation.pk}"' in page and "revoke-invitation" in page

    url = reverse("join_invitation", args=[invitation.token])
    revoked = admin.post(
        reverse("study_invitation_revoke", args=[study.pk, invitation.pk])
    )
    assert revoked.status_code == 302
    invitation.refresh_from_db()
    assert invitation.revoked_at is not None
    for response in (Client().get(url), Client().post(url)):
        assert response.status_code == 404
        assert "withdrawn" in response.content.decode()
    assert not Participation.objects.exists()

    expired = services.invitation_create(study=study)
    Invitation.objects.filter(pk=expired.pk).update(
        expires_at=timezone.now() - timedelta(seconds=1)
    )
    url = reverse("join_invitation", args=[expired.token])
    response = Client().post(url)
    assert response.status_code == 404 and "expired" in response.content.decode()
    assert not Participation.objects.exists()
    with pytest.raises(services.ServiceError, match="days"):
        services.invitation_create(study=study, days=0)


# --- the Django admin --------------------------------------------------------


OPERATIONS = (
    "participation",
    "invitation",
    "job",
    "modelartifact",
    "questionnaire",
    "respondent",
    "entryrefusal",
)


@pytest.mark.django_db
def test_the_operations_rows_are_in_the_django_admin_read_only_where_it_matters():
    from tests.annotation.questionnaire_factories import questionnaire_world

    world = make_world()
    questionnaire_world(world)
    root = world["users"]["superuser"]
    client = Client()
    client.force_login(root)
    for model in OPERATIONS:
        listing = client.get(f"/django-admin/annotation/{model}/")
        assert listing.status_code == 200, model

    participation = world["participation"]
    change = f"/django-admin/annotation/participation/{participation.pk}/change/"
    form = client.get(change).content.decode()
    assert 'name="excluded"' in form and 'name="prolific_pid"' not in form
    assert participation.resume_token not in form
    # A changed platform ID in the POST is ignored; the exclusion is stored.
    client.post(
        change,
        {"excluded": "on", "excluded_reason": "spam", "prolific_pid": "forged"},
    )
    participation.refresh_from_db()
    assert participation.excluded and participation.prolific_pid != "forged"

    job = world["job"]
    job_page = client.get(f"/django-admin/annotation/job/{job.pk}/change/")
    assert (
        job_page.status_code == 200 and 'name="status"' not in job_page.content.decode()
    )
    assert client.get("/django-admin/annotation/job/add/").status_code == 403
    invitation = world["invitation"]
    page = client.get(f"/django-admin/annotation/invitation/{invitation.pk}/change/")
    html = page.content.decode()
    assert 'name="revoked_at_0"' in html and 'name="token"' not in html
