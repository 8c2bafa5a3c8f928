"""Benchmark: frames per second of ``sampo play`` (one session, the PushT target path), with the
shipped model or a given checkpoint.

Each frame is what the server does per frame: the action from the target and the agent estimate,
one incremental step of the world model (planner block, coarse-to-fine ODE, heads, decode of the
shown frame), the real simulator's step (with ``--real``) and the PNG encoding of the frames. The
target circles the workspace so that the agent keeps moving. Reported per setting (precision x
ODE steps): wall-clock frames/s, the median step latency, and the median CPU time of the step's
thread (on a busy machine the wall clock includes waiting for a core; the CPU time does not).

    python benchmarks/play_speed.py [CHECKPOINT] [--frames 40] [--threads 1] [--data DIR]

With ``--data`` (the model's episode store) each setting is also scored: one-step CF Acc and
PSNR on the test split, and the error of the agent position the play actions are computed from.

Writes benchmarks/results/play_speed.json (``--out``) atomically.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sampo.apps.play import load_play_world
from sampo.apps.play.server import frame_message
from sampo.apps.play.session import PlaySession
from sampo.core.io import atomic_write_json

RESULTS = Path(__file__).parent / "results"


def run(world, frames: int, real: bool) -> dict:
    s = PlaySession(world, real=real)
    s.reset(0)
    walls, cpus, lat = [], [], []
    for k in range(frames + 3):  # three warm-up frames
        ang = 2 * np.pi * k / 40
        target = (256 + 150 * np.cos(ang), 256 + 150 * np.sin(ang))
        t0, c0 = time.perf_counter(), time.thread_time()
        r = s.step(target=target)
        frame_message(r)  # PNG encoding, as sent
        if k >= 3:
            walls.append(time.perf_counter() - t0)
            cpus.append(time.thread_time() - c0)
            lat.append(r.latency_ms)
    s.close()
    return {
        "frames": frames,
        "fps_wall": round(frames / sum(walls), 2),
        "step_latency_ms_median": round(statistics.median(lat), 1),
        "frame_cpu_ms_median": round(1e3 * statistics.median(cpus), 1),
        "fps_cpu": round(1.0 / statistics.median(cpus), 2),
    }


def quality(world, store, clips: int, episodes: int, horizon: int) -> dict:
    """One-step CF Acc / PSNR on the test split (``sampo train``'s checks) with the session's ODE
    steps, and the error of the agent position the actions are computed from (the proprioception
    head's estimate and the detector on the imagined frame) against the stored state, over
    ``horizon`` imagined steps under the true actions of ``episodes`` test episodes."""
    from sampo.data.pusht_detect import detect
    from sampo.world.checks import WorldEval

    model = world.model
    saved = list(model.cfg.ode_steps)
    model.cfg.ode_steps = list(world.ode_steps) or saved
    try:
        with torch.no_grad():
            m = WorldEval(store, world.tokenizer, "test", 2, 1, clips=clips).eval_fn(model, 0)
    finally:
        model.cfg.ode_steps = saved
    env = world.env()
    head, det = [], []
    for ep in store.episode_ids("test")[:episodes]:
        e = store.episode(ep)
        env.reset(seed=0, options={"episode": ep, "start": 0})
        for k in range(horizon):
            frame, _, _, _, info = env.step(np.asarray(e.actions[1 + k]))
            truth = np.asarray(e.state[2 + k], np.float64)
            if info.get("proprio") is not None:
                head.append(np.linalg.norm(info["proprio"] - truth))
            det.append(np.linalg.norm(detect(frame).agent - truth))
    finite = [x for x in det if np.isfinite(x)]
    return {
        "cf_acc": round(m.get("val_cf_acc", float("nan")), 2),
        "psnr": round(m["val_psnr"], 3),
        "psnr_moving": round(m.get("val_psnr_moving", float("nan")), 3),
        "agent_err_head_median": round(float(np.median(head)), 2) if head else None,
        "agent_err_detector_median": round(float(np.median(finite)), 2) if finite else None,
        "agent_detector_lost": round(1 - len(finite) / max(1, len(det)), 3),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", nargs="?", help="default: the shipped pusht model")
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--dtypes", nargs="+", default=["float32", "bfloat16"])
    p.add_argument(
        "--steps",
        nargs="+",
        default=["model", "4,4,3,3", "2,2,2,2"],
        help="ODE steps per scale to try ('model': the model's own)",
    )
    p.add_argument("--real", action="store_true", help="step the real simulator too")
    p.add_argument("--data", help="the model's episode store: also measure quality per setting")
    p.add_argument("--clips", type=int, default=128, help="test windows of the quality check")
    p.add_argument("--episodes", type=int, default=6, help="test episodes of the agent check")
    p.add_argument("--out", default=str(RESULTS / "play_speed.json"))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    store = None
    if args.data:
        from sampo.data.store import EpisodeStore

        store = EpisodeStore.open(args.data)
    results = []
    for dtype in args.dtypes:
        for st in args.steps:
            steps = None if st == "model" else [int(x) for x in st.split(",")]
            world = load_play_world(args.checkpoint, args.data, steps, dtype)
            if steps is None:  # the model's own, not a shipped card's play setting
                world.ode_steps = list(world.model.cfg.ode_steps)
            res = {"dtype": dtype, "ode_steps": steps or list(world.model.cfg.ode_steps),
                   **run(world, args.frames, args.real)}  # fmt: skip
            if store is not None and dtype == args.dtypes[0]:
                res["quality"] = quality(world, store, args.clips, args.episodes, 10)
            print(res, flush=True)
            results.append(res)
    atomic_write_json(
        Path(args.out),
        {
            "command": " ".join(shlex.quote(a) for a in [sys.executable, *sys.argv]),
            "torch": torch.__version__,
            "threads": args.threads,
            "machine": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "load_average_start": round(load0, 2),
            "load_average_end": round(os.getloadavg()[0], 2),
            "real_simulator": args.real,
            "results": results,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
