"""The multi-scale VQ tokenizer of the SAMPO baseline: the quantiser's straight-through gradient
and residual sums, dead-code restarts, the tokenizer's public latents, and ``sampo
train-tokenizer ... model.kind=vq`` with its codebook statistics."""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as F

from sampo.core.config import ConfigError, load_config
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerConfig, TokenizerTrainConfig
from sampo.tokenizer.quantizer import MultiScaleQuantizer
from sampo.tokenizer.vq import VQTokenizer
from sampo.tokenizer.vq_config import (
    VQTokenizerConfig,
    VQTokenizerTrainConfig,
    load_tokenizer_config,
)
from tests.tokenizer.conftest import TINY_MODEL

SCALES = [1, 2, 4, 8]


def _latents(n: int = 6, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 4, 8, 8, generator=g)


def _quantizer(codes: int = 32, restart_every: int = 0) -> MultiScaleQuantizer:
    torch.manual_seed(0)
    q = MultiScaleQuantizer(codes, 4, SCALES, beta=0.25, restart_every=restart_every)
    q(_latents(seed=9))  # the first training call initialises the codebook from the data
    return q


def test_straight_through_gradient_reaches_the_encoder_unchanged():
    q = _quantizer().train()
    f = _latents().requires_grad_(True)
    out = q(f)
    w = torch.randn_like(f)
    (out.latent * w).sum().backward()
    assert torch.equal(f.grad, w)  # d(f + sg(f_hat - f)) / df = I exactly
    assert torch.allclose(out.latent, q.embed(out.indices), atol=1e-6)  # forward value: f_hat
    # the codebook learns from its loss term, and only the codes that were chosen
    q.zero_grad()
    out = q(f.detach())
    out.loss.backward()
    chosen = torch.unique(torch.cat([m.flatten() for m in out.indices]))
    has_grad = q.codebook.grad.abs().sum(1) > 0
    assert has_grad[chosen].all() and not has_grad[~torch.isin(torch.arange(32), chosen)].any()


def test_residual_quantisation_sums_the_scales_and_picks_the_nearest_code_of_each_residual():
    q = _quantizer().eval()
    f = _latents(seed=3)
    maps = q.indices(f)
    assert [tuple(m.shape) for m in maps] == [(6, s, s) for s in SCALES]
    codes = q.codebook.detach()
    rest, f_hat = f.clone(), torch.zeros_like(f)
    for s, idx in zip(SCALES, maps):  # an independent re-implementation of the recursion
        r = F.adaptive_avg_pool2d(rest, s).permute(0, 2, 3, 1).reshape(-1, 4)
        dist = torch.cdist(r, codes)
        assert torch.allclose(dist.gather(1, idx.reshape(-1, 1)), dist.min(1, keepdim=True)[0])
        e = codes[idx].permute(0, 3, 1, 2)
        h = e.expand(-1, -1, 8, 8) if s == 1 else F.interpolate(e, size=8, mode="bilinear")
        f_hat, rest = f_hat + h, rest - h
    assert torch.allclose(q.embed(maps), f_hat, atol=1e-5)
    assert torch.allclose(f - q.embed(maps), rest, atol=1e-5)  # f = f_hat + the last residual
    # the running sums of the first k scales are the coarse-to-fine reconstructions
    err = [float((f - q.embed(maps, upto=k).detach()).pow(2).mean()) for k in range(1, 5)]
    assert err[-1] < err[0]


def test_dead_codes_are_restarted_on_data_and_then_used():
    q = _quantizer(codes=16, restart_every=4).train()
    with torch.no_grad():
        q.codebook[8:] = 1e3  # far from every residual: never chosen
    q.window_counts.zero_()
    q.window_calls.zero_()
    f = _latents(n=8, seed=5)
    before = q(f)
    assert int(before.used) <= 8
    results = [q(f) for _ in range(3)]  # the 4th call of the window checks and restarts
    assert [r.restarted for r in results] == [0, 0, 8] and results[-1].dead == 8
    assert q.codebook[8:].abs().max() < 50  # moved onto residual vectors of the batch
    after = [q(_latents(n=8, seed=s)) for s in range(6, 10)]
    revived = set()
    for r in after:
        revived |= {int(i) for m in r.indices for i in m.flatten() if i >= 8}
    assert revived, "no restarted code was chosen again"
    assert max(int(r.used) for r in after) > int(before.used)


def _tiny_vq(**kw) -> VQTokenizer:
    over = [o.removeprefix("model.") for o in TINY_MODEL] + ["codebook_size=32"]
    over += [f"{k}={v}" for k, v in kw.items()]
    torch.manual_seed(0)
    return VQTokenizer(load_config(VQTokenizerConfig, overrides=over)).eval()


