"""The frames of a tokenizer run: the training frames as a dataset, the held-out split, and the
measurements on them (held-out PSNR / SSIM, the latent normalisation statistics)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from sampo.core.config import ConfigError
from sampo.metrics.frames import psnr, ssim
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerTrainConfig
from sampo.tokenizer.frames import FrameSource
from sampo.tokenizer.objective import to_float


class FrameDataset(Dataset):
    """Map-style dataset of single uint8 frames ``(H, W, 3)`` of a ``FrameSource``.

    With fewer frames than ``min_len`` (one global batch), the frames are repeated so that an
    epoch holds at least one batch.
    """

    def __init__(self, source: FrameSource, min_len: int = 1) -> None:
        if len(source) == 0:
            raise ValueError("FrameDataset: the split has no frames")
        self.source = source
        self.repeats = -(-max(1, min_len) // len(source))

    def __len__(self) -> int:
        return len(self.source) * self.repeats

    def __getitem__(self, i: int) -> torch.Tensor:
        return self.__getitems__([i])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[torch.Tensor]:
        """A whole batch in one read (the DataLoader calls this when it exists)."""
        frames = self.source.get(np.asarray(indices, dtype=np.int64) % len(self.source))
        return list(torch.from_numpy(frames).unbind(0))


@dataclass
class RunData:
    """The frames a run trains on and is evaluated on."""

    train: FrameSource
    held: FrameSource
    held_split: str  # val | test | train (no held-out episodes)
    fingerprint: str
    data_dir: str  # resolved

    @classmethod
    def open(cls, data_dir: str | Path) -> RunData:
        from sampo.data.store import EpisodeStore

        store = EpisodeStore.open(data_dir)
        train_ids, held_ids, held_split = _splits(store)
        return cls(
            FrameSource(store, train_ids),
            FrameSource(store, held_ids),
            held_split,
            store.fingerprint(),
            str(Path(data_dir).resolve()),
        )

    def check_images(self, cfg: TokenizerTrainConfig, where: Path) -> None:
        size = cfg.model.image_size
        shape = tuple(self.train.image_shape)
        if shape != (size, size, 3):
            h, w = shape[:2]
            fix = (f"override model.image_size={h}" if h == w else "the tokenizer takes square "
                   f"frames: import the data again with --resize N (sampo import ... --resize "
                   f"{size}, a centre crop to N x N)")  # fmt: skip
            raise ConfigError(f"{where}: frames are {shape} but model.image_size is {size}; {fix}")


def _splits(store) -> tuple[list[int], list[int], str]:
    train = store.episode_ids("train")
    if not train:
        raise ValueError(f"{store.root / 'meta.json'}: field 'splits': the train split is empty")
    for name in ("val", "test"):
        held = store.episode_ids(name) if name in store.meta.splits else []
        if held:
            return train, held, name
    return train, train, "train"  # no held-out episodes: evaluation falls back to training frames


@torch.no_grad()
def evaluate(
    model: Tokenizer, source: FrameSource, indices: np.ndarray, batch: int = 256
) -> dict[str, float]:
    """Held-out reconstruction through the public interface: mean PSNR (dB) and SSIM per frame."""
    was_training = model.training
    model.eval()
    ps, ss = [], []
    for i in range(0, len(indices), batch):
        x = to_float(source.get(indices[i : i + batch]), model.device)  # (N, 3, H, W)
        r = model.decode(model.encode(x))
        ps.append(psnr(r, x))
        ss.append(ssim(r, x))
    model.train(was_training)
    return {"psnr": torch.cat(ps).mean().item(), "ssim": torch.cat(ss).mean().item()}


@torch.no_grad()
def measure_latent_stats(model: Tokenizer, source: FrameSource, n: int, batch: int = 256) -> None:
    """Set the per-channel normalisation statistics of f^0 from ``n`` training frames."""
    model.eval()
    idx = source.spread(n)
    raw = [
        model.moments(to_float(source.get(idx[i : i + batch]), model.device))[0]
        for i in range(0, len(idx), batch)
    ]
    model.set_latent_stats(torch.cat(raw))
