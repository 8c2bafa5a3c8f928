"""PushT, the built-in default dataset: episodes collected from the real ``gym-pusht`` simulator.

Stored action (next-state convention): ``a_t = target_t - agent_t``, the displacement from the
agent's position to the PD target sent at step t, in simulator pixels; zero means "hold still", so
the no-op a_∅ = 0 is explicit. The absolute command sent to the simulator is kept beside it as
``actions_raw``. Per step the store also keeps the reward (coverage-based, gym-pusht's), the
success flag, and per frame the agent position (``state``) and the block pose (extra
``block_pose``); the behaviour policy of each step is in the extra ``policy`` (index into
:data:`sampo.data.pusht_policies.POLICIES`).

Each episode is seeded from (seed, episode index) alone, so a dataset is reproducible byte for
byte whatever the number of workers, and an interrupted collection resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import signal
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sampo.core import stop_request
from sampo.core.config import ConfigError
from sampo.core.io import atomic_write_json
from sampo.core.lock import locks_dir
from sampo.data.meta import DatasetMeta, EpisodeRecord
from sampo.data.pusht_policies import POLICIES, SceneState, block_centroid, make_policy
from sampo.data.splits import make_splits
from sampo.data.store import (
    EpisodeStore,
    clean_partial_episodes,
    episode_name,
    existing_store_complete,
    write_episode,
    write_meta,
)
from sampo.data.summary import dataset_summary

WORKSPACE = 512.0


@dataclass
class PolicyWeights:
    random: float = 0.3
    pusher: float = 0.35
    noisy_pusher: float = 0.2
    hold: float = 0.15
    reach: float = 0.0  # ours, see sampo.data.pusht_policies; 0 keeps older datasets' draws


@dataclass
class CollectConfig:
    episodes: int = 200
    steps: int = 100  # actions per episode; an episode has steps + 1 frames
    seed: int = 0
    image_size: int = 64
    max_command: float = 100.0  # bound of |a_t| per axis, simulator pixels
    workers: int = 2  # 0 collects in this process
    segment_min: int = 8
    segment_max: int = 30
    # std (simulator pixels) of the hold policy's command jitter: a real controller's command is
    # never exactly zero; at 0.5 px nearly all hold steps stay within the near-null tolerance
    # (noop_tolerance 0.02 of the normalised range = 2 px)
    hold_jitter: float = 0.5
    weights: PolicyWeights = field(default_factory=PolicyWeights)
    val_fraction: float = 0.1
    test_fraction: float = 0.1

    def validate(self) -> None:
        if self.seed < 0:
            raise ConfigError(f"seed: must be >= 0, got {self.seed}")
        if self.episodes < 1 or self.steps < 1:
            raise ConfigError("episodes and steps must be >= 1")
        if self.image_size < 8:
            raise ConfigError(f"image_size must be >= 8, got {self.image_size}")
        if not self.max_command > 0:
            raise ConfigError(
                f"max_command: must be > 0 (simulator pixels), got {self.max_command}"
            )
        if not 1 <= self.segment_min <= self.segment_max:
            raise ConfigError("need 1 <= segment_min <= segment_max")
        w = asdict(self.weights)
        if any(v < 0 for v in w.values()) or sum(w.values()) <= 0:
            raise ConfigError(f"weights must be >= 0 with a positive sum, got {w}")
        if self.hold_jitter < 0:
            raise ConfigError(f"hold_jitter must be >= 0, got {self.hold_jitter}")
        if self.workers < 0:
            raise ConfigError("workers must be >= 0")


_ENV = None


def _env(image_size: int):
    global _ENV
    if _ENV is None or _ENV[0] != image_size:
        import gym_pusht  # noqa: F401  (registers the environment)
        import gymnasium as gym

        env = gym.make(
            "gym_pusht/PushT-v0",
            obs_type="pixels_agent_pos",
            render_mode="rgb_array",
            observation_width=image_size,
            observation_height=image_size,
        )
        _ENV = (image_size, env)
    return _ENV[1]


def _scene(env) -> SceneState:
    u = env.unwrapped
    pose = np.array([*u.block.position, u.block.angle])
    return SceneState(
        agent=np.array(u.agent.position, dtype=np.float64),
        block=block_centroid(pose),
        goal=block_centroid(np.asarray(u.goal_pose, dtype=np.float64)),
    )


def rollout_episode(cfg: CollectConfig, index: int) -> dict[str, np.ndarray]:
    """Run one episode in gym-pusht; deterministic in (cfg.seed, index)."""
    ss = np.random.SeedSequence([cfg.seed, index])
    env_seed, policy_seed = (int(x) for x in ss.generate_state(2))
    rng = np.random.default_rng(policy_seed)
    env = _env(cfg.image_size)
    obs, info = env.reset(seed=env_seed)
    u = env.unwrapped
    names = list(POLICIES)
    w = np.array([getattr(cfg.weights, n) for n in names], dtype=np.float64)
    w = w / w.sum()
    frames, agent, block_pose = [obs["pixels"]], [obs["agent_pos"]], [info["block_pose"]]
    actions, raw, rewards, success, policy_ids, contacts = [], [], [], [], [], []
    left, policy, pid = 0, None, 0
    for _ in range(cfg.steps):
        if left == 0:
            pid = int(rng.choice(len(names), p=w))
            policy = make_policy(names[pid], rng, cfg.hold_jitter)
            left = int(rng.integers(cfg.segment_min, cfg.segment_max + 1))
        left -= 1
        scene = _scene(env)
        cmd = np.clip(policy(scene), -cfg.max_command, cfg.max_command)
        target = np.clip(scene.agent + cmd, 0.0, WORKSPACE)
        obs, reward, _term, _trunc, info = u.step(target)
        stop_request.raise_if_requested()  # a signal pymunk's render callback swallowed
        frames.append(obs["pixels"])
        agent.append(obs["agent_pos"])
        block_pose.append(info["block_pose"])
        actions.append(target - scene.agent)
        raw.append(target)
        rewards.append(reward)
        success.append(info["is_success"])
        policy_ids.append(pid)
        contacts.append(info["n_contacts"])
    return {
        "frames": np.stack(frames).astype(np.uint8),
        "actions": np.asarray(actions, dtype=np.float32),
        "actions_raw": np.asarray(raw, dtype=np.float32),
        "rewards": np.asarray(rewards, dtype=np.float32),
        "success": np.asarray(success, dtype=bool),
        "state": np.asarray(agent, dtype=np.float32),
        "block_pose": np.asarray(block_pose, dtype=np.float32),
        "policy": np.asarray(policy_ids, dtype=np.int8),
        "contacts": np.asarray(contacts, dtype=np.int16),
    }


@contextlib.contextmanager
def _children_ignore_sigint():
    """Processes started inside ignore SIGINT from their first instruction (an ignored signal
    stays ignored through exec, and Python then installs no handler): the terminal sends Ctrl-C
    to the whole process group, and a collection worker's KeyboardInterrupt, even one still
    starting up, would print its traceback (careless report C8). This process ignores it only
    while the pool starts."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:  # None: a handler set outside Python; Python's own is the nearest
        signal.signal(signal.SIGINT, signal.default_int_handler if before is None else before)


