"""Which messages the sample holds, and what the record times and header stamps say.

The sample of a stream with N = ``sample`` is its first N messages plus, for each of N times
spread evenly over the whole input, the stream's first message at or after that time. The
times are shared by every stream of an input, so the spread messages of all topics lie
together in a few chunks of the log, and reading them costs a few chunk reads, not one per
topic and time.
"""

from __future__ import annotations

import numpy as np

from .report import HeaderTiming, Rate

ROBUST_SIGMA = 1.4826  # median absolute deviation -> standard deviation, for normal data


def spread_times(start_ns: int, end_ns: int, sample: int) -> np.ndarray:
    """``sample`` times at the middles of equal parts of [start, end]."""
    parts = (np.arange(sample, dtype=np.float64) + 0.5) / max(sample, 1)
    return (start_ns + parts * (end_ns - start_ns)).astype(np.int64)


def pick(times: np.ndarray, sample: int, targets: np.ndarray) -> np.ndarray:
    """Indices into ``times`` (sorted record times of one stream) of its sampled messages:
    the first ``sample`` and the first at or after each target, in order, without repeats."""
    first = np.arange(min(sample, len(times)))
    spread = np.searchsorted(times, targets, side="left")
    return np.unique(np.concatenate([first, spread[spread < len(times)]]))


def rate(times: np.ndarray) -> Rate | None:
    """Median, spread and longest of the intervals between consecutive record times."""
    return interval_rate(np.diff(np.sort(times)))


def interval_rate(intervals_ns: np.ndarray) -> Rate | None:
    """The same from the intervals themselves (ns), e.g. within each of several episodes."""
    if not len(intervals_ns):
        return None
    intervals = np.asarray(intervals_ns, dtype=np.float64) / 1e6  # ms
    median = float(np.median(intervals))
    return Rate(
        rate_hz=1e3 / median if median > 0 else None,
        median_interval_ms=median,
        jitter_ms=ROBUST_SIGMA * float(np.median(np.abs(intervals - median))),
        min_interval_ms=float(intervals.min()),
        max_interval_ms=float(intervals.max()),
    )


def header_timing(
    record_ns: list[int], header_ns: list[int], span_ns: int, frame_id: str
) -> HeaderTiming:
    """Header stamps against record times of the sampled messages (in record order).
    ``span_ns`` is the stream's whole duration: the skew is the change of header - record
    over it, by the median slope between pairs of sampled messages (Theil-Sen: a few
    messages stamped far off, a clock jump, do not tilt it). A stamp of 0 (never set) is
    counted, not compared."""
    record = np.asarray(record_ns, dtype=np.int64)
    header = np.asarray(header_ns, dtype=np.int64)
    stamped = header != 0
    record, header = record[stamped], header[stamped]
    unstamped = int(np.count_nonzero(~stamped))
    if not len(header):
        return HeaderTiming(len(stamped), unstamped, None, None, None, 0, frame_id)
    offsets = (header - record).astype(np.float64) / 1e6  # ms
    slope = _median_slope((record - record[0]).astype(np.float64) / 1e9, offsets)
    skew = None if slope is None else float(slope * span_ns / 1e9)
    backward = int(np.count_nonzero(np.diff(header) < 0))
    return HeaderTiming(
        sampled=len(stamped),
        unstamped=unstamped,
        offset_ms=float(np.median(offsets)),
        skew_ms=skew,
        monotonic=backward == 0,
        backward_steps=backward,
        frame_id=frame_id,
    )


def _median_slope(x: np.ndarray, y: np.ndarray) -> float | None:
    """The median of the slopes between every pair of points with distinct x."""
    i, j = np.triu_indices(len(x), k=1)
    dx = x[j] - x[i]
    keep = dx != 0
    if not keep.any():
        return None
    return float(np.median((y[j] - y[i])[keep] / dx[keep]))
