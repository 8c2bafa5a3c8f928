"""BAIR TFRecords: a fixture in the release's exact layout, imported; bad records rejected."""

from __future__ import annotations

import numpy as np
import pytest

from sampo.data.importers import ImportOptions, import_dataset
from sampo.data.importers.tfrecord import masked_crc32c, record_offsets
from sampo.data.store import EpisodeStore
from tests.data.importers.tfexample import example, write_tfrecord


def bair_video(rng, still=False):
    frames = {c: rng.integers(0, 255, (30, 64, 64, 3), dtype=np.uint8) for c in ("aux1", "main")}
    if still:
        frames["aux1"][:] = frames["aux1"][:1]
    actions = rng.normal(size=(30, 4)).astype(np.float32)
    if still:
        actions[:] = np.array([0.1, -0.2, 0.0, 0.3], np.float32) + 0.01 * actions
    ee = rng.normal(size=(30, 3)).astype(np.float32)
    feats = {}
    for i in range(30):
        feats[f"{i}/image_aux1/encoded"] = frames["aux1"][i].tobytes()
        feats[f"{i}/image_main/encoded"] = frames["main"][i].tobytes()
        feats[f"{i}/action"] = actions[i]
        feats[f"{i}/endeffector_pos"] = ee[i]
    return feats, frames, actions, ee


def write_bair(root, n_train=3, n_test=2, seed=0):
    rng = np.random.default_rng(seed)
    videos = {"train": [], "test": []}
    for split, n, name in (
        ("train", n_train, "traj_256_to_511.tfrecords"),
        ("test", n_test, "traj_0_to_255.tfrecords"),
    ):
        recs = []
        for _ in range(n):
            feats, frames, actions, ee = bair_video(rng, still=(split == "train"))
            recs.append(example(feats))
            videos[split].append((frames, actions, ee))
        write_tfrecord(root / "softmotion30_44k" / split / name, recs)
    return videos


def test_tfrecord_crc_matches_tensorboard_reference():
    from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c as ref

    for data in (b"", b"abc", bytes(range(256)) * 3):
        assert masked_crc32c(data) == ref(data)


def test_bair_import_exact(tmp_path):
    videos = write_bair(tmp_path)
    s = import_dataset("bair", tmp_path / "softmotion30_44k", tmp_path / "out", progress=False)
    store = EpisodeStore.open(tmp_path / "out", verify=True)
    assert s["episodes"] == 5 and store.meta.image_shape == (64, 64, 3)
    # train files first, then test; test split is the test folder
    assert store.episode_ids("test") == [3, 4]
    assert sorted(store.episode_ids("train") + store.episode_ids("val")) == [0, 1, 2]
    for i, (frames, actions, ee) in enumerate(videos["train"] + videos["test"]):
        ep = store.episode(i)
        np.testing.assert_array_equal(ep.frames, frames["aux1"])
        np.testing.assert_array_equal(ep.actions, actions[:29])
        np.testing.assert_array_equal(ep.state, ee)
    # a_∅ from the still train videos (frames constant there)
    m = store.meta
    assert m.noop_source == "estimated"
    np.testing.assert_allclose(m.noop_action, [0.1, -0.2, 0.0, 0.3], atol=0.02)
    assert m.info["import"]["format"] == "bair" and m.info["camera"] == "image_aux1"


def test_bair_camera_resize_limit(tmp_path):
    videos = write_bair(tmp_path, n_train=3, n_test=0)
    opts = ImportOptions(camera="image_main", resize=32, limit=2)
    import_dataset("bair", tmp_path / "softmotion30_44k", tmp_path / "out", opts, progress=False)
    store = EpisodeStore.open(tmp_path / "out")
    assert len(store) == 2 and store.meta.image_shape == (32, 32, 3)
    assert store.meta.info["import"]["resize"] == 32 and store.meta.info["camera"] == "image_main"
    # bicubic downscale of image_main: close to a 2x2 box average of it
    box = videos["train"][0][0]["main"].reshape(30, 32, 2, 32, 2, 3).mean((2, 4))
    assert np.abs(store.episode(0).frames.astype(float) - box).mean() < 20


