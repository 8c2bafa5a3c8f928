"""Fourier action features and absolute grid positions (ours, sampo.world.action_features): the
no-op guarantee of eq. (13) survives both; the paper's renderer has no absolute position (a
spatially uniform input gives a uniform velocity), ``renderer_abs_pos`` gives it one; both save
and load."""

import pytest
import torch

from sampo.world.action_features import GridPosition, cell_centres, fourier_action, fourier_width
from sampo.world.acvf import ActionEncoder
from sampo.world.persist import load_pretrained, save_pretrained
from tests.world.testkit import perturb, tiny_model, train_steps

OPTS = dict(action_fourier=3, renderer_abs_pos=True)


def _uniform_velocity(model, action, scale=2, seed=0):
    """Velocity on a scale whose x_tau, coarse scales and history are constant over the grid."""
    g = torch.Generator().manual_seed(seed)
    cfg = model.cfg
    c, b = cfg.latent_channels, action.shape[0]

    def flat(side):
        return torch.randn(b, c, 1, 1, generator=g).expand(b, c, side, side).contiguous()

    x_tau = flat(cfg.scales[scale])
    coarse = [flat(cfg.scales[s]) for s in range(scale)]
    hist = flat(cfg.scales[scale]).unsqueeze(1).expand(b, cfg.renderer_history, c, -1, -1)
    h = torch.randn(b, cfg.planner_dim, generator=g)
    tau = torch.rand(b, generator=g)
    return model.velocity(x_tau, tau, scale, coarse, hist.contiguous(), h, action)


def test_fourier_features_vanish_at_zero_and_have_the_stated_width():
    a = torch.tensor([[0.0, 0.0], [0.3, -1.2]])
    f = fourier_action(a, 4)
    assert f.shape == (2, fourier_width(2, 4)) == (2, 18)
    assert torch.equal(f[0], torch.zeros(18))
    assert f[1].abs().min() > 0  # every feature responds to a generic action
    assert torch.equal(fourier_action(a, 0), a)  # 0 octaves: the paper's raw input
    psi = perturb(ActionEncoder(2, 16, fourier=4), std=1.0)
    assert torch.equal(psi(torch.zeros(5, 2)), torch.zeros(5, 16))


def test_noop_residual_stays_exactly_zero_with_both_options_after_training():
    model = train_steps(tiny_model(lambda_noop=0.0, **OPTS), 6)
    zero = torch.zeros(3, 2)
    for scale in range(model.cfg.num_scales):
        out = _uniform_velocity(model, zero, scale)
        assert torch.equal(out.control_residual[0], torch.zeros_like(out.velocity[0]))
    assert _uniform_velocity(model, torch.full((3, 2), 0.4)).control_residual[0].abs().max() > 0


@pytest.mark.parametrize("abs_pos", [False, True])
def test_only_renderer_abs_pos_lets_a_uniform_input_give_a_non_uniform_velocity(abs_pos):
    model = perturb(tiny_model(action_fourier=3, renderer_abs_pos=abs_pos), std=0.2).eval()
    with torch.no_grad():
        v = _uniform_velocity(model, torch.full((2, 2), 0.5)).velocity[0]  # (B, C, H, W)
    spread = float((v - v.mean((-2, -1), keepdim=True)).abs().max())
    if abs_pos:
        assert spread > 1e-3
    else:  # PC-RoPE alone: attention over identical tokens is translation-blind
        assert spread < 1e-5


def test_grid_position_starts_at_zero_and_tells_cells_apart():
    pos = GridPosition(16, [1, 2, 4, 8])
    assert torch.equal(pos([3], torch.device("cpu"), torch.float32), torch.zeros(64, 16))
    feats = pos._feats[3]
    assert torch.cdist(feats, feats).add(torch.eye(64) * 9).min() > 0.1  # no two cells alike
    c = cell_centres(2)
    assert torch.allclose(c, torch.tensor([[-0.5, -0.5], [-0.5, 0.5], [0.5, -0.5], [0.5, 0.5]]))


def test_both_options_save_and_load(tmp_path):
    model = perturb(tiny_model(**OPTS), std=0.1).eval()
    loaded = load_pretrained(save_pretrained(model, tmp_path / "m"))
    assert loaded.cfg.action_fourier == 3 and loaded.cfg.renderer_abs_pos
    a = torch.full((2, 2), 0.3)
    with torch.no_grad():
        assert torch.equal(
            _uniform_velocity(model, a).velocity[0], _uniform_velocity(loaded, a).velocity[0]
        )


def test_action_scale_is_a_factor_on_psi_input_that_keeps_psi_zero_at_the_noop(tmp_path):
    """``action_scale`` (ours): psi reads s * ā, i.e. the same as fc1's weights times s, and
    psi(0) = 0 still; it saves and loads, and a model saved before it loads as 1."""
    psi1 = perturb(ActionEncoder(2, 16), std=0.5)
    psi3 = ActionEncoder(2, 16, scale=3.0)
    psi3.load_state_dict(psi1.state_dict())
    a = torch.tensor([[0.3, -0.7], [0.0, 0.0]])
    with torch.no_grad():
        scaled = ActionEncoder(2, 16)
        scaled.load_state_dict(psi1.state_dict())
        scaled.fc1.weight.mul_(3.0)
        assert torch.allclose(psi3(a), scaled(a), atol=1e-6)
        assert not torch.allclose(psi3(a), psi1(a))
        assert torch.equal(psi3(torch.zeros(4, 2)), torch.zeros(4, 16))
    model = perturb(tiny_model(action_scale=2.5), std=0.1).eval()
    loaded = load_pretrained(save_pretrained(model, tmp_path / "m"))
    assert loaded.cfg.action_scale == 2.5
    import json

    meta = json.loads((tmp_path / "m" / "world_model.json").read_text())
    meta["config"].pop("action_scale")
    (tmp_path / "m" / "world_model.json").write_text(json.dumps(meta))
    assert load_pretrained(tmp_path / "m").cfg.action_scale == 1.0
