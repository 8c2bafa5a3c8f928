"""Policy ranking with the learned simulator, the Table VI analogue on PushT (``sampo simulate``).

Every camera-only policy (:mod:`sampo.control.pusht_policies`) runs N episodes from the SAME
initial states in the real ``gym-pusht`` and inside the world model, and the two scores are
compared per policy and as rankings (:mod:`sampo.metrics.ranking`).

- Initial states: episode i is gym-pusht's reset of seed ``SeedSequence([seed, i])``
  (:func:`sampo.control.real_sim.episode_seeds`), rendered at the store's frame size. The real
  simulator first holds still for ``Tc - 1`` steps (the no-op command), so both runs start
  from the same ``Tc`` real context frames with no-op actions between
  them: the world model is reset on exactly those frames (and, with a proprioception head, on
  the simulator's agent position of the last one).
- The policy sees only the frame, plus ``agent_pos`` when the model has a proprioception head
  (``agent_source`` auto or head): the simulator's position in the real run, the head's
  estimate inside the model; with ``agent_source="detector"`` it sees only the frame in both.
  Each policy object is reset with the same policy seed in both runs.
- Actions: the policies output absolute PD targets, the store's actions are relative commands.
  The real simulator takes the targets as they are; inside the model every target becomes
  ``a_t = clip(target_t - agent_hat_t)`` with ``agent_hat_t`` the model's own estimate of the
  agent in the current imagined frame: the proprioception head's output of the previous step
  (the given position at the start), or, without that head, the colour detector on the decoded
  frame (the last found position when the agent is lost).
- Scores: the real final coverage is the simulator's; the imagined one comes from the reward
  head or from the detector on the last imagined frame (``imagined_score``:
  :mod:`sampo.evaluation.imagined_score`; ``auto``: the reward head where the model has one, so
  a model without task heads, the conference model SAMPO, is scored by the detector). An
  episode ends at success: in the real run when the coverage passes 0.95, in the model by the
  same score. Success rate and the sum of rewards (null without a reward head) are kept too.
- The imagined episodes of a policy run as one ``WorldModelVectorEnv`` batch (``batch``
  environments in one renderer pass); an environment that ended is still stepped, its record
  frozen.

The settings are :class:`~sampo.evaluation.ranking_config.RankingConfig`. Results are cached per
policy under ``OUT/parts/`` (keyed by the settings), so an interrupted
run resumes; :mod:`sampo.evaluation.ranking_report` writes the outputs.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sampo.control.pusht_commands import targets_to_commands
from sampo.control.pusht_policies import PolicyConfig, make_camera_policy
from sampo.control.real_sim import episode_seeds, make_env, run_episode
from sampo.control.vector_env import WorldModelVectorEnv
from sampo.core.io import atomic_write_json, read_json
from sampo.core.outdir import check_results_dir
from sampo.data.pusht_detect import detect
from sampo.evaluation.imagined_score import NO_RETURN, ImaginedScore
from sampo.evaluation.pusht_world import PushTWorld
from sampo.evaluation.ranking_config import RankingConfig, fingerprint, score_kind, uses_head
from sampo.evaluation.ranking_horizon import by_horizon, final_interval
from sampo.evaluation.ranking_report import Run, summarize, write_report, write_videos
from sampo.world.config import check_ode_steps


def real_runs(world: PushTWorld, name: str, cfg: RankingConfig, bar=None):
    """The policy's real episodes: (runs, context frames (N, Tc, H, W, 3), agents (N, 2))."""
    env = make_env(world.image_size)
    pol = make_camera_policy(name, PolicyConfig(chunk=cfg.chunk))
    use_pos = uses_head(world, cfg)
    runs, contexts, agents = [], [], []
    for i in range(cfg.episodes):
        es, ps = episode_seeds(cfg.seed, i)
        r = run_episode(pol, env, cfg.steps, es, ps, agent_pos=use_pos, warmup=cfg.context - 1)
        frames = np.concatenate([r.context, r.frames[1:]])
        runs.append(Run(r.final_coverage, r.success, r.ret, len(r.rewards), frames,
                        coverage=r.coverage, initial_coverage=r.initial_coverage))  # fmt: skip
        contexts.append(r.context)
        agents.append(r.agent[0])
        if bar is not None:
            bar.update(1)
    env.close()
    return runs, np.stack(contexts), np.stack(agents).astype(np.float32)


