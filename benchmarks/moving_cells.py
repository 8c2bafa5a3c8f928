"""What limits AA_cos and the action gain: the one-step latent prediction split into the cells
that really change and those that do not (ours; a diagnostic of issue 11).

For every step t of the held-out episodes (2 real context frames, the true action a_t), the
model predicts z^_{t+1} (the reference sampler in float32, the model's ODE steps and
temperature); per scale s the predicted change d^ = z^_{t+1} - z_t is compared with
the true change d = z_{t+1} - z_t on the unpooled latent cells. A cell is *moving* where its
true change ||d_cell|| exceeds a quarter of the largest cell change of that step. Reported per
scale, averaged over the steps with any change:

- ``cos`` / ``gain``: cos(d^, d) and <d^, d> / ||d||^2 over all cells (AA_cos and the action
  gain of ``sampo eval`` use the same quantities after the planner pooling);
- ``cos_moving`` / ``gain_moving``: the same on the moving cells only;
- ``error_moving``: sum over steps of ||d^ - d||^2 on the moving cells over the sum of ||d||^2
  there (1 = no better than predicting no change there), and ``error_moving_median``, the
  median of the per-step ratio;
- ``spurious_static``: sum of ||d^||^2 on the static cells over the sum of ||d||^2 on the moving
  ones (change predicted where nothing changes).

(The two error figures are ratios of sums, not means of per-step ratios, which steps with a
tiny true change, such as jittered holds, would dominate.)

``--true-coarse``: every scale is generated from the encoded *true* coarser scales
z_{t+1}^{<s} instead of the model's own, so the finer scales' figures show what they get right
when the coarse ones are exact (how far coarse-scale errors propagate down the pyramid).

For a predictor whose motion is calibrated in the mean-squared sense the expected gain is about
cos^2: a prediction that points only partly the right way is shrunk, so a low gain follows from
a low cos and cannot be fixed by amplifying the motion alone (``model.action_guidance``).

    python benchmarks/moving_cells.py runs/qs3-mw2/model --data runs/qs3/data \
        --latents runs/qs3/latents [model.action_guidance=2] --out benchmarks/results/X.json
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sampo.data.store import EpisodeStore
from sampo.evaluation.eval_data import EvalData
from sampo.tokenizer.cache import LatentCache
from sampo.world import WorldModel
from sampo.world.persist import apply_inference_overrides
from sampo.world.world_model import initial_noise

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import write_result  # noqa: E402

KEYS = ("cos", "gain", "cos_moving", "gain_moving")


@torch.no_grad()
def predict_next(model, clip, before, action, true_coarse: bool, seed: int = 0):
    """z^_{t+1}^s per scale, coarse to fine (Algorithm 2, the reference sampler in float32) from
    the real frames t-1, t of ``clip [(B, 3, C, s, s)]`` and ``action (B, A)``; each scale is
    conditioned on the model's own coarser scales or, with ``true_coarse``, on the true ones
    (frame t+1 of ``clip``). ``[(B, C, s, s)]``."""
    hist = [z[:, :2] for z in clip]
    states = [h[:, -1] for h in model.predict_states(hist, before)]
    history = [model.history_frames([z[:, 0], z[:, 1]]) for z in hist]
    g = torch.Generator().manual_seed(seed)
    out = []
    for s in range(len(clip)):
        x0 = initial_noise(model.cfg, s, action.shape[0], action.device, generator=g)
        coarse = [z[:, 2] for z in clip[:s]] if true_coarse else out
        fine = clip[-1][:, 1]  # z_t^S (coarse_fine_context)
        out.append(model.sample_scale(x0, s, coarse, history[s], states[s], action, fine=fine).x1)
    return out


def step_stats(d: torch.Tensor, dh: torch.Tensor) -> dict[str, float] | None:
    """The figures of one step from the true and predicted change ``(C, h, w)``; None when
    nothing changes."""
    if float(d.norm()) < 1e-3:
        return None
    cell = d.norm(dim=0)
    mov = cell > 0.25 * cell.max()
    dm, hm = d[:, mov], dh[:, mov]
    true_moving = float(dm.pow(2).sum())
    return {
        "cos": float(F.cosine_similarity(d.flatten(), dh.flatten(), 0)),
        "gain": float((d * dh).sum() / d.pow(2).sum()),
        "cos_moving": float(F.cosine_similarity(dm.flatten(), hm.flatten(), 0)),
        "gain_moving": float((dm * hm).sum()) / true_moving,
        "err": float((hm - dm).pow(2).sum()),
        "true": true_moving,
        "spur": float(dh[:, ~mov].pow(2).sum()),
        "moving_cells": int(mov.sum()),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", help="saved world model")
    ap.add_argument("--data", required=True, help="its episode store")
    ap.add_argument("--latents", required=True, help="the latent cache of the store")
    ap.add_argument("--split", default="test")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--true-coarse", action="store_true", help="condition every scale on the "
                    "true coarser scales (module doc)")  # fmt: skip
    ap.add_argument("--out", default=None, help="JSON to write (default: print only)")
    ap.add_argument("inference", nargs="*", metavar="model.KEY=VALUE")
    args = ap.parse_intermixed_args(argv)
    torch.set_num_threads(args.threads)
    model = WorldModel.from_pretrained(args.model).eval()
    apply_inference_overrides(model, args.inference)
    store = EpisodeStore.open(args.data)
    ed = EvalData(store, args.split, model.cfg.scales, latent_cache=LatentCache.open(args.latents))
    rows: list[list[dict]] = [[] for _ in model.cfg.scales]
    for ep in ed.episodes:
        z = ed.latents(ep)
        acts = ed.actions(ep)
        ts_all = list(range(1, z[0].shape[0] - 1))
        for i in range(0, len(ts_all), args.batch):
            ts = ts_all[i : i + args.batch]
            clip = [torch.stack([zz[t - 1 : t + 2] for t in ts]) for zz in z]
            before = torch.stack([acts[t - 1 : t] for t in ts])
            pred = predict_next(model, clip, before, acts[ts], args.true_coarse)
            for s in range(len(z)):
                cur = clip[s][:, 1].double()
                true = torch.stack([z[s][t + 1] for t in ts]).double() - cur
                guess = pred[s].double() - cur
                for b in range(len(ts)):
                    r = step_stats(true[b], guess[b])
                    if r is not None:
                        rows[s].append(r)
    per_scale = []
    for s, rs in enumerate(rows):
        side = model.cfg.scales[s]
        rec = {"scale": side, "steps": len(rs), "cells": side * side}
        rec.update({k: round(float(np.mean([r[k] for r in rs])), 4) for k in KEYS})
        err, true, spur = (np.array([r[k] for r in rs]) for k in ("err", "true", "spur"))
        rec["error_moving"] = round(float(err.sum() / true.sum()), 4)
        rec["error_moving_median"] = round(float(np.median(err / true)), 4)
        rec["spurious_static"] = round(float(spur.sum() / true.sum()), 4)
        rec["moving_cells"] = round(float(np.mean([r["moving_cells"] for r in rs])), 2)
        per_scale.append(rec)
        print(" ".join(f"{k} {v}" for k, v in rec.items()), flush=True)
    given = argv if argv is not None else sys.argv[1:]
    result = {
        "benchmark": "moving_cells",
        "command": shlex.join(["python", "benchmarks/moving_cells.py", *given]),
        "model": str(Path(args.model).resolve()),
        "inference": list(args.inference),
        "true_coarse": args.true_coarse,
        "split": args.split,
        "per_scale": per_scale,
    }
    write_result(result, args.out)
    return result


if __name__ == "__main__":
    main()
