"""Benchmark (ours): CF Acc of several world models on the same freshly collected PushT windows.

The shipped model's test (``tests/control/test_shipped_model.py``) checks CF Acc on 128 fresh
windows; this benchmark runs the same check (:class:`sampo.world.checks.WorldEval`: one-step
chunks, the mismatched chunk from the window half the set away, pairs closer than
``cf_delta_a`` left out) on more windows and for several checkpoints at once, so that a
candidate replacement and the shipped model are compared on one set of pairs. It collects
``--episodes`` episodes from the real gym-pusht simulator with a seed the training data did not
use, and reports per checkpoint CF Acc, its binomial standard error (over all windows, before
the mask leaves some out: a slight underestimate), the one-step PSNR and the copy-last PSNR.

    python benchmarks/cf_fresh.py [CHECKPOINT ...] [--episodes 24] [--clips 512] [--out JSON]

``pretrained:pusht`` (the default) names the shipped model. Writes ``--out`` (default
benchmarks/results/cf_fresh.json) atomically.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import torch

from sampo.control.pretrained import resolve_checkpoint
from sampo.control.world_spec import load_world
from sampo.data.pusht import CollectConfig, collect_pusht
from sampo.data.store import EpisodeStore
from sampo.world.checks import WorldEval

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import command_line, finish  # noqa: E402

RESULTS = Path(__file__).parent / "results"
HELD_OUT_SEED = 20261216  # the shipped model's test's seed; the quickstart's data is seed 0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="*", default=["pretrained:pusht"], metavar="CHECKPOINT")
    ap.add_argument("--episodes", type=int, default=24, help="fresh episodes to collect")
    ap.add_argument("--steps", type=int, default=100, help="steps per episode")
    ap.add_argument("--clips", type=int, default=512, help="windows (CF pairs before the mask)")
    ap.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="collection seed")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS / "cf_fresh.json")
    args = ap.parse_args(argv)
    if min(args.episodes, args.steps, args.clips) < 1:
        ap.error("--episodes, --steps and --clips must be >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    rows, t0 = {}, time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = CollectConfig(episodes=args.episodes, steps=args.steps, seed=args.seed, workers=0)
        collect_pusht(Path(tmp) / "fresh", cfg, progress=False)
        store = EpisodeStore.open(Path(tmp) / "fresh")
        for ckpt in args.checkpoints:
            model, tokenizer = load_world(resolve_checkpoint(ckpt))
            checks = WorldEval(store, tokenizer, None, 2, 1, clips=args.clips)
            t = time.perf_counter()
            with torch.no_grad():
                m = checks.eval_fn(model, 0)
            acc = m.get("val_cf_acc")
            se = None if acc is None else 100 * math.sqrt(acc / 100 * (1 - acc / 100) / args.clips)
            rows[ckpt] = {"cf_acc": acc, "cf_acc_se": se, "psnr": m.get("val_psnr"),
                          "copy_last_psnr": m.get("val_copy_last_decoded_psnr"),
                          "seconds": round(time.perf_counter() - t, 1)}  # fmt: skip
            print(f"{ckpt}: CF Acc {acc:.2f} % (+- {se:.2f}), PSNR {m.get('val_psnr'):.2f} dB")
    out = {
        "benchmark": "cf_fresh",
        "command": command_line(argv),
        "settings": {k: getattr(args, k) for k in ("episodes", "steps", "clips", "seed")},
        "models": rows,
    }
    return finish(out, args.out, t0)


if __name__ == "__main__":
    main()
