"""An admin creates a study in the browser and reads its agreement dashboard."""

from __future__ import annotations

import uuid

import pytest

from annotation import services
from annotation.models import Pair, Role, Study, Video
from tests.annotation.factories import labels_for, make_worker

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _label_everything(study: Study, workers: int) -> None:
    """Workers label every pair (rendering skipped: the rows are marked ready)."""
    Video.objects.filter(pairs__study=study).update(status=Video.Status.READY)
    Video.objects.filter(pairs_swapped__study=study).update(status=Video.Status.READY)
    for n in range(workers):
        worker = make_worker(study, f"annotator-{n}")
        while (
            a := services.assignment_next(participation=worker).assignment
        ) is not None:
            truth = a.pair.synthetic.get("labels", {})
            labels = labels_for(study, "equal")
            for name, value in truth.items():
                if name in labels and value != "equal":
                    # "left" in the script means the first segment is stronger
                    first_left = not a.swapped
                    labels[name] = (
                        value
                        if first_left
                        else {"left": "right", "right": "left"}[value]
                    )
            services.label_set_submit(
                participation=worker,
                assignment_id=a.pk,
                labels=labels,
                submit_token=uuid.uuid4().hex,
                time_on_task_ms=5000,
            )


def test_admin_creates_a_study_and_sees_the_agreement_dashboard(
    live_server, page, screenshot, tiny_dataset
):
    services.user_create_with_role(
        username="boss", password="boss-pass-123", role=Role.ADMIN
    )
    page.goto(f"{live_server.url}/accounts/login/")
    page.fill("input[name=username]", "boss")
    page.fill("input[name=password]", "boss-pass-123")
    page.click("button[type=submit]")
    page.click("#new-study")
    page.wait_for_selector("form.study-form")
    page.fill("input[name=name]", "Walker speed study")
    page.fill("input[name=n_pairs]", "0")  # refused with a reason
    page.click("form.study-form button[type=submit]")
    assert page.locator(".error").count() >= 1
    assert not Study.objects.exists()
    screenshot("new-study-refused")
    page.fill("input[name=n_pairs]", "6")
    page.fill("input[name=labels_per_worker]", "6")
    page.fill("input[name=overlap_percent]", "100")
    page.fill("input[name=gold_percent]", "0")
    screenshot("new-study")
    page.click("form.study-form button[type=submit]")
    page.wait_for_selector("#progress")
    study = Study.objects.get(name="Walker speed study")
    assert Pair.objects.filter(study=study).count() == 6
    assert study.created_by.username == "boss"

    _label_everything(study, workers=3)
    page.click("text=Label quality")
    page.wait_for_selector("#agreement-table")
    screenshot("quality")
    table = page.inner_text("#agreement-table")
    assert "Agreement (gt)" in table and "Masked agreement (inter)" in table
    # Workers who copy the script agree with it and with each other fully.
    assert "100" in table
    assert page.locator("#worker-table tbody tr").count() == 3
