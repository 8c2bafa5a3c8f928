"""Benchmark (ours): does the imagined agent go where it is sent from a standing start?

What ``sampo play``'s browser test measures, without the browser, over more starts: a
:class:`~sampo.apps.play.session.PlaySession` is reset from the real gym-pusht simulator (seeded
initial frame plus one held step: the agent stands still), a target point is put ``--offset``
world units beside the agent in each of ``--directions`` directions, and the session runs
``--frames`` frames towards it: the real simulator's agent is steered there by
``a_t = clip(target - agent_t)`` from its own position, and the world model imagines the same
actions from the same two context frames (so an error of the model cannot feed back into the
actions, as it does in the page, where the agent's position is read from the imagined frame).
With ``--loop page`` the actions are the page's instead: ``a_t = clip(target - agent_t)`` with
``agent_t`` read from the imagined frame (:meth:`PlaySession.step`), the real simulator driven by
the same actions; the browser test's closed loop, without the browser.
Per start and direction the agent's displacement along the direction is read by the colour
finder (:mod:`sampo.data.pusht_detect`) on the imagined and on the real frames.

Reported: the mean imagined and real displacement and their ratio (the *steering gain*: 1 = the
imagined agent goes as far as the real one); the median of the per-pair ratio and the share of
pairs whose imagined displacement is within half of the real one (``follows_share``), both
robust to a finder that jumps to a spurious blob (``jump_share`` counts such jumps); the share
of pairs where the imagined agent went towards the target by more than 8 world units (a pixel
at 64x64, the browser test's threshold); and the share where the imagined agent was lost (not
found in the frame).
Episodes of policy ranking and MPC start this way too (from a reset, the agent at rest).

    python benchmarks/steer_from_rest.py [CHECKPOINT] [model.KEY=VALUE ...] [--data DIR]

Writes ``--out`` (default benchmarks/results/steer_from_rest.json) atomically.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sampo.apps.play import load_play_world
from sampo.apps.play.session import WORLD, PlaySession
from sampo.core.io import atomic_write_json
from sampo.data.pusht_detect import detect

RESULTS = Path(__file__).parent / "results"
TOWARD = 8.0  # world units: a pixel of a 64x64 frame (the browser test's threshold)


def agent(frame: np.ndarray) -> np.ndarray:
    return np.asarray(detect(frame).agent, dtype=np.float64)


def steer(session: PlaySession, seed: int, d: np.ndarray, offset: float, frames: int,
          loop: str = "real") -> dict:  # fmt: skip
    """Reset from ``seed``; the real simulator steers its agent to a point ``offset`` units along
    ``d`` (the PD target held there: ``a_t = clip(target - agent_t)`` from the real agent's
    position, or with ``loop="page"`` from the imagined agent's), and the world model imagines
    the same actions from the same context."""
    r = session.reset(seed)
    im0, re0 = agent(r.imagined), agent(r.real)
    u = session.sim.unwrapped
    target = np.clip(np.asarray(u.agent.position, np.float64) + offset * d, 0.0, WORLD)
    lo, hi = (np.asarray(x, np.float64) for x in (session.world.meta.action_low,
                                                  session.world.meta.action_high))  # fmt: skip
    for _ in range(frames):
        if loop == "page":  # the action from the imagined agent (PlaySession.action_for)
            r = session.step(target=target)
            imagined_frame, real_frame = r.imagined, r.real
        else:
            a = np.clip(target - np.asarray(u.agent.position, np.float64), lo, hi)
            imagined_frame, *_ = session.env.step(a.astype(np.float32))
            real_frame = session.real_step(a)
    im1, re1 = agent(imagined_frame), agent(real_frame)
    imagined = float((im1 - im0) @ d) if np.isfinite(im1).all() and np.isfinite(im0).all() else None
    real = float((re1 - re0) @ d) if np.isfinite(re1).all() and np.isfinite(re0).all() else None
    return {"seed": seed, "direction": d.round(3).tolist(), "imagined": imagined, "real": real}


def summarise(rows: list[dict]) -> dict:
    """Means and ratios over the pairs where both agents were found; the median ratio over those
    where the real agent moved more than ``TOWARD``. A *jump*: an imagined displacement larger
    than 1.5 times the largest real one, which a physical agent cannot make (the finder took a
    spurious blob); jumps stay in the means and are counted."""

    def known(r) -> bool:
        return r["imagined"] is not None and r["real"] is not None

    both = [r for r in rows if known(r)]
    real_known = [r for r in rows if r["real"] is not None]
    im = np.array([r["imagined"] for r in both], dtype=np.float64)
    re = np.array([r["real"] for r in both], dtype=np.float64)
    moved = re > TOWARD
    limit = 1.5 * float(np.abs(re).max()) if both else 0.0
    n = len(rows)

    def share(ok) -> float:
        return round(sum(1 for r in rows if ok(r)) / n, 3)

    return {
        "pairs": n,
        "found_pairs": len(both),
        "imagined_mean": round(float(im.mean()), 2) if both else None,
        "real_mean": round(float(re.mean()), 2) if both else None,
        "steering_gain": round(float(im.sum() / re.sum()), 3) if both and re.sum() > 0 else None,
        "median_ratio": round(float(np.median(im[moved] / re[moved])), 3) if moved.any() else None,
        "follows_share": share(
            lambda r: known(r) and abs(r["imagined"] - r["real"]) <= 0.5 * abs(r["real"])
        ),  # fmt: skip
        "toward_share": share(lambda r: r["imagined"] is not None and r["imagined"] > TOWARD),
        "real_toward_share": share(lambda r: r["real"] is not None and r["real"] > TOWARD),
        "imagined_lost_share": round(
            sum(r["imagined"] is None for r in real_known) / max(len(real_known), 1), 3
        ),
        "jump_share": share(lambda r: known(r) and abs(r["imagined"]) > limit),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", nargs="?", default=None, help="default: the shipped model")
    ap.add_argument("inference", nargs="*", metavar="model.KEY=VALUE",
                    help="inference options, as sampo eval takes them")  # fmt: skip
    ap.add_argument("--data", type=Path, default=None,
                    help="episode store, for a checkpoint without dataset metadata")  # fmt: skip
    ap.add_argument("--starts", type=int, default=8, help="reset seeds 0..N-1")
    ap.add_argument("--directions", type=int, default=4, help="evenly spaced, from +x")
    ap.add_argument("--offset", type=float, default=80.0, help="world units to the target")
    ap.add_argument("--frames", type=int, default=6, help="frames run towards each target")
    ap.add_argument("--ode-steps", type=int, nargs="+", default=None,
                    help="per scale (default: the play setting, else the model's)")  # fmt: skip
    ap.add_argument("--loop", choices=("real", "page"), default="real",
                    help="whose agent position the actions steer from (see above)")  # fmt: skip
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS / "steer_from_rest.json")
    args = ap.parse_intermixed_args(argv)
    if min(args.starts, args.directions, args.frames) < 1 or args.offset <= 0:
        ap.error("--starts, --directions, --frames must be >= 1 and --offset > 0")
    if args.threads:
        torch.set_num_threads(args.threads)
    given = [args.checkpoint] if args.checkpoint else []
    if given and given[0].startswith("model."):  # an option, not a checkpoint
        args.inference, args.checkpoint = given + args.inference, None
    world = load_play_world(args.checkpoint, data=args.data, ode_steps=args.ode_steps,
                            inference=args.inference)  # fmt: skip
    if not world.pusht:
        ap.error("the checkpoint's dataset is not PushT (gym-pusht, actions dx, dy)")
    session = PlaySession(world, real=True)
    t0 = time.perf_counter()
    rows = []
    for seed in range(args.starts):
        for k in range(args.directions):
            ang = 2 * np.pi * k / args.directions
            d = np.array([np.cos(ang), np.sin(ang)])
            rows.append(steer(session, seed, d, args.offset, args.frames, args.loop))
    session.close()
    out = {
        "benchmark": "steer_from_rest",
        "command": "python "
        + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv or sys.argv[1:])]),
        "checkpoint": str(args.checkpoint or "pretrained:pusht"),
        "ode_steps": list(world.ode_steps) or list(world.model.cfg.ode_steps),
        "inference": list(args.inference),
        "settings": {
            k: getattr(args, k) for k in ("starts", "directions", "offset", "frames", "loop")
        },
        "summary": summarise(rows),
        "rows": rows,
        "seconds": round(time.perf_counter() - t0, 1),
        "machine": {
            "cpus": os.cpu_count(),
            "threads": torch.get_num_threads(),
            "load_1min": round(os.getloadavg()[0], 2),
            "python": platform.python_version(),
            "torch": torch.__version__,
        },
    }
    atomic_write_json(args.out, out)
    print(out["summary"])
    return out


if __name__ == "__main__":
    main()
