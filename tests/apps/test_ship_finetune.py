"""Shipping a fine-tune (sampo.apps.ship_finetune): the chain of ``sampo train --init`` runs is
followed back to the shipped model it started from, whose provenance the new card keeps; the
evaluation and the steering result must be of the run's own model, the tokenizer the base
model's; shipping again, or fine-tuning the shipped fine-tune, keeps one base and one list of
stages."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest
import torch

from sampo.apps.ship_finetune import finetune_chain, ship_finetune
from sampo.control.pretrained import load_shipped
from sampo.core.io import atomic_write_json
from tests.helpers.shipped import tiny_shipped

QUIET = {"clips": 8, "log": lambda *_: None}


def fake_finetune(root: Path, init: Path, base: Path, steps: int, data: Path,
                  nudge: float = 0.0) -> Path:  # fmt: skip
    """A finished ``sampo train --init INIT`` run on ``data``: the weights of the shipped model
    ``base`` (moved by ``nudge``) and its tokenizer, with the files the trainer and sampo eval
    leave."""
    p = load_shipped(base)
    with torch.no_grad():
        for t in p.model.parameters():
            t.add_(nudge)
    p.model.save_pretrained(root / "model", tokenizer=p.tokenizer)
    (root / "config.yaml").write_text(
        f"data:\n  dir: {data}\n  context: 2\n  cf_chunk: 1\ninit: {init}\n"
    )
    atomic_write_json(root / "metrics.json", {"status": "completed", "step": steps,
                                              "train_time_s": 10.0 * steps,
                                              "clips_per_s": 4.0})  # fmt: skip
    atomic_write_json(root / "eval" / "metrics.json",
                      {"cf_acc": 90.0, "psnr": 21.0, "block_gain_8": 0.5,
                       "checkpoint": str((root / "model").resolve()), "data": str(data),
                       "protocol": {"name": "pusht"}})  # fmt: skip
    atomic_write_json(root / "steer.json", {"checkpoint": str(root / "model"),
                                            "summary": {"steering_gain": 0.5,
                                                        "median_ratio": 0.4,
                                                        "toward_share": 0.6}})  # fmt: skip
    return root


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("shipft")
    base = tiny_shipped(tmp)
    data = tmp / "run" / "data"
    one = fake_finetune(tmp / "ft1", base, base, 5, data, nudge=1e-3)
    two = fake_finetune(tmp / "ft2", one / "model", base, 7, data, nudge=2e-3)
    return tmp, base, one, two


def shipped_copy(base: Path, where: Path) -> Path:
    """A copy of the shipped model ``base`` in ``where/tiny``, to ship over."""
    shutil.copytree(base, where / "tiny")
    return where / "tiny"


def test_the_chain_is_followed_back_to_the_shipped_model(chain):
    tmp, base, one, two = chain
    stages, record, reached = finetune_chain(two)
    assert [Path(s["run"]) for s in stages] == [one.resolve(), two.resolve()]
    assert [s["steps"] for s in stages] == [5, 7]
    assert reached == base and record["world_steps"] == 3


def test_a_finetune_ships_with_its_base_provenance(chain, tmp_path):
    tmp, base, one, two = chain
    old = json.loads((base / "card.json").read_text())
    dest = shipped_copy(base, tmp_path)
    card = ship_finetune(two, two / "eval", name="tiny", steer=two / "steer.json",
                         dest_root=tmp_path, replace=True, **QUIET)  # fmt: skip
    ft = card["finetune"]
    assert ft["base"]["fingerprint"] == old["fingerprint"]["world_model"]
    assert ft["base"]["command"] == old["command"] and len(ft["stages"]) == 2
    assert card["training"]["world_steps"] == 3 + 5 + 7
    assert card["training"]["seconds"]["finetune"] == 120.0
    assert card["training"]["tokenizer_steps"] == old["training"]["tokenizer_steps"]
    assert card["data"]["collect"]["seed"] == old["data"]["collect"]["seed"]  # the run's data.dir
    assert card["metrics"]["eval"]["block_gain_8"] == 0.5
    assert card["metrics"]["steer_from_rest"]["steering_gain"] == 0.5
    assert card["replaces"]["fingerprint"] == old["fingerprint"]["world_model"]
    assert card["fingerprint"]["world_model"] != old["fingerprint"]["world_model"]
    assert card["metrics"]["one_step_test"]["val_psnr"] > 0  # the float32 check
    md = (dest / "MODEL_CARD.md").read_text()
    assert "## Fine-tuned from" in md and "Replaced the shipped model" in md
    assert load_shipped(dest).card == card


def test_shipping_again_and_finetuning_the_finetune_keep_one_base(chain, tmp_path):
    tmp, base, one, _ = chain
    old = json.loads((base / "card.json").read_text())
    dest = shipped_copy(base, tmp_path)
    # a fine-tune of the package's model records the package's folder as its init
    run = fake_finetune(tmp_path / "ft", dest, base, 5, tmp / "run" / "data", nudge=1e-3)
    first = ship_finetune(run, run / "eval", name="tiny", dest_root=tmp_path, replace=True,
                          **QUIET)  # fmt: skip
    again = ship_finetune(run, run / "eval", name="tiny", dest_root=tmp_path, **QUIET)
    for key in ("finetune", "training", "replaces"):
        assert again[key] == first[key], key
    assert again["training"]["world_steps"] == 3 + 5
    assert again["replaces"]["fingerprint"] == old["fingerprint"]["world_model"]
    nxt = fake_finetune(tmp_path / "ft-next", dest, dest, 4, tmp / "run" / "data", nudge=1e-3)
    card = ship_finetune(nxt, nxt / "eval", name="tiny", dest_root=tmp_path, replace=True,
                         **QUIET)  # fmt: skip
    assert card["finetune"]["base"] == first["finetune"]["base"]
    assert [s["steps"] for s in card["finetune"]["stages"]] == [5, 4]
    assert card["training"]["world_steps"] == 3 + 5 + 4
    assert card["replaces"]["fingerprint"] == first["fingerprint"]["world_model"]


def test_results_of_another_model_are_refused(chain, tmp_path):
    tmp, base, one, two = chain
    with pytest.raises(ValueError, match=r"eval/metrics.json: field 'checkpoint'"):
        ship_finetune(two, one / "eval", name="x", dest_root=tmp_path, **QUIET)
    with pytest.raises(ValueError, match=r"steer.json: field 'checkpoint'"):
        ship_finetune(two, two / "eval", steer=one / "steer.json", name="x", dest_root=tmp_path,
                      **QUIET)  # fmt: skip


def test_a_run_that_is_not_a_finished_finetune_is_refused(chain, tmp_path):
    tmp, base, _, _ = chain
    run = fake_finetune(tmp_path / "plain", base, base, 3, tmp / "run" / "data")
    (run / "config.yaml").write_text("data:\n  context: 2\n")
    with pytest.raises(ValueError, match=r"config.yaml: no field 'init'"):
        finetune_chain(run)
    (run / "config.yaml").write_text(f"init: {tmp_path / 'nowhere'}\n")
    with pytest.raises(ValueError, match=r"field 'init' .* is neither a shipped model"):
        finetune_chain(run)
    atomic_write_json(run / "metrics.json", {"status": "completed", "train_time_s": 1.0})
    with pytest.raises(ValueError, match=r"metrics.json: missing field 'step'"):
        finetune_chain(run)
    (run / "metrics.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"metrics.json: training summary is not a JSON object"):
        finetune_chain(run)


def test_another_tokenizer_is_refused(chain, tmp_path):
    tmp, base, _, _ = chain
    from tests.helpers.tiny_world import tiny_tokenizer

    run = fake_finetune(tmp_path / "tok", base, base, 3, tmp / "run" / "data")
    load_shipped(base).model.save_pretrained(run / "model", tokenizer=tiny_tokenizer())
    with pytest.raises(ValueError, match="is not the base model's"):
        ship_finetune(run, run / "eval", name="x", dest_root=tmp_path / "d", replace=True,
                      **QUIET)  # fmt: skip


def test_the_script_ships_a_finetune(chain, tmp_path, capsys):
    tmp, base, one, _ = chain
    path = Path(__file__).resolve().parents[2] / "scripts" / "ship_pretrained.py"
    spec = importlib.util.spec_from_file_location("ship_pretrained", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    argv = [str(one), "--eval", str(one / "eval"), "--steer", str(one / "steer.json"), "--name",
            "tiny", "--dest", str(tmp_path), "--clips", "8", "--commit", "abc"]  # fmt: skip
    assert script.main(argv) == 0
    card = json.loads((tmp_path / "tiny" / "card.json").read_text())
    assert card["commit"] == "abc" and card["command"].startswith("sampo train --init ")
    with pytest.raises(SystemExit):  # --steer without --eval: a quickstart run has none
        script.main([str(one), "--steer", str(one / "steer.json")])
    assert "--steer and --data go with --eval" in capsys.readouterr().err
