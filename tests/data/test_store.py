"""Episode store: round trip, corrupt files, skip-bad, incomplete datasets, fingerprints."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sampo.data.meta import DatasetMeta
from sampo.data.splits import make_splits
from sampo.data.store import CorruptEpisodeError, EpisodeStore, write_episode, write_meta


def make_store(root, n=4, T=12, A=2, seed=0):
    rng = np.random.default_rng(seed)
    meta = DatasetMeta(
        fps=10.0,
        image_shape=(16, 16, 3),
        action_dim=A,
        action_names=["x", "y"],
        action_low=[-1.0, -1.0],
        action_high=[1.0, 1.0],
        noop_action=[0.0, 0.0],
        noop_source="explicit",
    )
    data = {}
    for i in range(n):
        frames = rng.integers(0, 255, (T + i, 16, 16, 3), dtype=np.uint8)
        actions = rng.uniform(-1, 1, (T + i - 1, A)).astype(np.float32)
        rewards = rng.uniform(0, 1, T + i - 1).astype(np.float32)
        rec = write_episode(
            root,
            i,
            frames,
            actions,
            instruction="push",
            rewards=rewards,
            state=rng.normal(size=(T + i, 3)).astype(np.float32),
        )
        meta.episodes.append(rec)
        data[i] = (frames, actions, rewards)
    meta.splits = make_splits(list(range(n)), 0.25, 0.25, seed=0)
    write_meta(root, meta)
    return data


def test_round_trip_is_exact(tmp_path):
    data = make_store(tmp_path)
    store = EpisodeStore.open(tmp_path, verify=True)
    assert len(store) == 4 and store.meta.num_frames == sum(12 + i for i in range(4))
    for i, (frames, actions, rewards) in data.items():
        ep = store.episode(i)
        assert isinstance(ep.frames, np.memmap)  # memory-mapped, not loaded whole
        np.testing.assert_array_equal(ep.frames, frames)
        np.testing.assert_array_equal(ep.actions, actions)
        np.testing.assert_array_equal(ep.rewards, rewards)
        assert ep.instruction == "push" and ep.state.shape == (12 + i, 3)


def test_trailing_action_is_dropped_and_bad_shapes_refused(tmp_path):
    frames = np.zeros((5, 8, 8, 3), np.uint8)
    rec = write_episode(tmp_path, 0, frames, np.zeros((5, 2), np.float32))
    assert rec.length == 5
    with pytest.raises(ValueError, match="actions must be"):
        write_episode(tmp_path, 1, frames, np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match="NaN"):
        write_episode(tmp_path, 2, frames, np.full((4, 2), np.nan, np.float32))
    with pytest.raises(ValueError, match="uint8"):
        write_episode(tmp_path, 3, frames.astype(np.float32))


def test_truncated_file_names_the_file(tmp_path):
    make_store(tmp_path)
    path = tmp_path / "episodes" / "000002" / "frames.npy"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(CorruptEpisodeError, match=str(path)):
        EpisodeStore.open(tmp_path)


def test_nan_actions_on_disk_are_a_corrupt_episode(tmp_path):
    # written by something other than write_episode (which refuses them): found at open, with
    # the file named, instead of at the end of a training run
    make_store(tmp_path)
    path = tmp_path / "episodes" / "000001" / "actions.npy"
    a = np.load(path)
    a[3, 1] = np.nan
    np.save(path, a)
    with pytest.raises(CorruptEpisodeError, match=f"{path}: holds NaN or inf"):
        EpisodeStore.open(tmp_path)
    with pytest.warns(UserWarning, match="skipped 1"):
        assert EpisodeStore.open(tmp_path, skip_bad=True).indices == [0, 2, 3]


def test_skip_bad_reports_how_many(tmp_path):
    make_store(tmp_path)
    (tmp_path / "episodes" / "000001" / "actions.npy").unlink()
    (tmp_path / "episodes" / "000003" / "episode.json").write_text("{not json")
    with pytest.warns(UserWarning, match="skipped 2"):
        store = EpisodeStore.open(tmp_path, skip_bad=True)
    assert sorted(store.skipped) == [1, 3] and store.indices == [0, 2]
    assert all(i in (0, 2) for i in store.episode_ids("train") + store.episode_ids("val"))


def test_flipped_bytes_caught_by_verify(tmp_path):
    make_store(tmp_path)
    path = tmp_path / "episodes" / "000000" / "actions.npy"
    raw = bytearray(path.read_bytes())
    raw[-1] ^= 0xFF
    path.write_bytes(bytes(raw))
    EpisodeStore.open(tmp_path)  # shapes still fine
    with pytest.raises(CorruptEpisodeError, match="sha256"):
        EpisodeStore.open(tmp_path, verify=True)


def test_corrupt_or_incomplete_meta(tmp_path):
    make_store(tmp_path)
    meta_path = tmp_path / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["complete"] = False
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="incomplete"):
        EpisodeStore.open(tmp_path)
    assert len(EpisodeStore.open(tmp_path, allow_incomplete=True)) == 4
    del meta["fps"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="missing field.*fps"):
        EpisodeStore.open(tmp_path)
    meta_path.write_text("{")
    with pytest.raises(ValueError, match="meta.json.*corrupt"):
        EpisodeStore.open(tmp_path)


def test_fingerprint_changes_with_data(tmp_path):
    make_store(tmp_path)
    before = EpisodeStore.open(tmp_path).fingerprint()
    assert EpisodeStore.open(tmp_path).fingerprint() == before
    write_episode(tmp_path, 0, np.ones((12, 16, 16, 3), np.uint8), np.zeros((11, 2), np.float32))
    assert EpisodeStore.open(tmp_path).fingerprint() != before


def test_splits_are_deterministic_and_disjoint():
    a = make_splits(list(range(50)), 0.1, 0.1, seed=3)
    assert a == make_splits(list(range(50)), 0.1, 0.1, seed=3)
    assert a != make_splits(list(range(50)), 0.1, 0.1, seed=4)
    together = a["train"] + a["val"] + a["test"]
    assert sorted(together) == list(range(50)) and len(a["val"]) == 5 and len(a["test"]) == 5
