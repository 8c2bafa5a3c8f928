"""Real-simulator scores of the camera-only PushT policies and the oracle MPC (issue 12's
reference column): every policy from the same initial states in gym-pusht.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pusht_real_policies.py \
        [--episodes 10] [--steps 200] [--chunk 8] [--no-oracle]

Episode i starts from gym-pusht's random state of seed SeedSequence([seed, i]); a camera policy
sees only the 96-px frame (the detector finds agent and block), runs chunks of --chunk actions
open loop; the oracle (CEM with the true simulator as its model, 48 samples x 3 iterations,
horizon 8, replanning every 4 steps) reads the simulator's state. Writes
benchmarks/results/pusht_real_policies.json: per policy the mean / std final coverage, success
rate, mean return, mean steps and seconds per episode, and the per-episode final coverage.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from sampo.control.oracle_mpc import OracleMPC
from sampo.control.pusht_policies import CAMERA_POLICIES, PolicyConfig, make_camera_policy
from sampo.control.real_sim import RealSimConfig, evaluate_policies
from sampo.core.io import atomic_write_json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-oracle", action="store_true")
    ap.add_argument(
        "--out", default=str(Path(__file__).parent / "results" / "pusht_real_policies.json")
    )
    args = ap.parse_args()
    policies = {n: make_camera_policy(n, PolicyConfig(chunk=args.chunk)) for n in CAMERA_POLICIES}
    if not args.no_oracle:
        policies["oracle_mpc"] = OracleMPC()
    cfg = RealSimConfig(
        episodes=args.episodes, steps=args.steps, seed=args.seed, record_frames=False
    )
    t0 = time.time()
    scores, _ = evaluate_policies(policies, cfg, progress=True)
    if "oracle_mpc" in policies:
        o = policies["oracle_mpc"]
        scores["oracle_mpc"]["seconds_per_decision_last_episode"] = o.seconds / max(o.decisions, 1)
    result = {
        "command": " ".join(["python", *sys.argv]),
        "episodes": args.episodes,
        "steps": args.steps,
        "chunk": args.chunk,
        "seconds": round(time.time() - t0, 1),
        "policies": scores,
    }
    for name, s in scores.items():
        print(
            f"{name:22s} final coverage {s['final_coverage']:.3f} +- {s['final_coverage_std']:.3f}"
            f"  success {s['success']:.2f}  return {s['return']:.1f}"
            f"  {s['seconds_per_episode']:.1f} s/episode"
        )
    atomic_write_json(Path(args.out), result)


if __name__ == "__main__":
    main()
