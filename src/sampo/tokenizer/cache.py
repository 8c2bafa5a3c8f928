"""The latent cache: f^0 of every frame of a dataset, encoded once, so world-model training never
runs the encoder E.

Layout::

    DIR/cache.json             format, tokenizer and dataset fingerprints, latent shape, scales,
                               episode lengths, complete flag, encode throughput
    DIR/episodes/000042.npy    (T, C, h, w) float16 normalised f^0, opened memory-mapped

Only the base latent z^S = f^0 is stored; the coarser scales of equation (3) are derived on read
(``LatentCache.pyramid``), which costs a few average-pools. A cache belongs to one tokenizer and
one dataset: :meth:`LatentCache.open` refuses a cache whose fingerprints differ from the
tokenizer or store it is given, and :func:`encode_dataset` rebuilds a stale one.
"""

from __future__ import annotations

import io
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from sampo.core.io import atomic_write_bytes, atomic_write_json, read_json
from sampo.core.lock import dir_entries, locks_dir
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.frames import check_store_fits
from sampo.tokenizer.pyramid import build_pyramid

CACHE_FILE = "cache.json"
FORMAT = "sampo-latent-cache/1"


@dataclass
class EncodeConfig:
    """The ``encode`` section of a preset (``sampo encode``)."""

    batch_size: int = 256
    device: str = "cpu"


class StaleCacheError(ValueError):
    """The cache was built by another tokenizer or from other data; rerun ``sampo encode``."""


def _episode_path(root: Path, index: int) -> Path:
    return root / "episodes" / f"{index:06d}.npy"


@torch.no_grad()
def encode_frames(tokenizer: Tokenizer, frames: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """Normalised f^0 of uint8 frames ``(T, H, W, 3)`` -> float16 ``(T, C, h, w)``."""
    out = np.empty((len(frames), *tokenizer.latent_shape), dtype=np.float16)
    for i in range(0, len(frames), batch_size):
        f0 = tokenizer.encode(np.ascontiguousarray(frames[i : i + batch_size])).float()
        if not torch.isfinite(f0).all():
            raise FloatingPointError(f"tokenizer produced NaN/inf latents for frames {i}..")
        out[i : i + len(f0)] = f0.clamp(-65000, 65000).cpu().numpy().astype(np.float16)
    return out


def _header(tokenizer: Tokenizer, store) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "tokenizer_fingerprint": tokenizer.fingerprint(),
        "data_fingerprint": store.fingerprint(),
        "data_dir": str(Path(store.root).resolve()),
        "latent_shape": list(tokenizer.latent_shape),
        "scales": list(tokenizer.scales),
        "dtype": "float16",
        "content": "normalised f0 (finest scale z^S); coarser scales by P_down on read",
        "episodes": {str(i): len(store.episode(i)) for i in store.episode_ids()},
    }


@locks_dir("out", "sampo encode")
def encode_dataset(
    tokenizer: Tokenizer,
    store,
    out: str | Path,
    batch_size: int = 256,
    progress: bool = True,
    force: bool = False,
) -> LatentCache:
    """``sampo encode``: write f^0 of every frame of ``store`` to the cache at ``out``.

    An existing cache of the same tokenizer and dataset is completed (resumed) or returned as is;
    one of another tokenizer, or of this dataset's directory since changed, is deleted and rebuilt.
    The cache of another dataset directory is refused (a wrong ``--data`` or ``--out``) unless
    ``force``: it would be lost.
    """
    out = Path(out)
    tokenizer = tokenizer.eval()
    check_store_fits(tokenizer, store)
    header = _header(tokenizer, store)
    old = out / CACHE_FILE
    if old.exists():
        try:
            prev = read_json(old, "latent cache index")
        except ValueError:
            prev = {}
        same = all(
            prev.get(k) == header[k]
            for k in ("format", "tokenizer_fingerprint", "data_fingerprint", "latent_shape")
        )
        if same and prev.get("complete"):
            return LatentCache.open(out, tokenizer=tokenizer, store=store)
        other = prev.get("data_dir")
        other_data = prev.get("data_fingerprint") != header["data_fingerprint"]
        if other_data and not force and other and other != header["data_dir"]:
            raise ValueError(
                f"{old}: field 'data_dir': this is the latent cache of another dataset ({other}), "
                f"not of {header['data_dir']}; choose another --out, or pass --force to replace it"
            )
        if not same:
            msg = f"{out}: cache built by another tokenizer or from other data; rebuilding it"
            (tqdm.write if progress else print)(msg)
            shutil.rmtree(out / "episodes", ignore_errors=True)
    elif dir_entries(out):
        raise ValueError(f"{out}: directory exists and is not a latent cache; choose another --out")
    atomic_write_json(out / CACHE_FILE, {**header, "complete": False})
    ids = store.episode_ids()
    total = sum(header["episodes"].values())
    bar = tqdm(total=total, desc="encode", unit="frame", disable=not progress)
    start, encoded = time.time(), 0
    shape = tuple(tokenizer.latent_shape)
    for i in ids:
        path = _episode_path(out, i)
        n = header["episodes"][str(i)]
        if path.exists():
            try:
                done = np.load(path, mmap_mode="r")
                if done.shape == (n, *shape) and done.dtype == np.float16:
                    bar.update(n)
                    continue
            except Exception:  # unreadable (whatever numpy raises): encode it again
                pass
        latents = encode_frames(tokenizer, store.episode(i).frames, batch_size)
        buf = io.BytesIO()
        np.save(buf, latents, allow_pickle=False)
        atomic_write_bytes(path, buf.getvalue())
        encoded += n
        bar.update(n)
    bar.close()
    seconds = time.time() - start
    rate = encoded / seconds if encoded and seconds > 0 else None
    atomic_write_json(
        out / CACHE_FILE,
        {
            **header,
            "complete": True,
            "frames": total,
            "encode_seconds": round(seconds, 2),
            "frames_per_second": None if rate is None else round(rate, 1),
        },
    )
    return LatentCache.open(out, tokenizer=tokenizer, store=store)


