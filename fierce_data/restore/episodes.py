"""The restore stage: one log in, its parent episodes (episode row + step table) out.

:func:`build_episode` turns the streams of one episode into its row and step table (alignment,
chunks, canonical units, validity); :func:`restore_ros_log` is the stage for robot logs
(:mod:`fierce_data.restore.synchronous` holds the one for RLDS and LeRobot datasets). Each is a pure
function of the input's bytes and the source config. An input that cannot be read becomes one
quarantine record; an episode inside it that cannot be built becomes one too, and the other
episodes are still restored.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..dataset.schema import StepLayout, camera_column, step_schema
from ..errors import FierceError
from ..hashing import content_sha256
from ..ingest.ros_log import LogError, open_log
from ..ingest.ros_streams import Stream, log_name, read_streams
from ..ingest.sidecars import OutcomeError, Sidecar, SidecarEpisode, read_sidecar
from ..ingest.sidecars import sidecar_path as outcome_sidecar_path
from ..paths import UnsafePathError
from ..source_config import SourceConfig, StreamConfig
from . import align
from .canonical import CommandLayout, gripper_closedness, state_to_canonical
from .images import ImageError, compressed_format, encode
from .outcomes import decide, parse_reported

MS = 1_000_000


class EpisodeError(FierceError, ValueError):
    """An episode that cannot be built; ``field`` names the config key or stream concerned."""

    def __init__(self, message: str, topic: str = "", field_name: str = ""):
        super().__init__(message)
        self.topic, self.field = topic, field_name


@dataclass
class RestoredEpisode:
    row: dict  # episode-table row (its split is assigned when shards are written)
    steps: pa.Table
    layout: StepLayout


@dataclass
class LogRestoration:
    episodes: list[RestoredEpisode] = field(default_factory=list)
    quarantine: list[dict] = field(default_factory=list)


def quarantine_record(path: Path, episode_key: str, stage: str, err: Exception) -> dict:
    detail = getattr(err, "detail", None) or str(err)
    return {
        "input_path": str(path),
        "episode_key": episode_key,
        "stage": stage,
        "topic": getattr(err, "topic", "") or None,
        "field": getattr(err, "field", "") or None,
        "reason": detail,
    }


def restore_ros_log(path: Path, config: SourceConfig, sha256: str) -> LogRestoration:
    """Restore every episode of one ROS1 / ROS2 / MCAP log."""
    result = LogRestoration()
    try:
        with open_log(path, config.msg_definitions) as log:
            streams = read_streams(log, config)
    except LogError as err:
        result.quarantine.append(quarantine_record(path, "*", "ingest", err))
        return result
    try:
        sidecar = _sidecar(path, config)
    except (OutcomeError, UnsafePathError) as err:
        result.quarantine.append(quarantine_record(path, "*", "outcome", err))
        return result
    segments, prelude = _segments(streams)
    if prelude:
        result.quarantine.append(
            quarantine_record(
                path,
                "prelude",
                "segment",
                EpisodeError(
                    f"{prelude} messages before the first episode marker belong to no episode",
                    config.episode.boundary_topic or "",
                ),
            )
        )
    for index, (start, end) in enumerate(segments):
        key = str(index)
        try:
            side = sidecar.for_episode(index, len(segments)) if sidecar else None
            result.episodes.append(
                build_episode(path, sha256, config, streams, index, start, end, side)
            )
        except (EpisodeError, ImageError, OutcomeError, ValueError) as err:
            result.quarantine.append(quarantine_record(path, key, "align", err))
    return result


def sidecar_of(path: Path, config: SourceConfig) -> Path | None:
    """Where the outcome sidecar of a robot log is looked for (None: the config has none)."""
    if config.format != "rosbag" or config.outcome.sidecar is None:
        return None
    return outcome_sidecar_path(path, config.outcome.sidecar)


def _sidecar(path: Path, config: SourceConfig) -> Sidecar | None:
    where = sidecar_of(path, config)
    return None if where is None else read_sidecar(where)


def _segments(streams: dict[str, Stream]) -> tuple[list[tuple[int, int]], int]:
    """Episode time ranges [start, end] (inclusive), and the count of messages before the
    first boundary marker."""
    data = [s for role, s in streams.items() if role not in ("boundary", "task", "outcome")]
    first = min(int(s.stamps[0]) for s in data if len(s))
    last = max(int(s.stamps[-1]) for s in data if len(s))
    marks = streams.get("boundary")
    if marks is None or not len(marks):
        return [(first, last)], 0
    starts = [int(m) for m in marks.stamps]
    ends = [s - 1 for s in starts[1:]] + [max(last, starts[-1])]
    prelude = sum(int(np.count_nonzero(s.stamps < starts[0])) for s in data)
    return list(zip(starts, ends, strict=True)), prelude


def _window(stream: Stream, start: int, end: int) -> Stream:
    """The part of a stream inside [start, end]."""
    a = np.searchsorted(stream.stamps, start, side="left")
    b = np.searchsorted(stream.stamps, end, side="right")
    return Stream(
        stream.role,
        stream.topic,
        stream.msgtype,
        stream.stamp_source,
        stream.stamps[a:b],
        stream.values[a:b],
        stream.names,
        stream.offsets[a:b] if stream.offsets else [],
        stream.header_offset_ns,
        stream.stamp_offset_ns,
    )


def _stream_summary(stream: Stream) -> dict:
    """A stream's row in the episode table: its rate and the regularity of its stamps."""
    stamps = stream.stamps
    summary = {
        "role": stream.role,
        "topic": stream.topic,
        "msgtype": stream.msgtype,
        "stamp_source": stream.stamp_source,
        "messages": len(stamps),
        "rate_hz": float("nan"),
        "interval_median_ns": None,
        "interval_mad_ns": None,
        "max_interval_ns": None,
        "gaps": None,
        "header_offset_ns": stream.header_offset_ns,
        "stamp_offset_ns": stream.stamp_offset_ns,
    }
    if len(stamps) < 2 or stamps[-1] == stamps[0]:
        return summary
    intervals = np.diff(stamps)
    median = int(np.median(intervals))
    summary.update(
        rate_hz=(len(stamps) - 1) * 1e9 / float(stamps[-1] - stamps[0]),
        interval_median_ns=median,
        interval_mad_ns=int(np.median(np.abs(intervals - median))),
        max_interval_ns=int(intervals.max()),
        gaps=int(np.count_nonzero(intervals > 2.5 * median)),
    )
    return summary


