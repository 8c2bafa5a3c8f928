"""A finished quickstart run with a tiny model on a small real PushT store, and the tiny model
shipped from it (sampo.apps.ship): what the ship and play tests run on."""

from __future__ import annotations

from pathlib import Path

from sampo.core.io import atomic_write_json
from sampo.data.pusht import CollectConfig, collect_pusht
from tests.helpers.task_world import task_model
from tests.helpers.tiny_world import tiny_tokenizer


def fake_run(root: Path, cf_acc: float = 85.0) -> Path:
    """The files of a finished quickstart run, with a tiny model on a small real PushT store."""
    cfg = CollectConfig(episodes=5, steps=10, workers=0, val_fraction=0.2, test_fraction=0.2)
    collect_pusht(root / "data", cfg, progress=False)
    model = task_model("action_dim=2")
    model.save_pretrained(root / "world" / "model", tokenizer=tiny_tokenizer())
    (root / "world" / "config.yaml").write_text("data:\n  context: 2\n  cf_chunk: 1\n")
    atomic_write_json(
        root / "quickstart.json",
        {
            "preset": "pusht-quick",
            "protocol": "pusht",
            "seconds": {"data": 1.0, "tokenizer": 2.0, "latents": 0.5, "world": 3.0},
            "tokenizer": {"steps": 6, "train_seconds": 2.0, "psnr": 20.0, "ssim": 0.5},
            "world": {"status": "completed", "step": 3, "clips_per_s": 5.0},
            "eval": {"one_step_test": {"val_cf_acc": cf_acc}},
        },
    )
    atomic_write_json(root / "eval" / "metrics.json", {"cf_acc": cf_acc, "psnr": 20.0})
    return root


def tiny_shipped(root: Path, name: str = "tiny") -> Path:
    """``root/shipped/NAME``: the tiny run of :func:`fake_run` packed as a shipped model."""
    from sampo.apps.ship import ship_run

    run = fake_run(root / "run")
    ship_run(run, name=name, dest_root=root / "shipped", clips=8, log=lambda *_: None)
    return root / "shipped" / name
