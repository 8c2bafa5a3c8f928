"""MPC with the world model in the real simulator, the VP² analogue on PushT (``sampo plan``).

Three controllers run N episodes each in the real ``gym-pusht`` from the same initial states
(episode i: gym-pusht's reset of seed ``SeedSequence([seed, i])``, frames at the store's size):

- ``world_model``: receding-horizon CEM or MPPI (:func:`sampo.control.mpc.optimize`) over
  relative commands in the store's bounds, every candidate of an iteration scored in ONE batched
  latent rollout of the world model from the last ``context`` real frames and the commands
  between them (:class:`~sampo.control.latent_score.WorldModelScorer`), the first
  ``replan_every`` commands executed, the next decision warm-started from the shifted plan;
  each command becomes the PD target ``agent + a`` with the agent position the simulator
  reports at that step (:class:`~sampo.control.pusht_commands.CommandsAsTargets`). The first
  decision of an episode sees one frame;
- ``oracle``: the same optimiser with the true simulator as its model (state cloning,
  :class:`~sampo.control.oracle_mpc.OracleMPC`), by default a smaller budget (``oracle_samples``
  x ``oracle_iterations``), the shaped objective;
- ``random``: i.i.d. uniform commands within the bounds.

Objectives of the world-model planner (``objective``):

- ``shaped`` (default): the PushT shaped score of the oracle (:mod:`sampo.control.pusht_score`:
  final reward, minus the T's keypoint distance to the goal, minus the agent's distance to the T)
  with the reward from the reward head and the T's pose and the agent read by the colour
  detector from the decoded LAST predicted frame of every candidate (one batched decode per
  iteration): comparable to the oracle's score; over a short horizon the coverage reward alone
  is flat (zero) from most initial states;
- ``reward``: the reward head's return over the horizon (eq. 27), nothing decoded;
- ``goal``: minus the latent distance of the last predicted frame to a goal image (the T on the
  goal, the agent at ``GOAL_AGENT``, rendered by the simulator at the store's size).

Reported per controller: mean final coverage (and std, per episode), success rate, mean return
(sum of gym-pusht's rewards), seconds per episode and per decision. Each episode's record is
cached under ``OUT/parts/`` (keyed by the settings), so an interrupted run resumes.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sampo.control.latent_score import WorldModelScorer
from sampo.control.mpc import MPCController, PlannerConfig
from sampo.control.oracle_mpc import ORACLE_DEFAULTS, OracleConfig, OracleMPC
from sampo.control.pusht_commands import CommandsAsTargets, RandomCommands
from sampo.control.pusht_score import FrameScore
from sampo.control.real_sim import episode_seeds, make_env, run_episode, set_scene
from sampo.core.config import ConfigError
from sampo.core.io import atomic_write_json, atomic_write_text, read_json
from sampo.core.outdir import check_results_dir
from sampo.data.actions import ActionNormalizer
from sampo.data.pusht_detect import GOAL_POSE
from sampo.evaluation.pusht_world import PushTWorld, open_pusht_world

OBJECTIVES = ("shaped", "reward", "goal")
METHODS = ("world_model", "oracle", "random")
GOAL_AGENT = np.array([256.0, 440.0])  # the agent's place in the goal image (below the T)


@dataclass
class PlanEvalConfig:
    planner: str = "cem"
    episodes: int = 10
    steps: int = 100  # actions per episode at most
    samples: int = 48
    horizon: int = 8
    iterations: int = 2
    elites: int = 8
    replan_every: int = 4
    execute: str = "best"  # the best candidate found | the final mean
    objective: str = "shaped"
    # per scale, at most the model's own (a distilled one-step model plans with 1); []: the model's
    plan_ode_steps: list[int] = field(default_factory=lambda: [2, 2, 2, 2])
    context: int = 2
    oracle_samples: int = 32
    oracle_iterations: int = 2
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    seed: int = 0
    inference: list[str] = field(default_factory=list)  # model.KEY=VALUE, as sampo eval's

    def planner_config(self) -> PlannerConfig:
        return PlannerConfig(self.planner, samples=self.samples, horizon=self.horizon,
                             iterations=self.iterations, elites=min(self.elites, self.samples),
                             replan_every=self.replan_every, execute=self.execute)  # fmt: skip

    def validate(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"plan.objective: must be one of {'|'.join(OBJECTIVES)}")
        if self.episodes < 1 or self.steps < 1 or self.context < 1:
            raise ConfigError("plan.episodes, plan.steps and plan.context must be >= 1")
        if self.seed < 0:
            raise ConfigError(f"plan.seed: must be >= 0, got {self.seed}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ConfigError(f"plan.methods: choose from {', '.join(METHODS)}, got {bad}")
        oracle = "oracle" in self.methods  # its budget matters only where it runs
        if oracle and (self.oracle_samples < 2 or self.oracle_iterations < 1):
            raise ConfigError("plan.oracle_samples must be >= 2, plan.oracle_iterations >= 1")
        self.planner_config().validate()


def goal_frame(size: int) -> np.ndarray:
    """The goal image: the T on gym-pusht's goal pose, rendered at ``size``."""
    env = make_env(size)
    set_scene(env, GOAL_AGENT, GOAL_POSE)
    frame = np.array(env.get_obs()["pixels"])
    env.close()
    return frame


