"""The coarser-scale condition ``z_{t+1}^{<s}`` of L_Flow (eq. 4, 9-12) in training.

At inference the coarser scales that condition scale s are the ones the model has just generated
(Algorithm 2); in training L_Flow takes them from the encoded ground truth. Two ways to close
that gap, both off at 0:

- ``coarse_noise`` (ours, conditioning augmentation): the true coarser scales plus
  ``N(0, sigma^2)`` noise, ``sigma ~ U(0, coarse_noise)`` per transition;
- ``coarse_generated`` (the paper's "scheduled generated latents", Sec. III-B below eq. 5, at
  a constant probability: the paper gives no schedule): with this probability per transition
  the coarser scales are the model's own stopped-gradient samples of them, generated coarse to
  fine from the same history, planner state and action (``roll_ode_steps`` Euler steps per
  scale, x_0 drawn as at inference, i.e. scaled by ``sample_temperature``; in training mode, so
  without action guidance). A finer scale then learns to produce the true frame from a coarse
  condition that is wrong the way the model's own is, instead of copying whatever motion the
  coarse scales made up.

Where both apply, a transition with a generated condition takes it without extra noise. With
``coarse_condition = "none"`` no scale reads the condition, and neither is drawn.
"""

from __future__ import annotations

import torch

from sampo.world.loss_ops import normal, uniform
from sampo.world.world_model import initial_noise


@torch.no_grad()
def generated_coarse(model, history, states, action, generator=None) -> list[torch.Tensor]:
    """The model's own samples of the coarser scales ``z^_{t+1}^{1..S-1}`` (coarsest first),
    each conditioned on the ones generated before it: ``history [(M, K, C, H_s, W_s)]``,
    ``states [(M, D)]`` (h_{t+1}^s) and ``action (M, A)`` per transition."""
    cfg = model.cfg
    m, dev = states[0].shape[0], states[0].device
    out: list[torch.Tensor] = []
    for s in range(cfg.num_scales - 1):
        x0 = initial_noise(cfg, s, m, dev, generator=generator)
        res = model.sample_scale(
            x0, s, out, history[s], states[s], action, cfg.roll_ode_steps, "euler",
            fine=history[-1][:, -1],
        )  # fmt: skip
        out.append(res.x1.detach())
    return out


def flow_coarse_condition(model, x1, history, states, action, generator=None) -> list[torch.Tensor]:
    """The coarser-scale condition of L_Flow for every transition: ``x1 [(M, C, H_s, W_s)]``
    the encoded true next frame per scale (the finest is returned unchanged: no scale is
    conditioned on it), noised and/or replaced by generated samples as the config asks."""
    cfg = model.cfg
    m, dev = x1[0].shape[0], x1[0].device
    cond = list(x1)
    if cfg.coarse_condition == "none":  # render_context zeroes every coarse slot
        return cond
    if cfg.coarse_noise > 0:
        sigma = cfg.coarse_noise * uniform((m, 1, 1, 1), generator, dev)
        noise = [normal(x.shape, generator, dev) for x in x1[:-1]]
        cond = [x + sigma * n for x, n in zip(x1[:-1], noise)] + [x1[-1]]
    if cfg.coarse_generated > 0 and cfg.num_scales > 1:
        use = uniform((m,), generator, dev) < cfg.coarse_generated
        if use.any():  # sample only the transitions that take a generated condition
            idx = use.nonzero().squeeze(1)
            gen = generated_coarse(
                model, [h[idx] for h in history], [st[idx] for st in states],
                None if action is None else action[idx],
                generator,
            )  # fmt: skip
            cond = [c.index_put((idx,), g.to(c.dtype)) for g, c in zip(gen, cond)] + [cond[-1]]
    return cond
