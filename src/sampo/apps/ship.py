"""Pack a finished ``sampo quickstart`` run into the package as a shipped model
(:mod:`sampo.control.pretrained`), with its model card.

``ship_run(RUN)`` reads ``RUN/world/model`` (world model and bundled tokenizer), ``RUN/data``
(the dataset's metadata and the train split's state statistics), ``RUN/quickstart.json`` and
``RUN/eval/metrics.json`` (what the run measured), and writes ``sampo/pretrained_models/NAME/``:

1. every weight matrix (tensors of two or more dimensions) is rounded to float16 when that is
   exact enough to be measured as lossless (step 2); vectors (biases, norms, latent statistics)
   stay float32. The fingerprints are those of the rounded weights as loaded (float32);
2. ``precision_check``: the tokenizer's PSNR on the test split's frames and the one-step checks of
   ``sampo train`` (:class:`sampo.world.checks.WorldEval`: CF Acc, one-step PSNR) on the test
   split, with the float32 weights and with the rounded ones, side by side in the card;
3. the safetensors files are xz-compressed (``*.safetensors.xz``), and the whole folder must stay
   within ``max_bytes`` (10 MB);
4. ``card.json`` and ``MODEL_CARD.md``: data and its seed, preset, command, commit, training
   time and steps, the measured metrics, the fingerprints and the files' SHA-256.

The folder is written beside the destination and renamed into place. An existing shipped model
is replaced only when the new run's CF Acc is not lower (``replace=True`` overrides).
"""

from __future__ import annotations

import lzma
import os
import shutil
import time
from pathlib import Path
from typing import Any

import torch

from sampo.apps.ship_checks import (
    ODE_CANDIDATES,
    fewer_ode_steps,
    one_step,
    test_frames,
    tokenizer_psnr,
)
from sampo.control.pretrained import (
    CARD_FILE,
    CARD_MD,
    DATASET_FILE,
    SHIPPED_ROOT,
    load_shipped,
    world_fingerprint,
)
from sampo.core.io import XZ_SUFFIX, atomic_write_json, atomic_write_text, file_sha256, read_json
from sampo.world.training_data import data_record

MAX_BYTES = 10_000_000


def half_round(module: torch.nn.Module) -> list[str]:
    """Round every floating tensor of two or more dimensions to float16 and back, in place
    (values beyond float16's range are left alone); returns the names rounded."""
    rounded = []
    with torch.no_grad():
        for name, t in module.state_dict(keep_vars=True).items():
            big = t.is_floating_point() and t.dim() >= 2
            if big and float(t.abs().max()) < float(torch.finfo(torch.float16).max):
                t.data.copy_(t.data.half().float())
                rounded.append(name)
    return rounded


def _pack_weights(path: Path, rounded: set[str]) -> None:
    """``X.safetensors`` (float32) -> ``X.safetensors.xz``, the rounded tensors as float16."""
    from safetensors.torch import load_file, save

    state = load_file(str(path))
    meta = _safetensors_metadata(path)
    state = {k: (v.half() if k in rounded else v) for k, v in state.items()}
    data = lzma.compress(save(state, metadata=meta), preset=9 | lzma.PRESET_EXTREME)
    packed = path.with_name(path.name + XZ_SUFFIX)
    packed.write_bytes(data)
    path.unlink()


def _safetensors_metadata(path: Path) -> dict[str, str] | None:
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        return f.metadata()


def _run_facts(run: Path) -> dict[str, Any]:
    """What the run's own files say: quickstart.json, eval/metrics.json, world/config.yaml."""
    import yaml

    qs = read_json(run / "quickstart.json", "quickstart summary")
    ev = read_json(run / "eval" / "metrics.json", "evaluation metrics")

    def config(path: Path) -> dict:
        return (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}

    cfg = config(run / "world" / "config.yaml")
    for key in ("tokenizer", "world", "seconds"):
        if not isinstance(qs.get(key), dict):
            raise ValueError(f"{run / 'quickstart.json'}: missing field {key!r} (run unfinished?)")
    return {"quickstart": qs, "eval": ev, "config": cfg,
            "tokenizer_config": config(run / "tokenizer" / "config.yaml")}  # fmt: skip


def ship_run(
    run: str | Path,
    name: str = "pusht",
    dest_root: str | Path | None = None,
    commit: str | None = None,
    command: str | None = None,
    clips: int = 256,
    replace: bool = False,
    max_bytes: int = MAX_BYTES,
    log=print,
    note: str | None = None,
) -> dict[str, Any]:
    """Pack the quickstart run ``run`` into ``dest_root/name`` (default: the package's folder);
    returns the card."""
    from sampo.data.store import EpisodeStore

    run = Path(run).resolve()
    return ship_model(run / "world" / "model", EpisodeStore.open(run / "data"), _run_facts(run),
                      source=run, name=name, dest_root=dest_root, commit=commit,
                      command=command or f"sampo quickstart --out {run}", clips=clips,
                      replace=replace, max_bytes=max_bytes, log=log, note=note)  # fmt: skip


