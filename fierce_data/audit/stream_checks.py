"""Checks of each recorded stream: gaps and jitter of its own stamps
(:func:`check_timestamps`), header clocks skewed against the recorder's
(:func:`check_clock_skew`), and frozen streams, a camera repeating its frames while the robot
moves or a state that never changes (:func:`check_frozen`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator

import numpy as np

from .episode import EpisodeData, Finding


def check_timestamps(ep: EpisodeData) -> Iterator[Finding]:
    """Gaps and jitter of every stream's own stamps (summarized at restore)."""
    for stream in ep.row["streams"]:
        median = stream["interval_median_ns"]
        if stream["messages"] < 5 or not median:
            continue
        field = stream["role"]
        if stream["gaps"]:
            yield ep.finding(
                field,
                "timestamp_gap",
                "warning",
                stream["max_interval_ns"] / 1e6,
                f"{stream['gaps']} gaps longer than 2.5x the median interval "
                f"({median / 1e6:.1f} ms) on {stream['topic']}; the longest is "
                f"{stream['max_interval_ns'] / 1e6:.1f} ms",
            )
        jitter = 1.4826 * stream["interval_mad_ns"] / median  # robust std / median
        if jitter > 0.25:
            yield ep.finding(
                field,
                "timestamp_jitter",
                "warning",
                jitter,
                f"interval jitter is {jitter:.0%} of the median interval "
                f"({median / 1e6:.1f} ms) on {stream['topic']}",
            )


HEADER_AHEAD_NS = 50_000_000  # a message is not stamped after it was received
HEADER_BEHIND_NS = 1_000_000_000  # no transport latency is this large


def check_clock_skew(ep: EpisodeData) -> Iterator[Finding]:
    """Each stream's header stamps against the recorder's receive times (median header -
    receive, plus the declared offset_ms): a header ahead of its own receipt, or more than
    1 s behind it, comes from another clock. Severe where the stream is stamped by its header
    (its steps are misaligned with the other streams); a warning where it is not."""
    for stream in ep.row["streams"]:
        measured = stream.get("header_offset_ns")
        if measured is None:
            continue
        by_header = stream["stamp_source"] == "header"
        declared = stream.get("stamp_offset_ns") or 0
        offset = measured + (declared if by_header else 0)
        if -HEADER_BEHIND_NS <= offset <= HEADER_AHEAD_NS:
            continue
        where = "ahead of" if offset > 0 else "behind"
        yield ep.finding(
            stream["role"].replace("camera:", "camera_"),
            "clock_skew",
            "severe" if by_header else "warning",
            offset / 1e9,
            f"header stamps of {stream['topic']} are {abs(offset) / 1e9:.3g} s {where} the "
            f"recorder's receive times (median over {stream['messages']} messages"
            + (f", after the declared offset of {declared / 1e6:g} ms" if declared else "")
            + "): another clock; "
            + (
                "its steps are misaligned with the other streams (declare its offset_ms, or "
                "stamp: receive)"
                if by_header
                else "the stream is stamped on receipt, so alignment is not affected"
            ),
        )


def _identical_runs(frames: list, stamps: list) -> list[tuple[int, int]]:
    """(first, last) step of every run of new messages (new stamps) with the same bytes."""
    runs, start, previous = [], None, None
    for i, (frame, stamp) in enumerate(zip(frames, stamps, strict=True)):
        key = None if frame is None else (hashlib.blake2b(frame, digest_size=16).digest(), stamp)
        same = key is not None and previous is not None and key[0] == previous[0]
        if same and key[1] != previous[1]:
            start = i - 1 if start is None else start
        elif not same or key[1] != previous[1]:
            if start is not None:
                runs.append((start, i - 1))
            start = None
        previous = key
    if start is not None:
        runs.append((start, len(frames) - 1))
    return runs


FROZEN_MOTION = 0.1  # of the episode's own state range


def check_frozen(ep: EpisodeData) -> Iterator[Finding]:
    """A camera repeating its last frame while the robot moves is frozen, over the time range
    of the repeated frames; identical frames while the robot is (nearly) at rest are only
    reported. Moving means covering at least 10 % of the episode's own range of some state
    dimension, whatever its unit: a noise-free rendered camera on which the arm moves by
    millimetres (sub-pixel) is not frozen."""
    times = ep.column("timestamp_ns")
    step = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    state = ep.matrix("state")
    finite = state[np.isfinite(state).all(axis=1)]
    scale = np.ptp(finite, axis=0) if len(finite) else np.zeros(state.shape[1])
    for column in ep.steps.columns:
        if not column.startswith("camera_") or column.endswith("_stamp_ns"):
            continue
        frames = ep.steps[column].to_list()
        stamps = ep.steps[f"{column}_stamp_ns"].to_list()
        for first, last in _identical_runs(frames, stamps):
            seconds = (last - first) * step / 1e9
            if last - first < 4 or seconds < 0.5:
                continue
            run = state[first : last + 1]
            run = run[np.isfinite(run).all(axis=1)]
            share = np.ptp(run, axis=0) / np.where(scale > 0, scale, np.inf) if len(run) else [0]
            moved = float(np.max(share))
            moving = moved >= FROZEN_MOTION
            yield ep.finding(
                column,
                "frozen_stream",
                "severe" if moving else "info",
                seconds,
                f"{last - first + 1} consecutive new frames are byte-identical ({seconds:.1f} "
                f"s) while the state covers {moved:.0%} of its episode range: the camera is "
                "frozen"
                if moving
                else f"{last - first + 1} consecutive new frames are byte-identical "
                f"({seconds:.1f} s) while the state covers {moved:.0%} of its episode range "
                "(at rest: a static scene, or frozen)",
                (int(times[first]), int(times[last])),
            )
    if len(finite) > 10 and np.ptp(finite, axis=0).max() == 0:
        yield ep.finding(
            "state",
            "frozen_stream",
            "severe",
            float(len(finite)),
            f"all {len(finite)} state vectors are identical: the state stream is frozen",
        )
