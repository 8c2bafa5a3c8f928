"""How well does the colour-based PushT detector find the agent and the T block? Errors against
gym-pusht's own state on frames it renders.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pusht_detector.py [--states 200]

States: gym-pusht's random initial states (seeds 0..N-1), each after 0-5 random pushes toward
the block (contacts, blocks pushed against walls). Writes benchmarks/results/pusht_detector.json:
per frame size, median / p95 / max error of the agent position and block centroid (world units)
and block angle (degrees), and the detector's time per frame.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from sampo.control.real_sim import make_env
from sampo.core.io import atomic_write_json
from sampo.data.pusht_detect import detect
from sampo.data.pusht_policies import block_centroid


def measure(size: int, states: int) -> dict:
    env, rng = make_env(size), np.random.default_rng(0)
    frames, agent, block, angle = [], [], [], []
    for k in range(states):
        env.reset(seed=k)
        for _ in range(int(rng.integers(0, 6))):
            env.step(np.array(env.block.position) + rng.normal(0, 30, 2))
        frames.append(env.get_obs()["pixels"])
        pose = np.array([*env.block.position, env.block.angle])
        agent.append(np.array(env.agent.position))
        block.append(block_centroid(pose))
        angle.append(pose[2])
    t0 = time.time()
    d = detect(np.stack(frames))
    seconds = (time.time() - t0) / states
    err = {
        "agent": np.linalg.norm(d.agent - np.array(agent), axis=1),
        "block": np.linalg.norm(d.block - np.array(block), axis=1),
        "angle_deg": np.degrees(
            np.abs((d.block_angle - np.array(angle) + np.pi) % (2 * np.pi) - np.pi)
        ),
    }
    out = {
        k: {
            "median": float(np.nanmedian(e)),
            "p95": float(np.nanpercentile(e, 95)),
            "max": float(np.nanmax(e)),
            "lost": int(np.isnan(e).sum()),
        }
        for k, e in err.items()
    }
    out["ms_per_frame"] = 1000 * seconds
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=200)
    ap.add_argument("--sizes", default="96,64")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "pusht_detector.json"))
    args = ap.parse_args()
    result = {"command": " ".join(["python", *sys.argv]), "states": args.states}
    for size in (int(s) for s in args.sizes.split(",")):
        result[str(size)] = measure(size, args.states)
        print(size, result[str(size)])
    atomic_write_json(Path(args.out), result)


if __name__ == "__main__":
    main()
