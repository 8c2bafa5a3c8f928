"""Training checkpoints: written atomically, verified on load, the newest K kept.

A checkpoint is a directory ``checkpoints/step_0000120/``::

    model.safetensors   the weights (shared/tied tensors handled by safetensors.save_model)
    ema.safetensors     the EMA weights, when EMA is on
    optimizer.pt        optimiser, LR scheduler and EMA counters
    rng.pt              python / numpy / torch (/ CUDA) RNG states of every rank
    state.json          step, data position (epoch, samples of the epoch consumed), counters
    manifest.json       size and sha256 of every file above, written last

It is assembled in a hidden temporary directory and renamed into place, so a crash leaves either
the complete checkpoint or none; a directory whose manifest is missing or does not match its
files is reported and skipped by ``find_latest``.
"""

from __future__ import annotations

import os
import pickle
import random
import re
import shutil
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_model, save_model
from torch import nn

from sampo.core.io import (
    atomic_save_torch,
    atomic_write_json,
    file_sha256,
    open_file_mode,
    read_json,
)

STEP_DIR = re.compile(r"^step_(\d{7,})$")
MANIFEST = "manifest.json"


def step_dir_name(step: int) -> str:
    return f"step_{step:07d}"


# ---------------------------------------------------------------- RNG states


def capture_rng() -> dict[str, Any]:
    """The RNG states of this process: python, numpy, torch CPU and its current CUDA device."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        # plain types and tensors only, so that torch.load(weights_only=True) reads it back
        "numpy": (
            kind,
            torch.from_numpy(keys.astype(np.int64)),
            int(pos),
            int(has_gauss),
            float(cached),
        ),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()  # this rank's device only
    return state


def restore_rng(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


@contextmanager
def isolated_rng(seed: int | None = None) -> Iterator[None]:
    """Run a block (evaluation, sampling) without disturbing the training RNG streams; with a
    seed, the block itself is reproducible."""
    saved = capture_rng()
    try:
        if seed is not None:
            seed_everything(seed)
        yield
    finally:
        restore_rng(saved)


# ---------------------------------------------------------------- writing


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_checkpoint(
    target: Path,
    model: nn.Module,
    optimizer_state: dict[str, Any],
    rng_states: list[dict[str, Any]],
    state: dict[str, Any],
    ema_model: nn.Module | None = None,
) -> Path:
    """Write a complete checkpoint directory at ``target`` (replacing one that is there)."""
    target = Path(target)
    tmp = target.parent / f".tmp-{target.name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        save_model(model, str(tmp / "model.safetensors"))
        open_file_mode(tmp / "model.safetensors")  # safetensors writes 0600
        if ema_model is not None:
            save_model(ema_model, str(tmp / "ema.safetensors"))
            open_file_mode(tmp / "ema.safetensors")
        atomic_save_torch(optimizer_state, tmp / "optimizer.pt")
        atomic_save_torch(rng_states, tmp / "rng.pt")
        atomic_write_json(tmp / "state.json", state)
        files = sorted(p.name for p in tmp.iterdir())
        manifest = {
            "step": state.get("step"),
            "files": {
                n: {"size": (tmp / n).stat().st_size, "sha256": file_sha256(tmp / n)} for n in files
            },
        }
        atomic_write_json(tmp / MANIFEST, manifest)
        _fsync_dir(tmp)
        if target.exists():
            old = target.parent / f".old-{target.name}-{os.getpid()}"
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
        _fsync_dir(target.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def prune_checkpoints(ckpt_root: Path, keep_last: int) -> list[Path]:
    """Delete all but the newest ``keep_last`` step directories; also leftover temporaries."""
    ckpt_root = Path(ckpt_root)
    if not ckpt_root.is_dir():
        return []
    removed = []
    for p in ckpt_root.iterdir():
        if p.name.startswith((".tmp-", ".old-")) and p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
    for p in list_checkpoints(ckpt_root)[:-keep_last] if keep_last > 0 else []:
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


# ---------------------------------------------------------------- reading


def list_checkpoints(ckpt_root: Path) -> list[Path]:
    """Step directories under ``ckpt_root``, oldest first (valid or not)."""
    ckpt_root = Path(ckpt_root)
    if not ckpt_root.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in ckpt_root.iterdir() if (m := STEP_DIR.match(p.name))]
    return [p for _, p in sorted(found)]


def verify_checkpoint(path: Path) -> str | None:
    """None if the checkpoint at ``path`` is complete and intact, else the reason it is not."""
    path = Path(path)
    if not (path / MANIFEST).exists():
        return f"{path}: no {MANIFEST} (an interrupted write?)"
    try:
        manifest = read_json(path / MANIFEST, "checkpoint manifest")
        files = manifest["files"]
    except (ValueError, KeyError, TypeError) as exc:
        return f"{path / MANIFEST}: unreadable ({exc})"
    for name, info in files.items():
        f = path / name
        if not f.exists():
            return f"{f}: missing"
        if f.stat().st_size != info["size"]:
            return f"{f}: size {f.stat().st_size} != {info['size']} recorded in the manifest"
        if file_sha256(f) != info["sha256"]:
            return f"{f}: checksum does not match the manifest (corrupt)"
    for name in ("optimizer.pt", "rng.pt"):  # what resuming unpickles: refused pickles too
        try:
            load_torch(path, name)
        except (OSError, ValueError) as exc:
            return str(exc)
    return None


def find_latest(candidates: list[Path]) -> Path | None:
    """The newest valid checkpoint among ``candidates`` (by recorded step), warning about and
    skipping any that is corrupt or partial."""
    dated = []
    for p in candidates:
        try:
            step = int(read_json(Path(p) / "state.json", "checkpoint state")["step"])
        except (FileNotFoundError, ValueError, KeyError, TypeError):
            step = -1
        dated.append((step, p))
    for _, p in sorted(dated, key=lambda x: x[0], reverse=True):
        problem = verify_checkpoint(p)
        if problem is None:
            return p
        warnings.warn(f"skipping checkpoint {p}: {problem}", RuntimeWarning, stacklevel=2)
    return None


def read_state(path: Path) -> dict[str, Any]:
    return read_json(Path(path) / "state.json", "checkpoint state")


def load_weights(model: nn.Module, path: Path, ema: bool = False, strict: bool = True) -> nn.Module:
    """Load a checkpoint's (EMA, if asked and present) weights into ``model``."""
    path = Path(path)
    f = path / (
        "ema.safetensors" if ema and (path / "ema.safetensors").exists() else "model.safetensors"
    )
    if not f.exists():
        raise FileNotFoundError(f"{f}: checkpoint weights not found")
    missing, unexpected = load_model(model, str(f), strict=False)
    if strict and (missing or unexpected):
        raise ValueError(
            f"{f}: weights do not fit the model: missing {missing}, unexpected {unexpected}"
        )
    return model


def load_torch(path: Path, name: str) -> Any:
    """``torch.load`` of a checkpoint file with ``weights_only=True``; a file it refuses (an
    object outside plain tensors and containers) or cannot read is a ValueError naming it."""
    f = Path(path) / name
    if not f.exists():
        raise FileNotFoundError(f"{f}: not found")
    try:
        return torch.load(f, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:  # an object a safe load refuses: never unpickled
        why = [x.strip() for x in str(exc).splitlines() if "WeightsUnpickler error" in x]
        raise ValueError(
            f"{f}: refused by torch.load(weights_only=True), it holds more than tensors and "
            f"plain containers ({why[0] if why else 'unsafe pickle'})"
        ) from None
    except (RuntimeError, EOFError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{f}: unreadable ({first})") from None
