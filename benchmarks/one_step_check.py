"""The quickstart's one-step check, again, on a finished quickstart run directory.

    .venv/bin/python benchmarks/one_step_check.py runs/quickstart

Runs ``sampo.apps.quickstart.one_step_check`` (256 spread windows of the test episodes:
one-step PSNR against copying the last frame, on all windows and on those in which something
moves, plain and context-anchored; CF Acc against distant windows' actions) with the code of
this checkout, under the preset recorded in the run's quickstart.json, and writes
benchmarks/results/one_step_check.json. Use it after a change to the check itself, so that a
trained run need not be trained again.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch

from sampo.apps.quickstart import one_step_check
from sampo.core.io import atomic_write_json, read_json
from sampo.data.store import EpisodeStore
from sampo.tokenizer.cache import LatentCache
from sampo.world.persist import load_tokenizer
from sampo.world.train import load_world_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="quickstart output directory (runs/quickstart)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/one_step_check.json"))
    a = ap.parse_args()
    world = a.run / "world"
    summary = a.run / "quickstart.json"
    if not (world / "model").is_dir() or not summary.is_file():
        sys.exit(f"{a.run}: no world/model and quickstart.json (a finished quickstart run?)")
    torch.set_num_threads(2)
    preset = read_json(summary, "quickstart summary").get("preset")
    if not isinstance(preset, str):
        sys.exit(f"{summary}: field 'preset' must name the preset the run was trained with")
    cfg = load_world_config(preset)
    # the tokenizer bundled with the model, which the check decodes with
    tokenizer = load_tokenizer(world / "model")
    cache = LatentCache.open(a.run / "latents", tokenizer, EpisodeStore.open(a.run / "data"))
    result = one_step_check(a.run, cfg.data, cache)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    report = {
        "command": f"python benchmarks/one_step_check.py {a.run} (code at commit {commit})",
        "one_step_test": result,
    }
    atomic_write_json(a.out, report)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