def _collect_one(job: tuple[CollectConfig, int, str]) -> int:
    cfg, index, out = job
    ep = rollout_episode(cfg, index)
    frames, actions = ep.pop("frames"), ep.pop("actions")
    write_episode(out, index, frames, actions, instruction="push the T block onto the goal", **ep)
    return index


def _settings(cfg: CollectConfig) -> dict[str, Any]:
    d = asdict(cfg)
    d.pop("workers")
    if not d["weights"]["reach"]:  # a dataset from before the reach policy keeps its settings
        d["weights"].pop("reach")
    return d


def _base_meta(cfg: CollectConfig) -> DatasetMeta:
    import gym_pusht

    version = getattr(gym_pusht, "__version__", None) or _dist_version("gym-pusht")
    m = cfg.max_command
    return DatasetMeta(
        fps=10.0,
        image_shape=(cfg.image_size, cfg.image_size, 3),
        action_dim=2,
        action_names=["dx", "dy"],
        action_low=[-m, -m],
        action_high=[m, m],
        noop_action=[0.0, 0.0],
        noop_source="explicit",
        noop_tolerance=0.02,
        complete=False,
        source=f"gym-pusht {version}",
        fields=["rewards", "success", "state", "actions_raw"],
        info={"collect": _settings(cfg), "policies": list(POLICIES)},
    )


