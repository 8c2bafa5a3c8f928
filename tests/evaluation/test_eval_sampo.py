"""``sampo eval`` takes the SAMPO baseline (``model.family=sampo``) unchanged: the same
world-model-native metrics, and those defined on a velocity field (No-op Res., E_s(a)) null with
the reason."""

from __future__ import annotations

import json

import numpy as np
import torch

from sampo.cli import main
from sampo.data.store import EpisodeStore
from sampo.world import WorldModel
from tests.helpers.tiny_world import write_square_store
from tests.world.test_sampo_baseline import _vq_tokenizer, tiny_sampo

torch.set_num_threads(1)


def test_eval_runs_on_a_sampo_checkpoint_and_explains_its_null_metrics(tmp_path, capsys):
    data = write_square_store(tmp_path / "data", episodes=4, length=14)
    store = EpisodeStore.open(data)
    frames = np.concatenate([store.episode(i).frames for i in store.episode_ids()])
    tok = _vq_tokenizer(frames)
    model = tiny_sampo(seed=1, latent_channels=8, sample_temperature=1.0)
    model.codebook.copy_from(tok)
    model.save_pretrained(tmp_path / "ckpt", tokenizer=tok)
    loaded = WorldModel.from_pretrained(tmp_path / "ckpt")
    assert type(loaded).__name__ == "SampoModel"
    plan = torch.zeros(2, 3, 2)
    ctx = torch.from_numpy(frames[None, :1])
    a = loaded.rollout(ctx, plan, tokenizer=tok, seed=3).latents  # the bundled tokenizer
    b = model.rollout(ctx, plan, tokenizer=tok, seed=3).latents  # decodes the motion prompts
    assert all(torch.equal(x, y) for x, y in zip(a, b))

    out = tmp_path / "report"
    rc = main([
        "eval", str(tmp_path / "ckpt"), "--data", str(data), "--out", str(out),
        "--protocol", "pusht-fast", "--quiet", "--no-perceptual", "--no-figures",
        "num_videos=2", "horizon=3", "drift_horizon=4", "cf_clips=6",
    ])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())
    assert 0 <= m["cf_acc"] <= 100 and -1 <= m["aa_cos"] <= 1 and m["drift_100"] > 0
    assert len(m["aa_cos_per_scale"]) == 4 and len(m["drift_curve"]) == 4
    for key in ("noop_res", "action_energy"):
        assert m[key] is None and "no velocity field" in m["notes"][key], key
    assert m["model"]["family"] == "sampo" and m["model"]["ode_steps"] is None

    # inference options of the trained model from the command line: rectification on
    rect = tmp_path / "report-rect"
    args = ["eval", str(tmp_path / "ckpt"), "--data", str(data), "--protocol", "pusht-fast",
            "--quiet", "--no-perceptual", "--no-figures", "num_videos=2", "horizon=3",
            "drift_horizon=4", "cf_clips=6"]  # fmt: skip
    assert main([*args, "--out", str(rect), "model.rectification=true"]) == 0
    r = json.loads((rect / "metrics.json").read_text())
    assert r["model"]["rectification"] is True and "rectification" in r["notes"]["model"]
    assert r["drift_100"] != m["drift_100"]  # the steered rollouts differ
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "bad"), "model.renderer_dim=64"]) == 2
    assert "inference options" in capsys.readouterr().err
