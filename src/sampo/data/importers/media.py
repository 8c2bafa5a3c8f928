"""Decoding and resizing of the frames an importer reads: JPEG/PNG with Pillow, video with PyAV.

``--resize N`` centre-crops each frame to a square (the largest one, centred) and then resizes it
to N x N with Pillow's antialiased bicubic filter (a box pre-reduction first when shrinking by
more than 3x, ``reducing_gap=3``); frames already N x N are kept untouched. Before that, frames
much larger than needed are shrunk where it is cheapest: a JPEG is decoded at 1/2, 1/4 or 1/8
scale (Pillow's draft mode), a video frame is scaled by FFmpeg's area filter while it is
converted to RGB; both keep the short side >= N.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError


def center_crop_square(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    s = min(h, w)
    top, left = (h - s) // 2, (w - s) // 2
    return frame[top : top + s, left : left + s]


def resize_frame(frame: np.ndarray, size: int | None) -> np.ndarray:
    """Centre-crop to a square and resize to ``size`` x ``size`` (None: unchanged)."""
    if size is None:
        return frame
    if frame.shape[0] == frame.shape[1] == size:
        return frame
    sq = center_crop_square(frame)
    if sq.shape[0] == size:
        return np.ascontiguousarray(sq)
    img = Image.fromarray(np.ascontiguousarray(sq))
    return np.asarray(img.resize((size, size), Image.Resampling.BICUBIC, reducing_gap=3.0))


def resize_frames(frames: list[np.ndarray] | np.ndarray, size: int | None) -> np.ndarray:
    return np.stack([resize_frame(f, size) for f in frames]).astype(np.uint8, copy=False)


def decode_image(data: bytes, where: str, min_side: int | None = None) -> np.ndarray:
    """JPEG/PNG bytes -> (H, W, 3) uint8 RGB; the error names ``where`` (file and field).

    ``min_side``: the frame is only needed with its short side at least this long (the
    ``--resize`` size), so a JPEG may be decoded at 1/2, 1/4 or 1/8 scale in the DCT domain
    (Pillow's draft mode, which keeps the short side >= ``min_side``), several times faster
    than a full decode; the antialiased resize then takes it to the final size."""
    try:
        with Image.open(io.BytesIO(data)) as img:
            if min_side and img.format == "JPEG":
                w, h = img.size
                k = min_side / min(w, h)
                if k < 1:
                    img.draft("RGB", (int(np.ceil(w * k)), int(np.ceil(h * k))))
            img.load()
            return np.asarray(img.convert("RGB"))
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ValueError(f"{where}: not a decodable image ({exc})") from None


def read_image_file(path: Path, min_side: int | None = None) -> np.ndarray:
    try:
        return decode_image(path.read_bytes(), str(path), min_side)
    except OSError as exc:
        raise ValueError(f"{path}: unreadable ({exc})") from None


def iter_video(
    source: str | Path | bytes, where: str, start: float = 0.0, min_side: int | None = None
) -> Iterator[tuple[float, np.ndarray]]:
    """(time in seconds, (H, W, 3) uint8 RGB) of every frame of the first video stream, from
    ``start`` on (seeking to the keyframe before it). Errors name ``where``.

    ``min_side``: frames are only needed with their short side this long (the ``--resize``
    size), so larger ones are scaled down, aspect kept, by FFmpeg's area filter in the same pass
    as the conversion to RGB (much cheaper than converting at full size)."""
    import av

    src = io.BytesIO(source) if isinstance(source, bytes) else str(source)
    try:
        container = av.open(src)
    except (av.error.FFmpegError, OSError) as exc:
        raise ValueError(f"{where}: not a readable video ({exc})") from None
    try:
        if not container.streams.video:
            raise ValueError(f"{where}: no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        tb = float(stream.time_base)
        if start > 0:
            container.seek(int(start / tb), stream=stream, backward=True, any_frame=False)
        try:
            for frame in container.decode(stream):
                t = float(frame.pts * tb) if frame.pts is not None else float(frame.time or 0.0)
                w, h = frame.width, frame.height
                if min_side and min(w, h) > min_side:
                    k = min_side / min(w, h)
                    w, h = max(min_side, round(w * k)), max(min_side, round(h * k))
                    frame = frame.reformat(width=w, height=h, format="rgb24", interpolation="AREA")
                yield t, frame.to_ndarray(format="rgb24")
        except av.error.FFmpegError as exc:
            raise ValueError(f"{where}: corrupt or truncated video ({exc})") from None
    finally:
        container.close()


def decode_video(
    source: str | Path | bytes, where: str, min_side: int | None = None
) -> list[np.ndarray]:
    return [f for _, f in iter_video(source, where, min_side=min_side)]


def frames_at(
    source: str | Path,
    times: np.ndarray,
    where: str,
    tolerance: float,
    size: int | None = None,
) -> np.ndarray:
    """The frames shown at ``times`` (seconds, increasing): for each, the decoded frame whose
    timestamp lies within ``tolerance`` of it (less than half a frame interval, so at most one
    does); resized as :func:`resize_frame`. A missing frame raises, naming the timestamp."""
    times = np.asarray(times, dtype=np.float64)
    out: list[np.ndarray] = []
    k = 0
    start = max(0.0, float(times[0]) - tolerance)
    for t, img in iter_video(source, where, start=start, min_side=size):
        while k < len(times) and t >= times[k] - tolerance:
            if t > times[k] + tolerance:
                _missing(where, times, k, tolerance)
            out.append(resize_frame(img, size))
            k += 1
        if k == len(times):
            break
    if k < len(times):
        _missing(where, times, k, tolerance)
    return np.stack(out)


def _missing(where: str, times: np.ndarray, k: int, tolerance: float) -> None:
    raise ValueError(
        f"{where}: no video frame within {tolerance:g} s of timestamp {times[k]:.6f} "
        f"(field 'timestamp', frame {k} of {len(times)})"
    )
