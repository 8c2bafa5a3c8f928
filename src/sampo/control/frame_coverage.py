"""The coverage of the goal in a frame, from pixels alone (ours; the paper has none).

A world model without a reward head (the conference model SAMPO, ``model.family=sampo``, or a
SAMPO++ model trained without ``reward_head``) still draws the T block: the colour detector
(:func:`sampo.data.pusht_detect.detect`) reads the block's body pose ``(x, y, angle)`` from a
decoded frame, the block is placed at that pose in a scratch gym-pusht environment
(:func:`sampo.control.real_sim.set_scene`) and gym-pusht computes the coverage itself
(:func:`sampo.control.real_sim.coverage`: the area of the block inside the goal T over the goal
T's area). Success is gym-pusht's: coverage above the environment's ``success_threshold`` (0.95).

A frame where the detector does not find the block (less than half of the T visible) scores
coverage 0 and ``found = False``; callers count these. The coverage depends on the block's pose
only, so the agent is parked at a fixed spot (:data:`PARKED_AGENT`); ``set_scene`` leaves the
block exactly at the asked pose whatever the agent touches.

Accuracy: on frames that gym-pusht renders the error is that of the detected pose (96 px: median
0.7 world units, 0.7 degrees; :mod:`sampo.data.pusht_detect`), and the coverage is sensitive to
it (a shift of one world unit uncovers ~2% of the T). Measured on 200 gym-pusht states around the
goal, |coverage from the frame - gym-pusht's|: median 0.005 / 0.008, 95th percentile 0.021 /
0.043, max 0.048 / 0.045 at 96 / 64 px. The block exactly at the goal (coverage 1) reads as 0.98
at 96 px, still a success; a real coverage just above 0.95 can read as just below. Decoded frames
of a world model are blurrier than these, with larger errors.
"""

from __future__ import annotations

import numpy as np

from sampo.control.real_sim import coverage, make_env, set_scene
from sampo.data.pusht_detect import DetectConfig, PushTDetection, detect

PARKED_AGENT = np.array([30.0, 30.0])  # where the agent waits while a pose is scored


class FrameCoverage:
    """``frames uint8 (..., H, W, 3) -> (coverage (...), found (...))`` (module doc).

    Holds one scratch gym-pusht environment (state observations, nothing rendered); call
    :meth:`close` when done."""

    def __init__(self, detect_cfg: DetectConfig | None = None):
        self.detect_cfg = detect_cfg or DetectConfig()
        self.env = make_env(obs_type="state")
        self.threshold = float(self.env.success_threshold)

    def pose_coverage(self, block_pose: np.ndarray) -> float:
        """gym-pusht's coverage with the block at body pose ``(x, y, angle)``."""
        set_scene(self.env, PARKED_AGENT, block_pose)
        return coverage(self.env)

    def __call__(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.of_detection(detect(np.asarray(frames), self.detect_cfg))

    def of_detection(
        self, d: PushTDetection, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The same from a detection already made; ``mask`` (same shape): score only these
        frames (the others give coverage 0, found as detected)."""
        found = np.asarray(d.block_visible, bool)
        poses = np.asarray(d.block_pose).reshape(-1, 3)
        todo = found if mask is None else found & np.asarray(mask, bool)
        cov = np.zeros(len(poses))
        for i in np.flatnonzero(todo.reshape(-1)):
            cov[i] = self.pose_coverage(poses[i])
        return cov.reshape(found.shape), found

    def success(self, cov: np.ndarray) -> np.ndarray:
        """gym-pusht's success: coverage above the threshold."""
        return np.asarray(cov) > self.threshold

    def close(self) -> None:
        self.env.close()
