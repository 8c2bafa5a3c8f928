"""The model shipped inside the package (src/sampo/pretrained_models/pusht): it loads through
``sampo.pretrained``, its files and weights match its card's fingerprints, it stays within the
size limit, and it still follows actions: CF Acc above 80 % on PushT windows collected here,
afresh, from seeds the training data never used."""

from __future__ import annotations

import pytest
import torch

import sampo
from sampo.control.pretrained import available, shipped_dir, world_fingerprint
from sampo.core.io import file_sha256

MAX_BYTES = 10_000_000
HELD_OUT_SEED = 20261216  # the quickstart's data is seed 0


@pytest.fixture(scope="module")
def shipped():
    if "pusht" not in available():
        pytest.fail("no shipped pusht model: run scripts/ship_pretrained.py on a quickstart run")
    return sampo.pretrained("pusht")


def test_shipped_model_matches_its_card(shipped):
    card, d = shipped.card, shipped_dir("pusht")
    fp = card["fingerprint"]
    assert world_fingerprint(shipped.model) == fp["world_model"]
    assert shipped.tokenizer.fingerprint() == fp["tokenizer"]
    for name, sha in fp["files"].items():
        assert file_sha256(d / name) == sha, name
    assert sum(p.stat().st_size for p in d.rglob("*") if p.is_file()) <= MAX_BYTES
    for key in ("command", "commit", "preset", "data", "training", "metrics", "precision_check"):
        assert card.get(key) is not None, key
    assert card["data"]["collect"]["seed"] == 0


@pytest.mark.slow
def test_shipped_model_follows_actions_on_fresh_pusht_windows(shipped, tmp_path):
    from sampo.data.pusht import CollectConfig, collect_pusht
    from sampo.data.store import EpisodeStore
    from sampo.world.checks import WorldEval

    cfg = CollectConfig(episodes=6, steps=32, seed=HELD_OUT_SEED, workers=0)
    collect_pusht(tmp_path / "fresh", cfg, progress=False)
    store = EpisodeStore.open(tmp_path / "fresh")
    checks = WorldEval(store, shipped.tokenizer, None, 2, 1, clips=128)
    with torch.no_grad():
        m = checks.eval_fn(shipped.model, 0)
    print(f"CF Acc on fresh PushT windows: {m['val_cf_acc']:.1f} %")
    assert m["val_cf_acc"] > 80.0


def test_every_way_into_the_shipped_model_maps_agent_pos_back_alike(shipped, tmp_path):
    """Careless API report A2, A7, A14: the shipped env, its vector env, the env of a store the
    user collected, and ``from_pretrained("pretrained:pusht")`` all map the proprioception head
    back with the shipped state statistics (not the identity, not the user store's)."""
    import numpy as np

    from sampo.control.world_env import WorldModelEnv
    from sampo.data.pusht import CollectConfig, collect_pusht
    from sampo.data.store import EpisodeStore

    cfg = CollectConfig(episodes=3, steps=6, seed=HELD_OUT_SEED, workers=0, val_fraction=0.0,
                        test_fraction=0.34)  # fmt: skip
    collect_pusht(tmp_path / "data", cfg, progress=False)
    store = EpisodeStore.open(tmp_path / "data")
    assert sampo.pretrained("pretrained:pusht").name == "pusht"
    envs = [
        shipped.env(obs_type="pixels_agent_pos"),
        shipped.env(data=store, obs_type="pixels_agent_pos"),
        WorldModelEnv.from_pretrained("pretrained:pusht", store, obs_type="pixels_agent_pos"),
        shipped.vector_env(2, obs_type="pixels_agent_pos"),
    ]
    for env in envs:
        np.testing.assert_array_equal(env.world.state_mean, shipped.state_mean)
        np.testing.assert_array_equal(env.world.state_std, shipped.state_std)


def test_the_shipped_env_resets_from_a_real_pusht_start_without_data(shipped):
    """Careless API report A16: without a store a reset starts from gym-pusht (seeded, held
    still for the context), so the shipped env is a drop-in Gymnasium environment."""
    import warnings

    import numpy as np
    from gymnasium.utils.env_checker import check_env

    env = shipped.env(obs_type="pixels_agent_pos")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice only: raw-unit action bounds, unbounded state
        check_env(env)
    first, info = env.reset(seed=4)
    again, _ = env.reset(seed=4)
    other, _ = env.reset(seed=5)
    assert np.array_equal(first["pixels"], again["pixels"]) and info["episode"] == -1
    assert not np.array_equal(first["pixels"], other["pixels"])
    assert first["agent_pos"].min() >= 0 and first["agent_pos"].max() <= 512  # world units
