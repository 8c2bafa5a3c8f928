"""``sampo simulate`` / ``sampo plan`` on a SAMPO checkpoint (``model.family=sampo``): simulate
reads the imagined coverage from a reward head, which the conference model does not have, so it
refuses with one line saying so; ``plan`` with the detector-shaped score needs no head and runs
through the model's own rollout."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sampo.cli import main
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


def test_simulate_refuses_a_sampo_checkpoint_in_one_line_naming_why(sampo_pusht, capsys):
    root, store, ckpt = sampo_pusht
    args = ["simulate", str(ckpt), "--data", str(store), "--out", str(root / "sim"), "--quiet"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "reward head" in err and "model.family=sampo" in err
    assert not (root / "sim" / "ranking.json").exists()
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
