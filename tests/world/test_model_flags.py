"""Every flag of Table V (and the loss ablations) builds a model that trains and rolls out: one
optimiser step gives a finite loss with exactly the terms the flags switch on, moves every
parameter the configuration uses (and no other), and a rollout has the right shapes."""

from __future__ import annotations

import pytest
import torch

from sampo.core.config import ConfigError
from tests.world.testkit import PoolTokenizer, actions, perturb, pyramid, tiny_config, tiny_model

TEACHER_FORCED = dict(p_roll=0.0, rollout_k=0)
ROLLOUT_AWARE = dict(p_roll=0.5, rollout_k=2)

# Table V, row by row (see sampo/model/config.py), with the training schedule of the row.
TABLE_V = {
    "continuous_renderer": (
        dict(
            planner="single",
            action_mode="adaln",
            rope="scale_index",
            lambda_noop=0.0,
            lambda_cf=0.0,
        ),
        TEACHER_FORCED,
    ),
    "temporal_planner": (
        dict(action_mode="adaln", rope="scale_index", lambda_noop=0.0, lambda_cf=0.0),
        TEACHER_FORCED,
    ),
    "acvf": (dict(rope="scale_index", lambda_noop=0.0, lambda_cf=0.0), TEACHER_FORCED),
    "noop_calibration": (dict(rope="scale_index", lambda_cf=0.0), TEACHER_FORCED),
    "counterfactual": (dict(rope="scale_index"), TEACHER_FORCED),
    "pc_rope": (dict(), TEACHER_FORCED),
    "sampo_pp": (dict(), ROLLOUT_AWARE),
}
# One flag at a time away from the full SAMPO++ row (rollout-aware unless said otherwise).
SINGLE_FLAGS = {
    "mode_concat": dict(action_mode="concat"),
    "mode_adaln": dict(action_mode="adaln"),
    "mode_crossattn": dict(action_mode="crossattn"),
    "action_free": dict(action_conditioned=False),
    "planner_single": dict(planner="single"),
    "rope_scale_index": dict(rope="scale_index"),
    "rope_none": dict(rope="none"),
    "no_cf": dict(lambda_cf=0.0),
    "no_noop": dict(lambda_noop=0.0),
    "no_plan": dict(lambda_plan=0.0),
    "no_roll": dict(lambda_roll=0.0),
    "acvf_head_only": dict(acvf_in_blocks=False),
    "in_batch_negatives": dict(cf_negative="in_batch"),
    "logit_normal_heun_history2": dict(
        tau_sampling="logit_normal", ode_solver="heun", renderer_history=2
    ),
    "task_heads": dict(reward_head=True, success_head=True, proprio_dim=3),
}
CASES = {f"table_v:{k}": v for k, v in TABLE_V.items()}
CASES.update({k: (v, ROLLOUT_AWARE) for k, v in SINGLE_FLAGS.items()})
CASES["teacher_forced"] = (dict(), TEACHER_FORCED)

B, T, H, N = 3, 4, 3, 3  # clips, window, rollout horizon, candidates


def _batch(cfg):
    lat = pyramid(B, T, cfg.latent_channels, seed=11)
    act = actions(B, T - 1, seed=12)
    noop = torch.zeros(B, T - 1, dtype=torch.bool)
    noop[:, 0] = True  # near-null first step of every clip
    act[:, 0] *= 0.01
    labels = {}
    if cfg.reward_head:
        labels["rewards"] = torch.randn(B, T - 1)
    if cfg.success_head:
        labels["success"] = (torch.rand(B, T - 1) > 0.5).float()
    if cfg.proprio_dim:
        labels["state"] = torch.randn(B, T, cfg.proprio_dim)
    return lat, (act if cfg.action_conditioned else None), noop, labels


def _expected_terms(cfg, schedule) -> set[str]:
    terms = {"flow", "total"}
    if cfg.lambda_plan > 0:
        terms.add("plan")
    if cfg.lambda_cf > 0 and cfg.action_conditioned:
        terms |= {"cf", "cf_valid_frac"}
    if cfg.lambda_noop > 0 and cfg.uses_acvf:
        terms.add("noop")
    if cfg.lambda_roll > 0 and schedule["rollout_k"] > 0:
        terms.add("roll")
    for flag, name in (("reward_head", "reward"), ("success_head", "success")):
        if getattr(cfg, flag):
            terms.add(name)
    if cfg.proprio_dim:
        terms.add("proprio")
    return terms


