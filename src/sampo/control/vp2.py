"""A VP² predictor adapter: the world model behind the VP² benchmark's video-prediction interface
(paper Table IV), so it plugs into that benchmark's planners where the benchmark is installed.

VP²'s MPC queries a model with ``model(batch)`` where ``batch["video"]`` is float
``(N, n_ctx, H, W, C)`` in [0, 1] and ``batch["actions"]`` is ``(N, n_ctx - 1 + horizon, A)``
(the actions between the context frames, then the planned ones), and reads the prediction of its
``base_prediction_modality`` from the returned dict: here ``{"rgb": float (N, horizon, H, W, C)
in [0, 1]}``. The model also exposes ``num_context``. Either family of world model works: the
rollout is the model's own (``model.rollout``: SAMPO++'s Algorithm 2 or the conference model's).
"""

from __future__ import annotations

import numpy as np
import torch

from sampo.data.actions import ActionNormalizer
from sampo.world.rollout import checked_steps


class VP2Predictor:
    """``normalizer``: maps the benchmark's raw actions to the model's centred ones (None: they
    are centred already). ``steps``: ODE steps per scale; ``seed``: the sampling noise of every
    call; ``max_batch``: sequences per rollout call (None: all)."""

    base_prediction_modality = "rgb"

    def __init__(self, model, tokenizer, normalizer: ActionNormalizer | None = None,
                 num_context: int = 2, steps=None, seed: int = 0,
                 max_batch: int | None = None) -> None:  # fmt: skip
        if not model.cfg.action_conditioned:
            raise ValueError("model: action-free world model: VP² plans over actions")
        if num_context < 1:
            raise ValueError(f"num_context: must be >= 1, got {num_context}")
        steps = checked_steps(steps, model.cfg)  # before any call
        self.model, self.tokenizer, self.normalizer = model.eval(), tokenizer, normalizer
        self.num_context, self.steps, self.seed, self.max_batch = (
            num_context,
            steps,
            seed,
            max_batch,
        )

    def _centre(self, actions: np.ndarray) -> torch.Tensor:
        a = actions if self.normalizer is None else self.normalizer.center(actions)
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))

    def __call__(self, batch: dict) -> dict:
        if "video" not in batch or "actions" not in batch:
            raise ValueError(f"batch: needs 'video' and 'actions', has {sorted(batch)}")
        given = np.asarray(batch["video"])
        video = given.astype(np.float32)
        actions = np.asarray(batch["actions"], dtype=np.float32)
        if video.ndim != 5 or video.shape[-1] != 3:
            raise ValueError(f"batch['video']: expected (N, n_ctx, H, W, 3), got {video.shape}")
        n, t = video.shape[:2]
        if t < self.num_context:
            raise ValueError(
                f"batch['video']: {t} frames, fewer than num_context={self.num_context}"
            )
        if not np.isfinite(video).all() or video.min() < 0 or video.max() > 1:
            top = float(np.nanmax(video)) if np.isfinite(video).any() else float("nan")
            raise ValueError(
                f"batch['video']: values must be finite and in [0, 1] (VP²'s float video), got "
                f"{given.dtype} with maximum {top:g}"
                + ("; divide uint8 frames by 255" if top > 1 else "")
            )
        a_dim = self.model.cfg.action_dim
        fits = actions.ndim == 3 and actions.shape[0] == n and actions.shape[1] >= t
        if not fits or actions.shape[2] != a_dim:
            raise ValueError(
                f"batch['actions']: expected (N={n}, n_ctx - 1 + horizon >= {t}, A={a_dim}), "
                f"got {actions.shape}"
            )
        if not np.isfinite(actions).all():
            raise ValueError("batch['actions']: holds NaN or inf")
        c = self.num_context
        frames = np.rint(video[:, t - c :] * 255.0).astype(np.uint8)  # (N, c, H, W, 3)
        ctx_actions = self._centre(actions[:, t - c : t - 1])  # the c - 1 between the used frames
        plan = self._centre(actions[:, t - 1 :])  # (N, horizon, A)
        size = self.max_batch or n
        out = []
        for i in range(0, n, size):
            res = self.model.rollout(  # Algorithm 2 of SAMPO++, or SAMPO's (model.family)
                frames[i : i + size], plan[i : i + size],
                context_actions=ctx_actions[i : i + size] if c > 1 else None,
                tokenizer=self.tokenizer, steps=self.steps, seed=self.seed,
            )  # fmt: skip
            out.append(res.frames.permute(0, 1, 3, 4, 2).cpu().numpy())
        return {"rgb": np.concatenate(out).astype(np.float32)}
