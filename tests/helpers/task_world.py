"""A tiny imagined world for the control and training tests: a synthetic episode store (a
square pushed by actions in raw units [-2, 2] x [-2, 2], with rewards, success flags and the
square's position as state) and a tiny random-weight world model with all three task heads, every
weight moved off its initialisation so that heads and the ACVF gate are not silent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sampo.data.meta import DatasetMeta
from sampo.data.store import EpisodeStore, write_episode, write_meta
from tests.helpers.tiny_world import square_episode, tiny_model, tiny_tokenizer

ACTION_LOW, ACTION_HIGH = [-2.0, -2.0], [2.0, 2.0]


def write_task_store(root: Path, episodes: int = 4, length: int = 12, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    records = []
    for i in range(episodes):
        frames, actions = square_episode(length, rng)
        state = np.stack([np.argwhere(f[..., 0] == 240).mean(0)[::-1] for f in frames]).astype(
            np.float32
        )  # (T, 2) centre (x, y) of the square
        rewards = rng.uniform(0, 1, size=length - 1).astype(np.float32)
        records.append(
            write_episode(
                root, i, frames, 2.0 * actions, rewards=rewards,
                success=rewards > 0.8, state=state,
            )
        )  # fmt: skip
    meta = DatasetMeta(
        fps=10.0,
        image_shape=(64, 64, 3),
        action_dim=2,
        action_names=["dx", "dy"],
        action_low=list(ACTION_LOW),
        action_high=list(ACTION_HIGH),
        noop_action=[0.0, 0.0],
        noop_source="explicit",
        splits={
            "train": list(range(episodes - 2)),
            "val": [],
            "test": [episodes - 2, episodes - 1],
        },
        episodes=records,
        fields=["rewards", "success", "state"],
    )
    write_meta(root, meta)
    return root


@torch.no_grad()
def task_model(*overrides: str, seed: int = 0, perturb: float = 0.05):
    model = tiny_model(
        "reward_head=true", "success_head=true", "proprio_dim=2", *overrides, seed=seed
    )
    g = torch.Generator().manual_seed(seed + 1)
    for p in model.parameters():
        p.add_(torch.randn(p.shape, generator=g) * perturb)
    return model.eval()


def tiny_world(root: Path, *overrides: str, seed: int = 0):
    """(model, tokenizer, store) of a tiny world under ``root``."""
    store = EpisodeStore.open(write_task_store(root / "data", seed=seed))
    return task_model(*overrides, seed=seed), tiny_tokenizer(seed), store
