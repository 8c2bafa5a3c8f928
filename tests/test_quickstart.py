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
    preset.write_text(yaml.safe_dump(TINY_PRESET))
    protocol.write_text(yaml.safe_dump(TINY_PROTOCOL))
    out = tmp_path / "qs"
    args = ["quickstart", "--out", str(out), "--preset", str(preset), "--protocol",
            str(protocol), "--quiet"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((out / "quickstart.json").read_text())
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
