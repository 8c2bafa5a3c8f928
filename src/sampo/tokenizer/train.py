"""``sampo train-tokenizer``: fit the tokenizer E / D (paper section III-B) on an episode store.

Objective (``make_loss_fn``): edge-weighted L1 + MSE reconstruction, a light KL on the posterior of
f^0, and LPIPS when its weights are installed (``sampo setup-metrics``) and ``lpips_weight > 0``.
The optimisation runs in the generic training engine (``sampo.engine.Trainer``, shared with
``sampo train``) on single frames of the train split: AdamW, one-cycle schedule (linear warm-up,
cosine decay to ``min_lr_ratio``; ``train_config`` maps a ``TokenizerTrainConfig`` onto the
engine's ``TrainConfig``), bf16 autocast where the hardware supports it, a wall-clock
``time_budget_minutes`` that the LR decay completes within, checkpoints and exact resume, SIGINT /
SIGTERM handling, a NaN guard and multi-process training. Afterwards the latent normalisation
statistics are measured, the tokenizer is saved, and it is evaluated on every held-out frame.

A run directory holds the engine's files and the tokenizer's results::

    OUT/config.yaml            train (the engine's TrainConfig), tokenizer (this run's
                               TokenizerTrainConfig, usable as a preset), data (fingerprint)
    OUT/log.jsonl              kind train (loss, rec, kl[, lpips], lr, ...) every log_every steps,
                               eval (held-out psnr, ssim) every eval_every steps, final (metrics)
    OUT/tensorboard/           the same scalars
    OUT/checkpoints/step_*/    the engine's checkpoints; a rerun resumes from the newest valid one
    OUT/final/                 the engine's end-of-training state
    OUT/tokenizer/             the frozen tokenizer (``Tokenizer.from_pretrained(OUT)``)
    OUT/metrics.json           held-out PSNR / SSIM, training time, steps, fingerprints (while the
                               run is unfinished: the engine's run summary)
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from torch.utils.data import Dataset
from tqdm import tqdm

from sampo.core.config import ConfigError
from sampo.core.io import atomic_write_json, read_json
from sampo.core.lock import locks_dir
from sampo.core.outdir import check_run_dir
from sampo.engine import checkpoint as ckpt
from sampo.engine.config import TrainConfig
from sampo.engine.logger import RunLogger
from sampo.engine.state import StepHook, StepState, TrainResult
from sampo.engine.trainer import Trainer
from sampo.metrics.frames import psnr, ssim
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerTrainConfig
from sampo.tokenizer.frames import FrameSource
from sampo.tokenizer.losses import background_frame, kl_loss, reconstruction_loss

TOKENIZER_DIR = "tokenizer"
# Settings of one invocation, not of the run: a resume may change them.
PER_INVOCATION = ("device", "num_threads")


class TrainingInterrupted(KeyboardInterrupt):
    """The run stopped before its end (SIGINT / SIGTERM, or a hook's ``request_stop``) after
    writing a checkpoint; rerunning the same call resumes it. ``result`` is the engine's summary."""

    def __init__(self, message: str, result: TrainResult) -> None:
        super().__init__(message)
        self.result = result


# ---------------------------------------------------------------------------------- helpers
def to_float(frames: np.ndarray, device: torch.device) -> torch.Tensor:
    """uint8 ``(N, H, W, 3)`` -> float ``(N, 3, H, W)`` in [0, 1] on ``device``."""
    return torch.from_numpy(frames).to(device).permute(0, 3, 1, 2).float().div_(255.0)


class FrameDataset(Dataset):
    """Map-style dataset of single uint8 frames ``(H, W, 3)`` of a ``FrameSource``.

    With fewer frames than ``min_len`` (one global batch), the frames are repeated so that an
    epoch holds at least one batch.
    """

    def __init__(self, source: FrameSource, min_len: int = 1) -> None:
        if len(source) == 0:
            raise ValueError("FrameDataset: the split has no frames")
        self.source = source
        self.repeats = -(-max(1, min_len) // len(source))

    def __len__(self) -> int:
        return len(self.source) * self.repeats

    def __getitem__(self, i: int) -> torch.Tensor:
        return self.__getitems__([i])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[torch.Tensor]:
        """A whole batch in one read (the DataLoader calls this when it exists)."""
        frames = self.source.get(np.asarray(indices, dtype=np.int64) % len(self.source))
        return list(torch.from_numpy(frames).unbind(0))


def _lpips_model(cfg: TokenizerTrainConfig, say) -> torch.nn.Module | None:
    """The frozen LPIPS network if wanted and installed, else None (with a printed note)."""
    if cfg.lpips_weight <= 0:
        return None
    try:
        from sampo.metrics.lpips import get_lpips_model

        return get_lpips_model("alex")
    except (ImportError, FileNotFoundError, OSError, ValueError) as exc:
        say(f"note: LPIPS term disabled (lpips_weight -> 0): {exc}; run `sampo setup-metrics`")
        return None


def make_loss_fn(
    cfg: TokenizerTrainConfig,
    lpips_net: torch.nn.Module | None = None,
    background: torch.Tensor | None = None,
):
    """``loss_fn(model, batch, state)`` for the engine on a batch of uint8 frames ``(B, H, W, 3)``.

    Trains E / D of eq. (1) (the paper gives no objective for them): L1 + MSE reconstruction,
    weighted up on edges and (given the static ``background`` (3, H, W)) on the moving foreground,
    + kl_weight * KL(q(f^0 | x) || N(0, I)) [+ lpips_weight * LPIPS]; the terms rec, kl [, lpips]
    are logged. The encoder / decoder run under the engine's autocast, the loss terms in fp32.
    """

    def loss_fn(model: Tokenizer, batch: torch.Tensor, state: StepState):
        x = batch.permute(0, 3, 1, 2).float().div_(255.0)  # (B, 3, H, W) in [0, 1]
        recon, mean, logvar = model(x)
        with torch.autocast(x.device.type, enabled=False):
            rec = reconstruction_loss(
                recon, x, cfg.l1_weight, cfg.mse_weight, cfg.edge_weight,
                background=None if background is None else background.to(x.device),
                foreground_weight=cfg.foreground_weight,
            )  # fmt: skip
            kl = kl_loss(mean, logvar)
        loss = rec + cfg.model.kl_weight * kl
        terms = {"rec": rec.detach(), "kl": kl.detach()}
        if lpips_net is not None:
            lp = lpips_net(recon.float() * 2 - 1, x * 2 - 1).mean().float()
            loss = loss + cfg.lpips_weight * lp
            terms["lpips"] = lp.detach()
        return loss, terms

    return loss_fn


def train_config(cfg: TokenizerTrainConfig, progress: bool = True) -> TrainConfig:
    """The engine's ``TrainConfig`` of a tokenizer run: one cycle of ``steps`` updates, warm-up
    ``warmup_frac * steps``, cosine to ``lr * min_lr_ratio``, no EMA, no gradient accumulation."""
    return TrainConfig(
        steps=cfg.steps,
        batch_size=cfg.batch_size,
        lr=cfg.lr,
        betas=list(cfg.betas),
        weight_decay=cfg.weight_decay,
        warmup_steps=round(cfg.warmup_frac * cfg.steps),
        min_lr_ratio=cfg.min_lr_ratio,
        grad_clip=cfg.grad_clip,
        precision="auto" if cfg.bf16 else "fp32",
        seed=cfg.seed,
        ckpt_every=cfg.checkpoint_every,
        keep_last=cfg.keep_last,
        log_every=cfg.log_every,
        eval_every=cfg.eval_every,
        resume="auto",
        time_budget_minutes=cfg.time_budget_minutes,
        cpu=cfg.device == "cpu",
        progress=progress,
        tensorboard=cfg.tensorboard,
    )


def _select_device(name: str) -> None:
    """Check ``cfg.device`` (the engine places the model: a GPU if visible, unless 'cpu')."""
    if name in ("auto", "cpu"):
        return
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"tokenizer.device: {name!r} but no CUDA device is available")
        if ":" in name:
            torch.cuda.set_device(torch.device(name))
        return
    raise ConfigError(f"tokenizer.device: must be auto, cpu, cuda or cuda:N, got {name!r}")


@torch.no_grad()
def evaluate(
    model: Tokenizer, source: FrameSource, indices: np.ndarray, batch: int = 256
) -> dict[str, float]:
    """Held-out reconstruction through the public interface: mean PSNR (dB) and SSIM per frame."""
    was_training = model.training
    model.eval()
    ps, ss = [], []
    for i in range(0, len(indices), batch):
        x = to_float(source.get(indices[i : i + batch]), model.device)  # (N, 3, H, W)
        r = model.decode(model.encode(x))
        ps.append(psnr(r, x))
        ss.append(ssim(r, x))
    model.train(was_training)
    return {"psnr": torch.cat(ps).mean().item(), "ssim": torch.cat(ss).mean().item()}


@torch.no_grad()
def measure_latent_stats(model: Tokenizer, source: FrameSource, n: int, batch: int = 256) -> None:
    """Set the per-channel normalisation statistics of f^0 from ``n`` training frames."""
    model.eval()
    idx = source.spread(n)
    raw = [
        model.moments(to_float(source.get(idx[i : i + batch]), model.device))[0]
        for i in range(0, len(idx), batch)
    ]
    model.set_latent_stats(torch.cat(raw))


def _background(cfg: TokenizerTrainConfig, source: FrameSource) -> torch.Tensor | None:
    """The static background of the training frames (per-pixel median of a spread sample), for
    the foreground term of the loss; None when that term is off."""
    if cfg.foreground_weight <= 0:
        return None
    idx = source.spread(min(len(source), cfg.stats_frames))
    return background_frame(to_float(source.get(idx), torch.device("cpu")))


@dataclass
class _RunData:
    """The frames a run trains on and is evaluated on."""

    train: FrameSource
    held: FrameSource
    held_split: str  # val | test | train (no held-out episodes)
    fingerprint: str
    data_dir: str  # resolved

    @classmethod
    def open(cls, data_dir: str | Path) -> _RunData:
        from sampo.data.store import EpisodeStore

        store = EpisodeStore.open(data_dir)
        train_ids, held_ids, held_split = _splits(store)
        return cls(
            FrameSource(store, train_ids),
            FrameSource(store, held_ids),
            held_split,
            store.fingerprint(),
            str(Path(data_dir).resolve()),
        )


def _splits(store) -> tuple[list[int], list[int], str]:
    train = store.episode_ids("train")
    if not train:
        raise ValueError(f"{store.root / 'meta.json'}: field 'splits': the train split is empty")
    for name in ("val", "test"):
        held = store.episode_ids(name) if name in store.meta.splits else []
        if held:
            return train, held, name
    return train, train, "train"  # no held-out episodes: evaluation falls back to training frames


def _check_images(cfg: TokenizerTrainConfig, shape: tuple[int, ...], where: Path) -> None:
    size = cfg.model.image_size
    if tuple(shape) != (size, size, 3):
        raise ConfigError(
            f"{where}: frames are {tuple(shape)} but tokenizer.model.image_size is {size}; "
            f"frames must be square (override model.image_size=<side>)"
        )


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _finished_run(out: Path, cfg: TokenizerTrainConfig, data_fp: str) -> dict[str, Any] | None:
    """The metrics of a finished run of this config in ``out``; None when there is none (a new
    run, or one to resume). Raises ValueError when ``out`` holds a run of another config, of
    other data, or of another kind."""
    if (out / "checkpoints" / "last.pt").exists():
        raise ValueError(
            f"{out}: holds a tokenizer run of an older sampo (checkpoints/last.pt), which this "
            "version cannot resume; choose another --out"
        )
    results = (out / "metrics.json").exists() or (out / TOKENIZER_DIR).exists()
    started = bool(ckpt.list_checkpoints(out / "checkpoints")) or (out / "final").is_dir()
    if not (results or started):
        return None  # nothing to resume: a new run (config.yaml and log.jsonl are rewritten)
    path = out / "config.yaml"
    stored = yaml.safe_load(path.read_text()) if path.exists() else None
    if not isinstance(stored, dict) or not isinstance(stored.get("tokenizer"), dict):
        raise ValueError(
            f"{out}: holds a run without a tokenizer config in {path.name}; choose another --out"
        )
    before = _flatten(stored["tokenizer"])
    now = _flatten(yaml.safe_load(yaml.safe_dump(asdict(cfg))))  # as it reads back from YAML
    changed = [
        f"{k}: {before.get(k)!r} -> {now.get(k)!r}"
        for k in sorted(set(before) | set(now))
        if k not in PER_INVOCATION and before.get(k) != now.get(k)
    ]
    if changed:
        raise ValueError(
            f"{out}: the run in this directory used another config ({'; '.join(changed)}); "
            "choose another --out or use the same preset and overrides"
        )
    if (stored.get("data") or {}).get("fingerprint") != data_fp:
        raise ValueError(f"{out}: the run in this directory was trained on other data")
    if (out / "metrics.json").exists() and (out / TOKENIZER_DIR).is_dir():
        metrics = read_json(out / "metrics.json", "tokenizer metrics")
        if "tokenizer_fingerprint" in metrics:
            return metrics
    return None


# ---------------------------------------------------------------------------------- training
@locks_dir("out_dir", "sampo train-tokenizer", check=check_run_dir)
def train_tokenizer(
    data_dir: str | Path,
    out_dir: str | Path,
    cfg: TokenizerTrainConfig | None = None,
    progress: bool = True,
    on_step: StepHook | None = None,
) -> dict[str, Any]:
    """Train a tokenizer on the store at ``data_dir`` into ``out_dir``; returns the metrics.

    Rerunning with the same config resumes from the newest checkpoint (or returns the finished
    run's metrics); a different config in the same directory is refused. A run stopped early
    (SIGINT, SIGTERM, or ``trainer.request_stop()`` from the ``on_step(trainer, step, record)``
    hook) raises ``TrainingInterrupted`` after writing its checkpoint. Under several processes,
    only the main one returns the metrics (the others return an empty dict).
    """
    cfg = cfg or TokenizerTrainConfig()
    cfg.validate()
    threads = torch.get_num_threads()
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    try:
        return _train(data_dir, out_dir, cfg, progress, on_step)
    finally:
        torch.set_num_threads(threads)


def _train(
    data_dir: str | Path,
    out_dir: str | Path,
    cfg: TokenizerTrainConfig,
    progress: bool,
    on_step: StepHook | None,
) -> dict[str, Any]:
    out = Path(out_dir)
    data = _RunData.open(data_dir)
    _check_images(cfg, data.train.image_shape, Path(data_dir) / "meta.json")
    done = _finished_run(out, cfg, data.fingerprint)
    if done is not None:
        return done
    _select_device(cfg.device)

    def say(msg: str) -> None:
        (tqdm.write if progress else print)(msg)

    eval_idx = data.held.spread(cfg.eval_frames)

    def eval_fn(model: Tokenizer, step: int) -> dict[str, float]:
        # periodic checks only: the run ends with the full held-out evaluation below
        if not cfg.eval_every or step % cfg.eval_every or step >= cfg.steps:
            return {}
        with torch.autocast(model.device.type, enabled=False):  # fp32, as the final one
            m = evaluate(model, data.held, eval_idx)
        held = f"held-out ({data.held_split})"
        say(f"step {step}: {held} PSNR {m['psnr']:.2f} dB  SSIM {m['ssim']:.4f}")
        return m

    lpips_net = _lpips_model(cfg, say)
    torch.manual_seed(cfg.seed)
    model = Tokenizer(cfg.model)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    trainer = Trainer(
        model,
        make_loss_fn(cfg, lpips_net, _background(cfg, data.train)),
        FrameDataset(data.train, min_len=cfg.batch_size * world),
        out,
        train_config(cfg, progress),
        eval_fn=eval_fn,
        on_step=on_step,
        extra_config={
            "tokenizer": asdict(cfg),
            "data": {
                "dir": data.data_dir,
                "fingerprint": data.fingerprint,
                "train_frames": len(data.train),
                "eval_split": data.held_split,
            },
        },
    )
    if lpips_net is not None:
        lpips_net.to(trainer.device)
    result = trainer.fit()
    if result.status != "completed":
        raise TrainingInterrupted(
            f"{out}: tokenizer training stopped at step {result.step} ({result.stop_reason}); "
            "its checkpoint is written: rerun the same command to resume",
            result,
        )
    if not trainer.is_main:
        return {}
    if result.time_budget_bound:
        say(
            f"time_budget_minutes={cfg.time_budget_minutes} reached at step "
            f"{result.step}/{cfg.steps}"
        )
    return _finish(out, cfg, trainer, result, data, lpips_net is not None, say)


def _finish(
    out: Path,
    cfg: TokenizerTrainConfig,
    trainer: Trainer,
    result: TrainResult,
    data: _RunData,
    lpips_term: bool,
    say: Callable[[str], None],
) -> dict[str, Any]:
    """After training: latent statistics, the saved tokenizer, the full held-out evaluation."""
    model: Tokenizer = trainer.model
    ckpt.load_weights(model, out / "final")  # the trained weights (also when fit had no work)
    model.to(trainer.device).eval().requires_grad_(False)
    measure_latent_stats(model, data.train, cfg.stats_frames)
    model.save_pretrained(out / TOKENIZER_DIR)
    final = evaluate(model, data.held, data.held.spread(len(data.held)))
    train_seconds = result.wall_time_s
    metrics = {
        "psnr": round(final["psnr"], 4),
        "ssim": round(final["ssim"], 5),
        "eval_split": data.held_split,
        "eval_frames": len(data.held),
        "train_seconds": round(train_seconds, 1),
        "steps": result.step,
        "time_budget_bound": result.time_budget_bound,
        "frames_per_second": round(result.step * result.global_batch / max(train_seconds, 1e-9), 1),
        "bf16": result.precision == "bf16",
        "lpips_term": lpips_term,
        "device": str(trainer.device),
        "train_frames": len(data.train),
        "parameters": sum(p.numel() for p in model.parameters()),
        "latent_shape": list(model.latent_shape),
        "scales": list(model.scales),
        "tokenizer_fingerprint": model.fingerprint(),
        "data_fingerprint": data.fingerprint,
        "data_dir": data.data_dir,
    }
    log = RunLogger(out, resume_step=result.step, tensorboard=False)
    log.log(result.step, metrics, kind="final")
    log.close()
    atomic_write_json(out / "metrics.json", metrics)
    say(
        f"held-out ({data.held_split}, {len(data.held)} frames): PSNR {metrics['psnr']:.2f} dB  "
        f"SSIM {metrics['ssim']:.4f}  ({train_seconds / 60:.1f} min, {result.step} steps)"
    )
    return metrics
