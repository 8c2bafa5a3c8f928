"""``sampo rollout``: the imagined episode beside the real one (tiny model on a small real PushT
store): frame count, the strip's panels against an independent rollout, PSNR, actions files."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from sampo.apps.annotate import BAR, enlarge
from sampo.apps.rollout_video import RolloutVideoConfig, rollout_video
from sampo.cli import main
from sampo.control.world_spec import load_world
from sampo.data.actions import ActionNormalizer
from sampo.data.store import EpisodeStore
from sampo.metrics.frames import psnr
from tests.helpers.shipped import fake_run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return fake_run(tmp_path_factory.mktemp("rollout") / "run")


def test_rollout_video_matches_an_independent_rollout(run, tmp_path):
    ckpt, data = run / "world" / "model", run / "data"
    cfg = RolloutVideoConfig(episode=1, start=2, steps=4, strip=4, scale=2)
    res = rollout_video(ckpt, data, tmp_path / "r.mp4", cfg)
    assert res["steps"] == 4 and len(res["psnr"]) == 4
    assert len(iio.imread(res["video"], plugin="pyav")) == 2 + 4  # context + imagined frames
    model, tok = load_world(ckpt)
    store = EpisodeStore.open(data)
    ep = store.episode(1)
    norm = ActionNormalizer.from_meta(store.meta)
    acts = torch.from_numpy(norm.center(np.asarray(ep.actions)))
    out = model.rollout(np.array(ep.frames[2:4])[None], acts[None, 3:7],
                        context_actions=acts[None, 2:3], tokenizer=tok, seed=0)  # fmt: skip
    pred = out.frames[0].clamp(0, 1)
    real = torch.from_numpy(np.array(ep.frames[4:8])).permute(0, 3, 1, 2)
    assert np.allclose(res["psnr"], psnr(pred, real).numpy(), atol=1e-3)
    strip = iio.imread(res["strip"])
    h = 64 * 2 + BAR
    first_imagined = strip[h + 4 + BAR : h + 4 + h, : 64 * 2]  # second row, first panel
    want = enlarge((pred[0] * 255).round().byte().permute(1, 2, 0).numpy(), 2)
    assert np.array_equal(first_imagined, want)


def test_rollout_command_with_an_actions_file(run, tmp_path, capsys):
    actions = tmp_path / "a.json"
    actions.write_text(json.dumps({"actions": [[50.0, 0.0]] * 3 + [[500.0, 0.0]]}))
    out_file = str(tmp_path / "v.mp4")
    rc = main(["rollout", str(run / "world" / "model"), "--data", str(run / "data"),
               "--episode", "0", "--out", out_file, "--actions", str(actions)])  # fmt: skip
    assert rc == 0
    assert (tmp_path / "v.mp4").exists() and (tmp_path / "v.png").exists()
    out = capsys.readouterr().out
    assert '"clipped_actions": 1' in out and "over 4 frames" in out


@pytest.mark.parametrize(
    "content, error",
    [
        ("[[1, 2, 3]]", "shape"),
        ("[[1, NaN]]", "NaN or inf"),
        ("{nope", "unreadable actions"),
    ],
)
def test_bad_actions_files_are_named(run, tmp_path, capsys, content, error):
    f = tmp_path / "a.json"
    f.write_text(content)
    rc = main(["rollout", str(run / "world" / "model"), "--data", str(run / "data"),
               "--out", str(tmp_path / "v.mp4"), "--actions", str(f)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and str(f) in err and error in err


def test_rollout_refuses_a_missing_episode(run, tmp_path, capsys):
    rc = main(["rollout", str(run / "world" / "model"), "--data", str(run / "data"),
               "--episode", "99", "--out", str(tmp_path / "v.mp4")])  # fmt: skip
    assert rc == 2 and "no episode 99" in capsys.readouterr().err


def test_a_start_that_leaves_nothing_to_predict_names_start(run, tmp_path, capsys):
    """careless report 2026-12-25 C6: it blamed --steps ('must be in 1 .. 0')."""
    length = len(EpisodeStore.open(run / "data").episode(0))
    base = ["rollout", str(run / "world" / "model"), "--data", str(run / "data"),
            "--out", str(tmp_path / "v.mp4"), "--context", "2"]  # fmt: skip
    assert main([*base, "--start", str(length - 2)]) == 2
    err = capsys.readouterr().err
    assert f"--start: must be in 0 .. {length - 3}" in err and "--steps" not in err
    assert main([*base, "--start", str(length - 3), "--steps", "1"]) == 0


def test_inference_options_reach_the_model_and_bad_ones_are_refused(
    run, tmp_path, capsys, monkeypatch
):
    """``sampo rollout CKPT model.KEY=VALUE``: the inference options of ``sampo eval`` are set on
    the loaded model; a training option or a bare KEY=VALUE is a one-line error."""
    import argparse

    import sampo.control.world_spec as world_spec
    from sampo.cli.common import inference_overrides

    ckpt, data = run / "world" / "model", run / "data"
    model, _ = load_world(ckpt, inference=["model.action_guidance=2", "model.ode_steps=[1,1,1,1]"])
    assert model.cfg.action_guidance == 2.0 and model.cfg.ode_steps == [1, 1, 1, 1]
    loaded = []
    original = world_spec.load_world
    monkeypatch.setattr(world_spec, "load_world", lambda *a, **k: loaded.append(original(*a, **k))
                        or loaded[-1])  # fmt: skip
    base = ["--data", str(data), "--episode", "1", "--steps", "3", "--out"]
    rc = main(["rollout", str(ckpt), "model.action_guidance=0", *base, str(tmp_path / "c.mp4")])
    assert rc == 0 and loaded[-1][0].cfg.action_guidance == 0.0
    # anywhere after CHECKPOINT, also after other options; each one is applied
    rc = main(["rollout", str(ckpt), "model.action_guidance=3", *base, str(tmp_path / "e.mp4"),
               "model.sample_temperature=0.5"])  # fmt: skip
    assert rc == 0 and loaded[-1][0].cfg.action_guidance == 3.0
    assert loaded[-1][0].cfg.sample_temperature == 0.5
    # an option that argparse took for the optional CHECKPOINT is moved back (shipped model)
    args = argparse.Namespace(checkpoint="model.action_guidance=2",
                              inference=["model.sample_temperature=0.5"])  # fmt: skip
    assert inference_overrides(args) == ["model.action_guidance=2", "model.sample_temperature=0.5"]
    assert args.checkpoint is None
    for bad, named in (
        ("model.renderer_dim=8", "renderer_dim"),
        ("action_guidance=2", "model.KEY"),
    ):
        rc = main(["rollout", str(ckpt), bad, *base, str(tmp_path / "d.mp4")])
        err = capsys.readouterr().err
        assert rc == 2 and named in err and len(err.strip().splitlines()) == 1
    # an option in CHECKPOINT's place (the shipped model by default) is moved back
    ns = argparse.Namespace(checkpoint="model.action_guidance=2", inference=["model.top_k=3"])
    assert inference_overrides(ns) == ["model.action_guidance=2", "model.top_k=3"]
    assert ns.checkpoint is None


def test_an_action_free_model_rolls_out_from_the_context_alone(run, tmp_path, capsys):
    """Careless import report I1: a video model (action_conditioned=false) imagines the episode
    from its context, on a store with actions or without, and refuses an actions file."""
    from tests.helpers.task_world import task_model
    from tests.helpers.tiny_world import tiny_tokenizer

    ckpt = tmp_path / "free"
    task_model("action_conditioned=false").save_pretrained(ckpt, tokenizer=tiny_tokenizer())
    cfg = RolloutVideoConfig(episode=1, start=2, steps=3)
    res = rollout_video(ckpt, run / "data", tmp_path / "f.mp4", cfg)
    assert res["steps"] == 3 and len(res["psnr"]) == 3 and res["actions"].startswith("none")
    model, tok = load_world(ckpt)
    ep = EpisodeStore.open(run / "data").episode(1)
    out = model.rollout(np.array(ep.frames[2:4])[None], None, horizon=3, tokenizer=tok, seed=0)
    real = torch.from_numpy(np.array(ep.frames[4:7])).permute(0, 3, 1, 2)
    assert np.allclose(res["psnr"], psnr(out.frames[0].clamp(0, 1), real).numpy(), atol=1e-3)
    everything = rollout_video(ckpt, run / "data", tmp_path / "g.mp4", RolloutVideoConfig())
    assert everything["steps"] == len(ep) - 2  # every frame after the context
    actions = tmp_path / "a.json"
    actions.write_text(json.dumps([[1.0, 0.0]]))
    rc = main(["rollout", str(ckpt), "--data", str(run / "data"), "--out", str(tmp_path / "h.mp4"),
               "--actions", str(actions)])  # fmt: skip
    assert rc == 2 and "action-free model" in capsys.readouterr().err
