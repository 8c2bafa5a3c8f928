"""The scale-wise conditional flow renderer of paper section III-C, equations (9)-(12).

For scale s the velocity network ``v_theta^s(x_tau, tau; z_{t+1}^{<s}, z_{<=t}^s, h_{t+1}^s, a_t)``
sees, per token of the ``H_s x W_s`` grid: the noisy state ``x_tau^s``, every coarser scale of the
next frame aligned to this grid with ``P_up`` (slots of scales >= s are zero; the scale embedding
says which are filled), and the last ``renderer_history`` frames of the same scale, as equation
(5) factorises it. Flow time tau, the planner state ``h^s`` and the scale enter through adaLN
modulation (the passive, action-free conditions c of eq. 13). Attention stays inside a scale
with PC-RoPE positions, so several scales can be batched in one sequence (every projection
batched, attention split per scale) and give what each would give alone.

The current action enters according to ``action_mode``:

- ``acvf``: only through ACVF residuals (eq. 13-15), in every block (``acvf_in_blocks``) and in the
  velocity head, which returns ``drift_velocity`` and ``control_residual`` separately;
- ``concat`` / ``adaln`` / ``crossattn``: the passive-conditioning baselines of Table V (the action
  embedding added to every token's input features / to the adaLN condition / as key-value tokens
  of a cross-attention in every block). These have no control residual: it is ``None``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.world.action_features import GridPosition
from sampo.world.acvf import ACVF, ActionEncoder, per_token
from sampo.world.config import WorldModelConfig
from sampo.world.layers import MLP, CrossAttention, FlowTimeEmbedding, SelfAttention
from sampo.world.rope import PyramidRope


@dataclass
class VelocityOutput:
    """Velocities of the scales of one renderer call, each ``(B, C, H_s, W_s)``."""

    velocity: list[torch.Tensor]  # v_theta^s
    drift_velocity: list[torch.Tensor] | None  # v_drift^s (ACVF only)
    control_residual: list[torch.Tensor] | None  # Delta v_ctrl^s (ACVF only)
    block_control_energy: torch.Tensor | None  # (B, n): mean squared block residuals per scale


@dataclass
class RenderPlan:
    """Everything of a renderer call that stays fixed along the ODE of one (set of) scale(s):
    projected context, static adaLN condition, action inputs, ACVF parts, rotary tables."""

    scale_ids: list[int]
    sizes: list[int]  # tokens per scale
    seg: torch.Tensor | None  # (N,) segment of each token (None for one scale)
    context: torch.Tensor  # (B, N, d): context part of the input projection (+ scale embedding)
    cond: torch.Tensor  # (B, n, d): action-free condition without the flow time
    states: torch.Tensor  # (B, n, D)
    act: dict
    rotary: tuple[torch.Tensor, torch.Tensor]
    shapes: list[torch.Size]


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class RendererBlock(nn.Module):
    def __init__(self, cfg: WorldModelConfig) -> None:
        super().__init__()
        d = cfg.renderer_dim
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False)
        self.attn = SelfAttention(d, cfg.renderer_heads)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False)
        self.mlp = MLP(d, int(d * cfg.mlp_ratio))
        self.ada = nn.Linear(d, 6 * d)  # adaLN-Zero
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)
        passive = cfg.action_conditioned and cfg.action_mode == "crossattn"
        self.cross = CrossAttention(d, cfg.renderer_heads) if passive else None
        self.norm_x = nn.LayerNorm(d) if passive else None
        self.acvf = (
            ACVF(d, d, cfg.planner_dim, cfg.action_embed_dim, cfg.num_scales, cfg.gamma_max,
                 cfg.acvf_basis_init, cfg.mask_hidden, cfg.acvf_eta_scale)
            if cfg.uses_acvf and cfg.acvf_in_blocks else None
        )  # fmt: skip

    def forward(self, x, cond, rope, plan: RenderPlan, prep):
        seg = plan.seg
        sh1, sc1, g1, sh2, sc2, g2 = per_token(self.ada(cond), seg).chunk(6, dim=-1)
        sizes = plan.sizes if len(plan.sizes) > 1 else None
        cos, sin = plan.rotary
        y, _ = self.attn(_modulate(self.norm1(x), sh1, sc1), rope, cos, sin, segments=sizes)
        x = x + g1 * y
        if self.cross is not None:
            x = x + self.cross(self.norm_x(x), plan.act["tokens"])
        x = x + g2 * self.mlp(_modulate(self.norm2(x), sh2, sc2))
        energy = None
        if self.acvf is not None:
            res = self.acvf(x, prep).residual
            x = x + res
            energy = res.float().pow(2).mean(-1)  # (B, N)
        return x, energy


class FlowRenderer(nn.Module):
    def __init__(self, cfg: WorldModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, c, s_n = cfg.renderer_dim, cfg.latent_channels, cfg.num_scales
        self.rope = PyramidRope(
            d // cfg.renderer_heads, cfg.rope, cfg.scales, cfg.rope_time_base,
            cfg.rope_scale_base, cfg.rope_grid_base,
        )  # fmt: skip
        self.context_channels = c * ((s_n - 1) + cfg.renderer_history)
        mode = cfg.action_mode if cfg.action_conditioned else "none"
        self.mode = mode
        self.x_proj = nn.Linear(c, d)  # x_tau part of the input projection
        self.ctx_proj = nn.Linear(self.context_channels, d, bias=False)  # context part
        # coarse_fine_context (ours): z_t^S space-to-depth onto each coarser scale's grid,
        # projected per scale and added to its context (zero at initialisation)
        self.fine_proj = (
            nn.ModuleList(
                nn.Linear(c * (cfg.scales[-1] // side) ** 2, d, bias=False)
                for side in cfg.scales[:-1]
            )
            if cfg.coarse_fine_context else None
        )  # fmt: skip
        if self.fine_proj is not None:
            for lin in self.fine_proj:
                nn.init.zeros_(lin.weight)
        self.scale_emb = nn.Parameter(torch.randn(s_n, d) * 0.02)
        self.grid_pos = GridPosition(d, cfg.scales) if cfg.renderer_abs_pos else None  # ours
        self.time_emb = FlowTimeEmbedding(d)
        self.state_proj = nn.Linear(cfg.planner_dim, d)
        if mode == "acvf":
            self.psi = ActionEncoder(
                cfg.action_dim, cfg.action_embed_dim, cfg.action_fourier, cfg.action_scale
            )
        elif mode in ("concat", "adaln"):
            self.action_emb = MLP(cfg.action_dim, d, d)
        elif mode == "crossattn":
            self.action_tokens = nn.Linear(cfg.action_dim, cfg.crossattn_tokens * d)
            self.null_token = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.blocks = nn.ModuleList(RendererBlock(cfg) for _ in range(cfg.renderer_depth))
        self.norm_out = nn.LayerNorm(d, elementwise_affine=False)
        self.ada_out = nn.Linear(d, 2 * d)
        self.drift_head = nn.Linear(d, c)  # v_drift (passive branch of the head)
        for lin in (self.ada_out, self.drift_head):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)
        self.head_acvf = (
            ACVF(d, c, cfg.planner_dim, cfg.action_embed_dim, s_n, cfg.gamma_max,
                 cfg.acvf_basis_init, cfg.mask_hidden, cfg.acvf_eta_scale)
            if mode == "acvf" else None
        )  # fmt: skip
        self._coords = [self.rope.grid_coords(s) for s in range(s_n)]
        self._rotary_cache: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}

    # ------------------------------------------------------------------ fixed parts
    def _rotary(self, scale_ids: Sequence[int], device: torch.device):
        key = (*scale_ids, str(device))
        if key not in self._rotary_cache:
            parts = [(self._coords[s], s) for s in scale_ids]
            h = torch.cat([p[0][0] for p in parts])
            w = torch.cat([p[0][1] for p in parts])
            sc = torch.cat([torch.full_like(p[0][0], p[1]) for p in parts])
            spatial = torch.ones(len(h), dtype=torch.bool)
            ang = self.rope.angles(torch.zeros(len(h)), sc, h, w, spatial)
            self._rotary_cache[key] = tuple(t.to(device) for t in self.rope.cos_sin(ang))
        return self._rotary_cache[key]

    def prepare(
        self,
        context: list[torch.Tensor],  # [(B, context_channels, H_s, W_s)]
        states: torch.Tensor,  # (B, n, D): h_{t+1}^s per scale
        action: torch.Tensor | None,  # (B, A): centred action ā_t
        scale_ids: Sequence[int],
    ) -> RenderPlan:
        """The parts of the velocity network that do not depend on ``x_tau`` or tau."""
        if self.mode != "none" and action is None:
            raise ValueError("this renderer is action-conditioned: pass the centred action")
        scale_ids = list(scale_ids)
        n, dev = len(scale_ids), context[0].device
        sizes = [x.shape[-2] * x.shape[-1] for x in context]
        seg = None
        if n > 1:
            counts = torch.tensor(sizes, device=dev)
            seg = torch.repeat_interleave(torch.arange(n, device=dev), counts)
        sid = torch.tensor(scale_ids, device=dev)
        if self.fine_proj is None:
            ctx = torch.cat([c.flatten(2).transpose(1, 2) for c in context], dim=1)  # (B, N, Cctx)
            ctx = self.ctx_proj(ctx)
        else:
            ctx = torch.cat([self._project_context(c, s) for c, s in zip(context, scale_ids)], 1)
        ctx = ctx + per_token(self.scale_emb[sid].unsqueeze(0), seg)
        if self.grid_pos is not None:  # absolute cell position (ours, action_features.py)
            ctx = ctx + self.grid_pos(scale_ids, dev, ctx.dtype)
        cond = self.state_proj(states) + self.scale_emb[sid]  # (B, n, d)
        act: dict = {}
        if self.mode == "acvf":
            psi = self.psi(action)
            act["blocks"] = [
                None if blk.acvf is None else blk.acvf.prepare(psi, states, sid, seg)
                for blk in self.blocks
            ]
            act["head"] = self.head_acvf.prepare(psi, states, sid, seg)
        elif self.mode == "adaln":
            cond = cond + self.action_emb(action).unsqueeze(1)
        elif self.mode == "concat":
            ctx = ctx + self.action_emb(action).unsqueeze(1)
        elif self.mode == "crossattn":
            b = action.shape[0]
            tok = self.action_tokens(action).view(b, self.cfg.crossattn_tokens, -1)
            act["tokens"] = torch.cat([self.null_token.expand(b, -1, -1).to(tok.dtype), tok], 1)
        shapes = [
            torch.Size((c.shape[0], self.cfg.latent_channels, *c.shape[-2:])) for c in context
        ]
        rotary = self._rotary(scale_ids, dev)
        return RenderPlan(scale_ids, sizes, seg, ctx, cond, states, act, rotary, shapes)

    def _project_context(self, c: torch.Tensor, scale: int) -> torch.Tensor:
        """One scale's context tokens with ``coarse_fine_context``: the shared projection of the
        base channels plus that scale's projection of the finest-scale channels after them."""
        k = self.context_channels
        tok = self.ctx_proj(c[:, :k].flatten(2).transpose(1, 2))
        if scale < len(self.fine_proj):  # a coarser scale: the finest cells follow the base ones
            want = k + self.fine_proj[scale].in_features
            if c.shape[1] != want:
                raise ValueError(
                    f"coarse_fine_context: scale {scale}'s context has {c.shape[1]} channels, "
                    f"needs {want} (build it with WorldModel.render_context(..., fine=z_t^S))"
                )
            tok = tok + self.fine_proj[scale](c[:, k:].flatten(2).transpose(1, 2))
        return tok

    # ------------------------------------------------------------------ velocity
    def velocity(self, x_tau: list[torch.Tensor], flow_time: torch.Tensor, plan: RenderPlan):
        """Equation (11)'s ``v_theta^s`` for the scales of ``plan``: ``x_tau [(B, C, H_s, W_s)]``,
        ``flow_time (B, n)``."""
        seg = plan.seg
        x = torch.cat([z.flatten(2).transpose(1, 2) for z in x_tau], dim=1)  # (B, N, C)
        x = self.x_proj(x) + plan.context
        cond = F.silu(plan.cond + self.time_emb(flow_time))  # (B, n, d)
        blocks_prep = plan.act.get("blocks") or [None] * len(self.blocks)
        energy = []
        for blk, prep in zip(self.blocks, blocks_prep):
            x, e = blk(x, cond, self.rope, plan, prep)
            if e is not None:
                energy.append(e)
        shift, scale = per_token(self.ada_out(cond), seg).chunk(2, dim=-1)
        drift = self.drift_head(_modulate(self.norm_out(x), shift, scale))  # (B, N, C)
        control = None
        if self.head_acvf is not None:
            control = self.head_acvf(x, plan.act["head"]).residual
        velocity = drift if control is None else drift + control
        block_energy = None
        if energy:
            e = torch.stack(energy).mean(0)  # (B, N)
            block_energy = torch.stack([c.mean(-1) for c in e.split(plan.sizes, dim=1)], dim=1)
        maps = self._to_maps
        return VelocityOutput(
            velocity=maps(velocity, plan),
            drift_velocity=None if control is None else maps(drift, plan),
            control_residual=None if control is None else maps(control, plan),
            block_control_energy=block_energy,
        )

    def forward(
        self,
        x_tau: list[torch.Tensor],  # [(B, C, H_s, W_s)] for the scales in scale_ids
        flow_time: torch.Tensor,  # (B, n): tau per scale
        context: list[torch.Tensor],  # [(B, context_channels, H_s, W_s)]
        states: torch.Tensor,  # (B, n, D): h_{t+1}^s per scale
        action: torch.Tensor | None,  # (B, A): centred action ā_t
        scale_ids: Sequence[int],
    ) -> VelocityOutput:
        """``v_theta^s`` for several scales at once: :meth:`prepare` then :meth:`velocity`."""
        return self.velocity(x_tau, flow_time, self.prepare(context, states, action, scale_ids))

    @staticmethod
    def _to_maps(v: torch.Tensor, plan: RenderPlan) -> list[torch.Tensor]:
        return [
            part.transpose(1, 2).reshape(shape).float()
            for part, shape in zip(v.split(plan.sizes, dim=1), plan.shapes)
        ]
