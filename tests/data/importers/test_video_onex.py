"""Video folders (Cityscapes-style PNG sequences, mp4 files) and the 1X world-model releases."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from sampo.data.importers import ImportOptions, import_dataset
from sampo.data.store import EpisodeStore
from tests.data.importers.test_lerobot import encode_mp4
from tests.data.importers.test_robonet import psnr, smooth_frames


def write_cityscapes(root, rng, cities=("aachen", "bremen"), seqs=2, T=30, h=16, w=32):
    """leftImg8bit_sequence/<split>/<city>/<city>_<seq:06d>_<frame:06d>_leftImg8bit.png"""
    out = {}
    for split, city in (("train", cities[0]), ("val", cities[1])):
        for s in range(seqs):
            frames = rng.integers(0, 255, (T, h, w, 3), dtype=np.uint8)
            seq = 19 * s + 3
            for t in range(T):
                p = (
                    root
                    / "leftImg8bit_sequence"
                    / split
                    / city
                    / f"{city}_{seq:06d}_{t + 7:06d}_leftImg8bit.png"
                )
                p.parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(frames[t]).save(p)
            out[(split, city, seq)] = frames
    return out


def test_cityscapes_sequences(tmp_path):
    seqs = write_cityscapes(tmp_path, np.random.default_rng(0))
    opts = ImportOptions(test_split="val")
    import_dataset(
        "video", tmp_path / "leftImg8bit_sequence", tmp_path / "out", opts, progress=False
    )
    store = EpisodeStore.open(tmp_path / "out", verify=True)
    m = store.meta
    assert m.action_free and m.noop_source == "absent" and len(store) == 4 and m.fps == 17
    assert store.episode_ids("test") == [2, 3]  # bremen (val) -> test
    ordered = [seqs[k] for k in sorted(seqs, key=lambda k: (k[0] != "train", k[1], k[2]))]
    for i, frames in enumerate(ordered):
        np.testing.assert_array_equal(store.episode(i).frames, frames)  # PNG: exact, in order
    assert store.episode(0).actions is None


def test_video_files_resize_and_bad_input(tmp_path):
    rng = np.random.default_rng(1)
    clips = [smooth_frames(rng, 9 + k, 48, 64) for k in range(2)]
    for k, c in enumerate(clips):
        encode_mp4(tmp_path / "clips" / f"clip{k}.mp4", c)
    import_dataset(
        "video", tmp_path / "clips", tmp_path / "out", ImportOptions(resize=32), progress=False
    )
    store = EpisodeStore.open(tmp_path / "out")
    assert store.meta.image_shape == (32, 32, 3) and store.meta.fps == 10
    assert [len(store.episode(i)) for i in store.indices] == [9, 10]
    (tmp_path / "clips" / "clip1.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match=r"clip1.mp4: not a readable video"):
        import_dataset("video", tmp_path / "clips", tmp_path / "o2", progress=False)
    p = tmp_path / "seq" / "f_0001.png"
    p.parent.mkdir()
    Image.fromarray(clips[0][0]).save(p)
    (tmp_path / "seq" / "f_0002.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    with pytest.raises(ValueError, match=r"f_0002.png: not a decodable image"):
        import_dataset("video", tmp_path / "seq", tmp_path / "o3", progress=False)


def write_1x_raw(root, rng, segs=((0, 7), (1, 5)), shards=2, H=48):
    root.mkdir(parents=True)
    (root / "metadata.json").write_text(json.dumps({"hz": 30, "num_shards": shards}))
    data = []
    for k in range(shards):
        seg = np.concatenate([np.full(n, sid + 10 * k, np.int32) for sid, n in segs])
        n = len(seg)
        states = rng.normal(size=(n, 25)).astype(np.float32)
        frames = smooth_frames(rng, n, H, H)
        seg.tofile(root / f"segment_idx_{k}.bin")
        states.tofile(root / f"states_{k}.bin")
        (root / f"metadata_{k}.json").write_text(json.dumps({"shard_num_frames": n}))
        encode_mp4(root / f"video_{k}.mp4", frames)
        data.append((seg, states, frames))
    return data


def test_1x_raw_video(tmp_path):
    data = write_1x_raw(tmp_path / "val_v2.0", np.random.default_rng(2))
    opts = ImportOptions(resize=32, relative_to="state")
    import_dataset("1x", tmp_path / "val_v2.0", tmp_path / "out", opts, progress=False)
    store = EpisodeStore.open(tmp_path / "out", verify=True)
    m = store.meta
    assert len(store) == 4 and m.fps == 30 and m.action_dim == 25 and m.image_shape == (32, 32, 3)
    assert m.noop_source == "explicit"
    k = 0
    for _seg, states, frames in data:
        for a, b in ((0, 7), (7, 12)):
            ep = store.episode(k)
            np.testing.assert_array_equal(ep.state, states[a:b])
            np.testing.assert_array_equal(ep.actions_raw, states[a + 1 : b])  # a_t = s_{t+1}
            np.testing.assert_allclose(ep.actions, states[a + 1 : b] - states[a : b - 1])
            small = np.stack(
                [
                    np.asarray(Image.fromarray(f).resize((32, 32), Image.Resampling.BICUBIC))
                    for f in frames[a:b]
                ]
            )
            assert psnr(ep.frames, small) > 30
            k += 1


def test_1x_max_length_split_and_bad_input(tmp_path):
    root = tmp_path / "d"
    write_1x_raw(root, np.random.default_rng(3), shards=1)
    opts = ImportOptions(max_length=3, split="test")  # the held-out val_v2.0 release as test
    import_dataset("1x", root, tmp_path / "out", opts, progress=False)
    store = EpisodeStore.open(tmp_path / "out")
    assert [len(store.episode(i)) for i in range(4)] == [3, 3, 3, 2]
    assert store.episode_ids("test") == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="has one view; drop --camera"):
        import_dataset("1x", root, tmp_path / "o1", ImportOptions(camera="left"), progress=False)
    (root / "metadata_0.json").write_text(json.dumps({"shard_num_frames": 13}))
    with pytest.raises(
        ValueError,
        match=r"segment_idx_0.bin: 48 bytes, metadata_0.json field 'shard_num_frames' says 13 "
        r"frames",
    ):
        import_dataset("1x", root, tmp_path / "o2", progress=False)
    (root / "metadata_0.json").write_text(json.dumps({"frames": 12}))
    with pytest.raises(ValueError, match=r"metadata_0.json: missing field 'shard_num_frames'"):
        import_dataset("1x", root, tmp_path / "o3", progress=False)


def test_1x_tokens_v11(tmp_path):
    rng = np.random.default_rng(4)
    root = tmp_path / "train_v1.1"
    (root / "actions").mkdir(parents=True)
    n = 20
    (root / "metadata.json").write_text(
        json.dumps(
            {"num_images": n, "s": 16, "vocab_size": 262144, "hz": 30, "token_dtype": "uint32"}
        )
    )
    tokens = rng.integers(0, 2**18, (n, 16, 16)).astype(np.uint32)
    tokens.tofile(root / "video.bin")
    seg = np.repeat(np.array([4, 5, 9], np.int32), [8, 7, 5])
    seg.tofile(root / "segment_ids.bin")
    acts = {}
    for name, dim in (
        ("joint_pos", 21),
        ("driving_command", 2),
        ("neck_desired", 1),
        ("l_hand_closure", 1),
        ("r_hand_closure", 1),
    ):
        acts[name] = rng.normal(size=(n, dim)).astype(np.float32)
        acts[name].tofile(root / "actions" / f"{name}.bin")
    head = import_dataset("1x", root, tmp_path / "out", progress=False)
    assert head["variant"] == "tokens-v1.1" and head["complete"] and "tokenizer" in head["note"]
    assert [s["length"] for s in head["segments"]] == [8, 7, 5]
    z = np.load(tmp_path / "out" / head["segments"][1]["file"])
    np.testing.assert_array_equal(z["tokens"], tokens[8:15])
    np.testing.assert_array_equal(z["actions"][:, :21], acts["joint_pos"][8:15])
    assert z["actions"].shape == (7, 26)
    (root / "segment_ids.bin").write_bytes(seg.tobytes()[:-4])
    with pytest.raises(
        ValueError,
        match=r"segment_ids.bin: 76 bytes, metadata.json field 'num_images' says 20 frames",
    ):
        import_dataset("1x", root, tmp_path / "o2", progress=False)


def test_frame_rates_the_store_cannot_keep_are_warned_about(tmp_path, monkeypatch):
    """Careless import report I8, I20: clips of 10 and 30 fps became one 10 fps store, and --fps
    replaced a recorded rate, silently; the source label names its kinds."""
    import tests.data.importers.test_lerobot as lr

    rng = np.random.default_rng(2)
    encode_mp4(tmp_path / "mixed" / "a.mp4", smooth_frames(rng, 6, 32, 32))
    monkeypatch.setattr(lr, "FPS", 30)
    encode_mp4(tmp_path / "mixed" / "b.mp4", smooth_frames(rng, 6, 32, 32))
    with pytest.warns(UserWarning, match="frame rates 10, 30"):
        import_dataset("video", tmp_path / "mixed", tmp_path / "o", progress=False)
    assert EpisodeStore.open(tmp_path / "o").meta.source == "video folder (2 videos)"
    with pytest.warns(UserWarning, match="--fps 5: the source records 10 fps"):
        import_dataset("video", tmp_path / "mixed" / "a.mp4", tmp_path / "o2",
                       ImportOptions(fps=5), progress=False)  # fmt: skip
    assert EpisodeStore.open(tmp_path / "o2").meta.fps == 5
