"""The next-scale transformer of the SAMPO baseline: logits over the codebook for every token of
z_{t+1}, coarse to fine.

One sequence per transition t -> t+1::

    prefix:  [ tokens of z_{t-K+1} .. z_t (K = renderer_history, all scales) | motion prompts ]
    z_{t+1}: [ start | inputs of scale 2 | ... | inputs of scale S ]

The prefix attends to itself; a token of scale k of z_{t+1} attends to the prefix and to the
tokens of scales <= k of z_{t+1} (block-causal over scales, bidirectional inside a scale), and
the output at each position of scale k gives the logits of that token of scale k. The input of
scale k is the area-resized sum of the codes of the scales before it (VAR, see ``tokens``);
scale 1 starts from a start token. Every block is adaLN-modulated by one condition vector
``c = SiLU(W_h h_{t+1} + W_a a_t)``: the single temporal state and the current action, the
affine action conditioning of the conference model. Positions are rotary over (frame, scale,
integer grid cell): the scale-index coordinates of Table V's first rows.

Inference is incremental: :meth:`prefix_cache` runs the prefix once, then :meth:`step` runs one
scale at a time against the cache, and gives what :meth:`forward` gives on the whole sequence.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from sampo.world.layers import MLP, SelfAttention
from sampo.world.rope import PyramidRope
from sampo.world.sampo.config import SampoConfig
from sampo.world.sampo.tokens import token_scales

Cache = list[tuple[torch.Tensor, torch.Tensor]]


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class AdaLNBlock(nn.Module):
    """Pre-norm attention + MLP, both adaLN-Zero modulated by the condition (identity at init)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False)
        self.attn = SelfAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False)
        self.mlp = MLP(dim, int(dim * mlp_ratio))
        self.ada = nn.Linear(dim, 6 * dim)
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)

    def forward(self, x, cond, rope, cos, sin, mask=None, past=None):
        sh1, sc1, g1, sh2, sc2, g2 = self.ada(cond).unsqueeze(1).chunk(6, dim=-1)
        y, kv = self.attn(_modulate(self.norm1(x), sh1, sc1), rope, cos, sin, mask, past)
        x = x + g1 * y
        return x + g2 * self.mlp(_modulate(self.norm2(x), sh2, sc2)), kv


