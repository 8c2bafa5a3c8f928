"""A trained PushT world model next to the real simulator: what ``sampo simulate`` and
``sampo plan`` open, with their checks.

- the checkpoint: a saved model directory (``world_model.json``), a ``sampo train`` run
  directory holding ``model/`` (:func:`sampo.control.load_world`), ``pretrained:NAME``, or by
  default the shipped model (:func:`sampo.control.pretrained.resolve_checkpoint`);
- the dataset it was trained on: the episode store ``--data``, or else the ``data.dir`` recorded
  in the run's ``config.yaml`` (the run directory, or the parent of a ``model/`` directory), or
  else a shipped model's own metadata (``dataset.json``: frame size, action bounds and the
  state statistics of its proprioception head); no episode is read from it;
- the dataset must come from ``gym-pusht`` (``meta.source``) with 2-D relative commands and
  square frames, because the same initial states are replayed in the real simulator at its frame
  size, and the model must be action-conditioned with its action size.

Every failure is one line naming the file or field.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from sampo.control.pretrained import (
    DATASET_FILE,
    read_dataset_info,
    resolve_checkpoint,
    training_store,
    world_fingerprint,
)
from sampo.control.world_spec import load_world
from sampo.data.meta import DatasetMeta
from sampo.data.store import EpisodeStore
from sampo.tokenizer.frames import check_store_fits


@dataclass
class PushTWorld:
    """``data``: the store's folder, or the shipped model's ``dataset.json`` (``store`` None);
    ``state_mean`` / ``state_std``: the proprioception head's state statistics where the
    shipped metadata gives them (else the environments take them from the store)."""

    model: object
    tokenizer: object
    store: EpisodeStore | None
    checkpoint: Path
    data: Path
    meta: DatasetMeta | None = None
    state_mean: np.ndarray | None = None
    state_std: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.meta is None:
            self.meta = self.store.meta

    @property
    def shipped(self) -> bool:
        """A shipped model (its metadata in ``dataset.json``, no episode store)."""
        return self.store is None

    def resume_keys(self) -> dict[str, str]:
        """What the cached episodes of ``sampo simulate`` / ``sampo plan`` depend on besides
        their settings: the paths, and for a shipped model (replaced in place by a retrain or
        an upgrade) the hash of its weights too."""
        keys = {"checkpoint": str(self.checkpoint.resolve()), "data": str(self.data.resolve())}
        if self.shipped:
            keys["weights"] = self.weights_hash
        return keys

    @cached_property
    def weights_hash(self) -> str:
        """:func:`sampo.control.pretrained.world_fingerprint` of the model, hashed once."""
        return world_fingerprint(self.model)

    @property
    def dataset(self):
        """What the world-model environments take: the store, or just its metadata."""
        return self.store if self.store is not None else self.meta

    @property
    def image_size(self) -> int:
        return int(self.meta.image_shape[0])

    @property
    def low(self) -> np.ndarray:
        return np.asarray(self.meta.action_low, np.float32)

    @property
    def high(self) -> np.ndarray:
        return np.asarray(self.meta.action_high, np.float32)

    @property
    def heads(self) -> dict[str, bool]:
        h = self.model.heads
        return {
            "reward": h.reward is not None,
            "success": h.success is not None,
            "proprio": h.proprio is not None,
        }

    def no_head(self, head: str) -> str:
        """Why the model lacks the task head ``head`` (reward | success | proprio), for errors:
        the conference model SAMPO has none; a SAMPO++ model was trained without it."""
        if getattr(self.model, "family", "sampo++") == "sampo":
            return "the conference model (model.family=sampo) has no task heads"
        flag = {"reward": "reward_head=true", "success": "success_head=true",
                "proprio": "proprio_dim > 0"}[head]  # fmt: skip
        return f"train it with model.{flag}"


def resolve_data(checkpoint: str | Path, data: str | Path | None) -> Path:
    """``data``, or the store named by the run's ``config.yaml`` (``data.dir``), or a shipped
    model's ``dataset.json``."""
    if data is not None:
        return Path(data)
    ckpt = Path(checkpoint)
    if (ckpt / DATASET_FILE).is_file():
        return ckpt / DATASET_FILE
    store = training_store(ckpt)
    if store is not None:
        return store
    raise ValueError(
        f"--data DIR is required: {ckpt} has no run config.yaml naming its data (data.dir)"
    )


def open_pusht_world(checkpoint: str | Path | None = None, data: str | Path | None = None,
                     device: str = "cpu", inference: Sequence[str] = ()) -> PushTWorld:  # fmt: skip
    """Load and check (module doc); ``inference``: ``model.KEY=VALUE`` options of the model."""
    ckpt = resolve_checkpoint(checkpoint)
    root = resolve_data(ckpt, data)
    store, mean, std = None, None, None
    if root.name == DATASET_FILE and root.is_file():
        meta, mean, std = read_dataset_info(root.parent)
        where = root
    else:
        store = EpisodeStore.open(root)
        meta, where = store.meta, root / "meta.json"
    if "pusht" not in (meta.source or "").lower():
        raise ValueError(
            f"{where}: source {meta.source!r} is not gym-pusht; these commands "
            "replay the dataset's task in the real gym-pusht simulator"
        )
    h, w = (int(x) for x in meta.image_shape[:2])
    if meta.action_dim != 2 or h != w:
        raise ValueError(
            f"{where}: need 2-D actions and square frames (action_dim "
            f"{meta.action_dim}, image_shape {list(meta.image_shape)})"
        )
    model, tokenizer = load_world(ckpt, device, inference)
    if store is not None:
        check_store_fits(tokenizer, store)
    if not model.cfg.action_conditioned:
        raise ValueError(f"{ckpt}: action-free world model (action_conditioned=false)")
    if model.cfg.action_dim != meta.action_dim:
        raise ValueError(
            f"{ckpt}: model.action_dim={model.cfg.action_dim}, the dataset's actions have "
            f"{meta.action_dim} ({where})"
        )
    if store is None:
        p = int(model.cfg.proprio_dim)
        if p and (len(mean) != p or len(std) != p):
            raise ValueError(
                f"{root}: field 'state_norm' has {len(mean)} values, the model's "
                f"proprioception head model.proprio_dim={p}"
            )
        if not p:
            mean = std = None
    return PushTWorld(model, tokenizer, store, ckpt, root, meta, mean, std)
