"""Benchmark (ours): where in the coarse-to-fine cascade a step from a standing start is lost.

The starts of ``steer_from_rest.py``: the real gym-pusht simulator reset from seeds 0..N-1 plus
one held step (the agent stands still), then one commanded step towards a target ``--offset``
world units away in each of ``--directions`` directions (``a = clip(target - agent)``). The real
frames t-1, t, t+1 are encoded; the model predicts z_{t+1} from frames t-1, t and the action,
scale by scale (Algorithm 2, the reference sampler in float32), with the coarser-scale condition
of each scale taken in one of these ways (``--modes``):

- ``own``: the model's own coarser scales, as at inference;
- ``true``: the encoded true coarser scales (each scale teacher-forced: what it gets right when
  everything coarser is exact);
- ``tK`` (for example ``t2``): the true scale K (0-based, coarsest 0) and the model's own others;
- ``nX`` (for example ``n10``): the model's own coarser scales plus Gaussian noise of standard
  deviation X / 10 (one fixed draw per start), so a scale cannot copy their motion.

Per mode: per scale the cosine and the gain ``<dz^, dz> / |dz|^2`` of the predicted latent change
against the true one, and on the decoded finest scale the agent's displacement along the command
(colour finder, :mod:`sampo.data.pusht_detect`) over the real one: the mean ratio (the steering
gain of one step) and the median of the per-pair ratios.

    python benchmarks/coarse_cascade.py [CHECKPOINT] [--data DIR] [--modes own,true,t2,n10]
        [--starts 16] [--out benchmarks/results/coarse_cascade_NAME.json]
"""

from __future__ import annotations

import argparse
import platform
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from sampo.control.pretrained import read_dataset_info, resolve_checkpoint
from sampo.control.real_sim import make_env
from sampo.control.world_spec import load_world
from sampo.data.actions import ActionNormalizer
from sampo.data.pusht_detect import detect
from sampo.data.store import EpisodeStore
from sampo.world.persist import model_dir
from sampo.world.world_model import initial_noise

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import load_average, write_result  # noqa: E402

WORLD = 512.0


def standing_start(env, seed: int, d: np.ndarray, offset: float, lo, hi):
    """Frames t-1, t (reset, held step) and t+1 (one step towards the target), and the action."""
    obs, _ = env.reset(seed=seed)
    frames = [obs["pixels"]]
    obs, *_ = env.step(np.asarray(obs["agent_pos"], np.float64))  # hold: a = 0
    frames.append(obs["pixels"])
    agent = np.asarray(env.unwrapped.agent.position, np.float64)
    target = np.clip(agent + offset * d, 0.0, WORLD)
    a = np.clip(target - agent, lo, hi)
    obs, *_ = env.step(agent + a)
    frames.append(obs["pixels"])
    return np.stack(frames).astype(np.uint8), a.astype(np.float32)


@torch.no_grad()
def predict(model, clip, before, action, mode: str, seed: int) -> list[torch.Tensor]:
    """z^_{t+1} per scale, coarse to fine, with the coarser-scale condition of ``mode``."""
    hist = [z[:, :2] for z in clip]
    states = [h[:, -1] for h in model.predict_states(hist, before)]
    history = [model.history_frames([z[:, 0], z[:, 1]]) for z in hist]
    g = torch.Generator().manual_seed(seed)
    gn = torch.Generator().manual_seed(seed + 1)
    noise = [torch.randn(z[:, 2].shape, generator=gn) for z in clip]
    out: list[torch.Tensor] = []
    for s in range(len(clip)):
        x0 = initial_noise(model.cfg, s, action.shape[0], action.device, generator=g)
        if mode == "true":
            coarse = [z[:, 2] for z in clip[:s]]
        elif mode.startswith("t"):
            coarse = [clip[k][:, 2] if str(k) in mode[1:] else out[k] for k in range(s)]
        elif mode.startswith("n"):
            coarse = [out[k] + float(mode[1:]) / 10 * noise[k] for k in range(s)]
        else:
            coarse = out
        fine = clip[-1][:, 1]  # z_t^S (coarse_fine_context)
        out.append(model.sample_scale(x0, s, coarse, history[s], states[s], action, fine=fine).x1)
    return out


