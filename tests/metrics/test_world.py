"""World-model-native metrics of paper section IV-D (eq. 29-33) and E_s(a): the formulas on
hand-made latents, the model probes on a tiny world model, and the choice of counterfactual
action chunks (the validity mask ||a - ã||_2 > delta_a)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sampo.data.store import EpisodeStore
from sampo.evaluation.context import EvalContext, EvalOptions
from sampo.evaluation.eval_data import EvalData
from sampo.evaluation.native import world_metrics
from sampo.evaluation.noop import noop_metrics
from sampo.evaluation.probes import Anchors, control_split, counterfactual_probe, flow_probe
from sampo.evaluation.protocols import get_protocol
from sampo.metrics.world import (
    NOOP_EPS,
    action_alignment,
    action_energy,
    counterfactual_accuracy,
    drift,
    drift_curve,
    noop_residual,
    pyramid_rms,
)
from sampo.world.pooling import LatentPool
from tests.helpers.tiny_world import tiny_model, tiny_tokenizer, write_store

torch.set_num_threads(1)

SCALES = [1, 2, 4]
CHANNELS = 4


def _pyramid(lead: tuple[int, ...], seed: int, scales=SCALES) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(*lead, CHANNELS, s, s, generator=g) for s in scales]


def _pool() -> LatentPool:
    return LatentPool(SCALES, CHANNELS, dim=32, pool_side=2)


# ---------------------------------------------------------------------------------- distance


def test_pyramid_rms_is_zero_for_equal_pyramids_and_the_shift_for_a_constant_offset():
    a = _pyramid((3, 5), seed=0)
    assert torch.equal(pyramid_rms(a, a), torch.zeros(3, 5, dtype=torch.float64))
    shifted = [z + 0.25 for z in a]
    assert torch.allclose(pyramid_rms(shifted, a), torch.full((3, 5), 0.25, dtype=torch.float64))
    # the RMS over all elements: one scale off by 1, the others exact
    n = [CHANNELS * s * s for s in SCALES]
    one_off = [a[0], a[1] + 1.0, a[2]]
    want = math.sqrt(n[1] / sum(n))
    assert torch.allclose(pyramid_rms(one_off, a), torch.full((3, 5), want, dtype=torch.float64))
    with pytest.raises(ValueError, match="scale count"):
        pyramid_rms(a[:2], a)


# ---------------------------------------------------------------------------------- AA_cos


def test_aa_cos_is_one_for_the_truth_and_minus_one_for_its_negation():
    pool, cur, target = _pool(), _pyramid((6,), 1), _pyramid((6,), 2)
    exact = action_alignment(pool, cur, target, target, min_motion=0.0)
    assert exact.mean == pytest.approx(1.0, abs=1e-9)
    assert exact.per_scale == pytest.approx([1.0] * len(SCALES), abs=1e-9)
    assert exact.pairs == 6 * len(SCALES)
    # predicted displacement = - true displacement: z^ = 2 z_t - z_{t+1}
    negated = [2 * c - t for c, t in zip(cur, target)]
    assert action_alignment(pool, cur, negated, target, 0.0).mean == pytest.approx(-1.0, abs=1e-6)
    # a cosine: the length of the predicted displacement does not matter
    longer = [c + 3.0 * (t - c) for c, t in zip(cur, target)]
    assert action_alignment(pool, cur, longer, target, 0.0).mean == pytest.approx(1.0, abs=1e-6)
    # a model that predicts no motion at all has cosine 0
    assert action_alignment(pool, cur, cur, target, 0.0).mean == pytest.approx(0.0, abs=1e-12)


def test_aa_cos_counts_only_steps_whose_true_pooled_motion_exceeds_the_threshold():
    pool, cur, target = _pool(), _pyramid((8,), 3), _pyramid((8,), 4)
    target = [torch.cat([t[:4], c[4:]]) for t, c in zip(target, cur)]  # steps 4..7: no motion
    wrong = _pyramid((8,), 5)  # unrelated predictions
    pred = [torch.cat([t[:4], w[4:]]) for t, w in zip(target, wrong)]  # exact where it moves
    al = action_alignment(pool, cur, pred, target, min_motion=1e-3)
    assert al.pairs == 4 * len(SCALES) and al.per_scale_pairs == [4] * len(SCALES)
    assert al.mean == pytest.approx(1.0, abs=1e-6)  # the static steps are left out
    none = action_alignment(pool, cur, pred, target, min_motion=1e6)
    assert none.mean is None and none.per_scale == [None] * len(SCALES) and none.pairs == 0


# ---------------------------------------------------------------------------------- CF Acc


def test_cf_acc_scores_wins_losses_and_half_ties():
    d = torch.tensor
    assert counterfactual_accuracy(d([0.1, 0.2]), d([0.3, 0.4])) == 100.0
    assert counterfactual_accuracy(d([0.5, 0.6]), d([0.3, 0.4])) == 0.0
    assert counterfactual_accuracy(d([0.3, 0.4]), d([0.3, 0.4])) == 50.0  # action-blind
    # win, win, tie, loss -> (1 + 1 + 0.5 + 0) / 4
    assert counterfactual_accuracy(d([0.1, 0.1, 0.2, 0.9]), d([0.2, 0.3, 0.2, 0.1])) == 62.5
    # round-off differences are ties, not preferences
    p = d([1.0, 2.0, 3.0], dtype=torch.float64)
    assert counterfactual_accuracy(p, p * (1 + 1e-9)) == 50.0
    assert counterfactual_accuracy(p, p * (1 + 1e-3)) == 100.0
    assert counterfactual_accuracy(d([]), d([])) is None
    with pytest.raises(ValueError, match="D\\+ and D-"):
        counterfactual_accuracy(d([0.1, 0.2]), d([0.1]))


# ---------------------------------------------------------------------------------- No-op Res


def test_noop_residual_is_zero_without_control_and_a_percentage_of_the_drift():
    g = torch.Generator().manual_seed(6)
    v_drift = torch.randn(5, CHANNELS, 4, 4, generator=g)
    assert torch.equal(noop_residual(torch.zeros_like(v_drift), v_drift), torch.zeros(5).double())
    ratio = noop_residual(0.1 * v_drift, v_drift)
    assert torch.allclose(ratio, torch.full((5,), 10.0, dtype=torch.float64), rtol=1e-5)
    # a ratio: the same for both velocities scaled together (up to eps)
    assert torch.allclose(noop_residual(0.7 * v_drift, 7 * v_drift), ratio, rtol=1e-5)
    # eps keeps a vanishing drift finite
    zero = torch.zeros(1, CHANNELS, 2, 2)
    assert noop_residual(zero + 1e-3, zero).item() == pytest.approx(100 * 1e-3 / NOOP_EPS)
    with pytest.raises(ValueError, match="differ"):
        noop_residual(v_drift, v_drift[:, :2])


# ---------------------------------------------------------------------------------- Drift


def test_drift_is_zero_for_a_perfect_rollout_and_follows_the_deviation_curve():
    truth = _pyramid((3, 6), seed=7)
    assert torch.equal(drift_curve(truth, truth), torch.zeros(6, dtype=torch.float64))
    assert drift(drift_curve(truth, truth)) == 0.0
    # deviation growing linearly with the step k: c_k = 0.1 k, everywhere in the pyramid
    k = torch.arange(1, 7, dtype=torch.float32).view(1, 6, 1, 1, 1)
    off = [z + 0.1 * k for z in truth]
    curve = drift_curve(off, truth)
    assert torch.allclose(curve, 0.1 * torch.arange(1, 7, dtype=torch.float64), atol=1e-6)
    assert drift(curve) == pytest.approx(0.35, abs=1e-6)  # mean of 0.1 .. 0.6
    with pytest.raises(ValueError, match="rollouts"):
        drift_curve([z[:, 0] for z in truth], [z[:, 0] for z in truth])
    with pytest.raises(ValueError, match="empty"):
        drift(torch.zeros(0))


# ---------------------------------------------------------------------------------- E_s(a)


def test_action_energy_is_the_rms_of_the_velocity_change():
    g = torch.Generator().manual_seed(8)
    v = torch.randn(4, CHANNELS, 2, 2, generator=g)
    assert torch.equal(action_energy(v, v), torch.zeros(4, dtype=torch.float64))
    assert torch.allclose(action_energy(v + 0.5, v), torch.full((4,), 0.5, dtype=torch.float64))


# ---------------------------------------------------------------------------------- probes


def _anchors(model, batch: int = 6, steps: int = 2, seed: int = 9, actions=None) -> Anchors:
    cfg = model.cfg
    g = torch.Generator().manual_seed(seed)
    lat = [
        torch.randn(batch, 2 + steps, cfg.latent_channels, s, s, generator=g) for s in cfg.scales
    ]
    if actions is None:
        actions = torch.rand(batch, 1 + steps, cfg.action_dim, generator=g) * 2 - 1
    return Anchors(
        [z[:, :2] for z in lat],
        actions[:, :1] if cfg.action_conditioned else None,
        [z[:, 2:] for z in lat],
        actions[:, 1:] if cfg.action_conditioned else None,
    )


def _awake(model, sensitive: bool = False, seed: int = 0):
    """A tiny model as after some training: the zero-initialised layers (drift head, adaptive
    norms) get small random weights, so the drift velocity is not 0. ``sensitive`` opens the
    ACVF control path (eta_s = 0 at initialisation) and strengthens it; otherwise the model is
    made blind to actions everywhere: eta_s = 0 and the planner's action input is cut."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("acvf.eta"):
                p.fill_(1.0 if sensitive else 0.0)
            elif p.abs().max() == 0:
                p.copy_(0.05 * torch.randn(p.shape, generator=g))
            if sensitive and name.endswith("acvf.basis"):
                p.mul_(30.0)
            if not sensitive and name.startswith("planner.action_in.fc2"):
                p.zero_()
    return model


