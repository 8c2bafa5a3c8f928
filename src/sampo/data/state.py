"""Normalisation of the stored proprioceptive state (the ``state`` array of an episode, e.g. the
PushT agent position), the target of the proprioception head ``Q_chi`` of paper section III-F.

The head learns ``(q - mean) / std`` per dimension, with the statistics of the dataset's training
split; whoever reads the head's output (the learned simulator of :mod:`sampo.control`) maps it
back with the same statistics, measured by the same function on the same store, as the action
normaliser is rebuilt from the store's metadata.
"""

from __future__ import annotations

import numpy as np

from sampo.data.store import EpisodeStore

_STD_FLOOR = 1e-6


class StateNormalizer:
    def __init__(self, mean, std) -> None:
        self.mean = np.asarray(mean, dtype=np.float32).reshape(-1)
        self.std = np.asarray(std, dtype=np.float32).reshape(-1)
        if (
            self.mean.shape != self.std.shape
            or np.any(~np.isfinite(self.std))
            or np.any(self.std <= 0)
        ):
            raise ValueError(f"state statistics: need matching shapes and std > 0, got {self.std}")

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])

    @classmethod
    def from_store(cls, store: EpisodeStore, split: str | None = "train") -> StateNormalizer:
        """Mean and std per dimension over every frame of the split's episodes (all episodes when
        ``split`` is None or names none). Errors name the episode that lacks a state."""
        ids = store.episode_ids(split) if split in store.meta.splits else []
        ids = ids or store.indices
        rows = []
        for i in ids:
            ep = store.episode(i)
            if ep.state is None:
                raise ValueError(f"{store.root}: episode {i} has no 'state' array")
            s = np.asarray(ep.state, dtype=np.float64)
            if s.ndim != 2 or not np.isfinite(s).all():
                raise ValueError(
                    f"{store.root}: episode {i}: 'state' must be finite (T, P), got {s.shape}"
                )
            rows.append(s)
        if not rows:
            raise ValueError(f"{store.root}: no episodes to measure the state statistics on")
        allrows = np.concatenate(rows)
        std = allrows.std(0)
        return cls(allrows.mean(0), np.where(std > _STD_FLOOR, std, 1.0))

    def normalize(self, q):
        """Stored units -> head units; numpy arrays or torch tensors ``(..., P)``."""
        return (q - self._like(self.mean, q)) / self._like(self.std, q)

    def denormalize(self, x):
        return x * self._like(self.std, x) + self._like(self.mean, x)

    @staticmethod
    def _like(v: np.ndarray, x):
        if isinstance(x, np.ndarray):
            return v
        import torch

        return torch.as_tensor(v, dtype=x.dtype, device=x.device)

    def to_json(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}
