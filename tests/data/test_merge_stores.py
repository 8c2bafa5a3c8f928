"""scripts/merge_stores.py: old and new episodes in one store, the first store's split kept."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from sampo.data.store import EpisodeStore
from tests.helpers.tiny_world import square_episode, write_store


def script():
    path = Path(__file__).resolve().parents[2] / "scripts" / "merge_stores.py"
    spec = importlib.util.spec_from_file_location("merge_stores", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def stores(tmp_path: Path, noop_second: bool = True) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    a = write_store(tmp_path / "a", [square_episode(6, rng) for _ in range(3)],
                    {"train": [0], "val": [1], "test": [2]})  # fmt: skip
    b = write_store(tmp_path / "b", [square_episode(6, rng) for _ in range(2)],
                    {"train": [0], "test": [1]}, noop=noop_second)  # fmt: skip
    return a, b


def test_merge_keeps_the_first_split_and_puts_the_rest_in_train(tmp_path):
    a, b = stores(tmp_path)
    assert script().main([str(tmp_path / "m"), str(a), str(b)]) == 0
    m, sa, sb = (EpisodeStore.open(p) for p in (tmp_path / "m", a, b))
    assert len(m) == 5 and m.meta.splits == {"train": [0, 3, 4], "val": [1], "test": [2]}
    for i, (src, j) in enumerate([(sa, 0), (sa, 1), (sa, 2), (sb, 0), (sb, 1)]):
        np.testing.assert_array_equal(m.episode(i).frames, src.episode(j).frames)
        np.testing.assert_array_equal(m.episode(i).actions, src.episode(j).actions)
    acts = np.concatenate([s.episode(i).actions for s in (sa, sb) for i in s.indices])
    np.testing.assert_allclose(m.meta.action_mean, acts.mean(0), rtol=1e-6)  # over all episodes
    np.testing.assert_allclose(m.meta.action_std, acts.std(0), rtol=1e-6)
    assert script().main([str(tmp_path / "m"), str(a), str(b)]) == 0  # rerun: the same store
    assert EpisodeStore.open(tmp_path / "m").meta.splits == m.meta.splits


def test_stores_that_disagree_are_refused(tmp_path):
    a, b = stores(tmp_path, noop_second=False)
    with pytest.raises(SystemExit, match="noop_action differs"):
        script().main([str(tmp_path / "m"), str(a), str(b)])
