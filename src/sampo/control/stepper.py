"""One imagined transition at a time for many independent environments (Algorithm 2, eq. 26).

:class:`LatentStepper` holds a trained world model and its tokenizer and advances *slots*, one per
environment, by one frame: from each slot's planner states ``h_{t+1}^s`` and renderer history it
generates ``z_{t+1}^{1:S}`` coarse to fine, evaluates the task heads on it (section III-F), and
appends the new frame to the slot's key/value cache (one planner block of work, as
:func:`sampo.world.rollout.rollout` does). Every slot of a call goes through ONE batched renderer
pass (the ODE of every scale, which is where the time goes); the planner step is batched over the
slots whose caches sit at the same position (all of them unless autoresets have put environments
at different lengths of history; its cost is one block per frame).

The sampling noise x_0 is given by the caller (one draw per slot), so an environment's trajectory
depends only on its own random stream and not on which other environments share the batch.

:func:`make_stepper` picks the stepper of a model: this one for SAMPO++, :class:`~sampo.control.
sampo_stepper.SampoStepper` (same interface) for the conference model (``model.family=sampo``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from sampo.tokenizer.autoencoder import to_uint8
from sampo.world.config import check_ode_steps
from sampo.world.planner import PlannerCache
from sampo.world.rollout import encode_context, inference_autocast, resolve_dtype
from sampo.world.sampler import next_frame_fn


@dataclass
class Slot:
    """One environment's imagined state (batch 1 throughout)."""

    cache: PlannerCache  # keys/values of the frames held by the planner
    states: list[torch.Tensor]  # [h_{t+1}^s (1, D)]: the planner states for the next frame
    history: list[list[torch.Tensor]]  # per scale, the last renderer_history latents (1, C, s, s)
    # the planner states that generated the newest frame, and the action into it (None for a
    # one-frame context): what the proprioception head reads beside that frame
    prev_states: list[torch.Tensor] | None = None
    prev_action: torch.Tensor | None = None
    frames: int = 0  # frames seen (context + imagined)


@dataclass
class StepOutput:
    latents: list[torch.Tensor]  # [z_{t+1}^s (N, C, s, s)], float32
    reward: torch.Tensor | None = None  # (N,) R_psi(z_{t+1})
    success: torch.Tensor | None = None  # (N,) sigmoid(S_psi(z_{t+1}))
    proprio: torch.Tensor | None = None  # (N, P) Q_chi(z_{t+1}, h_{t+1}, a_t), head units
    slots: list[Slot] = field(default_factory=list)


def _cat_caches(caches: list[PlannerCache]) -> PlannerCache:
    c0 = caches[0]
    if len(caches) == 1:
        return c0
    layers = [
        (torch.cat([c.layers[i][0] for c in caches]), torch.cat([c.layers[i][1] for c in caches]))
        for i in range(len(c0.layers))
    ]
    return PlannerCache(layers, c0.frames, c0.next_t, c0.block_len)


def _row(cache: PlannerCache, i: int) -> PlannerCache:
    layers = [(k[i : i + 1], v[i : i + 1]) for k, v in cache.layers]
    return PlannerCache(layers, cache.frames, cache.next_t, cache.block_len)


