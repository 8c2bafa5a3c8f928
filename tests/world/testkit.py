"""Shared helpers of the world-model tests: a tiny config, random latent pyramids, a way to
move every weight off its (partly zero) initialisation so that tests cannot pass vacuously, and
where this CPU's bf16 products are exact."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from sampo.core.precision import bf16_supported, cpu_has_amx
from sampo.tokenizer.pyramid import build_pyramid
from sampo.world import WorldModel, WorldModelConfig

SCALES = [1, 2, 4, 8]

# Where a product's bits depend on the CPU: the kernels of an Intel AVX-512 / AMX CPU give the
# reference's bits; an AVX2-only CPU (AMD EPYC here) sums in another order by shape, and so does a
# Zen-class AMD EPYC with AVX-512 (measured 2026-12-25, fp32 and bf16 alike).
AVX512 = torch.backends.cpu.get_cpu_capability().startswith("AVX512")
NATIVE_BF16 = bf16_supported("cpu")
AMX = cpu_has_amx()  # Intel AMX tiles


def _intel() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("vendor_id") and "GenuineIntel" in line for line in f)
    except OSError:
        return False


# float32 one-step products are bit for bit on Intel AVX-512 CPUs (the AMX Xeon, measured); MKL's
# kernels on the AVX-512 AMD EPYC sum in another order, as on AVX2-only CPUs
FP32_EXACT = AVX512 and _intel()
# bf16 rollouts are bit for bit where the CPU has AMX or only AVX2 (AMD EPYC), both measured.
# Elsewhere oneDNN picks kernels by shape and thread count and the fused path's bound applies:
# on an AVX-512 Xeon without bf16 units (emulated bf16) 4 of the 20 fast-path cases of
# tests/world/test_sampler.py differed from the reference at 2 threads (1 of 20 at one thread),
# and on a Zen-class EPYC with avx512_bf16 but no AMX (2026-12-25, 2 threads) 1 of the 20 did,
# with the rollout of the weight-cache test and both bf16 cases of test_scale_packing.py, by
# bf16 rounding carried through the frames.
BF16_EXACT = AMX or not AVX512


def bf16_agree(ref: Sequence[torch.Tensor], got: Sequence[torch.Tensor]) -> bool:
    """Bit for bit where ``BF16_EXACT``, else within 5 % of the largest reference value (a few
    bf16 ulps carried through the frames: the bound of the fused path)."""
    assert len(ref) == len(got)
    if BF16_EXACT:
        return all(torch.equal(a, b) for a, b in zip(ref, got))
    scale = max(float(a.abs().max()) for a in ref)
    return max(float((a.float() - b.float()).abs().max()) for a, b in zip(ref, got)) < 0.05 * scale


def tiny_config(**overrides) -> WorldModelConfig:
    base = dict(
        scales=list(SCALES),
        latent_channels=4,
        action_dim=2,
        planner_dim=32,
        planner_depth=2,
        planner_heads=2,
        renderer_dim=32,
        renderer_depth=2,
        renderer_heads=2,
        action_embed_dim=16,
        mask_hidden=8,
        head_hidden=16,
        max_history=4,
        ode_steps=[2, 2, 2, 2],
        inference_dtype="float32",
    )
    base.update(overrides)
    cfg = WorldModelConfig(**base)
    cfg.validate()
    return cfg


def tiny_model(seed: int = 0, **overrides) -> WorldModel:
    torch.manual_seed(seed)
    return WorldModel(tiny_config(**overrides))


def pyramid(
    b: int, t: int, channels: int = 4, seed: int = 0, scales: list[int] | None = None
) -> list[torch.Tensor]:
    """A random latent pyramid ``[(b, t, channels, s, s)]`` over ``scales`` (default SCALES)."""
    scales = list(scales or SCALES)
    g = torch.Generator().manual_seed(seed)
    return build_pyramid(torch.randn(b, t, channels, scales[-1], scales[-1], generator=g), scales)


def actions(b: int, t: int, dim: int = 2, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, t, dim, generator=g) * 2 - 1


@torch.no_grad()
def perturb(model: torch.nn.Module, std: float = 0.1, seed: int = 0) -> torch.nn.Module:
    """Add noise to every parameter, including the zero-initialised gates and eta_s."""
    g = torch.Generator().manual_seed(seed)
    for p in model.parameters():
        p.add_(torch.randn(p.shape, generator=g) * std)
    return model


def train_steps(model: WorldModel, n: int, b: int = 3, t: int = 4, lr: float = 1e-2, **loss_kw):
    """A few optimiser steps on random data with random (non-zero) actions."""
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    lat, act = pyramid(b, t, model.cfg.latent_channels, seed=5), actions(b, t - 1, seed=6)
    g = torch.Generator().manual_seed(0)
    for _ in range(n):
        loss, _ = model.loss(lat, act if model.cfg.action_conditioned else None, generator=g,
                             **loss_kw)  # fmt: skip
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model


class PoolTokenizer:
    """Stand-in for sampo.tokenizer: ``encode`` 8x8 average pooling of 64x64 frames to 8x8, first
    ``channels`` of (RGB, mean), centred; ``decode`` nearest upsampling."""

    scales = tuple(SCALES)

    def encode(self, frames) -> torch.Tensor:
        x = torch.as_tensor(frames).float().permute(0, 3, 1, 2) / 255.0  # (N, 3, 64, 64)
        x = torch.nn.functional.avg_pool2d(x, 8)
        return torch.cat([x, x.mean(1, keepdim=True)], dim=1) * 4 - 2  # (N, 4, 8, 8)

    def decode(self, f0: torch.Tensor) -> torch.Tensor:
        x = (f0[:, :3] + 2) / 4
        return torch.nn.functional.interpolate(x, scale_factor=8, mode="nearest").clamp(0, 1)
