"""A new worker labels three pairs with the keyboard only, reloading midway."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from django.conf import settings

from annotation import services
from annotation.models import Assignment, Label, Participation
from tests.annotation.factories import make_study
from tests.browser.conftest import ARTIFACTS

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="session")
def real_pair_video(tiny_shards, tmp_path_factory) -> Path:
    """One pair video rendered by the real pipeline from generated behaviour."""
    from learning.data.datasets import load_dataset
    from rendering.pipeline import render_pair_video

    data = load_dataset(tiny_shards / "episode_00000.h5", env="walker")
    out = tmp_path_factory.mktemp("video") / "pair.mp4"
    left = (data.qpos[0:100], data.qvel[0:100])
    right = (data.qpos[150:250], data.qvel[150:250])
    return Path(render_pair_video("walker", left, right, out))


@pytest.fixture
def study_with_videos(transactional_db, real_pair_video):
    study = make_study(n_pairs=3, labels_per_worker=3)
    for pair in study.pairs.all():
        for video in (pair.video, pair.video_swapped):
            target = Path(settings.MEDIA_ROOT) / video.file
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(real_pair_video, target)
    return study


def _wait_playing(page):
    page.wait_for_function(
        """() => { const v = document.getElementById('pair-video');
                   return v && v.readyState >= 3 && !v.paused && v.currentTime > 0.1; }""",
        timeout=30_000,
    )


def _assignment_id(page) -> int:
    return int(page.get_attribute("#annotate", "data-assignment"))


def test_worker_labels_by_keyboard_resumes_after_reload_and_gets_code(
    live_server, page, screenshot, study_with_videos
):
    study = study_with_videos
    invitation = services.invitation_create(study=study)
    page.goto(
        f"{live_server.url}/join/{invitation.token}/"
        "?PROLIFIC_PID=pid42&STUDY_ID=st7&SESSION_ID=se9"
    )
    # The link's start page (opening it uses nothing); Enter starts.
    page.wait_for_selector("#enter-study:focus")
    screenshot("start")
    page.keyboard.press("Enter")
    # Consent, keyboard only: the checkbox has focus.
    page.wait_for_selector("#agree:focus")
    screenshot("consent")
    page.keyboard.press("Space")
    page.keyboard.press("Tab")
    page.keyboard.press("Enter")
    page.wait_for_selector("#start:focus")
    screenshot("instructions")
    page.keyboard.press("Enter")

    # Pair 1: speed Left, torso height Right, Enter.
    page.wait_for_selector("#pair-video")
    _wait_playing(page)
    first = _assignment_id(page)
    page.keyboard.press("?")
    assert page.is_visible("#help")
    screenshot("help")
    page.keyboard.press("Escape")
    assert not page.is_visible("#help")
    page.evaluate("document.getElementById('pair-video').currentTime = 2.0")
    page.keyboard.press("r")
    assert page.evaluate("document.getElementById('pair-video').currentTime") < 1.0
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("ArrowRight")
    screenshot("pair-1")
    first_video = page.evaluate("document.getElementById('pair-video').src")
    page.evaluate("window.stayedOnPage = true")
    page.keyboard.press("Enter")
    page.wait_for_function(
        f"document.getElementById('annotate') && "
        f"document.getElementById('annotate').dataset.assignment != '{first}'"
    )
    assert page.text_content("#progress-n") == "2"
    # The next pair came with the submit's answer and was swapped in place:
    # no page load, another video, every row unanswered again.
    assert page.evaluate("window.stayedOnPage === true")
    assert page.evaluate("document.getElementById('pair-video').src") != first_video
    assert page.locator("#labels input:checked").count() == 0

    # Pair 2: one answer, then a reload: the same pair comes back.
    second = _assignment_id(page)
    page.keyboard.press("ArrowDown")
    page.reload()
    page.wait_for_selector("#pair-video")
    assert _assignment_id(page) == second
    assert page.text_content("#progress-n") == "2"
    # Enter with an attribute unanswered is refused with a reason.
    page.keyboard.press("ArrowDown")
    page.keyboard.press("Enter")
    assert "Torso height" in page.text_content("#submit-error")
    page.keyboard.press("ArrowDown")
    page.keyboard.press("Enter")
    page.wait_for_function(
        f"document.getElementById('annotate') && "
        f"document.getElementById('annotate').dataset.assignment != '{second}'"
    )

    # Pair 3, then the completion code.
    _wait_playing(page)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("Enter")
    page.wait_for_selector("#completion-code")
    screenshot("done")

    worker = Participation.objects.get(study=study)
    assert (
        worker.prolific_pid,
        worker.platform_study_id,
        worker.platform_session_id,
    ) == ("pid42", "st7", "se9")
    assert page.text_content("#completion-code") == worker.completion_code
    submitted = Assignment.objects.filter(participation=worker, status="submitted")
    assert submitted.count() == 3
    assert Label.objects.filter(assignment__participation=worker).count() == 6
    choices = {
        a.pk: dict(a.labels.values_list("attribute", "choice")) for a in submitted
    }
    assert choices[first] == {"speed": "left", "torso_height": "right"}
    assert choices[second] == {"speed": "equal", "torso_height": "equal"}
    assert all(a.time_on_task_ms and a.time_on_task_ms > 0 for a in submitted)


def test_a_second_browser_with_the_same_platform_id_is_refused_until_it_resumes(
    live_server, browser, study_with_videos
):
    """Two browser contexts (two people, or one person on two devices): the
    platform ID in the link does not carry the work over; the resume link does."""
    study = study_with_videos
    invitation = services.invitation_create(study=study)
    link = f"{live_server.url}/join/{invitation.token}/?PROLIFIC_PID=pid77"
    first = browser.new_context().new_page()
    second = browser.new_context().new_page()
    try:
        first.goto(link)
        first.click("#enter-study")
        first.check("#agree")
        first.click("#consent-continue")
        first.click("#start")
        first.wait_for_selector("#pair-video")
        assignment = _assignment_id(first)
        first.click("#save-stop")
        resume_url = first.input_value("input.copy")

        second.goto(link)
        second.click("#enter-study")
        message = second.text_content("#taken-message")
        assert "pid77" in message and "already taking part" in message
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        second.screenshot(path=str(ARTIFACTS / "second-browser-refused.png"))
        second.goto(f"{live_server.url}/s/{study.code}/annotate/")
        assert "/accounts/login/" in second.url
        assert Participation.objects.filter(study=study).count() == 1
        refusal = study.entry_refusals.get()
        assert (refusal.prolific_pid, refusal.entered_via) == ("pid77", "invitation")

        # The resume link moves the work: the same pair, now in the second
        # browser; the first one is logged out.
        second.goto(resume_url)
        second.wait_for_selector("#pair-video")
        assert _assignment_id(second) == assignment
        first.goto(f"{live_server.url}/s/{study.code}/annotate/")
        assert "/accounts/login/" in first.url
    finally:
        first.context.close()
        second.context.close()
