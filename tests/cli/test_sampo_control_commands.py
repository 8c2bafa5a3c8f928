"""``sampo simulate`` / ``sampo plan`` on a SAMPO checkpoint (``model.family=sampo``, no task
heads): simulate scores the imagined episodes with the detector on the last imagined frame
(``--imagined-score auto``), and ``--imagined-score reward`` is refused in one line saying why;
``plan`` with the detector-shaped score needs no head and runs through the model's own rollout."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sampo.cli import main
from sampo.control.frame_coverage import FrameCoverage
from sampo.data.store import EpisodeStore
from tests.helpers.pusht_world import write_pusht_store
from tests.world.test_sampo_baseline import _vq_tokenizer, tiny_sampo

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def sampo_pusht(tmp_path_factory):
    root = tmp_path_factory.mktemp("sampo_pusht")
    store = write_pusht_store(root / "data")
    s = EpisodeStore.open(store)
    frames = np.concatenate([s.episode(i).frames for i in s.episode_ids()])
    tok = _vq_tokenizer(frames)
    model = tiny_sampo(seed=1, latent_channels=8)
    model.codebook.copy_from(tok)
    model.save_pretrained(root / "ckpt", tokenizer=tok)
    return root, store, root / "ckpt"


def test_simulate_scores_a_sampo_model_with_the_detector(sampo_pusht, capsys):
    root, store, ckpt = sampo_pusht
    out = root / "sim"
    args = ["simulate", str(ckpt), "--data", str(store), "--out", str(out), "--episodes", "2",
            "--steps", "3", "--chunk", "2", "--policies", "hold", "random", "--batch", "2",
            "--videos", "0", "--quiet"]  # fmt: skip
    assert main(args) == 0
    assert "imagined score: detector" in capsys.readouterr().out
    r = json.loads((out / "ranking.json").read_text())
    assert r["imagined_score"] == "detector" and r["settings"]["imagined_score"] == "auto"
    assert r["heads"] == {"reward": False, "success": False, "proprio": False}
    assert "reward head" in r["notes"]["imagined.return"]
    scorer = FrameCoverage()
    for name in ("hold", "random"):
        p = r["policies"][name]
        m = p["imagined"]
        assert m["return"] is None and p["real"]["return"] is not None
        assert 0 <= p["block_not_found"] <= 2 and p["block_not_found"] == m["block_not_found"]
        assert 0.0 <= m["final_coverage"] <= 1.0 and len(m["per_episode_final_coverage"]) == 2
        eps = json.loads((out / "parts" / f"{name}.json").read_text())["episodes"]
        lost = [not e["imagined"]["block_found"] for e in eps]
        assert sum(lost) == p["block_not_found"]
        for e in eps:  # a lost block scores 0; success is gym-pusht's rule on the coverage
            im = e["imagined"]
            assert im["block_found"] or im["final_coverage"] == 0.0
            assert im["success"] == (im["final_coverage"] > scorer.threshold)
    scorer.close()
    md = (out / "ranking.md").read_text()
    assert "Imagined score: detector" in md and "block not found" in md
    assert "imagined.return: null" in md


def test_simulate_refuses_the_reward_score_without_a_reward_head(sampo_pusht, capsys):
    root, store, ckpt = sampo_pusht
    args = ["simulate", str(ckpt), "--data", str(store), "--out", str(root / "sim_r"),
            "--imagined-score", "reward", "--quiet"]  # fmt: skip
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "reward head" in err and "model.family=sampo" in err
    assert not (root / "sim_r" / "ranking.json").exists()
    args = ["plan", str(ckpt), "--data", str(store), "--out", str(root / "p"), "--objective",
            "reward", "--quiet"]  # fmt: skip
    assert main(args) == 2 and "model.family=sampo" in capsys.readouterr().err


def test_plan_runs_mpc_with_a_sampo_world_model(sampo_pusht):
    root, store, ckpt = sampo_pusht
    out = root / "plan"
    args = ["plan", str(ckpt), "--data", str(store), "--out", str(out), "--episodes", "1",
            "--steps", "4", "--samples", "4", "--horizon", "2", "--iterations", "1",
            "--replan", "2", "--methods", "world_model", "random", "--quiet"]  # fmt: skip
    assert main(args) == 0
    r = json.loads((out / "mpc.json").read_text())
    wm = r["world_model"]
    assert wm["steps"] <= 4 and np.isfinite(wm["final_coverage"])
    assert wm["decisions_per_episode"] == 2
    assert r["heads"] == {"reward": False, "success": False, "proprio": False}
