"""Where the evaluator runs: the device a name means (``auto``: the rank's GPU under
torchrun, else the first GPU, else the CPU) and collated batches moved onto it."""

from __future__ import annotations

import os

import torch


def is_distributed() -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized()


def resolve_device(name: str) -> torch.device:
    """``auto``: CUDA when available (under torchrun, the rank's own GPU, LOCAL_RANK), else
    the CPU."""
    if name == "auto":
        if not torch.cuda.is_available():
            return torch.device("cpu")
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)) if is_distributed() else 0)
    return torch.device(name)


def to_device(batch: dict, device: torch.device) -> dict:
    """A collated batch with its tensors (nested ones too) on ``device``."""
    out = {}
    for key, value in batch.items():
        if isinstance(value, torch.Tensor):
            value = value.to(device, non_blocking=True)
        elif isinstance(value, dict):
            value = to_device(value, device)
        out[key] = value
    return out