def test_cf_acc_of_a_model_that_ignores_the_action_is_50_percent():
    # eta_s = 0 and no action into the planner: the rollout does not depend on the action
    blind = _awake(tiny_model())
    a = _anchors(blind)
    negatives = -a.actions
    cf = counterfactual_probe(blind, a, negatives, seed=3)
    # same history, planner state and sampling noise: the two futures are identical
    assert torch.equal(cf.d_factual, cf.d_counterfactual)
    assert counterfactual_accuracy(cf.d_factual, cf.d_counterfactual) == 50.0
    # the same probe on a model that reads the action separates the two chunks
    sensitive = _awake(tiny_model(), sensitive=True)
    cf2 = counterfactual_probe(sensitive, a, negatives, seed=3, compare="mean")
    assert not torch.allclose(cf2.d_factual, cf2.d_counterfactual, rtol=1e-4)
    with pytest.raises(ValueError, match="compare"):
        counterfactual_probe(blind, a, negatives, seed=3, compare="first")
    with pytest.raises(ValueError, match="shape"):
        counterfactual_probe(blind, a, negatives[:, :1], seed=3)


def test_flow_probe_energy_and_noop_residual_vanish_where_the_action_cannot_act():
    blind = _awake(tiny_model())
    fd = flow_probe(blind, _anchors(blind), seed=0)
    assert fd.action_energy.shape == (6, 4) and torch.all(fd.action_energy == 0)
    assert torch.all(fd.noop_residual == 0)  # eta_s = 0: no control residual

    sensitive = _awake(tiny_model(), sensitive=True)
    moving = flow_probe(sensitive, _anchors(sensitive), seed=0)
    assert torch.all(moving.action_energy > 1e-4) and torch.all(moving.noop_residual > 1e-3)
    null = _anchors(sensitive, actions=torch.zeros(6, 3, 2))  # ā = 0: the no-op a_∅
    still = flow_probe(sensitive, null, seed=0)
    assert torch.all(still.action_energy == 0) and torch.all(still.noop_residual == 0)

    # an action-free model: v^s does not take an action, so E_s = 0; no control residual
    free = _awake(tiny_model("action_conditioned=false"))
    fd_free = flow_probe(free, _anchors(free), seed=0)
    assert torch.all(fd_free.action_energy == 0) and fd_free.noop_residual is None


