"""Choosing and batching indices: the helpers every evaluation loop shares."""

from __future__ import annotations

import numpy as np


def spread(items: list, n: int) -> list:
    """``n`` items spread evenly over ``items`` (all of them when ``n >= len(items)``)."""
    if n >= len(items):
        return list(items)
    idx = np.linspace(0, len(items) - 1, n).round().astype(np.int64)
    return [items[i] for i in idx]


def batch_slices(n: int, size: int) -> list[slice]:
    """Consecutive slices of at most ``size`` covering ``range(n)``."""
    if size <= 0:
        raise ValueError(f"batch size must be positive, got {size}")
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]
