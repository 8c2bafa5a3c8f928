"""Periodic checks of ``sampo train`` on held-out windows: does the model follow the actions?

``WorldEval`` holds a fixed set of held-out windows (``context`` real frames, then one step, or
``horizon`` steps for the sample videos) and gives the engine two callbacks:

- ``eval_fn``: one-step prediction quality and action sensitivity, cheap enough to run every few
  hundred steps. ``val_psnr`` is the PSNR of the decoded one-step prediction against the real
  next frame, ``val_copy_last_psnr`` the PSNR of the last real context frame against it (the
  copy-last-frame baseline), ``val_copy_last_decoded_psnr`` the same baseline through the
  tokenizer (the decoded last context latent) and ``val_tokenizer_psnr`` the decoded true next
  latent (the tokenizer's ceiling); ``val_latent_rmse`` / ``val_copy_last_rmse`` the one-step
  and copy-last errors in latent space (the full pyramid). Copy-last is exact, and capped at
  ``frames.PSNR_CAP_DB`` = 100 dB, on windows in which nothing moves, so they dominate its mean:
  ``val_psnr_moving`` / ``val_copy_last_psnr_moving`` repeat the comparison on the windows whose
  next frame differs from the last context frame (``val_moving_frac`` of them).
  ``val_psnr_anchored`` (and ``_moving``) score the context-anchored prediction
  (``sampo.metrics.frames.anchored``: the predicted change from the decoded last context
  latent, added to the real last frame), under which predicting "no change" is exactly the
  copy-last baseline. ``val_cf_acc`` is CF Acc (paper
  eq. 30-31) on chunks of ``cf_chunk`` actions (1 by default, as eq. 30): the factual chunk
  against the chunk of a distant held-out window under the same history and sampling noise,
  compared at the chunk's last frame, pairs with
  ``||a - ã||_2 <= cf_delta_a`` left out, ties counted 1/2. The full protocol of ``sampo eval``
  is richer; this is the training-time signal.
- ``sample_fn``: a few ``horizon``-step rollouts under the true actions, decoded and saved as a
  video (ground truth above, prediction below) in the run's ``samples/step_XXXXXXX``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from sampo.core.indexing import spread
from sampo.core.media import save_video
from sampo.data.state import StateNormalizer
from sampo.data.store import EpisodeStore
from sampo.data.windows import WindowDataset
from sampo.metrics.frames import anchored, psnr
from sampo.metrics.world import counterfactual_accuracy, pyramid_rms
from sampo.tokenizer.pyramid import build_pyramid
from sampo.world.train import window_latents


def _stack(dataset: WindowDataset, ids: list[int]) -> dict[str, torch.Tensor]:
    items = [dataset[i] for i in ids]
    keys = [k for k in ("frames", "latents", "actions", "rewards", "success", "state")
            if k in items[0]]  # fmt: skip
    return {k: torch.stack([it[k] for it in items]) for k in keys}


class WorldEval:
    """Held-out windows of ``split`` and the engine callbacks built on them."""

    def __init__(
        self,
        store: EpisodeStore,
        tokenizer,
        split: str,
        context: int,
        horizon: int,
        clips: int = 32,
        sample_clips: int = 2,
        latents: Any | None = None,
        cf_chunk: int = 1,
        cf_delta_a: float = 0.1,
        seed: int = 0,
        state_norm: StateNormalizer | None = None,
    ):
        self.tokenizer, self.context, self.seed = tokenizer, context, seed
        self.state_norm = state_norm  # None: the train split's statistics, as training uses
        self.store = store
        self.cf_chunk, self.cf_delta_a = max(1, cf_chunk), cf_delta_a
        self.fps = float(store.meta.fps or 10.0)
        one = WindowDataset(store, split, context, self.cf_chunk, latents=latents)
        if len(one) == 0:
            n = context + self.cf_chunk
            raise ValueError(f"{store.root}: split {split!r} has no window of {n} frames")
        self.one = _stack(one, spread(list(range(len(one))), clips))
        longer = WindowDataset(store, split, context, horizon, latents=latents, load_frames=True)
        self.long = (
            _stack(longer, spread(list(range(len(longer))), sample_clips))
            if len(longer) and sample_clips > 0
            else None
        )

    # ------------------------------------------------------------------ helpers
    def _pyramid(self, model, batch: dict[str, torch.Tensor]) -> list[torch.Tensor]:
        f0 = window_latents(batch, self.tokenizer)
        dev = next(model.parameters()).device
        return [z.to(dev) for z in build_pyramid(f0, list(model.cfg.scales))]

    def _rollout(self, model, z: list[torch.Tensor], actions, steps: int, decode: bool):
        tc = self.context
        ctx = [s[:, :tc] for s in z]
        conditioned = model.cfg.action_conditioned and actions is not None
        out = model.rollout(
            ctx,
            actions[:, tc - 1 : tc - 1 + steps] if conditioned else None,
            horizon=None if conditioned else steps,
            context_actions=actions[:, : tc - 1] if conditioned and tc > 1 else None,
            tokenizer=self.tokenizer if decode else None,
            decode=decode,
            seed=self.seed,
        )
        return out

    def _decode(self, f0: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(self.tokenizer.decode(f0)).float().cpu()

    # ------------------------------------------------------------------ callbacks
    @torch.no_grad()
    def eval_fn(self, model, step: int) -> dict[str, float]:
        b = self.one
        z = self._pyramid(model, b)
        tc, chunk = self.context, self.cf_chunk
        actions = b.get("actions")
        out = self._rollout(model, z, actions, chunk, decode=True)
        truth = [s[:, tc : tc + chunk].float() for s in z]
        last = [s[:, tc - 1 : tc].float() for s in z]
        pred = [s.float() for s in out.latents]
        frames = b["frames"].permute(0, 1, 4, 2, 3).float() / 255.0  # (B, L, 3, H, W)
        target = frames[:, tc]
        first = [p[:, :1] for p in pred]
        pred_frames = out.frames[:, 0].float().cpu()
        last_frame, decoded_last = frames[:, tc - 1], self._decode(last[-1][:, 0])
        db = psnr(pred_frames, target)
        db_anchored = psnr(anchored(pred_frames, last_frame, decoded_last), target)
        db_copy = psnr(last_frame, target)
        moving = (last_frame != target).flatten(1).any(1)  # the next frame differs from the last
        metrics = {
            "val_psnr": float(db.mean()),
            "val_psnr_anchored": float(db_anchored.mean()),
            "val_copy_last_psnr": float(db_copy.mean()),
            "val_copy_last_decoded_psnr": float(psnr(decoded_last, target).mean()),
            "val_tokenizer_psnr": float(psnr(self._decode(truth[-1][:, 0]), target).mean()),
            "val_latent_rmse": float(pyramid_rms(first, [t[:, :1] for t in truth]).mean()),
            "val_copy_last_rmse": float(pyramid_rms(last, [t[:, :1] for t in truth]).mean()),
            "val_moving_frac": float(moving.float().mean()),
        }
        if moving.any():
            metrics["val_psnr_moving"] = float(db[moving].mean())
            metrics["val_psnr_anchored_moving"] = float(db_anchored[moving].mean())
            metrics["val_copy_last_psnr_moving"] = float(db_copy[moving].mean())
        metrics.update(self._head_errors(model, out, b))
        if model.cfg.action_conditioned and actions is not None and len(actions) > 1:
            fact = actions[:, tc - 1 : tc - 1 + chunk]
            # the chunk of the window half the set away: the windows are spread evenly over the
            # split, so it lies in another episode or far in time (the adjacent window often
            # repeats the factual chunk, as behaviour policies hold an action for many steps)
            neg = fact.roll(max(1, len(fact) // 2), dims=0)
            valid = (fact - neg).flatten(1).norm(dim=1) > self.cf_delta_a
            if valid.any():
                alt = actions.clone()
                alt[:, tc - 1 : tc - 1 + chunk] = neg
                out_neg = self._rollout(model, z, alt, chunk, decode=False)
                d_pos = pyramid_rms(pred, truth)[:, -1]
                d_neg = pyramid_rms([s.float() for s in out_neg.latents], truth)[:, -1]
                acc = counterfactual_accuracy(d_pos[valid].cpu(), d_neg[valid].cpu())
                if acc is not None:
                    metrics["val_cf_acc"] = acc
        return metrics

    def _head_errors(self, model, out, b: dict[str, torch.Tensor]) -> dict[str, float]:
        """Held-out errors of the task heads on the first predicted step (module doc)."""
        tc, m = self.context, {}
        if out.rewards is not None and "rewards" in b:
            r = b["rewards"][:, tc - 1].float()
            m["val_reward_mse"] = float(((out.rewards[:, 0].float().cpu() - r) ** 2).mean())
        if out.success is not None and "success" in b:
            y = b["success"][:, tc - 1].float()
            p = out.success[:, 0].float().cpu().clamp(1e-6, 1 - 1e-6)
            m["val_success_acc"] = float(((p >= 0.5).float() == y).float().mean())
            m["val_success_bce"] = float(torch.nn.functional.binary_cross_entropy(p, y))
        if (
            out.proprio is not None
            and "state" in b
            and b["state"].shape[-1] == out.proprio.shape[-1]
        ):
            if self.state_norm is None:
                self.state_norm = StateNormalizer.from_store(self.store, "train")
            q = self.state_norm.denormalize(out.proprio[:, 0].float().cpu())
            m["val_proprio_err"] = float((q - b["state"][:, tc].float()).norm(dim=-1).mean())
        return m

    @torch.no_grad()
    def sample_fn(self, model, step: int, out_dir: Path) -> None:
        if self.long is None:
            return
        b = self.long
        z = self._pyramid(model, b)
        steps = b["frames"].shape[1] - self.context
        out = self._rollout(model, z, b.get("actions"), steps, decode=True)
        real = b["frames"].float().numpy() / 255.0  # (B, L, H, W, 3)
        pred = out.frames.float().cpu().permute(0, 1, 3, 4, 2).numpy()  # (B, H, h, w, 3)
        pred = np.concatenate([real[:, : self.context], pred], axis=1)
        rows = [np.concatenate([r, p], axis=1) for r, p in zip(real, pred)]  # GT above, pred below
        save_video(np.concatenate(rows, axis=2), Path(out_dir) / "rollout", fps=self.fps)


def held_out_callbacks(store: EpisodeStore, tokenizer, data, d, seed: int, eval_fn, sample_fn,
                       latents: Any | None = None):  # fmt: skip
    """The ``eval_fn`` / ``sample_fn`` of a training run on the store at ``data`` with the data
    settings ``d`` (``DataConfig`` fields: eval_split, context, horizon, eval_clips, sample_clips,
    cf_chunk): those given, else :class:`WorldEval`'s on the ``d.eval_split`` episodes (none
    when ``d.eval_clips`` is 0 or the split is empty, which is said)."""
    if d.eval_clips > 0 and (eval_fn is None or sample_fn is None):
        if store.episode_ids(d.eval_split):
            checks = WorldEval(
                store, tokenizer, d.eval_split, d.context, d.horizon, clips=d.eval_clips,
                sample_clips=d.sample_clips, latents=latents, cf_chunk=d.cf_chunk, seed=seed,
            )  # fmt: skip
            eval_fn = eval_fn or checks.eval_fn
            sample_fn = sample_fn or (checks.sample_fn if d.sample_clips > 0 else None)
        else:
            print(f"[train] {data}: no {d.eval_split!r} episodes, so no held-out checks")
    return eval_fn, sample_fn
