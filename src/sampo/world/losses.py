"""The training objectives of paper section III, combined as equation (24).

``L = L_Flow + λ_plan L_plan + λ_cf L_cf + λ_noop L_noop + λ_roll L_roll`` (+ the task heads when
their labels are given). Squared norms ``||.||^2`` are taken as means over elements (a constant
rescaling absorbed by the weights), so the terms do not grow with the latent size.

- ``L_Flow`` (eq. 9-12): every transition t -> t+1 of the window and every scale in one batched
  renderer call, the coarser scales of the next frame taken from the encoded ground truth
  (noised by ``coarse_noise``, or replaced by the model's own samples with probability
  ``coarse_generated``: :mod:`sampo.world.coarse_condition`);
- ``L_plan`` (eq. 8): ``sum_s alpha_s ||g_s(h_{t+1}^s) - sg(Pool_s(z_{t+1}^s))||^2``;
- ``L_cf`` (eq. 16-17) and ``L_noop`` (eq. 18), ACVF's objectives:
  :mod:`sampo.world.control_losses`;
- ``L_roll`` (eq. 23): a truncated K-step rollout, generated with ``roll_ode_steps`` Euler steps
  with gradients, fed back as stopped-gradient history;
- rollout-aware history (eq. 22): with ``p_roll > 0`` each history frame r >= 1 is replaced, with
  probability p_roll, by the model's stopped-gradient one-step prediction of it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from sampo.world.coarse_condition import flow_coarse_condition
from sampo.world.control_losses import counterfactual_loss, noop_loss
from sampo.world.loss_ops import normal, per_sample_mse, uniform
from sampo.world.motion_weight import motion_weights, weighted_mse
from sampo.world.planner import PlannerCache


def history_windows(z: torch.Tensor, k: int) -> torch.Tensor:
    """``(B, T, C, H, W) -> (B, T, K, C, H, W)``: frames t-K+1..t (left-padded with frame 0)."""
    t = z.shape[1]
    idx = (torch.arange(t).unsqueeze(1) - k + 1 + torch.arange(k).unsqueeze(0)).clamp_min(0)
    return z[:, idx.to(z.device)]


def sample_flow_time(n: tuple[int, ...], mode: str, generator, device) -> torch.Tensor:
    if mode == "logit_normal":
        return torch.sigmoid(normal(n, generator, device))
    return uniform(n, generator, device)


@torch.no_grad()
def one_step_predictions(model, latents, actions, generator=None, steps: int | None = None):
    """The model's one-step predictions ``z^_r`` of frames r = 1..T-1 from the ground-truth
    history (one planner pass, all frames sampled in one batch); frame 0 is kept. Same layout as
    ``latents``."""
    cfg = model.cfg
    b, t = latents[0].shape[:2]
    m = b * (t - 1)
    states = model.planner(latents, actions)
    st = [h[:, : t - 1].reshape(m, -1) for h in states]
    hist = [history_windows(z, cfg.renderer_history)[:, : t - 1].flatten(0, 1) for z in latents]
    act = None if actions is None else actions.reshape(m, -1)
    nxt = model.sample_next(
        st, hist, act, generator=generator, steps=steps or cfg.roll_ode_steps, solver="euler"
    )
    return [
        torch.cat([z[:, :1], p.view(b, t - 1, *p.shape[1:]).to(z.dtype)], dim=1)
        for z, p in zip(latents, nxt.latents)
    ]


def mix_history(latents, predictions, p_roll: float, generator=None):
    """Equation (22): ``z-_r = m_r z_r + (1 - m_r) sg(z^_r)``, ``m_r ~ Bernoulli(1 - p_roll)``,
    one draw per (clip, frame) shared by all scales; frame 0 always keeps the ground truth."""
    b, t = latents[0].shape[:2]
    keep = uniform((b, t), generator, latents[0].device) >= p_roll
    keep[:, 0] = True
    m = keep.float().view(b, t, 1, 1, 1)
    return [m * z + (1 - m) * p.detach() for z, p in zip(latents, predictions)]


def _negatives(actions: torch.Tensor, kind: str, generator) -> torch.Tensor | None:
    """Counterfactual actions ``a~ (B, T-1, A)``: a mismatched step of the same clip, or the
    same step of another clip of the batch."""
    b, n, a = actions.shape
    if kind == "temporal" and n >= 2:
        shift = torch.randint(1, n, (b, n), generator=generator).to(actions.device)
        idx = (torch.arange(n, device=actions.device).unsqueeze(0) + shift) % n
        return actions.gather(1, idx.unsqueeze(-1).expand(b, n, a))
    if b >= 2:
        shift = torch.randint(1, b, (b,), generator=generator).to(actions.device)
        return actions[(torch.arange(b, device=actions.device) + shift) % b]
    return None


def checked_window(model, latents, actions):
    """A training window's latent pyramid (as float32) and actions, checked against ``model``:
    ``T >= 2`` frames and ``(B, T-1, A)`` actions (None for an action-free model)."""
    model.check_latents(latents)
    b, t = latents[0].shape[:2]
    if t < 2:
        raise ValueError(f"latents: a training window needs T >= 2 frames, got {t}")
    actions = model.check_actions(actions, (b, t - 1))
    return [z.float() for z in latents], actions


def world_model_loss(
    model,
    latents: list[torch.Tensor],  # [(B, T, C, H_s, W_s)] ground truth, coarsest first
    actions: torch.Tensor | None = None,  # (B, T-1, A) centred
    *,
    noop_mask: torch.Tensor | None = None,  # (B, T-1) bool: near-null steps (set N of eq. 18)
    rewards: torch.Tensor | None = None,  # (B, T-1)
    success: torch.Tensor | None = None,  # (B, T-1) bool / {0, 1}
    state: torch.Tensor | None = None,  # (B, T, P) proprioception (normalised)
    p_roll: float = 0.0,
    rollout_k: int = 0,
    predicted_history: list[torch.Tensor] | None = None,  # z^ for eq. (22), else sampled
    omega: Sequence[Sequence[float]] | None = None,  # (K, S) weights omega_{k,s} of eq. (23)
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Equation (24). Returns the total loss and a dict of its (detached) terms.

    ``omega``: the rollout weights omega_{k,s} (the training schedule provides them; default
    1 / K for every step and scale); ``generator`` makes noise, flow times,
    negatives and the rollout start reproducible."""
    cfg = model.cfg
    gt, actions = checked_window(model, latents, actions)
    b, t = gt[0].shape[:2]
    dev, s_n, m = gt[0].device, cfg.num_scales, b * (t - 1)
    terms: dict[str, torch.Tensor] = {}

    # ---- eq. (22): rollout-aware history
    hist = gt
    if p_roll > 0:
        if predicted_history is None:
            predicted_history = one_step_predictions(model, gt, actions, generator)
        else:
            model.check_latents(predicted_history, "predicted_history")
        hist = mix_history(gt, [p.float() for p in predicted_history], p_roll, generator)

    # ---- planner, eq. (6)
    states, cache = model.planner(hist, actions, return_cache=True)  # [(B, T, D)]
    h_next = [h[:, : t - 1] for h in states]  # h_{t+1}^s for t = 0..T-2

    # ---- L_Flow, eq. (9)-(12)
    x1 = [z[:, 1:].flatten(0, 1) for z in gt]  # (M, C, H_s, W_s)
    hwin = [history_windows(z, cfg.renderer_history)[:, : t - 1].flatten(0, 1) for z in hist]
    target = [model.flow_target(x, hw) for x, hw in zip(x1, hwin)]  # x1, or x1 - z_t (delta)
    x0 = [normal(x.shape, generator, dev) for x in x1]
    tau = sample_flow_time((m, s_n), cfg.tau_sampling, generator, dev)
    x_tau = [
        (1 - tau[:, s].view(-1, 1, 1, 1)) * x0[s] + tau[:, s].view(-1, 1, 1, 1) * target[s]
        for s in range(s_n)
    ]
    v_star = [a - b_ for a, b_ in zip(target, x0)]
    a_flat = None if actions is None else actions.reshape(m, -1)
    # z_{t+1}^{<s}: the truth, noised and/or the model's own samples (sampo.world.coarse_condition)
    cond = flow_coarse_condition(
        model, x1, hwin, [h.reshape(m, -1) for h in h_next], a_flat, generator
    )
    fine = hwin[-1][:, -1]  # z_t^S of every transition (coarse_fine_context)
    ctx = [model.render_context(cond[:s], hwin[s], s, fine) for s in range(s_n)]
    h_flat = torch.stack(h_next, dim=2).flatten(0, 1)  # (M, S, D)
    out = model.renderer(x_tau, tau, ctx, h_flat, a_flat, list(range(s_n)))
    err = [per_sample_mse(v, vs) for v, vs in zip(out.velocity, v_star)]  # (M,) per scale
    w = cfg.flow_w()
    flow_err = err
    if cfg.flow_motion_weight > 0:  # ours: moving cells weigh more (sampo.world.motion_weight)
        last = [z[:, : t - 1].flatten(0, 1) for z in gt]
        flow_err = [
            weighted_mse(v, vs, motion_weights(x, z, cfg.flow_motion_weight))
            for v, vs, x, z in zip(out.velocity, v_star, x1, last)
        ]
    flow = sum(w[s] * flow_err[s].mean() for s in range(s_n)) / s_n
    terms["flow"] = flow
    for s in range(s_n):
        terms[f"flow_s{s}"] = err[s].mean()
    total = flow

    # ---- L_plan, eq. (7)-(8)
    if cfg.lambda_plan > 0:
        pred = model.planner.predict_pooled(h_next)
        alpha = cfg.plan_w()
        plan = sum(
            alpha[s] * per_sample_mse(pred[s].flatten(0, 1), model.pool(x1[s], s).detach()).mean()
            for s in range(s_n)
        )
        terms["plan"] = plan
        total = total + cfg.lambda_plan * plan

    # ---- L_cf, eq. (16)-(17)
    if cfg.lambda_cf > 0 and actions is not None:
        neg = _negatives(actions, cfg.cf_negative, generator)
        if neg is not None:
            cf, frac = counterfactual_loss(
                model, err, x_tau, v_star, tau, ctx, h_flat, actions, neg, gt
            )
            terms["cf"], terms["cf_valid_frac"] = cf, frac
            total = total + cfg.lambda_cf * cf

    # ---- L_noop, eq. (18)
    if cfg.lambda_noop > 0 and out.control_residual is not None:
        noop = noop_loss(model, out, noop_mask, x_tau, tau, ctx, h_flat, m, generator)
        if noop is not None:
            terms["noop"] = noop
            total = total + cfg.lambda_noop * noop

    # ---- L_roll, eq. (23)
    if rollout_k > 0 and cfg.lambda_roll > 0:
        roll = _rollout_loss(model, hist, gt, actions, states, cache, rollout_k, omega, generator)
        terms["roll"] = roll
        total = total + cfg.lambda_roll * roll

    # ---- task heads (section III-F), only with labels
    total = total + _head_losses(model, x1, h_next, a_flat, rewards, success, state, m, terms)
    terms["total"] = total
    return total, {k: v.detach() for k, v in terms.items()}


