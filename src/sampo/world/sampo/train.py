"""``sampo train ... model.family=sampo``: the SAMPO baseline trained with the generic engine.

The VQ tokenizer (``sampo train-tokenizer ... model.kind=vq``) is frozen. Before training, every
frame of the training and evaluation episodes is tokenised once (``TokenStore``: next-scale
token maps, flattened; a few bytes per token), and the motion prompt of every window start is
computed from the frames decoded from those tokens (the way a rollout computes it from its
context). A batch holds windows of ``context + horizon`` tokenised frames, their centred actions
and the prompt of their context; the loss is the cross-entropy of the horizon frames
(``SampoModel.loss``). The held-out checks and sample videos are those of ``sampo train``
(``sampo.world.checks.WorldEval``), which run the model's rollout. The run directory is that of
``sampo train``; ``OUT/model`` holds the trained model with its tokenizer bundled.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from sampo.core.config import ConfigError, load_config, read_preset
from sampo.data.store import EpisodeStore
from sampo.data.windows import WindowDataset
from sampo.engine.objective import Objective
from sampo.engine.state import StepState, TrainResult
from sampo.engine.trainer import Trainer
from sampo.world.optical_flow import to_gray
from sampo.world.rectification import attach_tokenizer, decode_frames
from sampo.world.sampo.config import (
    MODEL_KEYS,
    SECTIONS,
    SampoConfig,
    SampoDataConfig,
    SampoTrainConfig,
)
from sampo.world.sampo.model import SampoModel
from sampo.world.sampo.motion import episode_flows, prompt_features, trajectories
from sampo.world.sampo.tokens import flatten_tokens
from sampo.world.train import save_final_model


# ---------------------------------------------------------------------------------- config
def model_family(preset: str | None, overrides: list[str] | None) -> str:
    """``model.family`` of a ``sampo train`` invocation: the last override, else the preset's,
    else ``sampo++``."""
    family = None
    if preset:
        model = read_preset(preset).get("model")
        family = model.get("family") if isinstance(model, dict) else None
    for item in overrides or []:
        key, _, value = item.partition("=")
        if key.strip() == "model.family":
            family = value.strip()
    return family or "sampo++"


def load_sampo_config(preset: str | None, overrides: list[str] | None = None) -> SampoTrainConfig:
    """The ``model`` / ``train`` / ``data`` sections of a preset for ``model.family=sampo``:
    SAMPO++-only model keys of the preset (ACVF, ODE, losses, ...) and its ``rollout`` section
    do not apply and are left out (with a note); overrides must be SAMPO's own keys."""
    base: dict[str, Any] = {}
    dropped: list[str] = []
    if preset:
        raw = read_preset(preset)
        keep = {"model": set(MODEL_KEYS), "data": {f.name for f in fields(SampoDataConfig)}}
        for sec in SECTIONS:
            part = raw.get(sec)
            if not isinstance(part, dict):
                continue
            if sec in keep:
                dropped += [f"{sec}.{k}" for k in part if k not in keep[sec]]
                part = {k: v for k, v in part.items() if k in keep[sec]}
            base[sec] = part
        if raw.get("rollout"):
            dropped.append("rollout.*")
    for item in overrides or []:
        head = item.partition("=")[0].split(".", 1)[0]
        if head == "rollout":
            raise ConfigError(
                f"override {item!r}: the self-forcing schedule (rollout.*) is SAMPO++'s; "
                "model.family=sampo has none"
            )
        if head not in SECTIONS:
            raise ConfigError(f"override {item!r}: keys start with one of {SECTIONS}")
    base.setdefault("model", {})["family"] = "sampo"
    if dropped:
        print(
            f"[train] model.family=sampo: preset keys of SAMPO++ left out: {', '.join(dropped)}",
            file=sys.stderr,
        )
    return load_config(SampoTrainConfig, base=base, overrides=overrides)


def fit_sampo_config(cfg: SampoConfig, tokenizer, store: EpisodeStore) -> SampoConfig:
    """Latent geometry and codebook from the VQ tokenizer, the action size from the dataset."""
    meta = store.meta
    conditioned = cfg.action_conditioned and not meta.action_free
    upd: dict[str, Any] = {
        "scales": list(tokenizer.scales),
        "latent_channels": int(tokenizer.latent_channels),
        "codebook_size": int(tokenizer.codebook_size),
        "action_conditioned": conditioned,
    }
    if conditioned:
        upd["action_dim"] = meta.action_dim
    return replace(cfg, **upd)


def load_vq_tokenizer(path: str | Path):
    from sampo.tokenizer.autoencoder import Tokenizer

    tok = Tokenizer.from_pretrained(path)
    if not hasattr(tok, "encode_indices"):
        raise ValueError(
            f"{path}: model.family=sampo needs the VQ tokenizer of the SAMPO baseline "
            "(sampo train-tokenizer ... model.kind=vq), not the continuous one"
        )
    return tok.eval().requires_grad_(False)


