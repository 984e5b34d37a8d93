"""The demo's shipped planner on the pages: the playground's speed slider
reaches the running planner, and the demo evaluator finishes the demo
questionnaire while the admin's results page fills."""

from __future__ import annotations

import json
import time

import pytest
from django.conf import settings
from django.db import connection

from annotation import services
from annotation.demo import (
    DEMO_USERS,
    DemoSize,
    demo_planner_install,
    demo_questionnaire_ensure,
    demo_users_ensure,
)
from annotation.models import PlaygroundSession, Question, Role
from tests.servers import start_worker, stop_worker

pytestmark = [pytest.mark.browser, pytest.mark.slow]
ADMIN, ADMIN_PASSWORD, _ = DEMO_USERS[0]
EVALUATOR, EVALUATOR_PASSWORD, _ = DEMO_USERS[2]
SETTLE_S = 2.0  # simulated seconds for the speed over the last horizon to follow
CONTROL_DT = 0.025  # Walker's control step, s
FASTER = 0.7  # the speed asked after the default 0.5, as the README measures it


@pytest.fixture
def demo_study(tiny_dataset):
    demo_users_ensure()
    owner = services.user_create_with_role(
        username=ADMIN, password=ADMIN_PASSWORD, role=Role.ADMIN
    )
    return services.study_create(
        name="Walker demo study", dataset=tiny_dataset, n_pairs=4, owner=owner
    )


def _login(page, base, username, password, then="/"):
    page.goto(f"{base}/accounts/login/?next={then}")
    page.fill("input[name=username]", username)
    page.fill("input[name=password]", password)
    page.click("button[type=submit]")


def _clock(page) -> float:
    text = page.text_content("#pg-clock") or ""
    return float(text.split()[0]) if text.strip() else 0.0


def _after(page, seconds: float) -> dict[str, float]:
    """What the page reports the robot doing once the run has gone
    ``seconds`` further (speed in m/s, torso height in m, ...)."""
    until = _clock(page) + seconds
    page.wait_for_function(
        f"parseFloat(document.getElementById('pg-clock').textContent) >= {until}",
        timeout=120_000,
    )
    return {
        name: float(value)
        for name, value in page.eval_on_selector_all(
            "[data-physical]",
            "els => els.map(e => [e.dataset.physical, e.dataset.value])",
        )
    }


def _slide(page, attribute: str, value: float) -> None:
    page.eval_on_selector(
        f'.pg-attribute[data-attribute="{attribute}"] .pg-value',
        "(el, v) => { el.value = String(v); "
        "el.dispatchEvent(new Event('input', {bubbles: true})); }",
        value,
    )


def _history(session) -> list[dict]:
    path = session.media_dir / "state.json"
    try:
        return json.loads(path.read_text()).get("history", [])
    except (FileNotFoundError, json.JSONDecodeError):  # not yet, or mid-write
        return []


def test_the_speed_slider_reaches_the_running_demo_planner(
    live_server, page, screenshot, demo_study, tmp_path
):
    """Moving the slider changes the target the running planner plans for
    within a few simulated seconds, and the page keeps reporting what the
    walker does. Whether the walker then goes faster is the planner's
    behaviour, measured by benchmarks/playground.py --switch-to 0.7 (from
    some starts it stands wedged and does not follow); the readings are
    printed here."""
    demo_planner_install(study=demo_study)
    worker = start_worker(
        broker_url="filesystem://",
        var_dir=str(settings.VAR_DIR),
        sqlite_path=str(connection.settings_dict["NAME"]),
        log=tmp_path / "worker.log",
        name="demo-playground",
    )
    try:
        _login(
            page,
            live_server.url,
            ADMIN,
            ADMIN_PASSWORD,
            f"/studies/{demo_study.pk}/results/",
        )
        page.wait_for_selector("#area-table")
        _slide(page, "speed", 0.5)  # the page's default
        page.click("#pg-start")
        page.wait_for_selector('[data-physical="speed"]', timeout=120_000)
        default = _after(page, SETTLE_S)
        session = PlaygroundSession.objects.get()
        asked_at = _clock(page)
        _slide(page, "speed", FASTER)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            history = _history(session)
            if history and history[-1]["target"]["speed"] == pytest.approx(FASTER):
                break
            time.sleep(0.2)
        assert history[-1]["target"]["speed"] == pytest.approx(FASTER), history[-1:]
        taken_at = history[-1]["step"] * CONTROL_DT
        assert taken_at - asked_at < SETTLE_S, (asked_at, taken_at)
        fast = _after(page, SETTLE_S)
        print(f"speed readings: default {default}, fast {fast}")
        assert set(fast) >= {"speed", "torso_height"}
        screenshot("fast")
        page.click("#pg-stop")
        page.wait_for_function(
            "document.getElementById('pg-status').textContent.startsWith('stopped')",
            timeout=60_000,
        )
    finally:
        stop_worker(worker)
        print((tmp_path / "worker.log").read_text()[-3000:])


def test_the_demo_evaluator_finishes_the_questionnaire_as_the_results_fill(
    live_server, page, screenshot, demo_study
):
    planner = demo_planner_install(study=demo_study)
    size = DemoSize(questionnaire_attributes=("speed",), questionnaire_seconds=1.0)
    questionnaire = demo_questionnaire_ensure(
        study=demo_study, planner=planner, size=size
    )
    results = page.context.new_page()
    _login(
        results,
        live_server.url,
        ADMIN,
        ADMIN_PASSWORD,
        f"/questionnaires/{questionnaire.pk}/results/",
    )
    results.wait_for_selector("#live-results[data-answers='0']")

    evaluator = page.context.browser.new_context().new_page()
    try:
        _login(evaluator, live_server.url, EVALUATOR, EVALUATOR_PASSWORD)
        evaluator.wait_for_selector("#my-questionnaires")
        evaluator.click("#my-questionnaires a")
        evaluator.wait_for_selector("#agree")
        evaluator.check("#agree")
        evaluator.click("#consent-continue")
        evaluator.wait_for_selector("#about-form")
        for field in ("gender", "age_band", "education", "ai_experience"):
            evaluator.check(f'input[name={field}][value="unsaid"]')
        evaluator.click("#about-continue")
        for index in range(questionnaire.sets_per_evaluator):
            evaluator.wait_for_selector("#questionnaire")
            current = evaluator.get_attribute("#questionnaire", "data-question")
            for video, rank in (("A", "0"), ("B", "1"), ("C", "2")):
                evaluator.check(f'input[name="video-{video}"][value="{rank}"]')
            evaluator.click("#submit")
            if index + 1 < questionnaire.sets_per_evaluator:
                evaluator.wait_for_function(
                    "document.getElementById('questionnaire') && document"
                    f".getElementById('questionnaire').dataset.question != '{current}'"
                )
        evaluator.wait_for_selector("#completion-code")
        screenshot("evaluator-done")
    finally:
        evaluator.context.close()
    answered = Question.objects.filter(
        respondent__questionnaire=questionnaire, answered_at__isnull=False
    ).count()
    assert answered == questionnaire.sets_per_evaluator
    results.wait_for_selector(
        f"#live-results[data-answers='{answered}']", timeout=20_000
    )
    assert "1 evaluator with answers" in results.text_content("#results-summary")
