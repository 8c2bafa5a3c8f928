"""Frames with text drawn on them (Pillow): panels side by side, each enlarged and captioned, for
the rollout videos and the play session's recordings."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

BAR = 18  # caption bar height, pixels
_FONTS: dict[int, ImageFont.ImageFont] = {}


def font(size: int = 12):
    if size not in _FONTS:
        try:
            _FONTS[size] = ImageFont.load_default(size=size)
        except TypeError:  # Pillow < 10.1: the bitmap font, one size
            _FONTS[size] = ImageFont.load_default()
    return _FONTS[size]


def enlarge(frame: np.ndarray, scale: int) -> np.ndarray:
    """Nearest-neighbour upscaling of ``(H, W, 3)`` uint8 by an integer factor."""
    return np.repeat(np.repeat(np.asarray(frame), scale, axis=0), scale, axis=1)


def panel(frame: np.ndarray, caption: str, scale: int = 4, note: str = "") -> np.ndarray:
    """``frame`` enlarged ``scale`` times under a dark bar with ``caption`` (left) and ``note``
    (right)."""
    big = enlarge(frame, scale)
    h, w = big.shape[:2]
    img = Image.new("RGB", (w, h + BAR), (24, 24, 28))
    img.paste(Image.fromarray(big), (0, BAR))
    draw = ImageDraw.Draw(img)
    f = font()
    draw.text((4, 3), caption, fill=(235, 235, 235), font=f)
    if note:
        width = draw.textlength(note, font=f)
        draw.text((w - width - 4, 3), note, fill=(255, 214, 102), font=f)
    return np.asarray(img)


def _join(images: list[np.ndarray], gap: int, axis: int) -> np.ndarray:
    """``images`` ``(H, W, 3)`` concatenated along ``axis``, ``gap`` dark pixels between two."""
    shape = list(images[0].shape)
    shape[axis] = gap
    sep = np.full(shape, 24, np.uint8)
    out = []
    for i, im in enumerate(images):
        out += [im] if i == 0 else [sep, im]
    return np.concatenate(out, axis=axis)


def side_by_side(panels: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """Panels of one height in a row, separated by ``gap`` dark pixels."""
    return _join(panels, gap, axis=1)


def stack(rows: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """Rows of one width above each other."""
    return _join(rows, gap, axis=0)
