"""Frames as pictures: float frames to uint8 (one rounding rule for the whole package), and sample
rollouts saved as video: mp4 (H.264 through PyAV, in this process) where PyAV has that encoder,
else GIF.

Used by ``sample_fn`` callbacks (``run_dir/samples/step_XXXXXXX/``), the tokenizer's decoded
frames and the evaluation figures.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import torch

from sampo.core.io import open_file_mode
from sampo.core.video_writer import Encoding, VideoWriter, encoder_available


def quantize(x: np.ndarray | torch.Tensor) -> np.ndarray:
    """Floats in [0, 1] (clipped) -> uint8 in the same layout: ``floor(255 x + 1/2)``, the nearest
    level with halves rounded up. The one float-to-uint8 rule of sampo."""
    if isinstance(x, torch.Tensor):
        x = x.detach().float().cpu().numpy()
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.floor(x * 255.0 + 0.5).astype(np.uint8)


def to_uint8(frames: np.ndarray | torch.Tensor) -> np.ndarray:
    """Frames ``(..., 3, H, W)`` float in [0, 1] (numpy or torch, e.g. decoded by the tokenizer)
    -> ``(..., H, W, 3)`` uint8, as an episode store holds them (rounding of :func:`quantize`)."""
    return np.moveaxis(quantize(frames), -3, -1)


def mp4_available() -> bool:
    """True where PyAV can encode H.264 (the sample videos' codec)."""
    return encoder_available(Encoding().vcodec)


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim == 3:
        frames = frames[..., None].repeat(3, axis=-1)
    if frames.ndim != 4 or frames.shape[-1] not in (1, 3):
        raise ValueError(
            f"save_video: frames must be (T, H, W, 3) or (T, H, W), got {frames.shape}"
        )
    if frames.dtype != np.uint8:
        if not np.isfinite(frames).all():
            raise ValueError("save_video: frames contain NaN or inf")
        frames = quantize(frames)  # floats in [0, 1]
    if frames.shape[-1] == 1:
        frames = frames.repeat(3, axis=-1)
    return frames


def save_video(frames: np.ndarray, path: str | Path, fps: float = 10.0) -> Path:
    """Write ``frames`` (T, H, W, 3) uint8 (or floats in [0, 1]) to ``path`` atomically.

    The suffix of ``path`` is replaced: ``.mp4`` where PyAV encodes H.264 (:func:`mp4_available`),
    ``.gif`` otherwise. Returns the path written.
    """
    frames = _check_frames(frames)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"save_video: fps must be a positive number, got {fps}")
    path = Path(path).with_suffix(".mp4" if mp4_available() else ".gif")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        if path.suffix == ".mp4":
            # yuv420p needs even sides: odd ones are padded by one edge pixel
            h, w = frames.shape[1:3]
            frames = np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            writer = VideoWriter(Path(tmp), fps, h + h % 2, w + w % 2)
            try:
                writer.add(frames)
            finally:
                writer.close()
        else:
            iio.imwrite(tmp, frames, extension=".gif", duration=1000.0 / fps, loop=0)  # ms
        open_file_mode(tmp)  # mkstemp's 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
