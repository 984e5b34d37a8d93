"""Sessions read with one plain query behave as Django's database sessions."""

from __future__ import annotations

from datetime import timedelta

import pytest
from django.contrib.auth.models import User
from django.contrib.sessions.models import Session
from django.db import connection
from django.test import Client
from django.test.utils import CaptureQueriesContext
from django.utils import timezone

from config.sessions import SessionStore


@pytest.mark.django_db
def test_a_stored_session_loads_and_an_expired_or_unknown_one_does_not():
    store = SessionStore()
    store["answer"] = 42
    store.save()
    with CaptureQueriesContext(connection) as queries:
        assert SessionStore(store.session_key)["answer"] == 42
    assert len(queries) == 1

    Session.objects.filter(pk=store.session_key).update(
        expire_date=timezone.now() - timedelta(seconds=1)
    )
    expired = SessionStore(store.session_key)
    assert "answer" not in expired and expired.session_key is None
    assert "answer" not in SessionStore("no-such-session-key-12345")


@pytest.mark.django_db
def test_logging_in_and_out_goes_through_it():
    user = User.objects.create_user("sess", password="sess-pass-12345")
    client = Client()
    assert client.login(username="sess", password="sess-pass-12345")
    assert client.get("/").wsgi_request.user == user
    client.logout()
    assert not client.get("/").wsgi_request.user.is_authenticated
