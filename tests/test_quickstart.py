"""``sampo quickstart``: the whole pipeline (collect, tokenizer, latent cache, world model,
evaluation) on a tiny preset, and its resumption: a rerun finds every stage done."""

from __future__ import annotations

import json

import yaml

from sampo.cli import main

TINY_PRESET = {
    "collect": {"episodes": 10, "steps": 20, "seed": 1, "workers": 0},
    "tokenizer": {
        "model": {
            "channels": [8, 16, 16],
            "enc_blocks": [0, 1, 0],
            "dec_blocks": [0, 1, 0],
            "head_channels": 4,
            "norm_groups": 4,
        },  # fmt: skip
        "train": {
            "steps": 6,
            "batch_size": 4,
            "eval_every": 0,
            "precision": "fp32",
            "num_threads": 1,
            "tensorboard": False,
        },
        "stats_frames": 32,
        "eval_frames": 16,
        "lpips_weight": 0.0,
    },  # fmt: skip
    "encode": {"batch_size": 64},
    "model": {
        "planner_dim": 32,
        "planner_depth": 1,
        "planner_heads": 2,
        "renderer_dim": 32,
        "renderer_depth": 1,
        "renderer_heads": 2,
        "ode_steps": [2, 2, 2, 2],
        "action_embed_dim": 16,
        "mask_hidden": 8,
        "head_hidden": 16,
        "max_history": 4,
        "inference_dtype": "float32",
        "flow_target": "delta",
        "sample_temperature": 0.0,
    },  # fmt: skip
    "train": {
        "steps": 3,
        "batch_size": 2,
        "warmup_steps": 1,
        "eval_every": 0,
        "sample_every": 0,
        "tensorboard": False,
        "progress": False,
        "precision": "fp32",
    },  # fmt: skip
    "data": {"context": 2, "horizon": 3, "eval_clips": 4, "sample_clips": 1, "cf_chunk": 2},
}
TINY_PROTOCOL = {"name": "tiny", "context": 2, "horizon": 4, "num_videos": 2, "samples": 1,
                 "drift_horizon": 4, "drift_videos": 1, "cf_clips": 4, "cf_chunk": 2,
                 "split": "test"}  # fmt: skip


def test_quickstart_runs_every_stage_and_a_rerun_resumes(tmp_path, capsys):
    preset, protocol = tmp_path / "tiny.yaml", tmp_path / "tiny-protocol.yaml"
    # the preset's world model would train 9 steps and the data have 12 episodes: the overrides
    # on the command line (the same key=value style as every command's) set 3 and 10
    # (the preset asks for the world model's progress bar, which --quiet turns off)
    longer = dict(TINY_PRESET, train={**TINY_PRESET["train"], "steps": 9, "progress": True},
                  collect={**TINY_PRESET["collect"], "episodes": 12})  # fmt: skip
    preset.write_text(yaml.safe_dump(longer))
    protocol.write_text(yaml.safe_dump(TINY_PROTOCOL))
    out = tmp_path / "qs"
    overrides = ["train.steps=3", "collect.episodes=10"]
    args = ["quickstart", "--out", str(out), "--preset", str(preset), "--protocol",
            str(protocol), "--quiet", *overrides]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((out / "quickstart.json").read_text())
    assert summary["overrides"] == overrides and summary["preset"] == str(preset.resolve())
    assert "train:" not in capsys.readouterr().err  # --quiet
    assert summary["data"]["episodes"] == 10
    assert summary["tokenizer"]["steps"] == 6 and "psnr" in summary["tokenizer"]
    assert summary["latents"]["frames"] == 10 * 21
    assert summary["world"]["status"] == "completed" and summary["world"]["step"] == 3
    ev = summary["eval"]
    for key in ("psnr", "ssim", "lpips", "fvd", "aa_cos", "cf_acc", "noop_res", "drift_100"):
        assert key in ev
    one = ev["one_step_test"]
    assert {"val_psnr", "val_copy_last_psnr"} <= set(one)
    assert (out / "eval" / "report.md").exists() and (out / "eval" / "metrics.json").exists()
    assert (out / "world" / "model" / "world_model.json").exists()
    capsys.readouterr()
    # a rerun trains nothing again: every stage is found finished
    assert main(args) == 0
    again = json.loads((out / "quickstart.json").read_text())
    assert (
        again["tokenizer"]["tokenizer_fingerprint"] == summary["tokenizer"]["tokenizer_fingerprint"]
    )
    assert again["world"]["step"] == 3
    assert again["seconds"]["tokenizer"] < 30
    # ... nor evaluates again: the report of these weights is there (careless report C2)
    assert again["eval"] == summary["eval"] and "done before for this model, skipped" in (
        capsys.readouterr().out
    )


def test_quickstart_refuses_a_preset_typo_before_any_work(tmp_path, capsys):
    bad = dict(TINY_PRESET, model={**TINY_PRESET["model"], "planer": "multi"})
    preset = tmp_path / "bad.yaml"
    preset.write_text(yaml.safe_dump(bad))
    out = tmp_path / "qs"
    assert main(["quickstart", "--out", str(out), "--preset", str(preset), "--quiet"]) == 2
    assert "planer" in capsys.readouterr().err and not out.exists()


def test_quickstart_overrides_reach_each_stage_and_name_their_section():
    import pytest

    from sampo.apps.quickstart_config import quickstart_configs
    from sampo.core.config import ConfigError

    cfgs = quickstart_configs(
        "pusht-quick",
        ["collect.episodes=7", "collect.seed=3", "tokenizer.train.steps=1100",
         "encode.batch_size=5", "train.steps=1300", "model.planner_depth=2", "data.horizon=5"],
        seed=9,
    )  # fmt: skip
    assert (cfgs.collect.episodes, cfgs.collect.seed) == (7, 9)  # --seed wins over collect.seed
    assert cfgs.tokenizer.train.steps == 1100 and cfgs.encode.batch_size == 5
    assert cfgs.world.train.steps == 1300 and cfgs.world.model.planner_depth == 2
    assert cfgs.world.data.horizon == 5
    default = quickstart_configs("pusht-quick")
    assert default.tokenizer.train.steps != 1100 and default.world.train.steps != 1300
    # an override without its section, or with a key the section lacks, fails naming it
    with pytest.raises(ConfigError, match=r"'steps=3'.*starts with the preset section"):
        quickstart_configs("pusht-quick", ["steps=3"])
    with pytest.raises(ConfigError, match=r"section 'collect'.*epsiodes"):
        quickstart_configs("pusht-quick", ["collect.epsiodes=3"])
    with pytest.raises(ConfigError, match="expected section.key=value"):
        quickstart_configs("pusht-quick", ["train.steps"])


def test_quickstart_refuses_a_bad_override_before_any_work(tmp_path, capsys):
    out = tmp_path / "qs"
    assert main(["quickstart", "--out", str(out), "--quiet", "tokenizer.train.stpes=3"]) == 2
    err = capsys.readouterr().err
    assert "stpes" in err and len(err.strip().splitlines()) == 1 and not out.exists()
