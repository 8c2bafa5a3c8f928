"""RLDS / TFDS: a prepared dataset folder as TFDS writes it (features.json, dataset_info.json,
tfrecord shards of flattened episode Examples), imported; bad shards rejected."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from PIL import Image

from sampo.data.importers import ImportOptions, import_dataset
from sampo.data.store import EpisodeStore
from tests.data.importers.tfexample import example, write_tfrecord

H, W = 24, 32


def tensor(dtype, *shape):
    return {
        "pythonClassName": "tensorflow_datasets.core.features.tensor_feature.Tensor",
        "tensor": {
            "shape": {"dimensions": [str(d) for d in shape]},
            "dtype": dtype,
            "encoding": "none",
        },
    }


def image(fmt):
    return {
        "pythonClassName": "tensorflow_datasets.core.features.image_feature.Image",
        "image": {
            "shape": {"dimensions": [str(H), str(W), "3"]},
            "dtype": "uint8",
            "encodingFormat": fmt,
        },
    }


def fdict(d):
    return {
        "pythonClassName": "tensorflow_datasets.core.features.features_dict.FeaturesDict",
        "featuresDict": {"features": d},
    }


def features_json(nested_action):
    action = (
        fdict({"world_vector": tensor("float32", 3), "gripper": tensor("float32", 1)})
        if nested_action
        else tensor("float32", 7)
    )
    steps = fdict(
        {
            "action": action,
            "is_first": tensor("bool"),
            "is_last": tensor("bool"),
            "is_terminal": tensor("bool"),
            "reward": tensor("float32"),
            "language_instruction": {
                "pythonClassName": "tensorflow_datasets.core.features.text_feature.Text",
                "text": {},
            },
            "observation": fdict(
                {"image": image("jpeg"), "wrist_image": image("png"), "state": tensor("float32", 7)}
            ),
        }
    )
    return fdict(
        {
            "steps": {
                "pythonClassName": "tensorflow_datasets.core.features.dataset_feature.Dataset",
                "sequence": {"feature": steps, "length": "-1"},
            },
            "episode_metadata": fdict(
                {
                    "file_path": {
                        "pythonClassName": "tensorflow_datasets.core.features.text_feature.Text",
                        "text": {},
                    }
                }
            ),
        }
    )


def encode(img, fmt):
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format=fmt, quality=95)
    return buf.getvalue()


def episode(rng, T, nested):
    y, x = np.mgrid[0:H, 0:W]
    imgs = (
        np.stack(
            [
                np.stack([(128 + 90 * np.sin(x / 5 + t + c) * np.cos(y / 6)) for c in range(3)], -1)
                for t in range(T)
            ]
        )
        .clip(0, 255)
        .astype(np.uint8)
    )
    wrist = rng.integers(0, 255, (T, H, W, 3), dtype=np.uint8)
    state = rng.normal(size=(T, 7)).astype(np.float32)
    act = rng.normal(size=(T, 4 if nested else 7)).astype(np.float32)
    feats = {
        "steps/observation/image": [encode(i, "JPEG") for i in imgs],
        "steps/observation/wrist_image": [encode(i, "PNG") for i in wrist],
        "steps/observation/state": state,
        "steps/is_first": np.eye(1, T, 0, dtype=np.int64)[0],
        "steps/is_last": np.eye(1, T, T - 1, dtype=np.int64)[0],
        "steps/is_terminal": np.eye(1, T, T - 1, dtype=np.int64)[0],
        "steps/reward": np.eye(1, T, T - 1, dtype=np.float32)[0],
        "steps/language_instruction": ["pick up the cup"] * T,
        "episode_metadata/file_path": "/data/raw/ep.h5",
    }
    if nested:
        feats["steps/action/world_vector"] = act[:, :3]
        feats["steps/action/gripper"] = act[:, 3:]
    else:
        feats["steps/action"] = act
    return feats, imgs, wrist, state, act


def write_rlds(
    root, nested=False, shards=(("train", [5, 6]), ("train", [4]), ("test", [5])), seed=0
):
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True)
    (root / "features.json").write_text(json.dumps(features_json(nested)))
    eps, split_lengths = [], {}
    counts = {}
    for split, _ in shards:
        counts[split] = counts.get(split, 0) + 1
    idx = {}
    for split, lengths in shards:
        i = idx.get(split, 0)
        idx[split] = i + 1
        recs = []
        for T in lengths:
            feats, *rest = episode(rng, T, nested)
            recs.append(example(feats))
            eps.append((split, *rest))
        write_tfrecord(root / f"toy_ds-{split}.tfrecord-{i:05d}-of-{counts[split]:05d}", recs)
        split_lengths.setdefault(split, []).append(str(len(lengths)))
    (root / "dataset_info.json").write_text(
        json.dumps(
            {
                "fileFormat": "tfrecord",
                "name": "toy_ds",
                "version": "0.1.0",
                "splits": [
                    {
                        "name": s,
                        "filepathTemplate": "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}",
                        "shardLengths": v,
                        "numBytes": "0",
                    }
                    for s, v in split_lengths.items()
                ],
            }
        )
    )
    return eps


def test_rlds_import(tmp_path):
    eps = write_rlds(tmp_path / "toy_ds" / "0.1.0")
    import_dataset("rlds", tmp_path / "toy_ds" / "0.1.0", tmp_path / "out", progress=False)
    store = EpisodeStore.open(tmp_path / "out", verify=True)
    m = store.meta
    assert len(store) == 4 and m.action_dim == 7 and m.image_shape == (H, W, 3)
    assert store.episode_ids("test") == [3]
    assert m.info["camera"] == "image" and m.info["cameras"] == ["image", "wrist_image"]
    for i, (_split, imgs, _wrist, state, act) in enumerate(eps):
        ep = store.episode(i)
        assert len(ep) == len(imgs) and ep.instruction == "pick up the cup"
        assert np.abs(ep.frames.astype(float) - imgs).mean() < 4  # JPEG
        np.testing.assert_array_equal(ep.actions, act[:-1])
        np.testing.assert_array_equal(ep.state, state)
        np.testing.assert_array_equal(ep.rewards, np.eye(1, len(imgs), len(imgs) - 1)[0][:-1])
        assert ep.extras["is_last"][-1] and not ep.extras["is_last"][0]


def test_rlds_nested_action_png_camera_relative(tmp_path):
    eps = write_rlds(tmp_path / "d", nested=True, shards=(("train", [5, 5]),))
    opts = ImportOptions(camera="wrist_image", relative_to=None)
    import_dataset("rlds", tmp_path / "d", tmp_path / "out", opts, progress=False)
    store = EpisodeStore.open(tmp_path / "out")
    m = store.meta
    assert m.action_dim == 4
    assert m.info["actions"]["names_raw"] == [
        "action/world_vector[0]",
        "action/world_vector[1]",
        "action/world_vector[2]",
        "action/gripper",
    ]
    np.testing.assert_array_equal(store.episode(1).frames, eps[1][2])  # PNG is lossless
    np.testing.assert_array_equal(store.episode(1).actions, eps[1][4][:-1])
    with pytest.raises(
        ValueError, match="--relative-to 'state': the state has 7 dimensions, the action 4"
    ):
        import_dataset(
            "rlds",
            tmp_path / "d",
            tmp_path / "o2",
            ImportOptions(relative_to="state"),
            progress=False,
        )


def test_rlds_bad_input(tmp_path):
    root = tmp_path / "d"
    write_rlds(root, shards=(("train", [5, 5]),))
    shard = root / "toy_ds-train.tfrecord-00000-of-00001"
    info = json.loads((root / "dataset_info.json").read_text())
    info["splits"][0]["shardLengths"] = ["3"]
    (root / "dataset_info.json").write_text(json.dumps(info))
    with pytest.raises(
        ValueError,
        match=r"tfrecord-00000-of-00001: 2 episodes, dataset_info.json field 'shardLengths' says 3",
    ):
        import_dataset("rlds", root, tmp_path / "o1", progress=False)
    info["splits"][0]["shardLengths"] = ["1"]
    (root / "dataset_info.json").write_text(json.dumps(info))
    rng = np.random.default_rng(3)
    feats, *_ = episode(rng, 5, False)
    feats["steps/action"] = feats["steps/action"][:4]
    write_tfrecord(shard, [example(feats)])
    with pytest.raises(
        ValueError,
        match=r"tfrecord-00000-of-00001 \(record at byte 0\): feature 'steps/action' has 28 "
        r"values, expected 35",
    ):
        import_dataset("rlds", root, tmp_path / "o2", progress=False)
    feats, *_ = episode(rng, 5, False)
    feats["steps/observation/image"][2] = b"not a jpeg"
    write_tfrecord(shard, [example(feats)])
    with pytest.raises(ValueError, match=r"steps/observation/image\[2\]: not a decodable image"):
        import_dataset("rlds", root, tmp_path / "o3", progress=False)
    (root / "features.json").write_text("{")
    with pytest.raises(ValueError, match=r"features.json: corrupt TFDS features.json"):
        import_dataset("rlds", root, tmp_path / "o4", progress=False)
