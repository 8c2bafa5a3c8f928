"""Small tensor helpers the training objectives share (:mod:`sampo.world.losses`,
:mod:`sampo.world.control_losses`): random draws taken from a CPU generator, so that a seeded
objective draws the same numbers on every device, and the per-sample mean squared error that
stands for ``||.||^2`` in the paper's losses (a mean over elements, so the terms do not grow with
the latent size)."""

from __future__ import annotations

import torch


def normal(shape, generator, device) -> torch.Tensor:
    """N(0, I) of ``shape`` from ``generator``, drawn on the CPU, then moved to ``device``."""
    return torch.randn(shape, generator=generator).to(device)


def uniform(shape, generator, device) -> torch.Tensor:
    """U(0, 1) of ``shape`` from ``generator``, drawn on the CPU, then moved to ``device``."""
    return torch.rand(shape, generator=generator).to(device)


def per_sample_mse(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-sample mean squared error over all but the first dimension: ``(M,)``."""
    return (a.float() - b.float()).pow(2).flatten(1).mean(1)
