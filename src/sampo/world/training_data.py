"""What a saved world model was trained on, kept beside it (``training_data.json``): the store's
path, its metadata without the episode list (action names, bounds and no-op a_∅, frame size, fps),
and the statistics its proprioception head's state was normalised with.

A model's actions mean what its training normalisation made of them (ā = norm(a) - norm(a_∅),
section III-D), so code that feeds it raw actions takes that normalisation from here
(:func:`action_meta`), whichever store it reads its context frames from, and warns where the
store's own differs. A shipped model carries the same facts in its ``dataset.json``
(:mod:`sampo.control.pretrained`); a model saved before this file existed has neither, and the
store's normalisation is used, as before.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sampo.core.io import atomic_write_json, read_json
from sampo.data.meta import DatasetMeta

FILE = "training_data.json"
SHIPPED_FILE = "dataset.json"  # a shipped model's record (sampo.control.pretrained)


@dataclass
class TrainingData:
    meta: DatasetMeta  # the store's metadata, its episode list and splits left out
    state_mean: np.ndarray  # (P,) or (0,) without a proprioception head
    state_std: np.ndarray
    store: str  # the store's path when the model was saved (informative)


def data_record(store, state_norm=None) -> dict:
    """The record of a model trained on ``store`` (an ``EpisodeStore``) with the proprioceptive
    state normaliser ``state_norm`` (or None): ``meta`` (without episodes) and ``state_norm``,
    the body of ``training_data.json`` and of a shipped model's ``dataset.json``."""
    meta = store.meta.to_json() | {"episodes": [], "splits": {}, "complete": True}
    return {"meta": meta, "state_norm": state_norm.to_json() if state_norm is not None else {}}


def write_training_data(directory, store, state_norm=None) -> Path:
    """Write ``directory/training_data.json`` (:func:`data_record`, with the store's path)."""
    body = {"store": str(Path(store.root).resolve()), **data_record(store, state_norm)}
    path = Path(directory) / FILE
    atomic_write_json(path, body)
    return path


def attach_record(model, directory):
    """Set on a loaded ``model`` what its folder records of its data: ``model.training_meta``
    and, where its head learned a state, ``model.proprio_stats = (mean, std)``, from a shipped
    model's ``dataset.json``, else ``training_data.json``; nothing where it has neither.
    Returns ``model``."""
    path = Path(directory) / SHIPPED_FILE
    if path.is_file():
        meta, mean, std, _ = read_data_record(path, "shipped dataset metadata")
    else:
        trained = read_training_data(directory)
        if trained is None:
            return model
        meta, mean, std = trained.meta, trained.state_mean, trained.state_std
    model.training_meta = meta
    if len(mean):
        model.proprio_stats = (mean, std)
    return model


def read_training_data(directory) -> TrainingData | None:
    """The record of ``directory``, or None where there is none; errors name file and field."""
    path = Path(directory) / FILE
    if not path.is_file():
        return None
    meta, mean, std, d = read_data_record(path, "training-data record")
    return TrainingData(meta, mean, std, str(d.get("store", "")))


def read_data_record(path, what: str) -> tuple[DatasetMeta, np.ndarray, np.ndarray, dict]:
    """``(meta, state_mean, state_std, the whole record)`` of a JSON record holding ``meta``
    (a store's metadata) and ``state_norm``: this module's file, a shipped model's
    ``dataset.json``. Errors name the file and field."""
    d = read_json(path, what)
    if not isinstance(d, dict) or not isinstance(d.get("meta"), dict):
        raise ValueError(f"{path}: missing field 'meta'")
    meta = DatasetMeta.from_json(d["meta"], where=path)
    mean, std = read_state_norm(d, path)
    return meta, mean, std, d


def read_state_norm(d: dict, path) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, std)`` of field ``state_norm`` of the record ``d`` read from ``path`` (empty
    arrays where it has none), checked: finite, std > 0, of one size."""
    norm = d.get("state_norm") or {}
    try:
        mean = np.asarray(norm.get("mean", []), dtype=np.float32).reshape(-1)
        std = np.asarray(norm.get("std", []), dtype=np.float32).reshape(-1)
    except (TypeError, ValueError, AttributeError):
        raise ValueError(f"{path}: field 'state_norm' must hold lists of numbers") from None
    if mean.shape != std.shape or not (np.isfinite(mean).all() and (std > 0).all()):
        raise ValueError(f"{path}: field 'state_norm': need finite mean and std > 0 of one size")
    return mean, std


def _normalisation(meta: DatasetMeta) -> tuple:
    def values(v):
        return None if v is None else tuple(round(float(x), 5) for x in v)

    return values(meta.action_low), values(meta.action_high), values(meta.noop_action)


def action_meta(model, meta: DatasetMeta, where) -> DatasetMeta:
    """The metadata whose action bounds and a_∅ the model's actions are normalised with: the
    model's training record (``model.training_meta``, set by the loaders) where it has one,
    with a warning naming ``where`` when ``meta`` (the store at hand) normalises otherwise;
    else ``meta`` itself."""
    trained = getattr(model, "training_meta", None)
    if trained is None or trained.action_free or meta.action_free:
        return meta
    if _normalisation(trained) != _normalisation(meta):
        low, high, noop = _normalisation(trained)
        warnings.warn(
            f"{where}: the store's action bounds / no-op differ from the ones the model was "
            f"trained with (low {list(low)}, high {list(high)}, no-op "
            f"{None if noop is None else list(noop)}); actions are normalised as in training",
            stacklevel=2,
        )
    return trained
