"""What every stage of an evaluation shares: the options, the loaded model and data, the notes
and counts that go into the report, and the pictures the first seed leaves for the figures.

Each stage (:mod:`~sampo.evaluation.perceptual`, :mod:`~sampo.evaluation.native`,
:mod:`~sampo.evaluation.noop`, :mod:`~sampo.evaluation.drift`, :mod:`~sampo.evaluation.gains`)
is a function ``(EvalContext, seed) -> a typed result``; :mod:`~sampo.evaluation.evaluate` runs
them and :mod:`~sampo.evaluation.report` writes what they return.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from sampo.core.indexing import batch_slices
from sampo.evaluation.eval_data import EvalData, Point
from sampo.evaluation.probes import Anchors
from sampo.evaluation.protocols import Protocol


@dataclass
class EvalOptions:
    device: str = "cpu"  # cpu | cuda | cuda:N | auto
    dtype: str | None = None  # inference dtype (auto | float32 | bfloat16); None: the model's
    batch_size: int = 32  # clips per rollout batch
    lpips_net: str | None = None  # alex | vgg; None: the protocol's
    fvd_precision: str = "auto"  # I3D: fp32 | bf16 | auto
    metrics_cache_dir: str | None = None  # LPIPS / I3D weights (default: $SAMPO_CACHE_DIR)
    perceptual: bool = True  # decode and score frames (PSNR, SSIM, LPIPS, FVD, PushT gains)
    figures: bool = True
    progress: bool = True


@dataclass
class Branches:
    """Fig. 5: the ground truth, three branches from one history and their labels."""

    truth: np.ndarray  # (T, 3, H, W) in [0, 1]
    branches: np.ndarray  # (3, T, 3, H, W): context + prediction under each chunk
    labels: list[str]
    point: Point


@dataclass
class Artifacts:
    """What the first seed leaves for the figures, and the real clips' I3D features (computed
    once, reused by every seed)."""

    grid: tuple[np.ndarray, np.ndarray] | None = None  # truth, context + prediction (B, T, ...)
    branches: Branches | None = None
    fvd_real: torch.Tensor | None = None
    fvd_real_done: bool = False  # fvd_real was computed (None then means: FVD impossible)


@dataclass
class EvalContext:
    model: Any
    tokenizer: Any
    data: EvalData
    protocol: Protocol
    options: EvalOptions
    notes: dict[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    artifacts: Artifacts = field(default_factory=Artifacts)

    def note(self, key: str, why: str) -> None:
        self.notes.setdefault(key, why)

    @property
    def device(self) -> torch.device:
        return resolve_device(self.options.device)

    def batches(self, anchors: Anchors) -> Iterator[tuple[int, Anchors]]:
        """``(j, batch j of anchors)`` in ``batch_size`` pieces: the same pieces, hence the same
        sampling noise per piece, for every query on these anchors."""
        for j, sl in enumerate(batch_slices(len(anchors), self.options.batch_size)):
            yield j, subset(anchors, sl)


def resolve_device(name: str) -> torch.device:
    """``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (CUDA where available); anything else, or CUDA on
    a build or machine without it, is a one-line ``ValueError`` naming ``--device``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(f"--device: must be cpu, cuda, cuda:N or auto, got {name!r}") from None
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"--device: must be cpu, cuda, cuda:N or auto, got {name!r}")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: CUDA is not available here (use cpu or auto)")
    return dev


def stage_seed(seed: int, *parts: int) -> int:
    """A seed for one query of one stage, derived from the evaluation seed."""
    s = seed
    for p in parts:
        s = (s * 1_000_003 + p) % (2**62)
    return s


def subset(a: Anchors, sl: slice | list[int]) -> Anchors:
    def pick(x):
        return None if x is None else x[sl]

    return Anchors(
        [z[sl] for z in a.context],
        pick(a.context_actions),
        [z[sl] for z in a.future],
        pick(a.actions),
    )


def mean_per_scale(x: torch.Tensor | None) -> list[float] | None:
    """``(B, S)`` -> the mean over B per scale, as floats."""
    return None if x is None else [float(v) for v in x.double().mean(0)]
