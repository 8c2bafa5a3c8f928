"""How ``sampo simulate`` scores an imagined episode: the reward head or the detector.

- ``reward``: the imagined final coverage is ``0.95 x clip(r, 0, 1)`` of the reward head's last
  reward (gym-pusht's reward is ``clip(coverage / 0.95, 0, 1)``, which this inverts below
  success); an episode succeeds when the success head's probability reaches 0.5 (without a
  success head: when the reward head reaches 1).
- ``detector``: the imagined final coverage is read from the decoded last imagined frame: the
  colour detector finds the T block's pose and gym-pusht computes the coverage of that pose
  (:class:`sampo.control.frame_coverage.FrameCoverage`); an episode succeeds, and ends, when the
  coverage of the current frame passes gym-pusht's success threshold, as in the real run. A
  frame where the block is not found scores 0; the episodes whose last frame lost the block are
  counted (``block_not_found``). Needs no task head, so it scores the conference model SAMPO.
- ``auto`` (the default): ``reward`` where the model has a reward head, else ``detector``.

The sum of imagined rewards (``return``) needs the reward head: without one it is null, with
the reason in the ranking's ``notes``.
"""

from __future__ import annotations

import numpy as np

from sampo.control.frame_coverage import FrameCoverage
from sampo.control.real_sim import SUCCESS_THRESHOLD
from sampo.data.pusht_detect import PushTDetection

IMAGINED_SCORES = ("auto", "reward", "detector")
NO_RETURN = "the sum of imagined rewards needs a reward head ({why})"


def resolve_score(choice: str, heads: dict[str, bool], why: str, where: str) -> str:
    """``auto`` -> ``reward`` or ``detector`` by the model's heads; ``reward`` without a reward
    head is an error (``why``: why the model lacks it; ``where``: the checkpoint)."""
    if choice not in IMAGINED_SCORES:
        raise ValueError(
            f"simulate.imagined_score: must be one of {'|'.join(IMAGINED_SCORES)}, got {choice!r}"
        )
    if choice == "reward" and not heads["reward"]:
        raise ValueError(
            f"{where}: --imagined-score reward needs a reward head ({why}); use "
            "--imagined-score detector (or auto)"
        )
    if choice == "auto":
        return "reward" if heads["reward"] else "detector"
    return choice


class ImaginedScore:
    """The running score of ``n`` imagined episodes stepped together (module doc)."""

    def __init__(self, kind: str, n: int, success_head: bool):
        self.kind, self.success_head = kind, success_head
        self.last_reward = np.zeros(n)
        self.cov = np.zeros(n)
        self.found = np.zeros(n, bool)
        self.frames = FrameCoverage() if kind == "detector" else None
        self.traces: list[list[float]] = [[] for _ in range(n)]  # coverage after each step

    @property
    def needs_detection(self) -> bool:
        return self.frames is not None

    def step(self, reward: np.ndarray, info: dict, det: PushTDetection | None,
             running: np.ndarray) -> np.ndarray:  # fmt: skip
        """Take one step's outputs of the running episodes; returns which of them succeeded.
        The coverage of each running episode after this step is appended to its trace."""
        if self.frames is None:
            r = np.asarray(reward, np.float64)
            self.last_reward[running] = r[running]
            hit = (np.asarray(info["success_prob"]) >= 0.5) if self.success_head else r >= 1.0
        else:
            cov, found = self.frames.of_detection(det, running)
            self.cov[running], self.found[running] = cov[running], found[running]
            hit = self.frames.success(cov)
        for j in np.flatnonzero(running):
            self.traces[j].append(self.final_coverage(j))
        return hit

    def final_coverage(self, j: int) -> float:
        if self.frames is None:
            return SUCCESS_THRESHOLD * float(np.clip(self.last_reward[j], 0.0, 1.0))
        return float(self.cov[j])

    def block_found(self, j: int) -> bool | None:
        """Whether the detector found the block in the episode's last frame (None: reward)."""
        return None if self.frames is None else bool(self.found[j])

    def close(self) -> None:
        if self.frames is not None:
            self.frames.close()
