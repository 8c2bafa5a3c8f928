"""Packing a quickstart run into a shipped model (sampo.apps.ship) and loading it back
(sampo.control.pretrained): half-precision storage, compression, card, fingerprints."""

from __future__ import annotations

import json
import lzma

import numpy as np
import pytest
import torch
from safetensors.torch import load as load_bytes

from sampo.apps.ship import half_round, ship_run
from sampo.control.pretrained import load_shipped, read_dataset_info, resolve_checkpoint
from tests.helpers.shipped import fake_run


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ship")
    run = fake_run(tmp / "run")
    card = ship_run(run, name="tiny", dest_root=tmp / "shipped", clips=8, log=lambda *_: None)
    return tmp, run, card


def test_half_round_rounds_matrices_only():
    m = torch.nn.Linear(4, 3)
    w, b = m.weight.detach().clone(), m.bias.detach().clone()
    names = half_round(m)
    assert names == ["weight"]
    assert torch.equal(m.weight, w.half().float()) and torch.equal(m.bias, b)


def test_shipped_folder_is_compressed_half_precision_with_a_card(shipped):
    tmp, run, card = shipped
    d = tmp / "shipped" / "tiny"
    assert not list(d.rglob("*.safetensors")), "weights are kept xz-compressed"
    state = load_bytes(lzma.decompress((d / "world_model.safetensors.xz").read_bytes()))
    dtypes = {k: v.dtype for k, v in state.items()}
    assert any(v == torch.float16 for v in dtypes.values())
    assert all(dtypes[k] == torch.float32 for k, v in state.items() if v.dim() < 2)
    on_disk = json.loads((d / "card.json").read_text())
    assert on_disk == card
    assert card["data"]["collect"]["seed"] == 0 and card["preset"] == "pusht-quick"
    assert card["training"]["world_steps"] == 3 and card["metrics"]["eval"]["cf_acc"] == 85.0
    # the tiny model's own [2, 2, 2, 2] has no cheaper candidate: play keeps it
    assert set(card["ode_steps_check"]["checks"]) == {"2,2,2,2", "4,4,3,3"}
    assert card["play"]["ode_steps"] == [2, 2, 2, 2]
    for key in ("float32", "float16_stored"):
        assert np.isfinite(card["precision_check"][key]["tokenizer_psnr"])
    cards = ("card.json", "MODEL_CARD.md")
    files = [p for p in d.rglob("*") if p.is_file() and p.name not in cards]
    assert card["storage"]["bytes"] == sum(p.stat().st_size for p in files)
    assert set(card["fingerprint"]["files"]) == {str(p.relative_to(d)) for p in files}
    assert "world model `" in (d / "MODEL_CARD.md").read_text()
    meta, mean, std = read_dataset_info(d)
    assert meta.episodes == [] and meta.action_names == ["dx", "dy"] and mean.shape == (2,)


def test_shipped_model_loads_and_matches_the_run_to_half_precision(shipped):
    tmp, run, card = shipped
    from sampo.control.world_spec import load_world

    p = load_shipped(tmp / "shipped" / "tiny")
    fp32, _ = load_world(run / "world" / "model")
    for (name, a), b in zip(p.model.state_dict().items(), fp32.state_dict().values()):
        want = b.half().float() if b.dim() >= 2 else b
        assert torch.equal(a, want), name
    model, tok = p  # unpacks as (model, tokenizer)
    assert model is p.model and tok is p.tokenizer
    env = p.env()
    frames = np.zeros((2, 64, 64, 3), np.uint8)
    obs, _ = env.reset(seed=0, options={"frames": frames, "actions": np.zeros((1, 2))})
    obs, *_ = env.step(np.array([10.0, -5.0]))
    assert obs.shape == (64, 64, 3)


def test_a_tampered_shipped_model_is_refused(shipped, tmp_path):
    import shutil

    tmp, run, card = shipped
    d = tmp_path / "tiny"
    shutil.copytree(tmp / "shipped" / "tiny", d)
    c = json.loads((d / "card.json").read_text())
    c["fingerprint"]["world_model"] = "0" * 16
    (d / "card.json").write_text(json.dumps(c))
    with pytest.raises(ValueError, match="fingerprint.world_model"):
        load_shipped(d)


def test_a_worse_run_does_not_replace_the_shipped_model(shipped, tmp_path):
    tmp, run, card = shipped
    worse = fake_run(tmp_path / "run", cf_acc=60.0)
    with pytest.raises(ValueError, match="CF Acc 85.0"):
        ship_run(worse, name="tiny", dest_root=tmp / "shipped", clips=8, log=lambda *_: None)


def test_resolve_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="no shipped model 'nope'"):
        resolve_checkpoint("pretrained:nope")
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        resolve_checkpoint(tmp_path / "missing")
    assert resolve_checkpoint(tmp_path) == tmp_path
