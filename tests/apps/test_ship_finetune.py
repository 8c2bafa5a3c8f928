"""Shipping a fine-tune (sampo.apps.ship_finetune): the chain of ``sampo train --init`` runs is
followed back to the shipped model it started from, whose provenance the new card keeps; the
evaluation must be of the run's own model, and the tokenizer the base model's."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from sampo.apps.ship_finetune import finetune_chain, ship_finetune
from sampo.control.pretrained import load_shipped
from sampo.core.io import atomic_write_json
from tests.helpers.shipped import tiny_shipped


def fake_finetune(root: Path, init: Path, base: Path, steps: int, data: Path,
                  nudge: float = 0.0) -> Path:  # fmt: skip
    """A finished ``sampo train --init INIT`` run: the base model's weights (moved by ``nudge``)
    and its tokenizer, with the files the trainer leaves."""
    p = load_shipped(base)
    with torch.no_grad():
        for t in p.model.parameters():
            t.add_(nudge)
    p.model.save_pretrained(root / "model", tokenizer=p.tokenizer)
    (root / "config.yaml").write_text(f"data:\n  context: 2\n  cf_chunk: 1\ninit: {init}\n")
    atomic_write_json(root / "metrics.json", {"status": "completed", "step": steps,
                                              "train_time_s": 10.0 * steps,
                                              "clips_per_s": 4.0})  # fmt: skip
    atomic_write_json(root / "eval" / "metrics.json",
                      {"cf_acc": 90.0, "psnr": 21.0, "block_gain_8": 0.5,
                       "checkpoint": str(root / "model"), "data": str(data),
                       "protocol": {"name": "pusht"}})  # fmt: skip
    return root


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("shipft")
    base = tiny_shipped(tmp)
    data = tmp / "run" / "data"
    one = fake_finetune(tmp / "ft1", base, base, 5, data, nudge=1e-3)
    two = fake_finetune(tmp / "ft2", one / "model", base, 7, data, nudge=2e-3)
    steer = tmp / "steer.json"
    atomic_write_json(steer, {"summary": {"steering_gain": 0.5, "median_ratio": 0.4,
                                          "toward_share": 0.6}})  # fmt: skip
    return tmp, base, one, two, steer


def test_the_chain_is_followed_back_to_the_shipped_model(chain):
    tmp, base, one, two, _ = chain
    stages, base_card, base_dir = finetune_chain(two)
    assert [Path(s["run"]) for s in stages] == [one.resolve(), two.resolve()]
    assert [s["steps"] for s in stages] == [5, 7]
    assert base_dir == base and base_card["training"]["world_steps"] == 3


def test_a_finetune_ships_with_its_base_provenance(chain):
    tmp, base, one, two, steer = chain
    old = json.loads((base / "card.json").read_text())
    card = ship_finetune(two, two / "eval", name="tiny", steer=steer, dest_root=tmp / "shipped",
                         clips=8, replace=True, log=lambda *_: None)  # fmt: skip
    ft = card["finetune"]
    assert ft["base"]["fingerprint"] == old["fingerprint"]["world_model"]
    assert ft["base"]["command"] == old["command"] and len(ft["stages"]) == 2
    assert card["training"]["world_steps"] == 3 + 5 + 7
    assert card["training"]["seconds"]["finetune"] == 120.0
    assert card["training"]["tokenizer_steps"] == old["training"]["tokenizer_steps"]
    assert card["metrics"]["eval"]["block_gain_8"] == 0.5
    assert card["metrics"]["steer_from_rest"]["steering_gain"] == 0.5
    assert card["replaces"]["fingerprint"] == old["fingerprint"]["world_model"]
    assert card["fingerprint"]["world_model"] != old["fingerprint"]["world_model"]
    assert card["metrics"]["one_step_test"]["val_psnr"] > 0  # the float32 check
    md = (base / "MODEL_CARD.md").read_text()
    assert "## Fine-tuned from" in md and "Replaced the shipped model" in md
    assert load_shipped(base).card == card


def test_an_evaluation_of_another_model_is_refused(chain, tmp_path):
    tmp, base, one, two, _ = chain
    with pytest.raises(ValueError, match=r"metrics.json: field 'checkpoint'"):
        ship_finetune(two, one / "eval", name="x", dest_root=tmp_path, clips=8,
                      log=lambda *_: None)  # fmt: skip


def test_a_run_that_is_not_a_finetune_is_refused(chain, tmp_path):
    tmp, base, one, _, _ = chain
    run = fake_finetune(tmp_path / "plain", base, base, 3, tmp / "run" / "data")
    (run / "config.yaml").write_text("data:\n  context: 2\n")
    with pytest.raises(ValueError, match=r"config.yaml: no field 'init'"):
        finetune_chain(run)
    (run / "config.yaml").write_text(f"init: {tmp_path / 'nowhere'}\n")
    with pytest.raises(ValueError, match=r"field 'init' .* is neither a shipped model"):
        finetune_chain(run)


def test_another_tokenizer_is_refused(chain, tmp_path):
    tmp, base, _, _, _ = chain
    from tests.helpers.tiny_world import tiny_tokenizer

    run = fake_finetune(tmp_path / "tok", base, base, 3, tmp / "run" / "data")
    p = load_shipped(base)
    p.model.save_pretrained(run / "model", tokenizer=tiny_tokenizer())  # fp32, not the base's
    with pytest.raises(ValueError, match="is not the base model's"):
        ship_finetune(run, run / "eval", name="x", dest_root=tmp_path / "d", clips=8,
                      replace=True, log=lambda *_: None)  # fmt: skip
