"""Schedules are pure functions of the step: warm-up + cosine LR, and the self-forcing schedule of
Sec. III-E (p_roll of eq. 22, rollout batches, horizon K and weights omega of eq. 23)."""

from __future__ import annotations

import math

import pytest
import torch

from sampo.core.config import ConfigError, load_config
from sampo.engine import TrainConfig
from sampo.engine.optim import lr_factor
from sampo.world.losses import mix_history
from sampo.world.self_forcing import (
    RolloutScheduleConfig,
    is_rollout_batch,
    omega_weights,
    p_roll,
    rollout_horizon,
    rollout_state,
)
from sampo.world.train import load_world_config


def test_lr_warms_up_linearly_then_decays_by_cosine_to_the_floor():
    f = [lr_factor(i, warmup_steps=10, total_steps=110, min_ratio=0.1) for i in range(111)]
    assert f[0] == pytest.approx(0.1)  # the first update already moves
    assert f[:10] == pytest.approx([(i + 1) / 10 for i in range(10)])
    assert f[10] == pytest.approx(1.0)
    decay = f[10:]
    assert all(a >= b for a, b in zip(decay, decay[1:]))
    assert f[60] == pytest.approx(0.1 + 0.9 * 0.5)  # half-way down the cosine
    assert f[110] == pytest.approx(0.1)
    assert lr_factor(500, 10, 110, 0.1) == pytest.approx(0.1)  # stays at the floor
    assert lr_factor(0, 0, 100) == pytest.approx(1.0)  # no warm-up


def test_teacher_forced_ablation_never_self_forces():
    cfg = RolloutScheduleConfig(enabled=False, p_roll_end=0.9, rollout_prob=1.0)
    for step in (0, 10, 10_000, 10**6):
        s = rollout_state(step, cfg, seed=0)
        assert (s.p_roll, s.rollout_batch, s.horizon, s.omega) == (0.0, False, 0, ())


def test_p_roll_anneals_from_start_to_end_after_the_start_step():
    cfg = RolloutScheduleConfig(
        enabled=True, start_step=100, p_roll_start=0.1, p_roll_end=0.5, anneal_steps=200
    )
    assert p_roll(50, cfg) == 0.0  # teacher forced before start_step
    values = [p_roll(s, cfg) for s in range(100, 400)]
    assert values[0] == pytest.approx(0.1)
    assert p_roll(200, cfg) == pytest.approx(0.3)
    assert p_roll(300, cfg) == pytest.approx(0.5) and p_roll(10**6, cfg) == pytest.approx(0.5)
    assert all(a <= b for a, b in zip(values, values[1:]))
    cos = RolloutScheduleConfig(enabled=True, p_roll_end=1.0, anneal_steps=100, anneal="cosine")
    assert p_roll(50, cos) == pytest.approx(0.5)
    assert p_roll(25, cos) == pytest.approx(0.5 * (1 - math.cos(math.pi / 4)))


def test_horizon_grows_in_equal_stages_from_k_start_to_k_max():
    cfg = RolloutScheduleConfig(enabled=True, k_start=1, k_max=4, k_ramp_steps=400)
    ks = [rollout_horizon(s, cfg) for s in range(0, 600)]
    assert ks[0] == 1 and ks[-1] == 4
    assert all(a <= b for a, b in zip(ks, ks[1:]))
    assert sorted(set(ks)) == [1, 2, 3, 4]
    assert [ks.count(k) for k in (1, 2, 3)] == [100, 100, 100]  # equal stages
    assert rollout_horizon(0, RolloutScheduleConfig(enabled=True, k_max=3, k_ramp_steps=0)) == 3


def test_rollout_batches_have_the_configured_rate_and_are_pure_functions_of_the_step():
    cfg = RolloutScheduleConfig(enabled=True, rollout_prob=0.25)
    draws = [is_rollout_batch(s, cfg, seed=3) for s in range(4000)]
    rate = sum(draws) / len(draws)
    assert abs(rate - 0.25) < 4 * math.sqrt(0.25 * 0.75 / 4000)
    assert draws == [is_rollout_batch(s, cfg, seed=3) for s in range(4000)]  # no hidden state
    assert draws != [is_rollout_batch(s, cfg, seed=4) for s in range(4000)]
    never = RolloutScheduleConfig(enabled=True, rollout_prob=0.0)
    assert not any(is_rollout_batch(s, never, 0) for s in range(200))


def test_omega_weights_per_scale_and_horizon():
    cfg = RolloutScheduleConfig(
        enabled=True, omega_scale=[1.0, 0.5], omega_horizon_decay=0.5, omega_normalize=False
    )
    assert omega_weights(3, cfg, num_scales=2) == (
        (1.0, 0.5),
        (0.5, 0.25),
        (0.25, 0.125),
    )
    normed = RolloutScheduleConfig(enabled=True, omega_scale=[1.0, 1.0, 0.5, 0.25])
    w = omega_weights(4, normed)
    assert [sum(row[s] for row in w) for s in range(4)] == pytest.approx([1.0, 1.0, 0.5, 0.25])
    single = RolloutScheduleConfig(enabled=True, omega_scale=[2.0], omega_normalize=False)
    assert omega_weights(1, single, num_scales=3) == ((2.0, 2.0, 2.0),)
    with pytest.raises(ConfigError, match="omega_scale"):
        omega_weights(2, normed, num_scales=3)


def test_mix_history_keeps_ground_truth_with_probability_one_minus_p_roll_with_sg():
    g = torch.Generator().manual_seed(0)
    z = torch.zeros(400, 50, 1, 1, 1, requires_grad=True)  # (B, T, C, H, W): truth 0
    z_hat = torch.ones(400, 50, 1, 1, 1, requires_grad=True)  # predictions 1
    (mixed,) = mix_history([z], [z_hat], 0.3, generator=g)
    taken = mixed[:, 1:].detach().flatten()
    assert abs(taken.mean().item() - 0.3) < 0.01  # a prediction replaces a frame w.p. p_roll
    assert torch.equal(mixed[:, 0].detach(), z[:, 0].detach())  # frame 0 always keeps the truth
    mixed.sum().backward()
    assert z_hat.grad is None  # sg(z_hat): no gradient through the reused prediction
    assert torch.equal(z.grad.flatten(1)[:, 1:], 1 - taken.view(400, 49))
    assert mix_history([z], [z_hat], 0.0)[0].detach().eq(0).all()


def test_train_config_validates_and_names_the_bad_key():
    overrides = ["train.steps=100", "train.warmup_steps=10", "rollout.enabled=true"]
    cfg = load_world_config(None, overrides)
    assert cfg.rollout.enabled and cfg.train.betas == [0.9, 0.999] and cfg.train.lr == 1e-4
    with pytest.raises(ConfigError, match="rollout.k_max"):
        load_world_config(None, ["train.warmup_steps=0", "rollout.k_max=0"]).validate()
    with pytest.raises(ConfigError, match="rollout.enabled"):  # the old key, with a hint
        load_world_config(None, ["train.rollout.enabled=true"])
    with pytest.raises(ConfigError, match="warmup_steps"):
        load_config(TrainConfig, overrides=["steps=100"])  # paper's 5k warm-up > 100 steps
    with pytest.raises(ConfigError, match="precision"):
        load_config(TrainConfig, overrides=["warmup_steps=0", "precision=fp16"])
    with pytest.raises(ConfigError, match="no_such_key"):
        load_config(TrainConfig, overrides=["no_such_key=1"])
