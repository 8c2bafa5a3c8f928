"""The shaped PushT planning score, from the true state or from frames (ours; not in the paper).

Over a short horizon gym-pusht's coverage reward is flat (zero) wherever the T is far from the
goal, which is most initial states, so a planner scored by reward alone does not move. The shaped
score adds how far the T's pose is from the goal and how far the agent is from the T:

    score = r                                                       if r >= 1 (success)
    score = r - w_pose * d_pose / 100 - w_reach * max(0, d_reach - 60) / 100   otherwise

with ``r`` the reward at the end of the horizon, ``d_pose`` the mean distance of the T's 8
corner keypoints to the goal's and ``d_reach`` the agent's distance to the T's centroid (world
units). The oracle planner reads the pose from the simulator (:mod:`sampo.control.oracle_mpc`);
the world-model planner reads it with the colour detector (:mod:`sampo.data.pusht_detect`) from
the decoded last predicted frame of every candidate, and ``r`` from the reward head
(:func:`frame_score`), so both optimise the same quantity. A frame in which the detector loses
the T (or the agent) is scored as if it were ``LOST_DISTANCE`` away.
"""

from __future__ import annotations

import numpy as np

from sampo.data.pusht_detect import GOAL_POSE, DetectConfig, detect
from sampo.data.pusht_policies import BLOCK_CENTROID

# the T's 8 corners in its body frame (gym-pusht's keypoint order)
T_KEYPOINTS = np.array(
    [[-60, 30], [60, 30], [60, 0], [-60, 0], [-15, 30], [-15, 120], [15, 120], [15, 30]], float
)
REACH_FREE = 60.0  # world units from the T's centroid within which the agent is not penalised
LOST_DISTANCE = 300.0  # the distance a lost T / agent is scored at (world units)


def keypoints(pose: np.ndarray) -> np.ndarray:
    """(..., 3) body pose (x, y, angle) -> (..., 8, 2) world keypoints of the T."""
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(pose[..., 2:3]), np.sin(pose[..., 2:3])
    x, y = T_KEYPOINTS[:, 0], T_KEYPOINTS[:, 1]
    wx = pose[..., 0:1] + c * x - s * y
    wy = pose[..., 1:2] + s * x + c * y
    return np.stack([wx, wy], -1)


GOAL_KEYPOINTS = keypoints(GOAL_POSE)


def pose_distance(pose: np.ndarray) -> np.ndarray:
    """Mean distance (world units) of the T's keypoints at ``pose`` to the goal's."""
    return np.linalg.norm(keypoints(pose) - GOAL_KEYPOINTS, axis=-1).mean(-1)


def centroids(pose: np.ndarray) -> np.ndarray:
    """(..., 3) body poses -> (..., 2) centroids of the T."""
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    lx, ly = BLOCK_CENTROID
    return pose[..., :2] + np.stack([c * lx - s * ly, s * lx + c * ly], -1)


def shaped_score(reward, block_pose, agent, w_pose: float = 1.0, w_reach: float = 0.3):
    """The shaped score (module doc) of rewards ``(...)``, poses ``(..., 3)``, agents
    ``(..., 2)``; NaN poses or agents count as ``LOST_DISTANCE``."""
    r = np.asarray(reward, dtype=np.float64)
    pose = np.asarray(block_pose, dtype=np.float64)
    d_pose = np.nan_to_num(pose_distance(pose), nan=LOST_DISTANCE)
    reach = np.linalg.norm(np.asarray(agent, np.float64) - centroids(pose), axis=-1)
    reach = np.nan_to_num(reach, nan=LOST_DISTANCE)
    shaped = r - w_pose * d_pose / 100.0 - w_reach * np.maximum(0.0, reach - REACH_FREE) / 100.0
    return np.where(r >= 1.0, r, shaped)


class FrameScore:
    """``(frames uint8 (N, H, W, 3), rewards (N,) or None) -> (N,)``: the shaped score with the
    pose and the agent read from the frames by the detector (rewards None: taken as 0)."""

    def __init__(self, w_pose: float = 1.0, w_reach: float = 0.3, detect_cfg=None):
        self.w_pose, self.w_reach = w_pose, w_reach
        self.detect_cfg = detect_cfg or DetectConfig()

    def __call__(self, frames: np.ndarray, rewards=None) -> np.ndarray:
        d = detect(np.asarray(frames), self.detect_cfg)
        r = np.zeros(len(frames)) if rewards is None else np.clip(np.asarray(rewards), 0.0, 1.0)
        return shaped_score(r, d.block_pose, d.agent, self.w_pose, self.w_reach)
