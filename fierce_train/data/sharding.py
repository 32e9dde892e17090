"""How the samples of an epoch are shared out among DataLoader workers and distributed ranks.

A DataLoader worker of a distributed rank is one *consumer*; consumer
``c = rank * num_workers + worker`` of ``K = world_size * num_workers``. The samples of an
epoch are laid out in row-group order (shard files in path order, row groups in file order;
with ``shuffle`` the row-group order and the rows inside each row group are permuted by a
generator seeded with (seed, epoch)), and consumer c takes the contiguous run
``[c N / K, (c + 1) N / K)`` of that sequence. Every sample is therefore yielded exactly once
per epoch over all consumers, each rank gets N / world_size samples to within one (ranks of a
DistributedDataParallel job stay in step), and a consumer reads only the row groups its run
overlaps: all of them but at most two boundary ones are read by no other consumer. Runs are
cut by rows rather than by whole row groups because the label stage writes row groups of up to
32 MiB (``fierce_data.dataset.shards.ROW_GROUP_BYTES``): a small split is a single row group, which
whole-row-group assignment would hand to one worker while the others idle. A consumer then
passes its rows through a shuffle buffer of ``shuffle_buffer`` rows (seeded with seed, epoch
and the consumer), so memory stays bounded by the decoded row groups (their distinct
frames at ``frame_size``, at most ``BLOCK_ROWS`` rows each: :mod:`.datasets`) that rows of
the buffer belong to. The order is deterministic for a fixed (seed, epoch, world_size,
num_workers); call ``set_epoch`` before each epoch. With ``persistent_workers=True`` the
workers keep the epoch they were started with, so use persistent workers only without
shuffling.
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Iterator

import torch
from torch.utils.data import get_worker_info


def consumer_of(rank: int, world_size: int) -> tuple[int, int]:
    """(index, count) of the calling DataLoader worker of this rank among all consumers."""
    info = get_worker_info()
    worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
    return rank * workers + worker, world_size * workers


def contiguous_run(total: int, consumer: int, consumers: int) -> tuple[int, int]:
    return consumer * total // consumers, (consumer + 1) * total // consumers


def resolve_rank(rank: int | None, world_size: int | None) -> tuple[int, int]:
    """(rank, world_size): as given, else torch.distributed's when it is initialized, else
    (0, 1). Resolved when a dataset is built, so DataLoader workers (forked or spawned)
    need not see the process group."""
    if (rank is None) != (world_size is None):
        raise ValueError("give both rank and world_size, or neither")
    if rank is None:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            return torch.distributed.get_rank(), torch.distributed.get_world_size()
        return 0, 1
    if not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} is not in [0, world_size={world_size})")
    return int(rank), int(world_size)


def shuffle_buffered(items: Iterable, size: int, rng: random.Random) -> Iterator:
    """A shuffle buffer of ``size`` items: each arriving item replaces a random one that
    leaves; the rest leave in random order at the end."""
    buffer: list = []
    for item in items:
        if len(buffer) < size:
            buffer.append(item)
            continue
        i = rng.randrange(size)
        yield buffer[i]
        buffer[i] = item
    rng.shuffle(buffer)
    yield from buffer
