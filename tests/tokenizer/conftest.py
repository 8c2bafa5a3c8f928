"""Shared fixtures of the tokenizer tests: a small real PushT store and tiny tokenizer configs."""

from __future__ import annotations

import numpy as np
import pytest

from sampo.core.config import load_config
from sampo.tokenizer.config import TokenizerConfig, TokenizerTrainConfig, load_tokenizer_config

# A tokenizer small enough to train in seconds on a CPU (same structure as the default one).
TINY_MODEL = [
    "model.channels=[16,32,32]",
    "model.enc_blocks=[0,1,1]",
    "model.dec_blocks=[0,1,1]",
    "model.head_channels=8",
]


def tiny_model_config(**kw) -> TokenizerConfig:
    overrides = [o.removeprefix("model.") for o in TINY_MODEL]
    overrides += [f"{k}={v}" for k, v in kw.items()]
    return load_config(TokenizerConfig, overrides=overrides)


def tiny_train_config(*overrides: str) -> TokenizerTrainConfig:
    base = [
        "train.batch_size=8",
        "train.eval_every=0",
        "train.precision=fp32",
        "stats_frames=64",
        "eval_frames=32",
        "train.num_threads=1",
        "train.tensorboard=false",
        "lpips_weight=0",
    ]
    return load_tokenizer_config(None, [*TINY_MODEL, *base, *overrides])


@pytest.fixture(scope="session")
def pusht_store(tmp_path_factory):
    """A real gym-pusht store: 4 episodes of 16 frames (train / val / test splits)."""
    from sampo.data.pusht import CollectConfig, collect_pusht
    from sampo.data.store import EpisodeStore

    out = tmp_path_factory.mktemp("tok-pusht") / "ds"
    cfg = CollectConfig(episodes=4, steps=15, seed=3, workers=0)
    collect_pusht(out, cfg, progress=False)
    return EpisodeStore.open(out)


@pytest.fixture(scope="session")
def pusht_frames(pusht_store) -> np.ndarray:
    """All frames of the store, ``(N, 64, 64, 3)`` uint8."""
    ids = pusht_store.episode_ids()
    return np.concatenate([np.asarray(pusht_store.episode(i).frames) for i in ids])
