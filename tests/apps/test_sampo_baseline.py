"""The SAMPO row of a comparison: the VQ tokenizer from the preset's tokenizer section (same
architecture and budget, ``model.kind=vq``), then one seed trained and scored like a table5 run,
and a rerun that reads the finished result back."""

from __future__ import annotations

import json

import pytest
import yaml

from sampo.apps.sampo_baseline import run_sampo_baseline, tokenizer_budget, train_vq_tokenizer
from sampo.tokenizer.autoencoder import Tokenizer
from tests.helpers.tiny_world import write_square_store
from tests.test_quickstart import TINY_PRESET, TINY_PROTOCOL


def test_sampo_row_trains_a_vq_tokenizer_and_scores_one_seed(tmp_path):
    preset, protocol = tmp_path / "tiny.yaml", tmp_path / "tiny-protocol.yaml"
    preset.write_text(yaml.safe_dump(TINY_PRESET))
    protocol.write_text(yaml.safe_dump(TINY_PROTOCOL))
    data = write_square_store(tmp_path / "data", episodes=5, length=16)
    vq = train_vq_tokenizer(data, tmp_path / "vq", preset=str(preset), progress=False,
                            overrides=["model.codebook_size=32"])  # fmt: skip
    tok = Tokenizer.from_pretrained(vq)
    assert type(tok).__name__ == "VQTokenizer" and tok.cfg.channels == [8, 16, 16]
    assert json.loads((vq / "metrics.json").read_text())["steps"] == 6  # the preset's budget
    run = tmp_path / "run"
    result = run_sampo_baseline(
        data, vq, run, preset=str(preset), seed=1, protocol=str(protocol),
        eval_overrides=["num_videos=2"],
        world_overrides=["model.motion_points=4", "model.motion_grid=4"],
    )  # fmt: skip
    assert result["row"] == "sampo" and result["seed"] == 1 and result["steps"] == 3
    m = result["metrics"]
    assert 0 <= m["cf_acc"] <= 100 and m["drift_100"] > 0 and m["noop_res"] is None
    assert "no velocity field" in result["notes"]["noop_res"]
    cfg = yaml.safe_load((run / "world" / "config.yaml").read_text())
    assert cfg["model"]["family"] == "sampo" and cfg["train"]["seed"] == 1
    assert json.loads((run / "result.json").read_text()) == result
    assert run_sampo_baseline(data, vq, run, preset=str(preset)) == result  # read back


def test_tokenizer_budget_reads_the_continuous_runs_config_and_names_a_bad_field(tmp_path):
    run = tmp_path / "tok"
    with pytest.raises(FileNotFoundError, match="config.yaml"):
        tokenizer_budget(run)
    run.mkdir()
    train = {"steps": 600, "batch_size": 16, "time_budget_minutes": 14.0}
    (run / "config.yaml").write_text(yaml.safe_dump({"tokenizer": {"train": train}}))
    assert tokenizer_budget(run) == [
        "train.steps=600", "train.batch_size=16", "train.time_budget_minutes=14.0"
    ]  # fmt: skip
    # stopped by its clock after 230 steps: the VQ tokenizer gets those 230 steps, no clock
    (run / "metrics.json").write_text(json.dumps({"steps": 230, "time_budget_bound": True}))
    assert tokenizer_budget(run) == [
        "train.steps=230", "train.batch_size=16", "train.time_budget_minutes=0"
    ]  # fmt: skip
    (run / "metrics.json").write_text(json.dumps({"steps": 600, "time_budget_bound": False}))
    assert tokenizer_budget(run)[0] == "train.steps=600"
    # the flat layout of older runs (the budget keys in the tokenizer section itself)
    (run / "config.yaml").write_text(yaml.safe_dump({"tokenizer": {"model": {}, **train}}))
    assert tokenizer_budget(run)[1] == "train.batch_size=16"
    (run / "config.yaml").write_text(
        yaml.safe_dump({"tokenizer": {"train": {**train, "steps": "many"}}})
    )
    with pytest.raises(ValueError, match=r"config.yaml: tokenizer.train.steps must be a number"):
        tokenizer_budget(run)
