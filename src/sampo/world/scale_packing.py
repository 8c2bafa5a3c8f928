"""Scale packing (ours): the scales of one frame integrated in one ODE loop where none of them
reads another, for the inference path of :mod:`sampo.world.sampler`.

In the paper's cascade (Algorithm 2) scale s is generated after the scales ``< s`` and reads
them as its condition (``P_up`` of ``z_{t+1}^{<s}``), so the scales run one after the other:
``sum_s ode_steps[s]`` velocity evaluations per frame. With ``coarse_condition = "none"`` (ours,
:mod:`sampo.world.coarse_condition`) every coarse slot of the context is zero and the scales
are independent given the planner states ``h_{t+1}^s``, the history and the action. The scales
with the same number of ODE steps then share one loop: their tokens are concatenated, each
velocity evaluation runs the renderer once over all of them, with attention kept inside each
scale (as the training path's ``segments``) and each token modulated by its own scale's adaLN
row. At ``ode_steps = [2, 2, 2, 2]`` a frame costs 2 renderer calls instead of 8, which is what
bounds small batches on a CPU (kernel launches, not FLOPs).

What it computes is what :meth:`FastSampler.sample_next` computes one scale at a time: the
same noise draws (all drawn first, in scale order; the loop draws nothing), the same per-token
arithmetic; only the matmuls see more rows. ``tests/world/test_scale_packing.py`` states the
tolerance. Off where a scale reads another (``coarse_condition = "next"``) and with action
guidance (``action_guidance != 1``); :func:`packable` says which.
"""

from __future__ import annotations

import torch

from sampo.world import ode
from sampo.world.renderer import FlowRenderer
from sampo.world.world_model import NextFrame, initial_noise


def packable(model) -> bool:
    """True where the scales of one frame are independent (for a model the fast path covers,
    :func:`sampo.world.sampler.supports`)."""
    return model.cfg.coarse_condition == "none" and model.cfg.action_guidance == 1.0


def step_groups(steps: list[int]) -> list[list[int]]:
    """Scales grouped by their ODE step count, in order of their first scale:
    ``[8, 8, 6, 6] -> [[0, 1], [2, 3]]``."""
    groups: dict[int, list[int]] = {}
    for s, n in enumerate(steps):
        groups.setdefault(n, []).append(s)
    return list(groups.values())


def sample_packed(sampler, states, history, action, noise=None, generator=None, steps=None,
                  solver=None) -> NextFrame:  # fmt: skip
    """:meth:`FastSampler.sample_next` for a :func:`packable` model, one loop per step group."""
    model = sampler.model
    cfg = model.cfg
    b, dev = states[0].shape[0], states[0].device
    n_s = len(cfg.scales)
    per = [steps[s] if isinstance(steps, list) else steps for s in range(n_s)]
    per = [n or cfg.ode_steps[s] for s, n in enumerate(per)]
    solver = solver or cfg.ode_solver
    x0 = [initial_noise(cfg, s, b, dev, noise, generator) for s in range(n_s)]
    fine = history[-1][:, -1]  # z_t^S (coarse_fine_context)
    out, drift, control = [None] * n_s, [None] * n_s, [None] * n_s
    maps = FlowRenderer._to_maps  # tokens (B, N, C) -> each scale's (B, C, H_s, W_s)
    for group in step_groups(per):
        ctxs = [model.render_context([], history[s], s, fine) for s in group]
        st = torch.stack([states[s] for s in group], 1)  # (B, n, D)
        plan = sampler.renderer.prepare(ctxs, st, action, group)
        x = torch.cat([x0[s].float().flatten(2).transpose(1, 2) for s in group], 1)
        x, d, c = _solve(sampler, x, plan, per[group[0]], solver)
        for s, xs in zip(group, maps(x, plan)):
            out[s] = model.from_flow(xs, history[s])
        if d is not None:
            for s, ds, cs in zip(group, maps(d, plan), maps(c, plan)):
                drift[s], control[s] = ds, cs
    has = drift[0] is not None
    return NextFrame(out, drift if has else None, control if has else None)


def _solve(sampler, x, plan, steps: int, solver: str):
    """``ode.solve`` on the packed tokens ``x (B, N, C)`` with the time table (as
    ``FastSampler._solve``)."""
    table = sampler.time_table(plan, ode.flow_times(steps, solver))
    packed = (tuple(plan.sizes), plan.seg)
    rows = iter(table)

    def field(x, tau):  # ode.solve evaluates at the table's times, in its order
        return sampler.velocity(x, plan, next(rows), packed)

    with torch.autocast(x.device.type, enabled=False):
        r = ode.solve(field, x, steps, solver)
    return r.x1, r.drift, r.control