def _fixed_list(matrix: np.ndarray, usable: np.ndarray) -> pa.Array:
    width = matrix.shape[1]
    values = pa.array(np.ascontiguousarray(matrix, dtype=np.float32).ravel(), pa.float32())
    return pa.FixedSizeListArray.from_arrays(values, width, mask=pa.array(~usable))


def _stamp_column(stamps: np.ndarray, index: np.ndarray) -> pa.Array:
    usable = index >= 0
    return pa.array(
        stamps[np.maximum(index, 0)] if len(stamps) else np.zeros(len(index), np.int64),
        pa.int64(),
        mask=~usable,
    )


def _reasons(label: str, asof: align.AsOf, max_age_ns: int) -> list[str | None]:
    out: list[str | None] = [None] * len(asof.index)
    for i in np.flatnonzero(asof.missing):
        out[i] = f"{label}: missing (no message at or before t)"
    for i in np.flatnonzero(asof.stale):
        out[i] = f"{label}: stale (age {asof.age_ns[i] / MS:.1f} ms > {max_age_ns / MS:g} ms)"
    return out


def build_episode(
    path: Path,
    sha256: str,
    config: SourceConfig,
    all_streams: dict[str, Stream],
    index: int,
    start: int,
    end: int,
    side: SidecarEpisode | None,
    times: np.ndarray | None = None,
) -> RestoredEpisode:
    """One parent episode. ``times`` are the reference steps when the source has them (the
    rows of step-synchronous datasets); otherwise the config's clock makes them."""
    streams = {role: _window(s, start, end) for role, s in all_streams.items()}
    if times is None:
        times = _reference_times(config, streams, start, end)
    n = len(times)
    columns: dict[str, pa.Array] = {}
    reasons: list[list[str | None]] = []

    def take(role: str, stream_config: StreamConfig) -> tuple[Stream | None, align.AsOf]:
        stream = streams.get(role)
        max_age = int(stream_config.max_age_ms * MS)
        stamps = stream.stamps if stream is not None else np.zeros(0, dtype=np.int64)
        asof = align.as_of(stamps, times, max_age)
        if stream_config.required:
            reasons.append(_reasons(role, asof, max_age))
        return stream, asof

    formats = []
    for cam in config.cameras:
        role = f"camera:{cam.name}"
        stream, asof = take(role, cam)
        frames, fmt = _frames(stream, asof.index, cam.store, cam.topic)
        formats.append(fmt)
        columns[camera_column(cam.name)] = pa.array(frames, pa.binary())
        columns[f"{camera_column(cam.name)}_stamp_ns"] = _stamp_column(
            stream.stamps if stream else np.zeros(0, np.int64), asof.index
        )

    state, state_asof = take("state", config.state)
    if state is None or not len(state):
        raise EpisodeError("no state messages in this episode", config.state.topic, "state")
    try:
        state_matrix, state_convention = state_to_canonical(config.state, np.stack(state.values))
    except ValueError as err:
        raise EpisodeError(str(err), config.state.topic, "state.dim_kinds") from None
    columns["state"] = _fixed_list(state_matrix[np.maximum(state_asof.index, 0)], state_asof.usable)
    columns["state_stamp_ns"] = _stamp_column(state.stamps, state_asof.index)

    command = _command_columns(config, streams, times, columns, reasons)

    t_max_steps, t_max_ns = _t_max(config, side, times)
    steps = np.arange(n, dtype=np.int32)
    columns["remaining_steps"] = pa.array(
        t_max_steps - steps if t_max_steps is not None else [None] * n, pa.int32()
    )

    conventions = {}
    for role in ("gripper_command", "gripper_state"):
        gripper_config = getattr(config.gripper, role.removeprefix("gripper_"))
        if gripper_config is None:
            continue
        stream, asof = take(role, gripper_config)
        raw = np.asarray(stream.values if stream else [], dtype=np.float64)
        picked = raw[np.maximum(asof.index, 0)] if len(raw) else np.zeros(n)
        mask = ~asof.usable
        columns[role] = pa.array(
            gripper_closedness(picked, gripper_config.convention), pa.float32(), mask=mask
        )
        columns[f"{role}_raw"] = pa.array(picked, pa.float32(), mask=mask)
        conventions[role] = gripper_config.convention.model_dump_json()

    step_reasons = (
        ["; ".join(r for r in parts if r) or None for parts in zip(*reasons, strict=True)]
        if reasons
        else [None] * n
    )
    valid = np.array([r is None for r in step_reasons])
    step_layout = StepLayout(
        tuple(c.name for c in config.cameras),
        state_matrix.shape[1],
        command.dim,
        config.horizon,
        config.gripper.command is not None,
        config.gripper.state is not None,
    )
    schema = step_schema(step_layout)
    parent_id = f"{config.source}:{log_name(path)}:{sha256[:12]}:{index}"
    columns.update(
        {
            "parent_id": pa.array([parent_id] * n, pa.string()),
            "step": pa.array(steps, pa.int32()),
            "timestamp_ns": pa.array(times, pa.int64()),
            "valid": pa.array(valid, pa.bool_()),
            "invalid_reason": pa.array(step_reasons, pa.string()),
        }
    )
    table = pa.table([columns[f.name] for f in schema], schema=schema)
    content = content_sha256(table)

    outcome = _outcome(config, streams, side)
    row = {
        "parent_id": parent_id,
        "split": "",
        "source": config.source,
        "source_path": str(path),
        "source_sha256": sha256,
        "content_sha256": content,
        "source_split": None,
        "episode_index": index,
        "robot": config.robot,
        "task": _task(config, streams, side),
        "start_ns": int(times[0]),
        "end_ns": int(end),
        "num_steps": n,
        "num_valid_steps": int(valid.sum()),
        "clock": f"camera:{config.clock.camera}"
        if config.clock.camera
        else f"fps:{config.clock.fps:g}",
        "t_max_steps": t_max_steps,
        "t_max_ns": t_max_ns,
        "outcome": outcome.y,
        "outcome_verified": outcome.verified,
        "outcome_reported": outcome.reported,
        "termination": outcome.termination,
        "policy_id": side.policy_id if side else None,
        "collection_round": side.round if side else None,
        "streams": [_stream_summary(s) for s in sorted(streams.values(), key=lambda s: s.role)],
        "camera_views": [c.name for c in config.cameras],
        "camera_formats": formats,
        "state_names": state.names,
        "command_names": command.names,
        "command_convention": command.convention,
        "state_convention": state_convention,
        "rotation_norm_min": float(command.norms.min()) if command.norms is not None else None,
        "rotation_norm_max": float(command.norms.max()) if command.norms is not None else None,
        "command_period_ns": command.period_ns,
        "gripper_command_convention": conventions.get("gripper_command"),
        "gripper_state_convention": conventions.get("gripper_state"),
        "horizon": config.horizon,
        "config_sha256": config.digest(),
    }
    return RestoredEpisode(row, table, step_layout)


