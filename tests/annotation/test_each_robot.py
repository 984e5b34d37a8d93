"""A study on each robot: generated data, a sampled pair and its video."""

from __future__ import annotations

import imageio_ffmpeg
import pytest
from django.conf import settings

from annotation import services
from annotation.models import Video

pytestmark = pytest.mark.slow
STEPS = 32  # two episodes of 32 steps: enough for one pair of 30-step segments


@pytest.mark.parametrize("env", ["walker", "hopper", "humanoid"])
def test_a_study_on_each_robot_renders_its_pair_video(db, env):
    dataset = services.dataset_create_generated(
        name=f"tiny-{env}", env=env, steps=2 * STEPS, episode_steps=STEPS
    )
    services.dataset_generate_shards_locally(
        dataset=dataset, indices=range(dataset.episodes_total), workers=1
    )
    services.dataset_merge(dataset=dataset, force=True)
    dataset.refresh_from_db()
    assert dataset.steps_merged == 2 * STEPS
    study = services.study_create(
        name=f"{env} study",
        dataset=dataset,
        n_pairs=1,
        segment_length=30,
        gold_rate=0,
    )
    assert study.env == env
    attributes = {a["name"] for a in study.attributes}
    assert "speed" in attributes
    video = services.video_render(video=study.pairs.get().video)
    assert video.status == Video.Status.READY, video.error
    frames, _ = imageio_ffmpeg.count_frames_and_secs(
        str(settings.MEDIA_ROOT / video.file)
    )
    assert frames == 30
