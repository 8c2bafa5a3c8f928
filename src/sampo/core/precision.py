"""Mixed precision: bfloat16 autocast where the hardware has bf16 units, float32 otherwise.

The paper trains in bfloat16 (Sec. IV, implementation details). Parameters and optimiser state
stay float32; only the forward pass runs under ``torch.autocast``. ``precision="auto"`` picks bf16
on a CUDA GPU that supports it and on a CPU with bf16 matrix units (Intel AMX tiles or AVX512-BF16),
checked at run time by a tiny autocast matmul; fp32 elsewhere. ``fp32`` is exact and is what the
reproducibility tests use.
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from collections.abc import Iterator

import torch

PRECISIONS = ("auto", "bf16", "fp32")


def cpu_has_amx() -> bool:
    """Whether this CPU has Intel AMX tiles."""
    return bool(getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)())


def _cpu_has_bf16_units() -> bool:
    avx512_bf16 = getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)()
    return bool((cpu_has_amx() or avx512_bf16) and torch.backends.mkldnn.is_available())


def _probe(device_type: str) -> bool:
    """A 16x16 matmul under bf16 autocast runs and returns exact bf16 results."""
    try:
        device = torch.device(device_type)
        a = torch.ones(16, 16, device=device)
        with torch.autocast(device_type=device_type, dtype=torch.bfloat16):
            y = a @ a
        return y.dtype == torch.bfloat16 and float(y[0, 0]) == 16.0
    except (RuntimeError, TypeError):
        return False


@functools.cache
def bf16_supported(device_type: str) -> bool:
    """Whether bf16 autocast is fast on this device type ('cuda' or 'cpu')."""
    if device_type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported() and _probe("cuda")
    if device_type == "cpu":
        return _cpu_has_bf16_units() and _probe("cpu")
    return False


def resolve_precision(requested: str, device: torch.device) -> str:
    """'auto' | 'bf16' | 'fp32' -> the precision actually used, 'bf16' or 'fp32'."""
    if requested not in PRECISIONS:
        raise ValueError(f"precision: must be one of {PRECISIONS}, got {requested!r}")
    if requested == "fp32":
        return "fp32"
    if bf16_supported(device.type):
        return "bf16"
    if requested == "bf16":
        if device.type in ("cpu", "cuda") and _probe(device.type):
            warnings.warn(
                f"precision=bf16 on {device.type} without bf16 units: it runs, but slowly",
                RuntimeWarning,
                stacklevel=2,
            )
            return "bf16"
        raise ValueError(f"precision=bf16: bfloat16 autocast does not work on {device}")
    return "fp32"


@contextlib.contextmanager
def autocast(precision: str, device: torch.device) -> Iterator[None]:
    """bf16 autocast for ``precision == 'bf16'``, a no-op for 'fp32'."""
    if precision == "bf16":
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16):
            yield
    else:
        yield
