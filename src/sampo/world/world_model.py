"""The SAMPO++ world model: planner + scale-wise flow renderer (+ ACVF) + heads, its sampling,
the rollout of Algorithm 2, and persistence.

Inputs are latent pyramids ``[z^1 .. z^S]``, coarsest first, each ``(B, T, C, H_s, W_s)``, and
centred actions ``ā (B, T-1, A)`` where ``ā_t`` moves frame t to frame t+1 (``ā = 0`` is the
no-op a_∅). The objectives live in :mod:`sampo.world.losses` (ACVF's L_cf and L_noop in
:mod:`sampo.world.control_losses`), the rollout in :mod:`sampo.world.rollout`, save / load in
:mod:`sampo.world.persist`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.tokenizer.pyramid import p_up
from sampo.world.config import WorldModelConfig
from sampo.world.heads import TaskHeads
from sampo.world.ode import ODEResult, solve
from sampo.world.planner import PlannerCache, TemporalPlanner
from sampo.world.pooling import LatentPool
from sampo.world.renderer import FlowRenderer, VelocityOutput


@dataclass
class NextFrame:
    """One generated frame: ``latents[s] (B, C, H_s, W_s)`` and, for ACVF models, the flow-time
    integrals of the drift velocity and of the control residual per scale (same shapes)."""

    latents: list[torch.Tensor]
    drift: list[torch.Tensor] | None
    control: list[torch.Tensor] | None


def initial_noise(cfg, s: int, b: int, dev, noise=None, generator=None) -> torch.Tensor:
    """x_0 of scale ``s`` for ``b`` frames: ``noise[s]`` when given, else drawn from ``generator``;
    scaled by ``sample_temperature`` (x_0 ~ N(0, T^2 I))."""
    if noise is not None:
        x0 = noise[s].to(dev, torch.float32)
    else:
        side = cfg.scales[s]
        x0 = torch.randn((b, cfg.latent_channels, side, side), generator=generator).to(dev)
    return cfg.sample_temperature * x0 if cfg.sample_temperature != 1.0 else x0


def guided_velocity(v: torch.Tensor, v_null: torch.Tensor, w: float) -> torch.Tensor:
    """Action guidance (ours, ``cfg.action_guidance``): ``v(a_null) + w (v(a) - v(a_null))``."""
    return v_null + w * (v - v_null)


class WorldModel(nn.Module):
    def __init__(self, cfg: WorldModelConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.pool = LatentPool(cfg.scales, cfg.latent_channels, cfg.planner_dim, cfg.pool_side)
        self.planner = TemporalPlanner(cfg)
        self.renderer = FlowRenderer(cfg)
        self.heads = TaskHeads(cfg)

    # ------------------------------------------------------------------ input checks
    def check_latents(self, latents: list[torch.Tensor], what: str = "latents") -> None:
        cfg = self.cfg
        if len(latents) != cfg.num_scales:
            raise ValueError(
                f"{what}: expected {cfg.num_scales} scales {cfg.scales}, got {len(latents)}"
            )
        lead = latents[0].shape[:-3]
        for s, (z, side) in enumerate(zip(latents, cfg.scales)):
            want = (cfg.latent_channels, side, side)
            if tuple(z.shape[-3:]) != want or z.shape[:-3] != lead:
                raise ValueError(
                    f"{what}[{s}]: expected shape (..., {want}) with leading {tuple(lead)}, "
                    f"got {tuple(z.shape)}"
                )
            if not torch.isfinite(z).all():
                raise ValueError(f"{what}[{s}]: holds NaN or inf")

    def check_actions(self, actions: torch.Tensor | None, lead: tuple, what: str = "actions"):
        if not self.cfg.action_conditioned:
            return None
        if actions is None:
            raise ValueError(f"{what}: this model is action-conditioned; pass centred actions")
        want = (*lead, self.cfg.action_dim)
        if tuple(actions.shape) != want:
            raise ValueError(f"{what}: expected shape {want}, got {tuple(actions.shape)}")
        if not torch.isfinite(actions).all():
            raise ValueError(f"{what}: holds NaN or inf")
        return actions

    # ------------------------------------------------------------------ planner
    def predict_states(
        self, latents: list[torch.Tensor], actions: torch.Tensor | None = None
    ) -> list[torch.Tensor]:
        """Equations (5)-(6): ``[h_{t+1}^s (B, T, D)]`` from ``z_{<=t}`` and ``a_{<t}``."""
        self.check_latents(latents)
        b, t = latents[0].shape[:2]
        actions = self.check_actions(
            None if actions is None else actions[:, : t - 1], (b, t - 1)
        ) if self.cfg.action_conditioned else None  # fmt: skip
        return self.planner(latents, actions)

    def init_cache(self) -> PlannerCache:
        return PlannerCache()

    # ------------------------------------------------------------------ renderer
    def render_context(
        self,
        coarse_next: list[torch.Tensor],
        history: torch.Tensor,
        scale: int,
        fine: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Action-free context of scale s: ``P_up`` of the coarser scales ``z_{t+1}^{<s}``
        (``coarse_next[k] (B, C, h_k, w_k)``, k < s; zero slots for k >= s) and the history
        ``history (B, K, C, H_s, W_s)`` of the same scale -> ``(B, context_channels, H_s, W_s)``.
        With ``coarse_condition = "none"`` (ours) every coarse slot is zero. With
        ``coarse_fine_context`` (ours) a scale coarser than the finest also gets ``fine``, the last
        frame's finest scale ``(B, C, H_S, W_S)``, space-to-depth onto its grid."""
        cfg, side = self.cfg, self.cfg.scales[scale]
        b, c = history.shape[0], cfg.latent_channels
        slots = []
        for k in range(cfg.num_scales - 1):
            if k < scale and cfg.coarse_condition == "next":
                slots.append(p_up(coarse_next[k].float(), side))
            else:
                slots.append(history.new_zeros(b, c, side, side))
        ctx = torch.cat([*slots, history.flatten(1, 2)], dim=1)
        if cfg.coarse_fine_context and scale < cfg.num_scales - 1:
            if fine is None:
                raise ValueError(
                    "coarse_fine_context: pass fine, the last frame's finest-scale latent"
                )
            f = F.pixel_unshuffle(fine.float(), cfg.scales[-1] // side)
            ctx = torch.cat([ctx, f.to(ctx.dtype)], dim=1)
        return ctx

    def history_frames(self, frames: list[torch.Tensor]) -> torch.Tensor:
        """The last ``renderer_history`` frames of one scale, oldest first, left-padded by
        repeating the oldest: ``[(B, C, H, W)] -> (B, K, C, H, W)``."""
        k = self.cfg.renderer_history
        frames = list(frames[-k:])
        frames = [frames[0]] * (k - len(frames)) + frames
        return torch.stack(frames, dim=1)

    def velocity(
        self,
        x_tau: torch.Tensor,  # (B, C, H_s, W_s)
        flow_time: torch.Tensor | float,  # (B,) or scalar tau
        scale: int,
        coarse_next: list[torch.Tensor],  # [(B, C, h_k, w_k)] for k < scale
        history: torch.Tensor,  # (B, K, C, H_s, W_s) or (B, C, H_s, W_s)
        planner_state: torch.Tensor,  # (B, D): h_{t+1}^s
        action: torch.Tensor | None,  # (B, A) centred
        fine: torch.Tensor | None = None,  # (B, C, H_S, W_S): z_t^S, for coarse_fine_context
    ) -> VelocityOutput:
        """``v_theta^s`` of equation (11) for one scale, with its drift velocity and control
        residual (ACVF only; None for the passive baselines). Call it twice with the same
        ``x_tau``, ``flow_time``, context and state but two actions for counterfactual metrics."""
        if history.dim() == 4:
            history = self.history_frames([history])
        b = x_tau.shape[0]
        tau = torch.as_tensor(flow_time, dtype=torch.float32, device=x_tau.device)
        tau = tau.expand(b) if tau.dim() == 0 else tau
        ctx = self.render_context(coarse_next, history, scale, fine)
        return self.renderer(
            [x_tau], tau.view(b, 1), [ctx], planner_state.unsqueeze(1), action, [scale]
        )

    def sample_scale(
        self,
        noise: torch.Tensor,  # (B, C, H_s, W_s): x_0
        scale: int,
        coarse_next: list[torch.Tensor],
        history: torch.Tensor,  # (B, K, C, H_s, W_s)
        planner_state: torch.Tensor,  # (B, D)
        action: torch.Tensor | None,
        steps: int | None = None,
        solver: str | None = None,
        guide: torch.Tensor | None = None,
        fine: torch.Tensor | None = None,
    ) -> ODEResult:
        """Integrate equation (11) from noise to ``z_{t+1}^s`` (one scale of Algorithm 2).
        ``guide``: the warped previous latent w^s that optical-flow rectification steers the
        velocity toward (``sampo.world.rectification``); None: the model's own field.
        ``fine``: the last frame's finest scale (needed with ``coarse_fine_context``)."""
        ctx = self.render_context(coarse_next, history, scale, fine)
        plan = self.renderer.prepare([ctx], planner_state.unsqueeze(1), action, [scale])
        null = self.guidance_plan(ctx, planner_state, action, scale)
        w = self.cfg.action_guidance
        if guide is not None:
            from sampo.world.rectification import rectify_velocity

            target, strength = self.flow_target(guide, history), self.cfg.rectification_strength

        def fn(x, tau):
            out = self.renderer.velocity([x], tau.view(-1, 1), plan)
            d, c = out.drift_velocity, out.control_residual
            v = out.velocity[0]
            if null is not None:
                v = guided_velocity(
                    v, self.renderer.velocity([x], tau.view(-1, 1), null).velocity[0], w
                )
            if guide is not None:
                v = rectify_velocity(v, x, tau, target, strength)
            return v, None if d is None else d[0], None if c is None else c[0]

        steps = steps or self.cfg.ode_steps[scale]
        res = solve(fn, noise, steps, solver or self.cfg.ode_solver)
        return replace(res, x1=self.from_flow(res.x1, history))

    def guidance_plan(self, ctx, planner_state, action, scale: int):
        """The renderer's plan under the no-op action a_null = 0 where action guidance is on
        (``cfg.action_guidance != 1``, eval mode, an action given, ``scale`` among
        ``cfg.action_guidance_scales`` or that list empty), else None. Only the sampled velocity
        is guided: the drift / control split returned for the ACVF diagnostics stays the
        unguided network's."""
        cfg = self.cfg
        if self.training or action is None or cfg.action_guidance == 1.0 or not action.any():
            return None  # (with a = a_null the guided velocity is the plain one)
        if cfg.action_guidance_scales and scale not in cfg.action_guidance_scales:
            return None
        null = torch.zeros_like(action)
        return self.renderer.prepare([ctx], planner_state.unsqueeze(1), null, [scale])

    def flow_target(self, next_latent: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """What the flow of scale s generates from ``next_latent`` z_{t+1}^s (B, C, H, W) and
        the renderer history (B, K, C, H, W): z_{t+1}^s itself (``flow_target=latent``, eq. 10)
        or its change from the last history frame (``delta``)."""
        if self.cfg.flow_target == "delta":
            return next_latent - history[:, -1]
        return next_latent

    def from_flow(self, x1: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`flow_target`: the end point of the flow -> z_{t+1}^s."""
        if self.cfg.flow_target == "delta":
            return x1 + history[:, -1].to(x1.dtype)
        return x1

    def sample_next(
        self,
        states: list[torch.Tensor],  # [h_{t+1}^s (B, D)]
        history: list[torch.Tensor],  # [(B, K, C, H_s, W_s)] per scale
        action: torch.Tensor | None,  # (B, A)
        noise: list[torch.Tensor] | None = None,
        generator: torch.Generator | None = None,
        steps: list[int] | int | None = None,
        solver: str | None = None,
        guide: list[torch.Tensor] | None = None,
    ) -> NextFrame:
        """Generate ``z_{t+1}^{1:S}`` coarse to fine (inner loop of Algorithm 2), from the noise
        x_0 (given, or drawn from ``generator``) scaled by ``sample_temperature``. ``guide``:
        per scale the rectification target (see :meth:`sample_scale`)."""
        cfg = self.cfg
        b, dev = states[0].shape[0], states[0].device
        out, drift, control = [], [], []
        for s in range(len(cfg.scales)):
            x0 = initial_noise(cfg, s, b, dev, noise, generator)
            n = steps[s] if isinstance(steps, list) else steps
            g = None if guide is None else guide[s]
            res = self.sample_scale(
                x0, s, out, history[s], states[s], action, n, solver, g, history[-1][:, -1]
            )
            out.append(res.x1)
            drift.append(res.drift)
            control.append(res.control)
        has = drift[0] is not None
        return NextFrame(out, drift if has else None, control if has else None)

    # ------------------------------------------------------------------ objectives, rollout, io
    def loss(self, latents, actions=None, **kwargs):
        """Equation (24); see :func:`sampo.world.losses.world_model_loss` for the arguments."""
        from sampo.world.losses import world_model_loss

        return world_model_loss(self, latents, actions, **kwargs)

    def rollout(self, context, actions=None, **kwargs):
        """Algorithm 2; see :func:`sampo.world.rollout.rollout` for the arguments."""
        from sampo.world.rollout import rollout

        return rollout(self, context, actions, **kwargs)

    def save_pretrained(self, directory, tokenizer=None, tokenizer_ref=None):
        from sampo.world.persist import save_pretrained

        return save_pretrained(self, directory, tokenizer, tokenizer_ref)

    @classmethod
    def from_pretrained(cls, directory, device="cpu") -> WorldModel:
        from sampo.world.persist import load_pretrained

        return load_pretrained(directory, device)