def _velocity_inputs(model, scale: int = 2, seed: int = 5):
    """x_tau, context, history and planner state of one scale, as flow_probe builds them."""
    a = _anchors(model, batch=4, seed=seed)
    ctx = a.context
    states = model.predict_states(ctx, a.context_actions)
    coarse = [ctx[k][:, -1] for k in range(scale)]  # stand-ins for the finished coarser scales
    history = model.history_frames([ctx[scale][:, i] for i in range(ctx[0].shape[1])])
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(ctx[scale][:, -1].shape, generator=g)
    return x, scale, coarse, history, states[scale][:, -1]


@pytest.mark.parametrize(
    "overrides",
    [(), ("acvf_in_blocks=false",), ("action_mode=concat",), ("action_mode=adaln",)],
    ids=["acvf-in-blocks", "acvf-head-only", "passive-concat", "passive-adaln"],
)
@torch.no_grad()
def test_the_metrics_drift_does_not_depend_on_the_action_in_any_mode(overrides):
    model = _awake(tiny_model(*overrides), sensitive=True)
    x, s, coarse, history, h = _velocity_inputs(model)
    g = torch.Generator().manual_seed(1)
    a1, a2 = (torch.rand(4, 2, generator=g) * 2 - 1 for _ in range(2))
    one = control_split(model, x, 0.5, s, coarse, history, h, a1)
    two = control_split(model, x, 0.5, s, coarse, history, h, a2)
    assert torch.equal(one.drift, two.drift)  # v(., a_∅): the same whatever a is
    assert not torch.allclose(one.control, two.control)  # the action does act
    assert torch.allclose(one.velocity.double(), one.drift.double() + one.control, atol=1e-6)
    if model.cfg.uses_acvf and model.cfg.acvf_in_blocks:
        # the ACVF head's own split is what the metric must not read: the blocks' control
        # residuals feed the hidden state its drift head sees, so that "drift" moves with a
        head = [model.velocity(x, 0.5, s, coarse, history, h, a) for a in (a1, a2)]
        assert not torch.allclose(head[0].drift_velocity[0], head[1].drift_velocity[0])


