"""Scoring candidate action sequences with the world model, for MPC (:mod:`sampo.control.mpc`).

``set_context`` encodes the recent real frames once per decision; each call then rolls ALL N
candidate sequences out in one batched latent rollout (Algorithm 2 with the context shared by
the candidates and common sampling noise, so candidates differ only by their actions) and scores
them without decoding a frame:

- ``objective="reward"``: the reward head's discounted return, eq. 27;
- ``objective="goal"``: minus the mean squared distance between the last predicted base latent
  f^0 (which holds every scale, eq. 3) and the goal image's;
- ``objective="frames"``: ``frame_score(frames, rewards)`` of the decoded LAST predicted frame
  of every candidate (only that one is decoded, in one batch) and the reward head's reward at
  that step (None without a reward head), e.g. the shaped PushT score read by the detector
  (:class:`sampo.control.pusht_score.FrameScore`).
"""

from __future__ import annotations

import numpy as np
import torch

from sampo.data.actions import ActionNormalizer
from sampo.tokenizer.autoencoder import to_uint8
from sampo.world.rollout import checked_steps, encode_context

OBJECTIVES = ("reward", "goal", "frames")


class WorldModelScorer:
    """``score(actions (N, H, A) raw) -> (N,)``, higher is better (see the module doc).

    ``steps``: ODE steps per scale of the planning rollouts (fewer than the model's is the main
    lever on the cost of a decision); ``max_batch``: candidates per rollout call (None: all)."""

    def __init__(self, model, tokenizer, normalizer: ActionNormalizer, objective: str = "reward",
                 gamma: float = 1.0, goal=None, steps=None, seed: int = 0,
                 max_batch: int | None = None, dtype: str | None = None,
                 frame_score=None) -> None:  # fmt: skip
        if objective not in OBJECTIVES:
            raise ValueError(f"objective: must be one of {'|'.join(OBJECTIVES)}, got {objective!r}")
        if not model.cfg.action_conditioned:
            raise ValueError("model: action-free world model: it cannot score action sequences")
        if objective == "reward" and model.heads.reward is None:
            raise ValueError(
                "objective=reward needs a reward head (model.reward_head=true); use objective=goal"
            )
        if objective == "frames" and not callable(frame_score):
            raise ValueError("objective=frames needs frame_score(frames, rewards) -> (N,)")
        steps = checked_steps(steps, model.cfg)  # before any call
        self.model, self.tokenizer, self.normalizer = model.eval(), tokenizer, normalizer
        self.frame_score = frame_score
        self.objective, self.gamma, self.steps, self.seed = objective, float(gamma), steps, seed
        self.max_batch, self.dtype = max_batch, dtype
        self._ctx: list[torch.Tensor] | None = None
        self._ctx_actions: torch.Tensor | None = None
        self._goal: torch.Tensor | None = None
        self.calls = 0
        if goal is not None:
            self.set_goal(goal)

    def set_goal(self, frame) -> None:
        """The goal image ``uint8 (H, W, 3)``."""
        f = np.asarray(frame)
        if f.dtype != np.uint8 or f.ndim != 3:
            raise ValueError(f"goal: expected a uint8 frame (H, W, 3), got {f.dtype} {f.shape}")
        self._goal = encode_context(self.model, f[None, None], self.tokenizer)[-1][0, 0]

    def set_context(self, frames, actions=None) -> None:
        """The recent real frames ``uint8 (T, H, W, 3)`` and the raw actions between them."""
        frames = np.asarray(frames)
        if frames.dtype != np.uint8 or frames.ndim != 4:
            raise ValueError(
                f"context: expected uint8 frames (T, H, W, 3), got {frames.dtype} {frames.shape}"
            )
        self._ctx = encode_context(self.model, frames[None], self.tokenizer)
        t = frames.shape[0]
        self._ctx_actions = None
        if t > 1:
            acts = np.asarray(actions, np.float32)
            want = (t - 1, self.model.cfg.action_dim)
            if acts.shape != want:
                raise ValueError(
                    f"context actions: {t} frames need the {t - 1} raw actions between them, "
                    f"shape {want}; got {acts.shape}"
                )
            self._ctx_actions = torch.from_numpy(self.normalizer.center(acts))[None]

    @torch.no_grad()
    def __call__(self, actions) -> np.ndarray:
        if self._ctx is None:
            raise RuntimeError("WorldModelScorer: call set_context() first")
        if self.objective == "goal" and self._goal is None:
            raise RuntimeError("WorldModelScorer: objective=goal needs set_goal()")
        acts = np.asarray(actions, np.float32)
        a_dim = self.model.cfg.action_dim
        if acts.ndim != 3 or acts.shape[0] < 1 or acts.shape[1] < 1 or acts.shape[2] != a_dim:
            raise ValueError(f"actions: expected (N >= 1, H >= 1, A={a_dim}), got {acts.shape}")
        centred = torch.from_numpy(self.normalizer.center(acts))
        n = centred.shape[0]
        size = self.max_batch or n
        out = [self._score(centred[i : i + size]) for i in range(0, n, size)]
        self.calls += 1
        return np.concatenate(out)

    def _score(self, centred: torch.Tensor) -> np.ndarray:
        res = self.model.rollout(  # SAMPO++'s Algorithm 2, or SAMPO's (model.family=sampo)
            self._ctx, centred, context_actions=self._ctx_actions,
            steps=self.steps, seed=self.seed, shared_noise=True, decode=False, dtype=self.dtype,
        )  # fmt: skip
        if self.objective == "reward":
            disc = self.gamma ** torch.arange(res.rewards.shape[1], dtype=torch.float32)
            return (res.rewards.float() * disc).sum(1).cpu().numpy()
        last = res.latents[-1][:, -1].float()
        if self.objective == "frames":
            frames = to_uint8(torch.as_tensor(self.tokenizer.decode(last)))
            rewards = None if res.rewards is None else res.rewards[:, -1].float().cpu().numpy()
            return np.asarray(self.frame_score(frames, rewards), dtype=np.float64)
        return -((last - self._goal.to(last)) ** 2).mean(dim=(1, 2, 3)).cpu().numpy()