class LatentCache:
    """Read access to a latent cache. Use :meth:`open`; arrays are float16 memory maps."""

    def __init__(self, root: Path, header: dict[str, Any]) -> None:
        self.root = root
        self.header = header
        self.latent_shape = tuple(header["latent_shape"])
        self.scales = tuple(header["scales"])
        self._lengths = {int(k): int(v) for k, v in header["episodes"].items()}
        self._arrays: dict[int, np.ndarray] = {}

    @classmethod
    def open(
        cls,
        root: str | Path,
        tokenizer: Tokenizer | None = None,
        store=None,
        tokenizer_fingerprint: str | None = None,
        data_fingerprint: str | None = None,
    ) -> LatentCache:
        """Open the cache at ``root``; refuses (StaleCacheError) a cache built by a different
        tokenizer or from different data than the ones given (by object or by fingerprint)."""
        root = Path(root)
        path = root / CACHE_FILE
        header = read_json(path, "latent cache index")
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise ValueError(f"{path}: field 'format' must be {FORMAT!r}")
        for key in (
            "tokenizer_fingerprint",
            "data_fingerprint",
            "latent_shape",
            "scales",
            "episodes",
        ):
            if key not in header:
                raise ValueError(f"{path}: missing field {key!r}")
        if not header.get("complete"):
            raise ValueError(f"{path}: cache is incomplete; rerun `sampo encode` to finish it")
        want_tok = tokenizer.fingerprint() if tokenizer is not None else tokenizer_fingerprint
        want_data = store.fingerprint() if store is not None else data_fingerprint
        if want_tok is not None and header["tokenizer_fingerprint"] != want_tok:
            raise StaleCacheError(
                f"{path}: built by tokenizer {header['tokenizer_fingerprint']}, not by the given "
                f"tokenizer {want_tok}; rerun `sampo encode` with this tokenizer"
            )
        other = header.get("data_dir")
        here = str(Path(store.root).resolve()) if store is not None else None
        if want_data is not None and header["data_fingerprint"] != want_data and other != here:
            raise StaleCacheError(
                f"{path}: the latent cache of another dataset ({other}), not of {here}; pass "
                f"the --cache of this dataset, or build one with `sampo encode`"
            )
        if want_data is not None and header["data_fingerprint"] != want_data:
            raise StaleCacheError(
                f"{path}: built from dataset {header['data_fingerprint']}, but the dataset is "
                f"now {want_data} (it changed); rerun `sampo encode`"
            )
        if tokenizer is not None and tuple(header["latent_shape"]) != tokenizer.latent_shape:
            raise StaleCacheError(f"{path}: field 'latent_shape' differs from the tokenizer's")
        return cls(root, header)

    @property
    def tokenizer_fingerprint(self) -> str:
        return self.header["tokenizer_fingerprint"]

    @property
    def data_fingerprint(self) -> str:
        return self.header["data_fingerprint"]

    def episode_ids(self) -> list[int]:
        return sorted(self._lengths)

    def __len__(self) -> int:
        return len(self._lengths)

    def length(self, index: int) -> int:
        return self._lengths[index]

    def episode(self, index: int) -> np.ndarray:
        """Normalised f^0 of every frame of an episode: float16 memmap ``(T, C, h, w)``."""
        if index not in self._arrays:
            if index not in self._lengths:
                raise KeyError(f"{self.root}: no episode {index} in the latent cache")
            path = _episode_path(self.root, index)
            if not path.exists():
                raise FileNotFoundError(f"{path}: latent cache file missing; rerun `sampo encode`")
            try:
                arr = np.load(path, mmap_mode="r", allow_pickle=False)
            except Exception as exc:  # whatever numpy raises on a corrupt header
                raise ValueError(f"{path}: corrupt latent cache file ({exc})") from None
            want = (self._lengths[index], *self.latent_shape)
            if arr.shape != want or arr.dtype != np.float16:
                raise ValueError(
                    f"{path}: shape/dtype {arr.shape} {arr.dtype}, expected {want} float16"
                )
            self._arrays[index] = arr
        return self._arrays[index]

    def f0(self, index: int, steps: slice | np.ndarray | None = None) -> torch.Tensor:
        """float32 tensor ``(T', C, h, w)`` of the chosen steps (all when ``steps`` is None)."""
        arr = self.episode(index)
        arr = arr if steps is None else arr[steps]
        return torch.from_numpy(np.asarray(arr, dtype=np.float32))

    def pyramid(self, index: int, steps: slice | np.ndarray | None = None) -> list[torch.Tensor]:
        """Equation (3) on cached f^0: ``[z^1, ..., z^S]``, each ``(T', C, s, s)``."""
        return build_pyramid(self.f0(index, steps), self.scales)
