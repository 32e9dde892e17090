"""The rerun columns every part of a recording is sent with, on its one timeline.

Each helper sends one entity's rows with ``send_columns`` at times on :data:`TIMELINE`: the
nanoseconds since ``clock.start_ns`` (``clock`` is anything with a ``start_ns``: an
episode, whose zero is its first step, or a corpus video's own clock, whose zero is 0).
"""

from __future__ import annotations

import numpy as np
import polars as pl

from ..label.rules import LOSSES

TIMELINE = "episode_time"
SUPERVISED = "supervised"
MEDIA_TYPES = {"jpeg": "image/jpeg", "png": "image/png"}


def time_column(clock, stamps_ns) -> object:
    """A :data:`TIMELINE` column of ``stamps_ns`` less ``clock.start_ns``."""
    import rerun as rr

    offsets = np.asarray(stamps_ns, dtype=np.int64) - clock.start_ns
    return rr.TimeColumn(TIMELINE, duration=offsets.astype("timedelta64[ns]"))


def scalars(rec, clock, path: str, stamps_ns, values, name: str) -> None:
    """One scalar series, its finite values only (a null is no point, not a zero)."""
    import rerun as rr

    values = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(values)
    if not keep.any():
        return
    rec.log(path, rr.SeriesLines(names=name), static=True)
    rec.send_columns(
        path,
        indexes=[time_column(clock, np.asarray(stamps_ns)[keep])],
        columns=rr.Scalars.columns(scalars=values[keep]),
    )


def text_log(rec, clock, path: str, stamps_ns, texts, levels) -> None:
    """Text log lines at ``stamps_ns``, one level each (none sent when there are none)."""
    import rerun as rr

    if len(texts):
        rec.send_columns(
            path,
            indexes=[time_column(clock, stamps_ns)],
            columns=rr.TextLog.columns(text=list(texts), level=list(levels)),
        )


def state_changes(rec, clock, path: str, stamps_ns, values) -> None:
    """A state lane: each state from its time to the next one's."""
    import rerun as rr

    rec.send_columns(
        path, indexes=[time_column(clock, stamps_ns)], columns=rr.StateChange.columns(state=values)
    )


def encoded_images(rec, clock, path: str, stamps_ns, blobs, media_type: str) -> None:
    """Encoded frames (JPEG or PNG bytes) at ``stamps_ns``."""
    import rerun as rr

    if len(blobs):
        rec.send_columns(
            path,
            indexes=[time_column(clock, stamps_ns)],
            columns=rr.EncodedImage.columns(blob=list(blobs), media_type=[media_type] * len(blobs)),
        )


def mask_state(mask: int, reason: str | None) -> str:
    """A loss's lane state at one sample: ``supervised``, or ``masked: <reasons>``."""
    return SUPERVISED if mask else f"masked: {reason}"


def mask_lanes(rec, clock, prefix: str, windows: pl.DataFrame, end_ns: int) -> None:
    """One lane per loss, ``<prefix>/<loss>``: at each window's ``timestamp_ns``
    ``supervised`` or ``masked: <reasons>``, closed at ``end_ns``."""
    import rerun as rr

    stamps = windows["timestamp_ns"].to_list()
    for loss in LOSSES:
        path = f"{prefix}/{loss}"
        rec.log(
            path, rr.StateConfiguration(values=[SUPERVISED], colors=[(60, 170, 90)]), static=True
        )
        lane = [
            mask_state(m, r)
            for m, r in windows.select(f"mask_{loss}", f"reason_{loss}").iter_rows()
        ]
        state_changes(rec, clock, path, [*stamps, end_ns], [*lane, ""])