@pytest.mark.parametrize("name", list(CASES))
def test_flag_combination_builds_trains_and_rolls_out(name):
    overrides, schedule = CASES[name]
    model = perturb(tiny_model(seed=1, **overrides), seed=2)  # every weight off its init
    cfg = model.cfg
    lat, act, noop, labels = _batch(cfg)

    # ---- one optimiser step
    before = {k: p.detach().clone() for k, p in model.named_parameters()}
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    loss, terms = model.loss(lat, act, noop_mask=noop, generator=g, **schedule, **labels)
    assert torch.isfinite(loss) and loss > 0
    assert all(torch.isfinite(v).all() for v in terms.values())
    flow = {"flow"} | {f"flow_s{s}" for s in range(cfg.num_scales)}
    assert set(terms) - flow == _expected_terms(cfg, schedule) - {"flow"}, name
    opt.zero_grad()
    loss.backward()
    unused = {"planner.aux."} if cfg.lambda_plan == 0 else set()  # g_s only serves L_plan
    for k, p in model.named_parameters():
        has_grad = p.grad is not None and p.grad.abs().max() > 0
        assert has_grad != any(k.startswith(u) for u in unused), f"{name}: gradient of {k}"
    opt.step()
    for k, p in model.named_parameters():
        moved = not torch.equal(p.detach(), before[k])
        assert moved != any(k.startswith(u) for u in unused), f"{name}: update of {k}"

    # ---- rollout from frames through a tokenizer, N candidates sharing one context
    tok = PoolTokenizer()
    frames = torch.randint(
        0, 256, (1 if cfg.action_conditioned else N, 2, 64, 64, 3), dtype=torch.uint8
    )
    kw = dict(tokenizer=tok, seed=0, return_velocities=True)
    if cfg.action_conditioned:
        out = model.rollout(frames, actions(N, H, seed=13), context_actions=actions(1, 1), **kw)
    else:
        out = model.rollout(frames, None, horizon=H, **kw)
    c = cfg.latent_channels
    assert [tuple(z.shape) for z in out.latents] == [(N, H, c, s, s) for s in cfg.scales]
    assert all(torch.isfinite(z).all() for z in out.latents)
    assert tuple(out.frames.shape) == (N, H, 3, 64, 64)
    assert torch.isfinite(out.frames).all()
    if cfg.uses_acvf:
        for parts in (out.drift, out.control):
            assert [tuple(z.shape) for z in parts] == [(N, H, c, s, s) for s in cfg.scales]
            assert all(torch.isfinite(z).all() for z in parts)
    else:
        assert out.drift is None and out.control is None
    heads = {
        "rewards": ((N, H), cfg.reward_head),
        "success": ((N, H), cfg.success_head),
        "proprio": ((N, H, 3), cfg.proprio_dim > 0),
    }
    for head, (shape, on) in heads.items():
        value = getattr(out, head)
        if on:
            assert tuple(value.shape) == shape and torch.isfinite(value).all(), head
        else:
            assert value is None, head
    assert model.training  # the rollout restores the training mode it found


def test_action_free_model_has_no_action_pathway():
    model = tiny_model(action_conditioned=False)
    names = [k for k, _ in model.named_parameters()]
    assert not [k for k in names if "action" in k or "psi" in k or ".acvf" in k or "null" in k]
    assert model.renderer.mode == "none"
    lat = pyramid(2, 3)
    loss, terms = model.loss(lat, None)
    assert torch.isfinite(loss) and "cf" not in terms


@pytest.mark.parametrize(
    "key, value",
    [("action_mode", "film"), ("planner", "dual"), ("rope", "alibi"), ("ode_steps", [2, 2])],
)
def test_unknown_flag_values_are_rejected_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=f"model.{key}"):
        tiny_config(**{key: value})
