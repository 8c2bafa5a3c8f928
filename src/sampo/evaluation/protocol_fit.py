"""Does an episode store fit an evaluation protocol? (frame size, split, clip length, actions)

``sampo import ... --protocol NAME`` runs this on the store it wrote, so a dataset imported for a
paper benchmark is known to be evaluable before any model is trained on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sampo.data.store import EpisodeStore
from sampo.evaluation.protocols import Protocol, get_protocol

# the standard protocol of each dataset family (paper Tables I-III)
FAMILY = {
    "bair": "bair-1-15",
    "robonet": "robonet-2-10",
    "1x": "1x-2-10",
    "cityscapes": "cityscapes-2-28",
    "pusht": "pusht",
}


@dataclass
class Fit:
    protocol: str
    problems: list[str] = field(default_factory=list)  # the store cannot be evaluated as is
    notes: list[str] = field(default_factory=list)  # it can, with these caveats
    clips: int = 0  # episodes of the split long enough for one clip

    @property
    def ok(self) -> bool:
        return not self.problems


def protocol_fit(store: EpisodeStore, protocol: str | Protocol) -> Fit:
    p = get_protocol(FAMILY.get(protocol, protocol)) if isinstance(protocol, str) else protocol
    fit = Fit(p.name)
    m = store.meta
    h, w = m.image_shape[:2]
    if h != w:
        size = p.resolution or 64
        fit.problems.append(f"frames are {h}x{w}, not square (import with --resize {size})")
    elif p.resolution and h != p.resolution:
        fit.problems.append(
            f"frames are {h}x{w}, protocol {p.name} is defined at {p.resolution}x{p.resolution} "
            f"(import with --resize {p.resolution})"
        )
    eps = store.meta.splits.get(p.split, [])
    if not eps:
        fit.problems.append(
            f"split {p.split!r} is empty (splits: "
            f"{ {k: len(v) for k, v in sorted(store.meta.splits.items())} }); re-import into a "
            f"new --out with --split {p.split} to make every episode a {p.split} episode"
        )
    need = p.context + p.horizon
    lengths = {e.index: e.length for e in m.episodes}
    fit.clips = sum(lengths.get(i, 0) >= need for i in eps)
    if eps and not fit.clips:
        fit.problems.append(
            f"no episode of split {p.split!r} has the {need} frames of a "
            f"{p.context}+{p.horizon} clip"
        )
    elif fit.clips < p.num_videos:
        fit.notes.append(
            f"{fit.clips} {p.split} episodes hold a {need}-frame clip, protocol asks "
            f"{p.num_videos} "
            "videos (several clips per episode will be taken)"
        )
    if m.action_free:
        fit.notes.append("action-free: only an action-free model (action_conditioned=false)")
    elif m.noop_action is None:
        fit.notes.append("no a_∅: the no-op metrics (No-op Res, near-null masks) will be null")
    return fit
