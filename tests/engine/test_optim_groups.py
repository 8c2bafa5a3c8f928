"""AdamW parameter groups: weight decay on matrices only, and a module's own learning-rate scale."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from sampo.engine.config import TrainConfig
from sampo.engine.optim import build_adamw, build_scheduler, lr_factor


class Net(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Linear(4, 4)
        self.heads = nn.Sequential(nn.Linear(4, 1))


def _lr_of(opt, p):
    return next(g["lr"] for g in opt.param_groups if any(q is p for q in g["params"]))


def _decay_of(opt, p):
    return next(g["weight_decay"] for g in opt.param_groups if any(q is p for q in g["params"]))


def test_without_scales_the_groups_are_decayed_matrices_and_plain_vectors():
    net, cfg = Net(), TrainConfig(lr=1e-3, weight_decay=0.1)
    opt = build_adamw(net, cfg)
    assert [len(g["params"]) for g in opt.param_groups] == [2, 2]
    assert _decay_of(opt, net.body.weight) == 0.1 and _decay_of(opt, net.body.bias) == 0.0
    assert all(g["lr"] == 1e-3 for g in opt.param_groups)


def test_a_scaled_module_keeps_its_ratio_under_the_schedule():
    net, cfg = Net(), TrainConfig(lr=1e-2, weight_decay=0.1, steps=20, warmup_steps=5)
    opt = build_adamw(net, cfg, lr_scales={"heads.": 0.1})
    assert _lr_of(opt, net.body.weight) == pytest.approx(1e-2)
    assert _lr_of(opt, net.heads[0].weight) == pytest.approx(1e-3)
    assert _lr_of(opt, net.heads[0].bias) == pytest.approx(1e-3)
    assert _decay_of(opt, net.heads[0].weight) == 0.1 and _decay_of(opt, net.heads[0].bias) == 0.0
    # the default-rate groups come first: the logged lr (group 0) is train.lr's
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-2)
    sched = build_scheduler(opt, cfg)
    for step in range(12):
        opt.step()
        sched.step()
        f = lr_factor(step + 1, 5, 20, cfg.min_lr_ratio)
        assert _lr_of(opt, net.body.weight) == pytest.approx(1e-2 * f)
        assert _lr_of(opt, net.heads[0].weight) == pytest.approx(1e-3 * f)


def test_a_scaled_module_moves_by_its_scale_under_adam():
    """Adam's first step moves each parameter by about its group's lr: a tenth for the heads."""
    net, cfg = Net(), TrainConfig(lr=1e-2, weight_decay=0.0)
    before = {n: p.detach().clone() for n, p in net.named_parameters()}
    opt = build_adamw(net, cfg, lr_scales={"heads.": 0.1})
    net.heads(net.body(torch.randn(8, 4))).pow(2).mean().backward()
    opt.step()
    body = float((net.body.weight.detach() - before["body.weight"]).abs().max())
    head = float((net.heads[0].weight.detach() - before["heads.0.weight"]).abs().max())
    assert body == pytest.approx(1e-2, rel=1e-3) and head == pytest.approx(1e-3, rel=1e-3)


def test_the_longest_matching_prefix_sets_the_scale():
    net, cfg = Net(), TrainConfig(lr=1.0)
    opt = build_adamw(net, cfg, lr_scales={"heads.": 0.1, "heads.0.weight": 0.5})
    assert _lr_of(opt, net.heads[0].weight) == pytest.approx(0.5)
    assert _lr_of(opt, net.heads[0].bias) == pytest.approx(0.1)
    assert _lr_of(opt, net.body.weight) == pytest.approx(1.0)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan")])
def test_a_bad_scale_is_refused_by_name(scale):
    with pytest.raises(ValueError, match="'heads.'"):
        build_adamw(Net(), TrainConfig(), lr_scales={"heads.": scale})
