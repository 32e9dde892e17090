"""Batches of decoded samples: :func:`collate` (tensors stacked, per-frame ones padded to the
longest window, strings as lists) and :class:`Batch`, the batch that crosses a DataLoader
worker's queue as one tensor per dtype."""

from __future__ import annotations

import math

import torch

from .fields import WINDOW_KEYS


def _stack(key: str, values: list[torch.Tensor]) -> torch.Tensor:
    if key in WINDOW_KEYS and len({v.shape for v in values}) > 1:
        longest = max(v.shape[0] for v in values)
        padded = values[0].new_zeros((len(values), longest, *values[0].shape[1:]))
        for i, value in enumerate(values):
            padded[i, : value.shape[0]] = value
        return padded
    return torch.stack(values)


class Batch(dict):
    """A collated batch: a dict that crosses a process boundary (a DataLoader worker's queue)
    as one tensor per dtype, unpacked into views on the other side. torch shares every tensor
    it sends through a shared-memory segment and a file descriptor of its own; measured on
    2 cores, that is ~0.5 ms a tensor, and a sample batch holds ~40 (22 ms a batch, against
    ~6 ms for its two frame tensors alone)."""

    def __reduce__(self):
        tensors = {k: v for k, v in self.items() if isinstance(v, torch.Tensor)}
        dtypes = sorted({v.dtype for v in tensors.values()}, key=str)
        flats, layout = [], {}
        for index, dtype in enumerate(dtypes):
            parts, offset = [], 0
            for key, value in tensors.items():
                if value.dtype == dtype:
                    layout[key] = (index, offset, tuple(value.shape))
                    parts.append(value.reshape(-1))
                    offset += value.numel()
            flats.append(torch.cat(parts))
        rest = {k: v for k, v in self.items() if k not in tensors}
        return _unpack_batch, (list(self), flats, layout, rest)


def _unpack_batch(keys: list, flats: list, layout: dict, rest: dict) -> Batch:
    batch = Batch()
    for key in keys:
        if key in layout:
            index, offset, shape = layout[key]
            numel = math.prod(shape)
            batch[key] = flats[index][offset : offset + numel].view(shape)
        else:
            batch[key] = rest[key]
    return batch


def collate(items: list[dict]) -> Batch:
    """Batch decoded samples or pairs: tensors stacked on a new first dimension (the per-frame
    ones zero-padded to the longest window, their masks false there), strings (and anything
    else) as lists, nested dicts (a pair's chosen / rejected) batched alike."""
    if not items:
        raise ValueError("collate of an empty batch")
    batch = Batch()
    for key, first in items[0].items():
        values = [item[key] for item in items]
        if isinstance(first, dict):
            batch[key] = collate(values)
        elif isinstance(first, torch.Tensor):
            batch[key] = _stack(key, values)
        else:
            batch[key] = values
    return batch
