"""Frame strips for the report: a few frames of one camera view spread over an episode,
decoded from the steps' encoded bytes and written small as JPEG beside the page.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import polars as pl

from ..dataset.schema import camera_column
from ..dataset.shards import atomic_write_bytes

STRIP_FRAMES = 6
THUMBNAIL_HEIGHT = 72


def strip_steps(steps: pl.DataFrame, view: str, count: int = STRIP_FRAMES) -> pl.DataFrame:
    """(step, timestamp_ns, frame) of up to ``count`` steps with a frame of ``view``, evenly
    spread from the first to the last (both included)."""
    column = camera_column(view)
    framed = steps.filter(pl.col(column).is_not_null()).select("step", "timestamp_ns", column)
    if framed.height <= count:
        return framed
    picks = np.unique(np.linspace(0, framed.height - 1, count).round().astype(int))
    return framed[picks.tolist()]


def thumbnail(encoded: bytes, height: int = THUMBNAIL_HEIGHT) -> bytes | None:
    """One encoded frame (JPEG or PNG) as a JPEG ``height`` pixels high; None when the bytes
    do not decode."""
    image = cv2.imdecode(np.frombuffer(encoded, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return None
    width = max(1, round(image.shape[1] * height / image.shape[0]))
    small = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return data.tobytes() if ok else None


def write_strip(
    steps: pl.DataFrame, view: str, folder: Path, stem: str, start_ns: int
) -> list[tuple[str, int, float]]:
    """Write the strip of one episode view as ``folder/<stem>-<k>.jpg``; returns (file name,
    step, seconds since ``start_ns``) of each thumbnail written."""
    written = []
    picked = strip_steps(steps, view)
    for k, (step, stamp, frame) in enumerate(picked.iter_rows()):
        data = thumbnail(frame)
        if data is None:
            continue
        name = f"{stem}-{k}.jpg"
        atomic_write_bytes(folder / name, data)
        written.append((name, step, (stamp - start_ns) / 1e9))
    return written
