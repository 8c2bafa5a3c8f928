"""PC-RoPE (eq. 19-21) and its ablations: resolution-normalised positions, a per-scale frequency
mask, relative attention scores, and how the legacy ``scale_index`` coordinates differ."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
import torch

from sampo.world.rope import PyramidRope
from tests.world.testkit import perturb, tiny_model

HEAD_DIM = 32  # 16 rotary pairs: 4 temporal, 2 scale, 5 per spatial axis
# Sides 1, 3, 9 have cells with the same centre on different scales (e.g. cell 1 of 3 and cell 4
# of 9 are both centred at 1/2); the dyadic pyramid 1, 2, 4, 8 has none.
TRIADIC = [1, 3, 9]


def _angles(rope: PyramidRope, t: int, s: int, h: int, w: int) -> torch.Tensor:
    one = lambda v: torch.tensor([v])  # noqa: E731
    return rope.angles(one(t), one(s), one(h), one(w), torch.tensor([True]))[0]


def _groups(rope: PyramidRope, ang: torch.Tensor) -> dict[str, torch.Tensor]:
    a = rope.n_time
    b = a + rope.n_scale
    c = b + rope.n_space
    return {"t": ang[:a], "s": ang[a:b], "h": ang[b:c], "w": ang[c : c + rope.n_space]}


def _pair(rope: PyramidRope, pos_a, pos_b):
    return _groups(rope, _angles(rope, *pos_a)), _groups(rope, _angles(rope, *pos_b))


def _score(rope: PyramidRope, q, k, pos_q, pos_k) -> torch.Tensor:
    """``q' . k'`` after rotating ``q`` at ``pos_q = (t, s, h, w)`` and ``k`` at ``pos_k``."""
    qc, qs = rope.cos_sin(_angles(rope, *pos_q).unsqueeze(0))
    kc, ks = rope.cos_sin(_angles(rope, *pos_k).unsqueeze(0))
    q_rot = rope.apply(q.view(1, 1, 1, -1), qc, qs)
    k_rot = rope.apply(k.view(1, 1, 1, -1), kc, ks)
    return (q_rot * k_rot).sum()


def test_same_normalised_position_gets_the_same_phase_on_shared_channels():
    rope = PyramidRope(HEAD_DIM, "pc", TRIADIC)
    mask = rope.space_mask.bool()
    matches = 0
    for sa, side_a in enumerate(TRIADIC):
        for sb in range(sa + 1, len(TRIADIC)):
            side_b = TRIADIC[sb]
            shared = mask[sa] & mask[sb]
            assert shared[0] and shared.sum() == mask[sa].sum()  # the coarser band, all of it
            for ha in range(side_a):
                for hb in range(side_b):
                    same = Fraction(2 * ha + 1, 2 * side_a) == Fraction(2 * hb + 1, 2 * side_b)
                    wa, wb = (side_a - 1 - ha, side_b - 1 - hb) if same else (0, 0)
                    ga = _groups(rope, _angles(rope, 3, sa, ha, wa))
                    gb = _groups(rope, _angles(rope, 3, sb, hb, wb))
                    if same:  # (h+.5)/H and (w+.5)/W agree: eq. (19)
                        matches += 1
                        for axis in ("h", "w"):
                            assert torch.allclose(ga[axis][shared], gb[axis][shared], atol=1e-6)
                            assert ga[axis][shared].abs().min() > 0.1  # a real rotation
                        assert torch.equal(ga["t"], gb["t"])
                        assert not torch.allclose(ga["s"], gb["s"])  # scale rotation is kept
                    else:  # channel 0 (pi) is open on every scale and injective on [0, 1)
                        assert (ga["h"][0] - gb["h"][0]).abs() > 1e-3
    assert matches == 1 + 1 + 3  # centres shared by sides (1, 3), (1, 9) and (3, 9)


def test_frequency_mask_opens_higher_bands_on_finer_scales_below_nyquist():
    sides = [1, 2, 4, 8]
    rope = PyramidRope(HEAD_DIM, "pc", sides)
    mask = rope.space_mask.bool()  # M_s of eq. (20): (S, n_space)
    counts = mask.sum(1).tolist()
    assert counts == sorted(counts) and counts[0] < counts[-1] == rope.n_space
    assert mask[:, 0].all()  # the lowest frequency is open everywhere
    for s in range(1, len(sides)):
        assert (mask[s - 1] <= mask[s]).all()  # nested: coarse keeps low, fine adds high
    for s, side in enumerate(sides):
        open_freq = rope.space_freq[mask[s]]
        # adjacent cells of scale s are 1/side apart: an open channel turns at most half a turn
        assert (open_freq / side <= math.pi * (1 + 1e-5)).all()
        # a closed channel is not rotated, wherever the token is
        ang = _groups(rope, _angles(rope, 0, s, side - 1, side - 1))
        assert torch.equal(ang["h"][~mask[s]], torch.zeros(int((~mask[s]).sum())))


@pytest.mark.parametrize("mode", ["pc", "scale_index"])
def test_scores_depend_only_on_relative_offsets_within_a_scale(mode):
    rope = PyramidRope(HEAD_DIM, mode, [1, 2, 4, 8])
    g = torch.Generator().manual_seed(0)
    q, k = torch.randn(HEAD_DIM, generator=g), torch.randn(HEAD_DIM, generator=g)
    for s, (pq, pk) in enumerate([((0, 0), (0, 0)), ((1, 0), (0, 1)), ((3, 1), (0, 2))]):
        s += 1  # scales 1..3
        base = _score(rope, q, k, (5, s, *pq), (2, s, *pk))
        for dt, dh, dw in [(1, 0, 0), (0, 1, 0), (0, 0, 1), (7, -2, 3)]:
            shifted = _score(
                rope, q, k, (5 + dt, s, pq[0] + dh, pq[1] + dw), (2 + dt, s, pk[0] + dh, pk[1] + dw)
            )
            assert torch.allclose(shifted, base, atol=1e-5, rtol=0), (s, dt, dh, dw)
        # ... while moving the query alone changes the score (the test can fail)
        for moved in [(6, s, *pq), (5, s, pq[0] + 1, pq[1]), (5, s, pq[0], pq[1] + 1)]:
            assert (_score(rope, q, k, moved, (2, s, *pk)) - base).abs() > 1e-3, moved


def test_scale_index_uses_integer_grid_positions_and_pc_does_not():
    sides = [1, 3, 9]
    pc, legacy = PyramidRope(HEAD_DIM, "pc", sides), PyramidRope(HEAD_DIM, "scale_index", sides)
    assert legacy.space_mask.bool().all()  # one geometric bank on every scale, nothing masked
    assert pc.space_freq[0] == pytest.approx(math.pi)
    assert legacy.space_freq[0] == pytest.approx(1.0)  # one radian per grid step
    for rope in (pc, legacy):
        for s in (1, 2):  # the scale rotation is the same in both: s * scale frequencies
            g = _groups(rope, _angles(rope, 0, s, 0, 0))
            assert torch.allclose(g["s"], s * rope.scale_freq)
    # the same integer cell on two scales: identical spatial phase for scale_index, not for pc
    a, b = _pair(legacy, (0, 1, 2, 1), (0, 2, 2, 1))
    assert torch.equal(a["h"], b["h"]) and torch.equal(a["w"], b["w"])
    assert torch.allclose(a["h"], 2 * legacy.space_freq)  # h * omega, not (h + .5) / H
    a, b = _pair(pc, (0, 1, 2, 1), (0, 2, 2, 1))
    assert (a["h"][0] - b["h"][0]).abs() > 0.5
    assert a["h"][0] == pytest.approx(math.pi * 2.5 / 3)
    # the same normalised centre (cell 1 of 3, cell 4 of 9): pc agrees, scale_index does not
    a, b = _pair(legacy, (0, 1, 1, 1), (0, 2, 4, 4))
    assert (a["h"] - b["h"]).abs().max() > 1.0
    a, b = _pair(pc, (0, 1, 1, 1), (0, 2, 4, 4))
    assert torch.allclose(a["h"][:3], b["h"][:3], atol=1e-6)


def test_none_does_not_rotate_and_rotations_keep_norms():
    x = torch.randn(2, 2, 5, HEAD_DIM)
    none = PyramidRope(HEAD_DIM, "none", [1, 2])
    ang = none.angles(
        torch.arange(5),
        torch.zeros(5),
        torch.arange(5),
        torch.arange(5),
        torch.ones(5, dtype=torch.bool),
    )
    assert torch.equal(ang, torch.zeros(5, none.pairs))
    assert torch.equal(none.apply(x, *none.cos_sin(ang)), x)
    pc = PyramidRope(HEAD_DIM, "pc", [1, 2])
    ang = pc.angles(
        torch.arange(5),
        torch.ones(5),
        torch.arange(5) % 2,
        torch.zeros(5),
        torch.ones(5, dtype=torch.bool),
    )
    y = pc.apply(x, *pc.cos_sin(ang))
    assert torch.allclose(y.norm(dim=-1), x.norm(dim=-1), atol=1e-5)
    assert (y - x).abs().max() > 0.1


def test_planner_tokens_of_a_patch_embedded_scale_use_their_token_grid():
    # tiny config: planner_grid 4, so scale 3 (8x8) enters as a 4x4 grid of 2x2 patches; its
    # tokens cover the same regions as scale 2's, and get the same spatial phase on shared bands
    model = tiny_model(rope="pc", planner_dim=64, planner_heads=2)
    planner = model.planner
    rope, st = planner.rope, planner._static
    ang = rope.angles(
        torch.zeros(planner.block_len), st["scale"], st["h"], st["w"], st["spatial"], st["side"]
    )
    shared = rope.space_mask[2].bool() & rope.space_mask[3].bool()
    assert shared.any() and not torch.equal(rope.space_mask[2], rope.space_mask[3])
    s2 = [i for i in range(planner.block_len) if st["scale"][i] == 2 and st["spatial"][i]]
    s3 = [i for i in range(planner.block_len) if st["scale"][i] == 3 and st["spatial"][i]]
    assert len(s2) == len(s3) == 16
    b = rope.n_time + rope.n_scale
    for axis in range(2):  # h, then w
        space = slice(b + axis * rope.n_space, b + (axis + 1) * rope.n_space)
        assert torch.allclose(ang[s2][:, space][:, shared], ang[s3][:, space][:, shared])
    # readout and action tokens have no spatial rotation
    free = ~st["spatial"]
    assert torch.equal(ang[free][:, b:], torch.zeros(int(free.sum()), rope.pairs - b))


@pytest.mark.parametrize("mode", ["none", "pc", "scale_index"])
def test_renderer_knows_token_positions_only_through_the_rotary_coordinates(mode):
    # Without rotations the renderer is equivariant to a permutation of a scale's tokens; with
    # either rotary coordinate system it is not.
    model = perturb(tiny_model(rope=mode)).eval()
    cfg, s = model.cfg, 2
    side, c = cfg.scales[s], cfg.latent_channels
    g = torch.Generator().manual_seed(3)
    x = torch.randn(2, c, side, side, generator=g)
    ctx = torch.randn(2, model.renderer.context_channels, side, side, generator=g)
    h = torch.randn(2, 1, cfg.planner_dim, generator=g)
    tau, act = torch.full((2, 1), 0.3), torch.randn(2, 2, generator=g)
    perm = torch.randperm(side * side, generator=g)

    def shuffle(z):
        return z.flatten(2)[:, :, perm].view_as(z)

    with torch.no_grad():
        out = model.renderer([x], tau, [ctx], h, act, [s]).velocity[0]
        out_p = model.renderer([shuffle(x)], tau, [shuffle(ctx)], h, act, [s]).velocity[0]
    gap = (out_p - shuffle(out)).abs().max()
    if mode == "none":
        assert gap < 1e-5
    else:
        assert gap > 1e-3