def _rollout_loss(model, hist, gt, actions, states, cache: PlannerCache, k_max, omega, generator):
    """Equation (23): generate frames t0+1..t0+K from the history up to t0, gradients through the
    current prediction only; generated frames re-enter as stopped-gradient history."""
    cfg = model.cfg
    t = gt[0].shape[1]
    k_max = min(k_max, t - 1)
    t0 = int(torch.randint(0, t - k_max, (1,), generator=generator))
    cache = cache.truncate(t0 + 1)
    st = [h[:, t0] for h in states]  # h_{t0+1}^s
    frames = [[z[:, j] for j in range(t0 + 1)] for z in hist]
    if omega is None:
        omega = [[1.0 / k_max] * cfg.num_scales for _ in range(k_max)]
    if len(omega) < k_max or any(len(row) != cfg.num_scales for row in omega[:k_max]):
        raise ValueError(f"omega: need ({k_max}, {cfg.num_scales}) rollout weights")
    loss = 0.0
    for k in range(1, k_max + 1):
        a = None if actions is None else actions[:, t0 + k - 1]
        hwin = [model.history_frames(f) for f in frames]
        nxt = model.sample_next(st, hwin, a, generator=generator, steps=cfg.roll_ode_steps,
                                solver="euler")  # fmt: skip
        for s in range(cfg.num_scales):
            target = gt[s][:, t0 + k].detach()
            loss = loss + omega[k - 1][s] * per_sample_mse(nxt.latents[s], target).mean()
        if k < k_max:
            sg = [z.detach() for z in nxt.latents]
            st, cache = model.planner.step(cache, sg, a)
            for s in range(cfg.num_scales):
                frames[s].append(sg[s])
    return loss


def _head_losses(model, x1, h_next, a_flat, rewards, success, state, m, terms):
    cfg, heads = model.cfg, model.heads
    total = 0.0
    if heads.reward is not None and rewards is not None:
        r = heads.reward(x1)
        terms["reward"] = F.mse_loss(r, rewards.reshape(m).to(r))
        total = total + cfg.lambda_reward * terms["reward"]
    if heads.success is not None and success is not None:
        logit = heads.success(x1)
        terms["success"] = F.binary_cross_entropy_with_logits(logit, success.reshape(m).to(logit))
        total = total + cfg.lambda_success * terms["success"]
    if heads.proprio is not None and state is not None:
        q = heads.proprio(x1, [h.flatten(0, 1) for h in h_next], a_flat)
        target = state[:, 1:].reshape(m, -1).to(q)
        terms["proprio"] = F.mse_loss(q, target)
        total = total + cfg.lambda_proprio * terms["proprio"]
    return total