def test_noop_residual_counts_the_control_effect_of_the_blocks_too():
    # ACVF in the blocks, none left in the head: the head's own residual is exactly 0, so the old
    # reading (head residual / head drift) gave No-op Res. = 0 although the action moves v
    model = _awake(tiny_model(), sensitive=True)
    with torch.no_grad():
        model.renderer.head_acvf.eta.zero_()
    x, s, coarse, history, h = _velocity_inputs(model)
    out = model.velocity(x, 0.5, s, coarse, history, h, torch.full((4, 2), 0.01))
    assert torch.all(out.control_residual[0] == 0)
    fd = flow_probe(model, _anchors(model, actions=torch.full((6, 3, 2), 0.01)), seed=0)
    assert torch.all(fd.action_energy > 0)
    assert torch.all(fd.noop_residual > 0)
    # a passive model has a No-op residual as well (the paper's Table V reports one)
    passive = _awake(tiny_model("action_mode=concat"), sensitive=True)
    fd = flow_probe(passive, _anchors(passive, actions=torch.full((6, 3, 2), 0.01)), seed=0)
    assert fd.noop_residual is not None and torch.all(fd.noop_residual > 0)


def test_noop_res_is_read_on_near_null_non_zero_steps_only(tmp_path):
    # two episodes: one holds with exact zeros, the other with a controller's small jitter
    rng = np.random.default_rng(0)
    still = np.zeros((12, 2))
    jitter = rng.uniform(-0.01, 0.01, size=(12, 2))
    data = EvalData(
        EpisodeStore.open(_action_store(tmp_path / "mixed", [still, jitter])), "test",
        [1, 2, 4, 8], tiny_tokenizer(),
    )  # fmt: skip
    assert data.noop_points(2, None) == [(e, t) for e in (0, 1) for t in range(1, 12)]
    assert data.noop_points(2, None, exact=True) == [(0, t) for t in range(1, 12)]
    assert data.noop_points(2, None, exact=False) == [(1, t) for t in range(1, 12)]
    proto = get_protocol("pusht-fast", ["cf_clips=4"])
    model = _awake(tiny_model(), sensitive=True)
    ctx = EvalContext(model, tiny_tokenizer(), data, proto, EvalOptions(progress=False))
    out = noop_metrics(ctx, seed=0)
    # exact zeros alone would give 0 by construction; the jittered steps do not
    assert out.noop_res > 0 and ctx.counts["noop_steps"] == 4
    assert ctx.counts["noop_exact_zero_steps"] == 11 and ctx.counts["noop_near_null_steps"] == 22
    assert "11 of 22 near-null steps (50.0 %)" in ctx.notes["noop_res"]
    # read in float32 whatever the model's inference dtype (bf16 rounding is the effect's size)
    bf16 = _awake(tiny_model(), sensitive=True)
    bf16.cfg.inference_dtype = "bfloat16"
    ctx = EvalContext(bf16, tiny_tokenizer(), data, proto, EvalOptions(progress=False))
    assert noop_metrics(ctx, seed=0).noop_res == out.noop_res
    # only exact zeros: nothing to measure, and the note says why
    zeros = EvalData(
        EpisodeStore.open(_action_store(tmp_path / "zeros", [still])), "test", [1, 2, 4, 8],
        tiny_tokenizer(),
    )  # fmt: skip
    ctx = EvalContext(model, tiny_tokenizer(), zeros, proto, EvalOptions(progress=False))
    assert noop_metrics(ctx, seed=0).noop_res is None
    assert "by construction" in ctx.notes["noop_res"]


