"""What a perfect model scores on ``sampo eval``'s PushT gains under a_∅ (ours; issue 11).

``agent_noop_gain_k`` / ``block_noop_gain_k`` (:mod:`sampo.evaluation.gains`) roll the gain
windows out with every action replaced by the no-op a_∅ and project the predicted motion on
the real one. They are not 0 for the real system: gym-pusht's agent follows its PD target with
a lag, so under a_∅ (the target put where the agent stands) it still moves for about a step, and
it pushes the block on while it moves. This script measures that floor in the real simulator.

It replays each episode of a ``sampo collect pusht`` store (gym-pusht's reset of the episode's
seed, then the stored PD targets ``actions_raw``; the replay is checked against the stored agent
positions), and at every step t with ``t + chunk`` in the episode it clones the simulator,
steps it ``chunk`` times under a_∅ (each target the agent's position at that step, as the
collection turns a zero command into a target), and restores it. The gains of those a_∅
trajectories against the real ones are computed as ``sampo eval`` does (same minimum real
displacement, :func:`sampo.metrics.gain.displacement_gain`), on the true positions (no
finder, no decoder); the gains under the true actions are 1 by construction and not reported.

    python benchmarks/noop_gain_floor.py --data runs/ft/data --split test \\
        --out benchmarks/results/noop_gain_floor.json
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from sampo.control.real_sim import clone_state, make_env, physics_step, restore_state
from sampo.data.pusht_policies import block_centroid
from sampo.data.store import EpisodeStore
from sampo.metrics.gain import displacement_gain

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import write_result  # noqa: E402


def _positions(env) -> tuple[np.ndarray, np.ndarray]:
    u = env.unwrapped
    pose = np.array([*u.block.position, u.block.angle], dtype=np.float64)
    return np.array(u.agent.position, dtype=np.float64), block_centroid(pose)


def episode_windows(env, ep, seed: int, chunk: int) -> dict[str, np.ndarray]:
    """Per window start t: the real agent / block at t, t+1, t+chunk and the a_∅ ones."""
    ss = np.random.SeedSequence([seed, ep.index])
    env_seed = int(ss.generate_state(2)[0])
    env.reset(seed=env_seed)
    targets = np.asarray(ep.actions_raw, dtype=np.float64)
    stored = np.asarray(ep.state, dtype=np.float64)
    real_a, real_b = [], []
    null_a, null_b = [], []
    for t in range(len(targets) + 1):
        a, b = _positions(env)
        if not np.allclose(a, stored[t], atol=1e-3):
            raise ValueError(
                f"episode {ep.index}, step {t}: the replay's agent {a} is not the stored state "
                f"{stored[t]} (not a `sampo collect pusht` store of this gym-pusht?)"
            )
        real_a.append(a)
        real_b.append(b)
        if t + chunk < len(stored):
            snap = clone_state(env)
            na, nb = [], []
            for _ in range(chunk):
                physics_step(env, np.array(env.unwrapped.agent.position))  # a_∅: stay here
                pa, pb = _positions(env)
                na.append(pa)
                nb.append(pb)
            null_a.append(na)
            null_b.append(nb)
            restore_state(env, snap)
        if t < len(targets):
            env.unwrapped.step(targets[t])
    n = len(null_a)
    real_a, real_b = np.stack(real_a), np.stack(real_b)
    idx = np.arange(n)
    return {
        "agent": np.stack([real_a[idx], real_a[idx + 1], real_a[idx + chunk]], 1),
        "block": np.stack([real_b[idx], real_b[idx + 1], real_b[idx + chunk]], 1),
        "agent_null": np.asarray(null_a)[:, [0, chunk - 1]],
        "block_null": np.asarray(null_b)[:, [0, chunk - 1]],
    }


def floor(windows: list[dict[str, np.ndarray]], min_displacement: float, chunk: int) -> dict:
    out: dict = {}
    for obj in ("agent", "block"):
        real = torch.from_numpy(np.concatenate([w[obj] for w in windows]))
        null = torch.from_numpy(np.concatenate([w[f"{obj}_null"] for w in windows]))
        for i, k in ((1, "1"), (2, "8")):
            g = displacement_gain(real[:, 0], null[:, i - 1], real[:, i], min_displacement)
            out[f"{obj}_noop_gain_{k}"] = None if g.mean is None else round(g.mean, 4)
            out[f"{obj}_windows_{k}"] = g.pairs
    out["windows"] = int(sum(len(w["agent"]) for w in windows))
    out["chunk"] = chunk
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a `sampo collect pusht` store")
    ap.add_argument("--split", default="test", help="episodes to replay (test; all: every one)")
    ap.add_argument("--chunk", type=int, default=8, help="steps of the chunk (sampo eval's 8)")
    ap.add_argument("--min-displacement", type=float, default=4.0,
                    help="world units of real motion for a window (sampo eval's 4)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=None, help="JSON to write (default: print only)")
    args = ap.parse_args(argv)
    store = EpisodeStore.open(args.data)
    info = (store.meta.info or {}).get("collect") or {}
    if "seed" not in info or "image_size" not in info:
        raise SystemExit(f"{args.data / 'meta.json'}: field 'info.collect' (seed, image_size) "
                         "missing: not a `sampo collect pusht` store")  # fmt: skip
    env = make_env(int(info["image_size"]))
    ids = store.episode_ids(None if args.split == "all" else args.split)
    windows = [episode_windows(env, store.episode(i), int(info["seed"]), args.chunk) for i in ids]
    result = {
        "benchmark": "noop_gain_floor",
        "command": shlex.join(
            [
                "python",
                "benchmarks/noop_gain_floor.py",
                *(argv if argv is not None else sys.argv[1:]),
            ]
        ),  # fmt: skip
        "data": str(args.data),
        "split": args.split,
        "episodes": len(ids),
        "min_displacement": args.min_displacement,
        **floor(windows, args.min_displacement, args.chunk),
    }
    for key in ("agent_noop_gain_1", "agent_noop_gain_8", "block_noop_gain_1",
                "block_noop_gain_8"):  # fmt: skip
        print(f"{key:20s} {result[key]}")
    write_result(result, args.out)
    return result


if __name__ == "__main__":
    main()
