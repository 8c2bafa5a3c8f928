"""PushT object gains (ours; the paper has no such metric): how far the predicted agent and the
predicted T block move against how far they really move, one step ahead and over a
``gain_chunk``-step chunk (8 by default), so that object dynamics are measured and not only the
latent motion of the action gain.

At ``gain_clips`` held-out windows the model rolls out ``gain_chunk`` steps under the true
actions from the real context (Algorithm 2, self-conditioned after the first step). The colour
finder of :mod:`sampo.data.pusht_detect` reads the agent's and the block's centres (world units)
on the real frames ``x_t, x_{t+1}, x_{t+K}`` and on the decoded predictions ``x^_{t+1},
x^_{t+K}``; the prediction's start is the tokenizer's reconstruction of ``x_t``, so an offset of
the finder on decoded frames cancels. Per object and horizon k the gain is
:func:`~sampo.metrics.gain.displacement_gain` over the windows whose object really moved more
than ``gain_min_displacement`` world units (the frame is 512 units wide). A window whose
predicted object is not found (faded away, or off the frame) is left out of the gain and counted
in ``*_lost_k``, the share of such windows among those with real motion.

The same windows are rolled out a second time with every action of the chunk replaced by a_∅
(the history's actions and the sampling noise unchanged), and the gains of that rollout
against the same real motion are ``*_noop_gain_k`` (their window counts ``*_noop_gain_k_windows``
in the counts): the part of the motion that the model makes without the action, such as a habit
of the data (the block going toward the goal, where the data's pusher takes it). They are not 0
for the real system: gym-pusht's agent follows its PD target with a lag, so under a_∅ it moves
on for about a step and pushes the block while it does; the block does not slide on (the space's
damping 0 takes a free body's velocity away at every step). On the quickstart's test episodes
the real system scores 0.20 / 0.03 (agent, 1 / 8 steps) and 0.42 / 0.06 (block)
(``benchmarks/noop_gain_floor.py``); a model that moves things because the action does scores
about that. Data without an a_∅ get nulls, with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from sampo.core.media import to_uint8
from sampo.data.meta import DatasetMeta
from sampo.data.pusht_detect import detect
from sampo.evaluation.context import EvalContext, stage_seed
from sampo.evaluation.probes import predict_chunk
from sampo.metrics.gain import displacement_gain


@dataclass
class PushTGains:
    agent_gain_1: float | None = None
    agent_gain_8: float | None = None  # over gain_chunk steps (the key keeps the default's name)
    block_gain_1: float | None = None
    block_gain_8: float | None = None
    agent_lost_1: float | None = None  # share of moving windows whose predicted agent is lost
    agent_lost_8: float | None = None
    block_lost_1: float | None = None
    block_lost_8: float | None = None
    agent_noop_gain_1: float | None = None  # the same windows rolled out under a_∅ (module doc)
    agent_noop_gain_8: float | None = None
    block_noop_gain_1: float | None = None
    block_noop_gain_8: float | None = None


KEYS = tuple(f.name for f in fields(PushTGains))
NOOP_KEYS = tuple(k for k in KEYS if "_noop_" in k)


def is_pusht(meta: DatasetMeta) -> bool:
    """Data rendered by gym-pusht (``sampo collect-pusht`` writes ``source: gym-pusht X``)."""
    return meta.source.lower().replace("_", "-").startswith("gym-pusht")


def frame_gains(
    true: np.ndarray, pred: np.ndarray, min_displacement: float, counts: dict[str, int]
) -> PushTGains:
    """The gains from frames: ``true (N, 3, H, W, 3)`` uint8 = real ``x_t, x_{t+1}, x_{t+K}``,
    ``pred`` the same layout with the prediction's start (the reconstruction of ``x_t``) and
    ``x^_{t+1}, x^_{t+K}``. ``counts`` receives the number of windows each gain averages."""
    if true.shape != pred.shape or true.ndim != 5 or true.shape[1] != 3:
        raise ValueError(f"frames must be (N, 3, H, W, 3) alike, got {true.shape} and {pred.shape}")
    dt, dp = detect(true), detect(pred)
    out = PushTGains()
    for obj in ("agent", "block"):
        t = torch.from_numpy(np.asarray(getattr(dt, obj), dtype=np.float64))  # (N, 3, 2)
        p = torch.from_numpy(np.asarray(getattr(dp, obj), dtype=np.float64))
        for i, k in ((1, "1"), (2, "8")):
            g = displacement_gain(t[:, 0], p[:, i], t[:, i], min_displacement, p[:, 0])
            moving = torch.isfinite(t[:, [0, i]]).all(-1).all(-1)
            moving &= (t[:, i] - t[:, 0]).nan_to_num(0.0).norm(dim=-1) > min_displacement
            n = int(moving.sum())
            counts[f"{obj}_moving_{k}"], counts[f"{obj}_gain_{k}_windows"] = n, g.pairs
            setattr(out, f"{obj}_gain_{k}", g.mean)
            setattr(out, f"{obj}_lost_{k}", None if n == 0 else (n - g.pairs) / n)
    return out


def pusht_gains(ctx: EvalContext, seed: int) -> PushTGains:
    """The agent's and the block's displacement gains on PushT data (null elsewhere)."""
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    meta = data.store.meta
    why = None
    if not is_pusht(meta):
        why = f"not PushT data (source {meta.source!r}): no agent or block to find"
    elif not model.cfg.action_conditioned:
        why = "the model is action-free"
    k = p.gain_chunk
    points = [] if why else data.windows(p.context, k, p.gain_clips or p.cf_clips)
    if not why and not points:
        why = f"no window of {p.context}+{k} frames in split {p.split!r}"
    if why:
        for key in KEYS:
            ctx.note(key, why)
        return PushTGains()
    noop = data.has_noop
    if not noop:
        for key in NOOP_KEYS:
            ctx.note(key, "the dataset has no no-op action a_∅ (noop_action is null)")
    true, pred, pred_noop = [], [], []
    for j, b in ctx.batches(data.anchors(points, p.context, k)):
        start = b.context[-1][:, -1]  # the real z_t
        runs = [(b.actions, pred)]
        if noop:
            runs.append((torch.zeros_like(b.actions), pred_noop))
        for actions, frames in runs:
            z = predict_chunk(
                model, b.context, b.context_actions, actions, stage_seed(seed, 7, j), dtype=o.dtype
            )[-1]  # finest scale z^S = f^0: (B, K, C, h, w); a zero action is a_∅
            f0 = torch.stack([start, z[:, 0], z[:, k - 1]], 1)  # (B, 3, C, h, w)
            with torch.no_grad():
                frames.append(to_uint8(ctx.tokenizer.decode(f0)))
    for ep, t in points:
        frames = data.frames(ep)
        true.append(np.stack([frames[t], frames[t + 1], frames[t + k]]))
    ctx.counts["gain_windows"] = len(points)
    true = np.stack(true)
    out = frame_gains(true, np.concatenate(pred), p.gain_min_displacement, ctx.counts)
    if noop:
        counts: dict[str, int] = {}
        under = frame_gains(true, np.concatenate(pred_noop), p.gain_min_displacement, counts)
        for key in NOOP_KEYS:
            setattr(out, key, getattr(under, key.replace("_noop", "")))
            ctx.counts[f"{key}_windows"] = counts[f"{key.replace('_noop', '')}_windows"]
    for obj in ("agent", "block"):
        for k in ("1", "8"):
            n = ctx.counts[f"{obj}_moving_{k}"]
            steps = "1 step" if k == "1" else f"{p.gain_chunk} steps"
            gains = [f"{obj}_gain_{k}"] + ([f"{obj}_noop_gain_{k}"] if noop else [])
            if n == 0:
                why = (
                    f"no window where the true {obj} moved > {p.gain_min_displacement} world "
                    f"units in {steps}"
                )
                for key in (*gains, f"{obj}_lost_{k}"):
                    ctx.note(key, why)
                continue
            for key in gains:
                if getattr(out, key) is None:
                    ctx.note(key, f"the predicted {obj} was not found in any of the {n} windows "
                             "where it moved")  # fmt: skip
    return out
