"""The multi-scale temporal planner Phi^time of paper section III-C, equations (5)-(8).

Each history frame t becomes one block of tokens: ``[action a_{t-1} | latent tokens of every
scale, coarsest first, row-major | readout tokens]``. Latent maps are projected to the shared
width D with a scale embedding; time, scale and grid position enter through the rotary
coordinates (PC-RoPE or its ablations). A block attends to itself and to earlier blocks inside a
window of ``max_history`` frames (block-causal), so the readout of block t summarises
``z_{<=t}`` and ``a_{<t}`` only: the current action ``a_t`` never enters the planner. The
scale-specific readout gives ``h_{t+1}^s = Readout_s(...)`` (eq. 6); with ``planner=single`` one
readout token and one projection give a single state shared by all scales (the ablation
baseline). The auxiliary heads ``g_s`` predict the pooled next latent (eq. 8).

Inference is incremental: :meth:`step` appends one frame's block to a key/value cache and costs
one block, not the whole history; it equals :meth:`forward` on the full history.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.world.config import WorldModelConfig
from sampo.world.layers import MLP, SelfAttention
from sampo.world.rope import PyramidRope


class PlannerBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = MLP(dim, int(dim * mlp_ratio))

    def forward(self, x, rope, cos, sin, mask=None, past=None):
        y, kv = self.attn(self.norm1(x), rope, cos, sin, mask, past)
        x = x + y
        return x + self.mlp(self.norm2(x)), kv


@dataclass
class PlannerCache:
    """Rotated keys/values of the frames in the window, per layer, and the next frame's time."""

    layers: list[tuple[torch.Tensor, torch.Tensor]] = field(default_factory=list)
    frames: int = 0  # frames held
    next_t: int = 0  # time index of the next frame
    block_len: int = 0  # tokens per frame

    def expand(self, n: int) -> PlannerCache:
        """Share one context across ``n`` candidates (batch 1 -> n), e.g. for MPC."""
        layers = [(k.expand(n, *k.shape[1:]), v.expand(n, *v.shape[1:])) for k, v in self.layers]
        return PlannerCache(layers, self.frames, self.next_t, self.block_len)

    def truncate(self, frames: int) -> PlannerCache:
        """The cache of the first ``frames`` frames held (a causal prefix)."""
        n = frames * self.block_len
        layers = [(k[:, :, :n], v[:, :, :n]) for k, v in self.layers]
        return PlannerCache(layers, frames, self.next_t - (self.frames - frames), self.block_len)