def imagined_runs(world: PushTWorld, name: str, cfg: RankingConfig, contexts, agents, bar=None):
    """The policy's episodes inside the model, from the same contexts (module doc)."""
    out: list[Run] = []
    for lo in range(0, cfg.episodes, cfg.batch):
        idx = list(range(lo, min(cfg.episodes, lo + cfg.batch)))
        out.extend(_imagine(world, name, cfg, idx, contexts[idx], agents[idx], bar))
    return out


def _imagine(world: PushTWorld, name, cfg: RankingConfig, idx, contexts, agents, bar) -> list[Run]:
    heads, n = world.heads, len(idx)
    head = uses_head(world, cfg)
    obs_type = "pixels_agent_pos" if head else "pixels"
    vec = WorldModelVectorEnv(
        world.model, world.tokenizer, world.dataset, n, context=cfg.context,
        state_mean=world.state_mean, state_std=world.state_std,
        max_episode_steps=cfg.steps + 1, terminate_on_success=False, obs_type=obs_type,
        ode_steps=list(cfg.ode_steps), split=None,
    )  # fmt: skip
    tc = cfg.context
    options = {"frames": contexts, "actions": np.zeros((n, tc - 1, 2), np.float32)}
    if head:
        options["state"] = agents
    obs, _ = vec.reset(seed=[int(episode_seeds(cfg.seed, i)[0] % 2**31) for i in idx],
                       options=options)  # fmt: skip
    pols = [make_camera_policy(name, PolicyConfig(chunk=cfg.chunk)) for _ in idx]
    for p, i in zip(pols, idx):
        p.reset(episode_seeds(cfg.seed, i)[1])
    pixels = obs["pixels"] if head else obs
    agent = np.array(obs["agent_pos"] if head else agents, np.float64)
    frames = [[c[k] for k in range(tc)] for c in contexts]
    rewards = [[] for _ in idx]
    done = np.zeros(n, bool)
    success = np.zeros(n, bool)
    score = ImaginedScore(score_kind(world, cfg), n, heads["success"])
    t = 0
    while t < cfg.steps and not done.all():
        plans = np.stack([
            p({"pixels": pixels[j], "agent_pos": agent[j] if head else None})
            for j, p in enumerate(pols)
        ])  # fmt: skip
        for k in range(min(cfg.chunk, cfg.steps - t)):
            cmd = targets_to_commands(plans[:, k], agent, world.low, world.high)
            obs, r, _, _, info = vec.step(cmd)
            t += 1
            pixels = obs["pixels"] if head else obs
            det = detect(pixels) if not head or score.needs_detection else None
            if head:
                agent = np.array(obs["agent_pos"], np.float64)
            else:
                agent = np.where(np.isfinite(det.agent), det.agent, agent)
            hit = score.step(r, info, det, ~done)
            for j in np.flatnonzero(~done):
                rewards[j].append(float(r[j]))
                frames[j].append(pixels[j].copy())
            success |= hit & ~done
            done |= hit
            if bar is not None:
                bar.update(1)
            if done.all():
                break
    vec.close()
    score.close()
    runs = []
    for j in range(n):
        ret = float(np.sum(rewards[j])) if heads["reward"] else None
        runs.append(Run(score.final_coverage(j), bool(success[j]), ret, len(rewards[j]),
                        np.stack(frames[j]), score.block_found(j),
                        coverage=np.array(score.traces[j])))  # fmt: skip
    return runs


