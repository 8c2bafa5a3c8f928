"""A streaming mp4 writer with exact frame timestamps (PyAV): the LeRobot export's videos and
:func:`sampo.core.media.save_video`'s sample rollouts.

``opts`` gives ``vcodec`` (an FFmpeg encoder: libsvtav1, libx264, ...), ``crf`` and ``gop``
(:class:`Encoding`, or the export's options); ``bytes`` counts what has been muxed so far
(encoders with a lookahead hold packets back). Encoding runs in this process: no ffmpeg
subprocess is forked, so writing from a worker thread is safe.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Encoding:
    """What :class:`VideoWriter` encodes with (the sample videos' defaults: H.264, near-lossless,
    a key frame every 10 frames)."""

    vcodec: str = "libx264"
    crf: int = 18
    gop: int = 10


def encoder_available(vcodec: str) -> bool:
    """True where PyAV is installed and its FFmpeg has the encoder ``vcodec``."""
    try:
        import av

        av.codec.Codec(vcodec, "w")
    except Exception:  # ImportError, or the encoder is unknown to this FFmpeg build
        return False
    return True


class VideoWriter:
    """Frames appended episode after episode to one mp4; frame k is shown at k / fps exactly
    (pts = k in a 1/fps time base), so a reader finds any episode by its timestamps. ``fps`` may
    be fractional (10.0, 29.97): it is kept as the nearest fraction with a denominator <= 1001.
    ``h`` and ``w`` must be even for the yuv420p pictures most encoders take."""

    def __init__(self, path: Path, fps: float, h: int, w: int, opts=Encoding()):
        import av

        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner otherwise
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        rate = Fraction(float(fps)).limit_denominator(1001)
        if rate <= 0:
            raise ValueError(f"{path}: frame rate {fps} is too low for an mp4 time base")
        self.path, self.frames, self.bytes = path, 0, 0
        self.container = av.open(str(path), "w", format="mp4")
        try:
            self.stream = self.container.add_stream(
                opts.vcodec, rate=rate, options={"crf": str(opts.crf), "g": str(opts.gop)}
            )
        except (ValueError, av.error.FFmpegError) as exc:
            self.container.close()
            raise ValueError(f"video encoder {opts.vcodec!r} not available ({exc})") from None
        self.stream.width, self.stream.height, self.stream.pix_fmt = w, h, "yuv420p"
        self.time_base = 1 / rate
        self.stream.time_base = self.time_base

    def add(self, frames: np.ndarray) -> None:
        import av

        for f in frames:
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")
            vf.pts = self.frames
            vf.time_base = self.time_base
            self.frames += 1
            for pkt in self.stream.encode(vf):
                self.bytes += pkt.size
                self.container.mux(pkt)

    def close(self) -> None:
        for pkt in self.stream.encode():
            self.container.mux(pkt)
        self.container.close()
