"""A colour-based finder of the agent and the T block in PushT frames (ours; the paper has none).

gym-pusht draws a 512x512 world (y down, so world (x, y) is image (column, row)) on white: the goal
T in LightGreen, the walls in light grey, the agent as a RoyalBlue disc with a lighter core, the
block as a LightSlateGray T (lighter fill, darker 2-unit outline), drawn last; it then resizes the
canvas to the observation size with bilinear interpolation, so an edge pixel is (mostly) a mix of
two of these colours. The finder models every pixel as the nearest mix of two palette colours
(:data:`PALETTE`, all pairs) and reads from the mix how much of the pixel is agent and how much is
block. From these soft masks:

- the agent position is the centroid of the agent mass;
- the block position is the centroid of the block mass (the T's area centroid, which is what
  :func:`sampo.data.pusht_policies.block_centroid` gives from the simulator's pose);
- the block angle comes from the second moments (the T's stem axis is its axis of larger variance:
  1214 vs 718 world units^2) and the sign of the third moment along that axis (the T has its mass
  near the crossbar and a long tail along the stem), so the full angle in (-pi, pi] is recovered,
  not only the axis. The angle follows gym-pusht's ``block.angle``: the stem points along
  ``(-sin a, cos a)`` in world coordinates.

Pixel coordinates are (x = column, y = row) with pixel centres at integers; the world position of
pixel coordinate p on an axis of n pixels is ``(p + 0.5) * 512 / n - 0.5`` (cv2's bilinear
resize of pygame's canvas, whose pixel i is at world i).

Measured errors (``benchmarks/pusht_detector.py``: 200 gym-pusht initial states per size, each
after 0-5 random pushes, against the simulator's own state; median / 95th percentile /
max):

====  ==================  ==================  ==================
size  agent, world units  block, world units  angle, degrees
====  ==================  ==================  ==================
96    0.45 / 0.87 / 1.2   0.73 / 1.6 / 4.9    0.72 / 3.2 / 4.5
64    0.60 / 1.4 / 1.8    0.87 / 2.3 / 5.6    1.0 / 4.6 / 10.5
====  ==================  ==================  ==================

The largest errors come from a block pushed into a wall, partly beyond the frame, and from a
stem close to horizontal (rasterised edges; up to ~5 degrees at 96 px). Detecting costs 3.7 ms
per 96-px frame and 2.1 ms per 64-px frame on one core of this machine (lightly loaded).

Something not found gives NaN and a false visibility flag: the agent when less than
``min_agent_share`` of its disc is visible (it is drawn under the block and may leave the frame),
the block when less than ``min_block_share`` of the T is there. Decoded frames of a world model
are not drawn with these exact colours; pixels far from every mix (more than ``max_residual`` RGB
units) count as neither, so a blurred frame still gives a position, with larger errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sampo.data.pusht_policies import BLOCK_CENTROID

WORLD = 512.0
AGENT_RADIUS = 15.0
BLOCK_AREA = 120.0 * 30.0 + 30.0 * 90.0  # the crossbar and the stem, world units^2
# area centroid in the block's body frame (40.714; the data's rounded constant, for consistency)
BLOCK_CENTROID_LOCAL = np.array(BLOCK_CENTROID, dtype=np.float64)
# pygame fills a disc of centre c over pixels c - r .. c + r - 1: the drawn agent sits half a unit
# up and left of the simulator's position (measured: -0.5 on both axes at 64 and 96 px)
AGENT_DRAW_OFFSET = 0.5
GOAL_POSE = np.array([256.0, 256.0, np.pi / 4])  # gym-pusht's fixed goal (body pose x, y, angle)

# name -> (RGB, kind): kind 1 = agent, 2 = block, 0 = background (gym-pusht's drawing colours;
# the lighter shades are pymunk_override's 1.2x "light_color" fills).
PALETTE: dict[str, tuple[tuple[int, int, int], int]] = {
    "white": ((255, 255, 255), 0),
    "wall": ((211, 211, 211), 0),
    "goal": ((144, 238, 144), 0),
    "block_fill": ((143, 163, 184), 2),
    "block_outline": ((119, 136, 153), 2),
    "agent_core": ((78, 126, 255), 1),
    "agent_rim": ((65, 105, 225), 1),
}


@dataclass
class DetectConfig:
    max_residual: float = 40.0  # RGB distance beyond which a pixel is neither agent nor block
    min_agent_share: float = 0.25  # visible share of the agent disc needed to report it
    min_block_share: float = 0.5  # visible share of the T needed to report it
    border: float = 0.0  # world units along each edge ignored for the block (0: none)
    chunk_pixels: int = 1 << 20  # pixels unmixed at once (bounds memory on large batches)


@dataclass
class PushTDetection:
    """Per frame (leading batch shape ``B``): positions in pixels and world units, NaN if lost."""

    agent_px: np.ndarray  # (*B, 2) agent centre, pixel (x, y)
    block_px: np.ndarray  # (*B, 2) block area centroid, pixel (x, y)
    agent: np.ndarray  # (*B, 2) agent centre, world units
    block: np.ndarray  # (*B, 2) block area centroid, world units
    block_angle: np.ndarray  # (*B,) radians in (-pi, pi], gym-pusht's block.angle
    block_pose: np.ndarray  # (*B, 3) gym-pusht's body pose (origin x, y, angle), world units
    agent_visible: np.ndarray  # (*B,) bool
    block_visible: np.ndarray  # (*B,) bool
    agent_share: np.ndarray  # (*B,) detected agent area / full disc area
    block_share: np.ndarray  # (*B,) detected block area / full T area


def pixel_to_world(p: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Pixel (x, y) -> world (x, y) for a frame of ``size = (height, width)``."""
    h, w = size
    scale = np.array([WORLD / w, WORLD / h])
    return (np.asarray(p, dtype=np.float64) + 0.5) * scale - 0.5


