"""Model queries behind the world-model-native metrics (paper section IV-D): predictions of the
next latents under factual and counterfactual action chunks from the same real history, planner
state and sampling noise, and the velocity field along a sampled ODE path.

The formulas applied to what these return are in :mod:`sampo.metrics.world`. All
queries run under the model's inference autocast (bf16 where the processor is fast at it) and
take the latent pyramid directly, so the tokenizer is never involved.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sampo.metrics.world import action_energy, noop_residual, pyramid_rms
from sampo.world.rollout import inference_autocast

# SAMPO (model.family=sampo) samples tokens: no velocity field, so no E_s(a) and no No-op Res.
NO_VELOCITY = "discrete next-scale prediction (model.family=sampo) has no velocity field"


def has_velocity_field(model) -> bool:
    """Whether ``model`` generates by a velocity field that :func:`flow_probe` can read."""
    return hasattr(model, "velocity")


@dataclass
class Anchors:
    """A batch of B evaluation points t: the real context and the L steps that follow it."""

    context: list[torch.Tensor]  # [(B, Tc, C, H_s, W_s)]: z_{t-Tc+1..t}
    context_actions: torch.Tensor | None  # (B, Tc-1, A): the actions between context frames
    future: list[torch.Tensor]  # [(B, L, C, H_s, W_s)]: z_{t+1..t+L}
    actions: torch.Tensor | None  # (B, L, A): the factual chunk a_t..a_{t+L-1} (centred)

    def __len__(self) -> int:
        return int(self.context[0].shape[0])

    @property
    def steps(self) -> int:
        return int(self.future[0].shape[1])


def _device(model) -> torch.device:
    return next(model.parameters()).device


def predict_chunk(
    model,
    context: list[torch.Tensor],
    context_actions: torch.Tensor | None,
    chunk: torch.Tensor | None,
    seed: int,
    horizon: int | None = None,
    dtype: str | None = None,
) -> list[torch.Tensor]:
    """Self-conditioned rollout of Algorithm 2 under ``chunk (B, L, A)`` (or ``horizon`` steps for
    an action-free model) from the real ``context``: ``[(B, L, C, H_s, W_s)]``. The same ``seed``
    gives the same sampling noise x_0 at every step and scale, whatever the actions."""
    dev = _device(model)
    context = [z.to(dev) for z in context]
    if not model.cfg.action_conditioned:
        chunk, context_actions = None, None
    elif context[0].shape[1] < 2:
        context_actions = None
    out = model.rollout(
        context,
        None if chunk is None else chunk.to(dev),
        horizon=horizon if chunk is None else None,
        context_actions=None if context_actions is None else context_actions.to(dev),
        seed=seed,
        decode=False,
        dtype=dtype,
    )
    return [z.float().cpu() for z in out.latents]


@dataclass
class Counterfactual:
    """Equation (30) for B anchors, and the factual predictions (AA_cos uses their first step)."""

    d_factual: torch.Tensor  # (B,) D+
    d_counterfactual: torch.Tensor  # (B,) D-
    factual: list[torch.Tensor]  # [(B, L, C, H_s, W_s)] z^ under the factual chunk


def counterfactual_probe(
    model,
    anchors: Anchors,
    negatives: torch.Tensor,
    seed: int,
    compare: str = "last",
    dtype: str | None = None,
) -> Counterfactual:
    """D+ and D- of equation (30): the same history, planner state and noise (same ``seed``),
    the factual chunk ``anchors.actions`` vs ``negatives (B, L, A)``. ``compare``: ``last`` (the
    distance at the last frame of the chunk) or ``mean`` (the mean over the chunk's frames);
    the distance is :func:`~sampo.metrics.world.pyramid_rms`."""
    if compare not in ("last", "mean"):
        raise ValueError(f"compare must be 'last' or 'mean', got {compare!r}")
    if anchors.actions is None or negatives.shape != anchors.actions.shape:
        raise ValueError("counterfactual chunks must have the factual chunks' shape (B, L, A)")
    args = (model, anchors.context, anchors.context_actions)
    fact = predict_chunk(*args, anchors.actions, seed, dtype=dtype)
    neg = predict_chunk(*args, negatives, seed, dtype=dtype)

    def dist(pred: list[torch.Tensor]) -> torch.Tensor:
        d = pyramid_rms(pred, [z.float() for z in anchors.future])  # (B, L)
        return d[:, -1] if compare == "last" else d.mean(1)

    return Counterfactual(dist(fact), dist(neg), fact)


@dataclass
class ControlSplit:
    """The velocity of one scale under an action, split into what the action changes and what it
    does not, at the same x_tau, tau, context and planner state."""

    velocity: torch.Tensor  # v^s(x_tau, tau, a) float32 (B, C, H_s, W_s)
    drift: torch.Tensor  # v^s(x_tau, tau, a_∅): the drift of eq. (32), action-free by definition
    control: torch.Tensor  # v^s(., a) - v^s(., a_∅) float64: the whole network's control effect


def control_split(
    model,
    x_tau: torch.Tensor,
    flow_time: float,
    scale: int,
    coarse: list[torch.Tensor],
    history: torch.Tensor,
    state: torch.Tensor,
    action: torch.Tensor,
    fine: torch.Tensor | None = None,
) -> ControlSplit:
    """``v(x_tau, tau, a)`` and ``v(x_tau, tau, a_∅)`` (ā = 0) of the whole network.

    The metrics read the control effect and the drift from these two calls, not from the ACVF
    head's own split (``VelocityOutput.control_residual`` / ``drift_velocity``): with
    ``acvf_in_blocks`` the control residuals of the renderer blocks feed the hidden state the
    drift head reads, so the head's "drift" changes with the action and its residual is only part
    of the action's effect; a passive model (concat, AdaLN, cross-attention) has no split at all.
    ``v(., a_∅)`` does not depend on ``a`` in any mode."""
    v = model.velocity(x_tau, flow_time, scale, coarse, history, state, action, fine).velocity[0]
    null = torch.zeros_like(action)
    v0 = model.velocity(x_tau, flow_time, scale, coarse, history, state, null, fine).velocity[0]
    v, v0 = v.float(), v0.float()
    return ControlSplit(v, v0, v.double() - v0.double())


@dataclass
class FlowDiagnostics:
    """Per anchor and scale, averaged over the flow times of the sampled ODE path."""

    action_energy: torch.Tensor  # (B, S) E_s(a_t); exactly 0 for an action-free model
    noop_residual: torch.Tensor | None  # (B, S) eq. (32) ratio in %; None for action-free


@torch.no_grad()
def flow_probe(model, anchors: Anchors, seed: int, dtype: str | None = None) -> FlowDiagnostics:
    """The velocity field of the first predicted step of each anchor, along the ODE path sampled
    under its factual action a_t: coarse to fine, Euler from x_0 in the model's ``ode_steps``
    for each scale, the coarser scales of z_{t+1} taken from this same path. At every node
    tau_k = k / n the velocity is evaluated under a_t and under the no-op a_∅ (ā = 0), with the
    same x_tau, tau, context and planner state (:func:`control_split`): the difference
    ``Delta v = v(., a_t) - v(., a_∅)`` gives E_s(a_t) = RMS(Delta v), and the No-op residual
    ratio of eq. (32) is ``100 RMS(Delta v) / (RMS(v(., a_∅)) + eps)``, for ACVF and passive
    models alike. An action-free model's velocity does not depend on the action, so its E_s is 0
    by construction (and it has no No-op residual)."""
    cfg, dev = model.cfg, _device(model)
    was_training = model.training
    model.eval()
    ctx = [z.to(dev).float() for z in anchors.context]
    b, tc = ctx[0].shape[:2]
    action = past = None
    if cfg.action_conditioned:
        action = anchors.actions[:, 0].to(dev).float()  # (B, A)
        past = anchors.context_actions
        past = torch.zeros(b, 0, cfg.action_dim) if past is None or tc < 2 else past
        past = past.to(dev).float()
    gen = torch.Generator().manual_seed(seed)
    energy, ratio = [], []
    with inference_autocast(dtype or cfg.inference_dtype, dev):
        states = model.predict_states(ctx, past)  # [(B, Tc, D)]
        coarse: list[torch.Tensor] = []
        fine = ctx[-1][:, -1]  # the last context frame's finest scale (coarse_fine_context)
        for s, side in enumerate(cfg.scales):
            history = model.history_frames([ctx[s][:, i] for i in range(tc)])
            h = states[s][:, -1]
            x = torch.randn((b, cfg.latent_channels, side, side), generator=gen).to(dev)
            n = cfg.ode_steps[s]
            e_s, r_s = [], []
            for k in range(n):
                tau = k / n
                if action is None:
                    v = model.velocity(x, tau, s, coarse, history, h, None, fine).velocity[0]
                    v = v.float()
                else:
                    split = control_split(model, x, tau, s, coarse, history, h, action, fine)
                    v = split.velocity
                    e_s.append(action_energy(split.velocity, split.drift))
                    r_s.append(noop_residual(split.control, split.drift))
                x = x + v / n
            coarse.append(model.from_flow(x, history))
            if e_s:
                energy.append(torch.stack(e_s).mean(0))
                ratio.append(torch.stack(r_s).mean(0))
    model.train(was_training)
    return FlowDiagnostics(
        torch.stack(energy, 1).cpu()
        if energy
        else torch.zeros(b, cfg.num_scales, dtype=torch.float64),
        torch.stack(ratio, 1).cpu() if ratio else None,
    )
