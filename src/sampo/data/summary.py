"""A dataset summary as text."""

from __future__ import annotations


def format_summary(s: dict) -> str:
    """The lines ``sampo info`` prints for :func:`sampo.data.pusht.dataset_summary`."""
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
