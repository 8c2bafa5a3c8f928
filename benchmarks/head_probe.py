"""The reward head alone, on the encoded true frames of held-out episodes (ours; issue 12).

``sampo train``'s periodic check ``val_reward_mse`` scores the reward head on the model's own
one-step predictions, which mixes the head's error with the prediction's. This probe feeds the
head the tokenizer's latent of each real next frame z_{t+1} (the input it is trained on) and
reports its mean-squared error against the stored reward, the correlation, the spread of its
predictions against the rewards' (a collapsed head predicts one value), and the fraction of
its encoder's output units that are dead (the same value, to 1e-3, on every frame).

A model is a saved world model (``sampo train``'s ``OUT/model``) or one of a run's intermediate
checkpoints (``OUT/checkpoints/step_N``, read with its EMA weights and the run's config.yaml).

    python benchmarks/head_probe.py runs/hlr/s1/checkpoints/step_0001500 \
        runs/hlr/s0.1/checkpoints/step_0001500 --data runs/full/data --latents runs/full/latents
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from sampo.data.store import EpisodeStore
from sampo.engine import checkpoint as ckpt
from sampo.evaluation.eval_data import EvalData
from sampo.tokenizer.cache import LatentCache
from sampo.world import WorldModel
from sampo.world.train import load_world_config

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import write_result  # noqa: E402


def load_model(path: str) -> WorldModel:
    """A saved model, or a run's checkpoint ``RUN/checkpoints/step_N`` (EMA weights if saved)."""
    path = Path(path)
    if not (path / "manifest.json").exists():
        return WorldModel.from_pretrained(path)
    model = WorldModel(load_world_config(str(path.parent.parent / "config.yaml")).model)
    return ckpt.load_weights(model, path, ema=True)


def held_out_rewards(store, cache, split: str, scales, episodes: int):
    """The base latents of every next frame z_{t+1} and the stored reward r_t of t -> t+1."""
    ed = EvalData(store, split, scales, latent_cache=cache)
    zs, rs = [], []
    for ep in ed.episodes[:episodes]:
        z = ed.latents(ep)[-1].float()
        r = np.array(store.episode(ep).rewards, dtype=np.float32)  # a writable copy
        n = min(len(r), z.shape[0] - 1)
        zs.append(z[1 : n + 1])
        rs.append(torch.from_numpy(r[:n]))
    return torch.cat(zs), torch.cat(rs)


@torch.no_grad()
def probe(model: WorldModel, z: torch.Tensor, r: torch.Tensor) -> dict:
    head = model.heads.reward
    if head is None:
        raise ValueError("the model has no reward head (model.reward_head=false)")
    feats = head.enc(z)
    pred = head.out(feats).squeeze(-1)
    spread = float(pred.std())
    return {
        "mse": round(float((pred - r).pow(2).mean()), 6),
        "reward_variance": round(float(r.var(unbiased=False)), 6),
        "corr": round(float(np.corrcoef(pred, r)[0, 1]), 4) if spread > 0 else None,
        "pred_std": round(spread, 5),
        "reward_std": round(float(r.std()), 5),
        "dead_units": int((feats.std(0) < 1e-3).sum()),
        "units": int(feats.shape[-1]),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", help="saved world models or run checkpoints")
    ap.add_argument("--data", required=True, help="their episode store")
    ap.add_argument("--latents", required=True, help="the store's latent cache (their tokenizer)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--out", default=None, help="JSON to write (default: print only)")
    args = ap.parse_args(argv)
    store, cache = EpisodeStore.open(args.data), LatentCache.open(args.latents)
    rows = {}
    for path in args.models:
        model = load_model(path).eval()
        z, r = held_out_rewards(store, cache, args.split, model.cfg.scales, args.episodes)
        rows[path] = {"frames": len(r), **probe(model, z, r)}
        print(path, " ".join(f"{k} {v}" for k, v in rows[path].items()), flush=True)
    result = {
        "benchmark": "head_probe",
        "command": shlex.join(["python", "benchmarks/head_probe.py", *(argv or sys.argv[1:])]),
        "split": args.split,
        "models": rows,
    }
    write_result(result, args.out)
    return result


if __name__ == "__main__":
    main()
