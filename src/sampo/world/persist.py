"""``save_pretrained`` / ``from_pretrained`` for the world model: a directory holding

- ``world_model.json``: format tag, the :class:`WorldModelConfig`, and the tokenizer it was
  trained on (``bundled`` in ``tokenizer/`` beside it, or a ``path`` reference, with the
  tokenizer's fingerprint when it has one);
- ``world_model.safetensors``: the weights.

Errors name the file and the field. Writes are atomic.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from sampo import __version__
from sampo.core.config import ConfigError, load_config
from sampo.core.io import atomic_save_safetensors, atomic_write_json, load_checked_state, read_json
from sampo.world.config import WorldModelConfig
from sampo.world.training_data import attach_record

CONFIG_FILE = "world_model.json"
WEIGHTS_FILE = "world_model.safetensors"
TOKENIZER_DIR = "tokenizer"
FORMAT = "sampo-world-model/1"


def save_pretrained(model, directory, tokenizer=None, tokenizer_ref=None) -> Path:
    """Write config and weights; bundle ``tokenizer`` (if it has ``save_pretrained``) in
    ``tokenizer/``, or record ``tokenizer_ref`` (a path) as a reference."""
    directory = Path(directory)
    tok: dict = {"bundled": False, "path": None if tokenizer_ref is None else str(tokenizer_ref)}
    if tokenizer is not None:
        fp = getattr(tokenizer, "fingerprint", None)
        tok["fingerprint"] = fp() if callable(fp) else None
        if hasattr(tokenizer, "save_pretrained"):
            tokenizer.save_pretrained(directory / TOKENIZER_DIR)
            tok["bundled"] = True
    state = {k: v for k, v in model.state_dict().items()}
    atomic_save_safetensors(state, directory / WEIGHTS_FILE, metadata={"format": FORMAT})
    atomic_write_json(
        directory / CONFIG_FILE,
        {
            "format": FORMAT,
            "sampo_version": __version__,
            "config": dataclasses.asdict(model.cfg),
            "tokenizer": tok,
        },
    )
    return directory


# Config fields added after the first saved models that only shape the training loss: a file
# written before them loads with the value that reproduces how it was trained.
TRAINING_ONLY_ADDED: dict[str, object] = {
    "coarse_noise": 0.0,
    "flow_motion_weight": 0.0,
    "head_lr_scale": 1.0,
    "coarse_generated": 0.0,
}
# Inference options added since: a file written before them samples as it always did (off).
INFERENCE_ADDED: dict[str, object] = {
    "rectification": False,
    "rectification_strength": 0.5,
    "rectification_flow": "dis",
    "action_guidance": 1.0,
    "action_guidance_scales": [],
}
# Network options added since: a file written before them has the paper's network (off).
NETWORK_ADDED: dict[str, object] = {
    "action_fourier": 0,
    "renderer_abs_pos": False,
    "coarse_condition": "next",
    "coarse_fine_context": False,
    "action_scale": 1.0,
}


def model_dir(path) -> Path:
    """The directory of a saved world model: ``path`` itself (it holds ``world_model.json``) or
    the ``model/`` of a ``sampo train`` run directory."""
    path = Path(path)
    for cand in (path, path / "model"):
        if (cand / CONFIG_FILE).exists():
            return cand
    if not path.exists():
        raise FileNotFoundError(f"{path}: checkpoint not found")
    if path.is_file():
        raise NotADirectoryError(
            f"{path}: a file; a world model is a directory (WorldModel.save_pretrained's, or a "
            "`sampo train` run directory)"
        )
    if (path / "tokenizer.json").exists():
        raise FileNotFoundError(
            f"{path}: a tokenizer (tokenizer.json), not a world model; load it with "
            "sampo.tokenizer.autoencoder.Tokenizer.from_pretrained, or pass the world model's "
            "directory"
        )
    if (path / "state.json").exists() and (path.parent / "model" / CONFIG_FILE).exists():
        raise FileNotFoundError(
            f"{path}: a training checkpoint (weights and optimiser state); the run's saved model "
            f"is {path.parent / 'model'}: pass it or the run directory {path.parent}"
        )
    raise FileNotFoundError(
        f"{path}: no {CONFIG_FILE} here or in {path / 'model'}; pass a directory written by "
        "WorldModel.save_pretrained or a `sampo train` run directory"
    )


def read_model_meta(directory) -> dict:
    path = Path(directory) / CONFIG_FILE
    meta = read_json(path, what="world-model config")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{path}: field 'format' must be {FORMAT!r}")
    if not isinstance(meta.get("config"), dict):
        raise ValueError(f"{path}: missing field 'config'")
    return meta


def load_pretrained(directory, device="cpu"):
    """The world model saved in ``directory`` (or in a ``sampo train`` run's ``model/``,
    :func:`model_dir`), on ``device``, in eval mode, with what its folder records of its data
    (:func:`sampo.world.training_data.attach_record`); errors name the file and field."""
    from sampo.world.world_model import WorldModel

    directory = model_dir(directory)
    meta = read_model_meta(directory)
    path = directory / CONFIG_FILE
    if meta.get("family", "sampo++") == "sampo":  # the conference baseline (model.family=sampo)
        from sampo.world.sampo.persist import load_pretrained as load_sampo

        return attach_record(load_sampo(directory, meta, device), directory)
    # save_pretrained writes every key; a missing one must not fall back to its default silently,
    # except the training-only options added since the format began (TRAINING_ONLY_ADDED), which
    # do not change the saved network and read as "off"
    fields = [f.name for f in dataclasses.fields(WorldModelConfig)]
    config = {**TRAINING_ONLY_ADDED, **INFERENCE_ADDED, **NETWORK_ADDED, **meta["config"]}
    lacking = sorted(k for k in fields if k not in config)
    if lacking:
        raise ValueError(f"{path}: field 'config' lacks keys {lacking}")
    try:
        cfg = load_config(WorldModelConfig, base=config)
    except ConfigError as exc:
        raise ValueError(f"{path}: field 'config': {exc}") from None
    model = WorldModel(cfg)
    load_checked_state(directory / WEIGHTS_FILE, model, "world-model", path)
    # what it was trained with, for the checks of the code that pairs it with a tokenizer
    model.tokenizer_fingerprint = (meta.get("tokenizer") or {}).get("fingerprint")
    if (meta.get("tokenizer") or {}).get("bundled"):  # decoded frames for rectification's flow
        from sampo.world.rectification import attach_tokenizer

        attach_tokenizer(model, directory / TOKENIZER_DIR)  # a path, loaded on first use
    return attach_record(model, directory).to(device).eval()


def load_tokenizer(directory, device="cpu"):
    """The tokenizer a saved world model was trained on: the bundled copy, else the referenced
    path; its fingerprint is checked against the one recorded at save time."""
    from sampo.tokenizer.autoencoder import Tokenizer

    directory = model_dir(directory)
    tok = read_model_meta(directory).get("tokenizer") or {}
    if tok.get("bundled"):
        where = directory / TOKENIZER_DIR
    elif tok.get("path"):
        where = Path(tok["path"])
    else:
        raise FileNotFoundError(f"{directory / CONFIG_FILE}: field 'tokenizer' names no tokenizer")
    tokenizer = Tokenizer.from_pretrained(where, device=device)
    want = tok.get("fingerprint")
    if want and tokenizer.fingerprint() != want:
        raise ValueError(
            f"{directory / CONFIG_FILE}: field 'tokenizer.fingerprint' {want} does not match the "
            f"tokenizer in {where} ({tokenizer.fingerprint()})"
        )
    return tokenizer


# What ``sampo eval ... model.KEY=VALUE`` may change on a trained model: sampling only
# (``ode_steps``: the Euler steps per scale of Algorithm 2, e.g. ``model.ode_steps=[2,2,2,2]``).
INFERENCE_KEYS = (
    "rectification", "rectification_strength", "rectification_flow", "sample_temperature", "top_k",
    "ode_steps", "action_guidance", "action_guidance_scales",
)  # fmt: skip


def apply_inference_overrides(model, overrides: list[str]) -> list[str]:
    """Set inference-only options of a loaded model (either family) from ``model.KEY=VALUE``
    overrides, e.g. ``model.rectification=true``; the weights are untouched. Returns the
    overrides applied."""
    if not overrides:
        return []
    items = []
    for item in overrides:
        key = item.partition("=")[0].strip().removeprefix("model.")
        if key not in INFERENCE_KEYS or not hasattr(model.cfg, key):
            raise ConfigError(
                f"override {item!r}: a trained model takes only its inference options "
                f"({', '.join(k for k in INFERENCE_KEYS if hasattr(model.cfg, k))})"
            )
        items.append(item.strip().removeprefix("model."))
    new = load_config(type(model.cfg), base=dataclasses.asdict(model.cfg), overrides=items)
    for key in {i.partition("=")[0] for i in items}:
        setattr(model.cfg, key, getattr(new, key))
    return list(overrides)