def planning_steps(plan_ode_steps, model) -> list[int] | None:
    """The ODE steps per scale of the planning rollouts: ``plan_ode_steps`` capped by the model's
    own ``ode_steps`` (fewer steps than a model was made for is a saving; more, as for a student
    of ``sampo distill`` trained for 1, would leave what it learned); [] -> None (the model's)."""
    own = list(getattr(model.cfg, "ode_steps", []) or [])
    if not plan_ode_steps:
        return None
    if not own:  # a model without a flow sampler (the SAMPO baseline) ignores them
        return list(plan_ode_steps)
    if len(own) != len(plan_ode_steps):
        raise ConfigError(
            f"plan_ode_steps: one entry per scale of the model ({len(own)}), got {plan_ode_steps}"
        )
    return [min(int(p), int(m)) for p, m in zip(plan_ode_steps, own)]


def make_controller(world: PushTWorld, method: str, cfg: PlanEvalConfig):
    """The real-simulator policy of ``method`` (module doc)."""
    if method == "oracle":
        pl = replace(ORACLE_DEFAULTS, planner=cfg.planner, samples=cfg.oracle_samples,
                     iterations=cfg.oracle_iterations, horizon=cfg.horizon,
                     elites=min(ORACLE_DEFAULTS.elites, cfg.oracle_samples),
                     replan_every=cfg.replan_every)  # fmt: skip
        return OracleMPC(OracleConfig(planner=pl))
    if method == "random":
        return CommandsAsTargets(RandomCommands(world.low, world.high), world.low, world.high)
    norm = ActionNormalizer.from_meta(world.meta)
    kw = {"steps": planning_steps(cfg.plan_ode_steps, world.model), "seed": cfg.seed}
    if cfg.objective == "shaped":
        scorer = WorldModelScorer(world.model, world.tokenizer, norm, objective="frames",
                                  frame_score=FrameScore(), **kw)  # fmt: skip
    elif cfg.objective == "goal":
        scorer = WorldModelScorer(world.model, world.tokenizer, norm, objective="goal",
                                  goal=goal_frame(world.image_size), **kw)  # fmt: skip
    else:
        scorer = WorldModelScorer(world.model, world.tokenizer, norm, objective="reward", **kw)
    ctrl = MPCController(scorer, world.low, world.high, cfg.planner_config(), cfg.context)
    return CommandsAsTargets(ctrl, world.low, world.high, name="world_model")


def _key(world: PushTWorld, cfg: PlanEvalConfig, method: str) -> str:
    keys = {**asdict(cfg), "methods": [method], **world.resume_keys()}
    if not keys["inference"]:  # the key of runs made before the option existed
        keys.pop("inference")
    if method != "world_model":  # their episodes do not depend on the world-model settings
        for k in ("objective", "plan_ode_steps", "samples", "iterations", "elites", "execute",
                  "context", "checkpoint", "inference"):  # fmt: skip
            keys.pop(k, None)
    return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]


def run_method(world: PushTWorld, method: str, cfg: PlanEvalConfig, parts: Path,
               env, bar=None) -> list[dict[str, Any]]:  # fmt: skip
    """The episodes of one controller (cached per episode in ``parts``)."""
    key = _key(world, cfg, method)
    pol = make_controller(world, method, cfg)
    records = []
    for i in range(cfg.episodes):
        part = parts / f"{method}_{i}.json"
        if part.exists() and (rec := read_json(part, "plan part")).get("key") == key:
            records.append(rec)
            if bar is not None:
                bar.update(1)
            continue
        es, ps = episode_seeds(cfg.seed, i)
        t0 = time.time()
        r = run_episode(pol, env, cfg.steps, es, ps, agent_pos=True, record_frames=False)
        # both kinds of controller count the decisions and their time since reset (per episode)
        rec = {"key": key, "final_coverage": r.final_coverage, "success": r.success,
               "return": r.ret, "steps": len(r.rewards), "seconds": time.time() - t0,
               "decisions": int(pol.decisions), "decision_seconds": float(pol.seconds)}  # fmt: skip
        atomic_write_json(part, rec)
        records.append(rec)
        if bar is not None:
            bar.update(1)
    return records


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    fc = np.array([r["final_coverage"] for r in records])
    dec = sum(r["decisions"] for r in records)
    return {
        "final_coverage": float(fc.mean()),
        "final_coverage_std": float(fc.std()),
        "success": float(np.mean([r["success"] for r in records])),
        "return": float(np.mean([r["return"] for r in records])),
        "steps": float(np.mean([r["steps"] for r in records])),
        "seconds_per_episode": float(np.mean([r["seconds"] for r in records])),
        "seconds_per_decision": (
            float(sum(r["decision_seconds"] for r in records) / dec) if dec else None
        ),
        "decisions_per_episode": dec / len(records),
        "per_episode_final_coverage": [round(float(x), 4) for x in fc],
    }


