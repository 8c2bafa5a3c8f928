"""World models shipped inside the package: ``sampo.pretrained("pusht")`` works seconds after
set-up, with nothing downloaded.

A shipped model is a folder ``sampo/pretrained_models/NAME/`` (package data) that is a saved world
model (:mod:`sampo.world.persist`, tokenizer bundled) whose weights are kept xz-compressed
(``*.safetensors.xz``, half precision where that measurably loses nothing; read by
:func:`sampo.core.io.load_checked_state`), plus

- ``dataset.json``: the metadata of the dataset it was trained on (action names, bounds and
  no-op, frame size, fps; no episodes) and the statistics its proprioception head's state was
  normalised with, so that it runs as an environment without that dataset;
- ``card.json`` / ``MODEL_CARD.md``: where it came from and what it measured, and the
  fingerprints of its weights, which :func:`pretrained` checks on every load.

``scripts/ship_pretrained.py RUN`` (:mod:`sampo.apps.ship`) writes such a folder from a finished
``sampo quickstart`` run. The commands take ``resolve_checkpoint(arg)``: the given checkpoint, or
the shipped model when none is given.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sampo.core.io import read_json, state_fingerprint
from sampo.data.meta import DatasetMeta
from sampo.world.training_data import SHIPPED_FILE, read_data_record

SHIPPED_ROOT = Path(__file__).resolve().parents[1] / "pretrained_models"
DEFAULT = "pusht"
CARD_FILE = "card.json"
CARD_MD = "MODEL_CARD.md"
DATASET_FILE = SHIPPED_FILE
PREFIX = "pretrained:"


def world_fingerprint(model) -> str:
    """A short hash of every weight of a world model (name, dtype, shape, bytes, as loaded). The
    config is not hashed here, as options added to ``WorldModelConfig`` later (read as their
    defaults) would change it: the card pins ``world_model.json`` by its SHA-256 instead."""
    return state_fingerprint({}, model.state_dict())


def available() -> list[str]:
    """Names of the models shipped in this installation."""
    if not SHIPPED_ROOT.is_dir():
        return []
    return sorted(
        p.name
        for p in SHIPPED_ROOT.iterdir()
        if not p.name.startswith(".") and (p / CARD_FILE).is_file()  # not a packer's temporary
    )


def shipped_dir(name: str = DEFAULT) -> Path:
    """The folder of shipped model ``name``; FileNotFoundError naming the ones there are."""
    path = SHIPPED_ROOT / name
    if name not in available():
        have = ", ".join(available()) or "none"
        raise FileNotFoundError(f"{path}: no shipped model {name!r} (shipped: {have})")
    return path


def resolve_checkpoint(arg: str | Path | None, default: str = DEFAULT) -> Path:
    """The checkpoint a command runs: ``arg`` (a saved model or ``sampo train`` run directory),
    ``pretrained:NAME`` for a shipped model, or the shipped ``default`` when ``arg`` is None."""
    if arg is None or str(arg) == "":
        return shipped_dir(default)
    if str(arg).startswith(PREFIX):
        return shipped_dir(str(arg)[len(PREFIX) :])
    path = Path(arg)
    if not path.exists():
        raise FileNotFoundError(f"{path}: world-model checkpoint not found")
    return path


def training_store(checkpoint: str | Path) -> Path | None:
    """The episode store a ``sampo train`` run was trained on: ``data.dir`` of its
    ``config.yaml`` (in the run directory, or beside a ``model/`` directory); None without one."""
    import yaml

    ckpt = Path(checkpoint)
    for cfg in (ckpt / "config.yaml", ckpt.parent / "config.yaml"):
        if cfg.is_file():
            try:
                doc = yaml.safe_load(cfg.read_text()) or {}
            except yaml.YAMLError as exc:
                raise ValueError(f"{cfg}: not valid YAML ({exc.__class__.__name__})") from None
            d = (doc.get("data") or {}).get("dir") if isinstance(doc, dict) else None
            if d:
                return Path(d)
    return None


def read_dataset_info(directory: str | Path) -> tuple[DatasetMeta, np.ndarray, np.ndarray] | None:
    """``(meta, state_mean, state_std)`` from a shipped model's ``dataset.json``; None for a
    checkpoint without one (an ordinary saved model). Errors name the file and field."""
    path = Path(directory) / DATASET_FILE
    if not path.exists():
        return None
    meta, mean, std, _ = read_data_record(path, "shipped dataset metadata")
    return meta, mean, std


@dataclass
class Pretrained:
    """A loaded shipped model: ``model, tokenizer = sampo.pretrained("pusht")`` unpacks the two;
    :meth:`env` gives its :class:`~sampo.control.world_env.WorldModelEnv`."""

    name: str
    path: Path
    model: object
    tokenizer: object
    meta: DatasetMeta
    state_mean: np.ndarray
    state_std: np.ndarray
    card: dict

    def __iter__(self):
        yield self.model
        yield self.tokenizer

    def env(self, data=None, **kwargs):
        """A :class:`WorldModelEnv` of this model. ``data``: an episode store of the same task
        (e.g. from ``sampo collect pusht``) whose episodes resets start from; without it, a
        reset without options starts from a real gym-pusht start (a PushT model,
        :mod:`sampo.control.pusht_starts`), and ``options={"frames": ..., "actions": ...}``
        gives any context. The proprioception head's state statistics are the shipped ones
        either way."""
        from sampo.control.world_env import WorldModelEnv

        kwargs = self._env_kwargs(kwargs)
        return WorldModelEnv(self.model, self.tokenizer, self._data(data), **kwargs)

    def vector_env(self, num_envs: int, data=None, **kwargs):
        """The :class:`WorldModelVectorEnv` of ``num_envs`` environments of this model (``data``
        as in :meth:`env`)."""
        from sampo.control.vector_env import WorldModelVectorEnv

        return WorldModelVectorEnv(
            self.model, self.tokenizer, self._data(data), num_envs, **self._env_kwargs(kwargs)
        )

    def _data(self, data):
        return self.meta if data is None else data

    def _env_kwargs(self, kwargs: dict) -> dict:
        """``kwargs`` with this model's defaults: its resets' starts and state statistics."""
        from sampo.control.pusht_starts import pusht_starts_for

        kwargs.setdefault("starts", pusht_starts_for(self.meta))
        if len(self.state_mean):
            kwargs.setdefault("state_mean", self.state_mean)
            kwargs.setdefault("state_std", self.state_std)
        return kwargs


def verify(path: Path, model, tokenizer, card: dict) -> None:
    """Refuse a shipped model whose weights differ from its card's fingerprints."""
    fp = card.get("fingerprint") or {}
    where = path / CARD_FILE
    for key, have in (("world_model", world_fingerprint(model)), ("tokenizer",
                      tokenizer.fingerprint())):  # fmt: skip
        if fp.get(key) != have:
            raise ValueError(
                f"{where}: field 'fingerprint.{key}' {fp.get(key)} does not match the loaded "
                f"weights ({have})"
            )


def load_shipped(path: str | Path, device: str = "cpu", name: str | None = None) -> Pretrained:
    """Load (and verify) the shipped-model folder at ``path``."""
    from sampo.control.world_spec import load_world

    path = Path(path)
    card = read_json(path / CARD_FILE, "model card")
    if not isinstance(card, dict):
        raise ValueError(f"{path / CARD_FILE}: expected a JSON object")
    info = read_dataset_info(path)
    if info is None:
        raise FileNotFoundError(f"{path / DATASET_FILE}: shipped dataset metadata not found")
    model, tokenizer = load_world(path, device)
    verify(path, model, tokenizer, card)
    meta, mean, std = info
    return Pretrained(name or path.name, path, model, tokenizer, meta, mean, std, card)


def pretrained(name: str = DEFAULT, device: str = "cpu") -> Pretrained:
    """The shipped model ``name`` (see :func:`available`; ``pretrained:NAME``, the commands'
    spelling, works too), loaded and checked against its card."""
    name = name[len(PREFIX) :] if name.startswith(PREFIX) else name
    return load_shipped(shipped_dir(name), device, name)
