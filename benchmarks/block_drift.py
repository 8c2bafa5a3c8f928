"""Benchmark (ours): does the imagined T block move where nothing pushes it?

A learned simulator must not only move what the action moves (issue 11's gains) but leave alone
what it does not touch. This runs the episodes of ``sampo simulate`` (the same initial states,
context frames and camera-only policies, :mod:`sampo.evaluation.policy_ranking`) for policies
that rarely or never touch the block, ``hold`` (the agent stands still) and ``random`` by
default, in the real gym-pusht and inside the world model, and reads the block with the colour
detector (:mod:`sampo.data.pusht_detect`) in every frame of both runs.

Reported per policy and horizon k (steps after the last context frame): the median over episodes
of the block's displacement from where the detector finds it in the last context frame (real and
imagined, world units of the 512 x 512 workspace), the median distance of the imagined block to
the goal's centroid (against the start's) and the median of each episode's distance closed
(start minus imagined; > 0: the block drifted towards the goal), and the share of imagined
frames where the block is not found. In the real runs the block stays (hold) or moves a few
units (random's rare contacts); every unit the imagined block moves beyond that (and beyond the
detector's 2-3 units of noise on decoded frames) is drift, and a drift that closes the distance
to the goal is the bias that lifts the imagined coverage of policies that never push
(docs/results.md).

    python benchmarks/block_drift.py [CHECKPOINT] [--data DIR] [--episodes 10] [--steps 100]

Writes ``--out`` (default benchmarks/results/block_drift.json) atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sampo.data.pusht_detect import GOAL_POSE, detect
from sampo.data.pusht_policies import block_centroid
from sampo.evaluation.policy_ranking import RankingConfig, imagined_runs, real_runs
from sampo.evaluation.pusht_world import open_pusht_world

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import command_line, finish  # noqa: E402

RESULTS = Path(__file__).parent / "results"
GOAL = block_centroid(np.asarray(GOAL_POSE, dtype=np.float64))
HORIZONS = (5, 10, 25, 50, 75, 100)


def block_track(frames: np.ndarray) -> np.ndarray:
    """(T, 2) block centroid per frame (NaN where not found)."""
    return np.asarray(detect(frames).block, dtype=np.float64)


def drift(real_runs_, imag_runs, context: int, steps: int) -> list[dict]:
    rows = []
    for k in [h for h in HORIZONS if h < steps] + [steps]:
        moved_r, moved_i, goal_i, goal_0, lost = [], [], [], [], []
        for r, m in zip(real_runs_, imag_runs):
            tr, ti = block_track(r.frames), block_track(m.frames)
            start = tr[context - 1]  # the last context frame, the same in both runs
            t = min(context - 1 + k, len(tr) - 1, len(ti) - 1)
            moved_r.append(np.linalg.norm(tr[t] - start))
            moved_i.append(np.linalg.norm(ti[t] - start))
            goal_0.append(np.linalg.norm(start - GOAL))
            goal_i.append(np.linalg.norm(ti[t] - GOAL))
            lost.append(not np.isfinite(ti[t]).all())
        med = lambda x: float(np.nanmedian(x)) if np.isfinite(x).any() else None  # noqa: E731
        rows.append({
            "steps": k, "real_moved": med(moved_r), "imagined_moved": med(moved_i),
            "goal_distance_start": med(goal_0), "imagined_goal_distance": med(goal_i),
            "imagined_goal_closed": med(np.array(goal_0) - np.array(goal_i)),
            "imagined_lost_share": float(np.mean(lost)),
        })  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", nargs="?", default=None, help="default: the shipped model")
    ap.add_argument("--data", default=None, help="the model's store (default: its run's)")
    ap.add_argument("--policies", nargs="+", default=["hold", "random"])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS / "block_drift.json")
    args = ap.parse_args(argv)
    if min(args.episodes, args.steps) < 1:
        ap.error("--episodes and --steps must be >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    world = open_pusht_world(args.checkpoint, args.data)
    cfg = RankingConfig(policies=list(args.policies), episodes=args.episodes, steps=args.steps,
                        videos=0)  # fmt: skip
    cfg.validate()
    policies = {}
    for name in cfg.policies:
        real, contexts, agents = real_runs(world, name, cfg)
        imag = imagined_runs(world, name, cfg, contexts, agents)
        policies[name] = drift(real, imag, cfg.context, cfg.steps)
        last = policies[name][-1]
        print(
            f"{name}: after {last['steps']} steps the block moved {last['real_moved']:.1f} "
            f"(real) / {last['imagined_moved']:.1f} (imagined) world units, medians"
        )
    out = {
        "benchmark": "block_drift",
        "command": command_line(argv),
        "checkpoint": str(world.checkpoint),
        "data": str(world.data),
        "settings": {
            "episodes": args.episodes,
            "steps": args.steps,
            "chunk": cfg.chunk,
            "context": cfg.context,
            "seed": cfg.seed,
        },  # fmt: skip
        "policies": policies,
    }
    return finish(out, args.out, t0)


if __name__ == "__main__":
    main()