def check_mode(mode: str, scales: int) -> str:
    ok = mode in ("own", "true")
    ok = ok or (mode[:1] == "t" and mode[1:].isdigit() and all(int(k) < scales for k in mode[1:]))
    ok = ok or (mode[:1] == "n" and mode[1:].isdigit())
    if not ok:
        raise SystemExit(f"--modes: unknown mode {mode!r} (own | true | tK... | nX)")
    return mode


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", nargs="?", default=None, help="default: the shipped model")
    ap.add_argument("--data", type=Path, default=None,
                    help="episode store, for a checkpoint without dataset metadata")  # fmt: skip
    ap.add_argument("--modes", default="own,true", help="comma-separated (module doc)")
    ap.add_argument("--starts", type=int, default=16, help="reset seeds 0..N-1")
    ap.add_argument("--directions", type=int, default=4, help="evenly spaced, from +x")
    ap.add_argument("--offset", type=float, default=80.0, help="world units to the target")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="JSON to write (default: print only)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    ckpt = resolve_checkpoint(args.checkpoint)
    model, tok = load_world(ckpt)
    model.eval()
    info = read_dataset_info(model_dir(ckpt))
    if args.data is None and info is None:
        raise SystemExit(f"--data: {ckpt} carries no dataset metadata; give its episode store")
    meta = EpisodeStore.open(args.data).meta if args.data else info[0]
    norm = ActionNormalizer.from_meta(meta)
    lo, hi = np.asarray(meta.action_low, np.float64), np.asarray(meta.action_high, np.float64)
    modes = [check_mode(m, model.cfg.num_scales) for m in args.modes.split(",")]
    env = make_env(int(meta.image_shape[0]))
    angles = 2 * np.pi * np.arange(args.directions) / args.directions
    dirs = [np.array([np.cos(t), np.sin(t)]) for t in angles]
    rows = {m: {"cos": [], "gain": [], "agent": []} for m in modes}
    before = torch.from_numpy(norm.center(np.zeros((1, 1, meta.action_dim), np.float32)))
    for seed in range(args.starts):
        for d in dirs:
            frames, a = standing_start(env, seed, d, args.offset, lo, hi)
            clip = [z.unsqueeze(0) for z in tok.encode_pyramid(torch.from_numpy(frames))]
            act = torch.from_numpy(norm.center(a[None]))
            p0, p1 = (np.asarray(detect(f).agent, np.float64) for f in frames[1:])
            real = float((p1 - p0) @ d)
            for m in modes:
                pred = predict(model, clip, before, act, m, seed)
                cos, gain = [], []
                for s, z in enumerate(clip):
                    dz = (z[0, 2] - z[0, 1]).flatten().double()
                    dp = (pred[s][0] - z[0, 1]).flatten().double()
                    cos.append(float(dz @ dp / (dz.norm() * dp.norm() + 1e-12)))
                    gain.append(float(dz @ dp / (dz @ dz + 1e-12)))
                img = (tok.decode(pred[-1][0]).permute(1, 2, 0).numpy() * 255).round()
                q = np.asarray(detect(img.astype(np.uint8)).agent, np.float64)
                imagined = float((q - p0) @ d) if np.isfinite(q).all() else None
                rows[m]["cos"].append(cos)
                rows[m]["gain"].append(gain)
                rows[m]["agent"].append((imagined, real))
    summary = {}
    for m, r in rows.items():
        pairs = [(i, re) for i, re in r["agent"] if i is not None and re > 1.0]
        im = np.array([p[0] for p in pairs])
        re = np.array([p[1] for p in pairs])
        summary[m] = {
            "cos_per_scale": np.round(np.mean(r["cos"], 0), 3).tolist(),
            "gain_per_scale": np.round(np.mean(r["gain"], 0), 3).tolist(),
            "agent_gain": round(float(im.sum() / re.sum()), 3) if len(pairs) else None,
            "agent_median_ratio": round(float(np.median(im / re)), 3) if len(pairs) else None,
            "agent_found": f"{len(pairs)} of {len(r['agent'])}",
        }
        print(m, summary[m])
    result = {
        "benchmark": "coarse_cascade",
        "command": "python benchmarks/coarse_cascade.py " + shlex.join(argv or sys.argv[1:]),
        "checkpoint": str(ckpt),
        "starts": args.starts,
        "directions": args.directions,
        "offset": args.offset,
        "real_mean_displacement": round(float(np.mean([x[1] for x in rows[modes[0]]["agent"]])), 2),
        "modes": summary,
        "machine": {
            "platform": platform.platform(),
            "threads": args.threads,
            "load_average": load_average(),
        },  # fmt: skip
    }
    write_result(result, args.out)
    return result


if __name__ == "__main__":
    main()
