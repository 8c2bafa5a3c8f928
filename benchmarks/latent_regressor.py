"""How predictable is the one-step latent change at all? A plain supervised regressor as the
reference point for the world model's one-step direction (ours; a diagnostic of issue 11).

A small convolutional network on the 8x8 base latent (a 3x3 input layer that also reads the
action and the cell coordinates as planes, 4 residual 3x3 layers of width 128 FiLM-modulated by
the action, a 3x3 output layer) is
trained with mean-squared error to map (z_{t-1}, z_t, a_t) to d = z_{t+1} - z_t on the train
split of a latent cache, for a fixed wall-clock budget; no flow, no sampling, no coarse-to-fine
chain. Its prediction of the base latent is pooled into the same pyramid (eq. 3) and scored per
scale on the held-out split with ``moving_cells.py``'s per-step statistics (cos(d^, d), gain,
the error on the moving cells), so its rows compare with that benchmark's rows of a world model.

What it tells: a world model whose one-step cos is far below this regressor's has room to learn
from the same data; where the regressor itself stays low on held-out episodes while it fits the
train episodes, the latent change is hard to predict from the data there is (more episodes,
or a latent space whose change is simpler), not only from the world model's training.

    python benchmarks/latent_regressor.py --data runs/full/data --latents runs/full/latents \
        --minutes 5 --threads 2 --out benchmarks/results/latent_regressor_full.json
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).parent))
from moving_cells import KEYS, step_stats  # noqa: E402
from speed_common import write_result  # noqa: E402

from sampo.data.store import EpisodeStore  # noqa: E402
from sampo.evaluation.eval_data import EvalData  # noqa: E402
from sampo.tokenizer.cache import LatentCache  # noqa: E402
from sampo.tokenizer.pyramid import build_pyramid  # noqa: E402


class Regressor(nn.Module):
    """``(z_{t-1}, z_t) (B, 2C, s, s), a_t (B, A) -> d^ (B, C, s, s)``."""

    def __init__(self, channels: int, action_dim: int, side: int, width: int = 128, depth: int = 4):
        super().__init__()
        grid = torch.stack(torch.meshgrid(*[torch.linspace(-1, 1, side)] * 2, indexing="ij"))
        self.register_buffer("grid", grid)
        self.inp = nn.Conv2d(2 * channels + action_dim + 2, width, 3, padding=1)
        self.body = nn.ModuleList(nn.Conv2d(width, width, 3, padding=1) for _ in range(depth))
        self.film = nn.Linear(action_dim, 2 * width * depth)
        self.out = nn.Conv2d(width, channels, 3, padding=1)

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        b, side = z.shape[0], z.shape[-1]
        planes = a[:, :, None, None].expand(-1, -1, side, side)
        h = F.gelu(self.inp(torch.cat([z, planes, self.grid.expand(b, -1, -1, -1)], 1)))
        film = self.film(a).view(b, len(self.body), 2, -1, 1, 1)
        for i, layer in enumerate(self.body):
            h = h + F.gelu(layer(h) * (1 + film[:, i, 0]) + film[:, i, 1])
        return self.out(h)


def transitions(store, cache, split: str, scales: list[int]):
    """Every step t of the split with a true next frame: inputs (z_{t-1}, z_t), a_t, and the
    base latents z_t, z_{t+1}."""
    ed = EvalData(store, split, scales, latent_cache=cache)
    zs, acts, cur, nxt = [], [], [], []
    for ep in ed.episodes:
        z = ed.latents(ep)[-1].float()  # the base latent, (T, C, s, s)
        a = ed.actions(ep)
        ts = range(1, z.shape[0] - 1)
        zs += [torch.cat([z[t - 1], z[t]]) for t in ts]
        acts += [a[t] for t in ts]
        cur += [z[t] for t in ts]
        nxt += [z[t + 1] for t in ts]
    return torch.stack(zs), torch.stack(acts), torch.stack(cur), torch.stack(nxt)


@torch.no_grad()
def score(net, data, scales: list[int], batch: int = 512) -> list[dict]:
    """Per scale: ``moving_cells.py``'s statistics of the pooled prediction."""
    zin, acts, cur, nxt = data
    pred = torch.cat(
        [net(zin[i : i + batch], acts[i : i + batch]) for i in range(0, len(zin), batch)]
    )
    now, true, guess = (build_pyramid(x.double(), scales) for x in (cur, nxt, cur + pred))
    out = []
    for s, side in enumerate(scales):
        rows = [
            step_stats(true[s][b] - now[s][b], guess[s][b] - now[s][b]) for b in range(len(zin))
        ]
        rows = [r for r in rows if r is not None]
        rec = {"scale": side, "steps": len(rows)}
        rec.update({k: round(float(np.mean([r[k] for r in rows])), 4) for k in KEYS})
        err, tru = (np.array([r[k] for r in rows]) for k in ("err", "true"))
        rec["error_moving"] = round(float(err.sum() / tru.sum()), 4)
        out.append(rec)
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="episode store")
    ap.add_argument("--latents", required=True, help="its latent cache")
    ap.add_argument("--scales", default="1,2,4,8", help="pyramid sides, coarsest first")
    ap.add_argument("--minutes", type=float, default=5.0, help="training wall-clock budget")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON to write (default: print only)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    scales = [int(s) for s in args.scales.split(",")]
    store, cache = EpisodeStore.open(args.data), LatentCache.open(args.latents)
    train, test = (transitions(store, cache, split, scales) for split in ("train", "test"))
    zin, acts, cur, nxt = train
    net = Regressor(cur.shape[1], acts.shape[1], cur.shape[-1])
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr)
    start, steps = time.perf_counter(), 0
    while time.perf_counter() - start < 60 * args.minutes:
        idx = torch.randint(0, len(zin), (args.batch,))
        loss = F.mse_loss(net(zin[idx], acts[idx]), nxt[idx] - cur[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps += 1
    seconds = time.perf_counter() - start
    net.eval()
    probe = slice(0, min(len(zin), len(test[0])))  # as many train steps as held-out ones
    result = {
        "benchmark": "latent_regressor",
        "command": shlex.join(
            ["python", "benchmarks/latent_regressor.py", *(argv or sys.argv[1:])]
        ),
        "data": str(Path(args.data).resolve()),
        "train_transitions": len(zin),
        "test_transitions": len(test[0]),
        "steps": steps,
        "seconds": round(seconds, 1),
        "threads": args.threads,
        "test": score(net, test, scales),
        "train": score(net, tuple(x[probe] for x in train), scales),
    }
    for split in ("test", "train"):
        for rec in result[split]:
            print(split, " ".join(f"{k} {v}" for k, v in rec.items()), flush=True)
    write_result(result, args.out)
    return result


if __name__ == "__main__":
    main()