def plan(checkpoint: str | Path | None, data: str | Path | None, out: str | Path,
         cfg: PlanEvalConfig | None = None, progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Run the comparison (module doc); writes ``OUT/mpc.json`` and ``OUT/mpc.md``."""
    cfg = cfg or PlanEvalConfig()
    cfg.validate()
    check_results_dir(out, "sampo plan")
    world = open_pusht_world(checkpoint, data, inference=cfg.inference)
    # the steps the planning rollouts really take: recorded, and part of the episodes' cache key
    cfg = replace(cfg, plan_ode_steps=planning_steps(cfg.plan_ode_steps, world.model) or [])
    if "world_model" in cfg.methods and cfg.objective == "reward" and not world.heads["reward"]:
        raise ValueError(
            f"{world.checkpoint}: objective=reward needs a reward head "
            f"({world.no_head('reward')}); use shaped or goal"
        )
    out = Path(out)
    parts = out / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    env = make_env(world.image_size)
    t0 = time.time()
    result: dict[str, Any] = {}
    bar = tqdm(total=len(cfg.methods) * cfg.episodes, desc="plan episodes", disable=not progress)
    for method in cfg.methods:
        bar.set_postfix_str(method)
        result[method] = summarize(run_method(world, method, cfg, parts, env, bar))
    bar.close()
    env.close()
    wm, orc, rnd = (result.get(m, {}).get("final_coverage") for m in METHODS)
    gap = None
    if None not in (wm, orc, rnd) and orc - rnd > 1e-9:
        gap = (wm - rnd) / (orc - rnd)
    result.update({
        "episodes": cfg.episodes,
        "seconds_per_decision": result.get("world_model", {}).get("seconds_per_decision"),
        "gap_closed": gap,
        "settings": asdict(cfg),
        "oracle_budget": f"{cfg.oracle_samples} samples x {cfg.oracle_iterations} iterations",
        "heads": world.heads,
        "checkpoint": str(world.checkpoint),
        "data": str(world.data),
        "image_size": world.image_size,
        # the episodes' compute (cached parts included) and this invocation's wall time
        "seconds": round(sum(result[m]["seconds_per_episode"] * cfg.episodes
                             for m in cfg.methods), 1),
        "wall_seconds": round(time.time() - t0, 1),
    })  # fmt: skip
    atomic_write_json(out / "mpc.json", result)
    atomic_write_text(out / "mpc.md", markdown(result))
    return result


def markdown(result: dict[str, Any]) -> str:
    s = result["settings"]
    lines = [
        "# MPC in the real gym-pusht: world model vs oracle vs random",
        "",
        f"{result['episodes']} episodes from the same initial states, at most {s['steps']} steps; "
        f"world model: {s['planner']} {s['samples']} x {s['iterations']}, H = {s['horizon']}, "
        f"replanning every {s['replan_every']}, objective {s['objective']}, ODE steps "
        f"{s['plan_ode_steps'] or 'of the model'}; oracle: {result['oracle_budget']}.",
        "",
        "| controller | final coverage | success | return | s / episode | s / decision |",
        "|---|---|---|---|---|---|",
    ]
    for m in METHODS:
        if m not in result:
            continue
        r = result[m]
        spd = "-" if r["seconds_per_decision"] is None else f"{r['seconds_per_decision']:.2f}"
        lines.append(
            f"| {m} | {r['final_coverage']:.3f} +- {r['final_coverage_std']:.3f} | "
            f"{r['success']:.2f} | {r['return']:.2f} | {r['seconds_per_episode']:.1f} | {spd} |"
        )
    if result.get("gap_closed") is not None:
        lines += ["", f"Share of the random -> oracle gap closed: {result['gap_closed']:.2f}."]
    return "\n".join(lines) + "\n"