def test_bair_resume_skips_written_episodes(tmp_path):
    write_bair(tmp_path)
    src, out = tmp_path / "softmotion30_44k", tmp_path / "out"
    import_dataset("bair", src, out, progress=False)
    import json
    import shutil

    meta = json.loads((out / "meta.json").read_text())
    meta["complete"] = False
    (out / "meta.json").write_text(json.dumps(meta))
    shutil.rmtree(out / "episodes" / "000002")
    stamp = (out / "episodes" / "000001" / "frames.npy").stat().st_mtime_ns
    import_dataset("bair", src, out, progress=False)
    store = EpisodeStore.open(out, verify=True)
    assert len(store) == 5
    assert (out / "episodes" / "000001" / "frames.npy").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="other settings"):
        import_dataset("bair", src, out, ImportOptions(resize=32), progress=False)


def test_bair_bad_input(tmp_path):
    write_bair(tmp_path, n_train=2, n_test=0)
    f = tmp_path / "softmotion30_44k" / "train" / "traj_256_to_511.tfrecords"
    data = f.read_bytes()
    bad = tmp_path / "trunc" / "train" / "traj_0_to_1.tfrecords"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(data[: len(data) - 100])
    with pytest.raises(ValueError, match=r"traj_0_to_1.tfrecords: truncated record .*'data'"):
        import_dataset("bair", bad, tmp_path / "o1", progress=False)
    # corrupt payload byte: CRC names the record
    off = record_offsets(f)[1]
    flip = bytearray(data)
    flip[off + 500] ^= 0xFF
    bad.write_bytes(bytes(flip))
    with pytest.raises(
        ValueError, match=r"traj_0_to_1.tfrecords: corrupt record at byte \d+ \(field 'data'"
    ):
        import_dataset("bair", bad, tmp_path / "o2", progress=False)
    # missing key / wrong shape
    rng = np.random.default_rng(1)
    feats, *_ = bair_video(rng)
    del feats["7/action"]
    write_tfrecord(bad, [example(feats)])
    with pytest.raises(
        ValueError, match=r"traj_0_to_1.tfrecords \(record at byte 0\): missing feature '7/action'"
    ):
        import_dataset("bair", bad, tmp_path / "o3", progress=False)
    feats, *_ = bair_video(rng)
    feats["3/image_aux1/encoded"] = feats["3/image_aux1/encoded"][:100]
    write_tfrecord(bad, [example(feats)])
    with pytest.raises(ValueError, match=r"feature '3/image_aux1/encoded' has 100 bytes"):
        import_dataset("bair", bad, tmp_path / "o4", progress=False)
    feats, *_ = bair_video(rng)
    feats["0/endeffector_pos"] = np.zeros(5, np.float32)
    write_tfrecord(bad, [example(feats)])
    with pytest.raises(ValueError, match=r"feature '0/endeffector_pos' has 5 values, expected 3"):
        import_dataset("bair", bad, tmp_path / "o5", progress=False)
    feats, *_ = bair_video(rng)
    feats["0/action"] = np.zeros(4, np.int64)
    write_tfrecord(bad, [example(feats)])
    with pytest.raises(ValueError, match=r"feature '0/action' is a int64 list, expected float"):
        import_dataset("bair", bad, tmp_path / "o6", progress=False)


def test_bair_interrupted_import_resumes_without_decoding_again(tmp_path, monkeypatch):
    from sampo.data.importers.bair import BairImporter

    write_bair(tmp_path)
    src, out = tmp_path / "softmotion30_44k", tmp_path / "out"
    loads, real = [], BairImporter.load

    def flaky(self, ref):
        if len(loads) == 2:
            raise KeyboardInterrupt
        loads.append(ref.key)
        return real(self, ref)

    monkeypatch.setattr(BairImporter, "load", flaky)
    with pytest.raises(KeyboardInterrupt):
        import_dataset("bair", src, out, progress=False)
    assert not EpisodeStore.open(out, allow_incomplete=True).meta.complete
    monkeypatch.setattr(
        BairImporter, "load", lambda self, ref: loads.append(ref.key) or real(self, ref)
    )
    import_dataset("bair", src, out, progress=False)
    assert len(loads) == 5 and len(set(loads)) == 5  # the 2 written episodes were not decoded again
    assert len(EpisodeStore.open(out, verify=True)) == 5