@dataclass
class _Command:
    """What the episode row records of its command (a passive recording: nothing)."""

    dim: int = 0
    names: list[str] = field(default_factory=list)
    convention: str | None = None  # None: no command logged (a passive recording)
    norms: np.ndarray | None = None
    period_ns: int | None = None


def _command_columns(
    config: SourceConfig,
    streams: dict[str, Stream],
    times: np.ndarray,
    columns: dict[str, pa.Array],
    reasons: list[list[str | None]],
) -> _Command:
    """Add the executed command and the chunk known at each step to ``columns`` (and the
    command's staleness to ``reasons``); a config without a command adds nothing."""
    cmd = config.command
    if cmd is None:
        return _Command()
    command = streams.get("command")
    if command is None or not len(command):
        raise EpisodeError("no command messages in this episode", cmd.topic, "command")
    try:
        layout = CommandLayout.build(cmd, command.names)
    except ValueError as err:
        raise EpisodeError(str(err), cmd.topic, "command.dim_kinds") from None
    chunks = _chunks(config, command, layout, int(times[-1]))
    norms = layout.rotation_norms(np.concatenate([np.atleast_2d(v) for v in command.values]))
    cmd_age = int(cmd.max_age_ms * MS)
    executed_stamps, executed_rows, in_force_until = chunks.executed(cmd_age)
    cmd_asof = align.as_of(executed_stamps, times, cmd_age, until=in_force_until)
    if cmd.required:
        reasons.append(_reasons("command", cmd_asof, cmd_age))
    dim = executed_rows.shape[1]
    if dim == 0:  # a zero width would read as a passive recording
        raise EpisodeError("the command has no dimensions", cmd.topic, "command.fields")
    columns["command"] = _fixed_list(executed_rows[np.maximum(cmd_asof.index, 0)], cmd_asof.usable)
    columns["command_stamp_ns"] = _stamp_column(executed_stamps, cmd_asof.index)
    columns.update(_chunk_columns(chunks, times, cmd_age, config.horizon, dim))
    period = int(np.median(np.diff(executed_stamps))) if len(executed_stamps) > 1 else None
    return _Command(dim, layout.canonical_names, layout.convention_json(), norms, period)


