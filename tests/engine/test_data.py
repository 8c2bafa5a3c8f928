"""The data order: seeded, sharded across ranks without duplicates, resumable mid-epoch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sampo.engine.data import BatchStream, ShardedSampler
from tests.engine.train_toy import RegressionData


def _indices(stream: BatchStream, n: int) -> list[list[int]]:
    return [stream.next()["index"].tolist() for _ in range(n)]


@pytest.mark.parametrize("n, world", [(40, 2), (41, 3), (7, 4)])
def test_ranks_get_disjoint_shards_that_cover_the_epoch(n, world):
    shards = [list(ShardedSampler(n, seed=1, rank=r, world_size=world)) for r in range(world)]
    assert len({len(s) for s in shards}) == 1  # equal lengths (padded by wrapping)
    flat = [i for s in shards for i in s]
    assert set(flat) == set(range(n))
    pad = len(flat) - n
    assert pad < world and len(flat) - len(set(flat)) == pad  # only the padding repeats


def test_epochs_are_reshuffled_deterministically():
    s = ShardedSampler(50, seed=0)
    e0 = list(s)
    s.set_position(1, 0)
    e1 = list(s)
    assert e0 != e1 and sorted(e0) == sorted(e1) == list(range(50))
    again = ShardedSampler(50, seed=0)
    again.set_position(1, 0)
    assert list(again) == e1
    assert list(ShardedSampler(50, seed=1)) != e0


def test_stream_resumes_mid_epoch_exactly():
    data = RegressionData(40)  # 5 batches of 8 per epoch: 13 batches cross two epoch boundaries
    ref = BatchStream(data, 8, seed=3)
    expected = _indices(ref, 13)
    first = BatchStream(data, 8, seed=3)
    _indices(first, 7)
    pos = (first.epoch, first.samples_in_epoch)
    assert pos == (1, 16)
    resumed = BatchStream(data, 8, seed=3)
    resumed.seek(*pos)
    assert _indices(resumed, 6) == expected[7:]


def test_position_carries_over_to_another_world_size():
    data = RegressionData(48)
    one = BatchStream(data, 8, seed=5)  # global batch 8
    batches = _indices(one, 6)
    two = [BatchStream(data, 4, seed=5, rank=r, world_size=2) for r in range(2)]  # global 8
    for s in two:
        s.seek(0, 16)  # after two global batches
    for step in range(2, 6):
        together = sorted(two[0].next()["index"].tolist() + two[1].next()["index"].tolist())
        assert together == sorted(batches[step])


def test_stream_leaves_the_global_rng_alone_and_workers_give_the_same_batches():
    data = RegressionData(40)
    state = torch.get_rng_state()
    np_state = np.random.get_state()[1].copy()
    plain = _indices(BatchStream(data, 8, seed=2), 8)
    assert torch.equal(torch.get_rng_state(), state)
    assert np.array_equal(np.random.get_state()[1], np_state)
    workers = _indices(BatchStream(data, 8, seed=2, num_workers=2), 8)
    assert workers == plain


def test_too_small_a_dataset_is_a_clear_error():
    with pytest.raises(ValueError, match="too small"):
        BatchStream(RegressionData(6), 4, seed=0, world_size=2)
