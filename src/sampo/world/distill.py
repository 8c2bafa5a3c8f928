"""Few-step distillation of the flow renderer (ours; issue 13's optional lever, not in the paper).

A trained SAMPO++ world model samples each scale of Algorithm 2 by integrating equation (11)
with its own Euler steps (``ode_steps``, e.g. 8-8-6-6: 28 velocity evaluations per frame). The
*student* is a copy of it whose renderer learns to reach the teacher's end point in ``steps``
Euler steps (1 by default) from the same x_0, for the same context frames, planner state
h^s_{t+1} and action:

    L_distill = 1/S sum_s || Phi_student^s(x_0^s; steps) - sg(Phi_teacher^s(x_0^s; N_s)) ||^2

where Phi is the Euler solution of eq. (11) at tau = 1 (mapped back to z^s_{t+1} for the
``delta`` flow target) and the student's steps are unrolled and back-propagated. Scale s is
conditioned on the teacher's coarser scales (at sampling time the student's own: it reaches
the teacher's within the distillation error). The planner, the pooling and the task heads are
frozen and stay the teacher's, so only the sampler changes: heads, planner states and every
metric read the same network as before.

Actions: on a share ``swap`` of the rows the action is another row's of the batch, so the
student also learns the teacher's response to actions the data never paired with this context
(what CF Acc and MPC ask of it), not only to the recorded ones.

The student is an ordinary world model (``ode_steps = [steps] * S``): every command loads it
unchanged; ``sampo distill`` writes it and records its teacher in ``OUT/model/distilled.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from sampo.core.config import ConfigError
from sampo.world.losses import checked_window, history_windows
from sampo.world.world_model import WorldModel, initial_noise

DISTILLED_FILE = "distilled.json"


@dataclass
class DistillConfig:
    steps: int = 1  # the student's Euler steps per scale
    teacher_steps: list[int] = field(default_factory=list)  # per scale; []: the teacher's own
    swap: float = 0.5  # share of rows whose action is another row's (0: the data's only)

    def validate(self, num_scales: int | None = None) -> None:
        if self.steps < 1:
            raise ConfigError(f"distill.steps: must be >= 1, got {self.steps}")
        if not 0.0 <= self.swap <= 1.0:
            raise ConfigError(f"distill.swap: must be in [0, 1], got {self.swap}")
        if any(int(n) < 1 for n in self.teacher_steps):
            raise ConfigError(f"distill.teacher_steps: every entry must be >= 1, got "
                              f"{self.teacher_steps}")  # fmt: skip
        if num_scales is not None and self.teacher_steps and len(self.teacher_steps) != num_scales:
            raise ConfigError(
                f"distill.teacher_steps: one entry per scale ({num_scales}), got "
                f"{self.teacher_steps}"
            )


def make_student(teacher: WorldModel, steps: int) -> WorldModel:
    """A copy of ``teacher`` that samples with ``steps`` Euler steps per scale, without action
    guidance; only its renderer is trainable (planner, pooling and heads stay the teacher's,
    frozen)."""
    from dataclasses import replace

    # the student learns the teacher's (possibly guided) frames, so it samples unguided
    cfg = replace(teacher.cfg, ode_steps=[steps] * teacher.cfg.num_scales, ode_solver="euler",
                  action_guidance=1.0, action_guidance_scales=[])  # fmt: skip
    student = WorldModel(cfg)
    student.load_state_dict(teacher.state_dict())
    for name, p in student.named_parameters():
        p.requires_grad_(name.startswith("renderer."))
    return student


def swap_actions(actions: torch.Tensor, share: float, generator=None) -> torch.Tensor:
    """``actions (M, A)`` with a share ``share`` of the rows replaced by another row's."""
    m = actions.shape[0]
    if share <= 0 or m < 2:
        return actions
    perm = torch.randperm(m, generator=generator).to(actions.device)
    rows = torch.rand(m, generator=generator).to(actions.device) < share
    return torch.where(rows.unsqueeze(1), actions[perm], actions)


def distill_loss(
    student: WorldModel,
    teacher: WorldModel,
    latents: list[torch.Tensor],  # [(B, T, C, H_s, W_s)] ground truth, coarsest first
    actions: torch.Tensor | None,  # (B, T-1, A) centred
    cfg: DistillConfig,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``L_distill`` (module docstring) on every transition t -> t+1 of a batch of windows."""
    mc = teacher.cfg
    gt, actions = checked_window(teacher, latents, actions)
    b, t = gt[0].shape[:2]
    m, s_n, dev = b * (t - 1), mc.num_scales, gt[0].device
    with torch.no_grad():
        states = teacher.planner(gt, actions)
        st = [h[:, : t - 1].reshape(m, -1) for h in states]
        hist = [history_windows(z, mc.renderer_history)[:, : t - 1].flatten(0, 1) for z in gt]
        act = None if actions is None else swap_actions(actions.reshape(m, -1), cfg.swap, generator)
        noise = [
            torch.randn((m, mc.latent_channels, side, side), generator=generator).to(dev)
            for side in mc.scales
        ]
        steps = [int(n) for n in cfg.teacher_steps] or None
        target = teacher.sample_next(st, hist, act, noise=noise, steps=steps)  # its own solver
        target = [y.float() for y in target.latents]
    # the student: all scales in one renderer call per Euler step, each conditioned on the
    # teacher's coarser scales
    ctx = [student.render_context(target[:s], hist[s], s, hist[-1][:, -1]) for s in range(s_n)]
    h_flat = torch.stack(st, dim=1)  # (M, S, D)
    x = [initial_noise(mc, s, m, dev, noise) for s in range(s_n)]
    dt = 1.0 / cfg.steps
    for k in range(cfg.steps):
        tau = torch.full((m, s_n), k * dt, device=dev)
        out = student.renderer(x, tau, ctx, h_flat, act, list(range(s_n)))
        x = [xs + dt * v.float() for xs, v in zip(x, out.velocity)]
    pred = [student.from_flow(xs, hs) for xs, hs in zip(x, hist)]
    err = [(p - y).pow(2).flatten(1).mean(1) for p, y in zip(pred, target)]  # (M,) per scale
    total = sum(e.mean() for e in err) / s_n
    terms = {f"distill_s{s}": err[s].mean().detach() for s in range(s_n)}
    terms["total"] = total.detach()
    return total, terms