# ---------------------------------------------------------------------------------- data
class TokenStore:
    """Flat tokens ``(T, L)`` of every frame and, per window start, the motion-prompt features
    ``(T - context + 1, P, FEATURES)`` of the ``context`` frames from there."""

    def __init__(self, tokens: dict[int, np.ndarray], prompts: dict[int, np.ndarray] | None):
        self.tokens, self.prompts = tokens, prompts

    @classmethod
    @torch.no_grad()
    def build(
        cls, store: EpisodeStore, tokenizer, episodes, context: int, cfg: SampoConfig,
        batch: int = 256, progress: bool = True,
    ) -> TokenStore:  # fmt: skip
        tokens, prompts = {}, {} if cfg.motion_prompts else None
        for ep in tqdm(sorted(set(episodes)), desc="tokenise", disable=not progress):
            frames = store.episode(ep).frames
            flat, gray = [], []
            for i in range(0, len(frames), batch):
                maps = tokenizer.encode_indices(np.ascontiguousarray(frames[i : i + batch]))
                flat.append(flatten_tokens(maps).cpu())
                if prompts is not None:
                    gray.append(to_gray(decode_frames(tokenizer, tokenizer.embed_indices(maps))))
            tokens[ep] = torch.cat(flat).numpy().astype(np.int32)
            if prompts is not None:
                g = np.concatenate(gray)
                flows = episode_flows(g, cfg.motion_flow)
                h, w = g.shape[1:]
                prompts[ep] = np.stack([
                    prompt_features(
                        trajectories(flows[s : s + context - 1], cfg.motion_grid, h, w),
                        cfg.motion_points, h, w,
                    )
                    for s in range(max(0, len(g) - context + 1))
                ]) if len(g) >= context else np.zeros((0,), np.float32)  # fmt: skip
        return cls(tokens, prompts)


class SampoWindows(Dataset):
    """``WindowDataset`` items (actions, masks, ...) plus ``tokens (L_win, L)`` and ``motion``."""

    def __init__(self, windows: WindowDataset, tokens: TokenStore) -> None:
        self.windows, self.store = windows, tokens

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        item = self.windows[i]
        ep, start = item["episode"], item["start"]
        item["tokens"] = torch.from_numpy(
            self.store.tokens[ep][start : start + self.windows.length].astype(np.int64)
        )
        if self.store.prompts is not None:
            item["motion"] = torch.from_numpy(self.store.prompts[ep][start])
        return item


class SampoObjective(Objective):
    """The cross-entropy of ``SampoModel.loss`` on a batch of tokenised windows, as the module
    the engine wraps."""

    def __init__(self, model: SampoModel, context: int) -> None:
        super().__init__(model)
        self.context = context

    def forward(self, batch: dict[str, Any], state: StepState):
        m: SampoModel = self.model
        return m.loss(batch["tokens"], batch.get("actions"), batch.get("motion"), self.context)


# ---------------------------------------------------------------------------------- training
def train_sampo(
    data: str | Path,
    out: str | Path,
    tokenizer: str | Path,
    cfg: SampoTrainConfig | None = None,
    cache: str | Path | None = None,
    eval_fn=None,
    sample_fn=None,
    progress: bool = True,
) -> TrainResult:
    """Train the SAMPO baseline on the store ``data`` with the frozen VQ tokenizer at
    ``tokenizer``; returns the engine's result, the model is saved in ``out/model``. ``cache``
    (a latent cache) is not needed: the run tokenises the frames itself."""
    cfg = cfg or SampoTrainConfig()
    store = EpisodeStore.open(data)
    tok = load_vq_tokenizer(tokenizer)
    if cache is not None:
        print(f"[train] model.family=sampo tokenises the frames itself; {cache} is not used")
    cfg = replace(cfg, model=fit_sampo_config(cfg.model, tok, store))
    cfg.validate()
    d = cfg.data
    windows = WindowDataset(
        store, d.split, d.context, d.horizon, stride=d.stride, load_frames=False
    )
    if len(windows) == 0:
        raise ValueError(
            f"{data}: no training window of {d.context + d.horizon} frames in split {d.split!r}"
        )
    tokens = TokenStore.build(store, tok, store.episode_ids(d.split), d.context, cfg.model,
                              progress=progress and cfg.train.progress)  # fmt: skip
    from sampo.world.checks import held_out_callbacks

    eval_fn, sample_fn = held_out_callbacks(store, tok, data, d, cfg.train.seed, eval_fn, sample_fn)
    torch.manual_seed(cfg.train.seed)
    model = SampoModel(cfg.model)
    model.codebook.copy_from(tok)
    attach_tokenizer(model, Path(tokenizer))  # decoded context frames for the motion prompts
    trainer = Trainer(
        SampoObjective(model, d.context),
        SampoWindows(windows, tokens),
        out,
        cfg.train,
        eval_fn=eval_fn,
        sample_fn=sample_fn,
        extra_config={
            "model": asdict(cfg.model),
            "data": {**asdict(d), "dir": str(Path(data).resolve())},
            "tokenizer": str(Path(tokenizer).resolve()),
        },
        same_config=True,  # a resume under other settings is refused
    )
    result = trainer.fit()
    save_final_model(trainer, result, out, SampoModel, cfg.model, tok, store)  # codebook too
    return result
