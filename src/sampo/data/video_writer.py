"""A streaming mp4 writer with exact frame timestamps (PyAV), for the LeRobot export.

``opts`` gives ``vcodec`` (an FFmpeg encoder: libsvtav1, libx264, ...), ``crf`` and ``gop``;
``bytes`` counts what has been muxed so far (encoders with a lookahead hold packets back).
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np


class VideoWriter:
    """Frames appended episode after episode to one mp4; frame k is shown at k / fps exactly
    (pts = k in a 1/fps time base), so a reader finds any episode by its timestamps."""

    def __init__(self, path: Path, fps: int, h: int, w: int, opts):
        import av

        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner otherwise
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.frames, self.bytes = path, 0, 0
        self.container = av.open(str(path), "w", format="mp4")
        try:
            self.stream = self.container.add_stream(
                opts.vcodec, rate=fps, options={"crf": str(opts.crf), "g": str(opts.gop)}
            )
        except (ValueError, av.error.FFmpegError) as exc:
            self.container.close()
            raise ValueError(f"--vcodec {opts.vcodec!r}: encoder not available ({exc})") from None
        self.stream.width, self.stream.height, self.stream.pix_fmt = w, h, "yuv420p"
        self.time_base = Fraction(1, fps)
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
