"""``save_pretrained`` / ``from_pretrained`` of the SAMPO baseline: the directory layout and
format of ``sampo.world.persist`` (``world_model.json``, ``world_model.safetensors``, the tokenizer
bundled in ``tokenizer/``) with ``"family": "sampo"``, so that ``WorldModel.from_pretrained`` (and
with it ``sampo eval``) loads either model from a directory."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from sampo import __version__
from sampo.core.config import ConfigError, load_config
from sampo.core.io import atomic_save_safetensors, atomic_write_json, load_checked_state
from sampo.world.persist import CONFIG_FILE, FORMAT, TOKENIZER_DIR, WEIGHTS_FILE
from sampo.world.rectification import attach_tokenizer
from sampo.world.sampo.config import SampoConfig

FAMILY = "sampo"


def save_pretrained(model, directory, tokenizer=None, tokenizer_ref=None) -> Path:
    """Config, weights (the codebook copy included) and the bundled tokenizer."""
    directory = Path(directory)
    tok: dict = {"bundled": False, "path": None if tokenizer_ref is None else str(tokenizer_ref)}
    if tokenizer is not None:
        tok["fingerprint"] = tokenizer.fingerprint()
        tokenizer.save_pretrained(directory / TOKENIZER_DIR)
        tok["bundled"] = True
    atomic_save_safetensors(
        dict(model.state_dict()), directory / WEIGHTS_FILE, metadata={"format": FORMAT}
    )
    atomic_write_json(
        directory / CONFIG_FILE,
        {
            "format": FORMAT,
            "family": FAMILY,
            "sampo_version": __version__,
            "config": dataclasses.asdict(model.cfg),
            "tokenizer": tok,
        },
    )
    return directory


def load_pretrained(directory, meta: dict, device="cpu"):
    """The SAMPO model of a directory whose ``world_model.json`` (``meta``) says family sampo;
    the bundled (or referenced) tokenizer is attached for decoding (motion prompts)."""
    from sampo.world.sampo.model import SampoModel

    directory = Path(directory)
    path = directory / CONFIG_FILE
    names = [f.name for f in dataclasses.fields(SampoConfig)]
    lacking = sorted(k for k in names if k not in meta["config"])
    if lacking:
        raise ValueError(f"{path}: field 'config' lacks keys {lacking}")
    try:
        cfg = load_config(SampoConfig, base=meta["config"])
    except ConfigError as exc:
        raise ValueError(f"{path}: field 'config': {exc}") from None
    model = SampoModel(cfg)
    load_checked_state(directory / WEIGHTS_FILE, model, "world-model", path)
    tok = meta.get("tokenizer") or {}
    if tok.get("bundled"):
        attach_tokenizer(model, directory / TOKENIZER_DIR)
    elif tok.get("path"):
        attach_tokenizer(model, Path(tok["path"]))
    return model.to(device).eval()
