"""Atomic file writes: every file sampo writes goes to a temporary name first, then is renamed.

A crash half-way through a write leaves the old file (or no file) in place, never a truncated one.
"""

from __future__ import annotations

import hashlib
import json
import lzma
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

# A safetensors file may be kept xz-compressed beside where it is expected (``NAME.safetensors.xz``,
# as the models shipped inside the package are): load_checked_state reads either.
XZ_SUFFIX = ".xz"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give; mkstemp alone gives 0600


def open_file_mode(path: str | os.PathLike) -> None:
    """Give ``path`` the mode ``open()`` would have (0644 under umask 022): a file written
    through ``mkstemp`` or by safetensors is 0600, unreadable to the others sharing a run."""
    os.chmod(path, _FILE_MODE)


def _atomic(path: Path, write: Callable[[BinaryIO], None]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        open_file_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    _atomic(path, lambda f: f.write(data))


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, allow_nan=False) + "\n")


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 hex digest of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_json(path: Path, what: str = "file") -> Any:
    """Read JSON, with an error that names the file when it is missing or corrupt."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: {what} not found")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: corrupt {what} (not valid JSON: {exc})") from exc


def atomic_save_torch(obj: Any, path: Path) -> None:
    """torch.save through a temporary file."""
    import torch

    _atomic(Path(path), lambda f: torch.save(obj, f))


def atomic_save_safetensors(
    tensors: dict[str, Any], path: Path, metadata: dict | None = None
) -> None:
    """safetensors.torch.save through a temporary file."""
    from safetensors.torch import save

    data = save({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, metadata=metadata)
    atomic_write_bytes(Path(path), data)


def state_fingerprint(config: dict, state: dict[str, Any]) -> str:
    """A short hash of a config and every tensor of a state dict (name, dtype, shape, bytes):
    changes when any of them does."""
    import torch

    h = hashlib.sha256(json.dumps(config, sort_keys=True).encode())
    for name, t in sorted(state.items()):
        t = t.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()[:16]


def load_checked_state(
    weights: Path, model: Any, what: str, config_file: Path | str, zero_init_missing: tuple = ()
) -> list[str]:
    """Load the safetensors file ``weights`` into ``model`` after checking it: present, readable,
    the tensors the model's config (from ``config_file``, or a ``str`` saying where the config
    came from) needs with their shapes, all finite.
    Every error names the file; ``what`` names the kind of weights ("tokenizer", ...).
    ``zero_init_missing``: name prefixes of tensors the file may lack where the model's value is
    all zeros (an addition that starts as the network without it); returns the names so kept."""
    import torch
    from safetensors import SafetensorError
    from safetensors.torch import load as load_safetensors_bytes
    from safetensors.torch import load_file

    weights = Path(weights)
    packed = weights.with_name(weights.name + XZ_SUFFIX)
    if not weights.exists() and packed.exists():
        weights = packed
    if not weights.exists():
        raise FileNotFoundError(f"{weights}: {what} weights not found")
    try:
        if weights.name.endswith(XZ_SUFFIX):
            state = load_safetensors_bytes(lzma.decompress(weights.read_bytes()))
        else:
            state = load_file(str(weights))
    except (SafetensorError, OSError, lzma.LZMAError) as exc:
        raise ValueError(f"{weights}: corrupt {what} weights ({exc})") from None
    expected = model.state_dict()
    needs = config_file if isinstance(config_file, str) else f"the config in {config_file}"
    missing = sorted(set(expected) - set(state))
    kept = [k for k in missing if k.startswith(tuple(zero_init_missing)) and not expected[k].any()]
    missing = [k for k in missing if k not in kept]
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ValueError(f"{weights}: missing tensors {missing[:5]}, unexpected {unexpected[:5]}")
    for name, t in state.items():
        if t.shape != expected[name].shape:
            raise ValueError(
                f"{weights}: tensor {name!r} has shape {tuple(t.shape)}, {needs} needs "
                f"{tuple(expected[name].shape)}"
            )
        if t.is_floating_point() and not torch.isfinite(t).all():
            raise ValueError(f"{weights}: tensor {name!r} holds NaN or inf")
    model.load_state_dict({**{k: expected[k] for k in kept}, **state})
    return kept
