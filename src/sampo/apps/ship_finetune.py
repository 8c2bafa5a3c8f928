"""A fine-tuned world model as the shipped model: the facts its card is built from
(:func:`sampo.apps.ship.ship_model`).

A fine-tune is a ``sampo train --init MODEL`` run; its ``config.yaml`` records the resolved
``init``. :func:`finetune_chain` follows that record back, run by run, to the shipped model the
chain started from (a folder with ``card.json``). When that shipped model is itself a fine-tune
(its card has ``finetune``), the chain goes on through its card: the card's base and stages come
first, and a run already listed there is not counted twice (shipping the same run again, or a
fine-tune of the shipped fine-tune, keeps one base and one list of stages). The new card keeps
the base model's provenance (command, commit, fingerprint, steps, metrics) under
``finetune.base``, lists every stage (run, init, steps, seconds) under ``finetune.stages``, sums
the world model's steps and adds the fine-tuning seconds as ``training.seconds.finetune``.

The metrics are those of a ``sampo eval`` of the final run's model, whose ``metrics.json`` must
name that model as its checkpoint; ``steer`` adds the summary of
``benchmarks/steer_from_rest.py`` (the imagined agent steered from a standing start, ours) run on
the same model. The tokenizer must be the base model's (checked by its fingerprint in
:func:`~sampo.apps.ship.ship_model`): a fine-tune trains the world model only. The store whose
metadata and state statistics ship is the training run's (``data.dir`` of its ``config.yaml``)
unless ``data`` is given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sampo.control.pretrained import CARD_FILE
from sampo.core.io import read_json
from sampo.engine.rundir import read_config

MAX_STAGES = 16


def _mapping(path: Path, what: str) -> dict[str, Any]:
    doc = read_json(path, what)
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: {what} is not a JSON object")
    return doc


def _stage(run: Path) -> dict[str, Any]:
    path = run / "metrics.json"
    m = _mapping(path, "training summary")
    if m.get("status") != "completed":
        raise ValueError(f"{path}: field 'status' is {m.get('status')!r}, not 'completed' "
                         "(run unfinished?)")  # fmt: skip
    for key in ("step", "train_time_s"):
        if not isinstance(m.get(key), (int, float)):
            raise ValueError(f"{path}: missing field {key!r}")
    init = read_config(run).get("init")
    if init is not None and not isinstance(init, str):
        raise ValueError(f"{run / 'config.yaml'}: field 'init' is not a path: {init!r}")
    return {"run": str(run), "init": init, "steps": int(m["step"]),
            "train_seconds": float(m["train_time_s"]),
            "clips_per_s": m.get("clips_per_s")}  # fmt: skip


def finetune_chain(run: str | Path) -> tuple[list[dict[str, Any]], dict[str, Any], Path]:
    """(stages oldest first, the base model's record, the shipped folder the chain reached) of
    the fine-tune ``run``; the record is :func:`card_record` of the base model's card."""
    from sampo.apps.model_card import card_record

    run, stages = Path(run).resolve(), []
    while True:
        stage = _stage(run)
        stages.append(stage)
        if not stage["init"]:
            raise ValueError(f"{run / 'config.yaml'}: no field 'init': not a fine-tune "
                             "(sampo train --init MODEL)")  # fmt: skip
        init = Path(stage["init"])
        if (init / CARD_FILE).is_file():
            card = _mapping(init / CARD_FILE, "model card")
            break
        if len(stages) >= MAX_STAGES:
            raise ValueError(f"{run / 'config.yaml'}: more than {MAX_STAGES} fine-tuning "
                             "stages before a shipped model")  # fmt: skip
        parent = init.parent if init.name == "model" else init
        if not (parent / "metrics.json").is_file():
            raise ValueError(
                f"{run / 'config.yaml'}: field 'init' ({init}) is neither a shipped "
                "model (card.json) nor the model of a finished sampo train run"
            )
        run = parent
    stages = stages[::-1]
    prior = card.get("finetune")
    if not isinstance(prior, dict):  # the base is an original (quickstart) model
        return stages, card_record(card), init
    listed = [s for s in prior.get("stages") or [] if isinstance(s, dict)]
    known = {s.get("run") for s in listed}
    return listed + [s for s in stages if s["run"] not in known], prior.get("base") or {}, init


def finetune_facts(run: str | Path, eval_dir: str | Path,
                   steer: str | Path | None = None) -> dict[str, Any]:  # fmt: skip
    """The facts of :func:`sampo.apps.ship._run_facts`' shape for the fine-tune ``run``,
    evaluated in ``eval_dir``; plus ``finetune`` (base model and stages) and
    ``steer_from_rest``."""
    run = Path(run).resolve()
    stages, base, _ = finetune_chain(run)
    ev_path = Path(eval_dir) / "metrics.json"
    ev = _mapping(ev_path, "evaluation metrics")
    model = (run / "model").resolve()
    evaluated = ev.get("checkpoint")
    if not isinstance(evaluated, str) or Path(evaluated).resolve() not in (run, model):
        raise ValueError(f"{ev_path}: field 'checkpoint' is {evaluated!r}, not {model}")
    steer_summary = None
    if steer is not None:
        doc = _mapping(Path(steer), "steer_from_rest result")
        steer_summary, measured = doc.get("summary"), doc.get("checkpoint")
        if not isinstance(steer_summary, dict):
            raise ValueError(f"{steer}: missing field 'summary' (not a steer_from_rest result)")
        if not isinstance(measured, str) or Path(measured).resolve() not in (run, model):
            raise ValueError(f"{steer}: field 'checkpoint' is {measured!r}, not {model}")
    protocol = ev.get("protocol")
    tok = base.get("tokenizer") or {}
    qs = {
        "preset": base.get("preset"),
        "protocol": protocol.get("name") if isinstance(protocol, dict) else protocol,
        "tokenizer": tok,
        "world": {"step": (base.get("world_steps") or 0) + sum(s["steps"] for s in stages),
                  "clips_per_s": stages[-1]["clips_per_s"], "status": "completed"},
        "seconds": (base.get("seconds") or {})
        | {"finetune": round(sum(s["train_seconds"] for s in stages), 1)},
    }  # fmt: skip
    return {
        "quickstart": qs,
        "eval": ev,
        "config": read_config(run),
        "tokenizer_config": base.get("tokenizer_config") or {},
        "finetune": {"base": base, "stages": stages},
        "steer_from_rest": steer_summary,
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
    ``dest_root/name``; ``data``: the store it was trained on (default: its ``data.dir``).
    Returns the card."""
    from sampo.apps.ship import MAX_BYTES, ship_model
    from sampo.data.store import EpisodeStore
    from sampo.evaluation.pusht_world import resolve_data

    run = Path(run).resolve()
    facts = finetune_facts(run, eval_dir, steer)
    stages = facts["finetune"]["stages"]
    command = command or " && ".join(
        f"sampo train --init {s['init']} --out {s['run']} ..." for s in stages
    )
    store = EpisodeStore.open(resolve_data(run, data))
    return ship_model(run / "model", store, facts, source=run, name=name, dest_root=dest_root,
                      commit=commit, command=command, clips=clips, replace=replace,
                      max_bytes=MAX_BYTES, log=log, note=note)  # fmt: skip
