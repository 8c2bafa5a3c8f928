"""Small PushT clips made with gym-pusht, and a stand-in tokenizer, for the world-model tests.

The stand-in tokenizer has the duck-typed interface the world model expects from
``sampo.tokenizer``: ``encode(uint8 (N, 64, 64, 3)) -> f0 (N, 12, 8, 8)`` normalised per
channel (4x4 average pooling to 16x16, then 2x2 space-to-depth), ``decode(f0) -> (N, 3, 64, 64)``
in [0, 1] (the inverse, nearest upsampling), and ``scales``.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

MAX_COMMAND = 100.0  # simulator pixels per axis; the centred action is delta / MAX_COMMAND


class PoolTokenizer:
    scales = (1, 2, 4, 8)

    def __init__(self) -> None:
        self.mean = torch.zeros(12, 1, 1)
        self.std = torch.ones(12, 1, 1)

    def _raw(self, frames) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(frames)).float().permute(0, 3, 1, 2) / 255.0
        return F.pixel_unshuffle(F.avg_pool2d(x, 4), 2)  # (N, 12, 8, 8)

    def fit(self, frames) -> PoolTokenizer:
        raw = self._raw(frames)
        self.mean = raw.mean((0, 2, 3)).view(-1, 1, 1)
        self.std = raw.std((0, 2, 3)).clamp_min(1e-3).view(-1, 1, 1)
        return self

    def encode(self, frames) -> torch.Tensor:
        return (self._raw(frames) - self.mean) / self.std

    def decode(self, f0: torch.Tensor) -> torch.Tensor:
        x = F.pixel_shuffle(f0.float() * self.std + self.mean, 2)
        return F.interpolate(x, scale_factor=4, mode="nearest").clamp(0, 1)


def pusht_clips(n_clips: int, frames: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``frames uint8 (n, T, 64, 64, 3)`` and centred actions ``(n, T-1, 2)`` in [-1, 1]: the
    agent is sent to random displacements (a_t = target - agent, divided by MAX_COMMAND)."""
    import gym_pusht  # noqa: F401  (registers the environment)
    import gymnasium as gym

    env = gym.make(
        "gym_pusht/PushT-v0",
        obs_type="pixels_agent_pos",
        render_mode="rgb_array",
        observation_width=64,
        observation_height=64,
    )
    rng = np.random.default_rng(seed)
    all_frames, all_actions = [], []
    for c in range(n_clips):
        obs, _ = env.reset(seed=seed * 1000 + c)
        u = env.unwrapped
        fr, ac = [obs["pixels"]], []
        for _ in range(frames - 1):
            agent = np.asarray(u.agent.position, dtype=np.float64)
            delta = rng.uniform(-MAX_COMMAND, MAX_COMMAND, size=2)
            target = np.clip(agent + delta, 0.0, 512.0)
            obs, *_ = u.step(target)
            fr.append(obs["pixels"])
            ac.append((target - agent) / MAX_COMMAND)
        all_frames.append(np.stack(fr))
        all_actions.append(np.stack(ac))
    env.close()
    return np.stack(all_frames).astype(np.uint8), np.stack(all_actions).astype(np.float32)
