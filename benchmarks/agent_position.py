"""Does a trained tokenizer keep the PushT agent where it is? Position error of the agent disc in
decoded held-out frames, found as in the tokenizer test (the bluest pixels' centroid).

    .venv/bin/python benchmarks/agent_position.py runs/quickstart/tokenizer/tokenizer \
        runs/quickstart/data

Every ``--every``-th frame of the val and test episodes whose agent lies fully inside the image
(3 px from the border, from the simulator state) counts. Writes
benchmarks/results/agent_position.json: frames, mean / p99 / max error in pixels, frames over
1 px, and frames where the decoded agent is too faint to find.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for the test's agent finder

from tests.tokenizer.test_train import agent_position  # noqa: E402

from sampo.core.io import atomic_write_json  # noqa: E402
from sampo.data.store import EpisodeStore  # noqa: E402
from sampo.tokenizer.autoencoder import Tokenizer, to_uint8  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tokenizer")
    ap.add_argument("data")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "agent_position.json"))
    args = ap.parse_args()
    tok = Tokenizer.from_pretrained(args.tokenizer).eval()
    store = EpisodeStore.open(args.data)
    errors, missing = [], 0
    for e in store.episode_ids("val") + store.episode_ids("test"):
        ep = store.episode(e)
        frames = np.asarray(ep.frames)[:: args.every]
        truth = np.asarray(ep.state)[:: args.every, :2] / 512.0 * frames.shape[1] - 0.5
        with torch.no_grad():
            decoded = to_uint8(tok.decode(tok.encode(frames)))
        for original, rebuilt, p in zip(frames, decoded, truth):
            if (p < 3).any() or (p > frames.shape[1] - 4).any():
                continue  # the agent touches the border: only a sliver of it is visible
            found = agent_position(original)
            try:
                errors.append(float(np.abs(agent_position(rebuilt) - found).max()))
            except AssertionError:
                missing += 1
    err = np.asarray(errors)
    result = {
        "command": " ".join(["python", *sys.argv]),
        "frames": len(err),
        "mean_px": float(err.mean()),
        "p99_px": float(np.percentile(err, 99)),
        "max_px": float(err.max()),
        "over_1px": int((err > 1).sum()),
        "agent_not_found": missing,
    }
    print(result)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(args.out), result)


if __name__ == "__main__":
    main()
