"""The end of an import: bounds, the no-op a_∅, statistics and splits of the written episodes.

a_∅ (paper section III-D) is explicit with ``--noop`` or ``--relative-to`` (commanding the current
state holds still, so a_∅ = 0), else the median action over stationary steps
(:func:`sampo.data.actions.estimate_noop`), else absent; ``meta.info.actions.noop`` says which.
The source's splits are kept (:func:`source_splits`); the rest is a seeded draw.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sampo.data.actions import estimate_noop
from sampo.data.meta import DatasetMeta, EpisodeRecord
from sampo.data.splits import make_splits
from sampo.data.store import EpisodeStore, write_meta

if TYPE_CHECKING:
    from sampo.data.importers.base import EpisodeRef, ImportOptions

SPLITS = ("train", "val", "test")


def finalize_import(
    out: Path,
    meta: DatasetMeta,
    records: list[EpisodeRecord],
    refs: list[EpisodeRef],
    opts: ImportOptions,
    src_info=None,
) -> DatasetMeta:
    """Bounds, a_∅, statistics and splits of the written episodes; marks the store complete."""
    meta.episodes = records
    store = EpisodeStore(out, meta, {})
    eps = (store._load(r) for r in records)
    first = store._load(records[0])
    meta.fields = sorted(
        k for k in ("rewards", "state", "actions_raw") if getattr(first, k) is not None
    )
    if meta.action_dim:
        acts = np.concatenate([np.asarray(store._load(r).actions) for r in records], axis=0)
        a_info = meta.info["actions"]
        if opts.noop is not None:
            noop = np.asarray(opts.noop, dtype=np.float32)
            meta.noop_source, a_info["noop"] = "explicit", "given with --noop"
        elif opts.relative_to:
            noop = np.zeros(meta.action_dim, dtype=np.float32)
            meta.noop_source = "explicit"
            a_info["noop"] = f"zero: commanding the current {opts.relative_to} holds still"
        elif getattr(src_info, "noop_source", None) is not None:  # recorded by the source
            noop = None if src_info.noop is None else np.asarray(src_info.noop, dtype=np.float32)
            meta.noop_source = src_info.noop_source
            a_info["noop"] = f"{src_info.noop_source}, as the source records it"
        else:
            noop = estimate_noop(
                ((np.asarray(e.frames), np.asarray(e.actions)) for e in eps),
                threshold=opts.still_threshold,
                min_steps=opts.noop_min_steps,
            )
            meta.noop_source = "absent" if noop is None else "estimated"
            a_info["noop"] = (
                f"median action over stationary steps (mean |o_t+1 - o_t| < "
                f"{opts.still_threshold}), section III-D"
                if noop is not None
                else f"absent: fewer than {opts.noop_min_steps} stationary steps"
            )
        meta.noop_action = None if noop is None else [float(x) for x in noop]
        pool = acts if noop is None else np.concatenate([acts, noop[None]], axis=0)
        lo, hi = pool.min(0).astype(np.float64), pool.max(0).astype(np.float64)
        flat = hi - lo < 1e-6
        lo[flat] -= 1.0
        hi[flat] += 1.0
        recorded = getattr(src_info, "action_bounds", None)
        if recorded is not None:  # the bounds the source's model normalised with, if they hold
            lo = np.minimum(lo, np.asarray(recorded[0], np.float64))
            hi = np.maximum(hi, np.asarray(recorded[1], np.float64))
            a_info["bounds"] = "as the source records them (widened where an action lies outside)"
        meta.action_low, meta.action_high = [float(x) for x in lo], [float(x) for x in hi]
        meta.action_mean = [float(x) for x in acts.mean(0)]
        meta.action_std = [float(x) for x in acts.std(0)]
    meta.splits = source_splits([(r.index, ref.split) for r, ref in zip(records, refs)], opts)
    meta.info["sources"] = [ref.key for ref in refs]
    meta.complete = True
    write_meta(out, meta)
    return meta


def source_splits(
    labels: list[tuple[int, str | None]], opts: ImportOptions
) -> dict[str, list[int]]:
    """sampo's splits from the source's: ``opts.test_split`` becomes "test", "train" and "val"
    stay, another source split keeps its name (prefixed ``source_`` when it would clash);
    episodes without a source split, and a missing val split, are drawn by a seeded permutation
    (:func:`sampo.data.splits.make_splits`)."""
    groups: dict[str, list[int]] = {}
    for i, s in labels:
        if s is None:
            name = ""
        elif s == opts.test_split:
            name = "test"
        elif s in ("train", "val"):
            name = s
        else:
            name = f"source_{s}" if s in SPLITS else s
        groups.setdefault(name, []).append(i)
    if set(groups) == {""}:
        return make_splits(groups[""], opts.val_fraction, opts.test_fraction, opts.seed)
    out = {k: list(v) for k, v in groups.items() if k}
    if "" in groups:
        sub = make_splits(
            groups[""], opts.val_fraction, 0.0 if "test" in out else opts.test_fraction, opts.seed
        )
        for k, v in sub.items():
            out[k] = sorted(out.get(k, []) + v)
    if "val" not in out and out.get("train"):
        sub = make_splits(out["train"], opts.val_fraction, 0.0, opts.seed)
        out["train"], out["val"] = sub["train"], sub["val"]
    for k in SPLITS:
        out.setdefault(k, [])
    return {k: sorted(v) for k, v in out.items()}
