"""A tiny PushT world for the simulate / plan tests: a real gym-pusht store of a few short
episodes (64 px, relative commands, rewards, success and agent state) and a tiny random-weight
world model with all three task heads, saved with its tokenizer as ``sampo train`` saves it."""

from __future__ import annotations

from pathlib import Path

from sampo.data.pusht import CollectConfig, collect_pusht
from tests.helpers.task_world import task_model
from tests.helpers.tiny_world import tiny_tokenizer


def write_pusht_store(root: Path, episodes: int = 3, steps: int = 6) -> Path:
    cfg = CollectConfig(episodes=episodes, steps=steps, workers=0, image_size=64,
                        val_fraction=0.0, test_fraction=0.34)  # fmt: skip
    collect_pusht(root, cfg, progress=False)
    return root


def save_pusht_checkpoint(root: Path, *overrides: str, seed: int = 0) -> Path:
    """A tiny model with reward, success and proprio heads (``proprio_dim=2``) in ``root``."""
    model = task_model(*overrides, seed=seed)
    model.save_pretrained(root, tokenizer=tiny_tokenizer(seed))
    return root
