"""``sampo simulate`` and ``sampo plan``: the world model as a simulator on PushT (issue 12).

- ``sampo simulate [CHECKPOINT] --out OUT``: camera-only policies in the real gym-pusht and inside
  the model from the same initial states; ranking agreement (Table VI analogue);
  :func:`sampo.evaluation.policy_ranking.simulate`.
- ``sampo plan [CHECKPOINT] --out OUT``: MPC with the world model in the real simulator against an
  oracle planner and random commands (VP² analogue); :func:`sampo.evaluation.mpc_eval.plan`.

Without CHECKPOINT both run the shipped model (``pretrained:pusht``), which needs no ``--data``.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from typing import Any

from sampo.cli.common import add_checkpoint, add_inference, add_ode_steps, inference_overrides
from sampo.core.config import ConfigError

_KEY = re.compile(r"\b(?:simulate|plan|planner)\.([a-z_]+)")
_FLAG = {"replan_every": "replan"}  # a setting whose flag has another name


def _with_flags(run: Callable[[], Any]) -> Any:
    """Run ``run``; a ConfigError naming a setting (``planner.replan_every``) names the flag the
    user types (``--replan``) instead."""
    try:
        return run()
    except ConfigError as exc:
        flag = lambda m: "--" + _FLAG.get(m[1], m[1]).replace("_", "-")  # noqa: E731
        raise ConfigError(_KEY.sub(flag, str(exc))) from None


def _common(p: argparse.ArgumentParser, per: str) -> None:
    """The options simulate and plan share; ``per``: what one episode count is of."""
    add_checkpoint(p)
    p.add_argument("--out", metavar="DIR", required=True, help="directory to write")
    p.add_argument(
        "--data",
        metavar="DIR",
        help="the model's PushT episode store (default: the run's data.dir, or a shipped "
        "model's own metadata)",
    )
    p.add_argument("--episodes", type=int, default=10, help=f"episodes per {per} (10)")
    p.add_argument("--steps", type=int, default=100, help="actions per episode at most (100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial states (0)")
    p.add_argument("--context", type=int, default=2, help="real context frames Tc (2)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_inference(p)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="rank camera-only PushT policies in the real simulator and in the world model",
        description=(
            "Run camera-only PushT policies for N episodes from the same initial states in the "
            "real gym-pusht and inside the world model (same context frames, at the store's "
            "frame size) and compare: real and imagined final coverage and success per policy, "
            "|delta|, Spearman and Kendall. The imagined coverage comes from the reward head or, "
            "for a model without one (the conference model SAMPO), from the detector on the last "
            "imagined frame (--imagined-score). Writes OUT/ranking.json, OUT/ranking.md, "
            "OUT/ranking_scatter.png and OUT/videos/*.mp4 (real | imagined). Resumable."
        ),
    )
    _common(p, "policy, in each of the real simulator and the model")
    p.add_argument("--policies", nargs="+", metavar="NAME",
                   help="camera-only policies of sampo.control.pusht_policies (default: all six: "
                        "pose_pusher, pose_pusher_noise25, pose_pusher_noise60, centroid_pusher, "
                        "random, hold)")  # fmt: skip
    p.add_argument("--chunk", type=int, default=8, help="actions per policy query L (8)")
    add_ode_steps(p, default=[], help="ODE steps per scale of the imagined steps (default: the "
                  "model's)")  # fmt: skip
    p.add_argument("--batch", type=int, default=10, help="imagined episodes per batch (10)")
    p.add_argument("--videos", type=int, default=1, help="videos per policy (1)")
    p.add_argument(
        "--agent-source", choices=("auto", "head", "detector"), default="auto",
        help="agent position inside the model: the proprioception head (auto: if the model has "
        "one; the policies then also get agent_pos) or the detector on the decoded frame",
    )  # fmt: skip
    p.add_argument(
        "--imagined-score", choices=("auto", "reward", "detector"), default="auto",
        help="imagined final coverage and success from the reward head, or gym-pusht's coverage "
        "of the block pose the colour detector finds in the last imagined frame (auto: the "
        "reward head if the model has one, else the detector, e.g. for model.family=sampo)",
    )  # fmt: skip
    p.set_defaults(func=cmd_simulate)

    p = subparsers.add_parser(
        "plan",
        help="MPC with the world model in the real PushT simulator vs an oracle and random",
        description=(
            "Receding-horizon CEM / MPPI with the world model (every candidate of an iteration "
            "in one batched latent rollout) in the real gym-pusht, against the same optimiser on "
            "the true simulator (state cloning, smaller budget) and random commands, from the "
            "same initial states. Writes OUT/mpc.json (world_model, oracle, random: return, "
            "success, final_coverage; episodes, seconds_per_decision) and OUT/mpc.md. CPU "
            "defaults: 48 samples x 2 iterations, H 8, replanning every 4 steps, 2 ODE steps "
            "per scale; --vp2 for VP²'s 200 samples, H 10, replanning every step. Resumable."
        ),
    )
    _common(p, "method (world_model, oracle, random)")
    p.add_argument("--planner", choices=("cem", "mppi"), default="cem",
                   help="sampling-based optimiser of the action sequence (cem)")  # fmt: skip
    p.add_argument("--samples", type=int, help="candidates per iteration (48; --vp2: 200)")
    p.add_argument("--horizon", type=int, help="planning horizon H (8; --vp2: 10)")
    p.add_argument("--iterations", type=int, default=2, help="optimiser iterations (2)")
    p.add_argument("--replan", type=int,
                   help="actions executed per decision (4, at most H; --vp2: 1)")  # fmt: skip
    p.add_argument("--vp2", action="store_true",
                   help="VP²'s 200 samples, H 10, replan every step, where --samples / --horizon "
                        "/ --replan are not given")  # fmt: skip
    p.add_argument(
        "--objective",
        choices=("shaped", "reward", "goal"),
        default="shaped",
        help="world-model score: detector-shaped (default), reward head, goal latent",
    )
    p.add_argument("--execute", choices=("best", "mean"), default="best",
                   help="execute the best candidate found (default) or the final mean")  # fmt: skip
    add_ode_steps(p, "--plan-ode-steps", default=[2, 2, 2, 2],
                  help="ODE steps per scale of the planning rollouts (2 2 2 2; 'model': the "
                       "model's)")  # fmt: skip
    p.add_argument("--oracle-samples", type=int, default=32, help="oracle candidates (32)")
    p.add_argument("--oracle-iterations", type=int, default=2, help="oracle iterations (2)")
    p.add_argument(
        "--methods",
        nargs="+",
        default=["world_model", "oracle", "random"],
        choices=("world_model", "oracle", "random"),
        help="controllers to run",
    )
    p.set_defaults(func=cmd_plan)


def cmd_simulate(args: argparse.Namespace) -> int:
    from sampo.evaluation.policy_ranking import RankingConfig, simulate

    cfg = RankingConfig(episodes=args.episodes, steps=args.steps,
                        chunk=args.chunk, seed=args.seed, context=args.context,
                        ode_steps=args.ode_steps, batch=args.batch, videos=args.videos,
                        agent_source=args.agent_source,
                        imagined_score=args.imagined_score,
                        inference=inference_overrides(args))  # fmt: skip
    if args.policies:
        cfg.policies = list(args.policies)
    r = _with_flags(
        lambda: simulate(args.checkpoint, args.data, args.out, cfg, progress=not args.quiet)
    )
    print(f"{'policy':22s} {'real':>7s} {'imagined':>9s} {'|delta|':>8s}")
    for name, p in r["policies"].items():
        print(f"{name:22s} {p['real']['final_coverage']:7.3f} "
              f"{p['imagined']['final_coverage']:9.3f} {p['abs_delta']:8.1f}")  # fmt: skip
    fmt = lambda x: "n/a" if x != x else f"{x:.3f}"  # noqa: E731  (NaN: undefined)
    print(
        f"spearman {fmt(r['spearman'])}  kendall {fmt(r['kendall'])}  mean |delta| "
        f"{r['mean_abs_delta']:.1f}  max |delta| {r['max_abs_delta']:.1f} coverage points"
    )
    print(f"imagined score: {r['imagined_score']}")
    print(f"wrote {args.out}/ranking.json, ranking.md, ranking_scatter.png, videos/")
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    from sampo.evaluation.mpc_eval import PlanEvalConfig, plan

    base = (200, 10, 1) if args.vp2 else (48, 8, 4)  # explicit flags win over either
    samples = base[0] if args.samples is None else args.samples
    horizon = base[1] if args.horizon is None else args.horizon
    replan = min(base[2], max(horizon, 1)) if args.replan is None else args.replan
    if len(set(args.methods)) != len(args.methods):
        raise ValueError(f"--methods: each method once, got {' '.join(args.methods)}")
    inference = inference_overrides(args)
    cfg = PlanEvalConfig(planner=args.planner, episodes=args.episodes, steps=args.steps,
                         samples=samples, horizon=horizon, iterations=args.iterations,
                         replan_every=replan, execute=args.execute, objective=args.objective,
                         plan_ode_steps=args.plan_ode_steps, context=args.context,
                         oracle_samples=args.oracle_samples,
                         oracle_iterations=args.oracle_iterations, methods=args.methods,
                         seed=args.seed, inference=inference)  # fmt: skip
    r = _with_flags(
        lambda: plan(args.checkpoint, args.data, args.out, cfg, progress=not args.quiet)
    )
    for m in args.methods:
        s = r[m]
        print(f"{m:12s} final coverage {s['final_coverage']:.3f} +- {s['final_coverage_std']:.3f}"
              f"  success {s['success']:.2f}  return {s['return']:.2f}"
              f"  {s['seconds_per_episode']:.1f} s/episode")  # fmt: skip
    if r.get("gap_closed") is not None:
        print(f"random -> oracle gap closed by the world model: {r['gap_closed']:.2f}")
    print(f"wrote {args.out}/mpc.json, mpc.md")
    return 0
