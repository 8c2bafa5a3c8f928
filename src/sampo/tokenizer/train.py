"""``sampo train-tokenizer``: fit the tokenizer E / D (paper section III-B) on an episode store.

Objective (``TokenizerObjective``): edge-weighted L1 + MSE reconstruction, a light KL on the
posterior of f^0, and LPIPS when its weights are installed (``sampo setup-metrics``) and
``lpips_weight > 0``. The optimisation runs in the generic training engine (``sampo.engine.
Trainer``, shared with ``sampo train``, configured by the same ``train.*`` keys) on single frames
of the train split: AdamW, one-cycle schedule (linear warm-up over ``train.warmup_frac`` of the
steps, cosine decay to ``train.min_lr_ratio``), bf16 autocast where the hardware supports it, a
wall-clock ``train.time_budget_minutes`` that the LR decay completes within, checkpoints and
exact resume, SIGINT / SIGTERM handling, a NaN guard and multi-process training through
Accelerate. Afterwards the latent normalisation statistics are measured, the tokenizer is saved,
and it is evaluated on every held-out frame.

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
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import torch
import yaml
from tqdm import tqdm

from sampo.core.config import ConfigError, load_config
from sampo.core.io import atomic_write_json, read_json
from sampo.core.lock import locks_dir
from sampo.core.outdir import check_run_dir
from sampo.engine import checkpoint as ckpt
from sampo.engine.config import TrainConfig
from sampo.engine.logger import RunLogger
from sampo.engine.rundir import has_checkpoint
from sampo.engine.state import StepHook, TrainResult
from sampo.engine.trainer import Trainer
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerTrainConfig, migrate_stored
from sampo.tokenizer.objective import TokenizerObjective, lpips_network, training_background
from sampo.tokenizer.run_data import FrameDataset, RunData, evaluate, measure_latent_stats
from sampo.tokenizer.vq import VQObjective, VQTokenizer, build_tokenizer, codebook_report
from sampo.tokenizer.vq_config import model_kind

TOKENIZER_DIR = "tokenizer"
# Settings of one invocation, not of the run: a resume may change them.
PER_INVOCATION = (
    "device", "train.num_threads", "train.progress", "train.resume", "train.max_minutes"
)  # fmt: skip


class TrainingInterrupted(KeyboardInterrupt):
    """The run stopped before its end (SIGINT / SIGTERM, or a hook's ``request_stop``) after
    writing a checkpoint; rerunning the same call resumes it. ``result`` is the engine's summary."""

    def __init__(self, message: str, result: TrainResult) -> None:
        super().__init__(message)
        self.result = result


def train_config(cfg: TokenizerTrainConfig, progress: bool = True) -> TrainConfig:
    """The engine's ``TrainConfig`` of a tokenizer run: ``cfg.train``, with the progress bar of
    this invocation and the CPU when ``device=cpu``."""
    return replace(cfg.train, progress=progress, cpu=cfg.train.cpu or cfg.device == "cpu")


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


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _comparable(section: dict[str, Any], cls: type = TokenizerTrainConfig) -> dict[str, Any]:
    """A stored or current tokenizer section, flattened, as it reads back from YAML, read as
    ``cls`` (the continuous tokenizer's config, or the VQ one's: ``model.kind=vq``)."""
    cfg = load_config(cls, base=migrate_stored(section))
    return _flatten(yaml.safe_load(yaml.safe_dump(asdict(cfg))))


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
    if not (results or has_checkpoint(out)):
        return None  # nothing to resume: a new run (config.yaml and log.jsonl are rewritten)
    path = out / "config.yaml"
    stored = yaml.safe_load(path.read_text()) if path.exists() else None
    if not isinstance(stored, dict) or not isinstance(stored.get("tokenizer"), dict):
        raise ValueError(
            f"{out}: holds a run without a tokenizer config in {path.name}; choose another --out"
        )
    kind_before = model_kind(stored["tokenizer"]) or "continuous"
    kind_now = getattr(cfg.model, "kind", "continuous")
    if kind_before != kind_now:
        raise ValueError(
            f"{path}: tokenizer.model.kind: the run in this directory is a {kind_before} "
            f"tokenizer, this one is {kind_now}; choose another --out"
        )
    try:
        before = _comparable(stored["tokenizer"], type(cfg))
    except ConfigError as exc:
        raise ValueError(f"{path}: section 'tokenizer' does not read as a config: {exc}") from None
    now = _comparable(asdict(cfg), type(cfg))
    changed = [
        f"{k}: {before.get(k)!r} -> {now.get(k)!r}"
        for k in sorted(set(before) | set(now))
        if k not in PER_INVOCATION and before.get(k) != now.get(k)
    ]
    if changed:
        raise ValueError(
            f"{out}: the run in this directory used another config ({'; '.join(changed)}); "
            "choose another --out or use the same preset and overrides (a run is resumed, not "
            "extended: to train longer, start a new --out with the larger train.steps)"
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
    out = Path(out_dir)
    data = RunData.open(data_dir)
    data.check_images(cfg, Path(data_dir) / "meta.json")
    done = _finished_run(out, cfg, data.fingerprint)
    if done is not None:
        return done
    _select_device(cfg.device)

    def say(msg: str) -> None:
        (tqdm.write if progress else print)(msg)

    eval_idx = data.held.spread(cfg.eval_frames)
    every, steps = cfg.train.eval_every, cfg.train.steps

    def eval_fn(model: Tokenizer, step: int) -> dict[str, float]:
        # periodic checks only: the run ends with the full held-out evaluation below
        if not every or step % every or step >= steps:
            return {}
        with torch.autocast(model.device.type, enabled=False):  # fp32, as the final one
            m = evaluate(model, data.held, eval_idx)
        held = f"held-out ({data.held_split})"
        say(f"step {step}: {held} PSNR {m['psnr']:.2f} dB  SSIM {m['ssim']:.4f}")
        return m

    lpips_net = lpips_network(cfg, say)
    torch.manual_seed(cfg.train.seed)
    model = build_tokenizer(cfg.model)  # continuous, or the VQ tokenizer (model.kind=vq)
    objective = (VQObjective if isinstance(model, VQTokenizer) else TokenizerObjective)(
        model, cfg, lpips_net, training_background(cfg, data.train)
    )
    world = int(os.environ.get("WORLD_SIZE", "1"))
    trainer = Trainer(
        objective,
        FrameDataset(data.train, min_len=cfg.train.batch_size * world),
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
            f"train.time_budget_minutes={cfg.train.time_budget_minutes} reached at step "
            f"{result.step}/{steps}"
        )
    return _finish(out, cfg, trainer.device, result, data, lpips_net is not None, say)


def _finish(
    out: Path,
    cfg: TokenizerTrainConfig,
    device: torch.device,
    result: TrainResult,
    data: RunData,
    lpips_term: bool,
    say: Callable[[str], None],
) -> dict[str, Any]:
    """After training: latent statistics, the saved tokenizer, the full held-out evaluation."""
    model = build_tokenizer(cfg.model)
    # the trained weights (EMA if on), also when fit had no work left
    ckpt.load_weights(model, out / "final", ema=cfg.train.ema)
    model.to(device).eval().requires_grad_(False)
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
        "device": str(device),
        "train_frames": len(data.train),
        "parameters": sum(p.numel() for p in model.parameters()),
        "latent_shape": list(model.latent_shape),
        "scales": list(model.scales),
        "tokenizer_fingerprint": model.fingerprint(),
        "data_fingerprint": data.fingerprint,
        "data_dir": data.data_dir,
    }
    if isinstance(model, VQTokenizer):
        metrics["codebook"] = codebook_report(model, data.held, data.held.spread(len(data.held)))
    log = RunLogger(out, resume_step=result.step, tensorboard=False)
    log.log(result.step, metrics, kind="final")
    log.close()
    atomic_write_json(out / "metrics.json", metrics)
    say(
        f"held-out ({data.held_split}, {len(data.held)} frames): PSNR {metrics['psnr']:.2f} dB  "
        f"SSIM {metrics['ssim']:.4f}  ({train_seconds / 60:.1f} min, {result.step} steps)"
    )
    return metrics
