"""Checks of each recorded stream: gaps and jitter of its own stamps
(:func:`check_timestamps`), header clocks skewed against the recorder's
(:func:`check_clock_skew`), and frozen streams (:func:`check_frozen`): a view that is one image
all episode long (blank), a camera repeating its frames while the robot moves, or one whose
sensor noise stopped (:func:`shows_sensor_noise`), and a state that never changes.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator

import cv2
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
        key = None if frame is None else (_digest(frame), stamp)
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


FROZEN_MOTION = 0.1  # of the episode's own state range: motion any camera shows
NOISY_FROZEN_MOTION = 0.05  # ... and half of it, where the camera certainly froze
NOISE_PAIRS = 5  # consecutive differing frames decoded to see sensor noise
NOISE_EQUAL_BLOCKS = 0.2  # sensor noise leaves fewer 8 x 8 pixel blocks than this unchanged


def check_frozen(ep: EpisodeData) -> Iterator[Finding]:
    """Camera streams whose new frames stop changing, and a state that never changes.

    A view whose every frame in the episode is one image is a ``blank_stream`` (severe: the
    view shows nothing, e.g. a dataset's all-black placeholder for a missing camera), over the
    time range of its frames. Otherwise every run of byte-identical new frames (5 frames and
    0.5 s at least) is a ``frozen_stream`` over the time range of the repeated frames:

    * severe where the state covers FROZEN_MOTION of its episode range during the run,
      whatever its unit (motion any camera would show), or NOISY_FROZEN_MOTION where the
      camera shows sensor noise (:func:`shows_sensor_noise`: its frames never repeat, so the
      run is certainly frozen);
    * a warning where the camera shows sensor noise and the state is nearly at rest (under
      NOISY_FROZEN_MOTION: the frames still show the scene, but the camera froze);
    * info otherwise: a noise-free (rendered) camera repeats its frame while the scene is at
      rest or moves by millimetres (sub-pixel), a static scene, not a defect.
    """
    times = ep.steps["timestamp_ns"].to_numpy()  # int64: the spans are exact stamps
    step = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    state = ep.matrix("state")
    finite = state[np.isfinite(state).all(axis=1)]
    scale = np.ptp(finite, axis=0) if len(finite) else np.zeros(state.shape[1])
    for column in ep.steps.columns:
        if not column.startswith("camera_") or column.endswith("_stamp_ns"):
            continue
        frames = ep.steps[column].to_list()
        stamps = ep.steps[f"{column}_stamp_ns"].to_list()
        blank = _blank(ep, column, frames, stamps, times)
        if blank is not None:
            yield blank
            continue
        runs = [
            (first, last)
            for first, last in _identical_runs(frames, stamps)
            if last - first >= 4 and (last - first) * step / 1e9 >= 0.5
        ]
        noisy = bool(runs) and shows_sensor_noise(frames, stamps)
        for first, last in runs:
            run = state[first : last + 1]
            run = run[np.isfinite(run).all(axis=1)]
            share = np.ptp(run, axis=0) / np.where(scale > 0, scale, np.inf) if len(run) else [0]
            yield _frozen(ep, column, first, last, float(np.max(share)), noisy, step, times)
    if len(finite) > 10 and np.ptp(finite, axis=0).max() == 0:
        yield ep.finding(
            "state",
            "frozen_stream",
            "severe",
            float(len(finite)),
            f"all {len(finite)} state vectors are identical: the state stream is frozen",
        )


def _frozen(
    ep: EpisodeData,
    column: str,
    first: int,
    last: int,
    moved: float,
    noisy: bool,
    step: float,
    times: np.ndarray,
) -> Finding:
    """The finding of one run of identical new frames (:func:`check_frozen`)."""
    seconds = (last - first) * step / 1e9
    frames = f"{last - first + 1} consecutive new frames are byte-identical ({seconds:.1f} s)"
    motion = f"the state covers {moved:.0%} of its episode range"
    if moved >= FROZEN_MOTION or (noisy and moved >= NOISY_FROZEN_MOTION):
        severity, evidence = "severe", f"{frames} while {motion}: the camera is frozen"
    elif noisy:
        severity = "warning"
        evidence = (
            f"{frames} from a camera whose frames otherwise always differ (sensor noise), "
            f"while {motion} (nearly at rest, the frames still show the scene): the camera froze"
        )
    else:
        severity = "info"
        evidence = f"{frames} while {motion} (at rest: a static scene, or frozen)"
    span = (int(times[first]), int(times[last]))
    return ep.finding(column, "frozen_stream", severity, seconds, evidence, span)


def _digest(frame: bytes) -> bytes:
    return hashlib.blake2b(frame, digest_size=16).digest()


def _blank(
    ep: EpisodeData, column: str, frames: list, stamps: list, times: np.ndarray
) -> Finding | None:
    """A ``blank_stream`` finding where 5 or more new frames (0.5 s at least) and every other
    frame of the view are one image; None otherwise."""
    present = [i for i, frame in enumerate(frames) if frame is not None]
    new = {stamps[i] for i in present}
    if len(new) < 5 or len({_digest(frames[i]) for i in present}) != 1:
        return None
    first, last = present[0], present[-1]
    seconds = (times[last] - times[first]) / 1e9
    if seconds < 0.5:
        return None
    image = _decode(frames[first])
    if image is None:
        content = "an image that does not decode"
    elif np.ptp(image) == 0:
        content = f"every pixel {int(image.flat[0])}"
    else:
        content = "not uniform"
    return ep.finding(
        column,
        "blank_stream",
        "severe",
        seconds,
        f"all {len(present)} frames of the view ({len(new)} new, {seconds:.1f} s) are one "
        f"image ({content}): the view shows nothing (a placeholder for a missing camera, or a "
        "camera that never delivered a second frame)",
        (int(times[first]), int(times[last])),
    )


def shows_sensor_noise(frames: list, stamps: list) -> bool:
    """Whether a camera's frames carry sensor noise: in each of up to NOISE_PAIRS pairs of
    consecutive new frames that differ (spread over the episode, 3 at least), fewer than
    NOISE_EQUAL_BLOCKS of the 8 x 8 pixel blocks are unchanged. Noise changes every block; a
    rendered camera keeps what does not move (its background) byte for byte."""
    pairs, previous = [], None
    for frame, stamp in zip(frames, stamps, strict=True):
        if frame is None:
            continue
        if previous is not None and stamp != previous[1] and frame != previous[0]:
            pairs.append((previous[0], frame))
        previous = (frame, stamp)
    if len(pairs) < 3:
        return False
    chosen = np.unique(np.linspace(0, len(pairs) - 1, NOISE_PAIRS).round().astype(int))
    for k in chosen:
        a, b = (_decode(frame) for frame in pairs[k])
        if a is None or b is None or a.shape != b.shape or min(a.shape[:2]) < 8:
            return False
        if _equal_blocks(a, b) >= NOISE_EQUAL_BLOCKS:
            return False
    return True


def _decode(frame: bytes) -> np.ndarray | None:
    """A stored frame (JPEG or PNG) as pixels; None where it does not decode."""
    if not frame:
        return None
    try:
        return cv2.imdecode(np.frombuffer(frame, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        return None


def _equal_blocks(a: np.ndarray, b: np.ndarray) -> float:
    """The share of 8 x 8 pixel blocks (all channels) in which two images are equal."""
    h, w = (a.shape[0] // 8) * 8, (a.shape[1] // 8) * 8
    same = (a[:h, :w] == b[:h, :w]).reshape(h // 8, 8, w // 8, 8, -1)
    return float(same.all(axis=(1, 3, 4)).mean())
