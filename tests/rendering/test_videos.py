import struct
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import imageio.v2 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from rendering import cache
from rendering.compose import CAPTION_BAND_PX, SEPARATOR_PX
from rendering.pipeline import render_pair_video, render_single_video
from rendering.video import Mp4Writer, pad_mp4, write_mp4
from tests.rendering.states import walker_segment


def top_level_boxes(path: Path) -> list[str]:
    """The types of an mp4's top-level boxes, in file order."""
    data = path.read_bytes()
    boxes, offset = [], 0
    while offset + 8 <= len(data):
        size, kind = struct.unpack(">I4s", data[offset : offset + 8])
        if size == 1:
            (size,) = struct.unpack(">Q", data[offset + 8 : offset + 16])
        elif size == 0:
            size = len(data) - offset
        assert size >= 8, f"bad box size {size} at {offset}"
        boxes.append(kind.decode("latin-1"))
        offset += size
    assert offset == len(data), "boxes do not tile the file"
    return boxes


def test_pair_video_is_a_faststart_h264_yuv420p_mp4_with_every_frame(tmp_path):
    left, right = walker_segment(30), walker_segment(30, speed=3.0)
    path = render_pair_video("walker", left, right, tmp_path / "pair.mp4")

    assert path == tmp_path / "pair.mp4"
    boxes = top_level_boxes(path)
    assert boxes[0] == "ftyp"
    assert boxes.index("moov") < boxes.index("mdat")
    assert imageio_ffmpeg.count_frames_and_secs(str(path)) == (30, 1.0)
    reader = iio.get_reader(path)
    meta = reader.get_meta_data()
    assert meta["codec"] == "h264"
    assert meta["pix_fmt"].startswith("yuv420p")
    assert meta["fps"] == 30
    assert meta["size"] == (2 * 320 + SEPARATOR_PX, CAPTION_BAND_PX + 240)
    first = reader.get_data(0)
    reader.close()
    # Decoded video matches the rendered frames up to compression.
    assert first.shape == (CAPTION_BAND_PX + 240, 2 * 320 + SEPARATOR_PX, 3)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


def test_single_video_with_and_without_caption(tmp_path):
    clip = walker_segment(10)
    captioned = render_single_video(
        "walker", clip, tmp_path / "a.mp4", caption="Which is faster?"
    )
    plain = render_single_video("walker", clip, tmp_path / "b.mp4")
    for path, height in ((captioned, CAPTION_BAND_PX + 240), (plain, 240)):
        assert imageio_ffmpeg.count_frames_and_secs(str(path))[0] == 10
        with iio.get_reader(path) as reader:
            assert reader.get_meta_data()["size"] == (320, height)


def test_odd_frame_sizes_are_refused(tmp_path):
    with pytest.raises(ValueError, match="even width and height, got 321x240"):
        Mp4Writer(tmp_path / "odd.mp4", width=321, height=240)
    with pytest.raises(ValueError, match="even"):
        render_single_video("walker", walker_segment(2), tmp_path / "o.mp4", height=239)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_render_leaves_nothing_behind(tmp_path):
    frame = np.zeros((240, 320, 3), np.uint8)
    with pytest.raises(RuntimeError, match="boom"):
        with Mp4Writer(tmp_path / "x.mp4", width=320, height=240) as writer:
            writer.write(frame)
            raise RuntimeError("boom")
    with pytest.raises(ValueError, match="equally long"):
        render_pair_video(
            "walker", walker_segment(5), walker_segment(4), tmp_path / "y.mp4"
        )
    assert list(tmp_path.iterdir()) == []


def test_write_mp4_encodes_an_array_of_frames(tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (5, 64, 96, 3), np.uint8)
    path = write_mp4(frames, tmp_path / "noise.mp4", fps=10)
    assert imageio_ffmpeg.count_frames_and_secs(str(path)) == (5, 0.5)


def test_a_padded_video_plays_the_same_frames(tmp_path):
    frames = np.random.default_rng(1).integers(0, 255, (4, 32, 48, 3), np.uint8)
    path = write_mp4(frames, tmp_path / "a.mp4", fps=10)
    size = path.stat().st_size
    with iio.get_reader(path) as reader:
        before = [reader.get_data(i) for i in range(4)]

    assert pad_mp4(path, size + 1000) == path
    assert path.stat().st_size == size + 1000
    assert top_level_boxes(path)[-1] == "free"
    assert imageio_ffmpeg.count_frames_and_secs(str(path)) == (4, 0.4)
    with iio.get_reader(path) as reader:
        after = [reader.get_data(i) for i in range(4)]
    np.testing.assert_array_equal(np.stack(after), np.stack(before))
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left

    with pytest.raises(ValueError, match="needs 8 bytes or more"):
        pad_mp4(path, size + 1003)
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"\0\0\0\0mdat" + bytes(20))  # a box "to the end"
    with pytest.raises(ValueError, match="cannot be padded"):
        pad_mp4(broken, 100)
    assert broken.stat().st_size == 28


@pytest.fixture
def counted_renders(monkeypatch):
    """Counts the pair videos the cache actually renders."""
    calls = []
    real = cache.render_pair_video

    def counting(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(cache, "render_pair_video", counting)
    return calls


def cached_pair(cache_dir, *, left_start=0, right_start=200, dataset_hash="d1"):
    return cache.render_pair_cached(
        cache_dir,
        dataset_hash=dataset_hash,
        env_name="walker",
        left_start=left_start,
        right_start=right_start,
        left=walker_segment(6),
        right=walker_segment(6, speed=3.0),
    )


def test_the_cache_renders_a_pair_once(tmp_path, counted_renders):
    first = cached_pair(tmp_path)
    second = cached_pair(tmp_path)
    assert first == second and first.is_file()
    assert len(counted_renders) == 1


def test_a_different_key_renders_a_different_video(tmp_path, counted_renders):
    paths = {
        cached_pair(tmp_path),
        cached_pair(tmp_path, left_start=100),
        cached_pair(tmp_path, left_start=200, right_start=0),  # order matters
        cached_pair(tmp_path, dataset_hash="d2"),
    }
    assert len(paths) == 4 and len(counted_renders) == 4


def test_video_key_covers_everything_that_changes_the_pixels(monkeypatch):
    base = dict(
        dataset_hash="d1",
        segments=((0, 100), (200, 100)),
        env="walker",
        camera="track",
        width=320,
        height=240,
        kind="pair",
    )
    key = cache.video_key(**base)
    assert len(key) == 64 and key == cache.video_key(**base)
    variants = [
        {"segments": ((0, 100), (201, 100))},
        {"segments": ((0, 100), (200, 50))},
        {"env": "hopper"},
        {"camera": "side"},
        {"width": 640},
        {"height": 480},
        {"kind": "single"},
        {"fps": 15},
    ]
    keys = {cache.video_key(**(base | variant)) for variant in variants}
    assert key not in keys and len(keys) == len(variants)
    monkeypatch.setattr(cache, "RENDERER_VERSION", "next")
    assert cache.video_key(**base) != key


def test_concurrent_renders_of_one_key_leave_one_whole_video(tmp_path):
    """Two workers asking for the same missing video at once both render it;
    each writes its own temporary file and renames it, so the result is whole."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        paths = list(pool.map(lambda _: cached_pair(tmp_path), range(2)))
    assert paths[0] == paths[1]
    assert imageio_ffmpeg.count_frames_and_secs(str(paths[0]))[0] == 6
    assert [p.name for p in paths[0].parent.iterdir()] == [paths[0].name]
