"""Benchmark (ours): what a PushT store teaches about the agent's motion.

From the stored agent positions (``state``) and commands of an episode store: how much of the
next displacement ``p_{t+1} - p_t`` a least-squares linear fit explains (R^2) from the previous
displacement alone (momentum), from the command ``a_t`` alone, and from both; the correlation
of the command with the previous displacement per axis; and the share of transitions that start
from rest (previous displacement under 1 world unit) under a command above 10 / 30 / 60 units,
the situation of every episode of ``sampo simulate``, ``sampo plan`` and ``sampo play``.

    python benchmarks/pusht_motion_stats.py DATA [--split train] [--out FILE]
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np

from sampo.core.io import atomic_write_json
from sampo.data.store import EpisodeStore


def transitions(store: EpisodeStore, split: str | None):
    prev, act, nxt = [], [], []
    for i in store.episode_ids(split):
        ep = store.episode(i)
        if ep.state is None or ep.actions is None:
            raise ValueError(f"{store.root}: episode {i} has no state or actions")
        p, a = np.asarray(ep.state, np.float64)[:, :2], np.asarray(ep.actions, np.float64)
        prev.append(p[1:-1] - p[:-2])
        act.append(a[1:])
        nxt.append(p[2:] - p[1:-1])
    return np.concatenate(prev), np.concatenate(act), np.concatenate(nxt)


def r2(x: np.ndarray, y: np.ndarray) -> float:
    design = np.c_[x, np.ones(len(x))]
    w, *_ = np.linalg.lstsq(design, y, rcond=None)
    res = y - design @ w
    return float(1 - (res**2).sum() / ((y - y.mean(0)) ** 2).sum())


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--split", default="train", help="a split of the store, or 'all'")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    store = EpisodeStore.open(args.data)
    v, a, y = transitions(store, None if args.split == "all" else args.split)
    still = np.linalg.norm(v, axis=1) < 1.0
    mag = np.linalg.norm(a, axis=1)
    out = {
        "benchmark": "pusht_motion_stats",
        "command": "python " + " ".join(shlex.quote(x) for x in sys.argv),
        "data": str(args.data),
        "split": args.split,
        "transitions": len(y),
        "r2_momentum": round(r2(v, y), 3),
        "r2_command": round(r2(a, y), 3),
        "r2_both": round(r2(np.c_[v, a], y), 3),
        "corr_command_previous_motion": [
            round(float(np.corrcoef(v[:, k], a[:, k])[0, 1]), 3) for k in range(2)
        ],
        "standing_share": round(float(still.mean()), 4),
        "standing_start_share": {
            str(t): round(float((still & (mag > t)).mean()), 4) for t in (10, 30, 60)
        },
    }
    if args.out:
        atomic_write_json(args.out, out)
    print(out)
    return out


if __name__ == "__main__":
    main()
