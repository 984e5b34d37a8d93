"""An admin looks at an evaluation's results and steers a trained planner live."""

from __future__ import annotations

import pytest
from django.conf import settings
from django.db import connection

from annotation import services
from annotation.models import Job, PlaygroundSession, Role
from tests.annotation.test_evaluation_job import TINY_SPEC
from tests.servers import start_worker, stop_worker

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_admin_sees_results_and_steers_the_robot_in_the_playground(
    live_server, page, screenshot, tiny_dataset, tmp_path
):
    owner = services.user_create_with_role(
        username="boss", password="boss-pass-123", role=Role.ADMIN
    )
    study = services.study_create(
        name="Walker planner", dataset=tiny_dataset, n_pairs=4, gold_rate=0, owner=owner
    )
    job = Job.objects.create(
        kind=Job.Kind.EVALUATE,
        study=study,
        config={"spec": TINY_SPEC, "model": None},
        created_by=owner,
    )
    job = services.job_run(job=job)
    assert job.status == Job.Status.DONE, job.error
    # The playground runs on a real worker, as under `make demo`.
    worker = start_worker(
        broker_url="filesystem://",
        var_dir=str(settings.VAR_DIR),
        sqlite_path=str(connection.settings_dict["NAME"]),
        log=tmp_path / "worker.log",
        name="playground",
    )
    try:
        page.goto(
            f"{live_server.url}/accounts/login/?next=/studies/{study.pk}/results/"
        )
        page.fill("input[name=username]", "boss")
        page.fill("input[name=password]", "boss-pass-123")
        page.click("button[type=submit]")
        page.wait_for_selector("#area-table")
        for name in ("AlignDiff", "GC", "SM", "TDL"):
            assert page.locator(f'tr[data-algorithm="{name}"]').count() == 1
        page.wait_for_function(
            "document.querySelector('img[data-plot=\"mae_curves.png\"]').naturalWidth > 100"
        )
        screenshot("results")

        page.click("#pg-start")
        page.wait_for_function(
            "document.getElementById('pg-frame').naturalWidth > 100", timeout=120_000
        )
        page.wait_for_function(
            "document.getElementById('pg-status').textContent.startsWith('running')"
        )
        first = page.get_attribute("#pg-frame", "src")
        page.wait_for_function(
            f"document.getElementById('pg-frame').getAttribute('src') !== {first!r}",
            timeout=60_000,
        )  # frames keep coming
        screenshot("running")

        page.fill("#pg-instruction", "Please go faster")
        page.click("#pg-instruct")
        page.wait_for_function(
            "document.getElementById('pg-answer').dataset.understood === 'yes'"
        )
        assert "increase speed" in page.inner_text("#pg-answer")
        assert (
            page.input_value('.pg-attribute[data-attribute="speed"] .pg-value')
            == "0.75"
        )
        session = PlaygroundSession.objects.get()
        assert session.target["speed"] == pytest.approx(0.75)

        page.fill("#pg-instruction", "What time is it?")
        page.click("#pg-instruct")
        page.wait_for_function(
            "document.getElementById('pg-answer').dataset.understood === 'no'"
        )
        assert "Not understood" in page.inner_text("#pg-answer")
        session.refresh_from_db()
        assert session.target["speed"] == pytest.approx(0.75)
        screenshot("instructed")

        page.click("#pg-stop")
        page.wait_for_function(
            "document.getElementById('pg-status').textContent.startsWith('stopped')",
            timeout=60_000,
        )
    finally:
        stop_worker(worker)
        print((tmp_path / "worker.log").read_text()[-3000:])
    session.refresh_from_db()
    assert session.status == PlaygroundSession.Status.STOPPED
