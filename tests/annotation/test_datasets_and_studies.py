import shutil

import pytest
from django.conf import settings
from django.core.management import call_command
from django.core.management.base import CommandError

from annotation import services
from annotation.models import BehaviourDataset, Pair, Study, Video


def test_merge_only_takes_the_contiguous_prefix(tiny_dataset, tmp_path):
    from learning.data.datasets import load_dataset

    data = load_dataset(tiny_dataset.file_path, env="walker")
    assert tiny_dataset.episodes_merged == tiny_dataset.episodes_total == 2
    assert data.n_steps == tiny_dataset.steps_merged == 600
    assert sorted(set(data.episode_ids.tolist())) == [0, 1]

    # With shard 0 missing nothing can be merged: step indices must not move.
    row = services.dataset_create_generated(
        name="gappy", env="walker", steps=600, episode_steps=300
    )
    row.shard_dir.mkdir(parents=True)
    shutil.copy(tiny_dataset.shard_dir / "episode_00001.h5", row.shard_dir)
    assert services.dataset_merge(dataset=row, force=True) is False
    row.refresh_from_db()
    assert row.episodes_merged == 0 and row.status == BehaviourDataset.Status.GENERATING


def test_study_create_samples_distinct_pairs_and_queues_videos(
    tiny_dataset, django_capture_on_commit_callbacks
):
    with django_capture_on_commit_callbacks() as callbacks:
        study = services.study_create(
            name="s", dataset=tiny_dataset, n_pairs=6, initial_pairs=4, gold_rate=0
        )
    pairs = list(study.pairs.all())
    assert len(pairs) == 4
    assert len({(p.first_start, p.second_start) for p in pairs}) == 4
    for pair in pairs:
        assert pair.first_start != pair.second_start
        assert pair.video is not None and pair.video.status == Video.Status.QUEUED
        assert pair.video_swapped.segments == pair.video.segments[::-1]
        assert set(pair.synthetic["labels"]) >= {"speed", "torso_height"}
        assert set(pair.synthetic["labels"].values()) <= {"left", "equal", "right"}
        # segments lie inside one episode each
        for start in (pair.first_start, pair.second_start):
            assert start % 300 + study.segment_length <= 300
    # one render task per new video (both side orders), queued after commit
    assert len(callbacks) == 8

    added = services.study_extend_pairs(study=study, upto=100)
    assert added == 2 and study.pairs.count() == 6  # capped at n_pairs


def test_same_content_gives_one_video_row(tiny_dataset):
    study = services.study_create(
        name="a", dataset=tiny_dataset, n_pairs=3, gold_rate=0
    )
    other = services.study_create(
        name="b", dataset=tiny_dataset, n_pairs=3, gold_rate=0
    )
    # Same seed, same dataset: the same segments, so the same cached videos.
    assert [p.video_id for p in study.pairs.all()] == [
        p.video_id for p in other.pairs.all()
    ]
    assert Video.objects.count() == 6


def test_video_render_writes_a_playable_file_once(tiny_dataset):
    import imageio_ffmpeg

    study = services.study_create(
        name="r", dataset=tiny_dataset, n_pairs=1, gold_rate=0
    )
    video = study.pairs.get().video
    video = services.video_render(video=video)
    assert video.status == Video.Status.READY
    file = settings.MEDIA_ROOT / video.file
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(file))
    assert frames == study.segment_length
    assert seconds == pytest.approx(study.segment_length / 30, abs=0.1)
    mtime = file.stat().st_mtime_ns
    services.video_render(video=Video.objects.get(pk=video.pk))
    assert file.stat().st_mtime_ns == mtime


def test_render_task_runs_directly(tiny_dataset):
    from annotation.tasks import render_video

    study = services.study_create(
        name="t", dataset=tiny_dataset, n_pairs=1, gold_rate=0
    )
    pair = Pair.objects.get(study=study)
    assert render_video.apply(args=[pair.video_id]).get()
    pair.video.refresh_from_db()
    assert pair.video.status == Video.Status.READY


def test_study_create_refuses_an_empty_dataset(db):
    row = services.dataset_create_generated(
        name="empty", env="walker", steps=500, episode_steps=500
    )
    with pytest.raises(services.ServiceError, match="no steps merged"):
        services.study_create(name="x", dataset=row, n_pairs=3)


@pytest.mark.parametrize("noise", [-0.1, 1.5])
def test_a_generated_dataset_refuses_action_noise_out_of_range(db, noise):
    with pytest.raises(
        services.ServiceError, match=r"action_noise must lie in \[0, 1\]"
    ):
        services.dataset_create_generated(
            name="pushed", env="walker", steps=500, action_noise=noise
        )
    assert not BehaviourDataset.objects.filter(name="pushed").exists()


def test_dataset_coverage_command_fails_on_a_narrow_dataset(tiny_dataset, capsys):
    with pytest.raises(CommandError, match="coverage target missed"):
        call_command("dataset_coverage", str(tiny_dataset.file_path))
    assert "speed" in capsys.readouterr().out.lower()


def test_dataset_coverage_command_names_a_bad_file(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not an hdf5 file")
    with pytest.raises(CommandError, match="bad.h5"):
        call_command("dataset_coverage", str(bad))


def test_study_create_refuses_more_pairs_than_the_dataset_holds(tiny_dataset):
    # 2 episodes x 5 segment starts (stride 50, length 100 in 300 steps):
    # 10 starts, 45 unordered pairs, 8 of them overlapping (50 steps apart).
    with pytest.raises(services.ServiceError, match="room for 37 distinct pairs"):
        services.study_create(name="big", dataset=tiny_dataset, n_pairs=38, gold_rate=0)
    assert not Study.objects.filter(name="big").exists()
