"""A tiny SAMPO++ world model (ACVF, multi-scale planner, PC-RoPE; flow + plan objectives,
teacher-forced) overfits a few real PushT clips: its one-step predictions beat copying the last
frame by a wide margin, and only with the actions that were really taken.

The error is the latent MSE on the finest scale z^S = f^0 (the normalised latent of the stand-in
tokenizer of ``pusht_clips``), averaged over every transition of the clips and two noise seeds;
each prediction is sampled with 8 Euler steps from the ground-truth history."""

from __future__ import annotations

import pytest
import torch

from sampo.tokenizer.pyramid import build_pyramid
from sampo.world import WorldModel, WorldModelConfig
from sampo.world.losses import one_step_predictions
from tests.world.pusht_clips import PoolTokenizer, pusht_clips

N_CLIPS, N_FRAMES, STEPS, LR = 4, 8, 400, 1e-2
SCALES = [1, 2, 4, 8]


def _config() -> WorldModelConfig:
    cfg = WorldModelConfig(
        scales=list(SCALES),
        latent_channels=12,
        planner_dim=64,
        planner_depth=1,
        planner_heads=4,
        renderer_dim=64,
        renderer_depth=2,
        renderer_heads=4,
        action_embed_dim=32,
        mask_hidden=16,
        max_history=4,
        inference_dtype="float32",
        lambda_cf=0.0,  # kept out for speed: the factual flow loss alone must find the action
        lambda_roll=0.0,
    )
    cfg.validate()
    return cfg


def _error(model, latents, actions, seeds=(100, 101)) -> float:
    errs = []
    for seed in seeds:
        g = torch.Generator().manual_seed(seed)
        pred = one_step_predictions(model, latents, actions, generator=g, steps=8)
        errs.append(float((pred[-1][:, 1:] - latents[-1][:, 1:]).pow(2).mean()))
    return sum(errs) / len(errs)


def _overfit(clip_seed: int = 0, model_seed: int = 0) -> tuple[float, float, float, dict]:
    """Train on the clips; return the untrained, copy-last, true-action and wrong-action errors."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        frames, acts = pusht_clips(N_CLIPS, N_FRAMES, seed=clip_seed)
        tok = PoolTokenizer().fit(frames.reshape(-1, 64, 64, 3))
        f0 = tok.encode(frames.reshape(-1, 64, 64, 3)).view(N_CLIPS, N_FRAMES, 12, 8, 8)
        latents, actions = build_pyramid(f0, SCALES), torch.as_tensor(acts)

        torch.manual_seed(model_seed)
        model = WorldModel(_config())
        opt = torch.optim.AdamW(model.parameters(), lr=LR, weight_decay=0.0)
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=LR, total_steps=STEPS, pct_start=0.1
        )
        g = torch.Generator().manual_seed(model_seed)
        model.eval()
        untrained = _error(model, latents, actions)
        model.train()
        for _ in range(STEPS):
            loss, _ = model.loss(latents, actions, generator=g)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
        model.eval()

        copy_last = float((f0[:, 1:] - f0[:, :-1]).pow(2).mean())
        true = _error(model, latents, actions)
        wrong = {
            "negated": _error(model, latents, -actions),
            "another clip's": _error(model, latents, actions.roll(1, dims=0)),
            "no-op": _error(model, latents, torch.zeros_like(actions)),
        }
    finally:
        torch.set_num_threads(threads)
    return untrained, copy_last, true, wrong


@pytest.mark.slow
def test_tiny_model_overfits_pusht_clips_and_needs_the_true_actions():
    untrained, copy_last, true, wrong = _overfit()
    report = f"untrained {untrained:.4f}, copy-last {copy_last:.4f}, true {true:.4f}, {wrong}"
    print(report)
    assert untrained > copy_last, report  # the bar is not met by construction
    assert true < 0.7 * copy_last, report  # observed: 0.34 - 0.52 over three seed pairs
    for name, err in wrong.items():  # observed: 1.7x - 5x the true-action error
        assert err > 1.25 * true, f"{name} actions: {report}"
