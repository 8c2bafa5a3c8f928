"""A dataset summary: its figures (:func:`dataset_summary`, what ``collect``, ``import`` and
``info`` report and ``summary.json`` holds) and their text (:func:`format_summary`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sampo.data.actions import ActionNormalizer
from sampo.data.store import EpisodeStore


def format_summary(s: dict) -> str:
    """The lines ``sampo info`` prints for :func:`dataset_summary`."""
    lines = [
        f"dataset        {s['path']}  ({s.get('source', '')})",
        f"episodes       {s['episodes']}  (train/val/test {s['splits']})",
        f"frames         {s['frames']}  image {tuple(s['image_shape'])}  fps {s['fps']}",
    ]
    if s.get("action_free"):
        lines.append("actions        none (action-free)")
    else:
        lines += [
            f"actions        dim {s['action_dim']} {s['action_names']}",
            f"  mean / std   {s.get('action_mean')} / {s.get('action_std')}",
            f"  min / max    {s.get('action_min')} / {s.get('action_max')}",
            f"no-op a_∅      {s['noop_action']} ({s['noop_source']}); "
            f"share of no-op steps {s.get('noop_share', 0):.1%}",
        ]
    if "mean_reward" in s:
        lines.append(
            f"mean reward    {s['mean_reward']:.4f}   success rate {s.get('success_rate', 0):.1%}"
        )
    if "contact_share" in s:
        lines.append(f"contact steps  {s['contact_share']:.1%}")
    if "policy_share" in s:
        lines.append(f"policies       {s['policy_share']}")
    if s.get("skipped_episodes"):
        lines.append(f"skipped        {s['skipped_episodes']} bad episode(s), not counted above")
        for index, why in sorted((s.get("skipped") or {}).items()):
            lines.append(f"  episode {index}: {why}")
    if "collect_seconds" in s:
        lines.append(f"collected in   {s['collect_seconds']:.1f} s")
    return "\n".join(lines)


def dataset_summary(store: EpisodeStore) -> dict[str, Any]:
    """Episodes, frames, action statistics, share of no-op steps, mean reward, success rate."""
    m = store.meta
    s: dict[str, Any] = {
        "path": str(store.root),
        "episodes": len(store),
        "frames": sum(len(store.episode(i)) for i in store.indices),
        "action_dim": m.action_dim,
        "action_names": m.action_names,
        "image_shape": list(m.image_shape),
        "fps": m.fps,
        "noop_action": m.noop_action,
        "noop_source": m.noop_source,
        "action_free": m.action_free,
        "splits": {k: len(store.episode_ids(k)) for k in m.splits},  # without skipped ones
        "source": m.source,
        "skipped_episodes": len(store.skipped),
    }
    eps = [store.episode(i) for i in store.indices]
    if m.action_dim and eps:
        acts = np.concatenate([np.asarray(e.actions) for e in eps], axis=0)
        norm = ActionNormalizer.from_meta(m)
        s["action_mean"] = [round(float(x), 4) for x in acts.mean(0)]
        s["action_std"] = [round(float(x), 4) for x in acts.std(0)]
        s["action_min"] = [round(float(x), 4) for x in acts.min(0)]
        s["action_max"] = [round(float(x), 4) for x in acts.max(0)]
        s["noop_share"] = round(float(norm.noop_mask(acts).mean()), 4)
    if eps and all(e.rewards is not None for e in eps):
        s["mean_reward"] = round(float(np.mean([np.mean(e.rewards) for e in eps])), 4)
    if eps and all(e.success is not None for e in eps):
        s["success_rate"] = round(float(np.mean([np.any(e.success) for e in eps])), 4)
    if eps and all("policy" in e.extras for e in eps):
        pol = np.concatenate([np.asarray(e.extras["policy"]) for e in eps])
        names = m.info.get("policies") or _pusht_policies()
        s["policy_share"] = {n: round(float((pol == k).mean()), 4) for k, n in enumerate(names)}
    if eps and all("contacts" in e.extras for e in eps):
        s["contact_share"] = round(
            float(np.mean(np.concatenate([np.asarray(e.extras["contacts"]) > 0 for e in eps]))), 4
        )
    return s


def _pusht_policies() -> list[str]:
    """The behaviour policies of a PushT store written before ``info.policies`` was recorded."""
    from sampo.data.pusht_policies import POLICIES

    return list(POLICIES)
