"""The tokenizer E / D: interface shapes, latent normalisation, persistence, fingerprints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sampo.core.config import ConfigError, load_config
from sampo.tokenizer.autoencoder import CONFIG_FILE, WEIGHTS_FILE, Tokenizer, to_uint8
from sampo.tokenizer.config import TokenizerConfig

from .conftest import tiny_model_config


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = Tokenizer(tiny_model_config()).eval()
    with torch.no_grad():  # a non-trivial init: residual branches are zero at construction
        for p in m.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return m


def test_encode_decode_shapes_and_range(model, pusht_frames):
    frames = pusht_frames[:6]  # (6, 64, 64, 3) uint8
    with torch.no_grad():
        f0 = model.encode(frames)
        assert f0.shape == (6, *model.latent_shape) == (6, 8, 8, 8)
        out = model.decode(f0)
    assert out.shape == (6, 3, 64, 64) and out.dtype == torch.float32
    assert out.min() >= 0 and out.max() <= 1
    assert to_uint8(out).shape == (6, 64, 64, 3)


def test_leading_dims_and_input_types_agree(model, pusht_frames):
    clip = pusht_frames[:6].reshape(2, 3, 64, 64, 3)  # (B, T, H, W, 3)
    with torch.no_grad():
        a = model.encode(clip)
        b = model.encode(torch.from_numpy(pusht_frames[:6]))
        floats = torch.from_numpy(pusht_frames[:6]).permute(0, 3, 1, 2).float() / 255
        c = model.encode(floats)
        assert a.shape == (2, 3, 8, 8, 8)
        assert torch.allclose(a.reshape(6, 8, 8, 8), b) and torch.allclose(b, c)
        assert model.decode(a).shape == (2, 3, 3, 64, 64)


def test_encode_pyramid_follows_the_scales(model, pusht_frames):
    with torch.no_grad():
        pyr = model.encode_pyramid(pusht_frames[:3])
        f0 = model.encode(pusht_frames[:3])
        assert [z.shape[-1] for z in pyr] == list(model.scales) == [1, 2, 4, 8]
        assert torch.equal(pyr[-1], f0)
        assert torch.equal(model.decode_pyramid(pyr), model.decode(f0))


def test_bad_inputs_are_refused_with_the_expected_shape(model):
    with pytest.raises(ValueError, match="uint8 frames must be"):
        model.encode(np.zeros((2, 32, 32, 3), np.uint8))
    with pytest.raises(ValueError, match="float frames must be"):
        model.encode(torch.zeros(2, 64, 64, 3))
    with pytest.raises(ValueError, match="latent must be"):
        model.decode(torch.zeros(2, 4, 8, 8))


def test_latent_statistics_normalise_and_round_trip(pusht_frames):
    m = Tokenizer(tiny_model_config()).eval()
    x = torch.from_numpy(pusht_frames).permute(0, 3, 1, 2).float() / 255
    with torch.no_grad():
        raw = m.moments(x)[0]
        before = m.decoder(raw).clamp(0, 1)
        m.set_latent_stats(raw)
        f0 = m.encode(pusht_frames)
        per_channel = f0.transpose(0, 1).reshape(m.latent_channels, -1)
        assert torch.allclose(per_channel.mean(1), torch.zeros(8), atol=1e-4)
        assert torch.allclose(per_channel.std(1), torch.ones(8), atol=1e-3)
        # normalisation is undone inside decode: D sees the same raw latent as before
        assert torch.allclose(m.decode(f0), before, atol=1e-5)


def test_save_load_round_trip_gives_identical_outputs(model, pusht_frames, tmp_path):
    model.set_latent_stats(torch.randn(10, 8, 8, 8) * 3 + 1)
    model.save_pretrained(tmp_path / "tok")
    loaded = Tokenizer.from_pretrained(tmp_path / "tok")
    assert loaded.fingerprint() == model.fingerprint()
    assert not loaded.training and not any(p.requires_grad for p in loaded.parameters())
    with torch.no_grad():
        f0 = model.encode(pusht_frames[:4])
        assert torch.equal(loaded.encode(pusht_frames[:4]), f0)
        assert torch.equal(loaded.decode(f0), model.decode(f0))
    meta = json.loads((tmp_path / "tok" / CONFIG_FILE).read_text())
    assert meta["config"]["latent_channels"] == 8 and len(meta["latent_std"]) == 8


def test_fingerprint_changes_with_any_weight_or_statistic():
    torch.manual_seed(1)
    m = Tokenizer(tiny_model_config())
    fp = m.fingerprint()
    assert Tokenizer(tiny_model_config()).fingerprint() != fp  # other random init
    with torch.no_grad():
        m.decoder.net[0].weight[0, 0, 0, 0] += 1e-3
        fp2 = m.fingerprint()
        m.latent_std[3] = 2.0
    assert len({fp, fp2, m.fingerprint()}) == 3


def test_from_pretrained_names_the_broken_file(model, tmp_path):
    model.save_pretrained(tmp_path / "tok")
    with pytest.raises(FileNotFoundError, match="tokenizer config"):
        Tokenizer.from_pretrained(tmp_path / "nothing")
    (tmp_path / "tok" / WEIGHTS_FILE).write_bytes(b"garbage")
    with pytest.raises(ValueError, match=WEIGHTS_FILE):
        Tokenizer.from_pretrained(tmp_path / "tok")
    model.save_pretrained(tmp_path / "tok2")
    meta = json.loads((tmp_path / "tok2" / CONFIG_FILE).read_text())
    meta["config"]["latent_channels"] = 4
    (tmp_path / "tok2" / CONFIG_FILE).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="has shape"):
        Tokenizer.from_pretrained(tmp_path / "tok2")
    (tmp_path / "tok2" / CONFIG_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="corrupt tokenizer config"):
        Tokenizer.from_pretrained(tmp_path / "tok2")


@pytest.mark.parametrize(
    "override",
    [
        "downsample=6",
        "channels=[8,16]",
        "image_size=60",
        "scales=[1,2,4]",
        "norm_groups=5",
        "kl_weight=-1",
    ],
)
def test_bad_architectures_fail_before_any_work(override):
    with pytest.raises(ConfigError):
        load_config(TokenizerConfig, overrides=[override])


def test_other_downsample_factors_and_scales_build():
    cfg = load_config(
        TokenizerConfig,
        overrides=[
            "downsample=4",
            "channels=[8,16]",
            "enc_blocks=[1,1]",
            "dec_blocks=[1,1]",
            "scales=[1,4,16]",
            "latent_channels=4",
            "head_channels=0",
        ],
    )
    m = Tokenizer(cfg).eval()
    with torch.no_grad():
        pyr = m.encode_pyramid(np.zeros((2, 64, 64, 3), np.uint8))
        assert [tuple(z.shape) for z in pyr] == [(2, 4, s, s) for s in (1, 4, 16)]
        assert m.decode(pyr[-1]).shape == (2, 3, 64, 64)
