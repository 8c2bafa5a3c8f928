#!/usr/bin/env python
"""Merge episode stores into one, for training on old and new data together.

    python scripts/merge_stores.py OUT FIRST [MORE ...]

The episodes of FIRST keep their indices and their train/val/test split (so a model evaluated on
FIRST's test episodes before is evaluated on the same ones); every episode of MORE is renumbered
after them and goes to train. Episode folders are copied (their arrays and checksums unchanged);
the metadata (action bounds, a_null, fps, image shape) is FIRST's, and every store must agree
with it on those; the action mean and std are recomputed over all the episodes. Rerunning skips
the folders already copied; meta.json is written last, atomically. Then `sampo encode --data
OUT ...` makes its latent cache.
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from sampo.data.meta import EpisodeRecord
from sampo.data.store import EpisodeStore, clean_partial_episodes, episode_name, write_meta

MUST_AGREE = ("fps", "image_shape", "action_dim", "action_names", "action_low", "action_high",
              "noop_action")  # fmt: skip


def _plain(value):
    return list(value) if isinstance(value, (list, tuple)) else value


def merge(out: Path, sources: list[Path]) -> dict[str, list[int]]:
    stores = [EpisodeStore.open(src) for src in sources]  # each checked once, before any copy
    first = stores[0].meta
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    clean_partial_episodes(out)  # copies an interrupted run left half-done
    records: list[EpisodeRecord] = []
    actions: list[np.ndarray] = []
    splits: dict[str, list[int]] = {k: [] for k in first.splits}
    for k, (src, store) in enumerate(zip(sources, stores)):
        meta = store.meta
        for field in MUST_AGREE:
            if _plain(getattr(meta, field)) != _plain(getattr(first, field)):
                raise SystemExit(f"merge_stores: {src}/meta.json: {field} differs from "
                                 f"{sources[0]}'s")  # fmt: skip
        split_of = {i: s for s, ids in meta.splits.items() for i in ids}
        for rec in meta.episodes:
            n = len(records)
            dst = out / "episodes" / episode_name(n)
            if not dst.exists():
                tmp = dst.with_name(f".tmp-{dst.name}")
                shutil.copytree(src / "episodes" / rec.name, tmp)
                info = json.loads((tmp / "episode.json").read_text())
                info["index"] = n
                (tmp / "episode.json").write_text(json.dumps(info, indent=1, sort_keys=True))
                tmp.rename(dst)
            records.append(EpisodeRecord(index=n, length=rec.length, name=dst.name))
            if meta.action_dim:
                actions.append(np.asarray(store.episode(rec.index).actions))
            splits[split_of.get(rec.index, "train") if k == 0 else "train"].append(n)
    info = {**first.info, "merged_from": [str(s) for s in sources]}
    merged = replace(first, episodes=records, splits=splits, info=info)
    if actions:
        acts = np.concatenate(actions, axis=0)
        merged.action_mean = [float(x) for x in acts.mean(0)]
        merged.action_std = [float(x) for x in acts.std(0)]
    write_meta(out, merged)
    return splits


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    out, sources = Path(argv[0]), [Path(p) for p in argv[1:]]
    splits = merge(out, sources)
    print(f"{out}: {sum(map(len, splits.values()))} episodes, "
          + ", ".join(f"{k} {len(v)}" for k, v in splits.items()))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
