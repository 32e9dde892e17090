"""Content hashes: every source byte and every written file is named by its sha256, and every
episode by what it recorded."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pyarrow as pa

BLOCK = 1 << 22
CONTENT_COLUMNS = ("state", "command")  # what content_sha256 reads of a step table


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while block := handle.read(BLOCK):
            digest.update(block)
    return digest.hexdigest()


def content_sha256(steps: pa.Table) -> str | None:
    """sha256 of what an episode recorded: its number of steps and its state and command rows
    (float32, NaN where a step has none; a passive recording has no command column, so its
    state alone), in step order. Copies of one execution (the same
    episode in two shards, a duplicated record, a bag and its MCAP conversion) have the same
    values whatever their file bytes and frame encoding; two executions do not. Frames are left
    out on purpose: re-encoding changes their bytes, not what happened. None where neither
    values vary (a frozen recording could equal another)."""
    digest = hashlib.sha256(f"steps:{steps.num_rows}".encode())
    varies = False
    for name in (c for c in CONTENT_COLUMNS if c in steps.column_names):
        column = steps.column(name).combine_chunks()  # fixed-size lists, null where missing
        width = column.type.list_size
        matrix = np.full((len(column), width), np.nan, np.float32)
        valid = column.is_valid().to_numpy(zero_copy_only=False)
        matrix[valid] = column.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)
        present = matrix[valid]
        varies = varies or (len(present) > 1 and bool((np.ptp(present, axis=0) > 0).any()))
        digest.update(f"{name}:{width}:".encode() + matrix.tobytes())
    return digest.hexdigest() if varies else None
