"""Single frames of an episode store, addressed by one flat index: what the tokenizer trains on.

The tokenizer sees frames independently (no time axis), so a split is flattened into
``(episode, step)`` pairs; episode arrays stay memory-mapped and only the requested frames are read.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class FrameSource:
    """Frames of some episodes of a store: ``len(src)`` frames, ``src.get(idx)`` uint8 batches."""

    def __init__(self, store, episodes: Sequence[int]) -> None:
        self.store = store
        self.episodes = list(episodes)
        self._frames = [store.episode(i).frames for i in self.episodes]  # each (T, H, W, 3)
        lengths = np.array([len(f) for f in self._frames], dtype=np.int64)
        self._starts = np.concatenate([[0], np.cumsum(lengths)])

    def __len__(self) -> int:
        return int(self._starts[-1])

    @property
    def image_shape(self) -> tuple[int, ...]:
        return tuple(self._frames[0].shape[1:]) if self._frames else ()

    def get(self, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """Frames at flat ``indices``: ``(N, H, W, 3)`` uint8, in the order asked."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"frame index out of range [0, {len(self)})")
        ep = np.searchsorted(self._starts, idx, side="right") - 1
        out = np.empty((len(idx), *self.image_shape), dtype=np.uint8)
        for e in np.unique(ep):
            rows = np.nonzero(ep == e)[0]
            out[rows] = self._frames[e][idx[rows] - self._starts[e]]
        return out

    def spread(self, n: int) -> np.ndarray:
        """``n`` flat indices spread evenly over the source (all of them when ``n >= len``)."""
        if n >= len(self):
            return np.arange(len(self))
        return np.linspace(0, len(self) - 1, n).round().astype(np.int64)


def check_store_fits(tokenizer, store) -> None:
    """Refuse, before anything is written, a store whose frames the tokenizer cannot encode: its
    ``image_shape`` must be the tokenizer's ``image_size`` x ``image_size`` x 3."""
    check_frames_fit(tokenizer, store.meta.image_shape, store.root / "meta.json")


def check_frames_fit(tokenizer, image_shape, where) -> None:
    """:func:`check_store_fits` for the ``image_shape`` of a dataset's metadata read from
    ``where`` (named in the error); a tokenizer that states no ``cfg.image_size`` passes."""
    size = getattr(getattr(tokenizer, "cfg", None), "image_size", None)
    if size is None:
        return
    size = int(size)
    shape = tuple(int(x) for x in image_shape)
    if shape != (size, size, 3):
        fix = "use a tokenizer trained on frames of this size"
        if shape[0] != shape[1]:
            fix = f"tokenizers take square frames: import the data again with --resize {size}"
        raise ValueError(
            f"{where}: field 'image_shape': frames are {shape}, but the "
            f"tokenizer (fingerprint {tokenizer.fingerprint()}) takes ({size}, {size}, 3); {fix}"
        )
