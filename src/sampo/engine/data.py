"""Deterministic, resumable, sharded data order for training.

Every epoch is one seeded permutation of the whole dataset, the same on every rank. It is padded
(by wrapping) to a multiple of the world size and dealt out rank by rank, ``perm[rank::world]``,
so the ranks see disjoint samples that together cover the epoch, as a DistributedSampler does.
Because of that interleaving, the first ``j`` batches of every rank are exactly the first
``j * batch * world`` samples of the permutation: the data position is one number (samples of the
epoch consumed by all ranks together) and a run can resume mid-epoch, even on another world size.

The sampler lives in the main process, so the position is exact with any number of workers; the
dataset itself should be deterministic given the index (or draw its randomness from the index).
"""

from __future__ import annotations

import random
import signal
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler


def epoch_permutation(n: int, seed: int, epoch: int, shuffle: bool = True) -> np.ndarray:
    """The order of the whole dataset in ``epoch``: a pure function of (n, seed, epoch)."""
    if not shuffle:
        return np.arange(n)
    return np.random.default_rng([seed & 0xFFFFFFFF, epoch, 0xDA7A]).permutation(n)


class ShardedSampler(Sampler[int]):
    """This rank's share of the epoch's permutation, starting at a given position."""

    def __init__(
        self, n: int, seed: int, rank: int = 0, world_size: int = 1, shuffle: bool = True
    ) -> None:
        if n <= 0:
            raise ValueError("ShardedSampler: the dataset is empty")
        if not 0 <= rank < world_size:
            raise ValueError(f"ShardedSampler: rank {rank} not in [0, {world_size})")
        self.n, self.seed, self.rank, self.world_size, self.shuffle = (
            n,
            seed,
            rank,
            world_size,
            shuffle,
        )
        self.epoch = 0
        self.start = 0  # index into this rank's shard

    @property
    def shard_size(self) -> int:
        return -(-self.n // self.world_size)  # ceil: padded epoch / world

    def shard(self, epoch: int) -> np.ndarray:
        perm = epoch_permutation(self.n, self.seed, epoch, self.shuffle)
        total = self.shard_size * self.world_size
        if total > self.n:
            perm = np.concatenate([perm, perm[: total - self.n]])
        return perm[self.rank :: self.world_size]

    def set_position(self, epoch: int, start: int) -> None:
        if not 0 <= start <= self.shard_size:
            raise ValueError(f"ShardedSampler: start {start} outside [0, {self.shard_size}]")
        self.epoch, self.start = epoch, start

    def __iter__(self) -> Iterator[int]:
        yield from (int(i) for i in self.shard(self.epoch)[self.start :])

    def __len__(self) -> int:
        return self.shard_size - self.start


def _worker_init(worker_id: int) -> None:
    # Ctrl-C is for the main process, which stops cleanly at the next step boundary.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    seed = torch.initial_seed() % 2**32
    random.seed(seed)
    np.random.seed(seed)


class BatchStream:
    """An endless stream of batches over epochs that knows its exact position.

    ``epoch`` and ``batch_in_epoch`` count the batches returned so far (not those a worker has
    prefetched), so a checkpoint taken between steps records where the next batch comes from.
    """

    def __init__(
        self,
        dataset: Dataset,
        batch_size: int,
        seed: int,
        rank: int = 0,
        world_size: int = 1,
        num_workers: int = 0,
        collate_fn: Callable[[list[Any]], Any] | None = None,
        pin_memory: bool = False,
        shuffle: bool = True,
    ) -> None:
        n = len(dataset)  # type: ignore[arg-type]
        self.sampler = ShardedSampler(n, seed, rank, world_size, shuffle)
        self.batch_size, self.world_size = batch_size, world_size
        self.batches_per_epoch = self.sampler.shard_size // batch_size
        if self.batches_per_epoch == 0:
            raise ValueError(
                f"dataset of {n} samples is too small for batch_size={batch_size} on "
                f"{world_size} process(es): need at least {batch_size * world_size}"
            )
        gen = torch.Generator().manual_seed(seed + 7919 * rank)  # keeps the global RNG untouched
        self.loader = DataLoader(
            dataset,
            batch_size=batch_size,
            sampler=self.sampler,
            drop_last=True,
            num_workers=num_workers,
            collate_fn=collate_fn,
            pin_memory=pin_memory,
            generator=gen,
            worker_init_fn=_worker_init if num_workers > 0 else None,
            persistent_workers=num_workers > 0,
        )
        self.epoch = 0
        self.batch_in_epoch = 0
        self._it: Iterator[Any] | None = None

    @property
    def samples_in_epoch(self) -> int:
        """Samples of the current epoch consumed by all ranks together."""
        return self.batch_in_epoch * self.batch_size * self.world_size

    def seek(self, epoch: int, samples_in_epoch: int) -> None:
        """Continue from a saved position (possibly saved with another batch size or world size)."""
        per_step = self.batch_size * self.world_size
        self.epoch, self.batch_in_epoch = (
            epoch,
            min(samples_in_epoch // per_step, self.batches_per_epoch),
        )
        self._it = None

    def next(self) -> Any:
        if self.batch_in_epoch >= self.batches_per_epoch:
            self.epoch, self.batch_in_epoch, self._it = self.epoch + 1, 0, None
        if self._it is None:
            self.sampler.set_position(self.epoch, self.batch_in_epoch * self.batch_size)
            self._it = iter(self.loader)
        batch = next(self._it)
        self.batch_in_epoch += 1
        return batch
