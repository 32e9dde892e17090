"""Alignment onto a reference clock, and command chunks known at t.

* **As-of**: a stream's value at step time t is its latest message stamped at or before t, if
  that message is at most ``max_age`` old. Later messages are never used (not even 1 ns later),
  missing or stale values are reported, never filled.
* **Chunks** (docs/design.md): A_t is what was selected at or before t for the next replan
  interval. A trajectory message is a plan in force from its stamp until its last point, or
  until a newer message replaces it; every point of it was planned at its stamp, so the chunk
  known at t is the next H points from the point in force at t. Separate single commands form
  a chunk only when the source declares its controller open-loop over blocks of H commands;
  otherwise the chunk known at t is the latest single command alone.
* **The command in force** at t is the latest realized row scheduled at or before t, as it was
  sent (a trajectory's points are not interpolated). A single command is in force for
  ``max_age`` after it; a trajectory's point until its next point (it is the active point of a
  motion the controller is executing), its last point for ``max_age`` more, however far apart
  the points are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AsOf:
    """Per step: index of the message used (-1 if none) and why it is unusable."""

    index: np.ndarray  # int64, -1 where no usable message
    age_ns: np.ndarray  # int64, age of the latest message at or before t (-1 if none)
    missing: np.ndarray  # bool: no message at or before t
    stale: np.ndarray  # bool: latest message older than max_age

    @property
    def usable(self) -> np.ndarray:
        return self.index >= 0


def as_of(
    stamps: np.ndarray, times: np.ndarray, max_age_ns: int, until: np.ndarray | None = None
) -> AsOf:
    """The latest message at or before each time; stale when older than ``max_age_ns``, or,
    given ``until`` (per message, the last time it is in force), when past that."""
    if not len(stamps):  # a stream with no message in this episode
        none = np.full(len(times), -1, dtype=np.int64)
        return AsOf(none, none, np.ones(len(times), bool), np.zeros(len(times), bool))
    latest = np.searchsorted(stamps, times, side="right") - 1
    missing = latest < 0
    age = np.where(missing, -1, times - stamps[np.maximum(latest, 0)])
    if until is None:
        stale = ~missing & (age > max_age_ns)
    else:
        stale = ~missing & (times > until[np.maximum(latest, 0)])
    return AsOf(np.where(missing | stale, -1, latest), age, missing, stale)


def reference_times(start_ns: int, end_ns: int, fps: float) -> np.ndarray:
    """A fixed-rate grid from the episode start to its last message, inclusive."""
    period = 1e9 / fps
    count = int(np.floor((end_ns - start_ns) / period)) + 1
    return start_ns + np.round(np.arange(count) * period).astype(np.int64)


@dataclass(frozen=True)
class Chunks:
    """The plans of an episode in plan order: plan stamps, rows (every planned point of a
    trajectory message; at most H rows for open-loop blocks and single commands), the
    scheduled execution time of every row, and how many rows were realized before the next
    plan or the episode end."""

    stamps: np.ndarray  # int64 (K,)
    rows: list[np.ndarray]  # K arrays (points, D)
    schedules: list[np.ndarray]  # K int64 arrays (points,), never decreasing
    realized: np.ndarray  # int64 (K,)
    trajectory: bool = False  # trajectory messages: a row holds until the next, see step_chunks

    def executed(self, max_age_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The realized commands as one stream: (scheduled stamps, rows, the last time each
        is in force). A row is in force for ``max_age_ns``; in a trajectory, until the next
        realized row of its plan, the plan's last one for ``max_age_ns`` more."""
        if not self.rows:
            empty = np.zeros(0, dtype=np.int64)
            return empty, np.zeros((0, 0)), empty
        n = self.realized
        parts = [s[:k] for s, k in zip(self.schedules, n, strict=True)]
        stamps = np.concatenate(parts)
        rows = np.concatenate([r[:k] for r, k in zip(self.rows, n, strict=True)])
        until = stamps + max_age_ns
        if self.trajectory:
            held = [np.append(s[1:] - 1, s[-1] + max_age_ns) if len(s) else s for s in parts]
            until = np.maximum(until, np.concatenate(held))
        return stamps, rows, until


