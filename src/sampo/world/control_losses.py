"""The objectives of the Action-Controlled Velocity Field (paper section III-D): the
counterfactual action objective ``L_cf`` (eq. 16-17) and the no-op calibration ``L_noop``
(eq. 18), with the per-transition control energy ``sum_s ||Delta v_ctrl^s||^2`` that L_noop
penalises (the evaluation's per-scale ``E_s`` is measured separately, along the ODE path).
:func:`sampo.world.losses.world_model_loss` adds them to equation (24).

``L_noop`` runs on the set N of near-null steps: the data's near-null (but non-zero) commands,
plus synthetic near-null commands around a_null at a random subset of transitions
(``noop_perturb``), since the residual of an exactly zero command vanishes by construction.
``L_cf`` is a hinge between the factual and a counterfactual action under the same ``x_tau``,
tau, context and planner state, on ``cf_scales``, masked by the action distance and the pooled
latent motion.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from sampo.world.loss_ops import per_sample_mse, uniform


def control_energy(out, rows: torch.Tensor | None = None) -> torch.Tensor:
    """Per-transition ``sum_s ||Delta v_ctrl^s||^2`` (head residuals plus the blocks' residual
    energy, means over elements) of one renderer call: ``(M,)``, or ``(len(rows),)``."""
    res = out.control_residual
    e = sum(c.float().pow(2).flatten(1).mean(1) for c in res)
    if out.block_control_energy is not None:
        e = e + out.block_control_energy.float().sum(1)
    return e if rows is None else e[rows]


def noop_perturbation_rows(m: int, frac: float, generator, device) -> torch.Tensor:
    """The transitions that get a synthetic near-null command: ``ceil(frac * m)`` distinct rows."""
    n = min(m, math.ceil(frac * m)) if frac > 0 else 0
    return torch.randperm(m, generator=generator)[:n].to(device)


def noop_loss(model, out, noop_mask, x_tau, tau, ctx, h_flat, m, generator):
    """Equation (18) over N = the data's near-null steps (their own commands) and, with
    ``noop_perturb > 0``, synthetic near-null commands u ~ U(-noop_perturb, noop_perturb)^A at a
    random subset of transitions (one extra renderer pass at the same x_tau, tau, context and
    planner state). None when N is empty."""
    cfg, dev = model.cfg, h_flat.device
    energies = []
    if noop_mask is not None:
        nm = noop_mask.reshape(m).to(dev).bool()
        if nm.any():
            energies.append(control_energy(out, nm))
    rows = noop_perturbation_rows(m, cfg.noop_perturb_frac if cfg.noop_perturb > 0 else 0.0,
                                  generator, dev)  # fmt: skip
    if len(rows) > 0:
        u = (2 * uniform((len(rows), cfg.action_dim), generator, dev) - 1) * cfg.noop_perturb
        s_ids = list(range(cfg.num_scales))
        syn = model.renderer(
            [x[rows] for x in x_tau], tau[rows], [c[rows] for c in ctx], h_flat[rows], u, s_ids
        )
        energies.append(control_energy(syn))
    if not energies:
        return None
    return torch.cat(energies).mean()


def counterfactual_valid(
    actions: torch.Tensor, neg: torch.Tensor, pooled: torch.Tensor, delta_a: float, delta_z: float
) -> torch.Tensor:
    """The validity mask of eq. (16), ``(B * (T-1),)``: the counterfactual action differs from the
    factual one (``||a - a~||_2 > delta_a``) and the scale really moves
    (``||Pool(z_{t+1}) - Pool(z_t)||_2 > delta_z``). ``pooled (B, T, D)``."""
    da = (actions - neg).norm(dim=-1).reshape(-1) > delta_a
    dz = (pooled[:, 1:] - pooled[:, :-1]).norm(dim=-1).reshape(-1) > delta_z
    return da & dz


def counterfactual_hinge(
    err_factual: torch.Tensor, err_counterfactual: torch.Tensor, margin: float
) -> torch.Tensor:
    """Eq. (17) per transition: ``[rho + e(a) - e(a~)]_+``: zero once the mismatched action
    explains the target worse than the factual one by at least the margin rho."""
    return F.relu(margin + err_factual - err_counterfactual)


def counterfactual_loss(model, err, x_tau, v_star, tau, ctx, h_flat, actions, neg, gt):
    """Equations (16)-(17), averaged over the valid (transition, scale) pairs; also returns the
    fraction of valid pairs."""
    cfg = model.cfg
    b, n, _ = actions.shape
    scales = cfg.cf_scale_list()
    neg_flat = neg.reshape(b * n, -1)
    v_neg = model.renderer(
        [x_tau[s] for s in scales], tau[:, scales], [ctx[s] for s in scales],
        h_flat[:, scales], neg_flat, scales,
    ).velocity  # fmt: skip
    hinge_sum, valid_sum = 0.0, 0.0
    for i, s in enumerate(scales):
        pooled = model.pool(gt[s], s)  # (B, T, D)
        valid = counterfactual_valid(actions, neg, pooled, cfg.cf_delta_a, cfg.cf_delta_z).float()
        hinge = counterfactual_hinge(err[s], per_sample_mse(v_neg[i], v_star[s]), cfg.cf_margin)
        hinge_sum = hinge_sum + (hinge * valid).sum()
        valid_sum = valid_sum + valid.sum()
    cf = hinge_sum / max(float(valid_sum), 1.0)
    frac = torch.as_tensor(float(valid_sum) / (len(scales) * b * n))
    return cf, frac