def _replace_guard(old_card: Path, new_cf: float | None, replace: bool) -> dict | None:
    """The card being replaced (None: there is none); refuses a lower CF Acc unless ``replace``."""
    if not old_card.exists():
        return None
    old = read_json(old_card, "model card")
    old_cf = ((old.get("metrics") or {}).get("eval") or {}).get("cf_acc")
    if not replace and old_cf is not None and (new_cf is None or new_cf < old_cf):
        raise ValueError(
            f"{old_card}: the shipped model has CF Acc {old_cf}, the run {new_cf}; "
            "replace it only by a better one (or pass replace=True / --replace)"
        )
    return old


def ship_model(
    model_dir: Path,
    store,
    facts: dict[str, Any],
    *,
    source: Path,
    name: str,
    dest_root: str | Path | None,
    commit: str | None,
    command: str,
    clips: int,
    replace: bool,
    max_bytes: int,
    log,
    note: str | None,
) -> dict[str, Any]:
    """Steps 1-4 of the module's docstring for the saved model ``model_dir``, trained on
    ``store``, whose card is built from ``facts`` (:func:`_run_facts`' shape)."""
    from sampo.apps.model_card import build_card, card_record, render_card
    from sampo.control.world_spec import load_world
    from sampo.data.state import StateNormalizer

    dest = Path(dest_root or SHIPPED_ROOT) / name
    old = _replace_guard(dest / CARD_FILE, facts["eval"].get("cf_acc"), replace)
    cfg_data = facts["config"].get("data") or {}
    context, cf_chunk = int(cfg_data.get("context", 2)), int(cfg_data.get("cf_chunk", 1))
    t0 = time.time()
    model, tok = load_world(model_dir)
    base_tok = ((facts.get("finetune") or {}).get("base") or {}).get("tokenizer_fingerprint")
    if base_tok is not None and base_tok != tok.fingerprint():
        raise ValueError(f"{model_dir}: tokenizer {tok.fingerprint()} is not the base model's "
                         f"({base_tok}): a fine-tune trains the world model only")  # fmt: skip
    check: dict[str, Any] = {"split": "test", "clips": clips}
    frames = test_frames(store)
    log(f"[ship] float32: tokenizer PSNR and one-step checks on {len(frames)} test frames")
    check["float32"] = {"tokenizer_psnr": round(tokenizer_psnr(tok, frames), 4),
                        **one_step(store, model, tok, context, cf_chunk, clips)}  # fmt: skip
    rounded_w, rounded_t = set(half_round(model)), set(half_round(tok))
    log("[ship] float16-stored weights: the same checks")
    check["float16_stored"] = {"tokenizer_psnr": round(tokenizer_psnr(tok, frames), 4),
                               **one_step(store, model, tok, context, cf_chunk, clips)}  # fmt: skip
    candidates = [c for c in ODE_CANDIDATES if len(c) == len(model.cfg.ode_steps)]
    log(f"[ship] fewer ODE steps for sampo play: {candidates}")
    ode = fewer_ode_steps(store, model, tok, context, cf_chunk, clips, candidates)
    check["seconds"] = round(time.time() - t0, 1)

    tmp = dest.parent / f".{name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    model.save_pretrained(tmp, tokenizer=tok)
    _pack_weights(tmp / "world_model.safetensors", rounded_w)
    _pack_weights(tmp / "tokenizer" / "tokenizer.safetensors", rounded_t)
    norm = StateNormalizer.from_store(store, "train") if model.cfg.proprio_dim else None
    atomic_write_json(tmp / DATASET_FILE, data_record(store, norm))
    files = sorted(p for p in tmp.rglob("*") if p.is_file())
    storage = {
        "bytes": sum(p.stat().st_size for p in files),
        "float16_tensors": len(rounded_w) + len(rounded_t),
        "float32_tensors": len(model.state_dict())
        + len(tok.state_dict())
        - len(rounded_w)
        - len(rounded_t),
        "compression": "xz",
    }
    fingerprint = {
        "world_model": world_fingerprint(model),
        "tokenizer": tok.fingerprint(),
        "files": {str(p.relative_to(tmp)): file_sha256(p) for p in files},
    }
    replaced = None if old is None else card_record(old)
    if replaced is not None and replaced["fingerprint"] == fingerprint["world_model"]:
        replaced = old.get("replaces")  # shipped again: what it replaced the first time
    extra = {"name": name, "commit": commit or "unknown", "precision_check": check,
             "command": command, "storage": storage, "fingerprint": fingerprint, "note": note,
             "ode_steps_check": ode, "replaces": replaced}  # fmt: skip
    card = build_card(source, facts, store, extra)
    atomic_write_json(tmp / CARD_FILE, card)
    atomic_write_text(tmp / CARD_MD, render_card(card))
    total = sum(p.stat().st_size for p in tmp.rglob("*") if p.is_file())
    if total > max_bytes:
        shutil.rmtree(tmp)
        raise ValueError(f"{dest}: the packed model is {total} bytes, over the {max_bytes} limit")
    load_shipped(tmp, name=name)  # loads and matches its fingerprints, or raises
    previous = dest.parent / f".{name}.old-{os.getpid()}"
    if dest.exists():
        os.replace(dest, previous)
    os.replace(tmp, dest)
    shutil.rmtree(previous, ignore_errors=True)
    log(f"[ship] {dest}: {total} bytes; CF Acc fp32 {check['float32'].get('cf_acc')} / "
        f"fp16 {check['float16_stored'].get('cf_acc')}")  # fmt: skip
    return card