class TemporalPlanner(nn.Module):
    def __init__(self, cfg: WorldModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, s_n = cfg.planner_dim, cfg.num_scales
        self.readouts = s_n if cfg.planner == "multi" else 1
        self.rope = PyramidRope(
            d // cfg.planner_heads,
            cfg.rope,
            cfg.scales,
            cfg.rope_time_base,
            cfg.rope_scale_base,
            cfg.rope_grid_base,
        )
        self.grid = [min(side, cfg.planner_grid) for side in cfg.scales]  # token grid per scale
        self.patch = [side // g for side, g in zip(cfg.scales, self.grid)]
        self.latent_in = nn.ModuleList(
            nn.Linear(cfg.latent_channels * p * p, d) for p in self.patch
        )
        self.scale_emb = nn.Parameter(torch.randn(s_n, d) * 0.02)
        self.action_in = MLP(cfg.action_dim, d, d) if cfg.action_conditioned else None
        self.start = nn.Parameter(torch.randn(d) * 0.02)  # "no previous action" token
        self.readout_query = nn.Parameter(torch.randn(self.readouts, d) * 0.02)
        self.blocks = nn.ModuleList(
            PlannerBlock(d, cfg.planner_heads, cfg.mlp_ratio) for _ in range(cfg.planner_depth)
        )
        self.norm = nn.LayerNorm(d)
        self.readout = nn.ModuleList(nn.Linear(d, d) for _ in range(self.readouts))  # Readout_s
        self.aux = nn.ModuleList(MLP(d, d) for _ in range(s_n))  # g_s of eq. (8)
        self._static = self._frame_layout()

    # ------------------------------------------------------------------ token layout
    def _frame_layout(self) -> dict[str, torch.Tensor]:
        """Scale index, grid cell and spatial flag of the L tokens of one frame block."""
        s_n = self.cfg.num_scales
        sc, hh, ww, sp = [torch.tensor([s_n])], [torch.zeros(1)], [torch.zeros(1)], [[False]]
        sd = [torch.ones(1)]
        for s in range(s_n):
            h, w = self.rope.grid_coords(s, self.grid[s])
            sc.append(torch.full_like(h, s))
            hh.append(h.float())
            ww.append(w.float())
            sd.append(torch.full((h.numel(),), float(self.grid[s])))
            sp.append([True] * h.numel())
        sc.append(torch.arange(s_n) if self.readouts > 1 else torch.tensor([s_n]))
        hh.append(torch.zeros(self.readouts))
        ww.append(torch.zeros(self.readouts))
        sd.append(torch.ones(self.readouts))
        sp.append([False] * self.readouts)
        return {
            "scale": torch.cat([x.long() for x in sc]),
            "h": torch.cat(hh),
            "w": torch.cat(ww),
            "side": torch.cat(sd),
            "spatial": torch.tensor([v for part in sp for v in part]),
        }

    @property
    def block_len(self) -> int:
        return int(self._static["scale"].numel())

    def _cos_sin(self, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rotary tables for the blocks of frames with time indices ``times (T,)``."""
        st, n = self._static, self.block_len
        t = times.float().repeat_interleave(n)
        tile = len(times)
        ang = self.rope.angles(
            t, st["scale"].repeat(tile), st["h"].repeat(tile), st["w"].repeat(tile),
            st["spatial"].repeat(tile), st["side"].repeat(tile),
        )  # fmt: skip
        return self.rope.cos_sin(ang)

    def _embed(
        self, latents: list[torch.Tensor], prev_actions: torch.Tensor | None, has_prev: torch.Tensor
    ) -> torch.Tensor:
        """Blocks ``(B, T, L, D)`` from latents ``[(B, T, C, H_s, W_s)]``, the action entering each
        frame ``prev_actions (B, T, A)`` and ``has_prev (T,)`` (False: no previous action)."""
        b, t = latents[0].shape[:2]
        d = self.cfg.planner_dim
        if self.action_in is not None and prev_actions is not None:
            act = self.action_in(prev_actions)  # (B, T, D)
            act = torch.where(has_prev.view(1, t, 1).to(act.device), act, self.start.to(act.dtype))
        else:
            act = self.start.expand(b, t, d)
        parts = [act.unsqueeze(2)]
        for s, z in enumerate(latents):
            if self.patch[s] > 1:
                z = F.pixel_unshuffle(z.flatten(0, 1), self.patch[s]).unflatten(0, (b, t))
            tok = z.flatten(3).transpose(2, 3)  # (B, T, grid^2, C p^2)
            parts.append(self.latent_in[s](tok) + self.scale_emb[s])
        parts.append(self.readout_query.expand(b, t, -1, -1))
        return torch.cat([p.to(parts[1].dtype) for p in parts], dim=2)

    def _states(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Readout of blocks ``(B, T, L, D)`` -> ``[h^s (B, T, D)]`` for every scale."""
        r = self.norm(x[:, :, -self.readouts :])
        hs = [self.readout[i](r[:, :, i]) for i in range(self.readouts)]
        return hs if self.readouts > 1 else hs * self.cfg.num_scales

    # ------------------------------------------------------------------ full pass
    def forward(
        self,
        latents: list[torch.Tensor],  # [(B, T, C, H_s, W_s)], coarsest first
        actions: torch.Tensor | None,  # (B, T-1, A): a_t between frames t and t+1
        first_prev_action: torch.Tensor | None = None,  # (B, A): a_{-1}, if known
        t0: int = 0,
        return_cache: bool = False,
    ) -> list[torch.Tensor] | tuple[list[torch.Tensor], PlannerCache]:
        """Equation (6): ``[h_{t+1}^s (B, T, D)]``; entry t depends on ``z_{<=t}``, ``a_{<t}``.

        With ``return_cache`` also the key/value cache of the T frames, ready for :meth:`step`
        (keys of frame j depend on frames <= j only, so :meth:`PlannerCache.truncate` gives the
        cache of any prefix)."""
        b, t = latents[0].shape[:2]
        prev, has_prev = self._prev_actions(actions, first_prev_action, b, t)
        x = self._embed(latents, prev, has_prev)  # (B, T, L, D)
        n = self.block_len
        x = x.reshape(b, t * n, -1)
        cos, sin = self._cos_sin(torch.arange(t0, t0 + t))
        frame = torch.arange(t).repeat_interleave(n)
        gap = frame.unsqueeze(1) - frame.unsqueeze(0)
        mask = ((gap >= 0) & (gap < self.cfg.max_history)).to(x.device)  # block-causal window
        layers = []
        for blk in self.blocks:
            x, kv = blk(x, self.rope, cos.to(x.device), sin.to(x.device), mask)
            layers.append(kv)
        states = self._states(x.view(b, t, n, -1))
        if return_cache:
            return states, PlannerCache(layers, t, t0 + t, n)
        return states

    def _prev_actions(self, actions, first_prev_action, b: int, t: int):
        has_prev = torch.arange(t) > 0
        if actions is None or self.action_in is None:
            return None, has_prev
        first = actions.new_zeros(b, 1, actions.shape[-1])
        if first_prev_action is not None:
            first = first_prev_action.unsqueeze(1).to(actions)
            has_prev = torch.ones(t, dtype=torch.bool)
        return torch.cat([first, actions[:, : t - 1]], dim=1), has_prev

    def predict_pooled(self, states: list[torch.Tensor]) -> list[torch.Tensor]:
        """Equation (8): ``z~_{t+1}^s = g_s(h_{t+1}^s)``."""
        return [g(h) for g, h in zip(self.aux, states)]

    # ------------------------------------------------------------------ incremental inference
    def step(
        self,
        cache: PlannerCache,
        frame: list[torch.Tensor],  # [(B, C, H_s, W_s)]: z_t
        prev_action: torch.Tensor | None,  # (B, A): a_{t-1}; None for the first frame
    ) -> tuple[list[torch.Tensor], PlannerCache]:
        """Append frame t to the cache and return ``[h_{t+1}^s (B, D)]`` (one block of work)."""
        b = frame[0].shape[0]
        lat = [z.unsqueeze(1) for z in frame]
        prev = None if prev_action is None else prev_action.unsqueeze(1)
        x = self._embed(lat, prev, torch.tensor([prev_action is not None]))[:, 0]  # (B, L, D)
        n = self.block_len
        cos, sin = self._cos_sin(torch.tensor([cache.next_t]))
        cos, sin = cos.to(x.device), sin.to(x.device)
        keep = min(cache.frames, self.cfg.max_history - 1) * n  # sliding window
        layers = []
        for i, blk in enumerate(self.blocks):
            past = None
            if cache.layers and keep > 0:
                k, v = cache.layers[i]
                past = (k[:, :, k.shape[2] - keep :], v[:, :, v.shape[2] - keep :])
                if past[0].shape[0] != b:
                    past = (past[0].expand(b, *past[0].shape[1:]), past[1].expand(b, -1, -1, -1))
            x, kv = blk(x, self.rope, cos, sin, None, past)
            layers.append(kv)
        frames = min(cache.frames, self.cfg.max_history - 1) + 1
        new = PlannerCache(layers, frames, cache.next_t + 1, n)
        return [h[:, 0] for h in self._states(x.unsqueeze(1))], new