def _reference_times(
    config: SourceConfig, streams: dict[str, Stream], start: int, end: int
) -> np.ndarray:
    if config.clock.fps is not None:
        return align.reference_times(start, end, config.clock.fps)
    camera = streams.get(f"camera:{config.clock.camera}")
    if camera is None or not len(camera):
        raise EpisodeError(
            f"reference camera {config.clock.camera!r} has no frames in this episode",
            "",
            "clock.camera",
        )
    return camera.stamps


def _frames(
    stream: Stream | None, index: np.ndarray, store: str, topic: str
) -> tuple[list[bytes | None], str]:
    """Encoded frames per step (each logged frame encoded once) and their format."""
    if stream is None:
        return [None] * len(index), "none"
    cache: dict[int, bytes] = {}
    fmt = "none"
    frames: list[bytes | None] = []
    for i in index.tolist():
        if i < 0:
            frames.append(None)
            continue
        if i not in cache:
            try:
                cache[i], this_fmt = encode(stream.values[i], store)
            except ImageError as err:
                raise EpisodeError(f"frame {i}: {err}", topic, "data") from None
            if fmt not in ("none", this_fmt):
                raise EpisodeError(
                    f"frame formats change within the episode ({fmt} then "
                    f"{this_fmt}); set store: png or jpeg",
                    topic,
                    "format",
                )
            fmt = this_fmt
        frames.append(cache[i])
    if fmt == "none" and len(stream):
        first = stream.values[0]
        fmt = compressed_format(first) if hasattr(first, "format") else "png"
    return frames, fmt


