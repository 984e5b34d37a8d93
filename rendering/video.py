"""H.264 mp4 encoding that streams frames into an ffmpeg subprocess.

Frames go to ffmpeg's stdin as they are rendered, so x264 encodes in its own
process while the next frames render. The file is written under a temporary name
next to the target and renamed when ffmpeg has finished cleanly, so a reader
never sees half a video (and two writers of one path each leave a whole one).
Output: yuv420p (plays in every browser), `+faststart` (moov atom first, so the
browser can start playing before the download ends).
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

import imageio_ffmpeg
import numpy as np

X264_PRESET = "veryfast"  # small, simple frames: slower presets gain little here
X264_CRF = 20  # visually lossless enough to judge motion; ~100 kB per clip


class Mp4Writer:
    """Writes (height, width, 3) uint8 RGB frames to an H.264 mp4.

    Use as a context manager: on a clean exit the file appears at `path`; on an
    exception ffmpeg is stopped and nothing is left behind.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        width: int,
        height: int,
        fps: int = 30,
    ) -> None:
        if width % 2 or height % 2:
            raise ValueError(
                f"H.264 yuv420p needs an even width and height, got {width}x{height}"
            )
        self.path = Path(path)
        self.width, self.height, self.fps = width, height, fps
        self.frames_written = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.stem}.", suffix=".tmp.mp4", dir=self.path.parent
        )
        os.close(fd)
        self._tmp_path = Path(tmp)
        self._stderr = tempfile.TemporaryFile()
        # fmt: off
        command = [
            imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error",
            "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
            "-r", str(fps), "-i", "-", "-an",
            "-c:v", "libx264", "-preset", X264_PRESET, "-crf", str(X264_CRF),
            "-pix_fmt", "yuv420p", "-movflags", "+faststart",
            "-f", "mp4", str(self._tmp_path),
        ]
        # fmt: on
        try:
            self._process = subprocess.Popen(
                command, stdin=subprocess.PIPE, stderr=self._stderr
            )
        except BaseException:
            self._tmp_path.unlink(missing_ok=True)
            self._stderr.close()
            raise

    def write(self, frame: np.ndarray) -> None:
        if frame.shape != (self.height, self.width, 3) or frame.dtype != np.uint8:
            raise ValueError(
                f"frames must be uint8 {(self.height, self.width, 3)}, got "
                f"{frame.dtype} {frame.shape}"
            )
        assert self._process.stdin is not None
        try:
            self._process.stdin.write(np.ascontiguousarray(frame).data)
        except BrokenPipeError:
            self._process.wait()
            errors = self._ffmpeg_errors()
            raise RuntimeError(f"ffmpeg stopped early: {errors}") from None
        self.frames_written += 1

    def close(self) -> Path:
        """Waits for ffmpeg and moves the finished file into place."""
        try:
            assert self._process.stdin is not None
            self._process.stdin.close()
            returncode = self._process.wait()
            if returncode != 0:
                raise RuntimeError(
                    f"ffmpeg exited with {returncode}: {self._ffmpeg_errors()}"
                )
            if self.frames_written == 0:
                raise RuntimeError("no frames were written")
            # mkstemp's 0600 would hide the video from the web server.
            os.chmod(self._tmp_path, 0o644)
            os.replace(self._tmp_path, self.path)
        except BaseException:
            self.abort()
            raise
        self._stderr.close()
        return self.path

    def abort(self) -> None:
        """Stops ffmpeg and removes the temporary file."""
        if self._process.poll() is None:
            self._process.kill()
            self._process.wait()
        if self._process.stdin is not None and not self._process.stdin.closed:
            try:
                self._process.stdin.close()
            except BrokenPipeError:
                pass
        self._tmp_path.unlink(missing_ok=True)
        self._stderr.close()

    def _ffmpeg_errors(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace").strip() or "(no output)"

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_mp4(
    frames: Iterable[np.ndarray], path: str | os.PathLike[str], *, fps: int = 30
) -> Path:
    """Encodes frames (an array (T, H, W, 3) or any iterable of (H, W, 3))."""
    iterator = iter(frames)
    try:
        first = next(iterator)
    except StopIteration:
        raise ValueError("write_mp4 needs at least one frame") from None
    height, width = first.shape[:2]
    with Mp4Writer(path, width=width, height=height, fps=fps) as writer:
        writer.write(first)
        for frame in iterator:
            writer.write(frame)
    return Path(path)


_FREE_BOX_HEADER = 8  # a 32-bit size and the type "free"


def pad_mp4(path: str | os.PathLike[str], size: int) -> Path:
    """Make an mp4 ``size`` bytes long with a top-level ``free`` box at its end.

    Players skip free boxes (ISO/IEC 14496-12, 8.1.2), so the video plays as
    before; videos padded to one size cannot be told apart by their length.
    The padding is at least 8 bytes (a box header). The file is rewritten under
    a temporary name and renamed, like a new video.
    """
    path = Path(path)
    data = path.read_bytes()
    offset = 0
    while offset < len(data):  # the boxes must end where the file ends
        box = int.from_bytes(data[offset : offset + 4], "big")
        if box == 1:  # a 64-bit size follows the type
            box = int.from_bytes(data[offset + 8 : offset + 16], "big")
        if box < _FREE_BOX_HEADER or offset + box > len(data):
            raise ValueError(
                f"{path} has a box of size {box} at byte {offset} (0 means 'to "
                "the end of the file'); it cannot be padded"
            )
        offset += box
    padding = size - len(data)
    if not _FREE_BOX_HEADER <= padding < 2**32:
        raise ValueError(
            f"{path} is {len(data)} bytes; padding it to {size} bytes needs 8 "
            "bytes or more (a box header) and under 4 GiB"
        )
    free = padding.to_bytes(4, "big") + b"free" + bytes(padding - _FREE_BOX_HEADER)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=".tmp.mp4", dir=path.parent
    )
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.write(free)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
