"""The label join: each exported frame gets the labels of its decision window.

Given the sample directory of ``fierce label`` (``labels=``), each frame also gets its decision
window's labels (the window anchored at the frame's step, first view):
``fierce.progress_target`` (-1 unknown), ``fierce.mask_<loss>`` for the five losses and
``fierce.failure_weight`` (frames without a window: masks false).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..label.manifest import read_sample_manifest
from ..label.rules import LOSSES


def read_window_labels(samples: Path) -> dict[str, dict[int, dict]]:
    """parent_id -> anchor step -> the labels of its decision window (first view)."""
    import polars as pl

    manifest = read_sample_manifest(samples)
    shards = [str(samples / f["path"]) for f in manifest["files"] if f["table"] == "sample"]
    frame = (
        pl.scan_parquet(shards)
        .filter(pl.col("sample_kind") == "window")
        .select(
            "parent_id",
            "anchor_step",
            "view",
            "progress_target",
            "failure_weight",
            *[f"mask_{loss}" for loss in LOSSES],
        )
        .sort("parent_id", "anchor_step", "view")
        .unique(["parent_id", "anchor_step"], keep="first", maintain_order=True)
        .collect()
    )
    found: dict[str, dict[int, dict]] = {}
    for row in frame.iter_rows(named=True):
        found.setdefault(row["parent_id"], {})[row["anchor_step"]] = row
    return found


def label_values(rows: dict[int, dict], steps: np.ndarray) -> dict[str, np.ndarray]:
    picked = [rows.get(int(step)) for step in steps]
    values = {
        "fierce.progress_target": np.array(
            [
                -1.0 if r is None or r["progress_target"] is None else r["progress_target"]
                for r in picked
            ],
            dtype=np.float32,
        ),
        "fierce.failure_weight": np.array(
            [
                0.0 if r is None or r["failure_weight"] is None else r["failure_weight"]
                for r in picked
            ],
            dtype=np.float32,
        ),
    }
    for loss in LOSSES:
        values[f"fierce.mask_{loss}"] = np.array(
            [r is not None and bool(r[f"mask_{loss}"]) for r in picked], dtype=bool
        )
    return values