def _chunks(config: SourceConfig, command: Stream, layout: CommandLayout, end: int) -> align.Chunks:
    cmd = config.command
    period = int(cmd.period_ms * MS) if cmd.period_ms else None
    if cmd.message == "trajectory":
        for stamp, offsets in zip(command.stamps, command.offsets, strict=True):
            back = np.flatnonzero(np.diff(offsets) < 0) if offsets is not None else ()
            if len(back):  # the chunks of a plan need its points in time order
                point = int(back[0]) + 1
                raise EpisodeError(
                    f"the trajectory message stamped {int(stamp)} ns goes back in time at "
                    f"point {point} ({int(offsets[point - 1])} ns, then {int(offsets[point])} ns)",
                    cmd.topic,
                    "command.time_from_start_field",
                )
        canonical = [layout.to_canonical(m) for m in command.values]
        return align.trajectory_chunks(command.stamps, canonical, command.offsets, period, end)
    vectors = layout.to_canonical(np.stack(command.values))
    if cmd.open_loop:
        assert period is not None
        return align.open_loop_chunks(command.stamps, vectors, config.horizon, period)
    return align.single_command_chunks(command.stamps, vectors)


def _chunk_columns(
    chunks: align.Chunks, times: np.ndarray, max_age_ns: int, horizon: int, dim: int
) -> dict[str, pa.Array]:
    """The chunk each step sees (:func:`align.step_chunks`): at most H rows from its start
    row, how many its plan holds there (``chunk_planned``) and how many of those were
    realized (``chunk_length``), the plan's stamp, and whether the step is a decision."""
    n = len(times)
    seen = align.step_chunks(chunks, times, max_age_ns, horizon)
    current = seen.plan >= 0
    block = np.full((n, horizon, dim), np.nan, dtype=np.float32)
    planned = np.zeros(n, dtype=np.int16)
    realized = np.zeros(n, dtype=np.int16)
    for i in np.flatnonzero(current):
        k, start = seen.plan[i], seen.start[i]
        rows = chunks.rows[k][start : start + horizon]
        block[i, : len(rows)] = rows
        planned[i] = len(rows)
        realized[i] = min(max(int(chunks.realized[k]) - start, 0), horizon)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(block.ravel(), pa.float32()), dim)
    mask = pa.array(~current)
    stamps = chunks.stamps[np.maximum(seen.plan, 0)]
    return {
        "chunk": pa.FixedSizeListArray.from_arrays(inner, horizon, mask=mask),
        "chunk_planned": pa.array(planned, pa.int16(), mask=~current),
        "chunk_length": pa.array(realized, pa.int16(), mask=~current),
        "chunk_stamp_ns": pa.array(stamps, pa.int64(), mask=~current),
        "decision": pa.array(seen.decision, pa.bool_()),
    }


def _t_max(
    config: SourceConfig, side: SidecarEpisode | None, times: np.ndarray
) -> tuple[int | None, int | None]:
    """T_max in reference steps and in nanoseconds (sidecar first, then the config)."""
    period = float(np.median(np.diff(times))) if len(times) > 1 else None
    if config.clock.fps is not None:
        period = 1e9 / config.clock.fps
    if side is not None and side.t_max_steps is not None:
        steps = side.t_max_steps
        return steps, None if period is None else int(round(steps * period))
    seconds = (
        side.t_max_s if side is not None and side.t_max_s is not None else config.episode.t_max_s
    )
    if seconds is None:
        return None, None
    if period is None:
        raise EpisodeError(
            "T_max is declared in seconds but the episode has one step, so its rate is unknown",
            "",
            "episode.t_max_s",
        )
    return int(round(seconds * 1e9 / period)), int(round(seconds * 1e9))


def _task(
    config: SourceConfig, streams: dict[str, Stream], side: SidecarEpisode | None
) -> str | None:
    if side is not None and side.task:
        return side.task
    if config.task.text is not None:
        return config.task.text
    stream = streams.get("task")
    return str(stream.values[-1]) if stream is not None and len(stream) else None


def _outcome(config: SourceConfig, streams: dict[str, Stream], side: SidecarEpisode | None):
    intervened = "intervention" in streams and len(streams["intervention"]) > 0
    topic = streams.get("outcome")
    if topic is not None and len(topic):
        return decide(parse_reported(topic.values[-1]), config.outcome.verified, None, intervened)
    if side is not None:
        return decide(side.success, side.verified, side.termination, intervened)
    return decide(None, False, None, intervened)