@dataclass(frozen=True)
class StepChunks:
    """The chunk current at each step: the plan it is cut from (-1: none), the plan row it
    starts at, and whether the step is a decision (the first step that sees that chunk)."""

    plan: np.ndarray  # int64 (T,), -1 where no chunk is current
    start: np.ndarray  # int64 (T,), first row of the chunk in its plan
    decision: np.ndarray  # bool (T,)


def step_chunks(chunks: Chunks, times: np.ndarray, max_age_ns: int, horizon: int) -> StepChunks:
    """Which chunk each step sees. A plan is current from its stamp until a newer plan, or
    until its last realized row is ``max_age_ns`` old.

    An open-loop block or a single command is one chunk: its rows from the first, selected at
    the first step that sees it. A trajectory is cut into the chunks its steps select: at a
    decision t the chunk is the H rows from the row in force at t (the latest realized row
    scheduled at or before t; the first row while none is yet), and the next decision is the
    first step whose row in force lies past those H rows (the chunk has run out) or that sees
    a newer plan. A step between decisions sees the chunk of the latest one."""
    n = len(times)
    plan = np.searchsorted(chunks.stamps, times, side="right") - 1
    last_row = np.array(
        [s[max(r, 1) - 1] for s, r in zip(chunks.schedules, chunks.realized, strict=True)],
        dtype=np.int64,
    )
    current = (plan >= 0) & (times <= last_row[np.maximum(plan, 0)] + max_age_ns)
    plan = np.where(current, plan, -1)
    start = np.zeros(n, dtype=np.int64)
    if chunks.trajectory:
        for i in np.flatnonzero(current):
            k = plan[i]
            schedule = chunks.schedules[k][: chunks.realized[k]]
            in_force = max(int(np.searchsorted(schedule, times[i], side="right")) - 1, 0)
            same_chunk = i > 0 and plan[i - 1] == k and in_force < start[i - 1] + horizon
            start[i] = start[i - 1] if same_chunk else in_force
    decision = current.copy()
    decision[1:] &= (plan[1:] != plan[:-1]) | (start[1:] != start[:-1])
    return StepChunks(plan, start, decision)


def trajectory_chunks(
    stamps: np.ndarray,
    matrices: list[np.ndarray],
    offsets: list,
    period_ns: int | None,
    end_ns: int,
) -> Chunks:
    """One plan per trajectory message, with every point it holds. A point counts as
    realized when its scheduled time (plan stamp + time_from_start, or + i * period) falls
    before the next plan and before ``end_ns``, the episode's last step (what runs after the
    last observation is not part of the episode). Offsets must never decrease."""
    schedules, realized = [], np.zeros(len(stamps), dtype=np.int64)
    for k, matrix in enumerate(matrices):
        if offsets[k] is not None:
            schedule = stamps[k] + offsets[k][: len(matrix)]
        else:
            assert period_ns is not None, "config validation requires period_ms"
            schedule = stamps[k] + np.arange(len(matrix), dtype=np.int64) * period_ns
        until = min(stamps[k + 1], end_ns) if k + 1 < len(stamps) else end_ns
        realized[k] = int(np.count_nonzero(schedule < until))
        schedules.append(schedule)
    return Chunks(stamps, list(matrices), schedules, realized, trajectory=True)


def open_loop_chunks(
    stamps: np.ndarray, vectors: np.ndarray, horizon: int, period_ns: int
) -> Chunks:
    """Blocks of up to H consecutive single commands, declared executed open-loop. A block
    starts at the episode's first command, after H commands, or after a gap of more than
    1.5 periods (a dropped or re-planned command breaks the block). The last block may be
    shorter: the episode ended inside it."""
    starts: list[int] = []
    gap = np.diff(stamps) > 1.5 * period_ns
    count = 0
    for i in range(len(stamps)):
        if i == 0 or count == horizon or gap[i - 1]:
            starts.append(i)
            count = 0
        count += 1
    bounds = list(zip(starts, starts[1:] + [len(stamps)], strict=True))
    return Chunks(
        stamps[starts],
        [vectors[a:b] for a, b in bounds],
        [stamps[a:b] for a, b in bounds],
        np.array([b - a for a, b in bounds], dtype=np.int64),
    )


def single_command_chunks(stamps: np.ndarray, vectors: np.ndarray) -> Chunks:
    """No chunk structure declared: each command is known alone, realized once."""
    return Chunks(
        stamps,
        [v[None, :] for v in vectors],
        [s[None] for s in stamps],
        np.ones(len(stamps), dtype=np.int64),
    )
