"""A world-model config fitted to what it trains on: the latent geometry of the frozen tokenizer
(its pyramid's scales, eq. 3, and channels), the action size of the dataset, and the task heads
(section III-F) that the dataset has labels for. A config written for another pyramid (a preset
beside a tokenizer of other scales) has its per-scale lists refitted, with a warning."""

from __future__ import annotations

import warnings
from dataclasses import replace

from sampo.core.config import ConfigError
from sampo.data.store import EpisodeStore
from sampo.world.config import WorldModelConfig

# the labels each task head of section III-F learns from: head flag -> episode array
HEAD_LABELS = {"reward_head": "rewards", "success_head": "success", "proprio_dim": "state"}


def check_head_labels(cfg: WorldModelConfig, store: EpisodeStore, split: str) -> None:
    """A task head is trained only where its labels exist: refuse a head the training episodes
    give no labels for (it would stay at its initialisation), and a state of another size."""
    ids = store.episode_ids(split) if split in store.meta.splits else store.indices
    first = store.episode(ids[0]) if ids else None
    for key, array in HEAD_LABELS.items():
        if getattr(cfg, key) and (first is None or getattr(first, array) is None):
            raise ConfigError(
                f"model.{key}: the {split!r} episodes of {store.root} have no {array!r} array to "
                f"train this head on; switch it off"
            )
    if cfg.proprio_dim and first.state.shape[-1] != cfg.proprio_dim:
        raise ConfigError(
            f"model.proprio_dim: {cfg.proprio_dim}, but the stored state of {store.root} has "
            f"{first.state.shape[-1]} dimensions"
        )


PER_SCALE = ("ode_steps", "flow_weights", "plan_weights")  # model lists of one entry per scale


def fit_per_scale(values: list, n: int) -> list:
    """A per-scale list written for another number of scales, fitted to ``n`` (coarsest first):
    the finest entry repeated for extra finer scales, or the coarsest ``n - 1`` and the finest
    kept for fewer; an empty list (the default for every scale) stays empty."""
    values = list(values)
    if not values or len(values) == n:
        return values
    if len(values) < n:
        return values + [values[-1]] * (n - len(values))
    return values[: n - 1] + [values[-1]] if n > 1 else [values[-1]]


def fit_scales(cfg: WorldModelConfig, scales: list[int]) -> tuple[dict, list[str]]:
    """The tokenizer's pyramid ``scales`` for ``cfg`` and the per-scale lists refitted to them
    where the config was written for another pyramid (the preset's), with one note each."""
    upd: dict = {"scales": list(scales)}
    notes = []
    n = len(scales)
    if n == cfg.num_scales:
        return upd, notes
    for key in PER_SCALE:
        old = list(getattr(cfg, key))
        new = fit_per_scale(old, n)
        if new != old:
            upd[key] = new
            notes.append(f"model.{key}: {old} -> {new}")
    for key in ("cf_scales", "action_guidance_scales"):  # scale indices
        old = list(getattr(cfg, key))
        if any(k >= n for k in old):
            upd[key] = [k for k in old if k < n]
            notes.append(f"model.{key}: {old} -> {upd[key]}")
    return upd, notes


def fit_model_config(cfg: WorldModelConfig, tokenizer, store: EpisodeStore) -> WorldModelConfig:
    """Take the latent geometry from the tokenizer and the action size from the dataset. A
    config written for another number of scales (a preset's, beside a tokenizer of another
    pyramid) has its per-scale lists refitted (:func:`fit_scales`), with a warning."""
    meta = store.meta
    conditioned = cfg.action_conditioned and not meta.action_free
    upd, notes = fit_scales(cfg, list(tokenizer.scales))
    if notes:
        warnings.warn(
            f"the tokenizer has {len(tokenizer.scales)} scales {list(tokenizer.scales)}, the "
            f"config {cfg.num_scales} {list(cfg.scales)}; per-scale settings refitted: "
            + "; ".join(notes)
            + " (set them, and model.scales, to choose)",
            stacklevel=2,
        )
    upd["latent_channels"] = int(tokenizer.latent_channels)
    upd["action_conditioned"] = conditioned
    if conditioned:
        upd["action_dim"] = meta.action_dim
    if not meta.noop_action and cfg.lambda_noop > 0:
        upd["lambda_noop"] = 0.0  # eq. 24: lambda_noop = 0 without reliable null segments
    return replace(cfg, **upd)