# ---------------------------------------------------------------------------------- CF validity


def _action_store(root: Path, episodes: list[np.ndarray], test: list[int] | None = None) -> Path:
    """A store of black 64x64 frames with the given actions ``(T-1, 2)`` in [-1, 1]."""
    eps = [(np.zeros((len(a) + 1, 64, 64, 3), dtype=np.uint8), a) for a in episodes]
    ids = list(range(len(episodes)))
    write_store(root, eps, {"test": ids if test is None else test})
    return root


def test_counterfactual_chunks_respect_the_action_distance_threshold(tmp_path):
    rng = np.random.default_rng(0)
    eps = [rng.uniform(-1, 1, size=(20, 2)) for _ in range(3)]
    data = EvalData(
        EpisodeStore.open(_action_store(tmp_path, eps)), "test", [1, 2], tiny_tokenizer()
    )
    points = data.windows(2, 3, 12)
    for delta in (0.5, 1.5):
        negs = data.mismatched_chunks(points, 3, delta, count=2)
        assert all(n is not None for n in negs)
        for (ep, t), chosen in zip(points, negs):
            factual = data.actions(ep)[t : t + 3]
            assert all(float((c - factual).norm()) > delta for c in chosen)
            assert float((chosen[0] - chosen[1]).norm()) > delta
    # no chunk of the data is that far away: no valid pair
    assert data.mismatched_chunks(points, 3, 100.0) == [None] * len(points)


def test_identical_actions_give_no_counterfactual_pair_and_cf_acc_is_null(tmp_path):
    same = np.tile([[0.5, -0.5]], (20, 1))
    store = EpisodeStore.open(_action_store(tmp_path, [same, same]))
    data = EvalData(store, "test", [1, 2, 4, 8], tiny_tokenizer())
    # ||a - ã||_2 = 0 is not above delta_a, even for delta_a = 0
    assert data.mismatched_chunks(data.windows(2, 1, 4), 1, 0.0) == [None] * 4
    proto = get_protocol("pusht-fast", ["cf_clips=4", "cf_delta_a=0.0"])
    model = _awake(tiny_model(), sensitive=True)
    ctx = EvalContext(model, tiny_tokenizer(), data, proto, EvalOptions(progress=False))
    out = world_metrics(ctx, seed=0)
    assert out.cf_acc is None and "distinct actions" in ctx.notes["cf_acc"]
    assert ctx.counts["cf_pairs"] == 0 and "4 of 4 points" in ctx.notes["cf_pairs"]
    # black frames never move: no step for AA_cos either, and the reason is given
    assert out.aa_cos is None and "no step with true pooled motion" in ctx.notes["aa_cos"]