def _dist_version(name: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


@locks_dir("out", "sampo collect")
def collect_pusht(
    out: str | Path, cfg: CollectConfig | None = None, progress: bool = True
) -> dict[str, Any]:
    """Collect ``cfg.episodes`` PushT episodes into the store at ``out``; returns the summary.

    Rerunning with the same settings resumes an interrupted collection (finished episodes are
    kept) or returns at once when the dataset is already complete.
    """
    cfg = cfg or CollectConfig()
    cfg.validate()
    out = Path(out)
    t0 = time.time()
    other = "a dataset with other collection settings"
    more = ("; to add episodes, collect them into another --out with another --seed and join the "
            "stores with scripts/merge_stores.py")  # fmt: skip
    if existing_store_complete(out, "collect", _settings(cfg), other, hint=more):
        return dataset_summary(EpisodeStore.open(out))
    meta = _base_meta(cfg)
    write_meta(out, meta)
    clean_partial_episodes(out)
    done = {
        i
        for i in range(cfg.episodes)
        if (out / "episodes" / episode_name(i) / "episode.json").exists()
    }
    todo = [(cfg, i, str(out)) for i in range(cfg.episodes) if i not in done]
    bar = tqdm(
        total=cfg.episodes, initial=len(done), desc="collect pusht", unit="ep", disable=not progress
    )
    if cfg.workers == 0 or len(todo) <= 1:
        for job in todo:
            _collect_one(job)
            bar.update(1)
    else:
        # the workers leave Ctrl-C to this process, which stops them (the pool's exit
        # terminates them) and reports it in one line; a half-written episode is cleaned up
        # on the rerun (clean_partial_episodes above)
        with _children_ignore_sigint():
            pool = mp.get_context("spawn").Pool(min(cfg.workers, len(todo)))
        with pool:
            for _ in pool.imap_unordered(_collect_one, todo):
                bar.update(1)
    bar.close()
    finalize_store(out, meta, cfg.val_fraction, cfg.test_fraction, cfg.seed)
    summary = dataset_summary(EpisodeStore.open(out))
    summary["collect_seconds"] = round(time.time() - t0, 2)
    atomic_write_json(out / "summary.json", summary)
    return summary


def finalize_store(
    out: Path, meta: DatasetMeta, val_fraction: float, test_fraction: float, seed: int
) -> DatasetMeta:
    """Index the written episodes, compute action statistics and splits, mark the store complete."""
    partial = EpisodeStore(out, meta, {})
    records = []
    for folder in sorted((out / "episodes").iterdir()):
        if folder.name.startswith(".") or not (folder / "episode.json").exists():
            continue
        info = json.loads((folder / "episode.json").read_text())
        records.append(EpisodeRecord(index=info["index"], length=info["length"], name=folder.name))
    meta.episodes = records
    if meta.action_dim:
        acts = np.concatenate([np.asarray(partial._load(r).actions) for r in records], axis=0)
        meta.action_mean = [float(x) for x in acts.mean(0)]
        meta.action_std = [float(x) for x in acts.std(0)]
    meta.splits = make_splits([r.index for r in records], val_fraction, test_fraction, seed)
    meta.complete = True
    write_meta(out, meta)
    return meta
