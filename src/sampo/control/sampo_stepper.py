"""One imagined transition at a time for many environments, with the conference model SAMPO
(``model.family=sampo``): the learned simulator of :class:`~sampo.control.WorldModelEnv` and its
vector form on a discrete next-scale model.

:class:`SampoStepper` has the interface of :class:`~sampo.control.stepper.LatentStepper` and does,
slot by slot, what :func:`sampo.world.sampo.rollout.rollout` does for a batch: the context is
planned once through the single-state temporal planner's key/value cache and gives the motion
prompt (optical flow on the decoded context frames, fixed for the episode); each step samples the
tokens of z_{t+1} coarse to fine (:meth:`SampoModel.sample_next`, one batched pass for every
slot), with optical-flow rectification when the model has it on, then advances the planner by one
block. Its sampling noise is Gumbel noise from uniforms, one per token and code, drawn from the
environment's own random stream (none at ``sample_temperature=0``: argmax tokens). A SAMPO model
has no task heads, so the reward is 0 and there is no success probability or agent position.
There is no ODE either: ``steps`` / ``solver`` do not apply and are ignored, as the rollout
ignores them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sampo.control.stepper import LatentStepper, StepOutput
from sampo.world.planner import PlannerCache
from sampo.world.rectification import frame_tokenizer, warped_targets
from sampo.world.rollout import inference_autocast, plan_context
from sampo.world.sampo.rollout import context_prompts


@dataclass
class SampoSlot:
    """One environment's imagined state (batch 1 throughout)."""

    cache: PlannerCache  # keys/values of the frames held by the temporal planner
    state: torch.Tensor  # h_{t+1} (1, D): the single temporal state for the next frame
    history: list[list[torch.Tensor]]  # per scale, the last frames (1, C, s, s), oldest first
    prompts: torch.Tensor | None  # (1, P, d) motion-prompt tokens of the context
    frames: int = 0  # frames seen (context + imagined)


class SampoStepper(LatentStepper):
    """Batched incremental imagination with a SAMPO model and its tokenizer (module doc)."""

    def __init__(self, model, tokenizer, steps=None, solver: str | None = None, dtype=None):
        super().__init__(model, tokenizer, steps, solver, dtype)
        # the frames a slot keeps: what the next-scale transformer attends to, and the two
        # that rectification estimates the flow from
        self.keep = max(self.cfg.renderer_history, 2 if self.cfg.rectification else 1)

    def noise_shapes(self) -> list[tuple[int, int]]:
        """Shape ``(s^2, V)`` of one slot's uniforms per scale (none when sampling is greedy)."""
        cfg = self.cfg
        if cfg.sample_temperature == 0:
            return []
        return [(s * s, cfg.codebook_size) for s in cfg.scales]

    def draw_noise(self, rng: np.random.Generator) -> list[np.ndarray]:
        """One slot's uniforms per scale, from the environment's own random stream."""
        return [rng.random(shape, dtype=np.float32) for shape in self.noise_shapes()]

    @torch.no_grad()
    def start(self, pyramid: list[torch.Tensor], context_actions: torch.Tensor | None):
        """A slot from one context ``[(1, Tc, C, s, s)]`` and its centred actions
        ``(1, Tc-1, A)`` (None for Tc = 1)."""
        model = self.model
        z, context_actions = self._context(pyramid, context_actions)
        tc = z[0].shape[1]
        feats = context_prompts(model, z, self.tokenizer)
        with inference_autocast(self.dtype, self.device):
            states, cache = plan_context(model, PlannerCache(), z, context_actions)
            prompts = None if feats is None else model.prompt_tokens(feats.to(self.device))
        hist = [[s[:, i] for i in range(max(0, tc - self.keep), tc)] for s in z]
        return SampoSlot(cache, states[0], hist, prompts, tc)

    @torch.no_grad()
    def step(self, slots: list[SampoSlot], actions: torch.Tensor | None,
             noise: list[torch.Tensor]) -> StepOutput:  # fmt: skip
        """``z_{t+1}`` for every slot from its uniforms ``noise [(N, s^2, V)]`` (``[]``: argmax
        tokens), and the advanced slots; no heads, so no reward, success or proprio."""
        model, cfg, dev = self.model, self.cfg, self.device
        n = len(slots)
        a = None
        if cfg.action_conditioned:
            a = model.check_actions(actions, (n,)).float().to(dev)
        latents: list[torch.Tensor | None] = [None] * n
        with inference_autocast(self.dtype, dev):
            # slots that can be rectified (two frames for the flow) and those that cannot
            rect = [cfg.rectification and len(sl.history[0]) >= 2 for sl in slots]
            for flag in (False, True):
                idx = [i for i in range(n) if rect[i] == flag]
                if idx:
                    for i, z in zip(idx, self._sample(slots, idx, a, noise, flag)):
                        latents[i] = z
            nxt = [torch.cat([latents[i][s] for i in range(n)]) for s in range(cfg.num_scales)]
            new_states, new_cache = self._advance_planner(slots, nxt, a)
        out = StepOutput([x.float() for x in nxt])
        for i, sl in enumerate(slots):
            hist = [(sl.history[s] + [nxt[s][i : i + 1]])[-self.keep :] for s in range(len(nxt))]
            out.slots.append(
                SampoSlot(new_cache[i], new_states[i][0], hist, sl.prompts, sl.frames + 1)
            )
        return out

    def _sample(self, slots, idx, a, noise, rectify: bool) -> list[list[torch.Tensor]]:
        """The next frame of the slots ``idx`` (one batched pass): per slot its pyramid."""
        model, cfg = self.model, self.cfg
        sel = torch.tensor(idx)
        state = torch.cat([slots[i].state for i in idx])
        hist = [
            torch.cat([model.history_frames(slots[i].history[s]) for i in idx])
            for s in range(cfg.num_scales)
        ]
        prompts = None
        if slots[idx[0]].prompts is not None:
            prompts = torch.cat([slots[i].prompts for i in idx])
        uniforms = [u.index_select(0, sel) for u in noise] or None
        guide = None
        if rectify:  # Sec. III-E: toward the previous frame warped by the estimated flow
            tok = frame_tokenizer(model, self.tokenizer)
            prev = [torch.cat([slots[i].history[s][-2] for i in idx]) for s in range(len(hist))]
            cur = [torch.cat([slots[i].history[s][-1] for i in idx]) for s in range(len(hist))]
            guide = warped_targets(prev, cur, tok, cfg.rectification_flow)[-1]
        act = None if a is None else a.index_select(0, sel.to(a.device))
        nxt = model.sample_next(state, hist, act, prompts, uniforms, guide)
        return [[z[j : j + 1] for z in nxt.latents] for j in range(len(idx))]
