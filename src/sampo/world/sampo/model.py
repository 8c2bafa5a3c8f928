"""The SAMPO transition model (the conference version, the discrete baseline of the paper):
a temporal transformer with a single state, and a next-scale transformer over codebook indices.

For a transition t -> t+1:

1. the temporal planner of SAMPO++ with ``planner=single`` (``sampo.world.planner``) reads the
   latent pyramids ``z_{<=t}`` (continuous, the embedded tokens) and the actions ``a_{<t}`` and
   gives one state ``h_{t+1}``, shared by every scale;
2. the next-scale transformer (``transformer``) predicts the tokens of z_{t+1} coarse to fine,
   conditioned by adaLN on ``(h_{t+1}, a_t)``, attending to the tokens of the previous
   ``renderer_history`` frames and to the motion prompt tokens (``motion``);
3. the objective is the cross-entropy of every token of every predicted frame (teacher forcing).

The interface is the one of ``WorldModel`` that rollouts, checks and the evaluation use: latent
pyramids ``[(B, T, C, s, s)]`` (normalised, as the VQ tokenizer's ``encode`` gives them), centred
actions, ``pool`` (Pool_s of eq. 7), ``rollout`` (:mod:`sampo.world.sampo.rollout`) and
``save_pretrained`` / ``from_pretrained``. There is no velocity field, hence no drift / control
split (No-op Res. and E_s(a) are null for it), and no task heads (the reward / success /
proprioception heads of section III-F are SAMPO++'s): ``heads`` is there with every head None,
as for a SAMPO++ model trained without them, so the learned-simulator code reads it alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.tokenizer.pyramid import build_pyramid
from sampo.world.config import WorldModelConfig
from sampo.world.heads import TaskHeads
from sampo.world.layers import MLP
from sampo.world.losses import history_windows
from sampo.world.planner import TemporalPlanner
from sampo.world.pooling import LatentPool
from sampo.world.sampo.config import SampoConfig
from sampo.world.sampo.motion import MotionPromptEncoder
from sampo.world.sampo.tokens import Codebook, split_tokens
from sampo.world.sampo.transformer import NextScaleTransformer
from sampo.world.world_model import WorldModel


def planner_config(cfg: SampoConfig) -> WorldModelConfig:
    """The ``WorldModelConfig`` of the single-state temporal planner of a SAMPO config."""
    return WorldModelConfig(
        scales=list(cfg.scales), latent_channels=cfg.latent_channels, action_dim=cfg.action_dim,
        action_conditioned=cfg.action_conditioned, planner="single", rope="scale_index",
        planner_dim=cfg.planner_dim, planner_depth=cfg.planner_depth,
        planner_heads=cfg.planner_heads, max_history=cfg.max_history,
        planner_grid=cfg.planner_grid, mlp_ratio=cfg.mlp_ratio, pool_side=cfg.pool_side,
        rope_time_base=cfg.rope_time_base, rope_scale_base=cfg.rope_scale_base,
        rope_grid_base=cfg.rope_grid_base, ode_steps=[1] * len(cfg.scales),
    )  # fmt: skip


@dataclass
class NextTokens:
    """One generated frame: its token maps ``[(N, s, s)]`` and latent pyramid ``[(N, C, s, s)]``."""

    tokens: list[torch.Tensor]
    latents: list[torch.Tensor]


class SampoModel(nn.Module):
    family = "sampo"

    def __init__(self, cfg: SampoConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        d = cfg.renderer_dim
        self.pool = LatentPool(cfg.scales, cfg.latent_channels, cfg.planner_dim, cfg.pool_side)
        self.planner = TemporalPlanner(planner_config(cfg))
        self.planner.aux = nn.ModuleList()  # the g_s heads of eq. (8) are SAMPO++'s
        self.codebook = Codebook(cfg.codebook_size, cfg.latent_channels, cfg.scales)
        self.state_proj = nn.Linear(cfg.planner_dim, d)
        self.action_emb = MLP(cfg.action_dim, d, d) if cfg.action_conditioned else None
        self.motion = MotionPromptEncoder(d) if cfg.motion_prompts else None
        self.transformer = NextScaleTransformer(cfg)
        self.heads = TaskHeads(planner_config(cfg))  # no heads: reward, success, proprio None

    # the input checks are WorldModel's (they read only cfg)
    check_latents = WorldModel.check_latents
    check_actions = WorldModel.check_actions
    history_frames = WorldModel.history_frames

    # ------------------------------------------------------------------ pieces
    def latents_of(self, tokens: torch.Tensor) -> list[torch.Tensor]:
        """Flat tokens ``(..., L)`` -> the normalised latent pyramid ``[(..., C, s, s)]``."""
        lead = tokens.shape[:-1]
        maps = split_tokens(tokens.reshape(-1, tokens.shape[-1]), self.cfg.scales)
        f0 = self.codebook.latent(maps)
        return build_pyramid(f0.reshape(*lead, *f0.shape[1:]), self.cfg.scales)

    def condition(self, state: torch.Tensor, action: torch.Tensor | None) -> torch.Tensor:
        """The adaLN condition ``c = SiLU(W_h h_{t+1} + W_a a_t)``: ``(M, d)``."""
        c = self.state_proj(state)
        if self.action_emb is not None:
            if action is None:
                raise ValueError("this model is action-conditioned: pass the centred action")
            c = c + self.action_emb(action)
        return F.silu(c)

    def prompt_tokens(self, feats: torch.Tensor | None) -> torch.Tensor | None:
        if self.motion is None:
            return None
        if feats is None:
            raise ValueError("this model takes motion prompts (model.motion_prompts=true)")
        return self.motion(feats.float())

    # ------------------------------------------------------------------ objective
    def loss(
        self,
        tokens: torch.Tensor,  # (B, T, L) ground-truth tokens of a window
        actions: torch.Tensor | None,  # (B, T-1, A) centred
        prompts: torch.Tensor | None = None,  # (B, P, FEATURES) from the context frames
        context: int = 1,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Cross-entropy over the codebook of every token of frames ``context .. T-1``, each
        predicted from the true history (teacher forcing), coarse to fine."""
        cfg = self.cfg
        b, t, n_tok = tokens.shape
        if n_tok != cfg.tokens_per_frame or not 1 <= context < t:
            raise ValueError(
                f"tokens: expected (B, T, {cfg.tokens_per_frame}) with 1 <= context < T, got "
                f"{tuple(tokens.shape)} and context {context}"
            )
        actions = self.check_actions(actions, (b, t - 1))
        z = self.latents_of(tokens)  # [(B, T, C, s, s)]
        states = self.planner(z, actions)[0]  # (B, T, D): entry i is h_{i+1}
        steps = torch.arange(context - 1, t - 1, device=tokens.device)  # transitions i -> i+1
        m = b * len(steps)
        hist = [history_windows(x, cfg.renderer_history)[:, steps].flatten(0, 1) for x in z]
        act = None if actions is None else actions[:, steps].flatten(0, 1)
        cond = self.condition(states[:, steps].flatten(0, 1), act)
        target = tokens[:, steps + 1].flatten(0, 1)  # (M, L)
        maps = split_tokens(target, cfg.scales)
        inputs = self.codebook.scale_inputs(maps)
        feats = None if prompts is None else prompts.repeat_interleave(len(steps), dim=0)
        logits = self.transformer(hist, self.prompt_tokens(feats), cond, inputs)  # (M, L, V)
        ce = F.cross_entropy(
            logits.reshape(m * n_tok, -1), target.reshape(-1), label_smoothing=cfg.label_smoothing
        )
        with torch.no_grad():
            right = (logits.argmax(-1) == target).float()
            terms = {"ce": ce.detach(), "acc": right.mean()}
            for k, part in enumerate(right.split([s * s for s in cfg.scales], dim=1)):
                terms[f"acc_s{k}"] = part.mean()
        return ce, terms

    # ------------------------------------------------------------------ sampling
    @torch.no_grad()
    def sample_next(
        self,
        state: torch.Tensor,  # (N, D): h_{t+1}
        history: list[torch.Tensor],  # [(N, K, C, s, s)]
        action: torch.Tensor | None,  # (N, A)
        prompts: torch.Tensor | None = None,  # (N, P, d) prompt tokens
        uniforms: list[torch.Tensor] | None = None,  # per scale (N or 1, s^2, V) in (0, 1)
        guide: torch.Tensor | None = None,  # (N, C, H, W) normalised w for rectification
    ) -> NextTokens:
        """Tokens of z_{t+1}, coarse to fine: per scale the logits (``top_k``-truncated, divided
        by ``sample_temperature``) plus Gumbel noise from ``uniforms``, argmax; temperature 0
        (or no ``uniforms``) takes the most likely code."""
        cfg, cb = self.cfg, self.codebook
        cond = self.condition(state, action)
        cache = self.transformer.prefix_cache(history, prompts, cond)
        side = cfg.scales[-1]
        partial = None
        target = None if guide is None else cb.denormalize(guide.float())
        maps = []
        for k in range(cfg.num_scales):
            inp = None if k == 0 else cb.scale_input(partial, k)
            logits, cache = self.transformer.step(k, cond, inp, cache)  # (N, s^2, V)
            if target is not None:
                from sampo.world.rectification import rectify_logits

                cells, codes = cb.residual_cells(target, partial, k)
                logits = rectify_logits(logits, cells, codes, cfg.rectification_strength)
            idx = _pick(logits, cfg.sample_temperature, cfg.top_k, None if uniforms is None
                        else uniforms[k])  # fmt: skip
            maps.append(idx.view(-1, cfg.scales[k], cfg.scales[k]))
            h = cb.code_map(maps[-1], side)
            partial = h if partial is None else partial + h
        f0 = cb.normalize(partial)
        return NextTokens(maps, build_pyramid(f0, cfg.scales))

    # ------------------------------------------------------------------ rollout, io
    def rollout(self, context, actions=None, **kwargs):
        """Algorithm 2 for SAMPO; see :func:`sampo.world.sampo.rollout.rollout`."""
        from sampo.world.sampo.rollout import rollout

        return rollout(self, context, actions, **kwargs)

    def save_pretrained(self, directory, tokenizer=None, tokenizer_ref=None):
        from sampo.world.sampo.persist import save_pretrained

        return save_pretrained(self, directory, tokenizer, tokenizer_ref)

    @classmethod
    def from_pretrained(cls, directory, device="cpu") -> SampoModel:
        from sampo.world.persist import load_pretrained

        return load_pretrained(directory, device)


def _pick(logits: torch.Tensor, temperature: float, top_k: int, u: torch.Tensor | None):
    """Gumbel-max sampling of ``logits (N, L, V)`` -> ``(N, L)``."""
    logits = logits.float()
    if top_k and top_k < logits.shape[-1]:
        kth = logits.topk(top_k, dim=-1).values[..., -1:]
        logits = logits.masked_fill(logits < kth, float("-inf"))
    if temperature == 0 or u is None:
        return logits.argmax(-1)
    gumbel = -torch.log(-torch.log(u.to(logits.device).clamp(1e-10, 1 - 1e-7)))
    return (logits / temperature + gumbel).argmax(-1)
