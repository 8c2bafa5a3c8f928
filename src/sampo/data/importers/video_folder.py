"""Action-free video: folders of image sequences (Cityscapes-style PNGs) or video files.

SRC is searched recursively (in sorted order):

- every video file (``.mp4 .avi .mov .mkv .webm``) is one episode;
- image files (``.png .jpg .jpeg``) form sequences: within a folder, files whose names differ
  only in their last number are one sequence, ordered by that number. Cityscapes'
  ``leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png`` gives one episode
  per 30-frame snippet; a folder of ``frame_0001.png ...`` gives one episode.

A path component named ``train``, ``val`` or ``test`` sets the episode's split (``--test-split
val`` makes Cityscapes' val the test split, as the video-prediction papers do). The episodes
have no actions (``action_dim`` 0, marked action-free) and are what the action-free world model
trains on. The standard Cityscapes protocol takes ``--resize 128``. The frame rate is the
video's, else ``--fps`` (default 17, Cityscapes' rate).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sampo.data.importers.base import EpisodeRef, Importer, SourceEpisode, SourceInfo
from sampo.data.importers.media import iter_video, read_image_file

IMAGES = {".png", ".jpg", ".jpeg"}
VIDEOS = {".mp4", ".avi", ".mov", ".mkv", ".webm"}


def image_sequences(images: list[Path]) -> list[tuple[str, list[Path]]]:
    """Group image files into sequences: names alike but for their numbers (same folder, same
    text between the numbers); the frame number is the last number that varies among them
    (Cityscapes: ``<city>_<seq>_<frame>_leftImg8bit``), the other numbers tell sequences apart."""
    alike: dict[tuple, list[tuple[tuple[int, ...], Path]]] = {}
    for p in images:
        parts = re.split(r"(\d+)", p.stem)
        text, nums = tuple(parts[0::2]), tuple(int(x) for x in parts[1::2])
        alike.setdefault((str(p.parent), text, p.suffix.lower()), []).append((nums, p))
    seqs = []
    for (parent, text, ext), items in sorted(alike.items()):
        k = len(items[0][0])
        varying = [j for j in range(k) if len({n[j] for n, _ in items}) > 1]
        pos = varying[-1] if varying else None
        groups: dict[tuple, list] = {}
        for nums, p in items:
            key = nums if pos is None else nums[:pos] + nums[pos + 1 :]
            groups.setdefault(key, []).append((nums[pos] if pos is not None else 0, p))
        for key, members in sorted(groups.items()):
            members.sort()
            name = "#".join(text) + "".join(f"_{n}" for n in key)
            seqs.append((str(Path(parent, name + ext)), [p for _, p in members]))
    return seqs


def _split_of(rel: Path) -> str | None:
    return next((p for p in rel.parts[:-1] if p in ("train", "val", "test")), None)


def _frame_rate(path: Path) -> float | None:
    """The average frame rate a video file's header records (None without one)."""
    import av

    try:
        with av.open(str(path)) as c:
            rate = c.streams.video[0].average_rate if c.streams.video else None
    except (av.error.FFmpegError, OSError) as exc:
        raise ValueError(f"{path}: not a readable video ({exc})") from None
    return float(rate) if rate else None


class VideoFolderImporter(Importer):
    name = "video"

    def _scan(self) -> tuple[list[Path], list[tuple[str, list[Path]]]]:
        if self.src.is_file():
            return ([self.src], []) if self.src.suffix.lower() in VIDEOS else ([], [])
        videos, images = [], []
        for p in sorted(self.src.rglob("*")):
            ext = p.suffix.lower()
            if ext in VIDEOS:
                videos.append(p)
            elif ext in IMAGES:
                images.append(p)
        return videos, image_sequences(images)

    def info(self) -> SourceInfo:
        videos, seqs = self._scan()
        if not videos and not seqs:
            raise FileNotFoundError(f"{self.src}: no video files or image sequences found")
        rates = sorted({r for r in map(_frame_rate, videos) if r})  # every video's header
        if len(rates) > 1:
            warnings.warn(
                f"{self.src}: the videos have frame rates {', '.join(f'{r:g}' for r in rates)}; "
                f"the store records one ({self.opts.fps or rates[0]:g} fps): import clips of "
                "one rate together", stacklevel=2,
            )  # fmt: skip
        kinds = [f"{n} {what}" for n, what in ((len(videos), "videos"),
                 (len(seqs), "image sequences")) if n]  # fmt: skip
        return SourceInfo(
            source=f"video folder ({', '.join(kinds)})",
            fps=float(rates[0] if rates else 17.0),
            fps_recorded=bool(rates),
            action_dim=0,
            info={"videos": len(videos), "image_sequences": len(seqs), "action_free": True},
        )

    def refs(self) -> Iterator[EpisodeRef]:
        videos, seqs = self._scan()
        base = self.src if self.src.is_dir() else self.src.parent
        items = [(v, None) for v in videos] + [(Path(name), files) for name, files in seqs]
        for path, files in items:
            rel = path.relative_to(base) if path.is_relative_to(base) else path
            if files is not None and len(files) < 2:
                continue  # a single image is no sequence
            pieces = [(0, None)]
            if files is not None and self.opts.max_length:
                L = self.opts.max_length
                pieces = [(a, a + L) for a in range(0, len(files) - 1, L)]
            for a, b in pieces:
                key = str(rel) if b is None else f"{rel}[{a}:{b}]"
                yield EpisodeRef(
                    key=key,
                    where=str(path),
                    split=_split_of(rel),
                    payload=(path, None if files is None else files[a:b]),
                )

    def load(self, ref: EpisodeRef) -> SourceEpisode:
        path, files = ref.payload
        if files is None:
            frames = [
                self.resize(f) for _, f in iter_video(path, str(path), min_side=self.min_side)
            ]
            if self.opts.max_length:
                frames = frames[: self.opts.max_length]
        else:
            frames = [self.resize(read_image_file(f, self.min_side)) for f in files]
            shapes = {f.shape for f in frames}
            if len(shapes) > 1:
                raise ValueError(f"{ref.where}: frames of different sizes {sorted(shapes)}")
        if len(frames) < 2:
            raise ValueError(f"{ref.where}: {len(frames)} frame(s) decoded")
        return SourceEpisode(frames=np.stack(frames))
