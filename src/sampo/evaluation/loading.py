"""What ``sampo eval`` loads: the saved world model (or a ``sampo train`` run's), its tokenizer
and the episode store, checked against each other before any work starts."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from sampo.data.meta import DatasetMeta
from sampo.data.store import EpisodeStore
from sampo.evaluation.eval_data import resolve_latent_cache
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.cache import LatentCache
from sampo.tokenizer.frames import check_frames_fit
from sampo.world.persist import CONFIG_FILE, load_tokenizer
from sampo.world.persist import model_dir as resolve_checkpoint
from sampo.world.training_data import action_meta
from sampo.world.world_model import WorldModel

__all__ = ["CONFIG_FILE", "Loaded", "load", "model_summary", "resolve_checkpoint"]


@dataclass
class Loaded:
    checkpoint: Path  # the directory holding world_model.json
    model: WorldModel
    tokenizer: Tokenizer
    store: EpisodeStore
    cache: LatentCache | None  # a latent cache matching the tokenizer and the data, if any
    notes: list[str] = field(default_factory=list)  # latent caches found and refused
    # whose action bounds and a_∅ the evaluation normalises with: the model's training data
    # where it carries a record of it (sampo.world.training_data), else the store's
    actions: DatasetMeta | None = None


def load(
    checkpoint: str | Path,
    data: str | Path,
    device: torch.device,
    tokenizer: str | Path | None = None,
    latents: str | Path | None = None,
) -> Loaded:
    """The model of ``checkpoint`` (with its own tokenizer, or ``tokenizer``), the store ``data``
    and a latent cache (``latents``, else ``DATA/latents`` when it matches), checked together."""
    ckpt = resolve_checkpoint(checkpoint)
    model = WorldModel.from_pretrained(ckpt, device=device).eval()
    if tokenizer is not None:
        tok = Tokenizer.from_pretrained(tokenizer, device=device)
    else:
        tok = load_tokenizer(ckpt, device=device)
    store = EpisodeStore.open(data)
    check_compatible(model, tok, store, ckpt)
    cands = [latents] if latents is not None else [Path(data) / "latents"]
    cache, notes = resolve_latent_cache(cands, tok, store)
    if latents is not None and cache is None:
        raise ValueError(notes[0] if notes else f"{latents}: not a latent cache")
    actions = None
    if model.cfg.action_conditioned and not store.meta.action_free:  # the training bounds
        actions = action_meta(model, store.meta, store.root / "meta.json")
    return Loaded(ckpt, model, tok, store, cache, notes, actions)


def check_compatible(model, tokenizer, store: EpisodeStore, where: Path) -> None:
    cfg, meta = model.cfg, store.meta
    if tuple(tokenizer.scales) != tuple(cfg.scales):
        raise ValueError(
            f"{where}: the model's scales {list(cfg.scales)} differ from the tokenizer's "
            f"{list(tokenizer.scales)}"
        )
    if int(tokenizer.latent_channels) != cfg.latent_channels:
        raise ValueError(
            f"{where}: the model has {cfg.latent_channels} latent channels, the tokenizer "
            f"{tokenizer.latent_channels}"
        )
    check_frames_fit(tokenizer, meta.image_shape, store.root / "meta.json")
    if cfg.action_conditioned:
        if meta.action_free:
            raise ValueError(
                f"{store.root}: the model is action-conditioned, the data has no actions"
            )
        if meta.action_dim != cfg.action_dim:
            raise ValueError(
                f"{store.root / 'meta.json'}: field 'action_dim' is {meta.action_dim}, the model "
                f"takes {cfg.action_dim}"
            )


def model_summary(model) -> dict[str, Any]:
    cfg = model.cfg
    flow = hasattr(cfg, "ode_steps")  # SAMPO (model.family=sampo) samples tokens, no ODE
    return {
        "family": getattr(model, "family", "sampo++"),
        "action_conditioned": cfg.action_conditioned,
        "action_mode": cfg.action_mode if cfg.action_conditioned else None,
        "planner": cfg.planner,
        "rope": cfg.rope,
        "scales": list(cfg.scales),
        "latent_channels": cfg.latent_channels,
        "ode_solver": cfg.ode_solver if flow else None,
        "ode_steps": list(cfg.ode_steps) if flow else None,
        "rectification": getattr(cfg, "rectification", False),
        "parameters": sum(p.numel() for p in model.parameters()),
    }
