"""The checks a shipped model's card reports (:mod:`sampo.apps.ship`): the tokenizer's PSNR, the
one-step checks of ``sampo train`` (CF Acc, one-step PSNR) and 8-step rollout PSNR on the test
split, and the fewest ODE steps per scale that lose nothing measurable (``sampo play``'s
default)."""

from __future__ import annotations

import numpy as np
import torch

ODE_CANDIDATES = [[4, 4, 3, 3], [2, 2, 2, 2]]
ODE_TOLERANCE = (1.0, 0.1)  # CF Acc points, one-step PSNR dB


def tokenizer_psnr(tokenizer, frames: np.ndarray, batch: int = 128) -> float:
    """Mean PSNR (dB) of ``frames`` (N, H, W, 3) uint8 through encode -> decode."""
    from sampo.metrics.frames import psnr

    vals = []
    with torch.no_grad():
        for i in range(0, len(frames), batch):
            x = torch.from_numpy(frames[i : i + batch])
            rec = torch.as_tensor(tokenizer.decode(tokenizer.encode(x))).float()
            vals.append(psnr(rec, x.permute(0, 3, 1, 2)))
    return float(torch.cat(vals).mean())


def one_step(store, model, tokenizer, context: int, cf_chunk: int, clips: int) -> dict:
    """``sampo train``'s one-step checks on the test split (CF Acc, one-step PSNR)."""
    from sampo.world.checks import WorldEval

    checks = WorldEval(store, tokenizer, "test", context, 1, clips=clips, cf_chunk=cf_chunk)
    with torch.no_grad():
        m = checks.eval_fn(model, 0)
    keep = ("val_cf_acc", "val_psnr", "val_psnr_moving", "val_copy_last_psnr_moving")
    return {k.removeprefix("val_"): round(float(m[k]), 4) for k in keep if k in m}


def rollout_psnr(store, model, tok, context: int, horizon: int = 8, clips: int = 48) -> float:
    """Mean PSNR (dB) of ``horizon``-step rollouts under the true actions of ``clips`` test
    windows (decoded, against the real frames)."""
    from sampo.core.indexing import spread
    from sampo.data.windows import WindowDataset
    from sampo.metrics.frames import psnr

    ds = WindowDataset(store, "test", context, horizon)
    items = [ds[i] for i in spread(list(range(len(ds))), clips)]
    if not items:
        return float("nan")
    frames = torch.stack([it["frames"] for it in items])
    acts = torch.stack([it["actions"] for it in items])
    with torch.no_grad():
        out = model.rollout(frames[:, :context].numpy(), acts[:, context - 1 :],
                            context_actions=acts[:, : context - 1] if context > 1 else None,
                            tokenizer=tok, seed=0)  # fmt: skip
    truth = frames[:, context:].permute(0, 1, 4, 2, 3)
    return round(float(psnr(out.frames.clamp(0, 1), truth).mean()), 4)


def fewer_ode_steps(store, model, tok, context: int, cf_chunk: int, clips: int,
                    candidates: list[list[int]]) -> dict:  # fmt: skip
    """The one-step checks and 8-step rollout PSNR with fewer ODE steps per scale (``sampo play``
    runs faster with them), and the fewest steps whose CF Acc, one-step PSNR and rollout PSNR
    stay within ``ODE_TOLERANCE`` of the model's own: the setting ``sampo play`` uses by
    default."""
    own = list(model.cfg.ode_steps)
    rows = {}
    try:
        for steps in [own, *candidates]:
            model.cfg.ode_steps = list(steps)
            r = one_step(store, model, tok, context, cf_chunk, clips)
            r["rollout8_psnr"] = rollout_psnr(store, model, tok, context)
            rows[",".join(map(str, steps))] = r
    finally:
        model.cfg.ode_steps = own
    base = rows[",".join(map(str, own))]
    play = own
    for steps in sorted(candidates, key=sum):
        r = rows[",".join(map(str, steps))]
        ok_cf = (
            base.get("cf_acc") is None or r.get("cf_acc", -1) >= base["cf_acc"] - ODE_TOLERANCE[0]
        )
        tol = ODE_TOLERANCE[1]
        ok_db = r["psnr"] >= base["psnr"] - tol and not (
            r["rollout8_psnr"] < base["rollout8_psnr"] - tol
        )
        if ok_cf and ok_db and sum(steps) < sum(play):
            play = list(steps)
            break
    return {"checks": rows, "tolerance": {"cf_acc_points": ODE_TOLERANCE[0],
            "psnr_db": ODE_TOLERANCE[1]}, "play_ode_steps": play}  # fmt: skip


def test_frames(store, limit: int = 1024) -> np.ndarray:
    frames = [np.asarray(store.episode(i).frames) for i in store.episode_ids("test")]
    out = np.concatenate(frames) if frames else np.zeros((0, *store.meta.image_shape), np.uint8)
    return out[np.linspace(0, len(out) - 1, min(limit, len(out))).astype(int)] if len(out) else out
