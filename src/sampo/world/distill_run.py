"""``sampo distill``: train a few-step student of a world model's sampler (``sampo.world.distill``)
on an episode store, with the engine's checkpoints, resume, time budget and held-out checks."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from sampo.core.config import ConfigError, load_config, read_preset
from sampo.core.io import atomic_write_json, state_fingerprint
from sampo.core.lock import locks_dir
from sampo.core.outdir import check_run_dir
from sampo.data.store import EpisodeStore
from sampo.data.windows import WindowDataset
from sampo.engine.config import TrainConfig
from sampo.engine.objective import Objective
from sampo.engine.state import StepState, TrainResult
from sampo.engine.trainer import Trainer
from sampo.tokenizer.frames import check_store_fits
from sampo.tokenizer.pyramid import build_pyramid
from sampo.world.distill import DISTILLED_FILE, DistillConfig, distill_loss, make_student
from sampo.world.persist import load_pretrained, load_tokenizer, model_dir
from sampo.world.train import DataConfig, open_cache, save_final_model, window_latents
from sampo.world.world_model import WorldModel


@dataclass
class DistillRunConfig:
    distill: DistillConfig = field(default_factory=DistillConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    data: DataConfig = field(default_factory=DataConfig)

    def validate(self) -> None:
        self.distill.validate()
        self.train.validate()
        if self.data.context < 1 or self.data.horizon < 1:
            raise ConfigError("data.context and data.horizon must be >= 1")


SECTIONS = ("distill", "train", "data")


def load_distill_config(preset: str | None, overrides: list[str] | None = None) -> DistillRunConfig:
    """The ``distill``, ``train`` and ``data`` sections of a preset (default ``distill``), then
    ``section.key=value`` overrides (``distill.steps=2``, ``train.steps=500``)."""
    raw = read_preset(preset or "distill")
    base = {k: raw[k] for k in SECTIONS if raw.get(k) is not None}
    if not base:
        raise ConfigError(f"preset {preset!r} has none of the sections {SECTIONS}")
    for item in overrides or []:
        if item.split("=", 1)[0].split(".", 1)[0] not in SECTIONS:
            raise ConfigError(f"override {item!r}: keys start with one of {SECTIONS}")
    return load_config(DistillRunConfig, base=base, overrides=overrides)


class DistillObjective(Objective):
    """``L_distill`` on a batch of windows: the trained ``student`` (``model``) and the frozen
    ``teacher`` and tokenizer."""

    frozen = ("teacher", "tokenizer")

    def __init__(self, student: WorldModel, teacher: WorldModel, tokenizer, cfg: DistillConfig):
        super().__init__(student)
        self.teacher, self.tokenizer, self.cfg = teacher, tokenizer, cfg

    def forward(self, batch: dict[str, Any], state: StepState):
        pyramid = build_pyramid(
            window_latents(batch, self.tokenizer), list(self.teacher.cfg.scales)
        )
        return distill_loss(self.model, self.teacher, pyramid, batch.get("actions"), self.cfg)


@locks_dir("out", "sampo distill", check=check_run_dir)
def distill_world_model(
    teacher: str | Path,
    data: str | Path,
    out: str | Path,
    cfg: DistillRunConfig | None = None,
    cache: str | Path | None = None,
) -> TrainResult:
    """Distil the sampler of the world model at ``teacher`` into ``cfg.distill.steps`` Euler
    steps per scale on the store ``data`` (``cache``: its latent cache for the teacher's
    tokenizer). Resumes from ``out``'s last checkpoint; the student is saved in ``out/model``."""
    cfg = cfg or DistillRunConfig()
    cfg.validate()
    src = model_dir(teacher)
    teacher_model = load_pretrained(src)
    if not isinstance(teacher_model, WorldModel):
        raise ValueError(f"{src}: only a SAMPO++ world model has a flow sampler to distil")
    teacher_model.eval().requires_grad_(False)
    cfg.distill.validate(teacher_model.cfg.num_scales)
    tok = load_tokenizer(src)
    tok.eval().requires_grad_(False)
    store = EpisodeStore.open(data)
    check_store_fits(tok, store)
    if store.meta.action_free != (not teacher_model.cfg.action_conditioned):
        raise ValueError(f"{data}: its actions do not match the model at {src}")
    latents = open_cache(cache, tok, store)
    d = cfg.data
    dataset = WindowDataset(
        store, d.split, d.context, d.horizon, stride=d.stride,
        latents=latents, load_frames=latents is None,
    )  # fmt: skip
    if len(dataset) == 0:
        raise ValueError(f"{data}: no window of {d.context + d.horizon} frames in {d.split!r}")
    from sampo.world.checks import held_out_callbacks

    eval_fn, _ = held_out_callbacks(
        store, tok, data, replace(d, sample_clips=0), cfg.train.seed, None, None, latents
    )
    torch.manual_seed(cfg.train.seed)
    student = make_student(teacher_model, cfg.distill.steps)
    record = {
        "teacher": str(src.resolve()),
        "teacher_fingerprint": state_fingerprint(
            asdict(teacher_model.cfg), teacher_model.state_dict()
        ),
        "teacher_steps": list(cfg.distill.teacher_steps) or list(teacher_model.cfg.ode_steps),
        "steps": cfg.distill.steps,
        "swap": cfg.distill.swap,
    }
    trainer = Trainer(
        DistillObjective(student, teacher_model, tok, cfg.distill),
        dataset,
        out,
        cfg.train,
        eval_fn=eval_fn,
        extra_config={
            "distill": {**asdict(cfg.distill), **record},
            "model": asdict(student.cfg),
            "data": {
                **asdict(d),
                "dir": str(Path(data).resolve()),
                "cache": None if cache is None else str(Path(cache).resolve()),
            },
        },
        same_config=True,  # a resume under other settings is refused
    )
    result = trainer.fit()
    save_final_model(trainer, result, out, WorldModel, student.cfg, tok)
    if trainer.is_main and result.status == "completed":
        done = {**record, "train_steps": result.step}
        atomic_write_json(Path(out) / "model" / DISTILLED_FILE, done)
    return result
