"""The SAMPO row of a comparison (``sampo reproduce table5``): the conference baseline trained and
evaluated on the same data, tokenizer budget and world-model budget as the SAMPO++ rows.

- :func:`train_vq_tokenizer`: the preset's ``tokenizer`` section (the continuous tokenizer's
  architecture, steps and wall-clock budget) with ``model.kind=vq``, trained once into a
  directory and shared by every seed (rerunning returns the finished run or resumes it);
  :func:`tokenizer_budget` reads that budget off a trained continuous tokenizer, so that a
  comparison on an existing run (``table5 --from RUN``) gives both tokenizers the same one (the
  steps it really took, without a clock, when its wall-clock budget stopped it early);
- :func:`run_sampo_baseline`: one seed: ``sampo train ... model.family=sampo`` under the
  preset's ``train`` / ``data`` sections and the world-model budget, then ``sampo eval`` on the
  held-out split; writes ``RUN/result.json`` in the layout of a table5 run (``row``, ``seed``,
  ``steps``, ``train_seconds``, ``seconds``, ``metrics``) and returns it (a finished run is read
  back, not retrained).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sampo.core.io import atomic_write_json, read_json

ROW = "sampo"
DEFAULT_METRICS = ("fvd", "psnr", "ssim", "lpips", "aa_cos", "cf_acc", "noop_res", "drift_100")
BUDGET_KEYS = ("steps", "batch_size", "time_budget_minutes")


def tokenizer_budget(tokenizer_run: str | Path) -> list[str]:
    """The training budget of a finished ``sampo train-tokenizer`` run (its ``config.yaml``:
    ``tokenizer.train.steps``, ``batch_size``, ``time_budget_minutes``) as ``train.*`` overrides
    for :func:`train_vq_tokenizer`."""
    import yaml

    path = Path(tokenizer_run) / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (a `sampo train-tokenizer` run directory?)")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None
    tok = (doc or {}).get("tokenizer") if isinstance(doc, dict) else None
    train = tok.get("train") if isinstance(tok, dict) else None
    if train is None and isinstance(tok, dict) and "steps" in tok:
        train = tok  # a run of an older sampo: the budget keys sat in the tokenizer section
    if not isinstance(train, dict):
        raise ValueError(f"{path}: no tokenizer.train section")
    budget = {}
    for key in BUDGET_KEYS:
        value = train.get(key)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or value < 0:
            raise ValueError(f"{path}: tokenizer.train.{key} must be a number >= 0, got {value!r}")
        budget[key] = value
    # A run that its wall clock stopped early (metrics.json: time_budget_bound) took fewer steps
    # than planned; the VQ tokenizer then gets those same optimiser steps without a clock, so
    # the two tokenizers have the same budget in steps whatever the load of the machine
    done = Path(tokenizer_run) / "metrics.json"
    if done.is_file():
        metrics = read_json(done, "tokenizer metrics")
        steps = metrics.get("steps")
        if metrics.get("time_budget_bound") and isinstance(steps, int) and steps > 0:
            budget.update(steps=steps, time_budget_minutes=0)
    return [f"train.{key}={value}" for key, value in budget.items()]


def train_vq_tokenizer(
    data: str | Path,
    out: str | Path,
    preset: str = "pusht-quick",
    budget_minutes: float | None = None,
    overrides: Sequence[str] = (),
    progress: bool = True,
) -> Path:
    """Train (or finish, or find) the VQ tokenizer of the SAMPO row in ``out``; returns ``out``.
    ``budget_minutes`` replaces the preset's ``train.time_budget_minutes`` (None: the preset's, the
    same as the continuous tokenizer's)."""
    from sampo.tokenizer.train import train_tokenizer
    from sampo.tokenizer.vq_config import load_tokenizer_config

    over = ["model.kind=vq", *overrides]
    if budget_minutes is not None:
        over.append(f"train.time_budget_minutes={budget_minutes}")
    cfg = load_tokenizer_config(preset, over)
    train_tokenizer(data, out, cfg, progress=progress)
    return Path(out)


def run_sampo_baseline(
    data: str | Path,
    tokenizer: str | Path,
    run: str | Path,
    *,
    preset: str = "pusht-quick",
    budget_minutes: float | None = None,
    seed: int = 0,
    protocol: str = "pusht",
    eval_overrides: Sequence[str] = (),
    world_overrides: Sequence[str] = (),
    metric_keys: Sequence[str] = DEFAULT_METRICS,
) -> dict[str, Any]:
    """Train and evaluate one seed of the SAMPO baseline with the VQ tokenizer ``tokenizer``
    into ``run`` (``world/``, ``eval/``, ``result.json``); see the module docstring."""
    from sampo.evaluation.evaluate import EvalOptions, evaluate
    from sampo.world.train import load_world_config, train_world_model

    run = Path(run)
    if (run / "result.json").exists():
        return read_json(run / "result.json", "SAMPO baseline result")
    t0 = time.time()
    over = ["model.family=sampo", f"train.seed={seed}", *world_overrides]
    if budget_minutes is not None:
        over.append(f"train.time_budget_minutes={budget_minutes}")
    cfg = load_world_config(preset, over)
    cfg.train.progress = False
    res = train_world_model(data, run / "world", tokenizer, cfg)
    if res.status != "completed":
        raise RuntimeError(f"{run}: training ended as {res.status!r} at step {res.step}")
    metrics = evaluate(run / "world", data, protocol, run / "eval", overrides=list(eval_overrides),
                       options=EvalOptions(progress=False, figures=False))  # fmt: skip
    result = {
        "row": ROW,
        "seed": seed,
        "steps": res.step,
        "train_seconds": res.train_time_s,
        "seconds": round(time.time() - t0, 1),
        "metrics": {k: metrics.get(k) for k in metric_keys},
        "notes": {k: v for k, v in metrics.get("notes", {}).items() if k in metric_keys},
        "tokenizer": str(Path(tokenizer).resolve()),
    }
    atomic_write_json(run / "result.json", result)
    return result
