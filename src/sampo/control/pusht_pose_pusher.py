"""A pose-aware scripted pusher for PushT (ours): it turns the T as well as moving it.

The data's pusher (:class:`sampo.data.pusht_policies.Pusher`) pushes the block's centroid toward
the goal's and ignores the angle, so it rarely covers more than a fifth of the goal. This one
plans each push with a quasi-static model: pushing the T inward at a point ``r`` (from the
centroid) of its outline along ``d`` moves the centroid along ``d`` and turns the block by
``(r x d) / rho^2`` per unit of push (``rho`` = 44 world units, the T's radius of gyration).
Among 28 contact points on the outline (inward normals), it picks the push whose best length
most reduces ``|e_c|^2 + lam rho^2 e_a^2`` (centroid error ``e_c``, angle error ``e_a``), goes
round the block to a point just outside that contact (keeping clear of a disc around the
centroid), and pushes through it. It keeps the chosen contact while pushing (hysteresis) and
chooses again when the push is done or no longer helps.

It sees the block through the detector (centroid and angle), like every camera policy.
"""

from __future__ import annotations

import numpy as np

from sampo.data.pusht_detect import AGENT_RADIUS, BLOCK_CENTROID_LOCAL, GOAL_POSE, WORLD
from sampo.data.pusht_policies import SceneState

RHO2 = 718.0 + 1214.0  # the T's polar second moment per unit area, world units^2
CLEAR = 100.0  # radius around the centroid the agent keeps out of while going round
MARGIN = 20.0  # a push must start this far inside the walls
STANDOFF = 28.0  # distance from the contact point where a push starts (agent radius 15 + gap)


def _contacts() -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) contact points (body frame, relative to the centroid) and (K, 2) inward normals."""
    pts, nrm = [], []
    c = BLOCK_CENTROID_LOCAL

    def face(a, b, inward, n):
        for t in (np.arange(n) + 0.5) / n:
            pts.append(np.array(a) + t * (np.array(b) - np.array(a)) - c)
            nrm.append(np.array(inward, float))

    face((-60, 0), (60, 0), (0, 1), 6)  # top of the crossbar, pushed down into the bar
    face((-60, 30), (-15, 30), (0, -1), 3)  # underside of the bar, left of the stem
    face((15, 30), (60, 30), (0, -1), 3)  # underside of the bar, right of the stem
    face((-60, 0), (-60, 30), (1, 0), 2)  # bar ends
    face((60, 0), (60, 30), (-1, 0), 2)
    face((-15, 30), (-15, 120), (1, 0), 5)  # stem sides
    face((15, 30), (15, 120), (-1, 0), 5)
    face((-15, 120), (15, 120), (0, -1), 2)  # stem tip
    return np.array(pts), np.array(nrm)


CONTACTS, NORMALS = _contacts()


def _rot(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


class PosePush:
    """The decision rule: relative command from the agent, block centroid and angle."""

    def __init__(
        self,
        rng: np.random.Generator,
        noise: float = 0.0,
        lam: float = 1.0,
        max_push: float = 60.0,
        min_push: float = 3.0,
        min_gain: float = 5.0,
    ):
        self.rng, self.noise, self.lam = rng, noise, lam
        self.max_push, self.min_push, self.min_gain = max_push, min_push, min_gain
        self.goal_angle = float(GOAL_POSE[2])
        self.current: int | None = None

    def _plan(
        self, block: np.ndarray, e_c: np.ndarray, e_a: float, R: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Best push length (K,) of every contact and the cost reduction (K,) it buys."""
        r = CONTACTS @ R.T  # world frame, relative to the centroid
        d = NORMALS @ R.T
        turn = (r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]) / RHO2
        w = self.lam * RHO2
        length = (d @ e_c + w * turn * e_a) / (1.0 + w * turn**2)
        length = np.clip(length, 0.0, self.max_push)
        gain = 2 * length * (d @ e_c + w * turn * e_a) - length**2 * (1.0 + w * turn**2)
        start = block + r - STANDOFF * d
        reachable = np.all((start > MARGIN) & (start < WORLD - MARGIN), axis=1)
        return length, np.where(reachable, gain, -np.inf)

    def __call__(self, s: SceneState, angle: float) -> np.ndarray:
        R = _rot(angle)
        length, gain = self._plan(s.block, s.goal - s.block, _wrap(self.goal_angle - angle), R)
        k = self.current
        if k is not None and length[k] < self.min_push:
            k = self.current = None  # the push under way is done
        if k is None:
            best = int(np.argmax(gain))
            k = best if gain[best] > self.min_gain else None
        if k is None:
            cmd = np.zeros(2)  # nothing worth pushing: stay
        else:
            p = s.block + R @ CONTACTS[k]
            n = R @ NORMALS[k]
            start = p - STANDOFF * n
            rel = s.agent - p
            behind = float(rel @ -n)  # > 0 on the outside of the face
            lateral = float(np.linalg.norm(rel + n * behind))
            if self.current == k and (lateral > 20.0 or behind < -15.0 or behind > 45.0):
                self.current = None  # slipped off the face: go round again
            if self.current == k or (np.linalg.norm(start - s.agent) < 10.0 and behind > 0):
                self.current = k  # push through the contact
                cmd = p + float(np.clip(length[k], 5.0, 30.0)) * n - s.agent
            else:
                cmd = self._go_round(s.agent, s.block, start)
        if self.noise > 0:
            cmd = cmd + self.rng.normal(0.0, self.noise, size=2)
        return cmd

    def predict(
        self, block: np.ndarray, angle: float, agent: np.ndarray
    ) -> tuple[np.ndarray, float] | None:
        """Block centroid and angle after the agent moved to ``agent`` while pushing the current
        contact (the push model: the face advances as far as the agent's disc overlaps it);
        None when no push is under way."""
        if self.current is None:
            return None
        R = _rot(angle)
        k = self.current
        p, n = block + R @ CONTACTS[k], R @ NORMALS[k]
        depth = AGENT_RADIUS - float((agent - p) @ -n)
        if depth <= 0:
            return block, angle
        r = R @ CONTACTS[k]
        turn = (r[0] * n[1] - r[1] * n[0]) / RHO2
        return block + depth * n, angle + depth * turn

    @staticmethod
    def _go_round(agent: np.ndarray, centre: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Command toward ``goal`` going round the block: along a circle about its centroid (of
        radius at least CLEAR) until the goal's bearing is near, then straight in."""
        a, g = agent - centre, goal - centre
        ang_a, ang_g = np.arctan2(a[1], a[0]), np.arctan2(g[1], g[0])
        gap = _wrap(ang_g - ang_a)
        if abs(gap) < 0.5:
            return goal - agent
        rad = max(CLEAR, float(np.linalg.norm(g)))
        step = float(np.clip(gap, -0.7, 0.7))
        via = centre + rad * np.array([np.cos(ang_a + step), np.sin(ang_a + step)])
        return np.clip(via, MARGIN, WORLD - MARGIN) - agent
