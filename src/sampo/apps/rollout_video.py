"""``sampo rollout``: an imagined episode beside the real one, as a video and a PNG strip.

From ``context`` real frames of an episode (starting at ``start``), the world model imagines the
rest of the episode under its true actions (Algorithm 2, one batched rollout through the key/value
cache), or under actions read from a file (``.npy`` of shape (K, A), or ``.json``: a list of K
lists, or ``{"actions": [...]}``), in the dataset's raw units (clipped to its bounds, as the
environments do). Every frame of the video shows the real frame and the imagined one side by side,
with the frame index and the per-frame PSNR of the imagined frame against the real one drawn on;
the strip shows ``strip`` frames spread over the rollout, real above imagined. An action-free
(video) model imagines the rest of the episode from the context alone.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sampo.apps.annotate import panel, side_by_side, stack
from sampo.core.io import atomic_write_bytes
from sampo.core.media import save_video
from sampo.world.config import check_ode_steps


@dataclass
class RolloutVideoConfig:
    episode: int = 0
    start: int = 0  # first context frame
    steps: int | None = None  # imagined frames (default: to the episode's end, or the file's)
    context: int = 2
    seed: int = 0
    ode_steps: list[int] = field(default_factory=list)  # per scale; empty: the model's
    dtype: str | None = None  # auto | float32 | bfloat16; None: the model's
    scale: int = 4  # enlargement of the 64-px frames
    strip: int = 8  # frames in the PNG strip
    inference: list[str] = field(default_factory=list)  # model.KEY=VALUE, as sampo eval's


def read_actions(path: str | Path, action_dim: int) -> np.ndarray:
    """Raw actions ``(K, A)`` from a ``.npy`` or ``.json`` file; errors name the file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: actions file not found")
    try:
        if path.suffix == ".npy":
            a = np.load(path, allow_pickle=False)
        elif path.suffix == ".json":
            d = json.loads(path.read_text())
            a = np.asarray(d["actions"] if isinstance(d, dict) else d, dtype=np.float64)
        else:
            raise ValueError(f"{path}: actions file must be .npy or .json")
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: unreadable actions ({exc})") from None
    if not np.issubdtype(np.asarray(a).dtype, np.number) or np.asarray(a).dtype == bool:
        raise ValueError(f"{path}: actions must be numbers, got dtype {np.asarray(a).dtype}")
    a = np.asarray(a, dtype=np.float32)
    if a.ndim != 2 or a.shape[1] != action_dim or len(a) == 0:
        raise ValueError(f"{path}: actions must have shape (K, {action_dim}), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{path}: actions hold NaN or inf")
    return a