def test_public_latents_are_the_quantised_ones_and_the_tokenizer_loads_by_format(tmp_path):
    tok = _tiny_vq()
    frames = torch.randint(0, 256, (2, 3, 64, 64, 3), dtype=torch.uint8)
    idx = tok.encode_indices(frames)
    assert [tuple(m.shape) for m in idx] == [(2, 3, s, s) for s in SCALES]
    assert torch.equal(tok.embed_indices(idx), tok.encode(frames))
    tok.save_pretrained(tmp_path / "vq")
    back = Tokenizer.from_pretrained(tmp_path / "vq")  # the continuous loader dispatches
    assert isinstance(back, VQTokenizer) and back.fingerprint() == tok.fingerprint()
    assert torch.equal(back.encode(frames), tok.encode(frames))
    meta = json.loads((tmp_path / "vq" / "tokenizer.json").read_text())
    assert meta["format"] == "sampo-vq-tokenizer/1" and meta["config"]["kind"] == "vq"


def test_model_kind_selects_the_config_and_the_continuous_default_is_untouched():
    assert type(load_tokenizer_config(None, [])) is TokenizerTrainConfig
    assert type(load_tokenizer_config(None, ["model.kind=continuous"])) is (TokenizerTrainConfig)
    vq = load_tokenizer_config(None, ["model.kind=vq", "model.codebook_size=64"])
    assert isinstance(vq, VQTokenizerTrainConfig) and vq.model.codebook_size == 64
    vq = load_tokenizer_config("pusht-quick", ["model.kind=vq"])
    assert vq.model.channels == [48, 96, 128] and vq.model.kind == "vq"
    with pytest.raises(ConfigError, match="model.kind"):
        load_tokenizer_config(None, ["model.kind=fsq"])
    with pytest.raises(ConfigError, match="codebook_size"):
        load_tokenizer_config(None, ["model.codebook_size=64"])  # a VQ key, continuous
    assert "kind" not in TokenizerConfig.__dataclass_fields__  # fingerprints do not change


def test_train_tokenizer_vq_logs_codebook_usage_and_restarts(pusht_store, tmp_path, capsys):
    from sampo.cli import main

    out = tmp_path / "vq-run"
    rc = main([
        "train-tokenizer", "--data", str(pusht_store.root), "--out", str(out), "--quiet",
        "model.kind=vq", "model.codebook_size=64", "model.restart_every=5", *TINY_MODEL,
        "train.steps=20", "train.batch_size=8", "train.eval_every=0", "train.precision=fp32",
        "stats_frames=64", "train.num_threads=1", "train.tensorboard=false", "lpips_weight=0",
        "train.log_every=5",
    ])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    train = [r for r in rows if r["kind"] == "train"]
    assert len(train) == 4
    for key in ("vq", "vq_perplexity", "vq_used_codes", "vq_dead_codes", "vq_restarted"):
        assert all(key in r for r in train), key
    assert all(1 <= r["vq_perplexity"] <= 64 and 1 <= r["vq_used_codes"] <= 64 for r in train)
    metrics = json.loads((out / "metrics.json").read_text())
    book = metrics["codebook"]
    assert book["codebook_size"] == 64 and 1 <= book["used_codes"] <= 64
    assert len(book["used_codes_per_scale"]) == 4 and book["used_codes_per_scale"][0] >= 1
    tok = Tokenizer.from_pretrained(out)
    assert isinstance(tok, VQTokenizer) and metrics["tokenizer_fingerprint"] == tok.fingerprint()
    assert metrics["psnr"] > 5
    # rerunning finds the finished VQ run (read back as a VQ config), and a continuous
    # tokenizer is refused in its directory
    from sampo.tokenizer.train import train_tokenizer
    from sampo.tokenizer.vq_config import load_tokenizer_config

    over = ["model.codebook_size=64", "model.restart_every=5", *TINY_MODEL, "train.steps=20",
            "train.batch_size=8", "train.eval_every=0", "train.precision=fp32", "stats_frames=64",
            "train.num_threads=1", "train.tensorboard=false", "lpips_weight=0",
            "train.log_every=5"]  # fmt: skip
    vq_cfg = load_tokenizer_config(None, ["model.kind=vq", *over])
    again = train_tokenizer(pusht_store.root, out, vq_cfg, progress=False)
    assert again["tokenizer_fingerprint"] == metrics["tokenizer_fingerprint"]
    with pytest.raises(ValueError, match="model.kind: the run in this directory is a vq"):
        train_tokenizer(pusht_store.root, out, load_tokenizer_config(None, over[2:]),
                        progress=False)  # fmt: skip
