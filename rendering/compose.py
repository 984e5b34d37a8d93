"""Frame layouts for annotation videos: two clips side by side, or one clip, each
under a caption band.

    +---------- caption band: "Left" | "Right" ----------+
    |   left clip (W x H)   |sep|   right clip (W x H)   |
    +----------------------------------------------------+

The caption band and separator are drawn once; composing a frame only copies the
clip pixels into a reused canvas.
"""

from __future__ import annotations

import cv2
import numpy as np

CAPTION_BAND_PX = 28
SEPARATOR_PX = 4
_BAND_RGB = (245, 245, 245)
_TEXT_RGB = (20, 20, 20)
_SEPARATOR_RGB = (40, 40, 40)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_FONT_SCALE = 0.65
_FONT_THICKNESS = 2


def _put_centred_text(canvas: np.ndarray, text: str, x0: int, x1: int) -> None:
    """Writes `text` centred between columns x0 and x1 of the caption band,
    shrinking it if it would not fit."""
    scale = _FONT_SCALE
    (text_w, text_h), _ = cv2.getTextSize(text, _FONT, scale, _FONT_THICKNESS)
    if text_w > x1 - x0 - 8:
        scale *= (x1 - x0 - 8) / text_w
        (text_w, text_h), _ = cv2.getTextSize(text, _FONT, scale, _FONT_THICKNESS)
    x = x0 + (x1 - x0 - text_w) // 2
    y = (CAPTION_BAND_PX + text_h) // 2
    cv2.putText(
        canvas, text, (x, y), _FONT, scale, _TEXT_RGB, _FONT_THICKNESS, cv2.LINE_AA
    )


class PairComposer:
    """Composes (left, right) clip frames of size width x height into one frame
    of `frame_shape`; `compose` returns the same canvas array every time."""

    def __init__(
        self,
        width: int,
        height: int,
        *,
        captions: tuple[str, str] = ("Left", "Right"),
    ) -> None:
        self.width, self.height = width, height
        self.frame_shape = (CAPTION_BAND_PX + height, 2 * width + SEPARATOR_PX, 3)
        canvas = np.empty(self.frame_shape, np.uint8)
        canvas[:CAPTION_BAND_PX] = _BAND_RGB
        canvas[:, width : width + SEPARATOR_PX] = _SEPARATOR_RGB
        _put_centred_text(canvas, captions[0], 0, width)
        _put_centred_text(canvas, captions[1], width + SEPARATOR_PX, 2 * width)
        self._canvas = canvas
        self._left = canvas[CAPTION_BAND_PX:, :width]
        self._right = canvas[CAPTION_BAND_PX:, width + SEPARATOR_PX :]

    def compose(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        expected = (self.height, self.width, 3)
        if left.shape != expected or right.shape != expected:
            raise ValueError(
                f"pair frames must both be {expected}, got {left.shape} and "
                f"{right.shape}"
            )
        self._left[...] = left
        self._right[...] = right
        return self._canvas


class SingleComposer:
    """One clip under an optional caption band (no band when caption is None)."""

    def __init__(self, width: int, height: int, *, caption: str | None = None):
        self.width, self.height = width, height
        band = CAPTION_BAND_PX if caption is not None else 0
        self.frame_shape = (band + height, width, 3)
        canvas = np.empty(self.frame_shape, np.uint8)
        if caption is not None:
            canvas[:band] = _BAND_RGB
            _put_centred_text(canvas, caption, 0, width)
        self._canvas = canvas
        self._clip = canvas[band:]

    def compose(self, frame: np.ndarray) -> np.ndarray:
        expected = (self.height, self.width, 3)
        if frame.shape != expected:
            raise ValueError(f"clip frames must be {expected}, got {frame.shape}")
        self._clip[...] = frame
        return self._canvas


def compose_pair(
    left: np.ndarray,
    right: np.ndarray,
    *,
    captions: tuple[str, str] = ("Left", "Right"),
) -> np.ndarray:
    """Two clips (T, H, W, 3) -> side-by-side frames (T, band + H, 2W + sep, 3)."""
    if left.shape != right.shape or left.ndim != 4:
        raise ValueError(
            f"clips must both be (T, H, W, 3) of one shape, got {left.shape} and "
            f"{right.shape}"
        )
    composer = PairComposer(left.shape[2], left.shape[1], captions=captions)
    return np.stack(
        [composer.compose(a, b).copy() for a, b in zip(left, right, strict=True)]
    )
