"""A new evaluator sorts two video sets (keyboard and mouse), is refused a
duplicate rank, finishes; the admin's results page shows what they stored."""

from __future__ import annotations

from pathlib import Path

import pytest

from annotation import services
from annotation.models import Question, Respondent, Role
from tests.annotation.factories import make_study
from tests.annotation.questionnaire_factories import (
    answer_next,
    make_questionnaire,
    make_respondent,
)
from tests.rendering.states import walker_segment

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="session")
def real_clip(tmp_path_factory) -> Path:
    """One small clip rendered by the real pipeline, padded as a video set's
    clips are (the browser must play it all the same)."""
    from rendering.pipeline import render_single_video
    from rendering.video import pad_mp4

    out = tmp_path_factory.mktemp("clip") / "clip.mp4"
    render_single_video("walker", walker_segment(40), out, width=160, height=120)
    return pad_mp4(out, out.stat().st_size + 4096)


@pytest.fixture
def questionnaire(transactional_db, real_clip):
    owner = services.user_create_with_role(
        username="qboss", password="qboss-pass-123", role=Role.ADMIN
    )
    study = make_study(n_pairs=1, owner=owner)
    questionnaire = make_questionnaire(
        study, sets_per_cell=1, sets_per_evaluator=2, video=real_clip, before=True
    )
    # Earlier evaluators, so both t-tests have two groups to compare.
    for gender, experience, right in [
        ("male", "none", (True, True)),
        ("male", "work", (True, False)),
        ("female", "studied", (False, False)),
        ("female", "none", (True, False)),
    ]:
        respondent = make_respondent(
            questionnaire, demographics={"gender": gender, "ai_experience": experience}
        )
        for correct in right:
            answer_next(respondent, (0, 1, 2) if correct else (2, 1, 0))
    return questionnaire


def _question_id(page) -> int:
    return int(page.get_attribute("#questionnaire", "data-question"))


def test_evaluator_sorts_two_sets_and_the_admin_sees_the_results(
    live_server, page, screenshot, questionnaire
):
    code = questionnaire.code
    page.goto(f"{live_server.url}/q/{code}/?PROLIFIC_PID=browser7")
    page.click("#enter-study")  # the link's start page

    # Consent, then the four questions about the evaluator.
    page.wait_for_selector("#agree:focus")
    page.keyboard.press("Space")
    page.click("#consent-continue")
    page.wait_for_selector("#about-form")
    page.check('input[name=gender][value="male"]')
    page.check('input[name=age_band][value="25-34"]')
    page.check('input[name=education][value="unsaid"]')
    page.click("#about-continue")
    # One question left unanswered: refused, with the reason.
    page.wait_for_selector("#about-error")
    page.check('input[name=gender][value="male"]')
    page.check('input[name=age_band][value="25-34"]')
    page.check('input[name=education][value="unsaid"]')
    page.check('input[name=ai_experience][value="studied"]')
    screenshot("about-you")
    page.click("#about-continue")

    # Question 1, by keyboard: a duplicate 1 is refused on the page.
    page.wait_for_selector("#questionnaire")
    assert page.text_content("#progress-n") == "1"
    assert page.is_visible("#before") and page.text_content("#current-strength") == (
        "0.42"
    )
    page.wait_for_function(
        "Array.from(document.querySelectorAll('.clip video'))"
        ".every(v => v.readyState >= 2)"
    )
    first = _question_id(page)
    page.keyboard.press("1")  # video A
    page.keyboard.press("1")  # video B: the same rank
    error = page.text_content("#answer-error")
    assert "1 is chosen for videos A and B" in error and page.is_visible(
        "#answer-error"
    )
    assert page.locator(".clip.clash").count() == 2
    page.keyboard.press("Enter")
    assert "Not sent" in page.text_content("#answer-error")
    screenshot("refused")
    assert Question.objects.get(pk=first).answered_at is None
    page.keyboard.press("0")  # video B again, now 0
    assert not page.is_visible("#answer-error")
    page.keyboard.press("2")  # video C
    page.keyboard.press("Enter")
    page.wait_for_function(
        f"document.getElementById('questionnaire') && "
        f"document.getElementById('questionnaire').dataset.question != '{first}'"
    )
    assert page.text_content("#progress-n") == "2"

    # Question 2, by mouse: None for video A.
    second = _question_id(page)
    page.check('input[name="video-A"][value="none"]')
    page.check('input[name="video-B"][value="2"]')
    page.check('input[name="video-C"][value="0"]')
    screenshot("question-2")
    page.click("#submit")
    page.wait_for_selector("#completion-code")
    screenshot("done")

    respondent = Respondent.objects.get(prolific_pid="browser7")
    assert page.text_content("#completion-code") == respondent.completion_code
    assert (respondent.gender, respondent.ai_experience) == ("male", "studied")
    one, two = Question.objects.get(pk=first), Question.objects.get(pk=second)
    assert one.answer == [1, 0, 2] and two.answer == [None, 2, 0]
    assert two.correct is False and None in two.ranks
    assert one.time_on_task_ms > 0 and two.server_time_ms >= 0

    # The same platform ID from a second browser does not get the evaluator's
    # questionnaire (or their code).
    other = page.context.browser.new_context().new_page()
    try:
        other.goto(f"{live_server.url}/q/{code}/?PROLIFIC_PID=browser7")
        other.click("#enter-study")
        assert "already taking part" in other.text_content("#taken-message")
        assert respondent.completion_code not in other.content()
        assert questionnaire.respondents.filter(prolific_pid="browser7").count() == 1
    finally:
        other.context.close()

    # The admin's results page: the accuracy table and the t-test rows.
    page.context.clear_cookies()
    page.goto(
        f"{live_server.url}/accounts/login/?next=/questionnaires/{questionnaire.pk}/results/"
    )
    page.fill("input[name=username]", "qboss")
    page.fill("input[name=password]", "qboss-pass-123")
    page.click("button[type=submit]")
    page.wait_for_selector("#accuracy-table")
    totals = page.eval_on_selector_all(
        "#accuracy-table tr.env-row td[data-total]",
        "cells => cells.map(c => Number(c.dataset.total))",
    )
    assert sum(totals) == 10  # 4 earlier evaluators x 2 + these 2
    for label in ("Male/Female", "No experience/Experienced"):
        row = page.locator(f'#t-test-table tr[data-split="{label}"]')
        assert row.count() == 1
        assert row.locator("td.p").text_content().strip() not in ("", "—")
    assert "Welch" in page.text_content("#t-test-method")
    screenshot("results")