def run_policy(world: PushTWorld, name: str, cfg: RankingConfig, parts: Path,
               progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Real and imagined episodes of one policy (cached in ``parts``); returns its record with
    ``real`` / ``imagined`` summaries, per-episode scalars, and the video episodes' frames."""
    key = fingerprint(world, cfg, name)
    part = parts / f"{name}.json"
    if part.exists():
        rec = read_json(part, "simulate part")
        if rec.get("key") == key:
            return rec
    t0 = time.time()
    bar = tqdm(total=cfg.episodes, desc=f"real {name}", disable=not progress, leave=False)
    real, contexts, agents = real_runs(world, name, cfg, bar)
    bar.close()
    t1 = time.time()
    bar = tqdm(total=cfg.steps * -(-cfg.episodes // cfg.batch), desc=f"imagined {name}",
               disable=not progress, leave=False)  # fmt: skip
    imag = imagined_runs(world, name, cfg, contexts, agents, bar)
    bar.close()
    rec = {
        "key": key,
        "real": summarize(real),
        "imagined": summarize(imag),
        "episodes": [{"real": a.scalars(), "imagined": b.scalars()} for a, b in zip(real, imag)],
        "seconds": {"real": round(t1 - t0, 2), "imagined": round(time.time() - t1, 2)},
    }
    rec["videos"] = write_videos(parts.parent / "videos", name, real, imag, cfg.videos,
                                 float(world.meta.fps or 10.0))  # fmt: skip
    atomic_write_json(part, rec)
    return rec


def simulate(
    checkpoint: str | Path | None,
    data: str | Path | None,
    out: str | Path,
    cfg: RankingConfig | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """The whole comparison (module doc): writes ``OUT/ranking.json``, ``OUT/ranking.md``, the
    scatter plot and the videos; returns the ranking record."""
    from sampo.evaluation.pusht_world import open_pusht_world
    from sampo.metrics.ranking import ranking_agreement

    cfg = cfg or RankingConfig()
    cfg.validate()
    check_results_dir(out, "sampo simulate")
    world = open_pusht_world(checkpoint, data, inference=cfg.inference)
    if hasattr(world.model.cfg, "ode_steps"):  # a flow sampler (SAMPO's stepper has none)
        check_ode_steps(cfg.ode_steps, world.model.cfg)  # before any real episode runs
    kind = score_kind(world, cfg)
    out = Path(out)
    parts = out / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    recs = {}
    for name in tqdm(cfg.policies, desc="policies", disable=not progress):
        recs[name] = run_policy(world, name, cfg, parts, progress)
    names = list(cfg.policies)
    score = lambda side, key: [recs[n][side][key] for n in names]  # noqa: E731
    cov = ranking_agreement(names, score("real", "final_coverage"),
                            score("imagined", "final_coverage"))  # fmt: skip
    suc = ranking_agreement(names, score("real", "success"), score("imagined", "success"))
    paired = [
        abs(e["real"]["final_coverage"] - e["imagined"]["final_coverage"]) * 100
        for n in names for e in recs[n]["episodes"]
    ]  # fmt: skip
    result = {
        "spearman": cov["spearman"],
        "kendall": cov["kendall"],
        "mean_abs_delta": cov["mean_abs_delta"],
        "max_abs_delta": cov["max_abs_delta"],
        "score": "final_coverage",
        "delta_unit": "coverage points (percent)",
        "episode_mean_abs_delta": float(np.mean(paired)),
        "success": {k: suc[k] for k in ("spearman", "kendall", "mean_abs_delta", "max_abs_delta")},
        "spearman_interval": final_interval(recs),
        "by_horizon": by_horizon(recs, cfg.steps),
        "policies": {
            n: {
                "real": recs[n]["real"],
                "imagined": recs[n]["imagined"],
                "abs_delta": cov["abs_delta"][n],
                "success_abs_delta": suc["abs_delta"][n],
                "block_not_found": recs[n]["imagined"].get("block_not_found"),
                "videos": recs[n].get("videos", []),
                "seconds": recs[n]["seconds"],
            }
            for n in names
        },
        "settings": asdict(cfg),
        "imagined_score": kind,
        "notes": {}
        if world.heads["reward"]
        else {"imagined.return": NO_RETURN.format(why=world.no_head("reward"))},
        "heads": world.heads,
        "agent_position_inside_model": "proprio head" if uses_head(world, cfg) else "detector",
        "checkpoint": str(world.checkpoint),
        "data": str(world.data),
        "image_size": world.image_size,
        # the episodes' compute (cached parts included) and this invocation's wall time
        "seconds": round(sum(sum(recs[n]["seconds"].values()) for n in names), 1),
        "wall_seconds": round(time.time() - t0, 1),
    }
    write_report(out, result)
    return result
