"""An admin trains an attribute model from a study's labels in the browser."""

from __future__ import annotations

import pytest
from django.conf import settings
from django.db import connection

from annotation import services
from annotation.models import Job, Role
from tests.browser.test_admin_flow import _label_everything
from tests.servers import start_worker, stop_worker

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_admin_trains_an_attribute_model_and_sees_accuracy_and_curves(
    live_server, page, screenshot, tiny_dataset, tmp_path
):
    boss = services.user_create_with_role(
        username="boss", password="boss-pass-123", role=Role.ADMIN
    )
    study = services.study_create(
        name="Walker labels",
        dataset=tiny_dataset,
        n_pairs=30,
        labels_per_worker=30,
        gold_rate=0,
        owner=boss,  # an admin manages the studies they own
    )
    _label_everything(study, workers=1)
    # A real worker on the embedded filesystem broker, as `make demo` runs it.
    worker = start_worker(
        broker_url="filesystem://",
        var_dir=str(settings.VAR_DIR),
        sqlite_path=str(connection.settings_dict["NAME"]),
        log=tmp_path / "worker.log",
        name="train",
    )
    try:
        page.goto(f"{live_server.url}/accounts/login/?next=/studies/{study.pk}/")
        page.fill("input[name=username]", "boss")
        page.fill("input[name=password]", "boss-pass-123")
        page.click("button[type=submit]")
        page.wait_for_selector("#train-asm")
        page.select_option("#training select[name=source]", "study")
        page.fill("#training input[name=steps]", "30")
        page.click("#train-asm")
        page.wait_for_selector("#job-progress")
        page.wait_for_function(
            "document.getElementById('job-status').textContent === 'done'",
            timeout=240_000,
        )
        page.wait_for_selector("#job-curves:not([hidden])")
        assert page.evaluate("document.getElementById('job-curves').naturalWidth") > 100
        screenshot("job")
    finally:
        stop_worker(worker)
        print((tmp_path / "worker.log").read_text()[-3000:])
    job = Job.objects.get()
    assert job.status == Job.Status.DONE, job.error
    assert job.metrics["source"] == "study" and job.metrics["train_labels"] == 24
    assert "speed" in page.inner_text("#job-metrics")
    assert page.inner_text("#job-artifact") == "asm walker v1"
