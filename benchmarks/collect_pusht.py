"""Benchmark: PushT collection throughput (episodes/s, frames/s) from the real simulator.

    .venv/bin/python benchmarks/collect_pusht.py --episodes 200 --steps 100 --workers 2

Writes benchmarks/results/collect_pusht.json (machine, settings, seconds, rates).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from sampo.core.io import atomic_write_json
from sampo.data.pusht import CollectConfig, collect_pusht


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "collect_pusht.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        s = collect_pusht(
            Path(tmp) / "ds",
            CollectConfig(episodes=args.episodes, steps=args.steps, workers=args.workers),
            progress=False,
        )
        dt = time.perf_counter() - t0
    result = {
        "benchmark": "collect_pusht",
        "command": f"python benchmarks/collect_pusht.py --episodes {args.episodes} "
        f"--steps {args.steps} --workers {args.workers}",
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
        },
        "episodes": s["episodes"],
        "frames": s["frames"],
        "seconds": round(dt, 2),
        "episodes_per_s": round(s["episodes"] / dt, 2),
        "frames_per_s": round(s["frames"] / dt, 1),
    }
    atomic_write_json(Path(args.out), result)
    print(result)


if __name__ == "__main__":
    main()
