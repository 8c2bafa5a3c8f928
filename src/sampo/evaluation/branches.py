"""The report's figures: the counterfactual branches of Fig. 5 (one real history, its factual
chunk and two mismatched ones, under shared noise), and the files drawn by
:mod:`sampo.evaluation.figures` from what the stages left (drift curves, per-scale action energy,
the rollout grid of the first seed)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from sampo.evaluation import figures
from sampo.evaluation.context import Branches, EvalContext, stage_seed


def counterfactual_branches(ctx: EvalContext, seed: int, steps: int = 8) -> None:
    """Fig. 5: one real history, its factual chunk and two mismatched ones, shared noise; kept in
    ``ctx.artifacts.branches``."""
    p, data, model = ctx.protocol, ctx.data, ctx.model
    if not model.cfg.action_conditioned:
        ctx.note("counterfactual_figure", "the model is action-free")
        return
    steps = min(steps, p.horizon)
    cands = data.windows(p.context, steps, 64)
    if not cands:
        return
    strength = [float(data.actions(e)[t : t + steps].norm()) for e, t in cands]
    pt = cands[int(np.argmax(strength))]
    # visibly different chunks where the data has them (per-step RMS difference > 0.5)
    negs = data.mismatched_chunks([pt], steps, max(p.cf_delta_a, 0.5 * steps**0.5), count=2)[0]
    if negs is None:
        negs = data.mismatched_chunks([pt], steps, p.cf_delta_a, count=2)[0]
    if negs is None:
        ctx.note("counterfactual_figure", "no two mismatched action chunks found")
        return
    a = data.anchors([pt], p.context, steps)
    chunks = torch.stack([a.actions[0], *negs])  # (3, L, A)
    r = model.rollout(
        a.context,
        chunks,
        context_actions=a.context_actions if p.context > 1 else None,
        tokenizer=ctx.tokenizer,
        seed=stage_seed(seed, 6),
        shared_noise=True,
        decode=True,
        dtype=ctx.options.dtype,
    )
    truth = data.frame_clips([pt], p.context, steps)[0]  # (T, 3, H, W)
    pred = r.frames.float().cpu().clamp(0, 1)
    branches = torch.cat([truth[: p.context].expand(3, -1, -1, -1, -1), pred], dim=1)
    labels = ["factual"] + [f"mismatched {i + 1}" for i in range(2)]
    labels = [
        f"{name}\nmean ā ({', '.join(f'{v:+.2f}' for v in c.mean(0).tolist())})"
        for name, c in zip(labels, chunks)
    ]
    ctx.artifacts.branches = Branches(truth.numpy(), branches.numpy(), labels, pt)


def write_figures(ctx: EvalContext, per_seed: list[dict[str, Any]], out: Path) -> list[str]:
    """Draw every figure the results allow into ``out``; returns the file names."""
    files = []
    curves = [m["drift_curve"] for m in per_seed if m.get("drift_curve")]
    if curves:
        files.append(figures.plot_drift(curves, out / "drift.png"))
    energies = [m["action_energy_per_scale"] for m in per_seed if m.get("action_energy_per_scale")]
    if energies:
        e = np.asarray(energies)
        std = e.std(0, ddof=1).tolist() if len(e) > 1 else None
        files.append(
            figures.plot_action_energy(
                e.mean(0).tolist(), list(ctx.model.cfg.scales), out / "action_energy.png", std
            )
        )
    art = ctx.artifacts
    if art.grid is not None:
        fps = float(ctx.data.store.meta.fps)
        files += figures.rollout_grid(*art.grid, out, fps=fps)
    if art.branches is not None:
        b = art.branches
        files.append(
            figures.counterfactual_figure(
                b.truth, b.branches, b.labels, ctx.protocol.context, out / "counterfactual.png"
            )
        )
    return [Path(f).name for f in files]
