"""The held-out data an evaluation reads: per episode the frames, the latent pyramid (from a
latent cache when one matches the tokenizer and the data, else encoded once with the
tokenizer), the centred actions ā and the near-null mask; deterministic choices of evaluation
windows, no-op steps and counterfactual action chunks.

Every choice here is independent of the evaluation seed: with several seeds, the same clips and
the same action pairs are evaluated, and only the model's sampling noise changes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sampo.core.indexing import spread
from sampo.data.actions import ActionNormalizer
from sampo.data.store import EpisodeStore
from sampo.evaluation.probes import Anchors
from sampo.tokenizer.cache import CACHE_FILE, LatentCache
from sampo.tokenizer.pyramid import build_pyramid

Point = tuple[int, int]  # (episode, t): t is the index of the last context frame


class EvalData:
    """Episodes of one split of an episode store, seen through a frozen tokenizer."""

    def __init__(
        self,
        store: EpisodeStore,
        split: str,
        scales: list[int],
        tokenizer=None,
        latent_cache=None,
        batch_size: int = 128,
        action_meta=None,
    ) -> None:
        """``action_meta``: the metadata whose action bounds and a_∅ normalise the actions
        (the model's training data's; default: the store's)."""
        if tokenizer is None and latent_cache is None:
            raise ValueError("EvalData needs a tokenizer or a latent cache")
        self.store = store
        self.split = split
        self.scales = list(scales)
        self.tokenizer = tokenizer
        self.cache = latent_cache
        self.batch_size = batch_size
        meta = store.meta
        norm_meta = action_meta or meta
        self.normalizer = None if meta.action_free else ActionNormalizer.from_meta(norm_meta)
        self.episodes = store.episode_ids(split)
        if not self.episodes:
            raise ValueError(f"{store.root}: split {split!r} has no episodes to evaluate")
        self.lengths = {e.index: e.length for e in meta.episodes if e.index in self.episodes}
        self._latents: dict[int, list[torch.Tensor]] = {}

    # ------------------------------------------------------------------ per episode
    @property
    def has_actions(self) -> bool:
        return self.normalizer is not None

    @property
    def has_noop(self) -> bool:
        return self.normalizer is not None and self.normalizer.has_noop

    def frames(self, ep: int) -> np.ndarray:
        return self.store.episode(ep).frames  # (T, H, W, 3) uint8, memory-mapped

    @torch.no_grad()
    def latents(self, ep: int) -> list[torch.Tensor]:
        """The pyramid of every frame of an episode: ``[(T, C, s, s)]`` float32 on the CPU."""
        if ep not in self._latents:
            if self.cache is not None:
                f0 = self.cache.f0(ep)
            else:
                frames = self.frames(ep)
                parts = [
                    self.tokenizer.encode(np.ascontiguousarray(frames[i : i + self.batch_size]))
                    for i in range(0, len(frames), self.batch_size)
                ]
                f0 = torch.cat([p.float().cpu() for p in parts])
            if not torch.isfinite(f0).all():
                raise ValueError(f"{self.store.root}: episode {ep} has NaN/inf latents")
            self._latents[ep] = build_pyramid(f0, self.scales)
        return self._latents[ep]

    def actions(self, ep: int) -> torch.Tensor | None:
        """Centred actions ā ``(T-1, A)``, or None for an action-free dataset."""
        acts = self.store.episode(ep).actions
        if acts is None or self.normalizer is None:
            return None
        return torch.from_numpy(self.normalizer.center(np.asarray(acts, dtype=np.float32)))

    def noop_mask(self, ep: int) -> np.ndarray:
        """``(T-1,)`` bool: the near-null steps (all False without a no-op a_∅)."""
        acts = self.store.episode(ep).actions
        if acts is None or self.normalizer is None:
            return np.zeros(self.lengths[ep] - 1, dtype=bool)
        return self.normalizer.noop_mask(np.asarray(acts, dtype=np.float32))

    # ------------------------------------------------------------------ choices
    def windows(self, context: int, steps: int, n: int) -> list[Point]:
        """``n`` points with ``context`` real frames before and ``steps`` frames after them,
        spread evenly over all such points of the split."""
        pts = [
            (ep, t) for ep in self.episodes for t in range(context - 1, self.lengths[ep] - steps)
        ]
        return spread(pts, n)

    def video_windows(self, context: int, steps: int, n: int) -> list[Point]:
        """The clips of the perceptual protocols: the first ``context + steps`` frames of ``n``
        episodes spread over the split (BAIR: the 256 test videos, each from its first frame)
        when the split has ``n`` long enough episodes; else :meth:`windows` (several clips per
        episode)."""
        eps = [ep for ep in self.episodes if self.lengths[ep] >= context + steps]
        if len(eps) >= n:
            return [(ep, context - 1) for ep in spread(eps, n)]
        return self.windows(context, steps, n)

    def exact_noop_mask(self, ep: int) -> np.ndarray:
        """``(T-1,)`` bool: the steps whose action is exactly a_∅ (ā = 0 in every component),
        where the control effect of ACVF (and of any model, v(a) - v(a_∅)) is 0 by construction."""
        a = self.actions(ep)
        if a is None or not self.has_noop:
            return np.zeros(self.lengths[ep] - 1, dtype=bool)
        return (a == 0).all(-1).numpy()

    def noop_points(self, context: int, n: int | None, exact: bool | None = None) -> list[Point]:
        """Up to ``n`` (None: all) near-null steps t (``noop_mask``) with ``context`` real
        frames up to t: all of them (``exact=None``), only those whose action is exactly a_∅
        (``True``), or only the non-zero ones (``False``)."""
        pts = []
        for ep in self.episodes:
            mask = self.noop_mask(ep)
            if exact is not None:
                mask = mask & (self.exact_noop_mask(ep) == exact)
            pts += [(ep, int(t)) for t in np.nonzero(mask)[0] if t >= context - 1]
        return pts if n is None else spread(pts, n)

    def anchors(self, points: list[Point], context: int, steps: int) -> Anchors:
        """Stack the real context ``z_{t-Tc+1..t}``, future ``z_{t+1..t+L}`` and actions."""
        ctx, fut, cacts, acts = [], [], [], []
        for ep, t in points:
            z = self.latents(ep)
            ctx.append([x[t - context + 1 : t + 1] for x in z])
            fut.append([x[t + 1 : t + 1 + steps] for x in z])
            a = self.actions(ep)
            if a is not None:
                cacts.append(a[t - context + 1 : t])
                acts.append(a[t : t + steps])
        stack = [torch.stack([c[s] for c in ctx]) for s in range(len(self.scales))]
        future = [torch.stack([f[s] for f in fut]) for s in range(len(self.scales))]
        return Anchors(
            stack,
            torch.stack(cacts) if acts else None,
            future,
            torch.stack(acts) if acts else None,
        )

    def frame_clips(self, points: list[Point], context: int, steps: int) -> torch.Tensor:
        """Real frames of the windows: ``(B, Tc + L, 3, H, W)`` float in [0, 1]."""
        clips = [np.asarray(self.frames(ep)[t - context + 1 : t + 1 + steps]) for ep, t in points]
        x = torch.from_numpy(np.stack(clips))  # (B, T, H, W, 3) uint8
        return x.permute(0, 1, 4, 2, 3).float() / 255.0

    def mismatched_chunks(
        self, points: list[Point], steps: int, min_distance: float, count: int = 1, seed: int = 0
    ) -> list[list[torch.Tensor] | None]:
        """For each point, ``count`` counterfactual chunks ã ``(L, A)``: temporally mismatched
        chunks of the same episode (starting at least L steps away from t), else of the other
        episodes of the split, each with ``||a - ã||_2 > min_distance`` over the flattened chunk
        from the factual chunk and from the chunks already picked. None where fewer are found."""
        rng = np.random.default_rng([seed, 4243])
        out: list[list[torch.Tensor] | None] = []
        for ep, t in points:
            a = self.actions(ep)
            if a is None:
                out.append(None)
                continue
            picked = [a[t : t + steps]]
            order = [ep] + [e for e in self.episodes if e != ep]
            for e in order:
                ae = self.actions(e)
                starts = np.arange(0, len(ae) - steps + 1)
                if e == ep:
                    starts = starts[np.abs(starts - t) >= steps]
                for s in rng.permutation(starts):
                    cand = ae[s : s + steps]
                    if all(float((cand - p).norm()) > min_distance for p in picked):
                        picked.append(cand)
                        if len(picked) > count:
                            break
                if len(picked) > count:
                    break
            out.append(picked[1:] if len(picked) > count else None)
        return out


def resolve_latent_cache(candidates: list[str | Path | None], tokenizer, store):
    """The first latent cache among ``candidates`` that exists and matches the tokenizer and the
    data, with a note for each one refused; (None, notes) when none does."""
    notes = []
    for c in candidates:
        if c is None or not (Path(c) / CACHE_FILE).exists():
            continue
        try:
            return LatentCache.open(c, tokenizer=tokenizer, store=store), notes
        except ValueError as exc:  # stale (another tokenizer or changed data) or incomplete
            notes.append(f"latent cache {c} not used: {exc}")
    return None, notes
