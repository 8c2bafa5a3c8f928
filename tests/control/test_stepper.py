"""LatentStepper (what WorldModelEnv and the vector env advance) samples on the fast path of
sampo.world.sampler by default and computes the reference path's numbers with it: bit for bit in
bf16, to float32 rounding in float32 (the bounds of tests/world/test_sampler.py), heads included,
and the advanced slots lead to the same next frame."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sampo.control.stepper import LatentStepper
from sampo.world import sampler as sampler_module
from tests.helpers.task_world import task_model
from tests.world.testkit import PoolTokenizer, actions, bf16_agree, pyramid

N = 3


def _two_steps(stepper: LatentStepper):
    """Three slots from different contexts, advanced twice with fixed actions and noise."""
    rng = np.random.default_rng(0)
    slots = [
        stepper.start(
            pyramid(1, 2, stepper.cfg.latent_channels, seed=i), actions(1, 1, seed=10 + i)
        )
        for i in range(N)
    ]
    outs = []
    for k in range(2):
        noise = [
            torch.from_numpy(np.stack([stepper.draw_noise(rng)[s] for _ in range(N)]))
            for s in range(stepper.cfg.num_scales)
        ]
        out = stepper.step(slots, actions(N, 1, seed=20 + k)[:, 0], noise)
        outs.append(out)
        slots = out.slots
    return outs


def _parts(outs):
    return [t for o in outs for t in [*o.latents, o.reward, o.success, o.proprio]]


@pytest.mark.parametrize("dtype", ["bfloat16", "float32"])
def test_stepper_fast_path_matches_the_reference(dtype, monkeypatch):
    model = task_model()
    calls = []
    orig = sampler_module.FastSampler.sample_next
    monkeypatch.setattr(
        sampler_module.FastSampler, "sample_next",
        lambda self, *a, **k: calls.append(1) or orig(self, *a, **k),
    )  # fmt: skip
    fast = _two_steps(LatentStepper(model, PoolTokenizer(), dtype=dtype))
    assert len(calls) == 2  # one batched fast pass per step
    ref = _two_steps(LatentStepper(model, PoolTokenizer(), dtype=dtype, fast=False))
    assert len(calls) == 2  # fast=False: the reference WorldModel.sample_next
    pairs = list(zip(_parts(ref), _parts(fast)))
    if dtype == "bfloat16":  # bit for bit where this CPU's bf16 products are exact
        assert bf16_agree([a for a, _ in pairs], [b for _, b in pairs])
    else:
        assert max(float((a - b).abs().max()) for a, b in pairs) < 2e-5
    assert float(ref[-1].latents[-1].std()) > 0.05  # not a vacuous (constant) step