def world_to_pixel(q: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """World (x, y) -> pixel (x, y) for a frame of ``size = (height, width)``."""
    h, w = size
    scale = np.array([WORLD / w, WORLD / h])
    return (np.asarray(q, dtype=np.float64) + 0.5) / scale - 0.5


def _segments() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    cols = np.array([c for c, _ in PALETTE.values()], dtype=np.float32)
    kinds = np.array([k for _, k in PALETTE.values()])
    i, j = np.triu_indices(len(cols), k=1)
    start, end = cols[i], cols[j]
    return start, end - start, kinds[i], kinds[j]


_START, _DIR, _KIND_A, _KIND_B = _segments()


def _unmix(pixels: np.ndarray, max_residual: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float pixels -> agent and block fractions (N,), from the nearest two-colour mix."""
    d2 = np.einsum("sc,sc->s", _DIR, _DIR)
    rel = pixels[:, None, :] - _START[None]  # (N, S, 3)
    t = np.clip(np.einsum("nsc,sc->ns", rel, _DIR) / d2, 0.0, 1.0)
    res = np.sum((rel - t[..., None] * _DIR[None]) ** 2, axis=-1)
    best = np.argmin(res, axis=1)
    tb = np.take_along_axis(t, best[:, None], 1)[:, 0]
    ok = np.take_along_axis(res, best[:, None], 1)[:, 0] <= max_residual**2
    ka, kb = _KIND_A[best], _KIND_B[best]
    agent = ((ka == 1) * (1 - tb) + (kb == 1) * tb) * ok
    block = ((ka == 2) * (1 - tb) + (kb == 2) * tb) * ok
    return agent.astype(np.float32), block.astype(np.float32)


def soft_masks(
    frames: np.ndarray, cfg: DetectConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Agent and block fractions per pixel, each (N, H, W) in [0, 1], for uint8 (N, H, W, 3)."""
    cfg = cfg or DetectConfig()
    n, h, w, _ = frames.shape
    flat = frames.reshape(-1, 3)
    agent = np.zeros(len(flat), dtype=np.float32)
    block = np.zeros(len(flat), dtype=np.float32)
    # pure white is background: unmix only the rest (most of a PushT frame is white)
    idx = np.flatnonzero(flat.min(axis=1) < 250)
    for s in range(0, len(idx), cfg.chunk_pixels):
        sel = idx[s : s + cfg.chunk_pixels]
        agent[sel], block[sel] = _unmix(flat[sel].astype(np.float32), cfg.max_residual)
    block = block.reshape(n, h, w)
    ys = pixel_to_world(np.stack([np.zeros(h), np.arange(h)], 1), (h, w))[:, 1]
    xs = pixel_to_world(np.stack([np.arange(w), np.zeros(w)], 1), (h, w))[:, 0]
    lo, hi = cfg.border, WORLD - cfg.border
    inside = ((ys > lo) & (ys < hi))[:, None] & ((xs > lo) & (xs < hi))[None, :]
    return agent.reshape(n, h, w), block * inside


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim < 3 or frames.shape[-1] != 3:
        raise ValueError(f"PushT detector: frames must be (..., H, W, 3) RGB, got {frames.shape}")
    if frames.dtype != np.uint8:
        raise ValueError(
            f"PushT detector: frames must be uint8 RGB, got {frames.dtype} "
            "(convert decoded frames with sampo's to_uint8 first)"
        )
    return frames


def detect(frames: np.ndarray, cfg: DetectConfig | None = None) -> PushTDetection:
    """Find the agent and the T block in one frame (H, W, 3) or a batch (..., H, W, 3) of uint8."""
    cfg = cfg or DetectConfig()
    frames = _check_frames(frames)
    batch, (h, w) = frames.shape[:-3], frames.shape[-3:-1]
    agent_m, block_m = soft_masks(frames.reshape(-1, h, w, 3), cfg)
    px_area = (WORLD / w) * (WORLD / h)
    gx = pixel_to_world(np.stack([np.arange(w), np.zeros(w)], 1), (h, w))[:, 0]
    gy = pixel_to_world(np.stack([np.zeros(h), np.arange(h)], 1), (h, w))[:, 1]
    X, Y = np.meshgrid(gx, gy)  # world coordinates of the pixel centres, (H, W)

    def centroid(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mass = m.sum(axis=(1, 2), dtype=np.float64)
        safe = np.where(mass > 0, mass, 1.0)
        c = np.stack([(m * X).sum(axis=(1, 2)), (m * Y).sum(axis=(1, 2))], -1) / safe[:, None]
        return c, mass * px_area

    agent, agent_area = centroid(agent_m)
    agent = agent + AGENT_DRAW_OFFSET
    block, block_area = centroid(block_m)
    angle = _angle(block_m, X, Y, block, block_area / px_area)
    agent_share = agent_area / (np.pi * AGENT_RADIUS**2)
    block_share = block_area / BLOCK_AREA
    a_vis = agent_share >= cfg.min_agent_share
    b_vis = block_share >= cfg.min_block_share
    agent[~a_vis] = np.nan
    block[~b_vis] = np.nan
    angle[~b_vis] = np.nan
    c, s = np.cos(angle), np.sin(angle)
    lx, ly = BLOCK_CENTROID_LOCAL
    origin = block - np.stack([c * lx - s * ly, s * lx + c * ly], -1)
    pose = np.concatenate([origin, angle[:, None]], -1)

    def shape(a: np.ndarray, tail: tuple[int, ...] = ()) -> np.ndarray:
        return a.reshape(tuple(batch) + tail)

    return PushTDetection(
        agent_px=shape(world_to_pixel(agent, (h, w)), (2,)),
        block_px=shape(world_to_pixel(block, (h, w)), (2,)),
        agent=shape(agent, (2,)),
        block=shape(block, (2,)),
        block_angle=shape(angle),
        block_pose=shape(pose, (3,)),
        agent_visible=shape(a_vis),
        block_visible=shape(b_vis),
        agent_share=shape(agent_share),
        block_share=shape(block_share),
    )


def _angle(
    m: np.ndarray, X: np.ndarray, Y: np.ndarray, c: np.ndarray, mass: np.ndarray
) -> np.ndarray:
    """Block angle from the second moments (stem axis) and the third moment (where the bar is)."""
    safe = np.where(mass > 0, mass, 1.0)
    dx = X[None] - c[:, 0, None, None]
    dy = Y[None] - c[:, 1, None, None]
    mxx = (m * dx * dx).sum(axis=(1, 2)) / safe
    myy = (m * dy * dy).sum(axis=(1, 2)) / safe
    mxy = (m * dx * dy).sum(axis=(1, 2)) / safe
    # major axis (the stem's): eigenvector of the larger eigenvalue of [[mxx, mxy], [mxy, myy]]
    phi = 0.5 * np.arctan2(2 * mxy, mxx - myy)
    ux, uy = np.cos(phi), np.sin(phi)
    u = dx * ux[:, None, None] + dy * uy[:, None, None]
    v = -dx * uy[:, None, None] + dy * ux[:, None, None]
    # along the stem (from the bar to the tip) the mass has a long positive tail and is narrow,
    # near the bar it is wide: both E[u^3] > 0 and E[u v^2] < 0 point along the stem.
    skew = (m * u**3).sum(axis=(1, 2)) / safe - 3.0 * (m * u * v * v).sum(axis=(1, 2)) / safe
    sign = np.where(skew >= 0, 1.0, -1.0)
    sx, sy = sign * ux, sign * uy  # unit stem direction (-sin a, cos a)
    angle = np.arctan2(-sx, sy)
    return np.where(mass > 0, angle, np.nan)