class NextScaleTransformer(nn.Module):
    def __init__(self, cfg: SampoConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, c, s_n = cfg.renderer_dim, cfg.latent_channels, cfg.num_scales
        self.history = cfg.renderer_history
        self.prompts = cfg.motion_points if cfg.motion_prompts else 0
        self.rope = PyramidRope(
            d // cfg.renderer_heads, "scale_index", list(cfg.scales), cfg.rope_time_base,
            cfg.rope_scale_base, cfg.rope_grid_base,
        )  # fmt: skip
        self.hist_in = nn.Linear(c, d)
        self.word_in = nn.Linear(c, d)
        self.scale_emb = nn.Parameter(torch.randn(s_n + 1, d) * 0.02)  # s_n: prompt tokens
        self.hist_emb = nn.Parameter(torch.randn(d) * 0.02)
        self.start = nn.Parameter(torch.randn(d) * 0.02)
        self.cond_start = nn.Linear(d, d)
        self.blocks = nn.ModuleList(
            AdaLNBlock(d, cfg.renderer_heads, cfg.mlp_ratio) for _ in range(cfg.renderer_depth)
        )
        self.norm_out = nn.LayerNorm(d, elementwise_affine=False)
        self.ada_out = nn.Linear(d, 2 * d)
        nn.init.zeros_(self.ada_out.weight)
        nn.init.zeros_(self.ada_out.bias)
        self.head = nn.Linear(d, cfg.codebook_size)
        scale_ids = token_scales(cfg.scales)
        hh, ww = [], []
        for k in range(s_n):
            h, w = self.rope.grid_coords(k)
            hh.append(h)
            ww.append(w)
        self._frame = (scale_ids, torch.cat(hh), torch.cat(ww))
        self._tables: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}

    @property
    def tokens_per_frame(self) -> int:
        return int(self._frame[0].numel())

    @property
    def prefix_len(self) -> int:
        return self.history * self.tokens_per_frame + self.prompts

    # ------------------------------------------------------------------ layout
    def _rotary(self, part: str, device: torch.device):
        """cos / sin of the prefix (history frames 0..K-1, then the prompts) or of z_{t+1}."""
        key = (part, str(device))
        if key not in self._tables:
            sc, h, w = self._frame
            n, s_n, k = len(sc), self.cfg.num_scales, self.history
            if part == "prefix":
                t = torch.arange(k).repeat_interleave(n).float()
                s, hh, ww = sc.repeat(k), h.repeat(k), w.repeat(k)
                spatial = torch.ones(k * n, dtype=torch.bool)
                if self.prompts:
                    p = self.prompts
                    t = torch.cat([t, torch.full((p,), float(k - 1))])
                    s = torch.cat([s, torch.full((p,), s_n)])
                    hh, ww = torch.cat([hh, torch.zeros(p)]), torch.cat([ww, torch.zeros(p)])
                    spatial = torch.cat([spatial, torch.zeros(p, dtype=torch.bool)])
            else:
                t, s, hh, ww = torch.full((n,), float(k)), sc, h, w
                spatial = torch.ones(n, dtype=torch.bool)
            ang = self.rope.angles(t, s, hh.float(), ww.float(), spatial)
            self._tables[key] = tuple(x.to(device) for x in self.rope.cos_sin(ang))
        return self._tables[key]

    def attention_mask(self, device: torch.device) -> torch.Tensor:
        """``(N, N)`` bool, True = attend, over the whole sequence (prefix, then z_{t+1})."""
        np_, sc = self.prefix_len, self._frame[0]
        n = np_ + len(sc)
        mask = torch.zeros(n, n, dtype=torch.bool)
        mask[:, :np_] = True
        mask[np_:, np_:] = sc.view(1, -1) <= sc.view(-1, 1)
        return mask.to(device)

    # ------------------------------------------------------------------ embeddings
    def embed_prefix(self, history: list[torch.Tensor], prompts: torch.Tensor | None):
        """``history [(M, K, C, s, s)]`` (normalised latents) and prompt tokens ``(M, P, d)``."""
        parts = []
        for j in range(self.history):
            for k, z in enumerate(history):
                cells = z[:, j].flatten(2).transpose(1, 2).float()  # (M, s^2, C)
                parts.append(self.hist_in(cells) + self.scale_emb[k] + self.hist_emb)
        if self.prompts:
            if prompts is None:
                raise ValueError("this model takes motion prompts: pass them")
            parts.append(prompts + self.scale_emb[-1])
        return torch.cat([p.to(parts[0].dtype) for p in parts], dim=1)

    def embed_scale(self, k: int, cond: torch.Tensor, inp: torch.Tensor | None) -> torch.Tensor:
        """Input tokens of scale k of z_{t+1}: the start token for k = 0, else the resized sum
        of the coarser codes ``inp (M, C, s_k, s_k)``."""
        side = self.cfg.scales[k]
        if k == 0:
            tok = (self.start + self.cond_start(cond)).unsqueeze(1)
            return tok.expand(-1, side * side, -1) + self.scale_emb[0]
        return self.word_in(inp.flatten(2).transpose(1, 2).float()) + self.scale_emb[k]

    def logits(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        shift, scale = self.ada_out(cond).unsqueeze(1).chunk(2, dim=-1)
        return self.head(_modulate(self.norm_out(x), shift, scale)).float()

    # ------------------------------------------------------------------ full pass (training)
    def forward(
        self,
        history: list[torch.Tensor],  # [(M, K, C, s, s)]
        prompts: torch.Tensor | None,  # (M, P, d)
        cond: torch.Tensor,  # (M, d)
        inputs: list[torch.Tensor],  # [(M, C, s_k, s_k)] for k = 2..S (teacher forcing)
    ) -> torch.Tensor:
        """Logits ``(M, L, V)`` of every token of z_{t+1}."""
        cur = [self.embed_scale(0, cond, None)]
        cur += [self.embed_scale(k, cond, x) for k, x in enumerate(inputs, start=1)]
        x = torch.cat([self.embed_prefix(history, prompts), *[c.to(cond.dtype) for c in cur]], 1)
        dev = x.device
        (cp, sp), (cc, scur) = self._rotary("prefix", dev), self._rotary("current", dev)
        cos, sin = torch.cat([cp, cc]), torch.cat([sp, scur])
        mask = self.attention_mask(dev)
        for blk in self.blocks:
            x, _ = blk(x, cond, self.rope, cos, sin, mask)
        return self.logits(x[:, self.prefix_len :], cond)

    # ------------------------------------------------------------------ incremental (sampling)
    def prefix_cache(self, history, prompts, cond) -> Cache:
        """Keys / values of the prefix in every layer."""
        x = self.embed_prefix(history, prompts)
        cos, sin = self._rotary("prefix", x.device)
        cache = []
        for blk in self.blocks:
            x, kv = blk(x, cond, self.rope, cos, sin)
            cache.append(kv)
        return cache

    def step(self, k: int, cond: torch.Tensor, inp: torch.Tensor | None, cache: Cache):
        """Logits ``(M, s_k^2, V)`` of scale k given the cache of the prefix and the scales < k;
        returns them and the cache extended by scale k."""
        x = self.embed_scale(k, cond, inp).to(cond.dtype)
        cos, sin = self._rotary("current", x.device)
        sc = self._frame[0].to(x.device)
        sel = sc == k
        cos, sin = cos[sel], sin[sel]
        new = []
        for blk, past in zip(self.blocks, cache):
            x, kv = blk(x, cond, self.rope, cos, sin, None, past)
            new.append(kv)
        return self.logits(x, cond), new
