"""PushT-like frames without the simulator: the agent disc and the T block (angle 0) drawn in
gym-pusht's colours on white, pixel by pixel (no anti-aliasing), at given world positions (the
frame is 512 world units wide, as gym-pusht's). Whole-pixel moves keep every shape identical,
so the colour finder's centres move by exactly the move."""

from __future__ import annotations

import numpy as np

from sampo.data.pusht_detect import AGENT_RADIUS, PALETTE, pixel_to_world
from tests.helpers.tiny_world import write_store

BLOCK_CENTROID_Y = 40.714  # the T's area centroid below its origin (body frame, angle 0)


def render(agent: np.ndarray, block: np.ndarray, size: int = 64) -> np.ndarray:
    """One frame ``(size, size, 3)`` uint8: the agent centred at ``agent`` (world x, y) and the
    T block whose area centroid is ``block``; either may be None (not drawn)."""
    img = np.full((size, size, 3), 255, dtype=np.uint8)
    ix = np.arange(size)
    x = pixel_to_world(np.stack([ix, np.zeros(size)], 1), (size, size))[:, 0]
    X, Y = np.meshgrid(x, x)  # world coordinates of the pixel centres
    if block is not None:
        ox, oy = block[0], block[1] - BLOCK_CENTROID_Y  # the body origin
        bar = (np.abs(X - ox) <= 60) & (Y - oy >= 0) & (Y - oy <= 30)
        stem = (np.abs(X - ox) <= 15) & (Y - oy > 30) & (Y - oy <= 120)
        img[bar | stem] = PALETTE["block_fill"][0]
    if agent is not None:
        # pygame draws the disc half a unit up and left of the position (the finder adds it back)
        disc = (X - agent[0] + 0.5) ** 2 + (Y - agent[1] + 0.5) ** 2 <= AGENT_RADIUS**2
        img[disc] = PALETTE["agent_rim"][0]
    return img


def write_pusht_like_store(root, episodes: int = 4, length: int = 24, seed: int = 0):
    """A store that says it comes from gym-pusht: the agent follows its actions (dx, dy in
    [-1, 1], 16 world units per unit), pushing nothing; the block slides on a fixed path."""
    rng = np.random.default_rng(seed)
    eps = []
    for _ in range(episodes):
        actions = rng.uniform(-1, 1, size=(length - 1, 2)).astype(np.float32)
        actions[rng.random(length - 1) < 0.2] = 0.0
        agent = rng.uniform(120, 390, size=2)
        block = rng.uniform(150, 360, size=2)
        frames = []
        for t in range(length):
            frames.append(render(agent, block))
            if t < length - 1:
                agent = np.clip(agent + 16.0 * actions[t], 40, 470)
                block = np.clip(block + np.array([8.0, 0.0]) * (t % 2), 80, 430)
        eps.append((np.stack(frames), actions))
    splits = {"train": [0], "val": [], "test": list(range(1, episodes))}
    return write_store(root, eps, splits, source="gym-pusht (synthetic test frames)")
