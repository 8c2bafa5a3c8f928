"""The latent cache: equals on-the-fly encoding, refused or rebuilt when tokenizer / data change."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from sampo.cli import main
from sampo.data.store import EpisodeStore
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.cache import CACHE_FILE, LatentCache, StaleCacheError, encode_dataset
from sampo.tokenizer.pyramid import build_pyramid

from .conftest import tiny_model_config


def make_tokenizer(seed: int) -> Tokenizer:
    torch.manual_seed(seed)
    m = Tokenizer(tiny_model_config()).eval()
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.05 * torch.randn_like(p))
        m.set_latent_stats(m.moments(torch.rand(8, 3, 64, 64))[0])
    return m


@pytest.fixture(scope="module")
def tokenizer():
    return make_tokenizer(0)


@pytest.fixture(scope="module")
def cache(tokenizer, pusht_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("cache") / "latents"
    return encode_dataset(tokenizer, pusht_store, out, batch_size=7, progress=False)


def test_cache_equals_on_the_fly_encoding(cache, tokenizer, pusht_store):
    assert cache.episode_ids() == pusht_store.episode_ids()
    for i in pusht_store.episode_ids():
        frames = pusht_store.episode(i).frames
        arr = cache.episode(i)
        assert isinstance(arr, np.memmap) and arr.dtype == np.float16
        assert arr.shape == (len(frames), *tokenizer.latent_shape)
        with torch.no_grad():
            live = tokenizer.encode(frames)
        # float16 storage of the same encoding (batching may move the float32 value by an ulp)
        assert np.allclose(arr.astype(np.float32), live.numpy(), rtol=2**-10, atol=1e-5)
        assert torch.allclose(cache.f0(i), live, atol=2e-3 * (1 + live.abs().max().item()))
        for cached, fresh in zip(
            cache.pyramid(i, slice(2, 5)), build_pyramid(live[2:5], (1, 2, 4, 8))
        ):
            assert cached.shape == fresh.shape
            assert torch.allclose(cached, fresh, atol=1e-2)


def test_header_records_fingerprints_and_throughput(cache, tokenizer, pusht_store):
    h = json.loads((cache.root / CACHE_FILE).read_text())
    assert h["complete"] and h["tokenizer_fingerprint"] == tokenizer.fingerprint()
    assert h["data_fingerprint"] == pusht_store.fingerprint()
    assert h["frames"] == sum(len(pusht_store.episode(i)) for i in pusht_store.episode_ids())
    assert h["frames_per_second"] > 0


def test_another_tokenizer_is_refused(cache, pusht_store):
    other = make_tokenizer(1)
    with pytest.raises(StaleCacheError, match="tokenizer"):
        LatentCache.open(cache.root, tokenizer=other, store=pusht_store)
    LatentCache.open(cache.root, tokenizer_fingerprint=cache.tokenizer_fingerprint)  # fine


def test_changed_dataset_is_refused_and_rebuilt(tokenizer, pusht_store, tmp_path):
    data = tmp_path / "ds"
    shutil.copytree(pusht_store.root, data)
    store = EpisodeStore.open(data)
    out = tmp_path / "latents"
    encode_dataset(tokenizer, store, out, progress=False)
    before = store.fingerprint()
    # the dataset changes: one episode's frames are rewritten (and its description with them)
    from sampo.data.store import write_episode

    ep = store.episode(0)
    frames = np.array(ep.frames)
    frames[:, :8] = 0
    write_episode(data, 0, frames, np.array(ep.actions), **{"state": ep.state})
    changed = EpisodeStore.open(data, allow_incomplete=True)
    assert changed.fingerprint() != before
    with pytest.raises(StaleCacheError, match="dataset"):
        LatentCache.open(out, tokenizer=tokenizer, store=changed)
    rebuilt = encode_dataset(tokenizer, changed, out, progress=False)
    with torch.no_grad():
        fresh = tokenizer.encode(frames).numpy()
        assert np.allclose(rebuilt.episode(0).astype(np.float32), fresh, rtol=2**-10, atol=1e-5)


def test_complete_cache_is_reused_and_interrupted_one_resumed(tokenizer, pusht_store, tmp_path):
    out = tmp_path / "latents"
    encode_dataset(tokenizer, pusht_store, out, progress=False)
    files = sorted((out / "episodes").glob("*.npy"))
    stamps = [f.stat().st_mtime_ns for f in files]
    encode_dataset(tokenizer, pusht_store, out, progress=False)
    assert [f.stat().st_mtime_ns for f in files] == stamps  # nothing re-encoded
    # interrupted: header says incomplete and one episode file is missing
    h = json.loads((out / CACHE_FILE).read_text())
    (out / CACHE_FILE).write_text(json.dumps({**h, "complete": False}))
    files[1].unlink()
    with pytest.raises(ValueError, match="incomplete"):
        LatentCache.open(out)
    again = encode_dataset(tokenizer, pusht_store, out, progress=False)
    assert files[1].exists() and files[0].stat().st_mtime_ns == stamps[0]
    assert again.episode(pusht_store.episode_ids()[1]).shape[1:] == tokenizer.latent_shape


def test_corrupt_cache_file_names_the_file(cache, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(cache.root, root)
    i = cache.episode_ids()[0]
    path = root / "episodes" / f"{i:06d}.npy"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match=path.name):
        LatentCache.open(root).episode(i)
    (root / CACHE_FILE).write_text("{")
    with pytest.raises(ValueError, match=CACHE_FILE):
        LatentCache.open(root)


def test_encode_command_line(tokenizer, pusht_store, tmp_path, capsys):
    tokenizer.save_pretrained(tmp_path / "tok")
    out = tmp_path / "latents"
    rc = main(
        [
            "encode",
            "--data",
            str(pusht_store.root),
            "--tokenizer",
            str(tmp_path / "tok"),
            "--out",
            str(out),
            "--quiet",
            "batch_size=5",
        ]
    )
    assert rc == 0 and "frames/s" in capsys.readouterr().out
    cache = LatentCache.open(
        out, tokenizer=Tokenizer.from_pretrained(tmp_path / "tok"), store=pusht_store
    )
    assert len(cache) == len(pusht_store)


def test_the_cache_of_another_dataset_is_kept_unless_forced(tokenizer, pusht_store, tmp_path):
    """A wrong --data or --out must not delete another dataset's cache (careless report 8)."""
    other = tmp_path / "other"
    shutil.copytree(pusht_store.root, other)
    meta = json.loads((other / "meta.json").read_text())
    meta["splits"]["train"] = meta["splits"]["train"][:-1]  # another dataset: other fingerprint
    (other / "meta.json").write_text(json.dumps(meta))
    other_store = EpisodeStore.open(other)
    assert other_store.fingerprint() != pusht_store.fingerprint()
    out = tmp_path / "latents"
    encode_dataset(tokenizer, pusht_store, out, progress=False)
    files = sorted((out / "episodes").glob("*.npy"))
    with pytest.raises(ValueError, match=r"field 'data_dir': this is the latent cache of another"):
        encode_dataset(tokenizer, other_store, out, progress=False)
    assert sorted((out / "episodes").glob("*.npy")) == files  # nothing deleted
    LatentCache.open(out, tokenizer=tokenizer, store=pusht_store)  # still the first one's cache
    with pytest.raises(StaleCacheError, match="the latent cache of another dataset"):
        LatentCache.open(out, tokenizer=tokenizer, store=other_store)  # train --cache's message
    forced = encode_dataset(tokenizer, other_store, out, progress=False, force=True)
    assert forced.data_fingerprint == other_store.fingerprint()
