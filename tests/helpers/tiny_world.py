"""A tiny world to evaluate: a synthetic episode store (a square the action pushes around, with
stationary no-op segments) and a tiny untrained WorldModel + Tokenizer saved with
``save_pretrained``, small enough for ``sampo eval`` to finish in seconds on a CPU."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sampo.core.config import load_config
from sampo.data.meta import DatasetMeta
from sampo.data.store import write_episode, write_meta
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerConfig
from sampo.world import WorldModel, WorldModelConfig

TINY_TOKENIZER = [
    "channels=[8,16,16]",
    "enc_blocks=[0,1,0]",
    "dec_blocks=[0,1,0]",
    "head_channels=4",
    "norm_groups=4",
]
TINY_MODEL = [
    "planner_dim=32",
    "planner_depth=1",
    "planner_heads=2",
    "renderer_dim=32",
    "renderer_depth=1",
    "renderer_heads=2",
    "ode_steps=[2,2,2,2]",
    "action_embed_dim=16",
    "mask_hidden=8",
    "head_hidden=16",
    "max_history=4",
    "inference_dtype=float32",
]


def square_episode(
    length: int, rng: np.random.Generator, noop_jitter: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``(T, 64, 64, 3)`` of a square moved by actions ``(T-1, 2)`` in [-1, 1] (4 px per
    unit), with segments of exact no-op (zero) actions; with ``noop_jitter`` > 0, every other
    hold segment carries a controller's jitter, uniform in [-noop_jitter, noop_jitter] per step
    (near-null, not zero)."""
    pos = rng.uniform(16, 48, size=2)
    frames = np.zeros((length, 64, 64, 3), dtype=np.uint8)
    actions = np.zeros((length - 1, 2), dtype=np.float32)
    t, holds = 0, 0
    while t < length - 1:
        seg = int(rng.integers(3, 8))
        hold = rng.random() < 0.3
        a = np.zeros(2) if hold else rng.uniform(-1, 1, size=2)
        actions[t : t + seg] = a
        if hold and noop_jitter > 0:
            n = len(actions[t : t + seg])
            jitter = rng.uniform(-noop_jitter, noop_jitter, size=(n, 2))
            actions[t : t + seg] = jitter if holds % 2 else 0.0
            holds += 1
        t += seg
    for t in range(length):
        x, y = np.clip(pos, 6, 57).astype(int)
        frames[t, :, :] = (40, 40, 60)
        frames[t, y - 6 : y + 6, x - 6 : x + 6] = (240, 200, 60)
        if t < length - 1:
            pos = np.clip(pos + 4.0 * actions[t], 6, 57)
    return frames, actions


def write_store(
    root: Path,
    episodes: list[tuple[np.ndarray, np.ndarray]],
    splits: dict[str, list[int]],
    noop: bool = True,
    source: str = "",
) -> Path:
    """An episode store of ``(frames (T, 64, 64, 3), actions (T-1, 2) in [-1, 1])`` episodes
    (``source``: what the metadata says it comes from)."""
    records = [write_episode(root, i, f, a.astype(np.float32)) for i, (f, a) in enumerate(episodes)]
    meta = DatasetMeta(
        fps=10.0,
        image_shape=(64, 64, 3),
        action_dim=2,
        action_names=["dx", "dy"],
        action_low=[-1.0, -1.0],
        action_high=[1.0, 1.0],
        noop_action=[0.0, 0.0] if noop else None,
        noop_source="explicit" if noop else "absent",
        splits={"train": [], "val": [], "test": [], **splits},
        episodes=records,
        source=source,
    )
    write_meta(root, meta)
    return root


def write_square_store(
    root: Path, episodes: int = 6, length: int = 30, seed: int = 0, noop_jitter: float = 0.0
) -> Path:
    rng = np.random.default_rng(seed)
    eps = [square_episode(length, rng, noop_jitter) for _ in range(episodes)]
    splits = {"train": list(range(episodes - 2)), "test": [episodes - 2, episodes - 1]}
    return write_store(root, eps, splits)


def tiny_tokenizer(seed: int = 0) -> Tokenizer:
    torch.manual_seed(seed)
    return Tokenizer(load_config(TokenizerConfig, overrides=TINY_TOKENIZER)).eval()


def tiny_model(*overrides: str, seed: int = 0) -> WorldModel:
    torch.manual_seed(seed)
    return WorldModel(load_config(WorldModelConfig, overrides=[*TINY_MODEL, *overrides])).eval()


def save_checkpoint(root: Path, *overrides: str, seed: int = 0) -> Path:
    """A tiny world model with its tokenizer bundled, as ``WorldModel.from_pretrained`` reads."""
    model = tiny_model(*overrides, seed=seed)
    model.save_pretrained(root, tokenizer=tiny_tokenizer(seed))
    return root
