"""`manage.py demo` (what `make demo` runs) serves a study whose video plays."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import TINY_EPISODE, TINY_STEPS
from tests.servers import free_port

pytestmark = [pytest.mark.browser, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]


def _demo_command(port: int, *extra: str) -> list[str]:
    return [
        sys.executable,
        "manage.py",
        "demo",
        "--port",
        str(port),
        "--steps",
        str(TINY_STEPS),
        "--episode-steps",
        str(TINY_EPISODE),
        "--first-episodes",
        "2",
        "--pairs",
        "3",
        "--first-pairs",
        "2",
        *extra,
    ]


@pytest.fixture
def demo_var(tmp_path, tiny_shards):
    """A var directory seeded with the tiny plan's shards (same plan, same seed)."""
    var = tmp_path / "var"
    shutil.copytree(tiny_shards, var / "datasets" / "walker-demo.h5.parts")
    return var


def _env(var: Path) -> dict:
    return {
        **os.environ,
        "DJANGO_SETTINGS_MODULE": "config.settings.base",
        "ALIGNDIFF_VAR_DIR": str(var),
        "MUJOCO_GL": "egl",
        "PYTHONUNBUFFERED": "1",
    }


def test_demo_serves_a_study_with_a_playing_pair_video(demo_var, page, screenshot):
    port = free_port()
    log = demo_var.parent / "demo.log"
    proc = subprocess.Popen(
        _demo_command(port),
        cwd=ROOT,
        env=_env(demo_var),
        stdout=open(log, "wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 240
        while b"AlignDiff Studio demo:" not in log.read_bytes():
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.5)
        out = log.read_text()
        assert f"{base}/" in out and "admin / aligndiff-admin" in out

        for _ in range(100):  # the server process may still be binding
            try:
                page.goto(f"{base}/accounts/login/")
                break
            except Exception:
                time.sleep(0.2)
        page.fill("input[name=username]", "admin")
        page.fill("input[name=password]", "aligndiff-admin")
        page.click("button[type=submit]")
        page.wait_for_url(f"{base}/")
        page.click("text=Walker demo study")
        page.wait_for_selector("video")
        page.wait_for_function(
            """() => {
                const v = document.querySelector('video');
                return v && v.readyState >= 3 && !v.paused && v.currentTime > 0.2
                    && isFinite(v.duration) && v.duration > 0;
            }""",
            timeout=30_000,
        )
        duration = page.evaluate("document.querySelector('video').duration")
        assert duration == pytest.approx(100 / 30, abs=0.15)
        assert page.locator("#dataset-progress").count() == 1
        screenshot("study")
    finally:
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does
        # ... and a SIGTERM while it stops, as `kill` or `timeout` of the
        # process group sends one more to each process.
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
    out = log.read_text()
    assert proc.returncode == 0, out[-3000:]
    assert "stopping ..." in out and "\nstopped" in out, out[-3000:]
    assert "Traceback" not in out, out[-3000:]
    # Each log message once, in the project's format (a second root handler,
    # which absl adds when it finds none, printed "INFO:annotation...:" too).
    assert "INFO:annotation" not in out and " INFO annotation." in out, out[-3000:]

    # A second run reuses what the first built: no shard or video is made again.
    stamps = {p: p.stat().st_mtime_ns for p in demo_var.rglob("*.h5")}
    videos = {p: p.stat().st_mtime_ns for p in (demo_var / "media").rglob("*.mp4")}
    assert len(videos) >= 2
    started = time.monotonic()
    again = subprocess.run(
        _demo_command(port, "--build-only"),
        cwd=ROOT,
        env=_env(demo_var),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 0, again.stderr
    assert "Generating" not in again.stdout
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert {p: p.stat().st_mtime_ns for p in videos} == videos
    assert time.monotonic() - started < 60
