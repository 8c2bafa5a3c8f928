"""``sampo train``: the SAMPO++ world model trained with the generic engine on an episode store.

The tokenizer is frozen (paper section III-A). Windows of ``context + horizon`` frames are read
with their centred actions ā; their base latents f^0 come from the latent cache when one matches
the tokenizer and the dataset (no encoder in the loop) and are encoded on the fly otherwise. The
loss is equation (24) (:func:`sampo.world.losses.world_model_loss`), with the self-forcing values
of the self-forcing schedule (eq. 22-23), both only on rollout-aware batches as the paper bounds
their cost (section III-E): the history mixing with p_roll, and the truncated horizon K. It runs
as ``WorldObjective.forward`` (the model and the frozen tokenizer in one module), which is what
Accelerate wraps for data-parallel training.

Run directory: the engine's (config.yaml, log.jsonl, checkpoints/, tensorboard/, samples/,
metrics.json) plus ``model/``, the trained world model (``WorldModel.from_pretrained``) with the
tokenizer bundled. The configuration (sections, presets, overrides) is
:mod:`sampo.world.train_config`.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, replace
from functools import partial
from pathlib import Path
from typing import Any

import torch

from sampo.core.lock import locks_dir
from sampo.core.outdir import check_run_dir
from sampo.data.state import StateNormalizer
from sampo.data.store import EpisodeStore
from sampo.data.windows import WindowDataset
from sampo.engine import checkpoint as ckpt
from sampo.engine.objective import Objective
from sampo.engine.optim import build_adamw
from sampo.engine.state import StepState, TrainResult
from sampo.engine.trainer import Trainer
from sampo.tokenizer.frames import check_store_fits
from sampo.tokenizer.pyramid import build_pyramid
from sampo.world.finetune import init_record, load_init
from sampo.world.fit_config import check_head_labels, fit_model_config, fit_per_scale
from sampo.world.self_forcing import omega_weights, rollout_state
from sampo.world.train_config import (  # noqa: F401  (re-exported: sampo.world.train's API)
    DataConfig,
    WorldTrainConfig,
    load_world_config,
)
from sampo.world.training_data import write_training_data
from sampo.world.world_model import WorldModel


def _load_tokenizer(path: str | Path):
    from sampo.tokenizer.autoencoder import Tokenizer

    path = Path(path)
    if (path / "tokenizer").is_dir():  # a train-tokenizer run directory
        path = path / "tokenizer"
    tok = Tokenizer.from_pretrained(path)
    tok.eval().requires_grad_(False)
    return tok


def open_cache(cache_dir: str | Path | None, tokenizer, store):
    """The latent cache if one is given (it must match), else None (on-the-fly encoding)."""
    if cache_dir is None:
        return None
    from sampo.tokenizer.cache import LatentCache

    return LatentCache.open(cache_dir, tokenizer=tokenizer, store=store)


def window_latents(batch: dict[str, Any], tokenizer) -> torch.Tensor:
    """The base latents f^0 ``(B, L, C, h, w)`` of a batch of windows: from the latent cache when
    the batch carries them, else the frozen tokenizer encodes its frames."""
    if "latents" in batch:
        return batch["latents"].float()
    frames = batch["frames"]  # (B, L, H, W, 3) uint8
    with torch.no_grad():
        f0 = tokenizer.encode(frames.flatten(0, 1)).float()
    return f0.reshape(*frames.shape[:2], *f0.shape[1:])


class WorldObjective(Objective):
    """Eq. (24) on a batch of windows, as the module the engine wraps: the trained
    ``WorldModel`` (``model``) and the frozen tokenizer that encodes the frames of a batch without
    cached latents. The self-forcing values of the step (eq. 22-23) come in ``state.schedule``;
    the proprioception head learns the stored state normalised by ``state_norm``."""

    frozen = ("tokenizer",)

    def __init__(
        self,
        model: WorldModel,
        tokenizer,
        scales: list[int],
        state_norm: StateNormalizer | None = None,
    ) -> None:
        super().__init__(model)
        self.tokenizer = tokenizer
        self.scales = list(scales)
        self.state_norm = state_norm

    def forward(self, batch: dict[str, Any], state: StepState):
        model: WorldModel = self.model
        pyramid = build_pyramid(window_latents(batch, self.tokenizer), self.scales)
        ro = state.schedule
        rollout_batch = ro.enabled and ro.rollout_batch  # eq. 22-23 only on these batches
        state_norm = self.state_norm
        q = batch.get("state") if model.cfg.proprio_dim and state_norm is not None else None
        return model.loss(
            pyramid,
            batch.get("actions"),
            noop_mask=batch.get("noop_mask"),
            rewards=batch.get("rewards") if model.cfg.reward_head else None,
            success=batch.get("success") if model.cfg.success_head else None,
            state=None if q is None else state_norm.normalize(q.float()),
            p_roll=ro.p_roll if rollout_batch else 0.0,
            rollout_k=ro.horizon if rollout_batch else 0,
            omega=ro.omega if rollout_batch else None,
        )


@locks_dir("out", "sampo train", check=check_run_dir)
def train_world_model(
    data: str | Path,
    out: str | Path,
    tokenizer: str | Path,
    cfg: WorldTrainConfig | None = None,
    cache: str | Path | None = None,
    eval_fn=None,
    sample_fn=None,
    init: str | Path | None = None,
) -> TrainResult:
    """Train a world model on the store ``data`` with the frozen tokenizer at ``tokenizer``.

    ``cache``: a latent cache of this tokenizer and dataset (``sampo encode``); without one the
    frames are encoded on the fly. ``init``: a saved world model (or run directory) whose weights
    the run starts from (fine-tuning, :mod:`sampo.world.finetune`; its tokenizer and tensors are
    checked, a shipped model's card only by ``sampo train --init``); a resumed run continues from
    its own checkpoint. Returns the engine's result; the model is saved in out/model.
    """
    from sampo.world.sampo.config import SampoTrainConfig

    if isinstance(cfg, SampoTrainConfig):  # model.family=sampo: the conference baseline
        from sampo.world.sampo.train import train_sampo

        if init is not None:
            raise ValueError("--init: fine-tuning is for SAMPO++ models, not model.family=sampo")
        return train_sampo(data, out, tokenizer, cfg, cache, eval_fn, sample_fn)
    cfg = cfg or WorldTrainConfig()
    store = EpisodeStore.open(data)
    tok = _load_tokenizer(tokenizer)
    check_store_fits(tok, store)
    latents = open_cache(cache, tok, store)
    written_for = cfg.model.num_scales  # the config's scales, before the tokenizer's
    cfg = replace(cfg, model=fit_model_config(cfg.model, tok, store))
    cfg.validate()
    ro = cfg.rollout
    n = cfg.model.num_scales
    if n != written_for and len(ro.omega_scale) == written_for:
        fitted = fit_per_scale(ro.omega_scale, n)
        warnings.warn(f"rollout.omega_scale: {list(ro.omega_scale)} -> {fitted} for the "
                      f"tokenizer's {n} scales (set it to choose)", stacklevel=2)  # fmt: skip
        ro.omega_scale = fitted
    omega_weights(1, ro, n)  # checks omega_scale against the model's scales
    if len(ro.omega_scale) == 1:
        ro.omega_scale = list(ro.omega_scale) * n
    d = cfg.data
    check_head_labels(cfg.model, store, d.split)
    state_norm = StateNormalizer.from_store(store, d.split) if cfg.model.proprio_dim else None
    dataset = WindowDataset(
        store, d.split, d.context, d.horizon, stride=d.stride,
        latents=latents, load_frames=latents is None,
    )  # fmt: skip
    if len(dataset) == 0:
        raise ValueError(
            f"{data}: no training window of {d.context + d.horizon} frames in split {d.split!r}"
        )
    from sampo.world.checks import held_out_callbacks

    eval_fn, sample_fn = held_out_callbacks(
        store, tok, data, d, cfg.train.seed, eval_fn, sample_fn, latents
    )
    torch.manual_seed(cfg.train.seed)
    model = WorldModel(cfg.model)
    if init is not None:  # fine-tuning (sampo.world.finetune)
        init = load_init(model, init, tok.fingerprint())
    trainer = Trainer(
        WorldObjective(model, tok, list(cfg.model.scales), state_norm),
        dataset,
        out,
        cfg.train,
        eval_fn=eval_fn,
        sample_fn=sample_fn,
        schedule_fn=lambda step: rollout_state(step, ro, cfg.train.seed),
        optimizer_fn=partial(build_adamw, lr_scales={"heads.": cfg.model.head_lr_scale}),
        extra_config={
            "model": asdict(cfg.model),
            "rollout": asdict(ro),
            "data": {
                **asdict(d),
                "dir": str(Path(data).resolve()),
                "cache": None if cache is None else str(Path(cache).resolve()),
            },
            "state_norm": None if state_norm is None else state_norm.to_json(),
            "tokenizer": str(Path(tokenizer).resolve()),
            "init": init_record(init, out, cfg.train.resume),
        },
        same_config=True,  # a resume under other settings is refused
    )
    result = trainer.fit()
    save_final_model(trainer, result, out, WorldModel, cfg.model, tok, store, state_norm)
    return result


def save_final_model(trainer: Trainer, result: TrainResult, out, model_cls, model_cfg, tok,
                     store=None, state_norm=None):  # fmt: skip
    """Save a completed run's model in ``out/model`` (its tokenizer bundled, and with ``store``
    the record of its training data, :mod:`sampo.world.training_data`): the final weights
    (EMA if on) as the checkpoint ``out/final`` holds them, loaded into a fresh ``model_cls``;
    also right when fit found the run finished and trained nothing, and whatever wrapped the
    model (DDP / FSDP). Only the main process writes."""
    if trainer.is_main and result.status == "completed":
        final = model_cls(model_cfg)
        ckpt.load_weights(final, Path(out) / "final", ema=trainer.cfg.ema)
        final.save_pretrained(Path(out) / "model", tokenizer=tok)
        if store is not None:
            write_training_data(Path(out) / "model", store, state_norm)
