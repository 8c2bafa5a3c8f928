"""A fine-tuned world model as the shipped model: the facts its card is built from
(:func:`sampo.apps.ship.ship_model`).

A fine-tune is a ``sampo train --init MODEL`` run; its ``config.yaml`` records the resolved
``init``. :func:`finetune_facts` follows that record back, run by run, to the shipped model the
chain started from (a folder with ``card.json``): the card keeps that base model's provenance
(its data, command, commit, tokenizer training) and lists every fine-tuning stage after it (run,
init, steps, seconds). The metrics are those of a ``sampo eval`` of the final run's model, whose
``metrics.json`` must name that model as its checkpoint; ``steer`` adds the summary of
``benchmarks/steer_from_rest.py`` (the imagined agent steered from a standing start, ours).
The tokenizer must be the base model's (its fingerprint is checked): a fine-tune trains the
world model only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sampo.control.pretrained import CARD_FILE
from sampo.core.io import read_json
from sampo.engine.rundir import read_config

MAX_STAGES = 16


def _stage(run: Path) -> dict[str, Any]:
    m = read_json(run / "metrics.json", "training summary")
    if m.get("status") != "completed":
        raise ValueError(f"{run / 'metrics.json'}: field 'status' is {m.get('status')!r}, "
                         "not 'completed' (run unfinished?)")  # fmt: skip
    return {
        "run": str(run),
        "init": read_config(run).get("init"),
        "steps": m.get("step"),
        "train_seconds": m.get("train_time_s"),
        "clips_per_s": m.get("clips_per_s"),
    }


def finetune_chain(run: str | Path) -> tuple[list[dict[str, Any]], dict[str, Any], Path]:
    """(stages oldest first, the base model's card, the base model's folder) of the fine-tune
    ``run``."""
    run, stages = Path(run).resolve(), []
    while True:
        stage = _stage(run)
        stages.append(stage)
        if not stage["init"]:
            raise ValueError(f"{run / 'config.yaml'}: no field 'init': not a fine-tune "
                             "(sampo train --init MODEL)")  # fmt: skip
        init = Path(stage["init"])
        if (init / CARD_FILE).is_file():
            return stages[::-1], read_json(init / CARD_FILE, "model card"), init
        parent = init.parent if init.name == "model" else init
        if not (parent / "metrics.json").is_file() or len(stages) >= MAX_STAGES:
            raise ValueError(
                f"{run / 'config.yaml'}: field 'init' ({init}) is neither a shipped "
                "model (card.json) nor the model of a finished sampo train run"
            )
        run = parent


def finetune_facts(run: str | Path, eval_dir: str | Path,
                   steer: str | Path | None = None) -> dict[str, Any]:  # fmt: skip
    """The facts of :func:`sampo.apps.ship._run_facts`' shape for the fine-tune ``run``,
    evaluated in ``eval_dir``; plus ``finetune`` (base model and stages), ``steer_from_rest``
    and ``data`` (the store the evaluation ran on)."""
    run = Path(run).resolve()
    stages, base, base_dir = finetune_chain(run)
    ev = read_json(Path(eval_dir) / "metrics.json", "evaluation metrics")
    evaluated = ev.get("checkpoint")
    if not evaluated or Path(evaluated).resolve() not in (run, (run / "model").resolve()):
        raise ValueError(f"{Path(eval_dir) / 'metrics.json'}: field 'checkpoint' is "
                         f"{evaluated!r}, not {run / 'model'}")  # fmt: skip
    train, metrics = base.get("training") or {}, base.get("metrics") or {}
    protocol = ev.get("protocol")
    qs = {
        "preset": base.get("preset"),
        "protocol": protocol.get("name") if isinstance(protocol, dict) else protocol,
        "tokenizer": {"steps": train.get("tokenizer_steps"),
                      "train_seconds": train.get("tokenizer_seconds"),
                      "psnr": metrics.get("tokenizer_val_psnr"),
                      "ssim": metrics.get("tokenizer_val_ssim")},
        "world": {"step": (train.get("world_steps") or 0) + sum(s["steps"] or 0 for s in stages),
                  "clips_per_s": stages[-1]["clips_per_s"], "status": "completed"},
        "seconds": (train.get("seconds") or {})
        | {"finetune": round(sum(s["train_seconds"] or 0.0 for s in stages), 1)},
    }  # fmt: skip
    steer_summary = None
    if steer is not None:
        steer_summary = read_json(Path(steer), "steer_from_rest result").get("summary")
        if not isinstance(steer_summary, dict):
            raise ValueError(f"{steer}: missing field 'summary' (not a steer_from_rest result)")
    base_record = {k: base.get(k) for k in ("name", "shipped_at", "command", "commit")} | {
        "fingerprint": (base.get("fingerprint") or {}).get("world_model"),
        "tokenizer_fingerprint": (base.get("fingerprint") or {}).get("tokenizer"),
        "card": str(base_dir / CARD_FILE),
        "world_steps": train.get("world_steps"),
        "eval": metrics.get("eval"),
    }
    return {
        "quickstart": qs,
        "eval": ev,
        "config": read_config(run),
        "tokenizer_config": (base.get("config") or {}).get("tokenizer") or {},
        "finetune": {"base": base_record, "stages": stages},
        "steer_from_rest": steer_summary,
        "data": ev.get("data"),
    }


def ship_finetune(
    run: str | Path,
    eval_dir: str | Path,
    name: str = "pusht",
    data: str | Path | None = None,
    steer: str | Path | None = None,
    dest_root: str | Path | None = None,
    commit: str | None = None,
    command: str | None = None,
    clips: int = 256,
    replace: bool = False,
    log=print,
    note: str | None = None,
) -> dict[str, Any]:
    """Pack the fine-tune ``run`` (its ``model/``), evaluated in ``eval_dir``, into
    ``dest_root/name``; ``data``: the store it was trained on (default: the one the evaluation
    names). Returns the card."""
    from sampo.apps.ship import MAX_BYTES, ship_model
    from sampo.data.store import EpisodeStore

    run = Path(run).resolve()
    facts = finetune_facts(run, eval_dir, steer)
    store_dir = data or facts["data"]
    if not store_dir:
        raise ValueError(f"{Path(eval_dir) / 'metrics.json'}: no field 'data'; pass data=")
    return ship_model(run / "model", EpisodeStore.open(store_dir), facts, source=run, name=name,
                      dest_root=dest_root, commit=commit, command=command or f"sampo train "
                      f"--init ... --out {run}", clips=clips, replace=replace,
                      max_bytes=MAX_BYTES, log=log, note=note)  # fmt: skip
