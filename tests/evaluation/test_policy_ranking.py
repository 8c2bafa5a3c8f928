"""Inside the world model the camera policies' absolute targets become relative commands at the
model's own estimate of the agent: a hold policy, which targets where it sees the agent, sends
(near) no-op commands; both runs start from the same real context frames of gym-pusht's reset."""

from __future__ import annotations

import numpy as np
import pytest

import sampo.evaluation.policy_ranking as pr
from sampo.control.real_sim import episode_seeds, make_env
from sampo.control.vector_env import WorldModelVectorEnv
from sampo.core.config import ConfigError
from sampo.evaluation.pusht_world import open_pusht_world
from tests.helpers.pusht_world import save_pusht_checkpoint, write_pusht_store


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_pusht_store(tmp_path_factory.mktemp("rank") / "data")


@pytest.mark.parametrize("overrides", [(), ("proprio_dim=0",)])
def test_hold_sends_no_op_commands_inside_the_model(store, tmp_path, monkeypatch, overrides):
    world = open_pusht_world(save_pusht_checkpoint(tmp_path / "m", *overrides), store)
    cfg = pr.RankingConfig(policies=["hold", "random"], episodes=2, steps=5, chunk=2, batch=2)
    real, contexts, agents = pr.real_runs(world, "hold", cfg)
    assert contexts.shape == (2, 2, 64, 64, 3)
    env = make_env(64)
    for i, (r, c) in enumerate(zip(real, contexts)):  # gym-pusht's reset of the episode's seed,
        obs, _ = env.reset(seed=episode_seeds(0, i)[0])  # then one hold step
        np.testing.assert_array_equal(c[0], obs["pixels"])
        np.testing.assert_array_equal(r.frames[:2], c)
    sent, resets = [], []
    step, reset = WorldModelVectorEnv.step, WorldModelVectorEnv.reset
    monkeypatch.setattr(
        WorldModelVectorEnv, "step", lambda self, a: sent.append(np.array(a)) or step(self, a)
    )
    monkeypatch.setattr(
        WorldModelVectorEnv,
        "reset",
        lambda self, **k: resets.append(k["options"]) or reset(self, **k),
    )
    monkeypatch.setattr(world.model.heads, "success", None)  # no early success: all 5 steps
    imag = pr.imagined_runs(world, "hold", cfg, contexts, agents)
    np.testing.assert_array_equal(resets[0]["frames"], contexts)  # the same context frames
    assert np.all(resets[0]["actions"] == 0)
    if world.heads["proprio"]:
        np.testing.assert_allclose(resets[0]["state"], agents)
        # at a chunk's start the policy targets where the head says the agent is, plus jitter
        # (std 0.5): a no-op command; within the chunk the untrained head's estimate moves
        assert np.abs(np.stack(sent[:: cfg.chunk])).max() < 4.0
    assert len(sent) == 5 and [r.steps for r in imag] == [5, 5]
    assert all(r.frames.shape == (7, 64, 64, 3) for r in imag)
    for r in imag:
        assert 0.0 <= r.final_coverage <= 0.95
        # the coverage trace: one value per step, its last the final coverage
        assert len(r.coverage) == 5 and r.coverage[-1] == pytest.approx(r.final_coverage)
    for r in real:
        assert len(r.coverage) == r.steps and r.coverage[-1] == pytest.approx(r.final_coverage)


def test_detector_score_reads_the_coverage_of_the_last_imagined_frame(store, tmp_path):
    """``imagined_score=detector`` on a model that has a reward head: each imagined episode's
    final coverage is gym-pusht's coverage of the block the detector finds in its last frame,
    success is that coverage above the threshold, and the head's return is still kept;
    ``auto`` picks the reward head on this model."""
    from sampo.control.frame_coverage import FrameCoverage

    world = open_pusht_world(save_pusht_checkpoint(tmp_path / "m"), store)
    cfg = pr.RankingConfig(policies=["hold", "random"], episodes=2, steps=3, chunk=2, batch=2)
    assert pr.score_kind(world, cfg) == "reward"
    cfg.imagined_score = "detector"
    assert pr.score_kind(world, cfg) == "detector"
    _, contexts, agents = pr.real_runs(world, "random", cfg)
    imag = pr.imagined_runs(world, "random", cfg, contexts, agents)
    scorer = FrameCoverage()
    for r in imag:
        cov, found = scorer(r.frames[-1])
        assert r.block_found == bool(found)
        assert r.final_coverage == pytest.approx(float(cov))
        assert r.success == (r.final_coverage > scorer.threshold)
        assert r.ret is not None
    scorer.close()
    summary = pr.summarize(imag)
    assert summary["block_not_found"] == sum(not r.block_found for r in imag)
    cfg.imagined_score = "nonsense"
    with pytest.raises(ConfigError, match="imagined_score"):
        cfg.validate()