def rollout_video(checkpoint, data, out, cfg: RolloutVideoConfig | None = None,
                  actions_file=None) -> dict:  # fmt: skip
    """Write ``out`` (.mp4; .gif where PyAV cannot encode H.264) and ``out`` with suffix ``.png``;
    returns the summary (paths, per-frame PSNR, clipped actions)."""
    from sampo.control.world_spec import load_world
    from sampo.data.actions import ActionNormalizer
    from sampo.data.store import EpisodeStore
    from sampo.metrics.frames import psnr
    from sampo.tokenizer.frames import check_store_fits
    from sampo.world.training_data import action_meta

    cfg = cfg or RolloutVideoConfig()
    store = EpisodeStore.open(data)
    meta = store.meta
    model, tok = load_world(checkpoint, inference=cfg.inference)
    check_store_fits(tok, store)
    free = not model.cfg.action_conditioned  # a video model: imagines without actions
    if free and actions_file is not None:
        raise ValueError(f"--actions: {checkpoint} is an action-free model; it takes no actions")
    if not free and (meta.action_free or meta.action_dim != model.cfg.action_dim):
        raise ValueError(
            f"{store.root}: the dataset's actions ({meta.action_dim}) do not fit the model's "
            f"action_dim={model.cfg.action_dim}"
        )
    try:
        ep = store.episode(cfg.episode)
    except KeyError:
        raise ValueError(f"--episode: {store.root} has no episode {cfg.episode}") from None
    tc, length = cfg.context, len(ep)
    if not 1 <= tc <= length - 1:
        raise ValueError(f"--context: must be in 1 .. {length - 1} for episode {cfg.episode} "
                         f"of {length} frames, got {tc}")  # fmt: skip
    check_ode_steps(cfg.ode_steps, model.cfg)
    # a start leaves its context frames and, without --actions, a recorded action to follow
    last = length - tc - (actions_file is None)
    if not 0 <= cfg.start <= last:
        raise ValueError(
            f"--start: must be in 0 .. {last} for episode {cfg.episode} of {length} frames with "
            f"{tc} context frames, got {cfg.start}"
        )
    ctx_frames = np.array(ep.frames[cfg.start : cfg.start + tc])
    first = cfg.start + tc - 1  # index of the action out of the last context frame
    if free:
        available = length - tc - cfg.start  # the real frames after the context
        steps = available if cfg.steps is None else cfg.steps
        if not 1 <= steps <= available:
            raise ValueError(f"--steps: must be in 1 .. {available} here, got {steps}")
        clipped, plan, ctx_acts = 0, None, None
    else:
        if ep.actions is None:
            raise ValueError(f"{store.root}: episode {cfg.episode} has no actions")
        true_acts = np.asarray(ep.actions, dtype=np.float32)
        if actions_file is None:
            plan = true_acts[first:]
        else:
            plan = read_actions(actions_file, meta.action_dim)
        steps = len(plan) if cfg.steps is None else cfg.steps
        if not 1 <= steps <= len(plan):
            raise ValueError(f"--steps: must be in 1 .. {len(plan)} here, got {steps}")
        plan = plan[:steps]
        bounds = action_meta(model, meta, store.root / "meta.json")  # the model's training ones
        lo = np.asarray(bounds.action_low, np.float32)
        hi = np.asarray(bounds.action_high, np.float32)
        clipped = int(np.any((plan < lo) | (plan > hi), axis=1).sum())
        norm = ActionNormalizer.from_meta(bounds)
        plan = torch.from_numpy(norm.center(np.clip(plan, lo, hi)))[None]
        ctx_acts = torch.from_numpy(norm.center(true_acts[cfg.start : first]))[None]
    res = model.rollout(
        ctx_frames[None], plan, horizon=steps if free else None,
        context_actions=ctx_acts if tc > 1 else None, tokenizer=tok, seed=cfg.seed,
        steps=list(cfg.ode_steps) or None, dtype=cfg.dtype,
    )  # fmt: skip
    imagined = res.frames[0].clamp(0, 1)  # (K, 3, H, W)
    pred_u8 = (imagined * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()
    real = np.array(ep.frames[cfg.start + tc : cfg.start + tc + steps])  # a copy; may be shorter
    db = psnr(imagined[: len(real)], torch.from_numpy(real).permute(0, 3, 1, 2)).tolist()
    blank = np.zeros_like(ctx_frames[0])
    video = []
    for i in range(tc + steps):
        t = cfg.start + i
        if i < tc:
            left, right = ctx_frames[i], ctx_frames[i]
            note = "context"
        else:
            k = i - tc
            left = real[k] if k < len(real) else blank
            right = pred_u8[k]
            note = f"PSNR {db[k]:.1f} dB" if k < len(db) else "no real frame"
        video.append(side_by_side([panel(left, f"real  t={t}", cfg.scale),
                                   panel(right, f"imagined  t={t}", cfg.scale, note)]))  # fmt: skip
    out = Path(out)
    fps = float(meta.fps or 10.0)
    video_path = save_video(np.stack(video), out, fps=fps)
    picks = np.unique(np.linspace(0, steps - 1, min(cfg.strip, steps)).round().astype(int))
    rows = [
        side_by_side([panel(real[k] if k < len(real) else blank, f"real t={cfg.start + tc + k}",
                            cfg.scale) for k in picks]),
        side_by_side([panel(pred_u8[k], "imagined", cfg.scale,
                            f"{db[k]:.1f} dB" if k < len(db) else "") for k in picks]),
    ]  # fmt: skip
    strip_path = out.with_suffix(".png")
    from io import BytesIO

    from PIL import Image

    buf = BytesIO()
    Image.fromarray(stack(rows)).save(buf, format="PNG")
    atomic_write_bytes(strip_path, buf.getvalue())
    return {
        "video": str(video_path),
        "strip": str(strip_path),
        "episode": cfg.episode,
        "start": cfg.start,
        "steps": steps,
        "actions": "none (action-free model)"
        if free
        else ("episode" if actions_file is None else str(actions_file)),
        "clipped_actions": clipped,
        "psnr": [round(x, 3) for x in db],
        "mean_psnr": float(np.mean(db)) if db else None,
    }