class LatentStepper:
    """Batched incremental imagination with a world model and its tokenizer.

    ``steps`` / ``solver``: ODE steps per scale and solver (default: the model's); ``dtype``:
    inference precision (auto | float32 | bfloat16, default: the model's ``inference_dtype``);
    ``fast``: sample on the fast path of :mod:`sampo.world.sampler` (as ``rollout`` does: the
    reference's numbers, bit for bit in bf16, to float32 rounding in float32).
    """

    def __init__(self, model, tokenizer, steps=None, solver: str | None = None, dtype=None,
                 fast: bool = True):  # fmt: skip
        check_ode_steps(steps, model.cfg, "ode_steps")
        self.model = model.eval()
        self.tokenizer = tokenizer
        self.cfg = model.cfg
        self.steps = steps
        self.solver = solver
        self.dtype = dtype or model.cfg.inference_dtype
        self.fast = fast
        self.device = next(model.parameters()).device

    # ------------------------------------------------------------------ frames <-> latents
    def encode(self, frames: np.ndarray) -> list[torch.Tensor]:
        """``uint8 (B, T, H, W, 3)`` -> latent pyramid ``[(B, T, C, s, s)]``."""
        return encode_context(self.model, frames, self.tokenizer)

    @torch.no_grad()
    def decode(self, latents: list[torch.Tensor]) -> np.ndarray:
        """The finest scale ``z^S = f^0`` ``(N, C, h, w)`` -> ``uint8 (N, H, W, 3)``."""
        return to_uint8(torch.as_tensor(self.tokenizer.decode(latents[-1].float())))

    def noise_shapes(self) -> list[tuple[int, int, int]]:
        """Shape ``(C, s, s)`` of one slot's noise x_0 per scale."""
        return [(self.cfg.latent_channels, s, s) for s in self.cfg.scales]

    def draw_noise(self, rng: np.random.Generator) -> list[np.ndarray]:
        """One slot's x_0 per scale, from the environment's own random stream."""
        return [rng.standard_normal(shape, dtype=np.float32) for shape in self.noise_shapes()]

    # ------------------------------------------------------------------ context
    def _context(self, pyramid: list[torch.Tensor], context_actions: torch.Tensor | None):
        """The checked context of :meth:`start` on the model's device: the latents ``[(1, Tc, C,
        s, s)]`` as float, and the context actions ``(1, Tc-1, A)`` as float where the model
        takes them (else as given)."""
        model = self.model
        model.check_latents(pyramid, "context")
        tc = pyramid[0].shape[1]
        if self.cfg.action_conditioned and tc > 1:
            model.check_actions(context_actions, (1, tc - 1), "context_actions")
            context_actions = context_actions.float().to(self.device)
        return [p.float().to(self.device) for p in pyramid], context_actions

    @torch.no_grad()
    def start(self, pyramid: list[torch.Tensor], context_actions: torch.Tensor | None) -> Slot:
        """A slot from one context: ``pyramid [(1, Tc, C, s, s)]`` and the centred actions between
        its frames ``(1, Tc-1, A)`` (None for an action-free model or Tc = 1)."""
        model, cfg = self.model, self.cfg
        z, context_actions = self._context(pyramid, context_actions)
        tc = z[0].shape[1]
        cache, states, prev_states = model.init_cache(), None, None
        with inference_autocast(self.dtype, self.device):
            for i in range(tc):
                prev = None if (i == 0 or context_actions is None) else context_actions[:, i - 1]
                prev_states = states
                states, cache = model.planner.step(cache, [s[:, i] for s in z], prev)
        hist = [[s[:, i] for i in range(max(0, tc - cfg.renderer_history), tc)] for s in z]
        prev_a = None if (tc < 2 or context_actions is None) else context_actions[:, tc - 2]
        return Slot(cache, states, hist, prev_states, prev_a, tc)

    # ------------------------------------------------------------------ one transition
    @torch.no_grad()
    def step(
        self,
        slots: list[Slot],
        actions: torch.Tensor | None,  # (N, A) centred ā_t
        noise: list[torch.Tensor],  # [(N, C, s, s)] x_0 per scale
    ) -> StepOutput:
        """``z_{t+1}`` for every slot (eq. 26), the heads on it, and the advanced slots."""
        model, cfg, dev = self.model, self.cfg, self.device
        n = len(slots)
        a = None
        if cfg.action_conditioned:
            a = model.check_actions(actions, (n,)).float().to(dev)
        states = [torch.cat([sl.states[s] for sl in slots]) for s in range(cfg.num_scales)]
        hwin = [
            torch.cat([model.history_frames(sl.history[s]) for sl in slots])
            for s in range(cfg.num_scales)
        ]
        sample_next = next_frame_fn(model, resolve_dtype(self.dtype, dev), self.fast)
        with inference_autocast(self.dtype, dev):
            nxt = sample_next(states, hwin, a, noise=noise, steps=self.steps, solver=self.solver)
        z = [x.float() for x in nxt.latents]
        used = [h.float() for h in states]
        out = StepOutput(z)
        heads = model.heads
        if heads.reward is not None:
            out.reward = heads.reward(z)
        if heads.success is not None:
            out.success = torch.sigmoid(heads.success(z))
        if heads.proprio is not None:
            out.proprio = heads.proprio(z, used, a)
        with inference_autocast(self.dtype, dev):
            new_states, new_cache = self._advance_planner(slots, nxt.latents, a)
        for i, sl in enumerate(slots):
            hist = [
                (sl.history[s] + [nxt.latents[s][i : i + 1]])[-cfg.renderer_history :]
                for s in range(cfg.num_scales)
            ]
            out.slots.append(
                Slot(new_cache[i], new_states[i], hist, [u[i : i + 1] for u in used],
                     None if a is None else a[i : i + 1], sl.frames + 1)
            )  # fmt: skip
        return out

    def _advance_planner(
        self, slots: list, latents: list[torch.Tensor], a: torch.Tensor | None
    ) -> tuple[list[list[torch.Tensor]], list[PlannerCache]]:
        """Append the new frame ``latents [(N, C, s, s)]`` (and action ``a (N, A)``) to every
        slot's key/value cache: one batched planner step per group of slots whose caches sit at
        the same position. Per slot its states for the next frame ``[h^s (1, D)]`` and its cache
        (the caller holds the autocast)."""
        n, dev = len(slots), self.device
        new_states: list[list[torch.Tensor] | None] = [None] * n
        new_cache: list[PlannerCache | None] = [None] * n
        groups: dict[tuple[int, int], list[int]] = {}
        for i, sl in enumerate(slots):
            groups.setdefault((sl.cache.frames, sl.cache.next_t), []).append(i)
        for idx in groups.values():
            sel = torch.tensor(idx, device=dev)
            cache = _cat_caches([slots[i].cache for i in idx])
            h, cache = self.model.planner.step(
                cache, [x.index_select(0, sel) for x in latents],
                None if a is None else a.index_select(0, sel),
            )  # fmt: skip
            for j, i in enumerate(idx):
                new_states[i] = [x[j : j + 1] for x in h]
                new_cache[i] = _row(cache, j)
        return new_states, new_cache

    @torch.no_grad()
    def context_proprio(self, slot: Slot, pyramid: list[torch.Tensor]) -> torch.Tensor | None:
        """The proprioception head on the newest context frame ``(1, P)``, from the planner states
        that predicted it (None without a head or with a one-frame context)."""
        heads = self.model.heads
        if heads.proprio is None or slot.prev_states is None:
            return None
        z = [p[:, -1].float().to(self.device) for p in pyramid]
        return heads.proprio(z, [h.float() for h in slot.prev_states], slot.prev_action)


def make_stepper(model, tokenizer, steps=None, solver: str | None = None, dtype=None):
    """The stepper of ``model``: :class:`LatentStepper`, or for a SAMPO model (``family`` sampo)
    :class:`~sampo.control.sampo_stepper.SampoStepper`."""
    if getattr(model, "family", "sampo++") == "sampo":
        from sampo.control.sampo_stepper import SampoStepper

        return SampoStepper(model, tokenizer, steps, solver, dtype)
    return LatentStepper(model, tokenizer, steps, solver, dtype)
